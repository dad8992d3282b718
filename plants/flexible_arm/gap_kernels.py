"""Compiled segment recurrences of the gap diagnosis's nonlinear candidates.

The multiple-shooting fit (:mod:`smpc.gap.prediction`) simulates a batch of short segments thousands of
times per candidate, each call small (a few dozen segments of ~100 samples, a 4-6 state model): per-call
overhead, not flops, decides the cost. These numba functions run the numpy recurrences of
:func:`plants.flexible_arm.gap_segments.stepped_segments_numpy` (stick/slip friction with a
Stribeck slip law, the softening family) and :func:`plants.flexible_arm.gap_backlash.two_body_segments`
(the shaft behind a play) one segment at a time, with the same operations in the same order (the numpy
versions stay the references they are tested against). They replace ``jax.lax.scan`` kernels, whose
dispatch and array transfers dominate at this size: per call (12 segments of 100 samples, friction) 0.57 ms
against JAX's 2.6 ms on the quiet machine, 0.34 against 5.75 ms under load
(``experiments/benchmarks/bench_gap_kernels.py`` measures both in one process, interleaved).

The two-body kernel takes a sub-step in which every shaft micro-step stays in the gap, or every one in
contact, by that region's affine map (:func:`shaft_region_tables`, the micro-step recurrence unrolled: the
same numbers up to rounding) and micro-steps only the sub-steps in which the shaft meets or leaves a
contact; the small helpers are inlined into the loops (a call taking arrays costs numba reference-count
updates per sample). Per call of 70 segments x 250 samples (what the segment-state fit calls most), the
region maps took 3.5 ms against 7.3 ms for micro-stepping every sub-step (``numba_micro`` in the
benchmark), outputs 3.5e-13 of their range from the numpy reference over a rattling play.

Compiled by numba (``nopython``, cached on disk) when installed, plain Python otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray


def _plain_njit(*args: Any, **kwargs: Any) -> Any:
    """``numba.njit``'s stand-in where numba is missing: the function itself, uncompiled."""
    if args and callable(args[0]):
        return args[0]
    return lambda f: f


#: numba's ``njit`` (the kernels are typed by numba from their arguments; the annotations document them)
njit: Callable[..., Any]
try:
    import numba

    njit = numba.njit
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a core dependency
    njit = _plain_njit
    HAVE_NUMBA = False

F64 = NDArray[np.float64]

__all__ = ["HAVE_NUMBA", "input_only_play", "shaft_region_tables", "stepped_segments", "two_body_segments_kernel"]


@njit(cache=True)
def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@njit(cache=True)
def _slip(tau_c: float, tau_s: float, v_s: float, v0: float, v1: float) -> float:
    """:func:`plants.flexible_arm.gap_segments.slip_level` for scalars."""
    v = 0.5 * (abs(v0) + abs(v1))
    r = v / max(v_s, 1e-12)
    return tau_c + (tau_s - tau_c) * (math.exp(-min(r * r, 700.0)) if v_s > 0.0 else 0.0)


@njit(cache=True, inline="always")
def _stick_start(v: float, v_star: float, b: float, tau_c: float, stuck: bool) -> tuple[bool, bool, float]:
    """:func:`plants.flexible_arm.gap_slip.stick_start` for scalars: ``crossing``, ``sc`` (it may stick), the start's
    direction."""
    sgn_prev = _sign(v)
    crossing = (not stuck) and (_sign(v_star - b * tau_c * sgn_prev) != sgn_prev or sgn_prev == 0.0)
    return crossing, stuck or crossing, sgn_prev


@njit(cache=True, inline="always")
def _stick_or_slip(v: float, v_star: float, b: float, hold: float, sc: bool, sgn_prev: float, tau_c: float,
                   tau_s: float, v_s: float) -> tuple[float, bool]:
    """:func:`plants.flexible_arm.gap_slip.stick_or_slip` for scalars: the friction torque and whether it sticks."""
    stick = sc and abs(hold) <= tau_s
    sgn = _sign(hold) if sc else sgn_prev
    tf = hold if stick else _slip(tau_c, tau_s, v_s, v, v_star - b * tau_c * sgn) * sgn
    return tf, stick


@njit(cache=True, inline="always")
def _outputs(X: F64, Cm: F64, Y: F64, s: int, i: int) -> None:
    """``Y[s, i, :] = X @ Cm`` (the two sensor rows at one sample), summed in row order."""
    for q in range(2):
        acc = 0.0
        for r in range(X.size):
            acc += X[r] * Cm[r, q]
        Y[s, i, q] = acc


