"""Problem P4 (thesis 6.5): the stochastic MPC's SDP, written once with cvxpy Parameters.

Decision variables (time index i = 0..N relative to the current sample t):
mean inputs ``ubar(0..N-1)``, mean states ``xbar(1..N)`` (``xbar(0) = x``),
state covariances ``X(2..N)`` (``X(0) = 0``, ``X(1) = F W F'`` is data since
``K(0) = 0``), ``G(i) = K(i) X(i)`` and input covariances ``U(i)`` for
``i = 1..N-1``; in the thesis formulation also ``Gamma(0..N)`` and ``Phi(0..N)``.

Constraints:

* mean dynamics (6.6) as equalities;
* covariance LMI (6.23) ``[[X(i+1), *, *], [(A X(i) + B G(i))', X(i), *], [(F W)', 0, W]] >= 0``;
* input covariance LMI (6.25) ``[[U(i), G(i)], [G(i)', X(i)]] >= 0``;
* chance constraints (6.2): linearised Cantelli (6.15)
  ``b' xbar(i) + kappa b' X(i) b <= (1 - eps/2) xmax`` with ``kappa = (1-p)/(2 eps xmax p)``
  where the covariance is a decision variable; where it is data (states at i = 1, the input
  at i = 0, whose variance is zero) ``first_stage`` chooses: ``"exact"`` (6.14), convex there
  (``b' xbar(1) <= xmax - sqrt(b' X(1) b) sqrt((1-p)/p)``, ``u(0) <= umax``), or ``"linearised"``
  (6.15) as everywhere else, the thesis's P2/P3 (``u(0) <= (1 - eps/2) umax``);
* terminal constraint (6.4) on ``Xf = {H x <= h}``, ``terminal_form`` chooses: ``"facet"`` (the
  thesis: each facet ``h_j' x <= hf_j`` with the linearised Cantelli bound (6.15) at ``p_xf``),
  ``"union"`` (a union bound over the rows, ``p_j = p_xf / rows``, so that the whole set holds with
  ``p_xf``: conservative), ``"mean"`` (Remark 1: ``xbar(N)`` in Xf); ``p_xf = 1`` is ``"mean"``;
* stability (6.33): the mean cost of the plan ``Vm <= bound`` (a Parameter).

Cost (6.26)-(6.29) = mean cost (6.9) + variance cost (6.10). Three formulations
with the same optimum are available:

* ``"thesis"``: the Gamma and Phi LMIs (6.27)-(6.29), (6.31)-(6.32) exactly as printed;
* ``"reduced"``: the mean parts as convex quadratics (second-order cones), the
  variance part as ``tr(Q X(i)) + tr(R U(i))`` (at the optimum
  ``Gamma = Cov([x; u]) + mean mean'`` and ``Phi = mean mean'`` are tight), and the
  covariance LMI (6.23) without its W block by a Schur step,
  ``[[X(i+1) - F W F', A X(i) + B G(i)], [*, X(i)]] >= 0`` (size 2n);
* ``"joint"`` (default): as ``"reduced"``, but the covariance LMI is written on the
  joint covariance ``Sigma(i) = [[X(i), G(i)'], [G(i), U(i)]]`` of ``[x(i); u(i)]``,
  which the input LMI (6.25) already constrains to be PSD:
  ``X(i+1) - F W F' - [A B] Sigma(i) [A B]' >= 0`` (size n, linear in the variables).

Why ``"joint"`` loses nothing (the lossless relaxation used in covariance steering):
``Sigma(i) >= 0`` gives ``U(i) >= K X K'`` with ``K = G X^-1``, so
``[A B] Sigma [A B]' = (A + B K) X (A + B K)' + B (U - K X K') B'`` is at least the
covariance (6.7) of the plan: every ``"joint"`` point is feasible for ``"reduced"``.
Conversely ``U(i)`` enters only through ``tr(R U(i))`` with ``R > 0`` and the input
chance constraints, which both favour a smaller ``U``; so at the optimum of ``"reduced"``
``U(i) = K X K'``, a point feasible for ``"joint"`` with the same cost. The optimal values are
equal and the optimum of ``"joint"`` has ``U = K X K'`` (tested: the two agree, and agree with
``"thesis"``). The n x n cones instead of 2n x 2n halve the PSD rows (969 -> 475 on the
chapter 6 example, N = 20, n = 4) and the solver's work per iteration; measured there
(``experiments/benchmarks/bench_sdp.py --steps 30``, Clarabel without equilibration), 59 ms vs
121 ms median per solve, 21.4 vs 24.3 interior-point iterations.

``"equality"``: as ``"joint"``, with the covariance recursion written as an equality
``X(i+1) = F W F' + [A B] Sigma(i) [A B]'`` (upper triangle), so the only cones are the
``Sigma(i) >= 0``. Lossless by monotonicity: from a ``"joint"`` point take ``K = G X^-1`` and
propagate (6.7) with equality; every ``X``, ``U = K X K'`` is no larger, so every cost term and
chance constraint is no worse. Measured on the chapter 6 closed loop
(``experiments/benchmarks/bench_sdp.py --steps 30``, same run): median per solve 0.99x joint with
Clarabel's equilibration off (21.4 -> 28.5 iterations, each cheaper), 1.14x with it on
(31.4 -> 40.9): no faster here, so ``"joint"`` stays the default.

Numerics
--------
* States and inputs are scaled (``x = Tx x_s``, ``u = Tu u_s``) so that every
  constraint bound is O(1) in the solver's coordinates (the arm's states differ
  by three orders of magnitude); the objective is divided by a constant.
* With ``F = B`` the covariance has rank ``i`` for ``i < n``: the LMIs have no
  strictly feasible point and interior-point solvers stop "inaccurate". The
  process noise is regularised to ``F W F' + eta I`` at every step (scaled
  coordinates, where every bound is O(1); ``eta = 1e-6`` by default), so every
  ``X(i) >= eta I``: the tightening changes by about ``kappa eta``, i.e. 1e-6 of a
  bound; tests check that the plan moves by less than the solver tolerance.
* An ``optimal_inaccurate`` answer is reported as ``INACCURATE``, never as optimal.

Levels (the problems of Algorithm 1)
------------------------------------
``P3`` all constraints; ``P3p`` without the terminal constraint (codes 1, 2);
``P3pp`` mean-only state and input constraints (code 3); ``P3ppp`` no state
constraints (code 4); ``P3iv`` only the constraint on ``u(t)`` (code 5);
``P3v`` no state or input constraint (code 6). The stability constraint is in
every level. Each level is compiled once, on first use.
"""

