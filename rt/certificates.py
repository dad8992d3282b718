"""Offline Farkas certificates of the ladder levels of a :class:`smpc.tightened.TightenedQP`.

A level of the ladder is the polyhedron ``A z <= b0 + E x`` (its rows). It has no solution at
the state ``x`` iff some ``y >= 0`` with ``A'y = 0`` has ``y'(b0 + E x) < 0`` (Farkas). Because
the right-hand side is affine in ``x``, one such ``y`` proves the level infeasible on the whole
half-space ``c0 + g'x < 0`` (``c0 = y'b0``, ``g = E'y``): the compiled ladder skips the level's
solve there at the cost of ``nx`` products (``smpc_ctrl.c``, ``cert_proves``). The runtime keeps
the rays its solver finds (``CodegenOptions.certificates``); this module computes a set offline,
compiled into ``problem_data.c``, so that the first infeasible state is already proved too.

Which rays
----------
The set of states where a level is feasible is the projection ``P = {x : exists z, A z <= b0 +
E x}``, a polyhedron whose facets are (up to scale) the extreme rays of ``{y >= 0 : A'y = 0}``.
:func:`learn_certificates` finds the facets that bound ``P`` as seen from an interior point:

1. the interior point ``x_c``: the state of the largest uniform margin ``s`` in
   ``A z - E x + s 1 <= b0`` (an LP; a level with no interior point gets no certificate);
2. the scale of each state component: half the width of ``P`` along it (``2 nx`` LPs; a
   component along which ``P`` is unbounded gets 1);
3. ``rays`` random directions ``d`` (standard normal, scaled, seeded): the LP ``max t`` s.t.
   ``x_c + t d`` in ``P`` stops at a facet, and its optimal multipliers of the rows are a
   certificate ``y`` of every state beyond it (``y'b(x_c + t d)`` is 0 at the optimum and
   falls with ``t``); directions along which ``P`` is unbounded give none;
4. the distinct rays (normalised ``(c0, g)`` to 1e-6) are ranked greedily by how many probe
   states ``x_c + t (1 + u) d`` (``u`` in 0.05, 0.25, 1, 3) each proves that the ones before it
   do not; the first ``max_per_level`` are kept.

Every kept ray is checked as the runtime checks its own: ``y >= 0`` and ``|A'y| <= 1e-9
sum(y |A|)`` per column (HiGHS's vertex duals meet it to ~1e-15).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from smpc.errors import ValidationError
from smpc.tightened import TightenedQP

__all__ = ["LevelCertificates", "learn_certificates", "level_certificates"]

_PROBE_FACTORS = (0.05, 0.25, 1.0, 3.0)
_RAY_TOL = 1e-9


@dataclass(frozen=True)
class LevelCertificates:
    """The certificates of one level, in the form the C ladder tests them.

    Attributes
    ----------
    Y : (k, nc) array
        The rays over all rows of the QP (zero on rows the level does not use), ``sum = 1``.
    c0, sum, mag0 : (k,) arrays
        ``y'b0``, ``sum(y)``, ``y'|b0|`` (the level's ``b0``: ``b0_mean`` for a mean-only level).
    g, magg : (k, nx) arrays
        ``E'y`` and ``|E|'y``.
    probes_proved : float
        Fraction of the probe states (step 4 of the module docstring) the kept rays prove
        (``nan`` when there were none).
    rays_found : int
        Distinct rays before the cap.
    """

    Y: NDArray[np.float64]
    c0: NDArray[np.float64]
    g: NDArray[np.float64]
    sum: NDArray[np.float64]
    mag0: NDArray[np.float64]
    magg: NDArray[np.float64]
    probes_proved: float
    rays_found: int

    @property
    def count(self) -> int:
        """Number of certificates."""
        return int(self.c0.shape[0])

    def proves(self, x: NDArray[np.float64], tol_feas: float = 0.0) -> NDArray[np.bool_]:
        """Which states (rows of ``x``, shape (n, nx)) some certificate proves infeasible, with the C
        test's margin ``tol_feas sum(y) + 1e-9 (mag0 + magg'|x|)``."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        if self.count == 0:
            return np.zeros(X.shape[0], dtype=bool)
        v = self.c0[None, :] + X @ self.g.T
        margin = tol_feas * self.sum[None, :] + 1e-9 * (self.mag0[None, :] + np.abs(X) @ self.magg.T)
        return np.any(v < -margin, axis=1)


def _empty(nc: int, nx: int) -> LevelCertificates:
    z = np.zeros(0)
    return LevelCertificates(np.zeros((0, nc)), z, np.zeros((0, nx)), z.copy(), z.copy(), np.zeros((0, nx)),
                             float("nan"), 0)