@njit(cache=True)
def stepped_segments(X0: F64, AdT: F64, Cm: F64, forced: F64, has_forced: NDArray[np.bool_], Ed: F64, vel: F64,
                     Bd: F64, fr: F64, sp: F64, has_fric: bool, has_soft: bool, starts: NDArray[np.int64],
                     length: int, v_stick: float) -> tuple[F64, F64]:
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
    fr : (6,) array
        Friction ``(tau_c [N m], tau_s [N m], v_s [rad/s], k_b [N m/rad], c_b [N m s/rad], h [s])``: with a
        bristle stiffness ``k_b > 0`` the hub sticks elastically (pre-sliding, see
        :func:`plants.flexible_arm.gap_segments.stepped_segments_numpy`), ``h`` the sub-step.
    sp : (6,) array
        Softening ``(eps, w_ref [m], g1, omega1^2, shape, knee)``.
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
    tau_c, tau_s, v_s, kb, cb, h = fr[0], fr[1], fr[2], fr[3], fr[4], fr[5]
    keff = kb * h + cb
    eps, wref, g1, w1sq, shp, knee = sp[0], sp[1], sp[2], sp[3], sp[4], sp[5]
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
        fresh = True
        zb = 0.0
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
                    if knee == 1.0:
                        gain = w1sq * d1 * eps * r2 / (1.0 + r2)
                    else:
                        gain = w1sq * d1 * eps * r2 / (1.0 + r2 ** knee) ** (1.0 / knee)
                    for c in range(n):
                        Xn[c] += gain * Ed[c]
                if has_fric:
                    v_star = 0.0
                    for c in range(n):
                        v_star += Xn[c] * vel[c]
                    hold = v_star / b
                    crossing, sc, sgn_prev = _stick_start(v, v_star, b, tau_c, stuck)
                    if kb > 0.0:
                        if fresh and stuck:  # bristles carrying the static torque at rest
                            zb = max(-tau_s, min(tau_s, (v_star - v) / b)) / kb
                        elif crossing:  # bristles loaded with the slip torque at the stop
                            zb = _slip(tau_c, tau_s, v_s, v, 0.0) * sgn_prev / kb
                        hold = (kb * zb + keff * v_star) / (1.0 + b * keff)
                    tf, stick = _stick_or_slip(v, v_star, b, hold, sc, sgn_prev, tau_c, tau_s, v_s)
                    for c in range(n):
                        Xn[c] -= tf * Bd[c]
                    v = v_star - b * tf
                    if kb > 0.0 and stick:
                        zb += h * v
                    stuck = stick
                    fresh = False
                for c in range(n):
                    X[c] = Xn[c]
        for r in range(n):
            Xe[s, r] = X[r]
    return Y, Xe


