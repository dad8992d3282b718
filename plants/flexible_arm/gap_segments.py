"""The numpy segment simulators of the arm's gap family: the references the compiled kernels are tested against.

:func:`stepped_segments_numpy` steps segments sample by sample with friction and softening (the recurrence
:func:`plants.flexible_arm.gap_kernels.stepped_segments` compiles and
:func:`plants.flexible_arm.gap_kernels_jax.stepped_segments_jax` scans); :func:`linear_segment_tables` and
:func:`linear_segments` give a linear configuration's segments in closed form; :func:`slip_level` is the
slip law both recurrences share.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.gap_segment_config import SegmentConfig
from plants.flexible_arm.gap_slip import V_STICK, slip_level, stick_or_slip, stick_start
from smpc.errors import ValidationError

__all__ = ["V_STICK", "LinearTables", "slip_level", "stepped_segments_numpy", "linear_segment_tables",
           "linear_segments"]

#: The closed form's tables of one configuration and length: ``C Ad^i`` as (n, 2L), ``Ad^L``, and per input
#: term the Toeplitz matrix (L, 2L) of its Markov parameters and ``Ad^(L-1-l) b`` (L, n).
LinearTables = tuple[NDArray[np.float64], NDArray[np.float64], list[NDArray[np.float64]], list[NDArray[np.float64]]]


def stepped_segments_numpy(c: SegmentConfig, Bd: NDArray[np.float64], AdT: NDArray[np.float64],
                           F: NDArray[np.float64], has_f: NDArray[np.bool_], Ed: NDArray[np.float64] | None,
                           fric: Any, soft: Any, starts: NDArray[np.int64], length: int, X: NDArray[np.float64],
                           h: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Segments stepped sample by sample, with friction and softening when present; ``F`` (nsub, K, n), ``has_f``:
    the forced increments of :meth:`plants.flexible_arm.gap_family.ArmGapFamily._forced_increments` (one gather
    per sub-step); ``h`` the sub-step [s].

    Friction: each sub-step first propagates the state without it (rate ``v*`` at its end); the torque that
    stops the hub within the sub-step is ``v* / b`` (``b``: the end rate per unit friction torque). A
    stuck hub, or one whose Coulomb torque would reverse it within the sub-step, sticks while that
    torque is within ``tau_s``, else slips with the slip law. With pre-sliding (a bristle stiffness
    ``k_b = tau_s / presliding``, damping ``c_b``) the hub sticks elastically: the bristles deflect by
    ``z_b`` (loaded with the static torque at a segment start at rest, with the slip torque when the hub
    stops) and hold it with ``k_b z_b + c_b z_b'``, implicit in the sub-step's end rate,
    ``(k_b z_b + (k_b h + c_b) v*) / (1 + b (k_b h + c_b))``, until that torque exceeds ``tau_s``
    (breakaway). It tends to the rigid stick as ``presliding -> 0``: the LuGre model's pre-sliding and
    frictional memory in the stick/slip form (Dupont et al.'s elasto-plastic model, with a linear
    bristle up to breakaway)."""
    Bn = starts.size
    Y = np.empty((Bn, length, 2))
    Cm = np.column_stack([c.th_row, c.wg_row])  # (n, 2)
    vel = c.vel_row
    nsub = F.shape[0]
    if soft is not None:
        eps, wref, g1, w1sq, _, shp, knee = soft
        if Ed is None:
            raise ValidationError("Ed", "the softening's input vector is required with softening, got None")
        e_soft = Ed
    if fric is not None:
        tau_c, tau_s, v_s, kb, cb = fric
        b = float(vel @ Bd)
        keff = kb * h + cb
        v = X @ vel
        stuck = np.abs(v) < V_STICK
        zb = np.zeros(Bn)
        fresh = True
    for i in range(length):
        k = starts + i
        Y[:, i, :] = X @ Cm
        for j in range(nsub):
            Xn = X @ AdT
            if has_f[j]:
                Xn += F[j][k]
            if soft is not None:
                d1 = 0.5 * (X[:, 1] + Xn[:, 1])  # midpoint of the linear step: second order
                r2 = ((g1 * d1 / wref) ** 2) ** shp
                Xn += (w1sq * d1 * eps * r2 / (1.0 + r2 ** knee) ** (1.0 / knee))[:, None] * e_soft[None, :]
            if fric is not None:
                v_star = Xn @ vel
                hold = v_star / b
                crossing, sc, sgn_prev = stick_start(np, v, v_star, b, tau_c, stuck)
                if kb > 0:  # elastic stick: the bristles' torque k_b z_b + c_b z_b', implicit in the end rate
                    if fresh:
                        zb = np.where(stuck, np.clip((v_star - v) / b, -tau_s, tau_s) / kb, zb)
                    zb = np.where(crossing, slip_level(np, tau_c, tau_s, v_s, v, 0.0) * sgn_prev / kb, zb)
                    hold = (kb * zb + keff * v_star) / (1.0 + b * keff)
                tf, stick = stick_or_slip(np, v, v_star, b, hold, sc, sgn_prev, tau_c, tau_s, v_s)
                Xn -= tf[:, None] * Bd[None, :]
                v = v_star - b * tf
                if kb > 0:
                    zb = np.where(stick, zb + h * v, zb)
                stuck = stick
                fresh = False
            X = Xn
    return Y, X


