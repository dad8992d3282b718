"""Backlash behind a large reflected inertia: the two-body candidate of the gap diagnosis.

The rig's own backlash (:class:`plants.flexible_arm.effects.Backlash`) puts the motor's J_hub behind
the play and stops it plastically; its shaft crosses the gap in well under a millisecond, so the play
depends on the input alone. A real drive's play sits behind the reflected inertia of rotor, gear and
coupling (orders of magnitude above J_hub): the shaft then takes several milliseconds to cross, the
fork's own motion (its flexural oscillation) changes when it arrives, and the contact is compliant
and damped. This module simulates that as two bodies: the fork (the arm's linear model, driven by the
contact torque) and the shaft, whose angle relative to the fork ``p`` and its rate ``v`` are two more
states of the segment fit:

    J_m (v' + a_fork) = tau - f,    p' = v,
    f = k (p - g) + c v  for p > g,   k (p + g) + c v  for p < -g,   0 in the gap,

``k = J_m (2 pi f_c)^2``, ``c = 2 zeta_c sqrt(k J_m)`` (the contact's frequency and damping ratio on the
shaft; a linear Kelvin-Voigt contact, whose damper may pull briefly as the shaft leaves: fitted to the
independent benchmark's progressive contact at its true gap, inertia and damping it left 2.2 and 0.95
floor units on the training logs, where a push-only damper left 17-32), ``a_fork`` the fork's hub
acceleration over the step. (A fitted cubic hardening of the contact, ``k d (1 + h (d / 1 mrad)^2)``,
was tried and left out: on that benchmark's backlash log m0/s1 at the true gap, inertia, first-contact
stiffness and damping it closed 95 % of the held-out gap with h = 1, the linear law 77 %, the
generator's own progressive law 98.5 %; but the fit, which refines only the best start, picked a
hardening start and ended at 86 % where the linear law's fit reached 95.5 %, in twice the time.)
The angle sensor reads fork + ``p`` on the motor side of the play (the rig's potentiometer), the fork alone on
the arm side: which side is a structural unknown of a drive, fitted as the share of the play the sensor sees
(``sensor_side``, 1 motor, 0 arm; :data:`plants.flexible_arm.gap_effect_table.EFFECT_SPECS`).
The fork is the arm's model with ``J0 - J_m`` at the hub (its modes recomputed), so in contact the two
bodies carry the arm's whole J0. With the model's few modes this is not exactly the few-mode model of
the whole arm (the shaft couples into the truncated modes): at ``J_m`` = 3.5 % of J0 the closed, stiff
contact reproduces the base model to 0.8 %, at 35 % to 3-8 % (``tests/plants/flexible_arm/
test_gap_backlash.py``); a real arm has the same structure, and so has the independent benchmark's.
Stepping (multirate): the fork by its exact ZOH matrices over a sub-step of at most 0.5 ms with ``f`` held
at its mean over the sub-step, the shaft by semi-implicit Euler on micro-steps of at most 62.5 us
(:data:`SHAFT_STEP`; stable for ``2 pi f_c h_m < 2``: 0.098 at 250 Hz) with the fork's hub acceleration
``a_free + beta f`` (``a_free`` the fork's over the sub-step without contact torque, ``beta`` its response
to a unit torque held over it). The shaft's contact timing decides a rattling play's trajectory: on the
independent benchmark's linear-contact log at the true parameters, one shaft step per 0.5 ms sub-step
closed 87.9 % of the held-out gap, 0.25 ms 97.9 %, 0.125 ms 95.6 % (the rattle is chaotic), eight
micro-steps of 62.5 us 100.5 % (at the noise floor, as the generator's own 62.5 us integration).
The compiled kernel unrolls the micro-steps of a sub-step that stays in the gap or in contact into one affine
map (:func:`plants.flexible_arm.gap_kernels.shaft_region_tables`); the numpy loop here micro-steps every
sub-step and is the reference.

Beside friction the two bodies stay two, the friction on the shaft (the motor's bearings and brushes sit on the
motor side of the play, as in the independent arm): ``J_m w_s' = tau - f - F``, ``w_s`` the shaft's absolute rate,
``F`` the hub friction's Stribeck law with a rigid stick, implicit in the end rate of each micro-step (the viscous
part stays on the fork's hub; the bristles' pre-sliding is not modelled on the shaft). Until 2026-12-25 the play
fell back to the input-only model there, which ignores the shaft's inertia. Measured on the extended set's
backlash + friction log (0.3 deg, J_m 1.5e-4 kg m^2, friction m0 on the shaft): fitted over 0.5 s segments from
the grid's start nearest the truth, the pair lowers friction's held-out gap from 1730 to 841 floor units and its
BIC from 1.93e6 to 6.5e5 (half gap 0.0047 rad for 0.0052, J_m 1.53e-4); with the input-only play the truth's
values reached 1668.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.gap_slip import V_STICK, stick_or_slip, stick_start

__all__ = ["TWO_BODY_MIN_INERTIA", "MAX_SUBSTEP", "two_body_segments"]

#: Below this reflected inertia [kg m^2] the shaft crosses a gap in under a millisecond and the rig's
#: input-only model is its limit (used instead).
TWO_BODY_MIN_INERTIA = 1e-5
#: Largest sub-step [s] of the two-body integration.
MAX_SUBSTEP = 5e-4
#: Largest micro-step [s] of the shaft inside a sub-step (the fork sees the contact torque's mean over them).
SHAFT_STEP = 6.25e-5


def _shaft_friction(v: NDArray[np.float64], w_hub: NDArray[np.float64], drive: NDArray[np.float64],
                    a_fork: NDArray[np.float64], hm: float, Jm: float, friction: tuple[float, float, float],
                    stuck: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
    """One micro-step of the shaft's rate with friction on it, for a batch (the numpy reference of
    :func:`plants.flexible_arm.gap_kernels._shaft_friction_step`): the new ``v``, the stick flags, the fork's hub
    rate at the end of the micro-step."""
    tau_c, tau_s, v_s = friction
    b = hm / Jm
    w = w_hub + v
    w_star = w + b * drive
    _, sc, sgn_prev = stick_start(np, w, w_star, b, tau_c, stuck)
    tf, stick = stick_or_slip(np, w, w_star, b, w_star / b, sc, sgn_prev, tau_c, tau_s, v_s)
    w_hub_new = w_hub + hm * a_fork
    return w_star - b * tf - w_hub_new, stick, w_hub_new


def _step(X: NDArray[np.float64], p: NDArray[np.float64], v: NDArray[np.float64], tau: NDArray[np.float64],
          AdT: NDArray[np.float64], Bd: NDArray[np.float64], vel: NDArray[np.float64], h: float, micro: int,
          half: float, Jm: float, k: float, c: float, friction: tuple[float, float, float] | None = None,
          stuck: NDArray[np.bool_] | None = None
          ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_] | None]:
    """One sub-step for a batch (the numpy reference of the compiled kernel, same operations in the same order).

    The fork's hub acceleration over the sub-step is ``a_free + beta f`` (``a_free``: with no contact torque,
    ``beta = vel' Bd / h``: per unit torque held over the sub-step); the shaft takes ``micro`` semi-implicit
    Euler steps with it (with ``friction`` on the shaft, ``(tau_c, tau_s, v_s)``, its rate implicit in the
    friction: :func:`_shaft_friction`; ``stuck`` the stick flags, returned updated); the fork's exact ZOH step
    takes the contact torque's mean over them.
    """
    Xf = X @ AdT
    a_free = ((Xf - X) @ vel) / h
    w_hub = X @ vel if stuck is not None else None
    beta = float(vel @ Bd) / h
    hm = h / micro
    fsum = np.zeros_like(p)
    for _ in range(micro):
        f = np.where(p > half, k * (p - half) + c * v, np.where(p < -half, k * (p + half) + c * v, 0.0))
        fsum = fsum + f
        if friction is None or stuck is None or w_hub is None:
            v = v + hm * ((tau - f) / Jm - a_free - beta * f)
        else:
            v, stuck, w_hub = _shaft_friction(v, w_hub, tau - f, a_free + beta * f, hm, Jm, friction, stuck)
        p = p + hm * v
    return Xf + (fsum / micro)[:, None] * Bd[None, :], p, v, stuck


_DISC: OrderedDict[tuple[bytes, bytes, float], tuple[NDArray[np.float64], NDArray[np.float64]]] = OrderedDict()


def _discretized(A: NDArray[np.float64], B: NDArray[np.float64], h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The fork's ZOH matrices over a sub-step (memoised on the matrices' bytes: the segment fit calls the
    simulation thousands of times per configuration, and the matrix exponential was half its cost)."""
    from smpc.systems import zoh_discretize

    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float).reshape(-1)
    key = (A.tobytes(), B.tobytes(), float(h))
    hit = _DISC.get(key)
    if hit is None:
        Ad, (Bd,) = zoh_discretize(A, [B.reshape(-1, 1)], h)
        hit = (Ad, np.ascontiguousarray(Bd[:, 0]))
        _DISC[key] = hit
        if len(_DISC) > 64:
            _DISC.popitem(last=False)
    else:
        _DISC.move_to_end(key)
    return hit