@njit(cache=True)
def input_only_play(af: F64, half: float, Jm: float, hf: float, per_sample: int) -> tuple[F64, F64]:
    """The input-only backlash (the rig's shaft in the gap, :meth:`plants.flexible_arm.rig.VirtualRig._backlash_step`)
    on a fine grid: the shaft (inertia ``Jm``) crosses the play of half width ``half`` under the torque ``af[i]``
    held over each fine step ``hf`` and stops plastically at its sides, where the torque passes to the fork.

    Returns
    -------
    trans : (M,) array
        Torque reaching the fork on each fine step [N m].
    play : (M // per_sample,) array
        Shaft angle relative to the fork at each sample's start [rad].
    """
    trans = np.empty_like(af)
    play = np.empty(af.size // per_sample)
    p, v = 0.0, 0.0
    for i in range(af.size):
        if i % per_sample == 0:
            play[i // per_sample] = p
        tau = af[i]
        if (p >= half and tau > 0) or (p <= -half and tau < 0):
            v = 0.0
            trans[i] = tau
            continue
        acc = tau / Jm
        p = p + v * hf + 0.5 * acc * hf * hf
        v = v + acc * hf
        trans[i] = 0.0
        if p >= half:
            p, v = half, 0.0
        elif p <= -half:
            p, v = -half, 0.0
    return trans, play


@njit(cache=True)
def shaft_region_tables(hm: float, micro: int, k: float, c: float, kappa: float) -> tuple[F64, F64, F64]:
    """Affine maps of the shaft's micro-steps while it stays in one region (in the gap, or in contact).

    One micro-step of the shaft (semi-implicit Euler, :func:`two_body_segments_kernel`) is, with the
    penetration ``d = p -+ half`` (``d = p`` in the gap), the contact torque ``f = k d + c v`` (0 in the gap)
    and the sub-step's constant drive ``g = tau / J_m - a_free``::

        v <- v + hm (g - kappa f),    d <- d + hm v,    kappa = 1 / J_m + beta,

    linear in ``(d0, v0, g)`` as long as the region does not change. Row ``m`` of ``D[r]`` gives ``d`` after
    ``m`` micro-steps, ``V[r]`` the rate after all ``micro``, ``F[r]`` the sum of the contact torques over
    them; ``r = 0`` the gap, ``r = 1`` contact (either side).

    Returns
    -------
    D : (2, micro + 1, 3) array
    V, F : (2, 3) arrays
    """
    D = np.zeros((2, micro + 1, 3))
    V = np.zeros((2, 3))
    F = np.zeros((2, 3))
    for r in range(2):
        kr = k if r == 1 else 0.0
        cr = c if r == 1 else 0.0
        sd0, sd1, sd2 = 1.0, 0.0, 0.0  # d as a function of (d0, v0, g)
        sv0, sv1, sv2 = 0.0, 1.0, 0.0  # v
        f0 = f1 = f2 = 0.0
        D[r, 0, 0] = 1.0
        for m in range(micro):
            q0, q1, q2 = kr * sd0 + cr * sv0, kr * sd1 + cr * sv1, kr * sd2 + cr * sv2
            f0 += q0
            f1 += q1
            f2 += q2
            sv0, sv1, sv2 = sv0 - hm * kappa * q0, sv1 - hm * kappa * q1, sv2 + hm * (1.0 - kappa * q2)
            sd0, sd1, sd2 = sd0 + hm * sv0, sd1 + hm * sv1, sd2 + hm * sv2
            D[r, m + 1, 0], D[r, m + 1, 1], D[r, m + 1, 2] = sd0, sd1, sd2
        V[r, 0], V[r, 1], V[r, 2] = sv0, sv1, sv2
        F[r, 0], F[r, 1], F[r, 2] = f0, f1, f2
    return D, V, F


@njit(cache=True, inline="always")
def _shaft_jump(D: F64, V: F64, F: F64, o: float, half: float, micro: int, d0: float, v: float, g: float
                ) -> tuple[bool, float, float, float]:
    """The sub-step's shaft state ``(p, v)`` and mean contact torque by the region's affine map, when every
    micro-step's angle stays in the region the shaft starts in (offset ``o``: +-half in contact, 0 in the
    gap); else ``ok`` is False and nothing is decided (the caller micro-steps)."""
    r = 0 if o == 0.0 else 1
    for m in range(1, micro):
        pm = D[r, m, 0] * d0 + D[r, m, 1] * v + D[r, m, 2] * g + o
        if r == 0:
            if pm > half or pm < -half:
                return False, 0.0, 0.0, 0.0
        elif o > 0.0:
            if not pm > half:
                return False, 0.0, 0.0, 0.0
        elif not pm < -half:
            return False, 0.0, 0.0, 0.0
    p_new = D[r, micro, 0] * d0 + D[r, micro, 1] * v + D[r, micro, 2] * g + o
    v_new = V[r, 0] * d0 + V[r, 1] * v + V[r, 2] * g
    fm = (F[r, 0] * d0 + F[r, 1] * v + F[r, 2] * g) / micro
    return True, p_new, v_new, fm


@njit(cache=True, inline="always")
def _contact(p: float, v: float, half: float, k: float, c: float) -> float:
    """The contact torque of the play [N m] at the shaft's angle ``p`` and rate ``v`` relative to the fork."""
    if p > half:
        return k * (p - half) + c * v
    if p < -half:
        return k * (p + half) + c * v
    return 0.0


@njit(cache=True, inline="always")
def _shaft_friction_step(v: float, w_hub: float, drive: float, a_fork: float, hm: float, Jm: float, tau_c: float,
                         tau_s: float, v_s: float, stuck: bool) -> tuple[float, bool, float]:
    """One micro-step of the shaft's rate with friction on it (the rigid stick of :func:`stepped_segments`, implicit
    in the end rate): ``v`` relative to the fork, ``w_hub`` the fork's hub rate [rad/s], ``drive`` the motor torque
    less the contact torque [N m], ``a_fork`` the fork's hub acceleration [rad/s^2]. Returns the new ``v``, whether
    the shaft sticks and the fork's hub rate at the end of the micro-step."""
    b = hm / Jm
    w = w_hub + v
    w_star = w + b * drive
    _, sc, sgn_prev = _stick_start(w, w_star, b, tau_c, stuck)
    tf, stick = _stick_or_slip(w, w_star, b, w_star / b, sc, sgn_prev, tau_c, tau_s, v_s)
    w_hub_new = w_hub + hm * a_fork
    return w_star - b * tf - w_hub_new, stick, w_hub_new


@njit(cache=True)
def two_body_segments_kernel(X0: F64, p0: F64, v0: F64, AdT: F64, Bd: F64, vel: F64, Cm: F64, tau_sub: F64,
                             starts: NDArray[np.int64], length: int, h: float, micro: int, half: float, Jm: float,
                             k: float, c: float, jump: bool = True, side: float = 1.0, has_fric: bool = False,
                             tau_c: float = 0.0, tau_s: float = 0.0, v_s: float = 0.0,
                             v_stick: float = 1e-4) -> tuple[F64, F64]:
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
        Output rows (potentiometer on the fork, gauge) as columns; the potentiometer adds ``side * p`` (``side``:
        the share of the play the angle sensor sees, 1 on the motor side, 0 on the arm side).
    tau_sub : (K, nsub) array
        Motor torque of each sub-step of each sample [N m].
    starts, length : (B,) int array, int
    h : float
        Sub-step [s] of the fork.
    micro : int
        Shaft micro-steps per sub-step (the fork takes the contact torque's mean over them).
    half, Jm, k, c : float
        Half gap [rad], shaft inertia [kg m^2], contact stiffness [N m/rad] and damping [N m s/rad].
    jump : bool
        Take a sub-step whose micro-steps all stay in the gap or all in contact by the region's affine map
        (:func:`shaft_region_tables`: the same recurrence unrolled, equal up to rounding), micro-stepping only
        the sub-steps in which the shaft meets or leaves the contact. False: micro-step every sub-step.
    has_fric, tau_c, tau_s, v_s, v_stick : bool, float
        Friction on the shaft (the motor's bearings and brushes, where the independent arm has it): a rigid stick
        of the shaft's absolute rate (fork hub rate + ``v``), implicit per micro-step as the hub's friction of
        :func:`stepped_segments` is per sub-step, with the Coulomb and breakaway torques ``tau_c``, ``tau_s``
        [N m] and the Stribeck velocity ``v_s`` [rad/s]; a segment starting slower than ``v_stick`` [rad/s] may
        stick at once. With friction every sub-step is micro-stepped (``jump`` is not used).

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
    D, V, F = shaft_region_tables(hm, micro, k, c, 1.0 / Jm + beta)
    X = np.empty(n)
    Xn = np.empty(n)
    for s in range(Bn):
        for r in range(n):
            X[r] = X0[s, r]
        p, v = p0[s], v0[s]
        stuck = False
        if has_fric:
            w0 = 0.0
            for r in range(n):
                w0 += X[r] * vel[r]
            stuck = abs(w0 + v) < v_stick
        for i in range(length):
            kk = starts[s] + i
            _outputs(X, Cm, Y, s, i)
            Y[s, i, 0] += side * p
            for j in range(nsub):
                a_free = 0.0
                for cc in range(n):
                    acc = 0.0
                    for r in range(n):
                        acc += X[r] * AdT[r, cc]
                    Xn[cc] = acc
                    a_free += (acc - X[cc]) * vel[cc]
                a_free /= h
                ok = False
                if has_fric:
                    w_hub = 0.0
                    for cc in range(n):
                        w_hub += X[cc] * vel[cc]
                    fsum = 0.0
                    for _m in range(micro):
                        f = _contact(p, v, half, k, c)
                        fsum += f
                        v, stuck, w_hub = _shaft_friction_step(v, w_hub, tau_sub[kk, j] - f, a_free + beta * f, hm, Jm,
                                                               tau_c, tau_s, v_s, stuck)
                        p = p + hm * v
                    fm = fsum / micro
                    ok = True
                elif jump:
                    o = half if p > half else (-half if p < -half else 0.0)
                    ok, pj, vj, fm = _shaft_jump(D, V, F, o, half, micro, p - o, v, tau_sub[kk, j] / Jm - a_free)
                    if ok:
                        p, v = pj, vj
                if not ok:
                    fsum = 0.0
                    for _m in range(micro):
                        f = _contact(p, v, half, k, c)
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
