"""The levels of P4 as cvxpy problems in DPP form, compiled once and solved by Clarabel (directly) or any cvxpy solver.

:class:`CvxpyLevels` writes each level of Algorithm 1 on the scaled problem (:class:`~smpc.sdp.scaled.ScaledP4`):
the mean and covariance dynamics (6.6), (6.23)-(6.25), the level's chance constraints (6.14)/(6.15), the
terminal constraint (6.4), the cost (6.26)-(6.29) and the stability constraint (6.33), in the formulation of
:attr:`~smpc.sdp.problem.P4Data.formulation` (:mod:`smpc.sdp.p4` describes them). With Clarabel the
``direct`` interface (:class:`DirectClarabel`) maps the parameters through cvxpy's compiled tensors and
updates Clarabel in place; ``cvxpy`` calls ``Problem.solve`` (any installed solver, and the independent check
of the direct path). It is the reference and the fallback of the structured solver.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg
import scipy.sparse
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.guard import call_guarded
from smpc.sdp.problem import Level, P4Solution
from smpc.sdp.scaled import ScaledP4, sym

__all__ = ["CvxpyLevels", "DirectClarabel", "level_variables", "map_cvxpy_status"]


def map_cvxpy_status(status: str | None) -> SolverStatus:
    """cvxpy status string -> :class:`SolverStatus` (inaccurate answers are never OPTIMAL)."""
    if status == cp.OPTIMAL:
        return SolverStatus.OPTIMAL
    if status == cp.OPTIMAL_INACCURATE:
        return SolverStatus.INACCURATE
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return SolverStatus.INFEASIBLE
    if status == cp.USER_LIMIT:
        return SolverStatus.MAX_ITERATIONS
    return SolverStatus.ERROR


class DirectClarabel:
    """One P4 level solved by Clarabel directly: cvxpy compiles the problem once, then each solve
    only maps the parameters to ``(q, A, b)`` (cvxpy's own DPP tensors), updates the Clarabel
    solver in place (its symbolic factorisation is reused) and reads the primal variables by
    precomputed indices. This skips cvxpy's per-solve solution recovery (every primal and dual
    variable, the PSD duals through ``tri_to_full``), about 10-15 ms of a 70-90 ms step on the
    chapter 6 problem; the plan is the one ``Problem.solve`` returns to round-off (4e-9 relative
    measured; the explicit zeros kept in A for the in-place update change the factorisation's
    rounding). A solver that raises or panics (``pyo3_runtime.PanicException``, a ``BaseException``) or
    outlives ``time_limit_s`` is reported as ``solver_error`` (:func:`smpc.guard.call_guarded`), as on
    the cvxpy path, and the solver is set up afresh at the next solve.
    """

    def __init__(self, prob: cp.Problem, variables: dict[str, Any], settings: dict[str, Any],
                 time_limit_s: float | None = None) -> None:
        import clarabel
        from cvxpy.reductions.cvx_attr2constr import CvxAttr2Constr
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL, dims_to_solver_cones

        data, chain, inverse = prob.get_problem_data(cp.CLARABEL)
        self._pp = data["param_prob"]
        self._cones = dims_to_solver_cones(data["dims"])
        self._quad = "P" in data
        n = int(data["c"].size)
        self._P = scipy.sparse.triu(data["P"]).tocsc() if self._quad else scipy.sparse.csc_matrix((n, n))
        self._status_map = dict(CLARABEL.STATUS_MAP)
        self._settings = clarabel.DefaultSettings()
        self._settings.verbose = False
        for k, v in settings.items():  # names checked by CvxpyLevels
            setattr(self._settings, k, v)
        id2new: dict[int, Any] = {}
        for red, inv in zip(chain.reductions, inverse):
            if isinstance(red, CvxAttr2Constr) and inv:
                id2new = inv[0]
        self._index: dict[int, NDArray[np.intp]] = {}
        for v in level_variables(variables):
            new = id2new.get(v.id, v)
            col = self._pp.var_id_to_col[new.id]
            if v.attributes.get("symmetric") or v.attributes.get("PSD") or v.attributes.get("NSD"):
                k = v.shape[-1]
                iu = np.triu_indices(k)
                pos = np.empty((k, k), dtype=np.intp)
                pos[iu] = np.arange(iu[0].size)
                pos[iu[1], iu[0]] = np.arange(iu[0].size)
                self._index[v.id] = col + pos
            else:
                self._index[v.id] = col + np.arange(v.size).reshape(v.shape, order="F")
        self._solver: Any = None
        self.iterations: int | None = None
        self.time_limit_s = time_limit_s
        if time_limit_s is not None and "time_limit" not in settings:  # Clarabel's own limit, and the guard's
            self._settings.time_limit = float(time_limit_s)

    def solve(self) -> tuple[str, dict[int, NDArray[np.float64]] | None]:
        """Solve at the parameters' current values: (cvxpy status string, {variable id: value})."""
        import clarabel

        if self._quad:
            _, q, _, A, b = self._pp.apply_parameters(quad_obj=True, keep_zeros=True)
        else:
            q, _, A, b = self._pp.apply_parameters(keep_zeros=True)
        A = -A.tocsc()
        q = np.asarray(q, dtype=float).reshape(-1)
        b = np.asarray(b, dtype=float).reshape(-1)
        if self._solver is not None and self._solver.is_data_update_allowed():
            try:
                self._solver.update(q=q, A=A, b=b)
            except Exception:  # noqa: BLE001 - a changed sparsity pattern: set up afresh
                self._solver = None
        else:
            self._solver = None
        def run() -> Any:
            if self._solver is None:
                self._solver = clarabel.DefaultSolver(self._P, q, A, b, self._cones, self._settings)
            return self._solver.solve()

        call = call_guarded(run, time_limit_s=self.time_limit_s)
        if not call.ok:  # a panic, an exception or a hang: a status, never fatal to the caller
            self._solver = None  # its state after a panic is unknown: set up afresh next time
            self.iterations = None
            return f"solver_error: {call.error}", None
        sol = call.value
        assert sol is not None, "a guarded call that succeeded holds Clarabel's solution"
        self.iterations = int(sol.iterations)
        status = self._status_map.get(str(sol.status), cp.SOLVER_ERROR)
        if status == cp.SOLVER_ERROR:  # keep Clarabel's own word (NumericalError, InsufficientProgress, ...)
            return f"solver_error: Clarabel status {sol.status}", None
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return status, None
        x = np.asarray(sol.x, dtype=float)
        return status, {vid: x[idx] for vid, idx in self._index.items()}


