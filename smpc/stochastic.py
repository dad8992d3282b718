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
its chance version (6.4) uses a union bound over the facets (documented in
:mod:`smpc.sdp.p4`).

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
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.lqr import dlqr, terminal_cost
from smpc.relaxation import ExitCode, RelaxationResult, algorithm1
from smpc.sdp.p4 import Level, P4Data, P4Problem, P4Solution
from smpc.sets import Polytope, terminal_set
from smpc.stability import ISSConstants, StabilityMemory, iss_constants, stability_bound
from smpc.systems import LTISystem
from smpc.validation import positive_int, real_scalar, symmetric_psd

__all__ = ["SMPCConfig", "SMPCPlan", "StochasticMPC"]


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
    relaxation_search : {"bisection", "sequential"}
    eta : float
        Covariance regularisation (scaled coordinates).
    feedback_horizon : int, optional
        Optimise K(1..Nk) only, K_LQ afterwards (a faster restriction of P4; ``None``: the thesis's P4).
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

    def __post_init__(self) -> None:
        positive_int("N", self.N, minimum=2)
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
    """

    def __init__(self, system: LTISystem, W: ArrayLike, Q: ArrayLike, R: ArrayLike,
                 constraints: Sequence[ChanceConstraint], config: SMPCConfig = SMPCConfig()) -> None:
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
        data = P4Data(A, B, system.F, self.W, self.Q, self.R, self.P, config.N,
                      self.sx.directions, self.sx.bounds, self.su.directions, self.su.bounds,
                      None if self.terminal is None else self.terminal.H, None if self.terminal is None else self.terminal.h,
                      config.p_xf, config.eps, config.stability, config.formulation, config.eta,
                      feedback_horizon=config.feedback_horizon)
        self.problem = P4Problem(data, solver=config.solver, solver_options=config.solver_options)
        self.p3_never_feasible = self.terminal_never_feasible()
        self.reset()

    def terminal_never_feasible(self) -> bool:
        """True when the terminal chance constraint (6.4) cannot hold from any state.

        Whatever the gains, ``X(N) >= F W F'`` (the last disturbance cannot be
        compensated), and each facet's linearised constraint needs
        ``h' xbar + kappa h' X(N) h <= (1 - eps/2) hf`` with ``h' xbar`` free at best
        (the mean at the origin is only better for the other facets). If
        ``kappa h' F W F' h > (1 - eps/2) hf`` for some facet, even the best mean cannot
        satisfy it: P3 is infeasible for every state and step 1 of Algorithm 1 can be
        skipped without changing any result. This is decided once, here.
        """
        if self.terminal is None or self.config.p_xf >= 1.0:
            return False
        H, h = self.terminal.H, self.terminal.h
        pj = self.config.p_xf / H.shape[0]
        kappa = (1 - pj) / (2 * self.config.eps * h * pj)
        FWF = self.system.F @ self.W @ self.system.F.T
        var = np.einsum("ij,jk,ik->i", H, FWF, H)
        return bool(np.any(kappa * var > (1 - self.config.eps / 2) * h))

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
                         p3_infeasible=self.p3_never_feasible)
        self.last = res
        sol = res.solution
        info: dict[str, Any] = {"solves": res.solves, "log": res.log, "stability_bound": bound, "norm_Fw_prev": nfw,
                                "sdp_time_s": sum(0.0 for _ in ()), "relaxed": res.relaxed}
        if not sol.feasible:
            u = np.full(self.n_inputs, np.nan)
            self.memory = None
            return StepResult(u, sol.status, time.perf_counter() - t0, int(res.exit_code), None, info)
        u = np.array(sol.ubar[0])
        plan = SMPCPlan(sol.ubar, sol.K, sol.xbar, sol.X, res.px, res.pu, res.relaxed, sol.mean_cost)
        self.memory = StabilityMemory(xv.copy(), u.copy(), sol.mean_cost)
        u.setflags(write=False)
        return StepResult(u, sol.status, time.perf_counter() - t0, int(res.exit_code), plan, info)
