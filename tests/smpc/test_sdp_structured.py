"""The structured P4 solver (smpc.sdp.structured) against Clarabel: the chapter 6 arm, property-based
random problems, W = 0 against the nominal QP, the covariance recursion of its gains, checked
infeasibility verdicts, and faults that become statuses (Clarabel then answers)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smpc.controllers import SolverStatus
from smpc.lqr import dlqr
from smpc.mpc import LinearMPC
from smpc.propagation import propagate
from smpc.sdp.p4 import Level, P4Data, P4Problem
from smpc.sdp.structure import level_rows
from smpc.systems import LTISystem

from tests.smpc.test_sdp import BX, CU, UMAX, XMAX, Q, R  # the chapter 6 constraints and weights

# the reference at tight tolerances (issue 15: "within 1e-6 relative of Clarabel at tight tolerances"); at its
# defaults Clarabel's plan costs up to ~1e-6 more than the structured optimum, whose gap is certified to 1e-9
TIGHT = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "tol_ktratio": 1e-9}


@pytest.fixture(scope="module")
def arm_d(arm1):  # noqa: ANN001, ANN201
    return arm1.discrete(0.02)


def _arm_data(sysd: LTISystem, W: float, **kw) -> P4Data:  # noqa: ANN003
    lq = dlqr(sysd.A, sysd.B, Q, R)
    return P4Data(sysd.A, sysd.B, sysd.F, np.array([[W]]), Q, R, lq.P, kw.pop("N", 20), BX, XMAX, CU, UMAX, **kw)


def _scaled_violation(prob: P4Problem, level: Level, sol, px, pu) -> float:  # noqa: ANN001
    """Worst row of the level on the returned (unscaled) plan, recomputed here from the plan's xbar, X
    and U = K X K' (not the solver's residuals), over max(1, |rhs|) in scaled coordinates."""
    rows = level_rows(prob.scaled, level, px, pu)
    n, m = prob.data.n, prob.data.m
    Txi, Tui = np.linalg.inv(prob.scaled.Tx), np.linalg.inv(prob.scaled.Tu)
    worst = -np.inf
    for j in range(rows.size):
        i, c, kap = int(rows.stage[j]), rows.coef[j], rows.kappa[j]
        if rows.kind[j] == 0:
            mean, cov = Txi @ sol.xbar[i], Txi @ sol.X[i] @ Txi.T
            c = c[:n]
        else:
            KXK = sol.K[i] @ sol.X[i] @ sol.K[i].T
            mean, cov = Tui @ sol.ubar[i], Tui @ KXK @ Tui.T
            c = c[:m]
        lhs = c @ mean + kap * c @ cov @ c
        worst = max(worst, (lhs - rows.rhs[j]) / max(1.0, abs(rows.rhs[j])))
    return worst


def _pair(data: P4Data) -> tuple[P4Problem, P4Problem]:
    """(Clarabel at tight tolerances, structured) for the data; each compiles a level on first use."""
    return P4Problem(data, solver_options=TIGHT), P4Problem(data, solver="structured")


def _compare(pair: tuple[P4Problem, P4Problem], level: Level, x: np.ndarray, px, pu, bound: float,  # noqa: ANN001
             ubound: float) -> str:
    """Solve with both; assert the targets of issue 15 where both answer; return the verdict pair."""
    ref = pair[0].solve(level, x, px, pu, bound)
    prob = pair[1]
    sol = prob.solve(level, x, px, pu, bound)
    if sol.info.get("solver") == "structured":
        # never a feasible level called infeasible; and an optimum only where Clarabel finds one
        assert not (sol.status is SolverStatus.INFEASIBLE and ref.feasible), (level, ref.status)
        if sol.status is SolverStatus.OPTIMAL and ref.status is SolverStatus.OPTIMAL:
            # issue 15's targets: objective 1e-6 relative, first input 1e-5 of its bound, rows 1e-7 scaled
            assert sol.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-9)
            assert np.max(np.abs(sol.ubar[0] - ref.ubar[0])) <= 1e-5 * ubound
            assert _scaled_violation(prob, level, sol, px, pu) <= 1e-7
        if sol.status is SolverStatus.OPTIMAL:
            assert ref.status in (SolverStatus.OPTIMAL, SolverStatus.INACCURATE), ref.status
        if sol.status is SolverStatus.INFEASIBLE:  # certified; Clarabel says infeasible or fails (ERROR)
            assert ref.status in (SolverStatus.INFEASIBLE, SolverStatus.ERROR), ref.status
            assert sol.info["certificate"]["proved"] and sol.info["certificate"]["value"] > 0
    else:  # handed to Clarabel: its answer, and the record says so
        assert sol.info["fallback"] is True and sol.status is ref.status
    return f"{ref.status.value}/{sol.info.get('solver')}:{sol.status.value}"


@pytest.fixture(scope="module")
def arm_pair(arm_d: LTISystem) -> tuple[P4Problem, P4Problem]:
    """Chapter 6's arm (N = 20, W = 4e-4) with a terminal box and the stability constraint."""
    Hf = np.vstack([np.eye(4), -np.eye(4)])
    return _pair(_arm_data(arm_d, 4e-4, Hf=Hf, hf=np.array([0.2, 0.001, 0.5, 0.01] * 2), stability=True))


