"""The OSQP backend of :mod:`smpc.qp.backends` (registered there as ``"osqp"``)."""

from __future__ import annotations

import contextlib
import io
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.qp.interface import QPBackend, QPData, RawResult

__all__ = ["OSQPBackend"]


class OSQPBackend(QPBackend):
    """OSQP (``osqp.OSQP``): the simple bounds become identity rows below ``A_ineq``.

    Default settings: ``eps_abs = eps_rel = 1e-7``, ``polishing = True``,
    ``max_iter = 20000``, ``verbose = False``. OSQP is a first-order method:
    expect agreement with the interior-point backends to about its tolerance,
    better when polishing succeeds.
    """

    name = "osqp"
    module = "osqp"
    install_hint = "pip install osqp"
    DEFAULTS = {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True, "max_iter": 20000}
    STATUS_MAP = {
        "OSQP_SOLVED": SolverStatus.OPTIMAL,
        "OSQP_SOLVED_INACCURATE": SolverStatus.INACCURATE,
        "OSQP_PRIMAL_INFEASIBLE": SolverStatus.INFEASIBLE,
        "OSQP_PRIMAL_INFEASIBLE_INACCURATE": SolverStatus.INFEASIBLE,
        "OSQP_DUAL_INFEASIBLE": SolverStatus.ERROR,
        "OSQP_DUAL_INFEASIBLE_INACCURATE": SolverStatus.ERROR,
        "OSQP_MAX_ITER_REACHED": SolverStatus.MAX_ITERATIONS,
        "OSQP_TIME_LIMIT_REACHED": SolverStatus.MAX_ITERATIONS,
        "OSQP_NON_CVX": SolverStatus.ERROR,
        "OSQP_SIGINT": SolverStatus.ERROR,
        "OSQP_UNSOLVED": SolverStatus.ERROR,
    }

    @staticmethod
    def _osqp_name(raw: Any) -> str:
        if isinstance(raw, (int, np.integer)):
            import osqp

            for member in osqp.SolverStatus:
                if int(member.value) == int(raw):
                    return member.name
        return str(getattr(raw, "name", raw))

    @staticmethod
    def _status_key(raw: Any) -> str:
        return OSQPBackend._osqp_name(raw)

    def _stack(self, d: QPData) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if d.has_bounds:
            return np.concatenate([d.l, d.lb]), np.concatenate([d.u, d.ub])
        return d.l, d.u

    def _setup(self, d: QPData) -> None:
        import osqp
        import scipy.sparse as sp

        n = d.H.shape[0]
        A = np.vstack([d.A, np.eye(n)]) if d.has_bounds else d.A
        l, u = self._stack(d)
        s = osqp.OSQP()
        try:
            s.setup(P=sp.csc_matrix(np.triu(d.H)), q=d.f, A=sp.csc_matrix(A), l=l, u=u, **self.settings)
        except ValueError as exc:
            if "setting" in str(exc).lower():
                raise ValidationError("solver_options", f"osqp: {exc}") from exc
            raise
        self._solver = s

    def _update(self, d: QPData) -> None:
        l, u = self._stack(d)
        self._solver.update(q=d.f, l=l, u=u)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        if warm_start is not None:
            self._solver.warm_start(x=warm_start)
        if self.settings.get("verbose", False):
            r = self._solver.solve(raise_error=False)
        else:  # OSQP 1.x prints "Polishing not needed ..." through Python's stdout even when not verbose
            with contextlib.redirect_stdout(io.StringIO()):
                r = self._solver.solve(raise_error=False)
        k = d.A.shape[0]
        y = np.asarray(r.y, dtype=float)
        y_i = y[:k].copy()
        y_b = y[k:].copy() if d.has_bounds else np.zeros(d.H.shape[0])
        return RawResult(np.asarray(r.x, dtype=float), y_i, y_b, int(r.info.status_val), int(r.info.iter))
