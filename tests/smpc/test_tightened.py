"""Offline-tightened SMPC (smpc.tightened): covariances, tightened bounds, closed-loop violations, fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from experiments.chapter6 import Chapter6Config, chapter6_constraints
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters
from smpc.constraints import ChanceConstraint, stack_constraints
from smpc.controllers import Controller, SolverStatus
from smpc.errors import ValidationError
from smpc.lqr import dlqr
from smpc.propagation import constant_gain, propagate, simulate_ensemble
from smpc.qp.backends import available_backends
from smpc.systems import LTISystem
from smpc.tightened import (
    EXIT_ALL, EXIT_FALLBACK, EXIT_MEAN_ONLY, ROW_INPUT, ROW_STATE, TightenedConfig, TightenedSMPC,
)

CFG = Chapter6Config()


@pytest.fixture(scope="module")
def arm_sys() -> LTISystem:
    return ArmModel(get_parameters(CFG.params), 1).discrete(CFG.Ts)


@pytest.fixture(scope="module")
def arm_ctrl(arm_sys: LTISystem) -> TightenedSMPC:
    return TightenedSMPC(arm_sys, [[CFG.W]], np.diag(CFG.Qdiag), [[CFG.R]], chapter6_constraints(CFG))


def _double_integrator(W: float = 1e-4) -> tuple[LTISystem, list[ChanceConstraint]]:
    Ts = 0.1
    A = np.array([[1.0, Ts], [0.0, 1.0]])
    B = np.array([[0.5 * Ts ** 2], [Ts]])
    sys = LTISystem(A, B, np.eye(2), np.zeros((2, 1)), F=B, Ts=Ts)
    cons = (ChanceConstraint.box(0, -1.0, 1.0, 0.2, size=2) + ChanceConstraint.box(1, -0.5, 0.5, 0.2, size=2)
            + ChanceConstraint.box(0, -1.0, 1.0, 0.2, size=1, on="input"))
    return sys, cons


def test_offline_covariance_matches_monte_carlo(arm_ctrl: TightenedSMPC, arm_sys: LTISystem) -> None:
    """(6.7) is exact: each directional variance b'X(i)b equals the ensemble's within a chi-square interval."""
    N, S = arm_ctrl.config.N, 4000
    Kseq = constant_gain(arm_ctrl.K, N)
    ens = simulate_ensemble(arm_sys.A, arm_sys.B, arm_sys.F, np.zeros(4), np.zeros((N, 1)), Kseq,
                            np.zeros((N + 1, 4)), CFG.W, S, rng=12345)
    emp = ens.covariance()
    alpha = 1e-3 / (N * 4)  # Bonferroni over steps and components
    lo, hi = stats.chi2.ppf(alpha / 2, S - 1) / (S - 1), stats.chi2.ppf(1 - alpha / 2, S - 1) / (S - 1)
    for i in range(1, N + 1):
        for j in range(4):
            ratio = emp[i, j, j] / arm_ctrl.X[i, j, j]
            assert lo <= ratio <= hi, f"step {i} component {j}: ratio {ratio} outside chi-square [{lo}, {hi}]"
    assert np.all(arm_ctrl.X[0] == 0.0)  # X(0) = 0: the state is measured


def test_tightened_bounds_equal_cantelli_independently(arm_ctrl: TightenedSMPC, arm_sys: LTISystem) -> None:
    """(6.14) recomputed from the recursion X+ = Acl X Acl' + FWF' (independent of smpc.propagation)."""
    A, B, F = arm_sys.A, arm_sys.B, arm_sys.F
    K = dlqr(A, B, np.diag(CFG.Qdiag), [[CFG.R]]).K
    Acl = A + B @ K
    X = np.zeros((4, 4))
    kappa = math.sqrt((1 - CFG.p) / CFG.p)
    sx = stack_constraints(chapter6_constraints(CFG), "state", 4)
    su = stack_constraints(chapter6_constraints(CFG), "input", 1)
    for i in range(CFG.N + 1):
        if i >= 1:
            want = sx.bounds - kappa * np.sqrt(np.einsum("rj,jk,rk->r", sx.directions, X, sx.directions))
            np.testing.assert_allclose(arm_ctrl.tight_x[i], want, rtol=0, atol=1e-12)
        if i < CFG.N:
            Uv = float((K @ X @ K.T)[0, 0])
            np.testing.assert_allclose(arm_ctrl.tight_u[i], su.bounds - kappa * math.sqrt(Uv), rtol=0, atol=1e-12)
        X = Acl @ X @ Acl.T + F * CFG.W @ F.T


def test_qp_rows_are_the_tightened_constraints_on_the_predicted_means(arm_ctrl: TightenedSMPC, arm_sys: LTISystem) -> None:
    """Each state/input row of A z <= b0 + E x is the tightened constraint on xbar(i) / ubar(i), scaled by a positive factor."""
    qp = arm_ctrl.qp
    sx = arm_ctrl.sx
    rng = np.random.default_rng(7)
    ratios = []
    for _ in range(4):
        x = rng.normal(size=4) * [0.5, 1e-3, 0.5, 0.05]
        z = rng.normal(size=qp.n_variables) * 0.05
        xbar = [x]
        for i in range(qp.N):
            xbar.append(arm_sys.A @ xbar[-1] + arm_sys.B[:, 0] * z[i])
        res_qp = qp.A @ z - qp.rhs(x)
        true = np.empty(qp.n_constraints)
        for r in range(qp.n_constraints):
            i = qp.step[r]
            if qp.kind[r] == ROW_STATE:
                j = (r - np.flatnonzero(qp.kind == ROW_STATE)[0]) % len(sx)
                true[r] = sx.directions[j] @ xbar[i] - arm_ctrl.tight_x[i, j]
            elif qp.kind[r] == ROW_INPUT:
                j = r % len(arm_ctrl.su)
                true[r] = arm_ctrl.su.directions[j] @ z[i:i + 1] - arm_ctrl.tight_u[i, j]
            else:
                true[r] = np.nan
        sel = qp.kind != 2
        ratios.append(true[sel] / res_qp[sel])
    ratios = np.array(ratios)
    assert np.all(ratios > 0)
    np.testing.assert_allclose(ratios, np.broadcast_to(ratios[0], ratios.shape), rtol=1e-8)
    assert arm_ctrl.terminal_mean_only  # the union bound over 49 facets leaves nothing (6.6 example)
    assert arm_ctrl.terminal_form_used == "mean"  # reported in StochasticMPC's words, which falls back alike


def test_both_smpc_controllers_fall_back_to_the_mean_terminal_form_alike(arm_ctrl: TightenedSMPC, arm_sys: LTISystem) -> None:
    """Union bound over the arm's 49 facets: the tightened QP and the SDP controller both use the
    mean form and say so with the same word; per facet (the thesis) the SDP controller keeps it."""
    from smpc.stochastic import SMPCConfig, StochasticMPC

    cons = arm_ctrl.constraints
    mk = lambda form: StochasticMPC(arm_sys, [[4e-4]], arm_ctrl.Q, arm_ctrl.R, cons, SMPCConfig(terminal_form=form))  # noqa: E731
    assert mk("union").terminal_form_used == arm_ctrl.terminal_form_used == "mean"
    assert mk("facet").terminal_form_used == "facet"


def test_closed_loop_violation_frequency_below_p(arm_ctrl: TightenedSMPC, arm_sys: LTISystem) -> None:
    """200 runs of 25 steps from -90 deg: no per-step frequency significantly above p (one-sided CP), pooled CP upper < p."""
    runs, steps = 200, 25
    cons = chapter6_constraints(CFG)
    sx = stack_constraints(cons, "state", 4)
    viol = np.zeros((steps, len(sx)), dtype=int)
    codes = []
    for r in range(runs):
        rng = np.random.default_rng(1000 + r)
        x = np.array([math.radians(CFG.theta0_deg), 0.0, 0.0, 0.0])
        for k in range(steps):
            res = arm_ctrl.step(x)
            codes.append(res.exit_code)
            assert abs(res.u[0]) <= CFG.tau_max + 1e-9
            x = arm_sys.A @ x + arm_sys.B[:, 0] * res.u[0] + arm_sys.F[:, 0] * rng.normal(0.0, math.sqrt(CFG.W))
            viol[k] += sx.directions @ x >= sx.bounds
    tests = viol.size
    alpha = 1e-3 / tests
    # Clopper-Pearson lower bound: if it exceeded p, the frequency would be significantly above p
    lower = np.where(viol > 0, stats.beta.ppf(alpha, viol, runs - viol + 1), 0.0)
    assert np.all(lower < CFG.p), f"max lower CP bound {lower.max()}"
    k, n = int(viol.sum()), viol.size * runs
    pooled_hi = stats.beta.ppf(1 - 1e-3, k + 1, n - k)
    assert pooled_hi < CFG.p, pooled_hi
    assert EXIT_FALLBACK not in codes  # the ladder always finds a QP level on this manoeuvre


def test_infeasible_gives_flagged_saturated_lqr(arm_sys: LTISystem) -> None:
    """relax=() on the arm: level 0 is never feasible (crossing chi4 bounds) -> saturated LQR, code 7, INFEASIBLE."""
    c = TightenedSMPC(arm_sys, [[CFG.W]], np.diag(CFG.Qdiag), [[CFG.R]], chapter6_constraints(CFG),
                      TightenedConfig(relax=()))
    assert c.qp.never_feasible == (True,)
    x = np.array([-1.0, 0.0, 0.1, 0.0])
    r = c.step(x)
    assert r.exit_code == EXIT_FALLBACK and r.info["fallback"] and r.status is SolverStatus.INFEASIBLE
    np.testing.assert_allclose(r.u, np.clip(c.K_lq @ x, -CFG.tau_max, CFG.tau_max), rtol=0, atol=1e-15)
    assert abs(r.u[0]) == pytest.approx(CFG.tau_max, abs=0)  # K x = 0.64 N m saturates


def test_level0_feasible_and_infeasible_on_double_integrator() -> None:
    """A small system where the full tightened QP is feasible near the origin and infeasible far away."""
    sys, cons = _double_integrator()
    c = TightenedSMPC(sys, 1e-4, np.eye(2), 1.0, cons, TightenedConfig(N=10, relax=(), p_xf=1.0))
    assert c.qp.never_feasible == (False,)
    r0 = c.step(np.array([0.3, 0.0]))
    assert r0.exit_code == EXIT_ALL and r0.status is SolverStatus.OPTIMAL
    # the plan respects every tightened mean constraint to solver tolerance
    xb = r0.plan.xbar
    assert np.all(xb[1:, 0] <= c.tight_x[1:, 0] + 1e-8) and np.all(np.abs(r0.plan.ubar) <= 1.0 + 1e-8)
    far = c.step(np.array([0.99, 0.49]))  # cannot stop before x1 = 1 minus the back-off
    assert far.exit_code == EXIT_FALLBACK and far.status is SolverStatus.INFEASIBLE
    ladder = TightenedSMPC(sys, 1e-4, np.eye(2), 1.0, cons, TightenedConfig(N=10, p_xf=1.0))
    assert ladder.step(np.array([0.99, 0.49])).exit_code in (EXIT_MEAN_ONLY, 4)


def test_terminal_chance_set_nonempty_for_small_noise() -> None:
    """With tiny noise the Cantelli-tightened Xf is nonempty and used (terminal_mean_only False)."""
    sys, cons = _double_integrator()
    c = TightenedSMPC(sys, 1e-8, np.eye(2), 1.0, cons, TightenedConfig(N=10))
    assert not c.terminal_mean_only and c.terminal_form_used == "union"
    assert np.all(c.terminal_constraint.h < c.terminal.normalized().h + 1e-15)


@pytest.mark.skipif("daqp" not in available_backends(), reason="daqp not installed")
def test_daqp_backend_agrees_with_piqp(arm_ctrl: TightenedSMPC, arm_sys: LTISystem) -> None:
    """Same QP, second solver: inputs agree to 1e-7 N m on 30 random states."""
    d = TightenedSMPC(arm_sys, [[CFG.W]], np.diag(CFG.Qdiag), [[CFG.R]], chapter6_constraints(CFG),
                      TightenedConfig(backend="daqp"))
    rng = np.random.default_rng(3)
    for _ in range(30):
        x = rng.normal(size=4) * [0.8, 1e-3, 0.5, 0.02]
        a, b = arm_ctrl.step(x), d.step(x)
        assert a.exit_code == b.exit_code
        np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-7)


def test_is_a_controller_and_validation_names_fields(arm_ctrl: TightenedSMPC, arm_sys: LTISystem) -> None:
    assert isinstance(arm_ctrl, Controller) and arm_ctrl.Ts == CFG.Ts and arm_ctrl.n_inputs == 1
    cases = [(lambda: TightenedConfig(N=0), "N"), (lambda: TightenedConfig(p_xf=0.0), "p_xf"),
             (lambda: TightenedConfig(relax=("bogus",)), "relax"), (lambda: TightenedConfig(backend="nope"), "backend"),
             (lambda: TightenedConfig(terminal="box"), "terminal"),
             (lambda: TightenedConfig(solver_options=[("eps_abs", 1e-9)]), "solver_options"),
             (lambda: TightenedSMPC(arm_sys, [[CFG.W]], np.eye(3), [[1.0]], []), "Q"),
             (lambda: TightenedSMPC(arm_sys, [[CFG.W]], np.eye(4), [[1.0]], [], TightenedConfig(K=[[1.0, 0, 0, 0]])), "K"),
             (lambda: arm_ctrl.step(np.array([0.0, np.nan, 0.0, 0.0])), "x"),
             (lambda: arm_ctrl.step(np.zeros(4), ref=np.ones(4)), "ref")]
    for make, field in cases:
        with pytest.raises(ValidationError) as info:
            make()
        assert info.value.field == field, (field, str(info.value))


def test_backend_settings_is_a_deprecated_name_of_solver_options() -> None:
    # one name for a solver's own settings across the package (issue 27); the old one still works, warned
    with pytest.warns(DeprecationWarning, match="solver_options"):
        old = TightenedConfig(backend="daqp", backend_settings={"primal_tol": 1e-10})
    assert old.solver_options == {"primal_tol": 1e-10} and old.backend_settings is None
    assert TightenedConfig(backend="daqp", solver_options={"primal_tol": 1e-10}).solver_options == old.solver_options


def test_estimation_error_tightens_the_state_rows_and_the_terminal_set(arm_sys: LTISystem) -> None:
    """With ``state_error_cov = P_e`` the state rows use Cantelli's exact bound (6.14) on X(i) + P_e, recomputed
    here from the recursion (independent of smpc.propagation); the input rows keep X(i) alone (the input is a
    function of the estimate); P_e = 0 gives the perfect-information controller exactly, and a larger P_e a
    smaller (never larger) terminal constraint set."""
    A, B, F = arm_sys.A, arm_sys.B, arm_sys.F
    cons = chapter6_constraints(CFG)
    cfg = TightenedConfig(N=CFG.N, p_xf=CFG.p_xf)
    P_e = np.diag([1e-6, 1e-10, 1e-4, 1e-7])
    plain = TightenedSMPC(arm_sys, [[CFG.W]], np.diag(CFG.Qdiag), [[CFG.R]], cons, cfg)
    ofb = TightenedSMPC(arm_sys, [[CFG.W]], np.diag(CFG.Qdiag), [[CFG.R]], cons, cfg, state_error_cov=P_e)
    zero = TightenedSMPC(arm_sys, [[CFG.W]], np.diag(CFG.Qdiag), [[CFG.R]], cons, cfg, state_error_cov=np.zeros((4, 4)))
    np.testing.assert_array_equal(zero.tight_x, plain.tight_x)
    K = dlqr(A, B, np.diag(CFG.Qdiag), [[CFG.R]]).K
    kappa = math.sqrt((1 - CFG.p) / CFG.p)
    sx = stack_constraints(cons, "state", 4)
    X = np.zeros((4, 4))
    for i in range(CFG.N + 1):
        if i >= 1:
            want = sx.bounds - kappa * np.sqrt(np.einsum("rj,jk,rk->r", sx.directions, X + P_e, sx.directions))
            np.testing.assert_allclose(ofb.tight_x[i], want, rtol=0, atol=1e-12)
        X = (A + B @ K) @ X @ (A + B @ K).T + F * CFG.W @ F.T
    np.testing.assert_array_equal(ofb.tight_u, plain.tight_u)
    assert np.all(ofb.tight_x[1:] < plain.tight_x[1:])  # every state row is tighter
    assert plain.terminal_constraint is not None and ofb.terminal_constraint is not None
    hp, ho = plain.terminal_constraint.h, ofb.terminal_constraint.h
    assert plain.terminal_constraint.H.shape == ofb.terminal_constraint.H.shape and np.all(ho <= hp + 1e-12)
    with pytest.raises(ValidationError) as e:
        TightenedSMPC(arm_sys, [[CFG.W]], np.diag(CFG.Qdiag), [[CFG.R]], cons, cfg, state_error_cov=-np.eye(4))
    assert e.value.field == "state_error_cov"
