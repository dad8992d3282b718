"""The slip law the gap family's friction shares, on the hub and on a two-body play's shaft (numpy or jax.numpy).

Kept apart from :mod:`plants.flexible_arm.gap_segments` so that :mod:`plants.flexible_arm.gap_backlash` (which the
segment configuration imports) can use it without an import cycle.
"""

from __future__ import annotations

from typing import Any

__all__ = ["V_STICK", "slip_level"]

V_STICK = 1e-4       # rad/s: a segment starting slower than this may stick at once


def slip_level(xp: Any, tau_c: Any, tau_s: Any, v_s: Any, v0: Any, v1: Any) -> Any:
    """Slip torque magnitude over a sub-step [N m]: ``tau_c + (tau_s - tau_c) exp(-(v/v_s)^2)`` at the
    step's mean speed ``v = (|v0| + |v1|) / 2`` (start, and end with the Coulomb torque), ``tau_c`` for
    ``v_s = 0`` (continuous in ``v_s -> 0``: a breakaway step has ``v > 0``); numpy or jax.numpy."""
    v = 0.5 * (xp.abs(v0) + xp.abs(v1))
    r = v / xp.maximum(v_s, 1e-12)
    return tau_c + (tau_s - tau_c) * xp.where(v_s > 0, xp.exp(-xp.minimum(r * r, 700.0)), 0.0)