@pytest.mark.parametrize("x0", [np.array([-math.pi / 2, 0, 0, 0]), np.array([-0.4, 0.0015, 1.2, -0.015]),
                                np.array([0.1, -0.001, -0.3, 0.01])])
def test_arm_levels_match_clarabel(arm_d: LTISystem, arm_pair, x0: np.ndarray) -> None:  # noqa: ANN001
    """The arm at p = 0.6: every level that Algorithm 1 solves, with a stability bound of twice
    lambda_max(P) |x|^2; the structured solver answers (rather than hands over) most of them."""
    lq = dlqr(arm_d.A, arm_d.B, Q, R)
    bound = float(np.max(np.linalg.eigvalsh(lq.P))) * float(x0 @ x0) * 2
    verdicts = [_compare(arm_pair, lev, x0, np.full(6, 0.6), np.full(2, 0.6), bound, 0.124)
                for lev in (Level.P3, Level.P3p, Level.P3pp, Level.P3ppp, Level.P3iv, Level.P3v)]
    assert sum("structured:optimal" in v for v in verdicts) >= 4, verdicts


def test_w_zero_equals_nominal_mpc(arm_d: LTISystem) -> None:
    """W = 0 and p = 1 (mean-only rows): the structured plan is the nominal MPC's QP plan (S = P, the
    same hard constraints), ubar within 1e-5 of the input bound 0.124."""
    prob = P4Problem(_arm_data(arm_d, 0.0, stability=False), solver="structured")
    mpc = LinearMPC(arm_d, Q, R, 20, S="lqr", u_min=-0.124, u_max=0.124, state_constraints=(BX, XMAX))
    for x0 in (np.array([-math.pi / 2, 0, 0, 0]), np.array([-0.3, 0.001, 0.2, -0.01])):
        sol = prob.solve(Level.P3, x0, np.ones(6), np.ones(2))
        assert sol.status is SolverStatus.OPTIMAL and sol.info["solver"] == "structured"
        np.testing.assert_allclose(sol.ubar[:, 0], mpc.step(x0).plan.U[:, 0], atol=1e-5 * 0.124)


def test_gains_reproduce_the_covariance(arm_d: LTISystem) -> None:
    """The recovered K(i) propagated by (6.7) (smpc.propagation, independent code; the regularisation
    eta I as extra noise) give the plan's xbar and X to 1e-9 relative, and U = K X K'."""
    data = _arm_data(arm_d, 4e-4, stability=False)
    prob = P4Problem(data, solver="structured")
    x0 = np.array([-0.4, 0.0015, 1.2, -0.015])
    sol = prob.solve(Level.P3p, x0, np.full(6, 0.6), np.full(2, 0.6))
    assert sol.status is SolverStatus.OPTIMAL and sol.info["solver"] == "structured"
    F_aug = np.hstack([arm_d.F, np.sqrt(data.eta) * prob.scaled.Tx])
    prop = propagate(arm_d.A, arm_d.B, F_aug, np.diag([4e-4, 1.0, 1.0, 1.0, 1.0]), x0, sol.ubar, sol.K)
    np.testing.assert_allclose(prop.xbar, sol.xbar, rtol=1e-9, atol=1e-12)
    scale = np.sqrt(np.einsum("kii,kjj->kij", sol.X[1:], sol.X[1:]))
    assert np.max(np.abs(prop.X[1:] - sol.X[1:]) / scale) < 1e-9
    KXK = np.einsum("imn,inp,iqp->imq", sol.K, sol.X[:-1], sol.K)
    np.testing.assert_allclose(sol.U, KXK, rtol=0, atol=1e-12 * np.max(KXK))


