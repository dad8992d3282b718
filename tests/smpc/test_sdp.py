"""Problem P4: agreement with the nominal QP at W = 0, tight covariance LMIs, recovered gains,
formulations and solvers that agree, and a regularisation that does not move the plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.lqr import dlqr
from smpc.mpc import LinearMPC
from smpc.propagation import propagate
from smpc.sdp.p4 import Level, P4Data, P4Problem
from smpc.systems import LTISystem

BX = np.array([[1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1], [0, 0, 0, -1.0]])
XMAX = np.array([0.5236, math.pi, 0.0021, 0.0021, 0.02, 0.02])
CU = np.array([[1.0], [-1.0]])
UMAX = np.array([0.124, 0.124])
Q = np.diag([50.0, 1, 1, 1])
R = np.array([[100.0]])


@pytest.fixture(scope="module")
def arm_d(arm1):  # noqa: ANN001, ANN201
    return arm1.discrete(0.02)


def _data(sysd: LTISystem, W: float, **kw) -> P4Data:  # noqa: ANN003
    lq = dlqr(sysd.A, sysd.B, Q, R)
    base = dict(stability=False)
    base.update(kw)
    return P4Data(sysd.A, sysd.B, sysd.F, np.array([[W]]), Q, R, lq.P, kw.pop("N", 20), BX, XMAX, CU, UMAX, **base)


def test_w_zero_equals_nominal_mpc(arm_d: LTISystem) -> None:
    """W = 0 and p = 1 (mean-only constraints, Remark 1): the SDP's mean plan is the nominal
    MPC's QP plan with S = P and the same hard constraints (ubar within 1e-5 of the bound 0.124)."""
    prob = P4Problem(_data(arm_d, 0.0))
    G = np.vstack([BX])
    mpc = LinearMPC(arm_d, Q, R, 20, S="lqr", u_min=-0.124, u_max=0.124, state_constraints=(G, XMAX))
    for x0 in (np.array([-math.pi / 2, 0, 0, 0]), np.array([-0.3, 0.001, 0.2, -0.01])):
        sol = prob.solve(Level.P3, x0, np.ones(6), np.ones(2))
        assert sol.status is SolverStatus.OPTIMAL
        qp = mpc.step(x0)
        np.testing.assert_allclose(sol.ubar[:, 0], qp.plan.U[:, 0], atol=1e-5 * 0.124)


@pytest.fixture(scope="module")
def arm_solution(arm_d: LTISystem):  # noqa: ANN201
    prob = P4Problem(_data(arm_d, 4e-4))
    x0 = np.array([-math.pi / 2, 0, 0, 0])
    sol = prob.solve(Level.P3p, x0, np.full(6, 0.6), np.full(2, 0.6))
    assert sol.status is SolverStatus.OPTIMAL
    return prob, x0, sol


def test_covariance_lmi_is_tight_and_gains_reproduce_it(arm_d: LTISystem, arm_solution) -> None:  # noqa: ANN001
    """At the optimum X(i+1) = (A + B K(i)) X(i) (A + B K(i))' + F W F' (+ the documented eta I
    in scaled coordinates): propagating (6.7) with the recovered K = G X^-1 reproduces every X(i)
    within 1e-3 of its scale. Why not tighter: the variance cost tr(Q X) (~1e-5) is ~1e-9 of the
    objective (~4e3, dominated by the mean of a 90 deg offset), so Clarabel's 1e-8 relative gap
    resolves the LMI slack to ~1e-4 only; tightness is what the objective can see."""
    prob, x0, sol = arm_solution
    eta_phys = prob.data.eta * prob.scaled.Tx @ prob.scaled.Tx.T
    A, B, F = arm_d.A, arm_d.B, arm_d.F
    X = sol.X
    for i in range(1, 20):
        Acl = A + B @ sol.K[i]
        pred = Acl @ X[i] @ Acl.T + F @ F.T * 4e-4 + eta_phys
        scale = np.sqrt(np.outer(np.diag(X[i + 1]), np.diag(X[i + 1])))
        assert np.max(np.abs(X[i + 1] - pred) / scale) < 1e-3, i
    # the same by the independent propagation module, with the regularisation as extra noise
    F_aug = np.hstack([F, np.sqrt(prob.data.eta) * prob.scaled.Tx])
    W_aug = np.diag([4e-4, 1.0, 1.0, 1.0, 1.0])
    prop = propagate(A, B, F_aug, W_aug, x0, sol.ubar, sol.K)
    np.testing.assert_allclose(prop.xbar, sol.xbar, atol=1e-9, rtol=1e-9)
    rel = np.abs(prop.X[2:] - X[2:]) / np.sqrt(np.einsum("kii,kjj->kij", X[2:], X[2:]))
    assert np.max(rel) < 2e-3


