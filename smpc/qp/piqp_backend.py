"""The PIQP backend of :mod:`smpc.qp.backends` (registered there as ``"piqp"``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.qp.interface import QPBackend, QPData, RawResult

__all__ = ["PIQPBackend"]


class PIQPBackend(QPBackend):
    """PIQP's dense solver ``piqp.DenseSolver``: ``setup(P, c, A, b, G, h_l, h_u, x_l, x_u)`` once, then ``update``.

    Default settings (tighter than PIQP's own ``eps_abs = 1e-8``, ``eps_rel = 1e-9``,
    see "Tolerances" in the module docstring): ``eps_abs = eps_rel = 1e-12``,
    ``eps_duality_gap_abs = 1e-12``, ``eps_duality_gap_rel = 1e-14``,
    ``eps_primal_inf = 1e-6`` (PIQP's 1e-4 missed one infeasible Comparison 2
    QP in 3000, running into ``max_iter`` instead; 1e-6 classified all 3000 as
    DAQP and Clarabel did, at about 9 instead of 4 iterations per infeasible
    QP), ``verbose = False``.
    """

    name = "piqp"
    module = "piqp"
    install_hint = "pip install piqp"
    DEFAULTS = {"verbose": False, "eps_abs": 1e-12, "eps_rel": 1e-12, "eps_duality_gap_abs": 1e-12,
                "eps_duality_gap_rel": 1e-14, "eps_primal_inf": 1e-6}
    STATUS_MAP = {
        "PIQP_SOLVED": SolverStatus.OPTIMAL,
        "PIQP_PRIMAL_INFEASIBLE": SolverStatus.INFEASIBLE,
        "PIQP_MAX_ITER_REACHED": SolverStatus.MAX_ITERATIONS,
        "PIQP_DUAL_INFEASIBLE": SolverStatus.ERROR,    # unbounded: impossible with H > 0
        "PIQP_NUMERICS": SolverStatus.ERROR,
        "PIQP_UNSOLVED": SolverStatus.ERROR,
        "PIQP_INVALID_SETTINGS": SolverStatus.ERROR,
    }

    def _setup(self, d: QPData) -> None:
        import piqp

        s = piqp.DenseSolver()
        self._apply_settings(s.settings)
        k = d.A.shape[0]
        s.setup(np.asfortranarray(d.H), d.f, None, None,
                np.asfortranarray(d.A) if k else None, d.l if k else None, d.u if k else None,
                d.lb if d.has_bounds else None, d.ub if d.has_bounds else None)
        self._solver = s

    def _update(self, d: QPData) -> None:
        k = d.A.shape[0]
        kw: dict[str, Any] = {"c": d.f}
        if k:
            kw.update(h_l=d.l, h_u=d.u)
        if d.has_bounds:
            kw.update(x_l=d.lb, x_u=d.ub)
        self._solver.update(**kw)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        status = self._solver.solve()
        r = self._solver.result
        k = d.A.shape[0]
        y_i = np.array(r.z_u) - np.array(r.z_l) if k else np.zeros(0)
        y_b = np.array(r.z_bu) - np.array(r.z_bl) if d.has_bounds else np.zeros(d.H.shape[0])
        return RawResult(np.array(r.x), y_i, y_b, status, int(r.info.iter))
