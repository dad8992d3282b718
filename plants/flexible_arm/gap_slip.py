"""The slip law and the implicit stick the gap family's friction shares, on the hub and on a two-body play's shaft
(numpy or jax.numpy; :mod:`plants.flexible_arm.gap_kernels` has the same two steps for scalars).

Kept apart from :mod:`plants.flexible_arm.gap_segments` so that :mod:`plants.flexible_arm.gap_backlash` (which the
segment configuration imports) can use it without an import cycle.
"""

from __future__ import annotations

from typing import Any

__all__ = ["V_STICK", "slip_level", "stick_start", "stick_or_slip"]

V_STICK = 1e-4       # rad/s: a segment starting slower than this may stick at once


def slip_level(xp: Any, tau_c: Any, tau_s: Any, v_s: Any, v0: Any, v1: Any) -> Any:
    """Slip torque magnitude over a sub-step [N m]: ``tau_c + (tau_s - tau_c) exp(-(v/v_s)^2)`` at the
    step's mean speed ``v = (|v0| + |v1|) / 2`` (start, and end with the Coulomb torque), ``tau_c`` for
    ``v_s = 0`` (continuous in ``v_s -> 0``: a breakaway step has ``v > 0``); numpy or jax.numpy."""
    v = 0.5 * (xp.abs(v0) + xp.abs(v1))
    r = v / xp.maximum(v_s, 1e-12)
    return tau_c + (tau_s - tau_c) * xp.where(v_s > 0, xp.exp(-xp.minimum(r * r, 700.0)), 0.0)


def stick_start(xp: Any, v: Any, v_star: Any, b: Any, tau_c: Any, stuck: Any) -> tuple[Any, Any, Any]:
    """The first half of an implicit stick step: ``v`` the rate at the step's start, ``v_star`` its end rate without
    friction, ``b`` the rate change per unit friction torque over the step. Returns ``crossing`` (a sliding body whose
    rate would reverse or reach zero under the Coulomb torque), ``sc`` (stuck or crossing: it may stick) and the
    start's direction ``sgn_prev``."""
    sgn_prev = xp.sign(v)
    crossing = (~stuck) & ((xp.sign(v_star - b * tau_c * sgn_prev) != sgn_prev) | (sgn_prev == 0))
    return crossing, stuck | crossing, sgn_prev


def stick_or_slip(xp: Any, v: Any, v_star: Any, b: Any, hold: Any, sc: Any, sgn_prev: Any, tau_c: Any, tau_s: Any,
                  v_s: Any) -> tuple[Any, Any]:
    """The second half: ``hold`` the torque that stops the body over the step. It sticks where it may and ``hold`` is
    within the breakaway torque ``tau_s``; else it slips with the Stribeck torque (:func:`slip_level`) against its
    direction. Returns the friction torque and the stick flags."""
    stick = sc & (xp.abs(hold) <= tau_s)
    sgn = xp.where(sc, xp.sign(hold), sgn_prev)
    tf = xp.where(stick, hold, slip_level(xp, tau_c, tau_s, v_s, v, v_star - b * tau_c * sgn) * sgn)
    return tf, stick