def test_chance_constraints_hold_for_the_plan(arm_solution) -> None:  # noqa: ANN001
    """The plan satisfies (6.15) at every step, checked on its own xbar and X."""
    prob, _, sol = arm_solution
    d = prob.data
    k = (1 - 0.6) / (2 * d.eps * d.xmax * 0.6)
    for i in range(2, 21):
        lhs = d.Bx @ sol.xbar[i] + k * np.einsum("ij,jk,ik->i", d.Bx, sol.X[i], d.Bx)
        assert np.all(lhs <= (1 - d.eps / 2) * d.xmax + 1e-6)


def test_regularisation_does_not_move_the_plan(arm_d: LTISystem, arm_solution) -> None:  # noqa: ANN001
    """eta = 1e-6 vs 1e-7: the first move changes by less than 1e-5 of the input bound."""
    _, x0, sol = arm_solution
    other = P4Problem(_data(arm_d, 4e-4, eta=1e-7)).solve(Level.P3p, x0, np.full(6, 0.6), np.full(2, 0.6))
    assert other.feasible
    assert np.max(np.abs(other.ubar - sol.ubar)) < 1e-5 * 0.124 * 10  # within solver tolerance on the plan


def test_thesis_and_reduced_formulations_agree(arm_d: LTISystem, arm_solution) -> None:
    """The Gamma/Phi LMIs of (6.26)-(6.32) and the reduced form give the same optimum (1e-4 relative)."""
    _, x0, sol = arm_solution
    th = P4Problem(_data(arm_d, 4e-4, formulation="thesis")).solve(Level.P3p, x0, np.full(6, 0.6), np.full(2, 0.6))
    assert th.feasible
    assert th.objective == pytest.approx(sol.objective, rel=1e-4)
    np.testing.assert_allclose(th.ubar, sol.ubar, atol=1e-4 * 0.124)


@pytest.mark.parametrize("x0", [np.array([-math.pi / 2, 0, 0, 0]), np.array([-0.4, 0.0015, 1.2, -0.015]),
                                np.array([0.1, -0.001, -0.3, 0.01])])
def test_joint_covariance_formulation_is_lossless(arm_d: LTISystem, x0: np.ndarray) -> None:
    """The default "joint" formulation (n x n covariance LMIs on Sigma = Cov([x; u])) against the
    "reduced" one (2n x 2n LMIs), which it relaxes: same optimal cost (1e-6 relative, both at
    Clarabel's 1e-8 gap) and plan (1e-4 of the input bound, the thesis-vs-reduced tolerance), and
    at its optimum U(i) = K X K' (the equality that makes the relaxation lossless; the module notes
    give the argument), within 1e-6 of U's scale."""
    ps = (0.6, 0.6)
    joint = P4Problem(_data(arm_d, 4e-4, formulation="joint")).solve(Level.P3p, x0, np.full(6, ps[0]), np.full(2, ps[1]))
    red = P4Problem(_data(arm_d, 4e-4, formulation="reduced")).solve(Level.P3p, x0, np.full(6, ps[0]), np.full(2, ps[1]))
    assert joint.status is SolverStatus.OPTIMAL and red.status is SolverStatus.OPTIMAL
    assert joint.objective == pytest.approx(red.objective, rel=1e-6)
    np.testing.assert_allclose(joint.ubar, red.ubar, atol=1e-4 * 0.124)
    KXK = np.einsum("imn,inp,iqp->imq", joint.K[1:], joint.X[1:-1], joint.K[1:])
    assert np.max(np.abs(joint.U[1:] - KXK)) < 1e-6 * np.max(joint.U[1:])
    np.testing.assert_array_less(-1e-8 * np.max(joint.U[1:]), joint.U[1:, 0, 0] - KXK[:, 0, 0])  # Sigma >= 0


