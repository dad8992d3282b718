"""The stochastic MPC controller of chapter 6: Problem P4 solved through Algorithm 1.

``StochasticMPC.step(x)`` (perfect state information, as in the thesis):

1. the bound of the stability constraint (6.33) from the previous step's
   state, command and optimal mean cost (``V(x(t-1))``, ``F w(t-1)``);
2. Algorithm 1 (:func:`smpc.relaxation.algorithm1`) over the compiled levels of P4;
3. the control ``u(t) = ubar(t)`` (``K(t) = 0``), the plan (``ubar``, ``K``, ``xbar``, ``X``),
   the exit code and what was relaxed, with the probabilities used.

Terminal ingredients: ``S = P`` of (6.16) with ``K_LQ`` from Q, R, and the
terminal set Xf of (6.17), the maximal positively invariant set of
``A + B K_LQ`` under the mean state and input bounds (:func:`smpc.sets.terminal_set`);
its chance version (6.4) is written per facet at ``p_xf`` (``terminal_form="facet"``, the
thesis), with a union bound over the facets (``"union"``) or on the mean only (``"mean"``,
Remark 1), see :mod:`smpc.sdp.p4`. When the chosen chance form can hold from no state (an LP
emptiness test, :meth:`StochasticMPC.terminal_never_feasible`), the controller uses the mean form
instead, as :class:`smpc.tightened.TightenedSMPC` does (``terminal_fallback="mean"``, the
default), or keeps it and skips P3 (``"none"``); :attr:`StochasticMPC.terminal_form_used` says
which form is in force.

Solver failures never escape a step: each level goes through :class:`smpc.FallbackP4`
(the primary solver, then a fallback chain); a step at which no level gives a plan (exit code
``FAILED`` = 7) applies the saturated LQ law ``clip(K_LQ x)`` on the input box, as the C ladder
does, with ``info["fallback"] = "saturated_lqr"``.

The controller regulates to the origin: shift the model so that the target is
the origin (the arm's hub angle: regulate ``chi1`` to 0, as the thesis does).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.constraints import ChanceConstraint, check_constraints, input_box, stack_constraints
from smpc.controllers import StepResult
from smpc.errors import ValidationError
from smpc.lqr import dlqr, terminal_cost
from smpc.relaxation import RelaxationResult, algorithm1
from smpc.sdp.fallback import DEFAULT_CHAIN, FALLBACKS, FallbackP4
from smpc.sdp.p4 import FIRST_STAGE_FORMS, TERMINAL_FORMS, P4Data, P4Problem
from smpc.sets import Polytope, terminal_set
from smpc.stability import ISSConstants, StabilityMemory, iss_constants, stability_bound
from smpc.systems import LTISystem
from smpc.validation import positive_int, real_scalar, symmetric_psd

__all__ = ["STABILITY_ACTIVE_TOL", "SMPCConfig", "SMPCPlan", "StochasticMPC", "best_terminal_means"]

#: the ISS constraint (6.33) counts as active at a step when its slack ``bound - V`` is below this
#: share of ``max(1, |bound|)`` (the interior-point solvers' relative accuracy is about 1e-8)
STABILITY_ACTIVE_TOL = 1e-5


def best_terminal_means(H: ArrayLike, kf: ArrayLike, rf: ArrayLike, FWF: ArrayLike) -> Polytope:
    """The terminal means ``xbar(N)`` that the terminal chance rows allow at the smallest covariance.

    ``{x : H x <= rf - kf diag(H FWF H')}``: with ``X(N) >= F W F'`` and ``kf >= 0`` every plan's
    ``xbar(N)`` lies in it, so when it is empty P3 is infeasible from every state.
    """
    H = np.asarray(H, dtype=float)
    return Polytope(H, np.asarray(rf, dtype=float) - np.asarray(kf, dtype=float) * np.einsum("ij,jk,ik->i", H, np.asarray(FWF, dtype=float), H))


@dataclass(frozen=True)
class SMPCConfig:
    """Tuning of the stochastic MPC (defaults: the example of 6.6).

    Parameters
    ----------
    N : int
        Horizon (20).
    eps : float
        Linearisation knob of (6.15) (0.2).
    mu : float
        Relaxation factor of Algorithm 1 (1.1).
    p_xf : float
        Terminal probability of (6.4) (not stated in the thesis; 0.6 like the others).
    terminal : {"mpi", "none"}
        Terminal set (6.17) or none.
    stability : bool
        Include the ISS constraint (6.33).
    formulation : {"joint", "reduced", "thesis"}
        See :mod:`smpc.sdp.p4`.
    solver : str
        ``"structured"`` (default: :mod:`smpc.sdp.structured`, Clarabel as its fallback) or a cvxpy SDP
        solver ("CLARABEL", "SCS", "MOSEK").
    solver_options : dict
    relaxation_search : {"bisection", "sequential", "guided"}
        How Algorithm 1 finds the first feasible relaxation (:func:`smpc.relaxation.algorithm1`: the same exit
        code and probabilities; ``"guided"`` starts from the previous sample's answer, fewest solves in a loop).
    eta : float
        Covariance regularisation (scaled coordinates).
    feedback_horizon : int, optional
        Optimise K(1..Nk) only, K_LQ afterwards (a faster restriction of P4; ``None``: the thesis's P4).
    terminal_form : {"union", "facet", "mean"}
        Form of the terminal chance constraint (6.4) (:mod:`smpc.sdp.p4`).
    terminal_fallback : {"mean", "none"}
        What to do when that form can hold from no state: the mean form (as ``TightenedSMPC``) or
        keep it (P3 then never feasible and skipped).
    first_stage : {"exact", "linearised"}
        Form of the chance constraints whose covariance is data ((6.14) or (6.15), :mod:`smpc.sdp.p4`).
    fallback_chain : tuple of str
        Retries of a level whose solver failed (:data:`smpc.sdp.fallback.FALLBACKS`).
    time_limit_s : float, optional
        Wall-time limit of one SDP solve [s] (``None``: the solver's own iteration cap only).
    precheck : bool or "auto"
        Try the relaxation certificate of :mod:`smpc.sdp.certify` before each SDP: a level it proves
        infeasible is not solved (same exit codes). ``"auto"`` (default): on for the interior-point
        solvers (on the chapter 6 closed loop with Clarabel and the facet terminal form, 147 instead
        of 214 ms per step, identical histogram), off for ``solver="structured"``, which certifies
        infeasibility itself (a checked Farkas direction) at a fraction of the LP's cost (the
        precheck took 65 % of that solver's step time; see :class:`smpc.FallbackP4`).
    """

    N: int = 20
    eps: float = 0.2
    mu: float = 1.1
    p_xf: float = 0.6
    terminal: str = "mpi"
    stability: bool = True
    formulation: str = "joint"
    solver: str = "structured"
    solver_options: dict[str, Any] = field(default_factory=dict)
    relaxation_search: str = "bisection"
    eta: float = 1e-6
    feedback_horizon: int | None = None
    terminal_form: str = "union"
    terminal_fallback: str = "mean"
    first_stage: str = "exact"
    fallback_chain: tuple[str, ...] = DEFAULT_CHAIN
    time_limit_s: float | None = None
    precheck: bool | str = "auto"

    def __post_init__(self) -> None:
        positive_int("N", self.N, minimum=2)
        if self.terminal_form not in TERMINAL_FORMS:
            raise ValidationError("terminal_form", f"expected one of {TERMINAL_FORMS}, got {self.terminal_form!r}")
        if self.terminal_fallback not in ("mean", "none"):
            raise ValidationError("terminal_fallback", f"expected 'mean' or 'none', got {self.terminal_fallback!r}")
        if self.first_stage not in FIRST_STAGE_FORMS:
            raise ValidationError("first_stage", f"expected one of {FIRST_STAGE_FORMS}, got {self.first_stage!r}")
        bad = [c for c in self.fallback_chain if c not in FALLBACKS]
        if isinstance(self.fallback_chain, str) or bad:
            raise ValidationError("fallback_chain", f"expected a tuple of entries of {FALLBACKS}, got {self.fallback_chain!r}")
        if self.precheck not in (True, False, "auto"):
            raise ValidationError("precheck", f"expected True, False or 'auto', got {self.precheck!r}")
        if self.time_limit_s is not None:
            real_scalar("time_limit_s", self.time_limit_s, positive=True)
        real_scalar("eps", self.eps, positive=True, high=1.0)
        if real_scalar("mu", self.mu) <= 1.0:
            raise ValidationError("mu", f"must be > 1, got {self.mu}")
        real_scalar("p_xf", self.p_xf, positive=True, high=1.0)
        if self.terminal not in ("mpi", "none"):
            raise ValidationError("terminal", f"expected 'mpi' or 'none', got {self.terminal!r}")


@dataclass(frozen=True)
class SMPCPlan:
    """The plan at one sample: ``ubar`` (N, m), ``K`` (N, m, n), ``xbar`` (N+1, n), ``X`` (N+1, n, n),
    the probabilities used ``px``, ``pu``, what was relaxed, and ``V`` = the optimal mean cost (6.18)."""

    ubar: NDArray[np.float64]
    K: NDArray[np.float64]
    xbar: NDArray[np.float64]
    X: NDArray[np.float64]
    px: NDArray[np.float64]
    pu: NDArray[np.float64]
    relaxed: tuple[str, ...]
    V: float


class StochasticMPC:
    """Chance-constrained MPC with optimised affine feedback (chapter 6).

    Parameters
    ----------
    system : LTISystem
        Discrete model with disturbance matrix ``F``.
    W : (q, q) array
        Covariance of ``w``.
    Q, R : arrays
        Stage weights (also define K_LQ and S = P).
    constraints : sequence of ChanceConstraint
        State and input chance constraints (bounds > 0: write ``x >= -a`` as ``P(-x >= a)``).
    config : SMPCConfig
    state_error_cov : (n, n) array, optional
        Covariance ``P_e`` of an error orthogonal to the state the controller is given, added to
        every predicted state's covariance in the state and terminal chance constraints
        (:attr:`smpc.sdp.p4.P4Data.state_error_cov`; used by :class:`smpc.OutputFeedbackSMPC`, where
        the controller is given the Kalman estimate). ``None`` (default): perfect state information.
    """

    def __init__(self, system: LTISystem, W: ArrayLike, Q: ArrayLike, R: ArrayLike,
                 constraints: Sequence[ChanceConstraint], config: SMPCConfig = SMPCConfig(), *,
                 state_error_cov: ArrayLike | None = None) -> None:
        if not isinstance(system, LTISystem) or not system.is_discrete:
            raise ValidationError("system", "expected a discrete LTISystem (call .discretize(Ts))")
        if system.n_disturbances == 0:
            raise ValidationError("system", "the model needs a disturbance matrix F")
        n, m = system.n_states, system.n_inputs
        self.system = system
        self.config = config
        self.Ts = float(system.Ts)  # type: ignore[arg-type]
        self.n_inputs = m
        self.W = symmetric_psd("W", np.atleast_2d(np.asarray(W, dtype=float)), size=system.n_disturbances)
        self.Q = symmetric_psd("Q", Q, size=n)
        self.R = symmetric_psd("R", np.atleast_2d(np.asarray(R, dtype=float)), size=m, definite=True)
        self.state_error_cov = None if state_error_cov is None else symmetric_psd("state_error_cov", state_error_cov, size=n)
        cons = check_constraints(constraints, n, m)
        self.constraints = cons
        self.sx = stack_constraints(cons, "state", n)
        self.su = stack_constraints(cons, "input", m)
        A, B = system.A, system.B
        lq = dlqr(A, B, self.Q, self.R)
        self.K_lq = lq.K
        self.P = terminal_cost(A, B, lq.K, self.Q, self.R)
        self.terminal: Polytope | None = None
        if config.terminal == "mpi":
            Xp = Polytope(self.sx.directions, self.sx.bounds) if len(self.sx) else None
            lo, hi = self._input_box()
            res = terminal_set(A, B, lq.K, Xp, lo, hi, warn=False)
            self.terminal = res.set
            self.terminal_result = res
        self.iss: ISSConstants = iss_constants(A, B, lq.K, self.Q, self.R, self.P, config.N)
        self.terminal_form_used = config.terminal_form if self.terminal is not None else "none"
        self.problem = self._problem(config.terminal_form)
        self.p3_never_feasible = self.terminal_never_feasible()
        if self.p3_never_feasible and config.terminal_fallback == "mean":
            self.terminal_form_used = "mean"
            self.problem = self._problem("mean")
            self.p3_never_feasible = False
        self.reset()

    def _problem(self, terminal_form: str) -> FallbackP4:
        config, system, A, B = self.config, self.system, self.system.A, self.system.B
        data = P4Data(A, B, system.F, self.W, self.Q, self.R, self.P, config.N,
                      self.sx.directions, self.sx.bounds, self.su.directions, self.su.bounds,
                      None if self.terminal is None else self.terminal.H, None if self.terminal is None else self.terminal.h,
                      config.p_xf, config.eps, config.stability, config.formulation, config.eta,
                      feedback_horizon=config.feedback_horizon, terminal_form=terminal_form,
                      first_stage=config.first_stage, state_error_cov=self.state_error_cov)
        primary = P4Problem(data, solver=config.solver, solver_options=config.solver_options,
                            time_limit_s=config.time_limit_s)
        precheck = config.solver.lower() != "structured" if config.precheck == "auto" else bool(config.precheck)
        return FallbackP4(primary, config.fallback_chain, precheck=precheck)

    def terminal_never_feasible(self) -> bool:
        """True when the terminal chance constraint (6.4), in the form in force, can hold from no state.

        Whatever the gains, ``X(N) >= F W F'`` (the last disturbance cannot be compensated), and
        the slopes of (6.15) are >= 0, so every facet's constraint
        ``h_j' xbar(N) + kf_j h_j' X(N) h_j <= rf_j`` implies
        ``h_j' xbar(N) <= rf_j - kf_j h_j' F W F' h_j``. When these bounds together admit no
        ``xbar(N)`` at all (an LP emptiness test, HiGHS; the set need not contain the origin:
        the arm's Xf is asymmetric), P3 is infeasible for every state and step 1 of Algorithm 1
        can be skipped without changing any result. Decided once, here.
        """
        rows = None if self.terminal is None else self.problem.scaled.terminal_rows()
        if rows is None or not np.any(rows[0]):
            return False
        FWF = self.system.F @ self.W @ self.system.F.T
        return best_terminal_means(self.terminal.H, rows[0], rows[1], FWF).is_empty()  # type: ignore[union-attr]

    def _input_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return input_box(self.su, self.system.n_inputs)

    def reset(self) -> None:
        """Forget the stability memory (V(x(t-1)), x(t-1), u(t-1))."""
        self.memory: StabilityMemory | None = None
        self.last: RelaxationResult | None = None

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        """One sample at the (measured) state ``x``; ``ref`` must be ``None`` or zero (regulation)."""
        t0 = time.perf_counter()
        n = self.system.n_states
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (n,) or not np.all(np.isfinite(xv)):
            raise ValidationError("x", f"expected {n} finite states, got {np.shape(x)}")
        if ref is not None and np.any(np.asarray(ref, dtype=float) != 0):
            raise ValidationError("ref", "StochasticMPC regulates to the origin; shift the model coordinates")
        if self.config.stability:
            bound, nfw = stability_bound(self.iss, xv, self.memory, self.system.A, self.system.B)
        else:
            bound, nfw = math.inf, 0.0
        solve = lambda level, px, pu: self.problem.solve(level, xv, px, pu, bound)  # noqa: E731
        res = algorithm1(solve, self.sx.probabilities, self.su.probabilities, mu=self.config.mu,
                         has_terminal=self.terminal is not None, search=self.config.relaxation_search,
                         p3_infeasible=self.p3_never_feasible, previous=self.last)
        self.last = res
        sol = res.solution
        info: dict[str, Any] = {"solves": res.solves, "log": res.log, "stability_bound": bound, "norm_Fw_prev": nfw,
                                "sdp_time_s": res.sdp_time_s, "relaxed": res.relaxed, "solver_errors": res.solver_errors,
                                "retries": res.retries, "unknown_levels": res.unknown,
                                "answered_by": sol.info.get("answered_by", "primary"),
                                "terminal_form": self.terminal_form_used}
        if not sol.feasible:  # exit code FAILED: no level gave a plan; the saturated LQ law (as the C ladder)
            lo, hi = self._input_box()
            u = np.clip(self.K_lq @ xv, lo, hi)
            self.memory = None
            info.update(fallback="saturated_lqr", stability_slack=math.nan, stability_active=False)
            u.setflags(write=False)
            return StepResult(u, sol.status, time.perf_counter() - t0, int(res.exit_code), None, info)
        assert sol.ubar is not None and sol.K is not None and sol.xbar is not None and sol.X is not None, \
            "a feasible P4Solution carries its plan"
        u = np.array(sol.ubar[0])
        plan = SMPCPlan(sol.ubar, sol.K, sol.xbar, sol.X, res.px, res.pu, res.relaxed, sol.mean_cost)
        self.memory = StabilityMemory(xv.copy(), u.copy(), sol.mean_cost)
        slack = bound - sol.mean_cost if math.isfinite(bound) else math.inf
        info.update(stability_slack=slack, stability_active=bool(slack <= STABILITY_ACTIVE_TOL * max(1.0, abs(bound))))
        u.setflags(write=False)
        return StepResult(u, sol.status, time.perf_counter() - t0, int(res.exit_code), plan, info)
