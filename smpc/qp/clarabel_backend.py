"""The Clarabel backend of :mod:`smpc.qp.backends` (registered there as ``"clarabel"``)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.qp.interface import QPBackend, QPData, RawResult

__all__ = ["ClarabelBackend"]


class ClarabelBackend(QPBackend):
    """Clarabel (``clarabel.DefaultSolver``): the rows become one nonnegative cone.

    ``l <= A z <= u`` and ``lb <= z <= ub`` are written ``A_c z + s = b``,
    ``s >= 0`` with one row per finite side (``A z <= u``, ``-A z <= -l``,
    ``z <= ub``, ``-z <= -lb``); later calls update ``q`` and ``b``.
    Default settings: ``tol_gap_abs = tol_feas = 1e-12``, ``tol_gap_rel = 1e-14``,
    ``tol_ktratio = 1e-10`` (Clarabel's own are 1e-8 / 1e-8 / 1e-8 / 1e-6; see
    "Tolerances"), ``presolve_enable = False`` (so that ``update`` is allowed),
    ``verbose = False``. When only Clarabel's reduced tolerances are met it
    reports ``AlmostSolved`` (-> ``INACCURATE``).
    """

    name = "clarabel"
    module = "clarabel"
    install_hint = "pip install clarabel"
    DEFAULTS = {"verbose": False, "presolve_enable": False, "tol_gap_abs": 1e-12, "tol_gap_rel": 1e-14,
                "tol_feas": 1e-12, "tol_ktratio": 1e-10}
    STATUS_MAP = {
        "Solved": SolverStatus.OPTIMAL,
        "AlmostSolved": SolverStatus.INACCURATE,
        "PrimalInfeasible": SolverStatus.INFEASIBLE,
        "AlmostPrimalInfeasible": SolverStatus.INFEASIBLE,
        "DualInfeasible": SolverStatus.ERROR,
        "AlmostDualInfeasible": SolverStatus.ERROR,
        "MaxIterations": SolverStatus.MAX_ITERATIONS,
        "MaxTime": SolverStatus.MAX_ITERATIONS,
        "NumericalError": SolverStatus.ERROR,
        "InsufficientProgress": SolverStatus.ERROR,
        "CallbackTerminated": SolverStatus.ERROR,
        "Unsolved": SolverStatus.ERROR,
    }

    @staticmethod
    def _status_key(raw: Any) -> str:
        # clarabel.SolverStatus prints as its bare name ("Solved"); be tolerant of "SolverStatus.Solved".
        return str(raw).rsplit(".", 1)[-1]

    def _rows(self, d: QPData) -> NDArray[np.float64]:
        """Right-hand side ``b`` of the finite sides; records their indices in ``self._idx``."""
        up, lo = np.flatnonzero(np.isfinite(d.u)), np.flatnonzero(np.isfinite(d.l))
        bup, blo = np.flatnonzero(np.isfinite(d.ub)), np.flatnonzero(np.isfinite(d.lb))
        self._idx = (up, lo, bup, blo)
        return np.concatenate([d.u[up], -d.l[lo], d.ub[bup], -d.lb[blo]])

    def _setup(self, d: QPData) -> None:
        import clarabel
        import scipy.sparse as sp

        n = d.H.shape[0]
        b = self._rows(d)
        up, lo, bup, blo = self._idx
        eye = np.eye(n)
        Ac = np.vstack([d.A[up], -d.A[lo], eye[bup], -eye[blo]]).reshape(-1, n)
        st = clarabel.DefaultSettings()
        self._apply_settings(st)
        cones = [clarabel.NonnegativeConeT(Ac.shape[0])] if Ac.shape[0] else []
        self._solver = clarabel.DefaultSolver(sp.csc_matrix(np.triu(d.H)), d.f, sp.csc_matrix(Ac), b, cones, st)

    def _update(self, d: QPData) -> None:
        b = self._rows(d)
        self._solver.update(q=d.f, b=b)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        sol = self._solver.solve()
        n, k = d.H.shape[0], d.A.shape[0]
        up, lo, bup, blo = self._idx
        z = np.asarray(sol.z, dtype=float)
        i = 0
        y_i = np.zeros(k)
        y_b = np.zeros(n)
        for idx, target, sign in ((up, y_i, 1.0), (lo, y_i, -1.0), (bup, y_b, 1.0), (blo, y_b, -1.0)):
            target[idx] += sign * z[i:i + idx.size]
            i += idx.size
        return RawResult(np.asarray(sol.x, dtype=float), y_i, y_b, sol.status, int(sol.iterations))
