"""The QP relaxation ladder as the competitor solvers run it, and the exact reference answer.

The part of :mod:`experiments.benchmarks.rt_bench` that is not timing: :class:`Ladder` (the levels,
rows and fallback law of a :class:`smpc.tightened.TightenedSMPC`), one :class:`LadderSolver` per
competitor (PIQP, DAQP, OSQP through their own Python interfaces, set up once per level), the
exact reference of ``max_abs_err`` (:func:`reference_ladder`: a KKT solve on PIQP's active set,
accepted only when certified optimal) and :func:`start_solvers`. What is timed and how is in
:mod:`experiments.benchmarks.rt_bench`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError

__all__ = ["COMPETITORS", "LadderAnswer", "Ladder", "LadderSolver", "reference_ladder", "start_solvers"]

#: the solvers compared with ours (osqp is the optional ``qp`` extra)
COMPETITORS = ("daqp", "piqp", "osqp")
_ACTIVE_TOL = 1e-9
_CERT_TOL = 1e-9


@dataclass(frozen=True)
class LadderAnswer:
    """One solver's answer at one state.

    Attributes
    ----------
    u : (m,) array
        The command (first move, or the saturated LQR law).
    z : (nz,) array or None
        The plan of the level solved (None: no level solved).
    exit_code : int
        The level's exit code, 7 when none solved.
    seconds : float
        Timed part of the solve [s] (module docstring).
    """

    u: NDArray[np.float64]
    z: NDArray[np.float64] | None
    exit_code: int
    seconds: float



class Ladder:
    """The ladder of a :class:`smpc.tightened.TightenedSMPC` (levels, rows, fallback law)."""

    def __init__(self, ctrl: Any) -> None:
        qp = ctrl.qp
        self.ctrl = ctrl
        self.qp = qp
        self.H = np.array(qp.H)
        self.levels = [(int(code), np.array(qp.A[mask]), np.asarray(mask), bool(mo))
                       for (code, mask, mo), nf in zip(qp.levels, qp.never_feasible) if not nf]
        self.m = int(qp.n_inputs)

    def rhs(self, x: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        b, bm = self.qp.rhs(x), self.qp.rhs(x, mean_only=True)
        return [np.ascontiguousarray((bm if mo else b)[mask]) for _, _, mask, mo in self.levels]

    def fallback(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(self.ctrl.fallback(x), dtype=float).reshape(-1)


# ------------------------------------------------------------------------------------ competitor solvers
class LadderSolver:
    """A solver's own interface set up once per level; :meth:`solve` runs the ladder at ``x``."""

    name = ""

    def __init__(self, ladder: Ladder) -> None:
        self.ladder = ladder
        self.models: list[Any] = []

    def solve(self, x: NDArray[np.float64]) -> LadderAnswer:
        lad = self.ladder
        f = np.ascontiguousarray(lad.qp.linear_term(x))
        bs = lad.rhs(x)
        t = 0.0
        for (code, _, _, _), model, b in zip(lad.levels, self.models, bs):
            t0 = time.perf_counter_ns()
            z, ok = self._solve_level(model, f, b)
            t += (time.perf_counter_ns() - t0) / 1e9
            if ok and z is not None and np.all(np.isfinite(z)):
                z = np.array(z, dtype=float)
                return LadderAnswer(z[:lad.m].copy(), z, code, t)
        return LadderAnswer(lad.fallback(x), None, 7, t)

    def _solve_level(self, model: Any, f: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[Any, bool]:
        raise TypeError(f"{type(self).__name__} does not implement _solve_level")


class _PIQP(LadderSolver):
    name = "piqp"

    def __init__(self, ladder: Ladder) -> None:
        import piqp

        from smpc.qp.backends import PIQPBackend

        super().__init__(ladder)
        self._map = PIQPBackend.map_status
        H = np.asfortranarray(ladder.H)
        x0 = np.zeros(H.shape[0])
        for _, Al, _, _ in ladder.levels:
            s = piqp.DenseSolver()
            for k, v in PIQPBackend.DEFAULTS.items():
                setattr(s.settings, k, v)
            k = Al.shape[0]
            s.setup(H, x0, None, None, np.asfortranarray(Al), np.full(k, -np.inf), np.zeros(k), None, None)
            self.models.append(s)
        self.last_multipliers: list[NDArray[np.float64]] = [np.zeros(0) for _ in ladder.levels]

    def _solve_level(self, model: Any, f: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[Any, bool]:
        model.update(c=f, h_u=b)
        st = model.solve()
        return model.result.x, self._map(st).usable

    def solve_with_multipliers(self, x: NDArray[np.float64]) -> tuple[LadderAnswer, int, NDArray[np.float64] | None]:
        """The ladder, plus the index of the level solved and its multipliers (for the reference)."""
        lad = self.ladder
        f = np.ascontiguousarray(lad.qp.linear_term(x))
        for i, (model, b) in enumerate(zip(self.models, lad.rhs(x))):
            z, ok = self._solve_level(model, f, b)
            if ok and np.all(np.isfinite(z)):
                z = np.array(z, dtype=float)
                y = np.array(model.result.z_u) - np.array(model.result.z_l)
                return LadderAnswer(z[:lad.m].copy(), z, lad.levels[i][0], 0.0), i, y
        return LadderAnswer(lad.fallback(x), None, 7, 0.0), -1, None


class _DAQP(LadderSolver):
    name = "daqp"
    _INF = 1e30

    def __init__(self, ladder: Ladder) -> None:
        import daqp

        from smpc.qp.backends import DAQPBackend

        super().__init__(ladder)
        self._map = DAQPBackend.map_status
        for _, Al, _, _ in ladder.levels:
            model = daqp.Model()
            model.settings = {**dict(model.settings), **DAQPBackend.DEFAULTS}
            k = Al.shape[0]
            model.setup(np.array(ladder.H, order="C"), np.zeros(ladder.H.shape[0]), np.array(Al, order="C"),
                        np.zeros(k), np.full(k, -self._INF))
            self.models.append((model, np.full(k, -self._INF)))

    def _solve_level(self, model: Any, f: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[Any, bool]:
        m, bl = model
        m.update(f=f, bupper=b, blower=bl)
        z, _fval, exitflag, _info = m.solve()
        return z, self._map(str(int(exitflag))).usable


class _OSQP(LadderSolver):
    name = "osqp"

    def __init__(self, ladder: Ladder) -> None:
        import osqp
        import scipy.sparse as sp

        from smpc.qp.backends import OSQPBackend

        super().__init__(ladder)
        self._map = OSQPBackend.map_status
        P = sp.csc_matrix(np.triu(ladder.H))
        for _, Al, _, _ in ladder.levels:
            s = osqp.OSQP()
            k = Al.shape[0]
            s.setup(P=P, q=np.zeros(ladder.H.shape[0]), A=sp.csc_matrix(Al), l=np.full(k, -np.inf), u=np.zeros(k),
                    **OSQPBackend.DEFAULTS)
            self.models.append(s)

    def _solve_level(self, model: Any, f: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[Any, bool]:
        model.update(q=f, u=b)
        r = model.solve(raise_error=False)
        return r.x, self._map(int(r.info.status_val)).usable


_SOLVERS: dict[str, Callable[[Ladder], LadderSolver]] = {"piqp": _PIQP, "daqp": _DAQP, "osqp": _OSQP}


# ------------------------------------------------------------------------------------ the reference
def _kkt_polish(H: NDArray[np.float64], f: NDArray[np.float64], A: NDArray[np.float64], b: NDArray[np.float64],
                z0: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Exact solution on an active set read off PIQP's answer; None unless it is certified optimal.

    Candidate active sets, tried in order: the rows with slack ``b - A z0 < 1e-7``; those of them
    with multiplier ``y > 1e-9``; the rows with ``y > 1e-9``. The KKT system is solved in the
    least-squares sense (dependent active rows at a degenerate vertex); a candidate is accepted
    when the solution is primal feasible (``A z <= b + 1e-9``), stationary (residual <= 1e-9) and
    its multipliers are ``>= -1e-9``.
    """
    n = H.shape[0]
    slack = b - A @ z0
    cands = (slack < 1e-7, (slack < 1e-7) & (y > _ACTIVE_TOL), y > _ACTIVE_TOL)
    for mask in cands:
        act = np.flatnonzero(mask)
        Aa = A[act]
        k = act.size
        K = np.zeros((n + k, n + k))
        K[:n, :n] = H
        K[:n, n:] = Aa.T
        K[n:, :n] = Aa
        rhs = np.concatenate([-f, b[act]])
        sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
        z, ya = sol[:n], sol[n:]
        if not np.all(np.isfinite(sol)):
            continue
        stat = float(np.max(np.abs(H @ z + f + Aa.T @ ya)))
        if (np.max(A @ z - b, initial=-np.inf) <= _CERT_TOL and np.min(ya, initial=0.0) >= -_CERT_TOL
                and stat <= _CERT_TOL * max(1.0, float(np.max(np.abs(f))))):
            return z
    return None


def reference_ladder(piqp_solver: Any, x: NDArray[np.float64]) -> tuple[LadderAnswer, bool]:
    """The reference answer at ``x`` (module docstring) and whether it is the certified KKT solve.

    Parameters
    ----------
    piqp_solver : LadderSolver
        The PIQP ladder of the benchmark.
    x : (n,) array
        State.
    """
    ans, i, y = piqp_solver.solve_with_multipliers(x)
    if i < 0 or y is None or ans.z is None:
        return ans, True  # no level feasible: the saturated LQR law is exact
    lad = piqp_solver.ladder
    _, Al, _, _ = lad.levels[i]
    b = lad.rhs(x)[i]
    z = _kkt_polish(lad.H, lad.qp.linear_term(x), Al, b, ans.z, y)
    if z is None:
        return ans, False
    return LadderAnswer(z[:lad.m].copy(), z, ans.exit_code, 0.0), True




def start_solvers(ladder: Ladder, solvers: tuple[str, ...]) -> tuple[dict[str, LadderSolver], dict[str, str]]:
    """PIQP (the reference's solver) and the competitors ``solvers`` on the ladder; those not installed skipped."""
    active: dict[str, LadderSolver] = {}
    skipped: dict[str, str] = {}
    for name in ("piqp", *[s for s in solvers if s != "piqp"]):
        try:
            active[name] = _SOLVERS[name](ladder)
        except ImportError as exc:
            skipped[name] = f"{name} is not installed ({exc}); pip install 'smpc-arm[qp]' for osqp"
    if "piqp" not in active:
        raise ValidationError("solvers", "the reference needs piqp (a core dependency), which did not import")
    return active, skipped