def linear_segment_tables(c: SegmentConfig, Ad: NDArray[np.float64], vecs: Sequence[NDArray[np.float64]],
                          length: int) -> LinearTables:
    """The closed form's tables (:data:`LinearTables`) of a linear configuration over ``length`` samples, one per
    input vector ``vecs`` (``b_t``, (n,)); see :func:`linear_segments`."""
    L = int(length)
    n = c.n
    C = np.vstack([c.th_row, c.wg_row])  # (2, n)
    pw = np.empty((L + 1, n, n))  # Ad^0 .. Ad^L
    pw[0] = np.eye(n)
    for i in range(1, L + 1):
        pw[i] = Ad @ pw[i - 1]
    CA = np.einsum("pn,inm->ipm", C, pw[:L])  # (L, 2, n)
    CAm = np.ascontiguousarray(CA.transpose(2, 0, 1).reshape(n, 2 * L))  # x0 -> (i, p)
    AL = pw[L]
    toe, ends = [], []
    ii, ll = np.meshgrid(np.arange(L), np.arange(L), indexing="ij")
    lag = ii - 1 - ll
    for vec in vecs:
        mk = CA @ vec  # (L, 2): C Ad^j b
        T = np.where((lag >= 0)[:, :, None], mk[np.clip(lag, 0, L - 1)], 0.0)  # (i, l, p)
        toe.append(np.ascontiguousarray(T.transpose(1, 0, 2).reshape(L, 2 * L)))  # a(l) -> (i, p)
        ends.append(np.einsum("inm,m->in", pw[L - 1::-1][:L], vec))  # (L, n): Ad^(L-1-l) b
    return CAm, AL, toe, ends


def linear_segments(tables: LinearTables, terms: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
                    starts: NDArray[np.int64], length: int, X0: NDArray[np.float64]
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Segments of a linear configuration in closed form (one sub-step per sample).

    ``x(i) = Ad^i x0 + sum_{l<i} Ad^(i-1-l) sum_t b_t a_t(k+l)``, so the outputs are
    ``C Ad^i x0`` (observability powers) plus a Toeplitz product of each input term with its
    Markov parameters ``C Ad^j b_t``; the end state uses ``Ad^L`` and ``Ad^(L-1-l) b_t``. Equal
    to the sample-by-sample recurrence of :func:`stepped_segments_numpy` up to rounding (tested).

    Parameters
    ----------
    tables : LinearTables
        :func:`linear_segment_tables` of the configuration for the vectors of ``terms``.
    terms : sequence of (ndarray (n,), ndarray (K,))
        Input terms: vector ``b_t`` and the log's input sequence ``a_t``.
    starts : ndarray of int, (B,)
        Segment start samples.
    length : int
        Samples per segment.
    X0 : ndarray, (B, n)
        Initial states.

    Returns
    -------
    Y : (B, length, 2) array
        Unscaled sensor outputs (theta, w_gauge).
    X : (B, n) array
        State after the last sample's step.
    """
    L = int(length)
    CAm, AL, toe, ends = tables
    # the forced response depends on the segment start only: computed once per distinct start
    # (callers tile the starts for finite-difference perturbations of the initial state)
    us, inv = np.unique(starts, return_inverse=True)
    idx = us[:, None] + np.arange(L)[None, :]
    Yf = np.zeros((us.size, 2 * L))
    Xf = np.zeros((us.size, X0.shape[1]))
    for (_vec, arr), T, E in zip(terms, toe, ends):
        Ub = arr[idx]  # (S, L)
        Yf += Ub @ T
        Xf += Ub @ E
    Y = (X0 @ CAm + Yf[inv]).reshape(-1, L, 2)
    Xe = X0 @ AL.T + Xf[inv]
    return Y, Xe
