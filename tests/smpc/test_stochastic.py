"""StochasticMPC on the chapter 6 example: interface, plan, stability memory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smpc.constraints import ChanceConstraint
from smpc.controllers import Controller, SolverStatus
from smpc.errors import ValidationError
from smpc.relaxation import ExitCode
from smpc.stochastic import SMPCConfig, StochasticMPC


def chapter6_constraints(p: float = 0.6) -> list[ChanceConstraint]:
    return (ChanceConstraint.box(0, -math.pi, 0.5236, p, size=4) + ChanceConstraint.box(1, -0.0021, 0.0021, p, size=4)
            + ChanceConstraint.box(3, -0.02, 0.02, p, size=4) + ChanceConstraint.box(0, -0.124, 0.124, p, size=1, on="input"))


@pytest.fixture(scope="module")
def smpc(arm1) -> StochasticMPC:  # noqa: ANN001
    return StochasticMPC(arm1.discrete(0.02), [[4e-4]], np.diag([50.0, 1, 1, 1]), [[100.0]], chapter6_constraints())


def test_interface_and_plan(smpc: StochasticMPC) -> None:
    assert isinstance(smpc, Controller)
    smpc.reset()
    x = np.array([-math.pi / 2, 0.0, 0.0, 0.0])
    r = smpc.step(x)
    assert r.status in (SolverStatus.OPTIMAL, SolverStatus.INACCURATE)
    assert r.exit_code in [int(c) for c in ExitCode]
    assert r.u.shape == (1,) and abs(r.u[0]) <= 0.124 + 1e-7  # u(t) keeps its (deterministic) bound
    plan = r.plan
    assert plan.ubar.shape == (20, 1) and plan.K.shape == (20, 1, 4) and plan.xbar.shape == (21, 4)
    np.testing.assert_array_equal(plan.K[0], 0.0)  # K(t) = 0: the state is known (6.5)
    np.testing.assert_allclose(plan.xbar[0], x)
    # the mean cost V(x(t)) is what the next step's stability constraint uses
    assert smpc.memory is not None and smpc.memory.V_prev == pytest.approx(plan.V)
    assert plan.V <= smpc.iss.lmax_P * float(x @ x) * (1 + 1e-6)  # (6.20) at the first step


def test_second_step_uses_the_stability_memory(smpc: StochasticMPC, arm1) -> None:  # noqa: ANN001
    """(6.33) at t = 1: the bound combines V(x(0)), |x(0)| and |F w(0)| (here w(0) = 0.02 N m)."""
    smpc.reset()
    d = arm1.discrete(0.02)
    x0 = np.array([-math.pi / 2, 0.0, 0.0, 0.0])
    r0 = smpc.step(x0)
    x1 = d.A @ x0 + d.B @ r0.u + d.F[:, 0] * 0.02
    r1 = smpc.step(x1)
    assert r1.info["norm_Fw_prev"] == pytest.approx(float(np.linalg.norm(d.F[:, 0] * 0.02)), rel=1e-9)
    c = smpc.iss
    nx = float(np.linalg.norm(x0))
    expected = min(r0.plan.V - c.lmin_Q * nx**2 + nx * c.C1p * r1.info["norm_Fw_prev"] + c.C2p * r1.info["norm_Fw_prev"] ** 2,
                   c.lmax_P * float(x1 @ x1))
    assert r1.info["stability_bound"] == pytest.approx(expected, rel=1e-12)
    assert r1.plan.V <= expected * (1 + 1e-6)


def test_reference_must_be_the_origin(smpc: StochasticMPC) -> None:
    with pytest.raises(ValidationError, match="^ref"):
        smpc.step(np.zeros(4), np.ones(4))
    with pytest.raises(ValidationError, match="^mu"):
        SMPCConfig(mu=1.0)
    with pytest.raises(ValidationError, match="^precheck"):
        SMPCConfig(precheck="always")


@pytest.mark.parametrize(("solver", "precheck", "expected"), [("structured", "auto", False), ("CLARABEL", "auto", True),
                                                              ("structured", True, True), ("CLARABEL", False, False)])
def test_precheck_auto_is_off_for_the_solver_that_certifies_itself(arm1, solver: str, precheck: object,  # noqa: ANN001
                                                                   expected: bool) -> None:
    """``precheck="auto"``: the LP certificate runs before interior-point solves only; the structured
    solver proves infeasibility with its own checked Farkas direction (bench_precheck.py: the LP cost
    1.2-2x the step's CPU time for identical exit codes and inputs). An explicit bool is obeyed."""
    c = StochasticMPC(arm1.discrete(0.02), [[4e-4]], np.diag([50.0, 1, 1, 1]), [[100.0]], chapter6_constraints(),
                      SMPCConfig(solver=solver, precheck=precheck))
    assert c.problem.precheck is expected


@pytest.fixture(scope="module")
def smpc_union_kept(arm1) -> StochasticMPC:  # noqa: ANN001
    return StochasticMPC(arm1.discrete(0.02), [[4e-4]], np.diag([50.0, 1, 1, 1]), [[100.0]], chapter6_constraints(),
                         SMPCConfig(terminal_form="union", terminal_fallback="none"))


def test_terminal_never_feasible_is_right(smpc_union_kept: StochasticMPC) -> None:
    """The one-off test that lets Algorithm 1 skip P3 agrees with solving P3: at the origin itself
    (the most favourable mean) the union-bound terminal chance constraint cannot hold, and the SDP
    solver (or the relaxation certificate of the fallback chain) says infeasible too."""
    from smpc.sdp.p4 import Level

    c = smpc_union_kept
    assert c.p3_never_feasible and c.terminal_form_used == "union"
    sol = c.problem.solve(Level.P3, np.zeros(4), c.sx.probabilities, c.su.probabilities)
    assert sol.status is SolverStatus.INFEASIBLE
    assert c.problem.solve(Level.P3p, np.zeros(4), c.sx.probabilities, c.su.probabilities).feasible


def test_union_terminal_falls_back_to_the_mean_form_like_the_tightened_qp(smpc: StochasticMPC) -> None:
    """Default ``terminal_fallback="mean"``: the union form can never hold on the arm, so the mean
    form (Remark 1) is used, as TightenedSMPC does, and P3 is then feasible at the origin."""
    from smpc.sdp.p4 import Level

    assert smpc.terminal_form_used == "mean" and not smpc.p3_never_feasible
    assert smpc.problem.solve(Level.P3, np.zeros(4), smpc.sx.probabilities, smpc.su.probabilities).feasible


def test_best_terminal_means_is_an_lp_emptiness_test_not_an_origin_test() -> None:
    """Known answers in 1-D: ``x <= 1 - 0.2`` and ``-x <= 0.1 - 0.3`` leave ``0.2 <= x <= 0.8``, a non-empty
    set without the origin (the old origin test called it infeasible); with ``rf = 0.3`` on the first
    row the bounds cross (``x <= 0.1``, ``x >= 0.2``): empty."""
    from smpc.stochastic import best_terminal_means

    H = np.array([[1.0], [-1.0]])
    kf = np.array([0.2, 0.3])  # with FWF = 1 the back-off of each row is kf
    s = best_terminal_means(H, kf, [1.0, 0.1], [[1.0]])
    assert not s.is_empty() and not s.contains(np.zeros(1))
    assert s.contains(np.array([0.5]))
    assert best_terminal_means(H, kf, [0.3, 0.1], [[1.0]]).is_empty()