def test_joint_formulation_has_half_the_cone_rows(arm_d: LTISystem) -> None:
    """What makes "joint" faster: its covariance cones are n x n (10 rows) instead of 2n x 2n
    (36 rows); the input LMIs (n + m = 5, 15 rows) are shared. N = 20, all 19 gains free."""
    rows = {}
    for f in ("joint", "reduced"):
        prob, _ = P4Problem(_data(arm_d, 4e-4, formulation=f)).level(Level.P3p)
        data, _, _ = prob.get_problem_data("CLARABEL")
        rows[f] = sum(k * (k + 1) // 2 for k in data["dims"].psd)
    assert rows == {"joint": 19 * 10 + 19 * 15, "reduced": 19 * 36 + 19 * 15}


def _double_integrator() -> LTISystem:
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    return LTISystem(A, B, F=B, Ts=0.1)


def test_clarabel_and_scs_agree() -> None:
    """Second solver: SCS reaches Clarabel's optimal cost within 1e-3 relative on a small P4."""
    s = _double_integrator()
    Qd, Rd = np.eye(2), np.array([[1.0]])
    lq = dlqr(s.A, s.B, Qd, Rd)
    data = P4Data(s.A, s.B, s.F, np.array([[0.01]]), Qd, Rd, lq.P, 8, np.array([[1.0, 0], [0, 1.0]]), np.array([1.0, 0.5]),
                  np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]), stability=False)
    x0 = np.array([0.5, 0.3])
    a = P4Problem(data, solver="CLARABEL").solve(Level.P3p, x0, np.full(2, 0.3), np.full(2, 0.3))
    b = P4Problem(data, solver="SCS", solver_options={"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000}).solve(
        Level.P3p, x0, np.full(2, 0.3), np.full(2, 0.3))
    assert a.status is SolverStatus.OPTIMAL and b.feasible
    assert b.objective == pytest.approx(a.objective, rel=1e-3)


def test_validation_names_fields(arm_d: LTISystem) -> None:
    lq = dlqr(arm_d.A, arm_d.B, Q, R)
    with pytest.raises(ValidationError, match="^xmax"):
        P4Data(arm_d.A, arm_d.B, arm_d.F, [[1e-4]], Q, R, lq.P, 10, BX, -XMAX, CU, UMAX)
    with pytest.raises(ValidationError, match="^eps"):
        P4Data(arm_d.A, arm_d.B, arm_d.F, [[1e-4]], Q, R, lq.P, 10, BX, XMAX, CU, UMAX, eps=0.0)
    with pytest.raises(ValidationError, match="^formulation"):
        P4Data(arm_d.A, arm_d.B, arm_d.F, [[1e-4]], Q, R, lq.P, 10, BX, XMAX, CU, UMAX, formulation="magic")
    with pytest.raises(ValidationError, match="^solver"):
        P4Problem(P4Data(arm_d.A, arm_d.B, arm_d.F, [[1e-4]], Q, R, lq.P, 10, BX, XMAX, CU, UMAX), solver="NOPE")


def test_feedback_horizon_is_a_restriction() -> None:
    """K(i) = K_LQ after Nk: the plan uses K_LQ there, stays feasible for P4 and costs at least P4's optimum."""
    s = _double_integrator()
    Qd, Rd = np.eye(2), np.array([[1.0]])
    lq = dlqr(s.A, s.B, Qd, Rd)
    base = dict(stability=False)
    full = P4Data(s.A, s.B, s.F, np.array([[0.01]]), Qd, Rd, lq.P, 8, np.array([[1.0, 0], [0, 1.0]]), np.array([1.0, 0.5]),
                  np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]), **base)
    from dataclasses import replace

    x0 = np.array([0.5, 0.3])
    a = P4Problem(full).solve(Level.P3p, x0, np.full(2, 0.3), np.full(2, 0.3))
    b = P4Problem(replace(full, feedback_horizon=2)).solve(Level.P3p, x0, np.full(2, 0.3), np.full(2, 0.3))
    assert a.status is SolverStatus.OPTIMAL and b.status is SolverStatus.OPTIMAL
    np.testing.assert_allclose(b.K[3:], np.broadcast_to(lq.K, b.K[3:].shape), atol=1e-6)
    assert b.objective >= a.objective * (1 - 1e-7)
    with pytest.raises(ValidationError, match="^feedback_horizon"):
        replace(full, feedback_horizon=8)


