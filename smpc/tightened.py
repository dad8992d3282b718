"""Offline-tightened stochastic MPC as a parametric QP (the fallback of the SDP controller).

Idea
----
Fix the feedback of the law (6.5), ``u(i) = ubar(i) + K (x(i) - xbar(i))`` (``K = K_LQ`` of
:func:`smpc.lqr.dlqr` unless given; convention ``u = K x``, closed loop ``A + B K``). Then the
covariances no longer depend on the decision variables and are computed **once**, offline, by
(6.7) from ``X(0) = 0`` (the state is measured / estimated)::

    X(i+1) = (A + B K) X(i) (A + B K)' + F W F',        U(i) = K X(i) K'        (6.7), (6.24)

Every chance constraint (6.2) ``P(b'x(i) >= xmax) <= p`` becomes, by the exact Cantelli bound
(6.14), the *linear* constraint on the mean

    b' xbar(i) <= xmax - sqrt(b' X(i) b) sqrt((1 - p)/p),        i = 1..N   (states)
    c' ubar(i) <= umax - sqrt(c' U(i) c) sqrt((1 - p)/p),        i = 0..N-1 (inputs)

(``U(0) = 0``: the first input is not tightened). The expected cost (6.3) = (6.9) + (6.10) and
the variance part (6.10) is a constant, so the QP minimises the mean cost (6.9) with ``S = P``
of (6.16). The terminal set ``Xf`` of (6.17) is the maximal positively invariant set of
``A + B K_LQ`` under the *untightened* state and input bounds (as in
:class:`smpc.stochastic.StochasticMPC`); its chance version (6.4) is
:func:`smpc.sets.tighten_polytope` of ``Xf`` with ``X(N)`` and ``p_xf`` (Cantelli per facet and a
union bound). When that set is empty (the arm's example: 49 facets, ``p_i = 0.6/49``), the
controller falls back to the mean-only terminal constraint ``xbar(N) in Xf`` (Remark 1 at
``p_xf = 1``) and says so in :attr:`TightenedSMPC.terminal_mean_only`.

The QP (condensed with :func:`smpc.qp.condensed.condense`, decision ``z = [ubar(0); ...;
ubar(N-1)]``)::

    minimise  0.5 z' H z + (F_x x)' z        subject to   A z <= b0 + E x

with every row scaled to unit 2-norm in ``z`` (the scaling of :class:`~smpc.qp.condensed.CondensedQP`)
and ordered ``[input rows, state rows, terminal rows]``; everything but ``x`` is computed here
once (:class:`TightenedQP`), which is what the C code generator of :mod:`rt.codegen` exports.

Relaxation ladder and exit codes
--------------------------------
When the QP is infeasible the controller drops constraint groups in the order of Algorithm 1
(Table 6.1; only the groups named in ``TightenedConfig.relax``) and reports the code of the
step that succeeded:

==== ====================================================================================
code meaning
==== ====================================================================================
0    all tightened constraints (the analogue of P3 in Table 6.1)
1    terminal (final-region) constraint removed (Table 6.1 code 1)
3    variance terms removed as well: the chance constraints on the means only, ``delta = 0``
     (Remark 1, Table 6.1 code 3); the bounds ``b0_mean`` instead of ``b0``
4    state constraints removed as well, only the input constraints kept (code 4; their bounds
     are the means' when level 3 is in the ladder, the tightened ones otherwise)
7    (beyond Table 6.1) no QP level feasible or the solver failed: the saturated LQR law
     ``u = clip(K_LQ x, u_lo, u_hi)`` on the untightened input box is applied, the status is
     the last level's (``INFEASIBLE`` when infeasible) and ``info["fallback"] = True``
==== ====================================================================================

A level whose tightened two-sided state bounds cross at some step (``upper + lower < 0``: no
mean satisfies both; the arm's ``|chi4| <= 0.02`` from step 5 on, whose Cantelli back-off
exceeds the bound) can never be feasible; it is detected offline
(:attr:`TightenedQP.never_feasible`) and skipped, which changes no result.

The controller regulates to the origin (shift the model coordinates for another equilibrium, as
for :class:`~smpc.stochastic.StochasticMPC`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.constraints import ChanceConstraint, StackedConstraints, check_constraints, input_box, stack_constraints
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.lqr import dlqr, terminal_cost
from smpc.propagation import constant_gain, propagate
from smpc.qp.backends import get_backend, known_backends
from smpc.qp.condensed import MPCProblem, condense
from smpc.sets import Polytope, terminal_set, tighten_polytope
from smpc.systems import LTISystem
from smpc.tightening import tightened_bounds
from smpc.validation import as_matrix, check_solver_options, positive_int, real_scalar, symmetric_psd

__all__ = [
    "EXIT_ALL",
    "EXIT_NO_TERMINAL",
    "EXIT_MEAN_ONLY",
    "EXIT_INPUTS_ONLY",
    "EXIT_FALLBACK",
    "ROW_INPUT",
    "ROW_STATE",
    "ROW_TERMINAL",
    "TightenedConfig",
    "TightenedQP",
    "TightenedPlan",
    "TightenedSMPC",
    "build_tightened_qp",
]

#: exit codes (module docstring)
EXIT_ALL = 0
EXIT_NO_TERMINAL = 1
EXIT_MEAN_ONLY = 3
EXIT_INPUTS_ONLY = 4
EXIT_FALLBACK = 7

#: row kinds of :class:`TightenedQP`
ROW_INPUT = 0
ROW_STATE = 1
ROW_TERMINAL = 2

_RELAX_GROUPS = ("terminal", "mean", "state")


def _ro(a: ArrayLike) -> NDArray[np.float64]:
    arr = np.ascontiguousarray(np.array(a, dtype=float))
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class TightenedConfig:
    """Tuning of :class:`TightenedSMPC` (defaults: the example of thesis 6.6).

    Parameters
    ----------
    N : int
        Horizon [samples] (20).
    p_xf : float
        Terminal probability of (6.4) in ``(0, 1]`` (0.6; ``1`` imposes ``xbar(N) in Xf``).
    terminal : {"mpi", "none"}
        Terminal set (6.17) or none.
    terminal_allocation : {"bonferroni", "per_face"}
        How ``p_xf`` is split over the facets of ``Xf`` (:func:`smpc.sets.tighten_polytope`).
    relax : tuple of {"terminal", "mean", "state"}
        Constraint groups that may be dropped, in this order, when the QP is infeasible
        (module docstring); ``()`` goes straight to the saturated LQR fallback.
    backend : str
        QP backend of :mod:`smpc.qp.backends` (``"piqp"`` default, ``"daqp"``, ...).
    backend_settings : dict or None
        Deprecated name of ``solver_options`` (accepted with a ``DeprecationWarning``).
    K : (m, n) array or None
        Fixed feedback for the covariance propagation (``u = K x``); ``None``: ``K_LQ``.
        The terminal ingredients always use ``K_LQ`` (6.16)-(6.17).
    solver_options : dict
        Options of the QP backend in the solver's own names.
    """

    N: int = 20
    p_xf: float = 0.6
    terminal: str = "mpi"
    terminal_allocation: Literal["bonferroni", "per_face"] = "bonferroni"
    relax: tuple[str, ...] = ("terminal", "mean", "state")
    backend: str = "piqp"
    backend_settings: dict[str, Any] | None = None
    K: Any = None
    solver_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        positive_int("N", self.N)
        real_scalar("p_xf", self.p_xf, positive=True, high=1.0)
        if self.terminal not in ("mpi", "none"):
            raise ValidationError("terminal", f"expected 'mpi' or 'none', got {self.terminal!r}")
        if self.terminal_allocation not in ("bonferroni", "per_face"):
            raise ValidationError("terminal_allocation", f"expected 'bonferroni' or 'per_face', got {self.terminal_allocation!r}")
        if not isinstance(self.relax, tuple) or any(r not in _RELAX_GROUPS for r in self.relax):
            raise ValidationError("relax", f"expected a tuple of {_RELAX_GROUPS}, got {self.relax!r}")
        if len(set(self.relax)) != len(self.relax):
            raise ValidationError("relax", f"groups must not repeat, got {self.relax!r}")
        if not isinstance(self.backend, str) or self.backend not in known_backends():
            raise ValidationError("backend", f"expected one of {known_backends()}, got {self.backend!r}")
        options = check_solver_options(self.solver_options, "backend_settings", self.backend_settings)
        object.__setattr__(self, "solver_options", options)
        object.__setattr__(self, "backend_settings", None)


@dataclass(frozen=True, eq=False)
class TightenedQP:
    """The parametric QP ``min 0.5 z'Hz + (F_x x)'z  s.t.  A z <= b0 + E x`` (everything offline).

    Attributes
    ----------
    H : (nz, nz) array
        Hessian of the mean cost (6.9) (``2 (Bbar'Qbar Bbar + Rbar)``), positive definite.
    F_x : (nz, n) array
        Linear term ``f = F_x x``.
    A : (nc, nz) array
        Constraint rows, unit 2-norm each, ordered [inputs, states, terminal].
    b0 : (nc,) array
        Constant part of the right-hand sides (the tightened bounds (6.14), scaled).
    b0_mean : (nc,) array
        The same with the untightened bounds (mean-only constraints, exit code 3).
    E : (nc, n) array
        State-dependent part: ``b(x) = b0 + E x``.
    kind : (nc,) int array
        :data:`ROW_INPUT`, :data:`ROW_STATE` or :data:`ROW_TERMINAL` per row.
    step : (nc,) int array
        Horizon step of each row (``i`` of ``u(i)`` or ``x(i)``; ``N`` for terminal rows).
    levels : tuple of (int, (nc,) bool array, bool)
        The relaxation ladder: ``(exit_code, rows kept, mean_only)``, first level all rows.
    never_feasible : tuple of bool
        Per level: infeasible for every ``x`` (crossing tightened bounds), skipped by the controller.
    n_states, n_inputs, N : int
    """

    H: NDArray[np.float64]
    F_x: NDArray[np.float64]
    A: NDArray[np.float64]
    b0: NDArray[np.float64]
    b0_mean: NDArray[np.float64]
    E: NDArray[np.float64]
    kind: NDArray[np.int64]
    step: NDArray[np.int64]
    levels: tuple[tuple[int, NDArray[np.bool_], bool], ...]
    never_feasible: tuple[bool, ...]
    n_states: int
    n_inputs: int
    N: int

    @property
    def n_variables(self) -> int:
        """``nz = N m``."""
        return int(self.H.shape[0])

    @property
    def n_constraints(self) -> int:
        """``nc``."""
        return int(self.A.shape[0])

    def linear_term(self, x: ArrayLike) -> NDArray[np.float64]:
        """``f = F_x x`` (nz,)."""
        return self.F_x @ np.asarray(x, dtype=float)

    def rhs(self, x: ArrayLike, mean_only: bool = False) -> NDArray[np.float64]:
        """``b = b0 + E x`` (nc,) (``b0_mean`` when ``mean_only``)."""
        return (self.b0_mean if mean_only else self.b0) + self.E @ np.asarray(x, dtype=float)


@dataclass(frozen=True, eq=False)
class TightenedPlan:
    """The plan at one sample: ``ubar`` (N, m), predicted means ``xbar`` (N+1, n), the offline
    covariances ``X`` (N+1, n, n) and ``U`` (N, m, m), and the exit code of the level used."""

    ubar: NDArray[np.float64]
    xbar: NDArray[np.float64]
    X: NDArray[np.float64]
    U: NDArray[np.float64]
    exit_code: int


def _input_box(su: StackedConstraints, m: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Untightened box ``lo <= u <= hi`` implied by the single-input input constraints."""
    return input_box(su, m)


def build_tightened_qp(A: NDArray, B: NDArray, Q: NDArray, R: NDArray, P: NDArray, N: int,
                       sx: StackedConstraints, su: StackedConstraints, tight_x: NDArray, tight_u: NDArray,
                       terminal: Polytope | None, relax: tuple[str, ...]) -> TightenedQP:
    """Assemble :class:`TightenedQP` from the tightened bounds.

    Parameters
    ----------
    A, B : arrays
        Discrete model.
    Q, R, P : arrays
        Stage weights and terminal weight ``S = P`` (6.16).
    N : int
        Horizon.
    sx, su : StackedConstraints
        State and input constraints.
    tight_x : (N+1, rx) array
        Tightened state bounds (rows ``1..N`` used).
    tight_u : (N, ru) array
        Tightened input bounds.
    terminal : Polytope or None
        Deterministic terminal constraint on ``xbar(N)``.
    relax : tuple of str
        Relaxation ladder (see :class:`TightenedConfig`).
    """
    n, m = A.shape[0], B.shape[1]
    rx = len(sx)
    prob = MPCProblem(A, B, Q, R, N, S=P, G=sx.directions if rx else None, g=sx.bounds if rx else None)
    cq = condense(prob)
    nz = N * m
    rows_A: list[NDArray] = []
    rows_b: list[NDArray] = []
    rows_m: list[NDArray] = []
    rows_E: list[NDArray] = []
    kinds: list[NDArray] = []
    steps: list[NDArray] = []
    # inputs: c' z_i <= tight_u[i, j]
    ru = len(su)
    if ru:
        Ai = np.zeros((N * ru, nz))
        bi = np.zeros(N * ru)
        bm = np.zeros(N * ru)
        for i in range(N):
            for j in range(ru):
                c = su.directions[j]
                s = float(np.linalg.norm(c))
                Ai[i * ru + j, i * m:(i + 1) * m] = c / s
                bi[i * ru + j] = tight_u[i, j] / s
                bm[i * ru + j] = su.bounds[j] / s
        rows_A.append(Ai)
        rows_b.append(bi)
        rows_m.append(bm)
        rows_E.append(np.zeros((N * ru, n)))
        kinds.append(np.full(N * ru, ROW_INPUT))
        steps.append(np.repeat(np.arange(N), ru))
    if rx:
        # condense orders rows as i = 1..N, each with the rx constraints; scaled by row_scale
        rows_A.append(np.array(cq.A_ineq))
        rows_b.append(np.asarray(tight_x[1:N + 1]).reshape(-1) / cq.row_scale)
        rows_m.append(np.tile(sx.bounds, N) / cq.row_scale)
        rows_E.append(-np.array(cq.E_ineq))
        kinds.append(np.full(N * rx, ROW_STATE))
        steps.append(np.repeat(np.arange(1, N + 1), rx))
    if terminal is not None and terminal.n_constraints:
        Hf, hf = terminal.H, terminal.h
        BN = cq.prediction.Bbar[(N - 1) * n:N * n]
        AN = cq.prediction.Abar[(N - 1) * n:N * n]
        At = Hf @ BN
        sc = np.linalg.norm(At, axis=1)
        sc[sc == 0.0] = 1.0
        rows_A.append(At / sc[:, None])
        rows_b.append(hf / sc)
        rows_m.append(hf / sc)
        rows_E.append(-(Hf @ AN) / sc[:, None])
        kinds.append(np.full(Hf.shape[0], ROW_TERMINAL))
        steps.append(np.full(Hf.shape[0], N))
    if rows_A:
        Aq, bq, Eq = np.vstack(rows_A), np.concatenate(rows_b), np.vstack(rows_E)
        bmq = np.concatenate(rows_m)
        kind, step = np.concatenate(kinds).astype(np.int64), np.concatenate(steps).astype(np.int64)
    else:
        Aq, bq, Eq, bmq = np.zeros((0, nz)), np.zeros(0), np.zeros((0, n)), np.zeros(0)
        kind, step = np.zeros(0, np.int64), np.zeros(0, np.int64)
    keep = np.ones(kind.shape[0], dtype=bool)
    crossing = _crossing_state_bounds(sx, tight_x, N)
    levels: list[tuple[int, NDArray[np.bool_], bool]] = [(EXIT_ALL, keep.copy(), False)]
    never: list[bool] = [crossing]
    mean_only = False
    for group in relax:
        if group == "terminal":
            keep &= kind != ROW_TERMINAL
            code = EXIT_NO_TERMINAL
        elif group == "mean":
            keep &= kind != ROW_TERMINAL  # Algorithm 1: the terminal constraint goes first
            mean_only = True
            code = EXIT_MEAN_ONLY
        else:
            keep &= kind != ROW_STATE
            code = EXIT_INPUTS_ONLY
        if not (np.array_equal(keep, levels[-1][1]) and mean_only == levels[-1][2]):
            levels.append((code, keep.copy(), mean_only))
            never.append(crossing and not mean_only and bool(np.any(keep & (kind == ROW_STATE))))
    for _, k, _m in levels:
        k.setflags(write=False)
    kind.setflags(write=False)
    step.setflags(write=False)
    return TightenedQP(_ro(cq.H), _ro(cq.F_x), _ro(Aq), _ro(bq), _ro(bmq), _ro(Eq), kind, step, tuple(levels),
                       tuple(never), n, m, N)


def _crossing_state_bounds(sx: StackedConstraints, tight_x: NDArray, N: int) -> bool:
    """True when two opposite state constraints have tightened bounds with ``upper + lower < 0`` at some step."""
    D = sx.directions
    for j in range(len(sx)):
        for k in range(j + 1, len(sx)):
            if np.allclose(D[j], -D[k], rtol=0.0, atol=1e-15 * max(1.0, float(np.abs(D[j]).max()))):
                if np.any(tight_x[1:N + 1, j] + tight_x[1:N + 1, k] < 0.0):
                    return True
    return False

class TightenedSMPC:
    """Offline-tightened stochastic MPC (module docstring); a :class:`smpc.controllers.Controller`.

    Parameters
    ----------
    system : LTISystem
        Discrete model with disturbance matrix ``F`` (6.1).
    W : (q, q) array or float
        Covariance of ``w`` [units of ``w`` squared: (N m)^2 for the arm, whose ``F = B``; the states'
        units when ``F = I``].
    Q : (n, n) array
        State weight (symmetric PSD).
    R : (m, m) array or float
        Input weight (symmetric PD).
    constraints : sequence of ChanceConstraint
        State and input chance constraints (6.2).
    config : TightenedConfig
    state_error_cov : (n, n) array, optional
        ``P_e``: covariance of an error orthogonal to the state the controller is given (the Kalman
        estimate's error, :class:`smpc.OutputFeedbackSMPC`), added to every predicted state's offline
        covariance in the state rows and the terminal set, ``Cov(x(i)) = X(i) + P_e`` for ``i >= 1``; the
        model is then the estimate's (``F -> L``, ``W -> S``). ``None`` (default): perfect state information.

    Attributes
    ----------
    K : (m, n) array
        Feedback of the propagation (``u = K x``).
    K_lq : (m, n) array
        LQ gain (terminal ingredients and the fallback law).
    P : (n, n) array
        Terminal weight ``S = P`` (6.16).
    X : (N+1, n, n) array
        Offline state covariances (6.7), ``X[0] = 0``.
    U : (N, m, m) array
        Offline input covariances ``K X K'`` (``U[0] = 0``).
    tight_x : (N+1, rx) array
        Tightened state bounds (6.14) (``tight_x[i, j]`` for constraint ``j`` at step ``i``).
    tight_u : (N, ru) array
        Tightened input bounds.
    terminal : Polytope or None
        The terminal set ``Xf`` (6.17).
    terminal_constraint : Polytope or None
        What is imposed on ``xbar(N)``: the tightened ``Xf`` of (6.4), or ``Xf`` itself when that is empty.
    terminal_mean_only : bool
        True when the chance version was empty and the mean-only ``xbar(N) in Xf`` is used.
    qp : TightenedQP
        The parametric QP (exported by :mod:`rt.codegen`).
    u_lo, u_hi : (m,) arrays
        Untightened input box (the fallback's saturation).
    """

    def __init__(self, system: LTISystem, W: ArrayLike, Q: ArrayLike, R: ArrayLike,
                 constraints: Sequence[ChanceConstraint], config: TightenedConfig = TightenedConfig(), *,
                 state_error_cov: ArrayLike | None = None) -> None:
        if not isinstance(system, LTISystem) or system.Ts is None:  # not system.is_discrete
            raise ValidationError("system", "expected a discrete LTISystem (call .discretize(Ts))")
        if system.n_disturbances == 0:
            raise ValidationError("system", "the model needs a disturbance matrix F")
        if not isinstance(config, TightenedConfig):
            raise ValidationError("config", f"expected a TightenedConfig, got {type(config).__name__}")
        n, m, q = system.n_states, system.n_inputs, system.n_disturbances
        self.system = system
        self.config = config
        self.Ts: float = float(system.Ts)
        self.n_inputs: int = m
        self.W = symmetric_psd("W", np.atleast_2d(np.asarray(W, dtype=float)), size=q)
        self.Q = symmetric_psd("Q", Q, size=n)
        self.R = symmetric_psd("R", np.atleast_2d(np.asarray(R, dtype=float)), size=m, definite=True)
        cons = check_constraints(constraints, n, m)
        self.constraints = cons
        self.sx = stack_constraints(cons, "state", n)
        self.su = stack_constraints(cons, "input", m)
        A, B, F = system.A, system.B, system.F
        N = int(config.N)
        lq = dlqr(A, B, self.Q, self.R)
        self.K_lq = lq.K
        if config.K is None:
            self.K = lq.K
        else:
            self.K = as_matrix("K", config.K, rows=m, cols=n)
            rho = float(np.max(np.abs(np.linalg.eigvals(A + B @ self.K))))
            if rho >= 1.0:
                raise ValidationError("K", f"A + B K is not Schur stable (spectral radius {rho:.6g}); "
                                           "convention u = K x")
        self.P = terminal_cost(A, B, lq.K, self.Q, self.R)
        # (6.7) offline, X(0) = 0
        prop = propagate(A, B, F, self.W, np.zeros(n), np.zeros((N, m)), constant_gain(self.K, N))
        self.X = prop.X
        self.U = prop.U
        #: ``P_e`` of an error orthogonal to the state the controller is given (None: perfect information)
        self.state_error_cov = None if state_error_cov is None else symmetric_psd("state_error_cov", state_error_cov,
                                                                                  size=n)
        # the state rows and the terminal set are tightened with the true state's Cov = X(i) + P_e (i >= 1)
        Xc = self.X if self.state_error_cov is None else self.X + np.concatenate(
            [np.zeros((1, n, n)), np.broadcast_to(self.state_error_cov, (N, n, n))])
        self.tight_x = _ro(tightened_bounds(self.sx, Xc, "exact")) if len(self.sx) else _ro(np.zeros((N + 1, 0)))
        self.tight_u = _ro(tightened_bounds(self.su, self.U, "exact")) if len(self.su) else _ro(np.zeros((N, 0)))
        self.u_lo, self.u_hi = (_ro(v) for v in _input_box(self.su, m))
        self._check_input_boxes()
        self.terminal: Polytope | None = None
        self.terminal_constraint: Polytope | None = None
        self.terminal_mean_only = False
        if config.terminal == "mpi":
            Xp = Polytope(self.sx.directions, self.sx.bounds) if len(self.sx) else None
            res = terminal_set(A, B, lq.K, Xp, self.u_lo, self.u_hi, warn=False)
            self.terminal = res.set.remove_redundant()
            tight = tighten_polytope(self.terminal, Xc[N], config.p_xf, allocation=config.terminal_allocation)
            if tight.is_empty():
                self.terminal_constraint = self.terminal.normalized()
                self.terminal_mean_only = True
            else:
                self.terminal_constraint = tight
        #: the terminal constraint's form in force, in :class:`smpc.stochastic.StochasticMPC`'s words
        #: (``"union"``: bonferroni, ``"facet"``: per face, ``"mean"``: the fallback; ``"none"``)
        self.terminal_form_used = ("none" if self.terminal is None else "mean" if self.terminal_mean_only
                                   else {"bonferroni": "union", "per_face": "facet"}[config.terminal_allocation])
        self.qp = build_tightened_qp(A, B, self.Q, self.R, self.P, N, self.sx, self.su, self.tight_x, self.tight_u,
                                     self.terminal_constraint, config.relax)
        self._level_data = [(code, _ro(self.qp.A[mask]), mask, mo, nf)
                            for (code, mask, mo), nf in zip(self.qp.levels, self.qp.never_feasible)]
        self._backends = [get_backend(config.backend, **config.solver_options) for _ in self.qp.levels]
        self.reset()

    def _check_input_boxes(self) -> None:
        """A tightened single-input box with ``lo > hi`` makes every QP infeasible: refuse it."""
        m = self.n_inputs
        for i in range(self.tight_u.shape[0]):
            lo, hi = np.full(m, -np.inf), np.full(m, np.inf)
            for j, c in enumerate(self.su.directions):
                nz = np.flatnonzero(c)
                if nz.size == 1:
                    k = int(nz[0])
                    if c[k] > 0:
                        hi[k] = min(hi[k], self.tight_u[i, j] / c[k])
                    else:
                        lo[k] = max(lo[k], self.tight_u[i, j] / c[k])
            if np.any(lo > hi):
                raise ValidationError("constraints", f"the tightened input box is empty at step {i} "
                                                     f"(lo = {lo}, hi = {hi}): the noise variance W is too large "
                                                     "for the input bounds at these probabilities")

    # ------------------------------------------------------------------ Controller interface
    def reset(self) -> None:
        """Forget the solvers' warm starts (the law itself is static)."""
        for be in self._backends:
            be.reset()

    def fallback(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The saturated LQR law ``clip(K_LQ x, u_lo, u_hi)`` (exit code 7)."""
        return np.clip(self.K_lq @ x, self.u_lo, self.u_hi)

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        """One sample at the (estimated) state ``x``.

        Parameters
        ----------
        x : (n,) array
            State (estimate), finite.
        ref : None or zeros
            Regulation to the origin only (shift the model for another target).

        Returns
        -------
        StepResult
            ``u = ubar(0)`` of the first feasible level, ``exit_code`` 0, 1 or 4 (module
            docstring), ``plan`` a :class:`TightenedPlan`; or the saturated LQR law with exit code
            7, ``info["fallback"] = True`` and the failing status (``INFEASIBLE`` when infeasible).
            ``info``: ``iterations`` (per level tried), ``levels_tried``, ``fallback``, ``objective``.
        """
        t0 = time.perf_counter()
        n = self.system.n_states
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (n,) or not np.all(np.isfinite(xv)):
            raise ValidationError("x", f"expected {n} finite states, got {np.shape(x)} {xv}")
        if ref is not None and np.any(np.asarray(ref, dtype=float) != 0):
            raise ValidationError("ref", "TightenedSMPC regulates to the origin; shift the model coordinates")
        qp = self.qp
        f = qp.linear_term(xv)
        b = qp.rhs(xv)
        bm = qp.rhs(xv, mean_only=True)
        its: list[int] = []
        status = SolverStatus.INFEASIBLE
        for (code, Al, mask, mo, nf), be in zip(self._level_data, self._backends):
            if nf:
                continue
            bl = (bm if mo else b)[mask]
            sol = be.solve(qp.H, f, Al, np.full(bl.shape[0], -np.inf), bl)
            its.append(int(sol.iterations))
            status = sol.status
            if sol.status.usable and np.all(np.isfinite(sol.x)):
                z = np.array(sol.x)
                ubar = z.reshape(qp.N, qp.n_inputs)
                xbar = np.empty((qp.N + 1, n))
                xbar[0] = xv
                for i in range(qp.N):
                    xbar[i + 1] = self.system.A @ xbar[i] + self.system.B @ ubar[i]
                u = np.array(ubar[0])
                u.setflags(write=False)
                plan = TightenedPlan(ubar, xbar, self.X, self.U, code)
                return StepResult(u, sol.status, time.perf_counter() - t0, code, plan,
                                  {"iterations": its, "levels_tried": len(its), "fallback": False,
                                   "objective": sol.objective})
        u = self.fallback(xv)
        u.setflags(write=False)
        return StepResult(u, status, time.perf_counter() - t0, EXIT_FALLBACK, None,
                          {"iterations": its, "levels_tried": len(its), "fallback": True, "objective": float("nan")})
