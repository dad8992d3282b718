"""The constraint rows of one P4 level, without cvxpy: what a structure-exploiting solver reads.

Every chance, terminal and mean constraint of a level (thesis 6.5; :mod:`smpc.sdp.p4`) is a row

    ``c' z(i) + kappa c' Cov(z(i)) c <= rhs``

on the mean ``z(i)`` of the state ``x(i)`` (``kind = STATE``, ``i = 1..N``) or the input ``u(i)``
(``kind = INPUT``, ``i = 0..N-1``) in P4's scaled coordinates, where ``Cov(x(i)) = X(i)`` and
``Cov(u(i)) = U(i) = K(i) X(i) K(i)'``. ``kappa`` is the slope of the linearised Cantelli bound
(6.15); it is 0 where the covariance is data (``X(1) = F W F' + eta I``, ``U(0) = 0``: the exact
form (6.14) or the linearised one is then a shift of ``rhs``) and for mean-only rows (p = 1,
levels P3'' and below). Terminal rows (6.4) are ``STATE`` rows at ``i = N`` with the terminal
set's facets as ``c``, slopes and bounds from :meth:`~smpc.sdp.scaled.ScaledP4.terminal_rows`, i.e. per
``P4Data.terminal_form`` (``"union"``: ``p_xf / f`` per facet; ``"facet"``: ``p_xf`` per facet;
``"mean"``: ``Hf xbar(N) <= hf``, kappa = 0); the rows whose covariance is data follow
``P4Data.first_stage`` through :meth:`~smpc.sdp.scaled.ScaledP4.kappas` (``"exact"``: (6.14); ``"linearised"``:
(6.15) with the data ``X(1)``, ``U(0) = 0``), as right-hand sides.

The stability constraint (6.33) is not a row: it is the quadratic ``Vm(plan) <= bound``
(flag ``stability``), handled by the solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.sdp.problem import Level
from smpc.sdp.scaled import ScaledP4

__all__ = ["INPUT", "STATE", "LevelRows", "level_rows"]

STATE = 0  #: a row on x(i)
INPUT = 1  #: a row on u(i)


@dataclass(frozen=True, eq=False)
class LevelRows:
    """The rows of one level (scaled coordinates).

    Attributes
    ----------
    kind : (nr,) int array
        :data:`STATE` or :data:`INPUT`.
    stage : (nr,) int array
        ``i`` of the row (``1..N`` for states, ``0..N-1`` for inputs).
    block : (nr,) int array
        Index of the row within its family (state rows, input rows, terminal rows) at its
        stage: ``(family, stage, block)`` names a row across samples (the warm start shifts it).
    family : (nr,) int array
        0 state chance rows, 1 input chance rows, 2 terminal rows.
    coef : (nr, max(n, m)) array
        ``c`` (padded with zeros).
    kappa : (nr,) array
        Slope of the covariance term (0: mean-only or covariance data).
    rhs : (nr,) array
    stability : bool
        The level has the stability constraint (6.33).
    """

    kind: NDArray[np.int64]
    stage: NDArray[np.int64]
    block: NDArray[np.int64]
    family: NDArray[np.int64]
    coef: NDArray[np.float64]
    kappa: NDArray[np.float64]
    rhs: NDArray[np.float64]
    stability: bool

    @property
    def size(self) -> int:
        return int(self.kind.size)


def level_rows(problem: ScaledP4, level: Level, px: ArrayLike, pu: ArrayLike) -> LevelRows:
    """The rows of ``level`` of a scaled P4 (:class:`~smpc.sdp.scaled.ScaledP4`) for probabilities ``px``, ``pu``.

    Mirrors the constraints :class:`smpc.sdp.cvxpy_levels.CvxpyLevels` writes for the level (same scaled
    matrices, the same (6.15) slopes and bounds from :meth:`ScaledP4.kappas` and :meth:`ScaledP4.terminal_rows`).
    """
    d = problem.data
    n, m, N = d.n, d.m, d.N
    p = max(n, m)
    vals = problem.kappas(px, pu)
    Bx, Cu = problem.Bxs, problem.Cus
    r, s = Bx.shape[0], Cu.shape[0]
    blocks: list[tuple[int, NDArray[np.int64], int, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]] = []

    def add(kind: int, stages: ArrayLike, family: int, C: NDArray[np.float64], kappa: ArrayLike, rhs: ArrayLike) -> None:
        """The rows ``C`` at each of ``stages`` (the same slopes and bounds at every stage)."""
        st = np.atleast_1d(np.asarray(stages, dtype=np.int64))
        k = C.shape[0]
        blocks.append((kind, st, family, C, np.broadcast_to(np.asarray(kappa, dtype=float), (k,)),
                       np.broadcast_to(np.asarray(rhs, dtype=float), (k,))))

    if level in (Level.P3, Level.P3p):
        if r:
            add(STATE, 1, 0, Bx, 0.0, vals["rx1"])  # X(1) is data: (6.14) or (6.15) per first_stage
            add(STATE, np.arange(2, N + 1), 0, Bx, vals["kx"], vals["rx"])
        if s:
            add(INPUT, 0, 1, Cu, 0.0, vals["ru0"])  # U(0) = 0: umax (exact) or (1 - eps/2) umax
            add(INPUT, np.arange(1, N), 1, Cu, vals["ku"], vals["ru"])
        term = problem.terminal_rows() if level is Level.P3 else None
        if term is not None:
            assert problem.Hfs is not None, "terminal rows exist exactly when the terminal set Hf (scaled: Hfs) does"
            add(STATE, N, 2, problem.Hfs, *term)
    else:
        if level is Level.P3pp and r:
            add(STATE, np.arange(1, N + 1), 0, Bx, 0.0, d.xmax)
        if level in (Level.P3pp, Level.P3ppp) and s:
            add(INPUT, np.arange(N), 1, Cu, 0.0, d.umax)
        elif level is Level.P3iv and s:
            add(INPUT, 0, 1, Cu, 0.0, d.umax)
    parts: dict[str, list[NDArray[Any]]] = {k: [] for k in ("kind", "stage", "block", "family", "coef", "kappa", "rhs")}
    for kind, st, family, C, kap, rh in blocks:
        k, ns = C.shape[0], st.size
        parts["kind"].append(np.full(k * ns, kind, dtype=np.int64))
        parts["stage"].append(np.repeat(st, k))
        parts["block"].append(np.tile(np.arange(k, dtype=np.int64), ns))
        parts["family"].append(np.full(k * ns, family, dtype=np.int64))
        coef = np.zeros((k, p))
        coef[:, : C.shape[1]] = C
        parts["coef"].append(np.tile(coef, (ns, 1)))
        parts["kappa"].append(np.tile(kap, ns))
        parts["rhs"].append(np.tile(rh, ns))
    if not blocks:
        e = np.zeros(0, dtype=np.int64)
        return LevelRows(e, e, e, e, np.zeros((0, p)), np.zeros(0), np.zeros(0), bool(d.stability))
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return LevelRows(cat["kind"], cat["stage"], cat["block"], cat["family"], cat["coef"], cat["kappa"], cat["rhs"],
                     bool(d.stability))