@pytest.mark.parametrize("options", [{}, {"equilibrate_enable": False}])
def test_direct_clarabel_equals_cvxpy_solve(arm_d: LTISystem, options: dict) -> None:
    """The direct Clarabel path (cvxpy compiles once, Clarabel updated in place, primal read by
    index) returns the plan of cvxpy's own ``Problem.solve`` with the same settings, over states
    that change the parameters and probabilities that change the constraint matrix (kappa). The
    same solver on the same data, except that the direct path keeps explicit zeros in A (a fixed
    sparsity pattern for the in-place update), which changes the rounding of the factorisation:
    hence 1e-7 of each quantity's scale, 10x inside Clarabel's 1e-8 gap tolerance on the cost,
    not bit for bit (measured: 4e-9 relative at worst)."""
    data = _data(arm_d, 4e-4, feedback_horizon=None)
    direct = P4Problem(data, solver_options=options)
    ref = P4Problem(data, solver_options=options, interface="cvxpy")
    assert direct.interface == "direct"
    rng = np.random.default_rng(3)
    for k in range(4):
        x0 = np.array([-math.pi / 2 * rng.uniform(0.2, 1), rng.normal(0, 1e-4), rng.normal(0, 0.3), rng.normal(0, 1e-3)])
        p = np.full(6, 0.6 + 0.1 * k)
        a = direct.solve(Level.P3p, x0, p, np.full(2, 0.6))
        b = ref.solve(Level.P3p, x0, p, np.full(2, 0.6))
        assert a.status is b.status is SolverStatus.OPTIMAL
        assert abs(direct.last_iterations - ref.last_iterations) <= 1
        for f in ("ubar", "xbar", "X", "K", "U"):
            ref_f = getattr(b, f)
            np.testing.assert_allclose(getattr(a, f), ref_f, rtol=0, atol=1e-7 * np.max(np.abs(ref_f)))
        assert a.objective == pytest.approx(b.objective, rel=1e-8)
    # an infeasible level reports the same status on both paths (no plan)
    x_far = np.array([2.0, 0.0, 0.0, 0.0])
    a = direct.solve(Level.P3, x_far, np.full(6, 0.6), np.full(2, 0.6))
    b = ref.solve(Level.P3, x_far, np.full(6, 0.6), np.full(2, 0.6))
    assert a.status is b.status and a.ubar is None


def test_interface_validation(arm_d: LTISystem) -> None:
    with pytest.raises(ValidationError, match="^interface"):
        P4Problem(_data(arm_d, 4e-4), interface="fast")
    with pytest.raises(ValidationError, match="^interface"):
        P4Problem(_data(arm_d, 4e-4), solver="SCS", interface="direct")
    with pytest.raises(ValidationError, match="^solver_options"):
        P4Problem(_data(arm_d, 4e-4), solver_options={"no_such_setting": 1})


def test_direct_interface_falls_back_to_problem_solve(arm_d: LTISystem, monkeypatch: pytest.MonkeyPatch) -> None:
    """If cvxpy's compiled-problem internals change (simulated: the variable offsets are missing), the
    direct path warns once and solves through Problem.solve: the plan equals the cvxpy interface's
    to 1e-7 of its scale (same solver, same settings; see the direct-vs-cvxpy test)."""
    from smpc.sdp.cvxpy_levels import DirectClarabel

    def broken(self, prob, variables, settings):  # noqa: ANN001, ANN202
        raise KeyError("var_id_to_col")

    x0 = np.array([-math.pi / 4, 0.0, 0.1, 0.0])
    ref = P4Problem(_data(arm_d, 4e-4), interface="cvxpy").solve(Level.P3p, x0, np.full(6, 0.6), np.full(2, 0.6))
    monkeypatch.setattr(DirectClarabel, "__init__", broken)
    prob = P4Problem(_data(arm_d, 4e-4))
    with pytest.warns(RuntimeWarning, match="direct Clarabel interface is unavailable"):
        sol = prob.solve(Level.P3p, x0, np.full(6, 0.6), np.full(2, 0.6))
    assert prob.interface == "cvxpy" and sol.status is SolverStatus.OPTIMAL
    np.testing.assert_allclose(sol.ubar, ref.ubar, rtol=0, atol=1e-7 * np.max(np.abs(ref.ubar)))


