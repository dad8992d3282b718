"""Problem P4 (thesis 6.5): the stochastic MPC's SDP, and :class:`P4Problem`, which solves its levels.

The package keeps the problem apart from its solvers (as cvxpy keeps problems, reductions and solver
interfaces apart): :mod:`smpc.sdp.problem` describes the problem (:class:`P4Data`, :class:`Level`,
:class:`P4Solution`), :mod:`smpc.sdp.scaled` holds it in the solvers' coordinates
(:class:`~smpc.sdp.scaled.ScaledP4`, built once, the only thing every solver and the C code generator read),
and each solver is a module of its own behind one call, ``solve(level, xs, px, pu, bound) -> P4Solution``:
the structured dual solver (:mod:`smpc.sdp.structured`, ``solver="structured"``, the default of
:class:`smpc.StochasticMPC`) and the cvxpy-compiled levels (:mod:`smpc.sdp.cvxpy_levels`: Clarabel
directly, or any cvxpy solver), which are also the structured solver's reference and fallback.
:data:`PRIMARY_SOLVERS` is the table of the solvers that answer before the cvxpy levels.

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

import math
import time
from typing import Any, Protocol

import cvxpy as cp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.guard import all_finite, call_guarded
from smpc.sdp.certify import InfeasibilityCertificate, RelaxedLevels
from smpc.sdp.cvxpy_levels import CvxpyLevels, map_cvxpy_status
from smpc.sdp.problem import FIRST_STAGE_FORMS, TERMINAL_FORMS, Level, P4Data, P4Solution
from smpc.sdp.scaled import ScaledP4, scale_p4
from smpc.sdp.structured import StructuredLevels
from smpc.validation import real_scalar

__all__ = ["FIRST_STAGE_FORMS", "TERMINAL_FORMS", "PRIMARY_SOLVERS", "Level", "LevelSolver", "P4Data", "P4Problem",
           "P4Solution", "map_cvxpy_status"]


class LevelSolver(Protocol):
    """What answers a level before the cvxpy levels do: a plan, a proof of infeasibility, or ``None``
    (undecided: the cvxpy levels then answer); ``last_info`` says how the last solve ended (it goes into a
    fallback's ``info["structured"]``)."""

    last_info: dict[str, Any]

    def solve(self, level: Level, xs: NDArray[np.float64], px: ArrayLike, pu: ArrayLike,
              stability_rhs: float) -> P4Solution | None:
        """Solve ``level`` at the scaled state ``xs``; ``stability_rhs`` is (6.33)'s right side as written."""
        ...


#: ``solver=`` name -> the solver that answers first (built from the :class:`ScaledP4`); the cvxpy levels
#: (Clarabel, direct) are its reference and fallback. Any other name is a cvxpy solver answering alone.
PRIMARY_SOLVERS: dict[str, Any] = {"structured": StructuredLevels}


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
        driven directly (:class:`~smpc.sdp.cvxpy_levels.DirectClarabel`); ``"cvxpy"``: ``Problem.solve`` every time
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
        primary = PRIMARY_SOLVERS.get(solver)
        if primary is not None:  # it answers first, Clarabel (direct) is its reference and fallback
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
        self.solver_options = dict(solver_options or {})
        if interface == "direct":  # named up front, not at the first solve
            import clarabel

            known = clarabel.DefaultSettings()
            for k in self.solver_options:
                if not hasattr(known, k):
                    raise ValidationError("solver_options", f"{k!r} is not a Clarabel setting")
        self.scaled: ScaledP4 = scale_p4(data)
        self.cvxpy = CvxpyLevels(self.scaled, solver, interface, self.solver_options, time_limit_s)
        self._relaxed: RelaxedLevels | None = None
        self.primary: LevelSolver | None = None
        if primary is not None and data.feedback_horizon is None:  # K_LQ after Nk is not its structure: Clarabel answers
            self.primary = primary(self.scaled)

    @property
    def structured(self) -> Any:
        """The structured solver (:class:`~smpc.sdp.structured.StructuredP4`) when it answers first, else None."""
        return getattr(self.primary, "solver", None)

    @property
    def interface(self) -> str:
        """``"direct"`` or ``"cvxpy"``: how the cvxpy levels drive their solver."""
        return self.cvxpy.interface

    @property
    def compile_count(self) -> int:
        """Levels compiled by cvxpy so far."""
        return self.cvxpy.compile_count

    @property
    def last_iterations(self) -> int | None:
        """Iterations of the last cvxpy-level solve (None where the solver does not say)."""
        return self.cvxpy.last_iterations

    def level(self, level: Level) -> tuple[cp.Problem, dict[str, Any]]:
        """The compiled cvxpy problem of a level and its named objects (built on first use)."""
        return self.cvxpy.level(level)

    # ------------------------------------------------------------------ solving
    def certify_infeasible(self, level: Level, x: ArrayLike, px: ArrayLike, pu: ArrayLike,
                           stability_bound: float = math.inf) -> InfeasibilityCertificate:
        """Try to prove ``level`` infeasible at ``x`` without the SDP solver
        (:class:`smpc.sdp.certify.RelaxedLevels`; an :class:`~smpc.sdp.certify.InfeasibilityCertificate`)."""
        if self._relaxed is None:
            self._relaxed = RelaxedLevels(self.scaled)
        return self._relaxed.certify(level, x, px, pu, stability_bound)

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
        assert sol is not None, "a guarded call that succeeded holds _solve's P4Solution"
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
        xs = np.linalg.solve(self.scaled.Tx, np.asarray(x, dtype=float).reshape(d.n))
        stab = self.scaled.stability_rhs(xs, stability_bound)
        if self.primary is not None:
            sol = self.primary.solve(level, xs, px, pu, stab)
            if sol is not None:
                return sol
        sol = self.cvxpy.solve(level, xs, px, pu, stab)
        sol.info.setdefault("solver", self.solver.lower())
        if self.primary is not None:
            sol.info.update(fallback=True, structured=self.primary.last_info)
        return sol