def test_infeasible_verdicts_are_certified_and_confirmed(arm_d: LTISystem) -> None:
    """Two infeasible levels, each confirmed by a closed form independent of both solvers: P3 with a
    terminal deflection bound 1e-5 (facets +-h: adding the two rows gives kappa h' X(N) h <= rhs, and
    X(N) >= F W F' already breaks it), and P3' from a deflection that no input within its bound brings
    inside |chi2(1)| <= 0.0021 in one step. The structured solver says INFEASIBLE with a Farkas
    certificate whose checked value is positive. (Clarabel ends the first with a solver error, not a
    verdict: why the check is a closed form.)"""
    Hf = np.vstack([np.eye(4), -np.eye(4)])
    hf = np.array([0.2, 1e-5, 0.5, 0.01] * 2)
    data = _arm_data(arm_d, 4e-4, Hf=Hf, hf=hf, stability=True)
    prob = P4Problem(data, solver="structured")
    p = (np.full(6, 0.6), np.full(2, 0.6))
    # closed form 1: the terminal rows on chi2 cannot hold for any plan
    pj = data.p_xf / 8
    kf = (1 - pj) / (2 * data.eps * hf[1] * pj)
    FWF = arm_d.F @ arm_d.F.T * 4e-4
    assert kf * FWF[1, 1] > (1 - data.eps / 2) * hf[1]
    # closed form 2: chi2(1) = A[1] x + B[1] u(0) stays outside the bound for every |u(0)| <= 0.124
    x_far = np.array([-0.3, 0.02, 0.0, 0.0])
    assert abs(arm_d.A[1] @ x_far) - abs(arm_d.B[1, 0]) * 0.124 > 0.0021
    for level, x0 in ((Level.P3, np.array([-0.1, 0.0, 0.0, 0.0])), (Level.P3p, x_far)):
        sol = prob.solve(level, x0, *p, 1e4)
        assert sol.status is SolverStatus.INFEASIBLE and sol.info["solver"] == "structured", (level, sol.info)
        cert = sol.info["certificate"]
        assert cert["proved"] and cert["value"] > 0 and np.all(cert["y"] >= 0)


def test_faults_become_statuses(arm_d: LTISystem, monkeypatch: pytest.MonkeyPatch) -> None:
    """A non-finite state gives a status without a plan (never NaN); an iteration cap and a kernel
    that raises hand the level to Clarabel, whose answer is returned and recorded as a fallback."""
    data = _arm_data(arm_d, 4e-4, stability=False)
    prob = P4Problem(data, solver="structured")
    x0 = np.array([-0.4, 0.0015, 1.2, -0.015])
    p = (np.full(6, 0.6), np.full(2, 0.6))
    for x_bad in (np.array([np.nan, 0, 0, 0]), np.array([0, np.inf, 0, 0])):
        bad = prob.solve(Level.P3p, x_bad, *p)
        assert bad.status is SolverStatus.ERROR and bad.ubar is None
    ref = P4Problem(data).solve(Level.P3p, x0, *p)
    prob.structured.max_iter = 0
    capped = prob.solve(Level.P3p, x0, *p)
    assert capped.info["fallback"] and capped.info["structured"]["reason"] == "iteration cap"
    assert capped.objective == pytest.approx(ref.objective, rel=1e-8)  # Clarabel's own answer
    prob.structured.max_iter = 60
    import smpc.sdp.structured as structured

    def broken(*a):  # noqa: ANN002, ANN202
        raise FloatingPointError("injected")

    monkeypatch.setattr(structured, "cov_solve", broken)
    faulty = prob.solve(Level.P3p, x0, *p)
    assert faulty.info["fallback"] and faulty.info["structured"]["status"] == "error"
    assert faulty.status is SolverStatus.OPTIMAL


