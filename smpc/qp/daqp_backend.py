"""The DAQP backend of :mod:`smpc.qp.backends` (registered there as ``"daqp"``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.qp.interface import QPBackend, QPData, RawResult

__all__ = ["DAQPBackend"]


class DAQPBackend(QPBackend):
    """DAQP (``daqp.Model``, dual active set): simple bounds are its first ``n`` constraints.

    Infinite bounds are passed as ``+-1e30`` (DAQP's infinity). Default
    settings: DAQP's own except ``primal_tol = 1e-9`` (its default 1e-6 is an
    absolute constraint violation, large against a 0.002 deflection bound).
    """

    name = "daqp"
    module = "daqp"
    install_hint = "pip install daqp"
    DEFAULTS = {"primal_tol": 1e-9}
    # exit flags (https://darnstrom.github.io/daqp/parameters)
    STATUS_MAP = {
        "1": SolverStatus.OPTIMAL,
        "2": SolverStatus.INACCURATE,      # soft optimal: soft constraints violated
        "-1": SolverStatus.INFEASIBLE,
        "-2": SolverStatus.ERROR,          # cycling
        "-3": SolverStatus.ERROR,          # unbounded
        "-4": SolverStatus.MAX_ITERATIONS,
        "-5": SolverStatus.ERROR,          # nonconvex
        "-6": SolverStatus.ERROR,          # initial working set overdetermined
    }
    _INF = 1e30

    def _b(self, d: QPData) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        bu = np.minimum(np.concatenate([d.ub, d.u]), self._INF)
        bl = np.maximum(np.concatenate([d.lb, d.l]), -self._INF)
        return bu, bl

    def _setup(self, d: QPData) -> None:
        import daqp

        model = daqp.Model()
        bu, bl = self._b(d)
        if self.settings:
            current = dict(model.settings)
            unknown = set(self.settings) - set(current)
            if unknown:
                raise ValidationError("solver_options", f"daqp has no setting(s) {sorted(unknown)}")
            model.settings = {**current, **self.settings}
        # DAQP's Cython interface needs writable buffers: pass copies.
        model.setup(np.array(d.H, order="C"), np.array(d.f), np.array(d.A, order="C"), bu, bl)
        self._solver = model

    def _update(self, d: QPData) -> None:
        bu, bl = self._b(d)
        self._solver.update(f=np.array(d.f), bupper=bu, blower=bl)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        x, _fval, exitflag, info = self._solver.solve()
        n = d.H.shape[0]
        lam = np.asarray(info.get("lam", np.zeros(n + d.A.shape[0])), dtype=float)
        return RawResult(np.asarray(x, dtype=float), lam[n:].copy(), lam[:n].copy(), str(int(exitflag)),
                    int(info.get("iterations", -1)))