def two_body_segments(A: NDArray[np.float64], B: NDArray[np.float64], th_row: NDArray[np.float64],
                      wg_row: NDArray[np.float64], vel_row: NDArray[np.float64], tau_sub: NDArray[np.float64],
                      nsub: int, h: float, params: tuple[float, float, float, float], starts: NDArray[np.int64],
                      length: int, x0: NDArray[np.float64], *, backend: str = "numba", jump: bool = True,
                      side: float = 1.0, friction: tuple[float, float, float] | None = None
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Segments of the two-body backlash model.

    Parameters
    ----------
    A, B : (n, n), (n,) arrays
        The fork's (the arm's) continuous model, torque input.
    th_row, wg_row, vel_row : (n,) arrays
        Hub angle, gauge and hub-rate rows of the fork's state.
    tau_sub : (K, nsub) array
        Motor torque on each sub-step of each sample [N m] (gain, limit and delay applied).
    nsub, h : int, float
        Sub-steps per sample and their length [s].
    params : (half_gap [rad], J_m [kg m^2], f_c [Hz], zeta_c)
    starts, length : segment starts and length [samples]
    x0 : (B, n + 2) array
        Fork state, shaft angle relative to the fork [rad] and its rate [rad/s] at each start.
    backend : {"numba", "numpy"}
        The compiled loop (:func:`plants.flexible_arm.gap_kernels.two_body_segments_kernel`) or the numpy
        loop (the reference: every sub-step micro-stepped).
    jump : bool
        numba only: sub-steps whose micro-steps stay in one region (the gap, or contact) by that region's affine
        map, the same recurrence unrolled (:func:`plants.flexible_arm.gap_kernels.shaft_region_tables`); False:
        micro-step every sub-step, as the numpy loop does.
    side : float
        Share of the play the angle sensor reads: 1 on the motor side (the potentiometer reads fork + ``p``), 0 on
        the arm side (the fork alone).
    friction : (tau_c [N m], tau_s [N m], v_s [rad/s]), optional
        Friction on the shaft (a rigid stick of its absolute rate, the Stribeck law of the hub's friction; the
        bristles' pre-sliding is not modelled there): the motor's bearings and brushes sit on the motor side of
        the play, as in the independent arm. Every sub-step is then micro-stepped (``jump`` is not used).

    Returns
    -------
    Y : (B, length, 2) array
        Unscaled sensor outputs (the angle sensor, gauge).
    Xend : (B, n + 2) array
        State after the last sample.
    """
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend: expected 'numba' or 'numpy', got {backend!r}")
    n = A.shape[0]
    half, Jm, fc, zeta = params
    k = Jm * (2.0 * math.pi * fc) ** 2
    c = 2.0 * zeta * math.sqrt(k * Jm)
    Ad, Bd = _discretized(A, B, h)
    Cm = np.column_stack([th_row, wg_row])
    micro = max(1, int(math.ceil(h / SHAFT_STEP - 1e-9)))
    if backend == "numba":
        from plants.flexible_arm.gap_kernels import two_body_segments_kernel

        x0 = np.asarray(x0, dtype=float)
        return two_body_segments_kernel(np.ascontiguousarray(x0[:, :n]), np.ascontiguousarray(x0[:, n]),
                                        np.ascontiguousarray(x0[:, n + 1]), np.ascontiguousarray(Ad.T), Bd,
                                        np.ascontiguousarray(vel_row, dtype=float), Cm,
                                        np.ascontiguousarray(tau_sub, dtype=float), np.asarray(starts, dtype=np.int64),
                                        int(length), float(h), micro, float(half), float(Jm), float(k), float(c),
                                        bool(jump), float(side), friction is not None,
                                        *(friction if friction is not None else (0.0, 0.0, 0.0)), V_STICK)
    idx = starts[:, None] + np.arange(length)[None, :]
    taus = np.transpose(tau_sub[idx], (1, 2, 0))  # (L, nsub, B)
    X = np.asarray(x0[:, :n], dtype=float)
    p, v = np.asarray(x0[:, n], dtype=float), np.asarray(x0[:, n + 1], dtype=float)
    Y = np.empty((starts.size, length, 2))
    AdT = Ad.T
    stuck = np.abs(X @ vel_row + v) < V_STICK if friction is not None else None
    for i in range(length):
        Y[:, i, :] = X @ Cm
        Y[:, i, 0] += side * p
        for j in range(nsub):
            X, p, v, stuck = _step(X, p, v, taus[i, j], AdT, Bd, vel_row, h, micro, half, Jm, k, c, friction, stuck)
    return Y, np.column_stack([X, p, v])
