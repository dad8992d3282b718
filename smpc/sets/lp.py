"""The LP layer of :mod:`smpc.sets`: HiGHS through ``highspy``, one solver object per thread, reused.

Every LP of the package goes through :func:`lp_max` (``max c'x s.t. H x <= h``, free variables), so a
benchmark can record or replace them in one place (``experiments/benchmarks/bench_sets.py``); rows are
normalised (:func:`normalise_rows`) and compared with the relative tolerance :func:`slack_tol`.
"""

from __future__ import annotations

import enum
import math
import threading
from dataclasses import dataclass

import highspy
import numpy as np
from numpy.typing import NDArray

from smpc.errors import SMPCError

__all__ = ["HIGHS_OPTIONS", "LPError", "LPOutcome", "LPStatus", "ZERO_ROW", "lp_max", "normalise_rows", "slack_tol"]

#: HiGHS options used for every LP of the package.
HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
#: A row whose norm is below this (relative to the largest row norm of the set) is treated as zero.
ZERO_ROW = 1e-13


class LPError(SMPCError):
    """An LP of :mod:`smpc.sets` ended with a status other than optimal / infeasible / unbounded."""


class LPStatus(enum.StrEnum):
    """How an LP of :mod:`smpc.sets` ended (a ``str``: compares and prints as its value)."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"


@dataclass(frozen=True)
class LPOutcome:
    """One LP's answer: its status, the maximum of ``c'x`` and the maximiser."""

    status: LPStatus
    value: float  # maximum of c'x (nan unless optimal; +inf when unbounded)
    x: NDArray[np.float64] | None

    def __post_init__(self) -> None:  # a status given by its name ("optimal") is the member
        object.__setattr__(self, "status", LPStatus(self.status))


_LOCAL = threading.local()
_HS = highspy.HighsModelStatus


def _highs() -> highspy.Highs:
    """This thread's HiGHS instance (quiet, with the module's tolerances)."""
    hs = getattr(_LOCAL, "highs", None)
    if hs is None:
        hs = highspy.Highs()
        hs.setOptionValue("output_flag", False)
        for k, v in HIGHS_OPTIONS.items():
            hs.setOptionValue(k, v)
        _LOCAL.highs = hs
    return hs


def lp_max(c: NDArray, H: NDArray, h: NDArray) -> LPOutcome:
    """``max c'x  s.t.  H x <= h`` with free variables (HiGHS)."""
    n = c.shape[0]
    m = H.shape[0]
    if m == 0:
        if np.allclose(c, 0.0):
            return LPOutcome(LPStatus.OPTIMAL, 0.0, np.zeros(n))
        return LPOutcome(LPStatus.UNBOUNDED, math.inf, None)
    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_ = n
    lp.num_row_ = m
    lp.col_cost_ = -np.asarray(c, dtype=float)
    lp.col_lower_ = np.full(n, -inf)
    lp.col_upper_ = np.full(n, inf)
    lp.row_lower_ = np.full(m, -inf)
    lp.row_upper_ = np.asarray(h, dtype=float)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.arange(0, m * n + 1, n, dtype=np.int32)
    lp.a_matrix_.index_ = np.tile(np.arange(n, dtype=np.int32), m)
    lp.a_matrix_.value_ = np.ascontiguousarray(H, dtype=float).ravel()
    hs = _highs()
    hs.clearSolver()
    hs.passModel(lp)
    hs.run()
    st = hs.getModelStatus()
    if st == _HS.kUnboundedOrInfeasible:
        # presolve could not tell which: decide without it (as scipy's wrapper does)
        hs.setOptionValue("presolve", "off")
        try:
            hs.run()
        finally:
            hs.setOptionValue("presolve", "choose")
        st = hs.getModelStatus()
    if st == _HS.kOptimal:
        return LPOutcome(LPStatus.OPTIMAL, float(-hs.getInfo().objective_function_value),
                          np.array(hs.getSolution().col_value, dtype=float))
    if st == _HS.kInfeasible:
        return LPOutcome(LPStatus.INFEASIBLE, math.nan, None)
    if st == _HS.kUnbounded:
        return LPOutcome(LPStatus.UNBOUNDED, math.inf, None)
    raise LPError(f"HiGHS failed: model status {hs.modelStatusToString(st)}")


def normalise_rows(H: NDArray, h: NDArray) -> tuple[NDArray, NDArray, bool]:
    """Rows scaled to unit norm; zero rows dropped when trivially true.

    Returns ``(Hn, hn, infeasible)``, ``infeasible`` being true when a zero row
    ``0 x <= h_i`` with ``h_i < 0`` makes the set empty.
    """
    if H.shape[0] == 0:
        return H.copy(), h.copy(), False
    norms = np.linalg.norm(H, axis=1)
    scale = max(float(norms.max()), 1e-300)
    zero = norms <= ZERO_ROW * scale
    infeasible = bool(np.any(h[zero] < 0.0))
    keep = ~zero
    Hn = H[keep] / norms[keep, None]
    hn = h[keep] / norms[keep]
    return Hn, hn, infeasible


def slack_tol(b: NDArray | float, tol: float) -> NDArray | float:
    """Relative tolerance on a normalised row: ``tol * max(1, |b|)``."""
    return tol * np.maximum(1.0, np.abs(b))