def level_variables(variables: dict[str, Any]) -> list[Any]:
    """The cvxpy Variables among the level's named objects (lists flattened, data entries skipped)."""
    out = []
    for key in ("ub", "xb", "X", "G", "U"):
        obj = variables.get(key)
        for v in obj if isinstance(obj, list) else [obj]:
            if isinstance(v, cp.Variable):
                out.append(v)
    return out


class CvxpyLevels:
    """Every level of one scaled P4 as a compiled cvxpy problem (built on first use), and its solve.

    Parameters
    ----------
    scaled : ScaledP4
    solver : str
        A cvxpy solver name (``"CLARABEL"``, ``"SCS"``, ...), installed (checked by the caller).
    interface : {"direct", "cvxpy"}
        ``"direct"`` drives Clarabel through cvxpy's compiled problem; ``"cvxpy"`` calls ``Problem.solve``.
        Falls back to ``"cvxpy"`` (with a ``RuntimeWarning``) when a cvxpy release changes the internals
        the direct path reads.
    solver_options : dict
        The solver's own settings.
    time_limit_s : float or None
        Wall-time limit of one solve [s], the solver's own and the guard's.
    """

    def __init__(self, scaled: ScaledP4, solver: str, interface: str, solver_options: dict[str, Any],
                 time_limit_s: float | None) -> None:
        self.scaled = scaled
        self.data = scaled.data
        self.solver = solver
        self.interface = interface
        self.solver_options = solver_options
        self.time_limit_s = time_limit_s
        self._levels: dict[Level, tuple[cp.Problem, dict[str, Any]]] = {}
        self._direct: dict[Level, DirectClarabel] = {}
        self.compile_count = 0
        self.last_iterations: int | None = None

    def level(self, level: Level) -> tuple[cp.Problem, dict[str, Any]]:
        """The compiled problem of a level (built on first use)."""
        if level not in self._levels:
            self._levels[level] = self._build(level)
        return self._levels[level]

    def _build(self, level: Level) -> tuple[cp.Problem, dict[str, Any]]:
        """P4 at ``level`` in DPP form: variables, the mean and covariance dynamics (6.6), (6.23)-(6.25),
        the level's chance constraints (6.15) and the cost and stability constraint (6.26)-(6.33)."""
        d = self.data
        n, m, N = d.n, d.m, d.N
        A, B = self.scaled.As, self.scaled.Bs
        P: dict[str, Any] = {
            "x": cp.Parameter(n, name="x"),
            "stab": cp.Parameter(name="stability_bound"),
        }
        ub = cp.Variable((N, m), name="ubar")
        xb = cp.Variable((N, n), name="xbar")  # xbar(1..N)
        FWFs = sym(self.scaled.Fs @ d.W @ self.scaled.Fs.T) + d.eta * np.eye(n)  # regularised process noise (see notes)
        Nk = N - 1 if d.feedback_horizon is None else d.feedback_horizon
        Kf = self.scaled.K_fixed_s
        Acf = A + B @ Kf
        X: list[Any] = [np.zeros((n, n)), self.scaled.X1s]
        G: list[Any] = [None]
        U: list[Any] = [None]
        for i in range(1, N):
            if i <= Nk:  # free gain: G(i), U(i) variables, X(i+1) bounded by the LMI below
                G.append(cp.Variable((m, n), name=f"G{i}"))
                U.append(cp.Variable((m, m), symmetric=True, name=f"U{i}"))
                X.append(cp.Variable((n, n), symmetric=True, name=f"X{i + 1}"))
            else:  # K(i) = K_LQ: (6.7) as an affine expression
                G.append(Kf @ X[i])
                U.append(Kf @ X[i] @ Kf.T)
                X.append(Acf @ X[i] @ Acf.T + FWFs)
        cons = self._dynamics(P, ub, xb, X, G, U, FWFs, Nk)
        cons += self._chance_rows(level, P, ub, xb, X, U)
        objective, more = self._cost_and_stability(P, ub, xb, X, G, U)
        cons += more
        prob = cp.Problem(cp.Minimize(objective), cons)
        # cvxpy's compute_once decorator is annotated Callable[[T], R], which drops is_dcp's dpp keyword
        if not prob.is_dcp(dpp=True):  # type: ignore[call-arg]  # pragma: no cover - a construction error
            raise RuntimeError("P4 is not DPP-compliant")
        P.update(ub=ub, xb=xb, X=X, G=G, U=U)
        self.compile_count += 1
        return prob, P

    def _dynamics(self, P: dict[str, Any], ub: Any, xb: Any, X: list[Any], G: list[Any], U: list[Any],
                  FWFs: NDArray[np.float64], Nk: int) -> list[Any]:
        """The mean recursion (6.6) and the covariance LMIs of the formulation in force (6.23)-(6.25)."""
        d = self.data
        n, N = d.n, d.N
        A, B = self.scaled.As, self.scaled.Bs
        thesis = d.formulation == "thesis"
        cons: list[Any] = []
        cons.append(xb[0] == A @ P["x"] + B @ ub[0])
        for i in range(1, N):
            cons.append(xb[i] == A @ xb[i - 1] + B @ ub[i])
        q = self.scaled.Fs.shape[1]
        for i in range(1, Nk + 1):
            AXBG = A @ X[i] + B @ G[i]
            if thesis:
                FW = self.scaled.Fs @ d.W
                M = cp.bmat([[X[i + 1] - d.eta * np.eye(n), AXBG, FW], [AXBG.T, X[i], np.zeros((n, q))],
                             [FW.T, np.zeros((q, n)), d.W]])
            elif d.formulation in ("joint", "equality"):
                AGB = A @ G[i].T @ B.T
                M = X[i + 1] - FWFs - A @ X[i] @ A.T - AGB - AGB.T - B @ U[i] @ B.T
                M = 0.5 * (M + M.T)  # symmetric as written (cvxpy constrains the symmetric part anyway)
                if d.formulation == "equality":  # the upper triangle only: no redundant equality rows
                    iu = np.triu_indices(n)
                    cons.append(M[iu] == 0)
                    cons.append(cp.bmat([[U[i], G[i]], [G[i].T, X[i]]]) >> 0)
                    continue
            else:
                M = cp.bmat([[X[i + 1] - FWFs, AXBG], [AXBG.T, X[i]]])
            cons.append(M >> 0)
            cons.append(cp.bmat([[U[i], G[i]], [G[i].T, X[i]]]) >> 0)
        return cons

    def _chance_rows(self, level: Level, P: dict[str, Any], ub: Any, xb: Any, X: list[Any], U: list[Any]) -> list[Any]:
        """The level's chance constraints (6.15) on states, inputs and the terminal set (their parameters
        are added to ``P``), or the relaxed levels' mean constraints."""
        d = self.data
        N = d.N
        cons: list[Any] = []
        if level in (Level.P3, Level.P3p):
            r, s = self.scaled.Bxs.shape[0], self.scaled.Cus.shape[0]
            if r:
                P["kx"] = cp.Parameter(r, nonneg=True, name="kappa_x")
                P["rx1"] = cp.Parameter(r, name="rhs_x1")
                P["rx"] = cp.Parameter(r, name="rhs_x")
                cons.append(self.scaled.Bxs @ xb[0] <= P["rx1"])
                lin = P["rx"]
                for i in range(2, N + 1):
                    var = cp.sum(cp.multiply(self.scaled.Bxs @ X[i], self.scaled.Bxs), axis=1)
                    cons.append(self.scaled.Bxs @ xb[i - 1] + cp.multiply(P["kx"], var) <= lin)
            if s:
                P["ku"] = cp.Parameter(s, nonneg=True, name="kappa_u")
                P["ru"] = cp.Parameter(s, name="rhs_u")
                P["ru0"] = cp.Parameter(s, name="rhs_u0")
                cons.append(self.scaled.Cus @ ub[0] <= P["ru0"])
                linu = P["ru"]
                for i in range(1, N):
                    varu = cp.sum(cp.multiply(self.scaled.Cus @ U[i], self.scaled.Cus), axis=1)
                    cons.append(self.scaled.Cus @ ub[i] + cp.multiply(P["ku"], varu) <= linu)
            if level is Level.P3 and self.scaled.Hfs is not None:
                terminal = self.scaled.terminal_rows()
                assert terminal is not None, "terminal rows exist exactly when the terminal set Hf (scaled: Hfs) does"
                kf, rf = terminal
                if not np.any(kf):  # mean-only terminal constraint (Remark 1)
                    cons.append(self.scaled.Hfs @ xb[N - 1] <= rf)
                else:
                    varf = cp.sum(cp.multiply(self.scaled.Hfs @ X[N], self.scaled.Hfs), axis=1)
                    cons.append(self.scaled.Hfs @ xb[N - 1] + cp.multiply(kf, varf) <= rf)
        else:
            if level in (Level.P3pp,) and self.scaled.Bxs.shape[0]:
                for i in range(1, N + 1):
                    cons.append(self.scaled.Bxs @ xb[i - 1] <= d.xmax)
            if level in (Level.P3pp, Level.P3ppp):
                for i in range(N):
                    cons.append(self.scaled.Cus @ ub[i] <= d.umax)
            elif level is Level.P3iv:
                cons.append(self.scaled.Cus @ ub[0] <= d.umax)
        return cons

    def _cost_and_stability(self, P: dict[str, Any], ub: Any, xb: Any, X: list[Any], G: list[Any],
                            U: list[Any]) -> tuple[Any, list[Any]]:
        """The expected cost (6.9), (6.10) (scaled) and the stability constraint (6.33) on its mean part;
        with the thesis formulation through the Gamma and Phi LMIs (6.26)-(6.32)."""
        d = self.data
        n, m, N = d.n, d.m, d.N
        thesis = d.formulation == "thesis"
        cons: list[Any] = []
        Qs, Rs, Ss = self.scaled.Qs, self.scaled.Rs, self.scaled.Ss
        c0 = self.scaled.cost_scale
        var_cost = sum(cp.trace(Qs @ X[i]) + cp.trace(Rs @ U[i]) for i in range(2, N)) + cp.trace(Ss @ X[N])
        if N > 1:
            var_cost = var_cost + cp.trace(Rs @ U[1])
        if thesis:
            Mw = scipy.linalg.block_diag(Qs, Rs)
            Gam = [cp.Variable((n + m, n + m), symmetric=True, name=f"Gamma{i}") for i in range(N)] + [cp.Variable((n, n), symmetric=True, name=f"Gamma{N}")]
            Phi = [cp.Variable((n + m, n + m), symmetric=True, name=f"Phi{i}") for i in range(N)] + [cp.Variable((n, n), symmetric=True, name=f"Phi{N}")]
            z0 = cp.hstack([P["x"], ub[0]])
            cons.append(cp.bmat([[Gam[0], cp.reshape(z0, (n + m, 1), order="F")], [cp.reshape(z0, (1, n + m), order="F"), np.ones((1, 1))]]) >> 0)
            cons.append(cp.bmat([[Phi[0], cp.reshape(z0, (n + m, 1), order="F")], [cp.reshape(z0, (1, n + m), order="F"), np.ones((1, 1))]]) >> 0)
            for i in range(1, N):
                zi = cp.reshape(cp.hstack([xb[i - 1], ub[i]]), (n + m, 1), order="F")
                XG = cp.vstack([X[i], G[i]])
                cons.append(cp.bmat([[Gam[i], XG, zi], [XG.T, X[i], np.zeros((n, 1))], [zi.T, np.zeros((1, n)), np.ones((1, 1))]]) >> 0)
                cons.append(cp.bmat([[Phi[i], zi], [zi.T, np.ones((1, 1))]]) >> 0)
            zN = cp.reshape(xb[N - 1], (n, 1), order="F")
            cons.append(cp.bmat([[Gam[N] - X[N], zN], [zN.T, np.ones((1, 1))]]) >> 0)
            cons.append(cp.bmat([[Phi[N], zN], [zN.T, np.ones((1, 1))]]) >> 0)
            objective = (sum(cp.trace(Mw @ Gam[i]) for i in range(N)) + cp.trace(Ss @ Gam[N])) / c0
            if d.stability:
                Vm = sum(cp.trace(Mw @ Phi[i]) for i in range(N)) + cp.trace(Ss @ Phi[N])
                cons.append(Vm <= P["stab"])
        else:
            Lq = np.linalg.cholesky(Qs + 1e-14 * np.eye(n)).T
            Lr = np.linalg.cholesky(Rs).T
            Ls = np.linalg.cholesky(Ss + 1e-14 * np.eye(n)).T
            mean_free = cp.sum_squares(Lr @ ub.T) + cp.sum_squares(Lq @ xb[: N - 1].T) + cp.sum_squares(Ls @ xb[N - 1])
            objective = (mean_free + var_cost) / c0
            if d.stability:
                cons.append(mean_free <= P["stab"])  # x'Qx of the known state moved into the bound
        return objective, cons

    def solve(self, level: Level, xs: NDArray[np.float64], px: ArrayLike, pu: ArrayLike,
              stability_rhs: float) -> P4Solution:
        """The level solved by the cvxpy-compiled problem (Clarabel direct, or ``Problem.solve``) at the
        scaled state ``xs``; ``stability_rhs`` is the right side of (6.33) as the level writes it
        (:meth:`~smpc.sdp.scaled.ScaledP4.stability_rhs`)."""
        prob, P = self.level(level)
        P["x"].value = xs
        vals = self.scaled.kappas(px, pu)
        for k in ("kx", "rx1", "rx", "ku", "ru", "ru0"):
            if k in P:
                P[k].value = vals[k]
        P["stab"].value = stability_rhs
        t0 = time.perf_counter()
        values: dict[int, NDArray[np.float64]] | None = None
        if self.interface == "direct" and level not in self._direct:
            try:
                self._direct[level] = DirectClarabel(prob, P, self.solver_options, self.time_limit_s)
            except (AttributeError, KeyError, TypeError, ValueError) as exc:
                # the direct path reads cvxpy's compiled problem (its DPP tensors and variable offsets), which
                # are not public API: if a cvxpy release changes them, solve through Problem.solve instead
                warnings.warn(f"P4: the direct Clarabel interface is unavailable with cvxpy {cp.__version__} "
                              f"({type(exc).__name__}: {exc}); using Problem.solve", RuntimeWarning, stacklevel=2)
                self.interface = "cvxpy"
        if self.interface == "direct":
            raw, values = self._direct[level].solve()
            self.last_iterations = self._direct[level].iterations
        else:
            call = call_guarded(self._cvxpy_solve, prob, time_limit_s=self.time_limit_s)
            raw = prob.status if call.ok else f"solver_error: {call.error}"
            self.last_iterations = None if (not call.ok or prob.solver_stats is None) else prob.solver_stats.num_iters
            if call.ok and P["ub"].value is not None:
                values = {v.id: np.asarray(v.value) for v in level_variables(P)}
        dt = time.perf_counter() - t0
        status = map_cvxpy_status(raw if not str(raw).startswith("solver_error") else None)
        if status not in (SolverStatus.OPTIMAL, SolverStatus.INACCURATE) or values is None:
            info = {"error": str(raw)} if str(raw).startswith("solver_error") else {}
            return P4Solution(status, None, None, None, None, None, math.nan, math.nan, dt, str(raw), info)
        return self._unscale(P, values, xs, status, dt, str(raw))

    def _cvxpy_solve(self, prob: cp.Problem) -> None:
        opts = dict(self.solver_options)
        if self.time_limit_s is not None:  # the solver's own limit as well as the guard's
            key = {"CLARABEL": "time_limit", "SCS": "time_limit_secs"}.get(self.solver)
            if key is not None:
                opts.setdefault(key, self.time_limit_s)
        with warnings.catch_warnings():  # cvxpy warns on inaccurate answers; we report them as INACCURATE
            warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
            prob.solve(solver=self.solver, **opts)

    def _unscale(self, P: dict[str, Any], values: dict[int, NDArray[np.float64]], xs: NDArray[np.float64],
                 status: SolverStatus, dt: float, raw: str) -> P4Solution:
        d = self.data
        n, m, N = d.n, d.m, d.N

        def val(obj: Any) -> NDArray[np.float64]:  # a variable's value, or an affine expression of them
            if isinstance(obj, cp.Variable):
                return values[obj.id]
            if isinstance(obj, np.ndarray):
                return obj
            for v in obj.variables():
                v.value = sym(values[v.id]) if v.attributes.get("symmetric") else values[v.id]
            return np.asarray(obj.value)

        ubs = val(P["ub"])
        xbs = np.vstack([xs, val(P["xb"])])
        Xs = [np.zeros((n, n)), self.scaled.X1s] + [val(P["X"][i]) for i in range(2, N + 1)]
        Ks: list[NDArray[np.floating[Any]]] = [np.zeros((m, n))]  # np.linalg.solve's stub: floating
        Us = [np.zeros((m, m))]
        for i in range(1, N):
            Gi = val(P["G"][i])
            Ks.append(np.linalg.solve(sym(Xs[i]).T, Gi.T).T)
            Us.append(val(P["U"][i]))
        return self.scaled.plan_solution(ubs, xbs, Xs, Ks, Us, status, dt, raw)