def level_certificates(A: NDArray[np.float64], E: NDArray[np.float64], b0: NDArray[np.float64], *,
                       max_count: int, rays: int, seed: int) -> tuple[NDArray[np.float64], float, int]:
    """Certificates of one polyhedron ``A z <= b0 + E x`` (module docstring, steps 1-4).

    Parameters
    ----------
    A : (m, nz) array
    E : (m, nx) array
    b0 : (m,) array
    max_count : int
        At most this many are returned.
    rays : int
        Random directions tried.
    seed : int
        Seed of the directions (``numpy.random.default_rng``).

    Returns
    -------
    Y : (k, m) array
        The kept rays (``sum = 1`` each), best first.
    probes_proved : float
        Fraction of the probe states they prove (nan without probes).
    found : int
        Distinct rays found.
    """
    m, nz = A.shape
    nx = E.shape[1]
    if m == 0 or max_count == 0 or rays == 0 or not np.any(E):
        # no rows, none wanted, or a right-hand side that does not depend on the state (the
        # level is feasible everywhere or nowhere: no half-space of states to prove)
        return np.zeros((0, m)), float("nan"), 0
    M = np.hstack([A, -E])
    free = [(None, None)] * (nz + nx)
    # 1. interior point: max s s.t. A z - E x + s <= b0, s <= 1
    res = linprog(np.r_[np.zeros(nz + nx), -1.0], A_ub=np.hstack([M, np.ones((m, 1))]), b_ub=b0,
                  bounds=free + [(None, 1.0)], method="highs")
    if res.status != 0 or not res.x[-1] > 0:
        return np.zeros((0, m)), float("nan"), 0
    xc = res.x[nz:nz + nx]
    # 2. scale per component
    half = np.ones(nx)
    for i in range(nx):
        c = np.zeros(nz + nx)
        c[nz + i] = 1.0
        lo = linprog(c, A_ub=M, b_ub=b0, bounds=free, method="highs")
        hi = linprog(-c, A_ub=M, b_ub=b0, bounds=free, method="highs")
        if lo.status == 0 and hi.status == 0 and -hi.fun - lo.fun > 0:
            half[i] = 0.5 * (-hi.fun - lo.fun)
    # 3. rays from xc
    rng = np.random.default_rng(seed)
    bc = b0 + E @ xc
    found: dict[tuple[float, ...], NDArray[np.float64]] = {}
    probes: list[NDArray[np.float64]] = []
    for _ in range(rays):
        d = rng.normal(size=(nx,))  # size as a tuple (same draws): numpy's stubs read an int size from .shape as a scalar draw
        d *= half / max(float(np.linalg.norm(d)), 1e-300)
        r = linprog(np.r_[np.zeros(nz), -1.0], A_ub=np.hstack([A, -(E @ d)[:, None]]), b_ub=bc,
                    bounds=[(None, None)] * nz + [(0.0, None)], method="highs")
        if r.status != 0:
            continue
        y = -np.asarray(r.ineqlin.marginals, dtype=float)
        y[y < 0.0] = 0.0
        s = float(y.sum())
        if not s > 0.0:
            continue
        y /= s
        if np.any(np.abs(A.T @ y) > _RAY_TOL * (np.abs(A).T @ y)):
            continue
        cg = np.r_[y @ b0, E.T @ y]
        nrm = float(np.linalg.norm(cg))
        if not nrm > 0.0:
            continue
        found.setdefault(tuple(np.round(cg / nrm, 6)), y)
        t = float(r.x[-1])
        probes += [xc + t * (1.0 + u) * d for u in _PROBE_FACTORS]
    if not found:
        return np.zeros((0, m)), float("nan"), 0
    Y = np.array(list(found.values()))
    P = np.array(probes)
    cov = (b0[None, :] + P @ E.T) @ Y.T < -_RAY_TOL  # (probes, rays)
    left = np.ones(P.shape[0], dtype=bool)
    order: list[int] = []
    while len(order) < min(max_count, Y.shape[0]):
        gains = (cov & left[:, None]).sum(axis=0)
        j = int(np.argmax(gains))
        if gains[j] == 0:
            break
        order.append(j)
        left &= ~cov[:, j]
    return Y[order], float(1.0 - left.mean()), len(found)


def learn_certificates(qp: TightenedQP, *, max_per_level: int = 32, rays: int = 128, seed: int = 0
                       ) -> list[LevelCertificates]:
    """Offline certificates of every level of the ladder (module docstring).

    Levels that are never feasible (``qp.never_feasible``, skipped by the ladder) get none, and so
    do levels whose right-hand side does not depend on the state (feasible everywhere or nowhere).

    Parameters
    ----------
    qp : TightenedQP
    max_per_level : int
        Cap per level (0: none).
    rays : int
        Random directions per level.
    seed : int
        Seed of the directions (level ``i`` uses ``seed + i``).

    Returns
    -------
    list of LevelCertificates
        One per level of ``qp.levels``.
    """
    for name, v in (("max_per_level", max_per_level), ("rays", rays)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValidationError(name, f"expected a nonnegative integer, got {v!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValidationError("seed", f"expected an integer, got {seed!r}")
    A_all, E_all = np.asarray(qp.A, dtype=float), np.asarray(qp.E, dtype=float)
    nc, nx = E_all.shape
    out = []
    for i, ((_, mask, mean_only), never) in enumerate(zip(qp.levels, qp.never_feasible)):
        if never or max_per_level == 0:
            out.append(_empty(nc, nx))
            continue
        b0_all = np.asarray(qp.b0_mean if mean_only else qp.b0, dtype=float)
        rows = np.flatnonzero(mask)
        Yl, frac, found = level_certificates(A_all[rows], E_all[rows], b0_all[rows], max_count=max_per_level,
                                             rays=rays, seed=seed + i)
        Y = np.zeros((Yl.shape[0], nc))
        Y[:, rows] = Yl
        out.append(LevelCertificates(Y, Y @ b0_all, Y @ E_all, Y.sum(axis=1), Y @ np.abs(b0_all), Y @ np.abs(E_all),
                                     frac, found))
    return out