from __future__ import annotations

import enum
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg
import scipy.sparse
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.guard import all_finite, call_guarded
from smpc.validation import as_matrix, positive_int, real_scalar, symmetric_psd

__all__ = ["FIRST_STAGE_FORMS", "TERMINAL_FORMS", "Level", "P4Data", "P4Problem", "P4Solution", "map_cvxpy_status"]

#: forms of the terminal chance constraint (6.4): per facet at p_xf (thesis), union bound, mean only (Remark 1)
TERMINAL_FORMS = ("union", "facet", "mean")
#: forms of the chance constraints whose covariance is data (i = 1 states, i = 0 input): (6.14) or (6.15)
FIRST_STAGE_FORMS = ("exact", "linearised")


class Level(enum.Enum):
    """Constraint structure of the problems solved by Algorithm 1."""

    P3 = 0
    P3p = 1
    P3pp = 3
    P3ppp = 4
    P3iv = 5
    P3v = 6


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


@dataclass(frozen=True, eq=False)
class P4Data:
    """Problem data of P4 (unscaled, SI units of the model).

    Parameters
    ----------
    A, B, F : arrays (n, n), (n, m), (n, q)
        Discrete model ``x+ = A x + B u + F w``.
    W : (q, q) array
        Noise covariance (``W = 0`` allowed: deterministic case).
    Q, R, S : arrays
        Stage weights and terminal weight (S = P of (6.16) for the ISS result).
    N : int
        Horizon.
    Bx, xmax : (r, n), (r,)
        State chance constraints ``P(Bx[j] x(i) >= xmax[j]) <= px[j]``, i = 1..N.
    Cu, umax : (s, m), (s,)
        Input chance constraints ``P(Cu[j] u(i) >= umax[j]) <= pu[j]``, i = 0..N-1.
    Hf, hf : (f, n), (f,), optional
        Terminal set ``{x : Hf x <= hf}`` (rows with ``hf > 0``: the origin inside).
    p_xf : float
        Terminal probability (6.4).
    eps : float
        Linearisation knob of (6.15), ``0 < eps <= 1``.
    stability : bool
        Include the stability constraint (6.33).
    formulation : {"joint", "equality", "reduced", "thesis"}
        How the covariance LMIs are written (same optimum; see the module notes).
    eta : float
        Regularisation of the process noise in scaled coordinates: ``F W F' + eta I``
        at every step (so ``X(i) >= eta I``).
    x_scale, u_scale : arrays, optional
        Scales ``Tx``, ``Tu`` (default: from the constraint bounds and the
        steady-state covariance).
    feedback_horizon : int, optional
        Optimise the gains ``K(1..Nk)`` only and use ``K_LQ`` for ``K(Nk+1..N-1)``
        (``None``: all gains free, Problem P4 as in the thesis). The covariance after
        ``Nk`` then follows (6.7) as an affine expression, without LMIs: a restriction
        of P4 (every plan it finds is feasible for P4, its optimum is no better),
        several times faster for small ``Nk``.
    terminal_form : {"union", "facet", "mean"}
        Form of the terminal chance constraint (6.4) (module notes); ``"union"`` by default
        (conservative; studies choose, the chapter 6 study records its choice).
    first_stage : {"exact", "linearised"}
        Form of the chance constraints whose covariance is data (the states at i = 1, the input
        at i = 0): exact (6.14) or linearised (6.15) (module notes).
    state_error_cov : (n, n) array, optional
        ``P_e``: covariance of an error ``e`` orthogonal to the planned state, so that the constrained
        state is ``x(i) = xhat(i) + e(i)`` with ``Cov(x(i)) = X(i) + P_e`` at every ``i >= 1`` (the
        output-feedback SMPC, :mod:`smpc.output_feedback`: ``xhat`` the Kalman estimate, ``P_e`` its
        error covariance). It enters only the right sides of the state and terminal chance rows,
        ``rx - kx diag(Bx P_e Bx')``, the variance of (6.14) at ``i = 1``, and
        ``rf - kf diag(Hf P_e Hf')`` (:meth:`P4Problem.kappas`, :meth:`P4Problem.terminal_rows`): data,
        the structure of P4 is unchanged. ``None`` (default): perfect state information, as in the thesis.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    F: NDArray[np.float64]
    W: NDArray[np.float64]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    S: NDArray[np.float64]
    N: int
    Bx: NDArray[np.float64]
    xmax: NDArray[np.float64]
    Cu: NDArray[np.float64]
    umax: NDArray[np.float64]
    Hf: NDArray[np.float64] | None = None
    hf: NDArray[np.float64] | None = None
    p_xf: float = 0.6
    eps: float = 0.2
    stability: bool = True
    formulation: str = "joint"
    eta: float = 1e-6
    x_scale: NDArray[np.float64] | None = None
    u_scale: NDArray[np.float64] | None = None
    feedback_horizon: int | None = None
    terminal_form: str = "union"
    first_stage: str = "exact"
    state_error_cov: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.terminal_form not in TERMINAL_FORMS:
            raise ValidationError("terminal_form", f"expected one of {TERMINAL_FORMS}, got {self.terminal_form!r}")
        if self.first_stage not in FIRST_STAGE_FORMS:
            raise ValidationError("first_stage", f"expected one of {FIRST_STAGE_FORMS}, got {self.first_stage!r}")
        A = as_matrix("A", self.A)
        n = A.shape[0]
        B = as_matrix("B", self.B, rows=n)
        m = B.shape[1]
        F = as_matrix("F", self.F, rows=n)
        q = F.shape[1]
        W = symmetric_psd("W", self.W, size=q)
        Q = symmetric_psd("Q", self.Q, size=n)
        R = symmetric_psd("R", self.R, size=m, definite=True)
        S = symmetric_psd("S", self.S, size=n)
        N = positive_int("N", self.N, minimum=2)
        Bx = as_matrix("Bx", np.reshape(self.Bx, (-1, n)), cols=n)
        xmax = np.asarray(self.xmax, dtype=float).reshape(-1)
        if xmax.shape != (Bx.shape[0],):
            raise ValidationError("xmax", f"expected {Bx.shape[0]} bounds (one per row of Bx), got {xmax.size}")
        Cu = as_matrix("Cu", np.reshape(self.Cu, (-1, m)), cols=m)
        umax = np.asarray(self.umax, dtype=float).reshape(-1)
        if umax.shape != (Cu.shape[0],):
            raise ValidationError("umax", f"expected {Cu.shape[0]} bounds (one per row of Cu), got {umax.size}")
        for name, v in (("xmax", xmax), ("umax", umax)):
            if np.any(v <= 0) or not np.all(np.isfinite(v)):
                raise ValidationError(name, "the linearised tightening (6.15) needs finite bounds > 0 (write a lower "
                                            "bound x >= -a as P(-x >= a))")
        eps = real_scalar("eps", self.eps, positive=True, high=1.0)
        p_xf = real_scalar("p_xf", self.p_xf, positive=True, high=1.0)
        if self.formulation not in ("reduced", "thesis", "joint", "equality"):
            raise ValidationError("formulation", f"expected 'joint', 'equality', 'reduced' or 'thesis', got {self.formulation!r}")
        real_scalar("eta", self.eta, nonnegative=True)
        if self.feedback_horizon is not None:
            fh = positive_int("feedback_horizon", self.feedback_horizon)
            if fh > N - 1:
                raise ValidationError("feedback_horizon", f"must be <= N - 1 = {N - 1}, got {fh}")
        set_ = object.__setattr__
        if self.state_error_cov is not None:
            set_(self, "state_error_cov", symmetric_psd("state_error_cov", self.state_error_cov, size=n))
        for k, v in dict(A=A, B=B, F=F, W=W, Q=Q, R=R, S=S, N=N, Bx=Bx, xmax=xmax, Cu=Cu, umax=umax, eps=eps, p_xf=p_xf).items():
            set_(self, k, v)
        if (self.Hf is None) != (self.hf is None):
            raise ValidationError("Hf", "give both Hf and hf, or neither")
        if self.Hf is not None:
            Hf = as_matrix("Hf", self.Hf, cols=n)
            hf = np.asarray(self.hf, dtype=float).reshape(-1)
            if hf.shape != (Hf.shape[0],):
                raise ValidationError("hf", f"expected {Hf.shape[0]} values, got {hf.size}")
            if np.any(hf <= 0):
                raise ValidationError("hf", "the terminal set must contain the origin in its interior (hf > 0)")
            set_(self, "Hf", Hf)
            set_(self, "hf", hf)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]


@dataclass(frozen=True)
class P4Solution:
    """Solution of one P4 level (unscaled).

    Attributes
    ----------
    status : SolverStatus
    ubar : (N, m) array
    K : (N, m, n) array
        ``K(0) = 0``, ``K(i) = G(i) X(i)^-1``.
    xbar : (N+1, n) array
    X : (N+1, n, n) array
    U : (N, m, m) array
    objective : float
        The cost (6.8) of the plan (mean + variance, unscaled).
    mean_cost : float
        ``Jm`` (6.9): the ``V(x(t))`` of (6.18).
    solve_time_s : float
        Wall time of the solve (cvxpy + solver).
    raw_status : str
    """

    status: SolverStatus
    ubar: NDArray[np.float64] | None
    K: NDArray[np.float64] | None
    xbar: NDArray[np.float64] | None
    X: NDArray[np.float64] | None
    U: NDArray[np.float64] | None
    objective: float
    mean_cost: float
    solve_time_s: float
    raw_status: str
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """An answer with a plan (optimal or inaccurate)."""
        return self.status in (SolverStatus.OPTIMAL, SolverStatus.INACCURATE) and self.ubar is not None


def _sym(M: NDArray[np.float64]) -> NDArray[np.float64]:
    return 0.5 * (M + M.T)


class _DirectClarabel:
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
        for k, v in settings.items():  # names checked by P4Problem
            setattr(self._settings, k, v)
        id2new: dict[int, Any] = {}
        for red, inv in zip(chain.reductions, inverse):
            if isinstance(red, CvxAttr2Constr) and inv:
                id2new = inv[0]
        self._index: dict[int, NDArray[np.intp]] = {}
        for v in _leaves(variables):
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
        self.iterations = int(sol.iterations)
        status = self._status_map.get(str(sol.status), cp.SOLVER_ERROR)
        if status == cp.SOLVER_ERROR:  # keep Clarabel's own word (NumericalError, InsufficientProgress, ...)
            return f"solver_error: Clarabel status {sol.status}", None
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return status, None
        x = np.asarray(sol.x, dtype=float)
        return status, {vid: x[idx] for vid, idx in self._index.items()}


def _leaves(variables: dict[str, Any]) -> list[Any]:
    """The cvxpy Variables among the level's named objects (lists flattened, data entries skipped)."""
    out = []
    for key in ("ub", "xb", "X", "G", "U"):
        obj = variables.get(key)
        for v in obj if isinstance(obj, list) else [obj]:
            if isinstance(v, cp.Variable):
                out.append(v)
    return out


