"""Compiled segment recurrences of the gap diagnosis's nonlinear candidates.

The multiple-shooting fit (:mod:`smpc.gap.prediction`) simulates a batch of short segments thousands of
times per candidate, each call small (a few dozen segments of ~100 samples, a 4-6 state model): per-call
overhead, not flops, decides the cost. These numba functions run the numpy recurrences of
:meth:`plants.flexible_arm.gap_effects.ArmGapFamily._stepped_segments` (stick/slip friction with a
Stribeck slip law, the softening family) and :func:`plants.flexible_arm.gap_backlash.two_body_segments`
(the shaft behind a play) one segment at a time, with the same operations in the same order (the numpy
versions stay the references they are tested against). They replace ``jax.lax.scan`` kernels, whose
dispatch and array transfers dominate at this size: per call (12 segments of 100 samples, friction) 0.57 ms
against JAX's 2.6 ms on the quiet machine, 0.34 against 5.75 ms under load
(``experiments/benchmarks/bench_gap_kernels.py`` measures both in one process, interleaved).

Compiled by numba (``nopython``, cached on disk) when installed, plain Python otherwise.
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a core dependency
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

__all__ = ["HAVE_NUMBA", "stepped_segments", "two_body_segments_kernel"]


@njit(cache=True)
def _sign(x):  # noqa: ANN001, ANN202
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True)
def _slip(tau_c, tau_s, v_s, v0, v1):  # noqa: ANN001, ANN202
    """:func:`plants.flexible_arm.gap_effects._slip_level` for scalars."""
    v = 0.5 * (abs(v0) + abs(v1))
    r = v / max(v_s, 1e-12)
    return tau_c + (tau_s - tau_c) * (math.exp(-min(r * r, 700.0)) if v_s > 0.0 else 0.0)


@njit(cache=True)
def _outputs(X, Cm, Y, s, i):  # noqa: ANN001, ANN202
    """``Y[s, i, :] = X @ Cm`` (the two sensor rows at one sample), summed in row order."""
    for q in range(2):
        acc = 0.0
        for r in range(X.size):
            acc += X[r] * Cm[r, q]
        Y[s, i, q] = acc


@njit(cache=True)
def stepped_segments(X0, AdT, Cm, forced, has_forced, Ed, vel, Bd, fr, sp, has_fric, has_soft, starts, length,
                     v_stick):  # noqa: ANN001, ANN201
    """Segments of the sampled model with friction and/or softening, ``nsub`` sub-steps per sample.

    Parameters
    ----------
    X0 : (B, n) array
        State at each segment's start.
    AdT : (n, n) array
        Transposed ZOH state matrix over one sub-step.
    Cm : (n, 2) array
        Output rows (hub angle, gauge) as columns.
    forced : (nsub, K, n) array
        Forced increment of each sub-step of each sample of the log (the delayed, held input terms).
    has_forced : (nsub,) bool array
        Whether sub-step ``j`` has an input term (else ``forced[j]`` is not read).
    Ed, vel, Bd : (n,) arrays
        Softening input vector, hub-rate row, torque input vector over a sub-step.
    fr : (3,) array
        Friction ``(tau_c [N m], tau_s [N m], v_s [rad/s])``.
    sp : (5,) array
        Softening ``(eps, w_ref [m], g1, omega1^2, shape)``.
    has_fric, has_soft : bool
    starts : (B,) int array
        Segment starts [samples].
    length : int
    v_stick : float
        Speed below which a segment starts stuck [rad/s].

    Returns
    -------
    Y : (B, length, 2) array
        Unscaled outputs at each sample (before its sub-steps).
    X : (B, n) array
        State after the last sample.
    """
    Bn, n = X0.shape
    nsub = forced.shape[0]
    Y = np.empty((Bn, length, 2))
    Xe = np.empty((Bn, n))
    tau_c, tau_s, v_s = fr[0], fr[1], fr[2]
    eps, wref, g1, w1sq, shp = sp[0], sp[1], sp[2], sp[3], sp[4]
    b = 0.0
    for r in range(n):
        b += vel[r] * Bd[r]
    X = np.empty(n)
    Xn = np.empty(n)
    for s in range(Bn):
        for r in range(n):
            X[r] = X0[s, r]
        v = 0.0
        for r in range(n):
            v += X[r] * vel[r]
        stuck = abs(v) < v_stick
        for i in range(length):
            k = starts[s] + i
            _outputs(X, Cm, Y, s, i)
            for j in range(nsub):
                for c in range(n):
                    acc = 0.0
                    for r in range(n):
                        acc += X[r] * AdT[r, c]
                    Xn[c] = acc + forced[j, k, c] if has_forced[j] else acc
                if has_soft:
                    d1 = 0.5 * (X[1] + Xn[1])
                    r2 = ((g1 * d1 / wref) ** 2) ** shp
                    gain = w1sq * d1 * eps * r2 / (1.0 + r2)
                    for c in range(n):
                        Xn[c] += gain * Ed[c]
                if has_fric:
                    v_star = 0.0
                    for c in range(n):
                        v_star += Xn[c] * vel[c]
                    hold = v_star / b
                    sgn_prev = _sign(v)
                    crossing = (not stuck) and (_sign(v_star - b * tau_c * sgn_prev) != sgn_prev or sgn_prev == 0.0)
                    sc = stuck or crossing
                    stick = sc and abs(hold) <= tau_s
                    sgn = _sign(hold) if sc else sgn_prev
                    tf = hold if stick else _slip(tau_c, tau_s, v_s, v, v_star - b * tau_c * sgn) * sgn
                    for c in range(n):
                        Xn[c] -= tf * Bd[c]
                    v = v_star - b * tf
                    stuck = stick
                for c in range(n):
                    X[c] = Xn[c]
        for r in range(n):
            Xe[s, r] = X[r]
    return Y, Xe


@njit(cache=True)
def two_body_segments_kernel(X0, p0, v0, AdT, Bd, vel, Cm, tau_sub, starts, length, h, micro, half, Jm, k, c):  # noqa: ANN001, ANN201
    """Segments of the two-body backlash model (:func:`plants.flexible_arm.gap_backlash.two_body_segments`).

    Parameters
    ----------
    X0 : (B, n) array
        Fork state at each start; ``p0``, ``v0`` (B,): shaft angle relative to the fork [rad], its rate [rad/s].
    AdT, Bd : (n, n), (n,) arrays
        The fork's transposed ZOH matrices over a sub-step of ``h`` [s] (contact torque input).
    vel : (n,) array
        Hub-rate row.
    Cm : (n, 2) array
        Output rows (potentiometer on the fork, gauge) as columns; the potentiometer adds ``p``.
    tau_sub : (K, nsub) array
        Motor torque of each sub-step of each sample [N m].
    starts, length : (B,) int array, int
    h : float
        Sub-step [s] of the fork.
    micro : int
        Shaft micro-steps per sub-step (the fork takes the contact torque's mean over them).
    half, Jm, k, c : float
        Half gap [rad], shaft inertia [kg m^2], contact stiffness [N m/rad] and damping [N m s/rad].

    Returns
    -------
    Y : (B, length, 2) array
    Xend : (B, n + 2) array
        Fork state, ``p`` and ``v`` after the last sample.
    """
    Bn, n = X0.shape
    nsub = tau_sub.shape[1]
    Y = np.empty((Bn, length, 2))
    Xe = np.empty((Bn, n + 2))
    beta = 0.0
    for r in range(n):
        beta += vel[r] * Bd[r]
    beta /= h
    hm = h / micro
    X = np.empty(n)
    Xn = np.empty(n)
    for s in range(Bn):
        for r in range(n):
            X[r] = X0[s, r]
        p, v = p0[s], v0[s]
        for i in range(length):
            kk = starts[s] + i
            _outputs(X, Cm, Y, s, i)
            Y[s, i, 0] += p
            for j in range(nsub):
                a_free = 0.0
                for cc in range(n):
                    acc = 0.0
                    for r in range(n):
                        acc += X[r] * AdT[r, cc]
                    Xn[cc] = acc
                    a_free += (acc - X[cc]) * vel[cc]
                a_free /= h
                fsum = 0.0
                for _m in range(micro):
                    if p > half:
                        f = k * (p - half) + c * v
                    elif p < -half:
                        f = k * (p + half) + c * v
                    else:
                        f = 0.0
                    fsum += f
                    v = v + hm * ((tau_sub[kk, j] - f) / Jm - a_free - beta * f)
                    p = p + hm * v
                fm = fsum / micro
                for cc in range(n):
                    Xn[cc] += fm * Bd[cc]
                for cc in range(n):
                    X[cc] = Xn[cc]
        for r in range(n):
            Xe[s, r] = X[r]
        Xe[s, n] = p
        Xe[s, n + 1] = v
    return Y, Xe