@st.composite
def _problems(draw):  # noqa: ANN001, ANN202
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    n, m, N = draw(st.integers(2, 6)), draw(st.integers(1, 2)), draw(st.integers(5, 30))
    A = rng.normal(0, 1, (n, n))
    A *= draw(st.floats(0.5, 1.15)) / max(1e-9, float(np.max(np.abs(np.linalg.eigvals(A)))))
    B = rng.normal(0, 1, (n, m))
    Qd, Rd = np.diag(rng.uniform(0.1, 10, n)), np.diag(rng.uniform(0.1, 10, m))
    lq = dlqr(A, B, Qd, Rd)
    Bx = np.vstack([np.eye(n), -np.eye(n)])
    xmax, umax = rng.uniform(0.5, 3.0, 2 * n), rng.uniform(0.3, 2.0, 2 * m)
    term = dict(Hf=Bx, hf=0.5 * xmax) if draw(st.booleans()) else {}
    stab = draw(st.booleans())
    data = P4Data(A, B, rng.normal(0, 1, (n, n)), 10 ** rng.uniform(-5, -2) * np.eye(n), Qd, Rd, lq.P, N, Bx, xmax,
                  np.vstack([np.eye(m), -np.eye(m)]), umax, stability=stab, **term)
    x = rng.uniform(-0.7, 0.7, n) * xmax[:n]
    bound = draw(st.floats(0.5, 20.0)) * float(x @ lq.P @ x) if stab else math.inf
    return data, x, draw(st.floats(0.4, 0.95)), bound, float(np.min(umax))


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(_problems())
def test_random_problems_match_clarabel(case) -> None:  # noqa: ANN001
    """Property: on random P4s (n = 2..6, m = 1..2, N = 5..30, stable and unstable A, with and without
    terminal set and stability bound) at levels P3, P3', P3'', the structured answer meets the issue's
    accuracy targets against Clarabel, never calls a feasible level infeasible, and hands the level to
    Clarabel whenever it cannot certify (derandomised: the suite's runtime and result are fixed; the
    >= 500-problem run is experiments/benchmarks/bench_sdp_structured.py)."""
    data, x, p, bound, ub = case
    px, pu = np.full(2 * data.n, p), np.full(2 * data.m, p)
    pair = _pair(data)
    for level in (Level.P3, Level.P3p, Level.P3pp):
        _compare(pair, level, x, px, pu, bound, ub)


def test_covariance_hessian_equals_central_differences() -> None:
    """The closed-form Hessian of the covariance part (rank-one perturbations, adjoint recursion) equals
    central differences of the Riccati solve's row values (step 1e-6: error ~1e-9 relative)."""
    from smpc.sdp.structured_kernels import cov_hessian, cov_solve

    rng = np.random.default_rng(1)
    n, m, N = 4, 2, 10
    A, B = rng.normal(0, 0.5, (n, n)), rng.normal(0, 1, (n, m))
    FWF = 0.1 * np.eye(n)
    kind = np.array([0, 0, 1, 1, 0], dtype=np.int64)  # state rows at 3, N, 7; input rows at 2, 5
    stage = np.array([3, N, 2, 5, 7], dtype=np.int64)
    coef = rng.normal(0, 1, (5, n))
    coef[2:4, m:] = 0
    w = np.array([0.3, 0.2, 0.5, 0.1, 0.4])
    args = (A, B, FWF, FWF.copy(), np.eye(n), np.eye(m), 2 * np.eye(n), N, kind, stage, coef)
    K, X, Minv, Acl, _, _ = cov_solve(*args, w)
    J = cov_hessian(A, B, K, X, Minv, Acl, N, kind, stage, coef, np.arange(5, dtype=np.int64))
    Jf = np.zeros((5, 5))
    for b in range(5):
        e = np.zeros(5)
        e[b] = 1e-6
        Jf[:, b] = (cov_solve(*args, w + e)[4] - cov_solve(*args, w - e)[4]) / 2e-6
    assert np.max(np.abs(J - Jf)) < 1e-7 * np.max(np.abs(J))
    assert np.max(np.linalg.eigvalsh(J)) < 0  # the covariance part of the dual is concave


@pytest.mark.parametrize("forms", [("facet", "linearised"), ("mean", "exact")])
def test_terminal_and_first_stage_forms_map_onto_the_rows(arm_d: LTISystem, forms: tuple[str, str]) -> None:
    """P4Data's terminal_form and first_stage (issue 16) reach the structured solver through the row
    description (P4Problem.terminal_rows, kappas): the same answers as Clarabel at P3 and P3'."""
    Hf = np.vstack([np.eye(4), -np.eye(4)])
    data = _arm_data(arm_d, 4e-4, Hf=Hf, hf=np.array([0.3, 0.002, 0.8, 0.015] * 2), stability=False,
                     terminal_form=forms[0], first_stage=forms[1])
    pair = _pair(data)
    x0 = np.array([-0.05, 0.0002, 0.1, -0.002])
    verdicts = [_compare(pair, lev, x0, np.full(6, 0.7), np.full(2, 0.7), math.inf, 0.124) for lev in (Level.P3, Level.P3p)]
    assert all("structured:" in v for v in verdicts), verdicts