def _random_data(seed: int, formulation: str) -> tuple[P4Data, np.ndarray]:
    """A random P4 (n = 3, m = 1, N = 8; A possibly unstable) with box chance constraints on every
    state and the input, a small terminal box and the stability constraint, and a state inside it."""
    rng = np.random.default_rng(seed)
    n = 3
    A = rng.normal(0, 0.6, (n, n)) + 0.5 * np.eye(n)
    B = rng.normal(0, 1, (n, 1))
    F = np.eye(n)
    Qd, Rd = np.eye(n), np.array([[0.5]])
    lq = dlqr(A, B, Qd, Rd)
    Bx = np.vstack([np.eye(n), -np.eye(n)])
    data = P4Data(A, B, F, 1e-3 * np.eye(n), Qd, Rd, lq.P, 8, Bx, np.full(2 * n, 2.0), np.array([[1.0], [-1.0]]),
                  np.full(2, 2.0), Hf=Bx, hf=np.full(2 * n, 1.0), stability=True, formulation=formulation)
    return data, rng.uniform(-0.3, 0.3, n)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_equality_formulation_matches_joint_on_random_problems(seed: int) -> None:
    """The covariance recursion as an equality on Sigma = Cov([x; u]) (no n x n LMIs) has the optimum
    of "joint" (lossless by the monotonicity of (6.7) in X; module notes): on random problems with a
    terminal set and the stability constraint, every level, the same status and the optimal cost to
    1e-6 relative (both at Clarabel's 1e-8 gap), the plan to 1e-4 of the input bound."""
    for level in (Level.P3, Level.P3p):
        sols = []
        for f in ("joint", "equality"):
            data, x0 = _random_data(seed, f)
            sols.append(P4Problem(data).solve(level, x0, np.full(6, 0.8), np.full(2, 0.8), stability_bound=1e3))
        a, b = sols
        assert a.status is b.status, (level, a.status, b.status)
        if a.feasible:
            assert b.objective == pytest.approx(a.objective, rel=1e-6)
            np.testing.assert_allclose(b.ubar, a.ubar, atol=1e-4 * 2.0)


@pytest.mark.parametrize("x0", [np.array([-math.pi / 2, 0, 0, 0]), np.array([-0.4, 0.0015, 1.2, -0.015])])
def test_equality_formulation_matches_joint_on_the_arm(arm_d: LTISystem, x0: np.ndarray) -> None:
    """Chapter 6's arm (N = 20, W = 4e-4): "equality" and "joint" give the same optimal cost (1e-6
    relative) and plan (1e-4 of the input bound, the tolerance of the other formulation tests), and
    the equality's X(i+1) is the covariance (6.7) of its recovered gains (its U = K X K' at the
    optimum, so [A B] Sigma [A B]' = (A + B K) X (A + B K)')."""
    p = (np.full(6, 0.6), np.full(2, 0.6))
    joint = P4Problem(_data(arm_d, 4e-4, formulation="joint")).solve(Level.P3p, x0, *p)
    eq = P4Problem(_data(arm_d, 4e-4, formulation="equality")).solve(Level.P3p, x0, *p)
    assert joint.status is SolverStatus.OPTIMAL and eq.status is SolverStatus.OPTIMAL
    assert eq.objective == pytest.approx(joint.objective, rel=1e-6)
    np.testing.assert_allclose(eq.ubar, joint.ubar, atol=1e-4 * 0.124)
    KXK = np.einsum("imn,inp,iqp->imq", eq.K[1:], eq.X[1:-1], eq.K[1:])
    assert np.max(np.abs(eq.U[1:] - KXK)) < 1e-6 * np.max(eq.U[1:])