class P4Problem:
    """All levels of P4 for one configuration; each compiled once, then re-solved with new parameters.

    Parameters
    ----------
    data : P4Data
    solver : str
        cvxpy solver name (``"CLARABEL"`` default, ``"SCS"``, ``"MOSEK"`` when licensed).
    solver_options : dict, optional
        Solver settings (Clarabel's defaults otherwise). Clarabel's Ruiz equilibration
        (``equilibrate_enable``) is problem-dependent here: P4 is already scaled (see "Numerics"),
        and on the chapter 6 closed loop (W = 4e-4) switching it off saves a third of the
        interior-point iterations (joint formulation, first 30 states: 31.4 -> 21.4 per solve; the
        reduced one over 250 steps: 21.7 -> 17.4), while at W = 0 (no noise,
        LMIs held up by ``eta`` only) it doubles them (16 -> 35) and loses accuracy; so it stays on
        unless a study switches it off (the shipped ``chapter6`` study does).
    interface : {"direct", "cvxpy"}, optional
        ``"direct"`` (default with Clarabel): cvxpy compiles each level once and Clarabel is then
        driven directly (:class:`_DirectClarabel`); ``"cvxpy"``: ``Problem.solve`` every time
        (the only choice for other solvers, and the independent check of the direct path).
    time_limit_s : float, optional
        Wall-time limit of one solve [s]: passed to the solver where it has one (Clarabel's
        ``time_limit``, SCS's ``time_limit_secs``) and enforced at the boundary as well (the caller
        stops waiting; the answer is ``MAX_ITERATIONS`` with ``raw_status`` "solver_error: timed out ...").

    Failures: :meth:`solve` never raises for a solver's sake. A panic, an exception anywhere in the
    solve (the solver, cvxpy, the recovery of the gains), a time-out or a non-finite plan gives a
    :class:`P4Solution` with status ``ERROR`` (``MAX_ITERATIONS`` for a time-out), no plan and the
    message in ``raw_status`` and ``info["error"]``. Invalid arguments still raise ``ValidationError``.
    """

    def __init__(self, data: P4Data, *, solver: str = "CLARABEL", solver_options: dict[str, Any] | None = None,
                 interface: str | None = None, time_limit_s: float | None = None) -> None:
        structured = solver == "structured"
        if structured:  # the structured solver answers, Clarabel (direct) is its reference and fallback
            solver = "CLARABEL"
        elif solver in ("clarabel", "scs"):
            solver = solver.upper()
        if solver not in cp.installed_solvers():
            raise ValidationError("solver", f"{solver!r} is not installed; available: {cp.installed_solvers()}")
        if interface is None:
            interface = "direct" if solver == "CLARABEL" else "cvxpy"
        if interface not in ("direct", "cvxpy"):
            raise ValidationError("interface", f"expected 'direct' or 'cvxpy', got {interface!r}")
        if interface == "direct" and solver != "CLARABEL":
            raise ValidationError("interface", f"'direct' drives Clarabel only; use interface='cvxpy' for {solver!r}")
        if time_limit_s is not None:
            time_limit_s = real_scalar("time_limit_s", time_limit_s, positive=True)
        self.time_limit_s = time_limit_s
        self.data = data
        self.solver = solver
        self.interface = interface
        self.solver_options = dict(solver_options or {})
        if interface == "direct":  # named up front, not at the first solve
            import clarabel

            known = clarabel.DefaultSettings()
            for k in self.solver_options:
                if not hasattr(known, k):
                    raise ValidationError("solver_options", f"{k!r} is not a Clarabel setting")
        self._scale()
        self._levels: dict[Level, tuple[cp.Problem, dict[str, Any]]] = {}
        self._direct: dict[Level, _DirectClarabel] = {}
        self.compile_count = 0
        self.last_iterations: int | None = None
        self._relaxed: Any = None
        self.structured: Any = None
        if structured and data.feedback_horizon is None:  # K_LQ after Nk is not its structure: Clarabel answers
            from smpc.sdp.structured import StructuredP4

            self.structured = StructuredP4(self)

    # ------------------------------------------------------------------ scaling
    def _scale(self) -> None:
        d = self.data
        n, m = d.n, d.m
        su0 = np.ones(m)
        for j in range(m):
            rows = np.abs(d.Cu[:, j]) > 0
            if np.any(rows):
                su0[j] = np.min(d.umax[rows] / np.abs(d.Cu[rows, j]))
        if d.x_scale is None:
            # constrained states: their tightest bound; the others: their natural spread when the
            # input moves at its bound under the LQ loop, sqrt(diag(dlyap(Ac, B diag(su^2) B')))
            from smpc.lqr import dlqr  # local import keeps module import light

            K = dlqr(d.A, d.B, d.Q, d.R).K
            Ac = d.A + d.B @ K
            try:
                Xu = scipy.linalg.solve_discrete_lyapunov(Ac, d.B @ np.diag(su0**2) @ d.B.T)
                sx = np.sqrt(np.clip(np.diag(Xu), 0, None))
            except (np.linalg.LinAlgError, ValueError):
                sx = np.ones(n)
            for j in range(n):
                rows = np.abs(d.Bx[:, j]) > 0
                if np.any(rows):
                    sx[j] = np.min(d.xmax[rows] / np.abs(d.Bx[rows, j]))
                if not sx[j] > 0:
                    sx[j] = 1.0
        else:
            sx = np.asarray(d.x_scale, dtype=float).reshape(n)
        if d.u_scale is None:
            su = su0
        else:
            su = np.asarray(d.u_scale, dtype=float).reshape(m)
        if np.any(sx <= 0) or np.any(su <= 0):
            raise ValidationError("x_scale", "scales must be positive")
        self.Tx, self.Tu = np.diag(sx), np.diag(su)
        Txi, Tui = np.diag(1 / sx), np.diag(1 / su)
        self.As = Txi @ d.A @ self.Tx
        self.Bs = Txi @ d.B @ self.Tu
        self.Fs = Txi @ d.F
        self.Qs = _sym(self.Tx @ d.Q @ self.Tx)
        self.Rs = _sym(self.Tu @ d.R @ self.Tu)
        self.Ss = _sym(self.Tx @ d.S @ self.Tx)
        self.Bxs = d.Bx @ self.Tx
        self.Cus = d.Cu @ self.Tu
        self.Hfs = None if d.Hf is None else d.Hf @ self.Tx
        self.X1s = _sym(self.Fs @ d.W @ self.Fs.T) + d.eta * np.eye(d.n)
        from smpc.lqr import dlqr

        self.K_fixed = dlqr(d.A, d.B, d.Q, d.R).K
        self.K_fixed_s = Tui @ self.K_fixed @ self.Tx
        self.cost_scale = max(1.0, float(np.trace(self.Ss)))

    # ------------------------------------------------------------------ building
    def _build(self, level: Level) -> tuple[cp.Problem, dict[str, Any]]:
        """P4 at ``level`` in DPP form: variables, the mean and covariance dynamics (6.6), (6.23)-(6.25),
        the level's chance constraints (6.15) and the cost and stability constraint (6.26)-(6.33)."""
        d = self.data
        n, m, N = d.n, d.m, d.N
        A, B = self.As, self.Bs
        P: dict[str, Any] = {
            "x": cp.Parameter(n, name="x"),
            "stab": cp.Parameter(name="stability_bound"),
        }
        ub = cp.Variable((N, m), name="ubar")
        xb = cp.Variable((N, n), name="xbar")  # xbar(1..N)
        FWFs = _sym(self.Fs @ d.W @ self.Fs.T) + d.eta * np.eye(n)  # regularised process noise (see notes)
        Nk = N - 1 if d.feedback_horizon is None else d.feedback_horizon
        Kf = self.K_fixed_s
        Acf = A + B @ Kf
        X: list[Any] = [np.zeros((n, n)), self.X1s]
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
        if not prob.is_dcp(dpp=True):  # pragma: no cover - a construction error
            raise RuntimeError("P4 is not DPP-compliant")
        P.update(ub=ub, xb=xb, X=X, G=G, U=U)
        self.compile_count += 1
        return prob, P

    def _dynamics(self, P: dict[str, Any], ub: Any, xb: Any, X: list[Any], G: list[Any], U: list[Any],
                  FWFs: NDArray[np.float64], Nk: int) -> list[Any]:
        """The mean recursion (6.6) and the covariance LMIs of the formulation in force (6.23)-(6.25)."""
        d = self.data
        n, N = d.n, d.N
        A, B = self.As, self.Bs
        thesis = d.formulation == "thesis"
        cons: list[Any] = []
        cons.append(xb[0] == A @ P["x"] + B @ ub[0])
        for i in range(1, N):
            cons.append(xb[i] == A @ xb[i - 1] + B @ ub[i])
        q = self.Fs.shape[1]
        for i in range(1, Nk + 1):
            AXBG = A @ X[i] + B @ G[i]
            if thesis:
                FW = self.Fs @ d.W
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
            r, s = self.Bxs.shape[0], self.Cus.shape[0]
            if r:
                P["kx"] = cp.Parameter(r, nonneg=True, name="kappa_x")
                P["rx1"] = cp.Parameter(r, name="rhs_x1")
                P["rx"] = cp.Parameter(r, name="rhs_x")
                cons.append(self.Bxs @ xb[0] <= P["rx1"])
                lin = P["rx"]
                for i in range(2, N + 1):
                    var = cp.sum(cp.multiply(self.Bxs @ X[i], self.Bxs), axis=1)
                    cons.append(self.Bxs @ xb[i - 1] + cp.multiply(P["kx"], var) <= lin)
            if s:
                P["ku"] = cp.Parameter(s, nonneg=True, name="kappa_u")
                P["ru"] = cp.Parameter(s, name="rhs_u")
                P["ru0"] = cp.Parameter(s, name="rhs_u0")
                cons.append(self.Cus @ ub[0] <= P["ru0"])
                linu = P["ru"]
                for i in range(1, N):
                    varu = cp.sum(cp.multiply(self.Cus @ U[i], self.Cus), axis=1)
                    cons.append(self.Cus @ ub[i] + cp.multiply(P["ku"], varu) <= linu)
            if level is Level.P3 and self.Hfs is not None:
                kf, rf = self.terminal_rows()
                if not np.any(kf):  # mean-only terminal constraint (Remark 1)
                    cons.append(self.Hfs @ xb[N - 1] <= rf)
                else:
                    varf = cp.sum(cp.multiply(self.Hfs @ X[N], self.Hfs), axis=1)
                    cons.append(self.Hfs @ xb[N - 1] + cp.multiply(kf, varf) <= rf)
        else:
            if level in (Level.P3pp,) and self.Bxs.shape[0]:
                for i in range(1, N + 1):
                    cons.append(self.Bxs @ xb[i - 1] <= d.xmax)
            if level in (Level.P3pp, Level.P3ppp):
                for i in range(N):
                    cons.append(self.Cus @ ub[i] <= d.umax)
            elif level is Level.P3iv:
                cons.append(self.Cus @ ub[0] <= d.umax)
        return cons

    def _cost_and_stability(self, P: dict[str, Any], ub: Any, xb: Any, X: list[Any], G: list[Any],
                            U: list[Any]) -> tuple[Any, list[Any]]:
        """The expected cost (6.9), (6.10) (scaled) and the stability constraint (6.33) on its mean part;
        with the thesis formulation through the Gamma and Phi LMIs (6.26)-(6.32)."""
        d = self.data
        n, m, N = d.n, d.m, d.N
        thesis = d.formulation == "thesis"
        cons: list[Any] = []
        Qs, Rs, Ss = self.Qs, self.Rs, self.Ss
        c0 = self.cost_scale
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
                XG = cp.vstack([X[i], G[i]]) if i >= 1 else None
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

    def terminal_form_in_force(self) -> str:
        """The terminal constraint's form in force: ``data.terminal_form``, or ``"mean"`` when ``p_xf = 1``."""
        return "mean" if self.data.p_xf >= 1.0 else self.data.terminal_form

    def terminal_rows(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Slopes and right sides of the terminal rows, ``Hf xbar(N) + kf * diag(Hf X(N) Hf') <= rf``.

        ``kf = (1 - p) / (2 eps hf p)`` and ``rf = (1 - eps/2) hf`` (6.15) with ``p = p_xf``
        (``"facet"``) or ``p_xf / rows`` (``"union"``); ``kf = 0``, ``rf = hf`` for ``"mean"``.
        ``None`` without a terminal set.
        """
        d = self.data
        if d.Hf is None or d.hf is None:
            return None
        form = self.terminal_form_in_force()
        if form == "mean":
            return np.zeros_like(d.hf), d.hf.copy()
        pj = d.p_xf / d.Hf.shape[0] if form == "union" else d.p_xf
        kf, rf = (1 - pj) / (2 * d.eps * d.hf * pj), (1 - d.eps / 2) * d.hf
        if d.state_error_cov is not None:  # Cov(x(N)) = X(N) + P_e: the P_e part is data
            rf = rf - kf * self.error_variance(d.Hf)
        return kf, rf

    def error_variance(self, rows: ArrayLike) -> NDArray[np.float64]:
        """``diag(rows P_e rows')`` for (unscaled) constraint rows (k, n); zeros without ``state_error_cov``."""
        b = np.asarray(rows, dtype=float).reshape(-1, self.data.n)
        if self.data.state_error_cov is None:
            return np.zeros(b.shape[0])
        return np.einsum("ij,jk,ik->i", b, self.data.state_error_cov, b)

    def level(self, level: Level) -> tuple[cp.Problem, dict[str, Any]]:
        """The compiled problem of a level (built on first use)."""
        if level not in self._levels:
            self._levels[level] = self._build(level)
        return self._levels[level]

    # ------------------------------------------------------------------ solving
    def certify_infeasible(self, level: Level, x: ArrayLike, px: ArrayLike, pu: ArrayLike,
                           stability_bound: float = math.inf) -> Any:
        """Try to prove ``level`` infeasible at ``x`` without the SDP solver
        (:class:`smpc.sdp.certify.RelaxedLevels`; an :class:`~smpc.sdp.certify.InfeasibilityCertificate`)."""
        if self._relaxed is None:
            from smpc.sdp.certify import RelaxedLevels

            self._relaxed = RelaxedLevels(self)
        return self._relaxed.certify(level, x, px, pu, stability_bound)

    def kappas(self, px: ArrayLike, pu: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Parameter values for probabilities ``px`` (r,), ``pu`` (s,): (6.15) slopes and the exact i = 1 bound."""
        d = self.data
        px = np.asarray(px, dtype=float).reshape(-1)
        pu = np.asarray(pu, dtype=float).reshape(-1)
        out: dict[str, NDArray[np.float64]] = {}
        # p = 1 (Remark 1): the exact mean constraint b' xbar <= xmax, not the linearised (1 - eps/2) xmax
        if d.Bx.shape[0]:
            out["kx"] = (1 - px) / (2 * d.eps * d.xmax * px)
            out["rx"] = np.where(px >= 1.0, d.xmax, (1 - d.eps / 2) * d.xmax)
            var1 = np.einsum("ij,jk,ik->i", self.Bxs, self.X1s, self.Bxs)
            if d.state_error_cov is not None:  # Cov(x(i)) = X(i) + P_e (output feedback): the P_e part is data
                var_e = self.error_variance(d.Bx)
                var1 = var1 + var_e
            if d.first_stage == "exact":  # (6.14): convex where the covariance is data
                out["rx1"] = d.xmax - np.sqrt(np.clip(var1, 0, None)) * np.sqrt((1 - px) / px)
            else:  # (6.15), as at every other stage
                out["rx1"] = out["rx"] - out["kx"] * var1
            if d.state_error_cov is not None:
                out["rx"] = out["rx"] - out["kx"] * var_e
        if d.Cu.shape[0]:
            out["ku"] = (1 - pu) / (2 * d.eps * d.umax * pu)
            out["ru"] = np.where(pu >= 1.0, d.umax, (1 - d.eps / 2) * d.umax)
            # u(0) has zero variance: exact (6.14) is u(0) <= umax, linearised (6.15) (1 - eps/2) umax
            out["ru0"] = d.umax.copy() if d.first_stage == "exact" else out["ru"].copy()
        return out

    def solve(self, level: Level, x: ArrayLike, px: ArrayLike, pu: ArrayLike, stability_bound: float = math.inf) -> P4Solution:
        """Solve one level at state ``x`` (unscaled) with probabilities ``px``, ``pu``.

        ``stability_bound`` is the right side of (6.33) in the model's cost units
        (``inf``: no bound this step, e.g. stability disabled). Never raises for the solver's sake
        (see the class notes): a failure is a status.
        """
        t0 = time.perf_counter()
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (self.data.n,):
            raise ValidationError("x", f"expected {self.data.n} states, got shape {np.shape(x)}")
        if not np.all(np.isfinite(xv)):
            return self._failed(SolverStatus.ERROR, "solver_error: non-finite state (no solve)", t0)
        call = call_guarded(self._solve, level, xv, px, pu, stability_bound)
        if not call.ok:
            return self._failed(SolverStatus.ERROR, f"solver_error: {call.error}", t0, call.traceback)
        sol = call.value
        if sol.feasible and not all_finite(sol.ubar, sol.K, sol.xbar, sol.X, sol.U, sol.objective):
            return self._failed(SolverStatus.ERROR, f"solver_error: non-finite plan (solver said {sol.raw_status})", t0)
        if str(sol.raw_status).startswith("solver_error: timed out"):
            return self._failed(SolverStatus.MAX_ITERATIONS, sol.raw_status, t0)
        return sol

    @staticmethod
    def _failed(status: SolverStatus, message: str, t0: float, tb: str = "") -> P4Solution:
        info: dict[str, Any] = {"error": message}
        if tb:
            info["traceback"] = tb
        return P4Solution(status, None, None, None, None, None, math.nan, math.nan, time.perf_counter() - t0, message, info)

    def _solve(self, level: Level, x: NDArray[np.float64], px: ArrayLike, pu: ArrayLike, stability_bound: float) -> P4Solution:
        d = self.data
        xs = np.linalg.solve(self.Tx, np.asarray(x, dtype=float).reshape(d.n))
        if self.structured is not None:
            sol = self._solve_structured(level, xs, px, pu, stability_bound)
            if sol is not None:
                return sol
        sol = self._solve_clarabel(level, xs, px, pu, stability_bound)
        sol.info.setdefault("solver", self.solver.lower())
        if self.structured is not None:
            sol.info.update(fallback=True, structured=self._structured_info)
        return sol

    def _stability_rhs(self, xs: NDArray[np.float64], stability_bound: float) -> float:
        """The right side of the stability constraint as the level writes it (scaled state ``xs``)."""
        d = self.data
        x_cost = float(xs @ self.Qs @ xs)
        x = self.Tx @ xs
        if math.isfinite(stability_bound):
            bound = stability_bound
        else:  # inactive: any value above every plan's mean cost; a huge one hurts the solver
            xi, j0 = np.asarray(x, dtype=float).reshape(d.n), 0.0
            for _ in range(d.N):
                j0 += float(xi @ d.Q @ xi)
                xi = d.A @ xi
            j0 += float(xi @ d.S @ xi)
            bound = 100.0 * max(1.0, j0 + float(np.max(np.linalg.eigvalsh(d.S))) * float(np.asarray(x) @ np.asarray(x)))
        return bound if d.formulation == "thesis" else bound - x_cost

    def _solve_structured(self, level: Level, xs: NDArray[np.float64], px: ArrayLike, pu: ArrayLike,
                          stability_bound: float) -> P4Solution | None:
        """The structured solver's certified answer, or None (then Clarabel answers)."""
        from smpc.sdp.structured import structured_solution

        t0 = time.perf_counter()
        try:
            stab = self._stability_rhs(xs, stability_bound)
            if self.data.formulation == "thesis":
                stab -= float(xs @ self.Qs @ xs)
            res = self.structured.solve(level, xs, np.asarray(px, dtype=float).reshape(-1),
                                        np.asarray(pu, dtype=float).reshape(-1), stab)
        except Exception as exc:  # noqa: BLE001 - a fault of the structured solver hands the level to Clarabel
            self._structured_info = {"status": "error", "reason": f"{type(exc).__name__}: {exc}"}
            return None
        self._structured_info = {"status": res.status, "reason": res.reason, "iterations": res.iterations,
                                 "evaluations": res.evaluations}
        return structured_solution(self, res, time.perf_counter() - t0)

    def _solve_clarabel(self, level: Level, xs: NDArray[np.float64], px: ArrayLike, pu: ArrayLike,
                        stability_bound: float) -> P4Solution:
        """The level solved by the cvxpy-compiled problem (Clarabel direct, or ``Problem.solve``)."""
        prob, P = self.level(level)
        P["x"].value = xs
        vals = self.kappas(px, pu)
        for k in ("kx", "rx1", "rx", "ku", "ru", "ru0"):
            if k in P:
                P[k].value = vals[k]
        P["stab"].value = self._stability_rhs(xs, stability_bound)
        t0 = time.perf_counter()
        values: dict[int, NDArray[np.float64]] | None = None
        if self.interface == "direct" and level not in self._direct:
            try:
                self._direct[level] = _DirectClarabel(prob, P, self.solver_options, self.time_limit_s)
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
                values = {v.id: np.asarray(v.value) for v in _leaves(P)}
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
        Tx, Tu = self.Tx, self.Tu

        def val(obj: Any) -> NDArray[np.float64]:  # a variable's value, or an affine expression of them
            if isinstance(obj, cp.Variable):
                return values[obj.id]
            if isinstance(obj, np.ndarray):
                return obj
            for v in obj.variables():
                v.value = _sym(values[v.id]) if v.attributes.get("symmetric") else values[v.id]
            return np.asarray(obj.value)

        ubs = val(P["ub"])
        xbs = np.vstack([xs, val(P["xb"])])
        Xs = [np.zeros((n, n)), self.X1s] + [val(P["X"][i]) for i in range(2, N + 1)]
        Ks = [np.zeros((m, n))]
        Us = [np.zeros((m, m))]
        for i in range(1, N):
            Gi = val(P["G"][i])
            Ks.append(np.linalg.solve(_sym(Xs[i]).T, Gi.T).T)
            Us.append(val(P["U"][i]))
        return self.plan_solution(ubs, xbs, Xs, Ks, Us, status, dt, raw)

    def plan_solution(self, ubs: NDArray[np.float64], xbs: NDArray[np.float64], Xs: Any, Ks: Any, Us: Any,
                      status: SolverStatus, dt: float, raw: str) -> P4Solution:
        """A :class:`P4Solution` (unscaled, with the plan's costs) from the scaled plan: ``ubs`` (N, m),
        ``xbs`` (N+1, n), ``Xs`` (N+1) x (n, n), ``Ks`` (N) x (m, n), ``Us`` (N) x (m, m)."""
        d = self.data
        N = d.N
        Tx, Tu = self.Tx, self.Tu
        ubar = ubs @ Tu.T
        xbar = xbs @ Tx.T
        sx, su = np.diag(Tx), np.diag(Tu)  # the scales are diagonal: T M T' = M * outer(s, s)
        Xa = np.asarray(Xs, dtype=float)
        X = 0.5 * (Xa + Xa.transpose(0, 2, 1)) * np.outer(sx, sx)
        K = np.asarray(Ks, dtype=float) * np.outer(su, 1 / sx)
        Ua = np.asarray(Us, dtype=float)
        U = 0.5 * (Ua + Ua.transpose(0, 2, 1)) * np.outer(su, su)
        Q, R, S = d.Q, d.R, d.S
        mean = float(np.einsum("ij,jk,ik->", xbar[:N], Q, xbar[:N]) + np.einsum("ij,jk,ik->", ubar, R, ubar)
                     + xbar[N] @ S @ xbar[N])
        KXK = np.einsum("imn,inp,iqp->imq", K, X[:N], K)
        var = float(np.einsum("jk,ikj->", Q, X[:N]) + np.einsum("jk,ikj->", R, KXK) + np.trace(S @ X[N]))
        return P4Solution(status, ubar, K, xbar, X, U, mean + var, mean, dt, raw)