def test_stability_bound_below_the_least_mean_cost_is_infeasible_at_once(arm_d: LTISystem) -> None:
    """(6.33) alone: a bound below the least mean cost over all plans (closed form ``c0 - f' H^-1 f``) is
    infeasible whatever the chance rows; the structured solver says so before any Newton iteration (on
    random problems these levels used to run into the 60-iteration cap: the multiplier of the bound grew
    linearly while every row's stayed 0), and Clarabel confirms. A bound above it is not called infeasible."""
    data = _arm_data(arm_d, 4e-4, stability=True)
    prob, ref = P4Problem(data, solver="structured"), P4Problem(data)
    x0 = np.array([-0.4, 0.0015, 1.2, -0.015])
    p = (np.full(6, 0.6), np.full(2, 0.6))
    sp = prob.structured
    xs = np.linalg.solve(prob.scaled.Tx, x0)
    f = sp.Fx @ xs
    least = (float(xs @ sp.Cx @ xs) - float(f @ np.linalg.solve(sp.H, f))) * sp.cost_scale  # scaled, x'Qx apart
    rhs_at = lambda b: prob.scaled.stability_rhs(xs, b)  # noqa: E731 - the scaled bound the solver sees
    lo = float(x0 @ data.S @ x0) * 1e-6
    assert rhs_at(lo) < least  # the bound is below the least mean cost: infeasible by the closed form
    sol = prob.solve(Level.P3pp, x0, *p, lo)
    assert sol.status is SolverStatus.INFEASIBLE and sol.info["solver"] == "structured"
    assert sol.info["iterations"] == 0 and sol.info["certificate"]["value"] > 0
    assert ref.solve(Level.P3pp, x0, *p, lo).status is SolverStatus.INFEASIBLE
    hi = 1e4
    assert rhs_at(hi) > least
    assert prob.solve(Level.P3pp, x0, *p, hi).status is SolverStatus.OPTIMAL


def test_certificate_bound_equals_the_riccati_minimum() -> None:
    """The Farkas check's lower bound on ``min_K sum_j w_j c_j' Cov_j(K) c_j`` (its own recursion) equals the
    minimum that the Riccati kernel attains with the cost weights set to zero (a second code), to 1e-9
    relative, where every stage's ``Rt + B'PB`` is well conditioned (weights on state and input rows of
    every stage); and it stays below it when a stage's input weight is dropped."""
    from smpc.sdp.structured import _cov_bound_kernel
    from smpc.sdp.structured_kernels import cov_solve

    rng = np.random.default_rng(3)
    n, m, N = 4, 2, 8
    A, B = rng.normal(0, 0.5, (n, n)), rng.normal(0, 1, (n, m))
    FWF, X1 = 0.1 * np.eye(n), 0.05 * np.eye(n)
    kind = np.array([0] * N + [1] * (N - 1), dtype=np.int64)
    stage = np.array(list(range(1, N + 1)) + list(range(1, N)), dtype=np.int64)
    coef = rng.normal(0, 1, (kind.size, n))
    coef[kind == 1, m:] = 0
    w = rng.uniform(0.1, 1.0, kind.size)
    Z = np.zeros
    _, _, _, _, covval, _ = cov_solve(A, B, FWF, X1, Z((n, n)), Z((m, m)), Z((n, n)), N, kind, stage, coef, w)
    exact = float(w @ covval)
    bound = _cov_bound_kernel(A, B, FWF, X1, N, kind, stage, coef, w)
    assert bound == pytest.approx(exact, rel=1e-9)
    w2 = w.copy()
    w2[(kind == 1) & (stage == 3)] = 0.0  # stage 3 without input weight: Rt + B'PB may be singular
    _, _, _, _, cv2, _ = cov_solve(A, B, FWF, X1, Z((n, n)), 1e-12 * np.eye(m), Z((n, n)), N, kind, stage, coef, w2)
    assert _cov_bound_kernel(A, B, FWF, X1, N, kind, stage, coef, w2) <= float(w2 @ cv2) * (1 + 1e-9)
