"""The C structured P4 solver (rt/templates/smpc_sdp.c) against the Python one (smpc.sdp.structured):
the same rows, verdicts and plans to 1e-9 on the chapter 6 arm and on random problems; faults give a
status, never NaN; the bundle compiles with -Werror (compile_sdp_shared raises on any warning)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rt.sdp_binding import CStructuredSDP
from rt.sdp_codegen import LEVELS, compile_sdp_shared, generate_sdp_bundle
from smpc.lqr import dlqr
from smpc.sdp.p4 import P4Data, P4Problem
from smpc.sdp.structure import level_rows

from tests.smpc.test_sdp import BX, CU, UMAX, XMAX, Q, R  # the chapter 6 constraints and weights

# Python and C run the same iteration in the same order (same Newton iterations and evaluations); what
# differs is the summation order inside products: round-off, ~1e-13 measured; 1e-9 is the bar
TOL = 1e-9
VERDICT = {"optimal": "solved", "infeasible": "infeasible", "unknown": ("unknown", "max_iterations", "nonfinite")}


def _same(a, b) -> bool:  # noqa: ANN001
    """Python verdict ``a.status`` and C verdict ``b.status`` agree (Python's 'unknown' covers the C
    caps and stalls)."""
    want = VERDICT[a.status]
    return b.status in want if isinstance(want, tuple) else b.status == want


def _plan_error(a, b) -> float:  # noqa: ANN001
    return max(float(np.max(np.abs(a.u - b.u))), float(np.max(np.abs(a.K - b.K))), float(np.max(np.abs(a.X - b.X))),
               float(np.max(np.abs(a.xbar - b.xbar))), abs(a.primal - b.primal) / max(1.0, abs(a.primal)))


def _bundle(problem: P4Problem, tmp, ctrl=None) -> CStructuredSDP:  # noqa: ANN001
    out = generate_sdp_bundle(problem, tmp, ctrl)
    return CStructuredSDP(compile_sdp_shared(out))


@pytest.fixture(scope="module")
def arm_c(arm1, tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN001, ANN201
    sysd = arm1.discrete(0.02)
    lq = dlqr(sysd.A, sysd.B, Q, R)
    Hf = np.vstack([np.eye(4), -np.eye(4)])
    data = P4Data(sysd.A, sysd.B, sysd.F, np.array([[4e-4]]), Q, R, lq.P, 20, BX, XMAX, CU, UMAX,
                  Hf=Hf, hf=np.array([0.3, 1e-3, 0.2, 0.01] * 2), terminal_form="mean")
    prob = P4Problem(data, solver="structured")
    out = tmp_path_factory.mktemp("sdp_arm")
    return prob, _bundle(prob, out), out


def test_rows_follow_the_probabilities_as_in_python(arm_c) -> None:  # noqa: ANN001
    """kappa and rhs computed in C from px, pu equal P4Problem.kappas through level_rows exactly
    (same formulas, same order of operations)."""
    prob, cc, _ = arm_c
    for p in (0.6, 0.6 * 1.1 ** 3, 0.93, 1.0):
        px, pu = np.full(cc.nbx, p), np.full(cc.ncu, min(1.0, p * 1.05))
        for li, level in enumerate(LEVELS):
            rows = level_rows(prob.scaled, level, px, pu)
            k, r = cc.rows(li, px, pu)
            np.testing.assert_array_equal(k, rows.kappa)
            np.testing.assert_array_equal(r, rows.rhs)


def test_c_equals_python_on_arm_states(arm_c) -> None:  # noqa: ANN001
    """120 arm states x 6 levels (warm starts carried along in both): the same verdict everywhere, the same
    iteration count, and the plan (u, K, X, xbar, cost) within 1e-9."""
    prob, cc, _ = arm_c
    cc.reset_warm()
    prob.structured._levels.clear()
    # the C solver iterates where the Python one may answer from a kept certificate (0 iterations, the same
    # verdict): compared iteration for iteration with that off
    prob.structured.keep_certificates = False
    rng = np.random.default_rng(15)
    px, pu = np.full(cc.nbx, 0.6), np.full(cc.ncu, 0.6)
    worst, solved, infeasible = 0.0, 0, 0
    for _ in range(120):
        x = rng.normal(size=4) * [0.5, 1e-3, 0.3, 0.02]
        xs = np.linalg.solve(prob.scaled.Tx, x)
        stab = prob.scaled.stability_rhs(xs, rng.uniform(0.5, 5.0) * float(x @ prob.data.S @ x))
        for li, level in enumerate(LEVELS):
            a = prob.structured.solve(level, xs, px, pu, stab)
            b = cc.solve_level(li, xs, px, pu, stab)
            assert _same(a, b), (level, a.status, a.reason, b.status)
            assert (a.iterations, a.evaluations) == (b.iterations, b.evaluations), (level, a.reason)
            if a.status == "optimal":
                solved += 1
                worst = max(worst, _plan_error(a, b))
                np.testing.assert_allclose(b.lam, a.lam, rtol=0, atol=1e-9 * max(1.0, float(np.max(a.lam, initial=0))))
            infeasible += a.status == "infeasible"
    assert worst <= TOL, worst
    assert solved >= 200 and infeasible >= 50, (solved, infeasible)  # both verdicts exercised


def _random_data(rng: np.random.Generator) -> P4Data:
    """A random P4 as in experiments/benchmarks/bench_sdp_structured.py (n = 2..6, m = 1..2, N = 5..30,
    stable and unstable, with and without terminal set and stability constraint)."""
    n, m, N = int(rng.integers(2, 7)), int(rng.integers(1, 3)), int(rng.integers(5, 31))
    A = rng.normal(0, 1, (n, n))
    A *= rng.uniform(0.5, 1.15) / max(1e-9, float(np.max(np.abs(np.linalg.eigvals(A)))))
    B, F = rng.normal(0, 1, (n, m)), rng.normal(0, 1, (n, n))
    W = 10 ** rng.uniform(-5, -2) * np.eye(n)
    Qr, Rr = np.diag(rng.uniform(0.1, 10, n)), np.diag(rng.uniform(0.1, 10, m))
    lq = dlqr(A, B, Qr, Rr)
    Bx, Cu = np.vstack([np.eye(n), -np.eye(n)]), np.vstack([np.eye(m), -np.eye(m)])
    xmax, umax = rng.uniform(0.5, 3.0, 2 * n), rng.uniform(0.3, 2.0, 2 * m)
    kw = dict(Hf=Bx, hf=0.5 * xmax) if rng.random() < 0.5 else {}
    return P4Data(A, B, F, W, Qr, Rr, lq.P, N, Bx, xmax, Cu, umax, stability=bool(rng.random() < 0.5), **kw)


def test_c_equals_python_on_random_problems(tmp_path) -> None:  # noqa: ANN001
    """8 random problems x 4 states x levels P3, P3', P3'': same verdict, plan within 1e-9."""
    rng = np.random.default_rng(2026)
    worst, solved = 0.0, 0
    for k in range(8):
        data = _random_data(rng)
        prob = P4Problem(data, solver="structured")
        cc = _bundle(prob, tmp_path / f"p{k}")
        for _ in range(4):
            x = rng.uniform(-1, 1, data.n) * 0.7 * data.xmax[: data.n]
            p = rng.uniform(0.4, 0.95)
            px, pu = np.full(2 * data.n, p), np.full(2 * data.m, p)
            bound = rng.uniform(0.5, 20.0) * float(x @ data.S @ x) if data.stability else math.inf
            xs = np.linalg.solve(prob.scaled.Tx, x)
            stab = prob.scaled.stability_rhs(xs, bound) if data.stability else 0.0
            for li in range(3):
                a = prob.structured.solve(LEVELS[li], xs, px, pu, stab)
                b = cc.solve_level(li, xs, px, pu, stab)
                assert _same(a, b), (k, li, a.status, a.reason, b.status)
                if a.status == "optimal":
                    solved += 1
                    worst = max(worst, _plan_error(a, b))
    assert worst <= TOL, worst
    assert solved >= 30, solved  # most of the 96 solves have a plan


def test_faults_give_a_status_never_nan(arm_c) -> None:  # noqa: ANN001
    """A non-finite state, a non-finite probability and a Newton cap of 1 give nonfinite / max_iterations
    with an all-zero plan (finite), never NaN; the cap restored, the same state solves."""
    prob, cc, _ = arm_c
    px, pu = np.full(cc.nbx, 0.6), np.full(cc.ncu, 0.6)
    x = np.array([0.3, 0.0, 0.0, 0.0])
    xs = np.linalg.solve(prob.scaled.Tx, x)
    stab = prob.scaled.stability_rhs(xs, 2.0 * float(x @ prob.data.S @ x))

    def finite_and_empty(r) -> bool:  # noqa: ANN001
        arrays = (r.u, r.K, r.X, r.xbar, r.lam)
        return all(np.all(np.isfinite(a)) for a in arrays) and not np.any(r.u) and math.isfinite(r.primal)

    for bad_x in (np.array([np.nan, 0, 0, 0]), np.array([0, np.inf, 0, 0])):
        r = cc.solve_level(1, bad_x, px, pu, stab)
        assert r.status == "nonfinite" and finite_and_empty(r)
    r = cc.solve_level(1, xs, np.array([np.nan] + [0.6] * (cc.nbx - 1)), pu, stab)
    assert r.status == "nonfinite" and finite_and_empty(r)
    r = cc.solve_level(1, xs, px, pu, math.inf)
    assert r.status == "nonfinite" and finite_and_empty(r)
    cc.reset_warm()
    before = cc.set_max_iter(1)
    try:
        r = cc.solve_level(1, xs, px, pu, stab)
    finally:
        cc.set_max_iter(before)
    assert r.status == "max_iterations" and r.iterations == 1 and finite_and_empty(r)
    r = cc.solve_level(1, xs, px, pu, stab)
    assert r.status == "solved" and r.max_residual <= 1e-8  # the certified answer once the cap is lifted


@pytest.fixture(scope="module")
def chapter6_c(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """The chapter 6 StochasticMPC (structured solver, its Clarabel fallback) and its C Algorithm 1."""
    from experiments.chapter6 import Chapter6Config, chapter6_constraints
    from plants.flexible_arm.model import ArmModel
    from plants.flexible_arm.params import get_parameters
    from smpc.stochastic import SMPCConfig, StochasticMPC

    cfg = Chapter6Config()
    sysd = ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)
    ctrl = StochasticMPC(sysd, [[cfg.W]], np.diag(cfg.Qdiag), [[cfg.R]], chapter6_constraints(cfg),
                         SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf, solver="structured"))
    cc = _bundle(ctrl.problem.primary, tmp_path_factory.mktemp("sdp_ladder"), ctrl)
    return cfg, sysd, ctrl, cc


def test_algorithm1_in_c_equals_python_along_the_closed_loop(chapter6_c) -> None:  # noqa: ANN001
    """260 steps of the chapter 6 manoeuvre (seeded noise, Python's u applied), each controller with its own
    stability memory: the same exit code at every step (Python hands an unknown level to Clarabel, C
    relaxes it: no such step here), u(0), the bound (6.33) and V within 1e-9, and the C step's solves
    equal the Python log's."""
    cfg, sysd, ctrl, cc = chapter6_c
    ctrl.reset()
    cc.reset()
    rng = np.random.default_rng(0)
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    differing, worst, codes = [], 0.0, set()
    for k in range(260):
        a, b = ctrl.step(x), cc.step(x)
        codes.add(a.exit_code)
        if a.exit_code != b.exit_code:
            differing.append((k, a.exit_code, a.info["log"], b.exit_code, b.log))
        else:
            worst = max(worst, float(np.max(np.abs(a.u - b.u))), abs(a.info["stability_bound"] - b.bound) / max(1.0, b.bound))
            if a.plan is not None:
                worst = max(worst, abs(a.plan.V - b.mean_cost) / max(1.0, abs(a.plan.V)))
                assert b.solves == sum(1 for e in a.info["log"] if e[0] != "P3 skipped"), k
        x = sysd.A @ x + sysd.B[:, 0] * a.u[0] + sysd.F[:, 0] * rng.normal(0.0, math.sqrt(cfg.W))
    assert differing == [], differing
    assert worst <= TOL, worst
    assert {0, 1, 2} <= codes, codes  # the ladder is exercised: P3, P3' and the probability search answer


def test_algorithm1_in_c_faults(chapter6_c) -> None:  # noqa: ANN001
    """A non-finite state: exit 8, u = 0, the memory forgotten (the next step's bound is the first-step cap
    lmax(P) |x|^2, as after StochasticMPC.reset); a Newton cap of 1 from cold multipliers: every level with
    rows stops at the cap (unknown, relaxed), P3v (no rows: lam = 0 is its optimum) answers, exit 6."""
    cfg, sysd, ctrl, cc = chapter6_c
    cc.reset()
    x = np.array([0.2, 0.0, 0.0, 0.0])
    cc.step(x)
    bad = cc.step(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert bad.exit_code == 8 and np.all(bad.u == 0.0) and bad.solves == 0
    nxt = cc.step(x)
    assert nxt.bound == pytest.approx(ctrl.iss.lmax_P * float(x @ x), rel=1e-12)
    before = cc.set_max_iter(1)
    cc.reset_warm()
    try:
        capped = cc.step(np.array([0.5, 0.0, 0.1, 0.0]))
    finally:
        cc.set_max_iter(before)
    assert capped.exit_code == 6 and capped.level == 5 and capped.unknown == capped.solves - 1 >= 5
    assert [s for _, s, _ in capped.log[:-1]] == [3] * (capped.solves - 1)  # SMPC_SDP_MAX_ITER
    assert np.all(np.isfinite(capped.u)) and math.isfinite(capped.mean_cost)


def test_rt_primary_factory_gives_the_c_smpc() -> None:
    """experiments.rt_primary_sdp_c.Chapter6SDPC (smpc rt run --primary sdp-c) builds the C SMPC of the
    chapter 6 study's controller (experiments.chapter6.build_controllers, as the Python primary): over the
    first 5 samples of the manoeuvre its answers are usable (OPTIMAL, exit code < 7) with the exit codes of
    the Python controller and u(0) within 1e-9 (both start cold, so the iterates coincide)."""
    from experiments.chapter6 import Chapter6Config, build_controllers
    from experiments.rt_primary_sdp_c import Chapter6SDPC
    from smpc.controllers import SolverStatus

    cfg = Chapter6Config()
    py = build_controllers(cfg)["smpc"]
    ctrl = Chapter6SDPC(Ts=cfg.Ts, W=cfg.W, theta0=math.radians(cfg.theta0_deg), warm_up=False)()
    sysd = py.system
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    for _ in range(5):
        a, b = py.step(x), ctrl.step(x)
        assert b.status is SolverStatus.OPTIMAL and a.exit_code == b.exit_code < 7
        assert float(np.max(np.abs(a.u - b.u))) <= TOL
        x = sysd.A @ x + sysd.B @ a.u
    assert ctrl.n_inputs == 1 and b.solve_time_s > 0


def test_rt_primary_factory_gives_the_c_output_feedback_smpc() -> None:
    """experiments.rt_primary_sdp_c.Chapter6OutputFeedbackC (smpc rt run --primary ofb-c) builds the C
    output-feedback SMPC designed for the rig's sensor noise (1.7 mrad, 0.5 mm) and the loop's filter uses
    those variances: the design's P_e is that filter's error covariance, and over 5 samples the compiled
    primary gives the Python design's exit codes and u(0) within 1e-9."""
    from experiments.chapter6 import Chapter6Config
    from experiments.rt_primary_sdp_c import RIG_MEASUREMENT_STD, Chapter6OutputFeedbackC, output_feedback_estimator
    from smpc.controllers import SolverStatus

    cfg = Chapter6Config()
    ctrl = Chapter6OutputFeedbackC(Ts=cfg.Ts, W=cfg.W, theta0=math.radians(cfg.theta0_deg), warm_up=False)()
    py = ctrl.base
    assert np.allclose(np.diag(py.V), np.square(RIG_MEASUREMENT_STD), rtol=1e-12)
    loop_filter = output_feedback_estimator(cfg.Ts, cfg.W).kf
    # the loop runs the design's own filter: its error covariance is the P_e the primary is tightened with
    np.testing.assert_allclose(loop_filter.gains.P_post, py.P_e, rtol=1e-12, atol=0)
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    for _ in range(5):
        a, b = py.step(x), ctrl.step(x)
        assert b.status is SolverStatus.OPTIMAL and a.exit_code == b.exit_code < 7
        assert float(np.max(np.abs(a.u - b.u))) <= TOL
        x = py.measured_system.A @ x + py.measured_system.B @ a.u


def test_sources_are_strict_c99(arm_c) -> None:  # noqa: ANN001
    """The solver and the ladder compile as C99 with -pedantic as well as the bundle's C11 flags (the issue
    asks for C99): gcc prints nothing."""
    import subprocess

    from rt.binding import c_compiler

    out = arm_c[2]
    for src in ("smpc_sdp.c", "smpc_sdp_ctrl.c", "sdp_data.c"):
        proc = subprocess.run([c_compiler(), "-std=c99", "-pedantic", "-O2", "-Wall", "-Wextra", "-Werror",
                               "-D_POSIX_C_SOURCE=200809L", "-c", "-o", str(out / (src + ".o")), str(out / src)],
                              capture_output=True, text=True)
        assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr


def test_output_feedback_smpc_in_c_equals_python(tmp_path: Path) -> None:
    """The output-feedback SMPC (issue 25) on the chapter 6 arm measured as on the rig (hub angle 1.7 mrad,
    tip deflection 0.5 mm): its stationary estimation-error covariance P_e is data of the C bundle (b' P_e b
    per state row, in the first stage's variance and the later stages' bounds), so the compiled Algorithm 1
    gives Python's exit code at every one of 120 closed-loop steps and u(0), the bound (6.33) and V within
    1e-9 (the tolerance of the state-feedback comparison above); P_e must tighten: a bundle without it
    (the state-feedback design on the same model) differs."""
    from experiments.chapter6 import Chapter6Config, chapter6_constraints
    from plants.flexible_arm.model import ArmModel
    from plants.flexible_arm.params import get_parameters
    from smpc.output_feedback import OutputFeedbackSMPC
    from smpc.stochastic import SMPCConfig

    cfg = Chapter6Config()
    sysd = ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)
    ctrl = OutputFeedbackSMPC(sysd, [[cfg.W]], np.diag([1.7e-3**2, 0.5e-3**2]), np.diag(cfg.Qdiag), [[cfg.R]],
                              chapter6_constraints(cfg), SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf,
                                                                    solver="structured"))
    assert ctrl.problem.primary.data.state_error_cov is not None
    cc = _bundle(ctrl.problem.primary, tmp_path, ctrl)
    rng = np.random.default_rng(1)
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    worst, codes = 0.0, set()
    for k in range(120):
        a, b = ctrl.step(x), cc.step(x)
        assert a.exit_code == b.exit_code, (k, a.info["log"], b.log)
        codes.add(a.exit_code)
        worst = max(worst, float(np.max(np.abs(a.u - b.u))), abs(a.info["stability_bound"] - b.bound) / max(1.0, b.bound))
        if a.plan is not None:
            worst = max(worst, abs(a.plan.V - b.mean_cost) / max(1.0, abs(a.plan.V)))
        x = sysd.A @ x + sysd.B[:, 0] * a.u[0] + sysd.F[:, 0] * rng.normal(0.0, math.sqrt(cfg.W))
    assert worst <= TOL, worst
    assert len(codes) >= 2, codes  # more than one level of the ladder answered
    rows_of = lambda c: c.rows(0, np.full(len(ctrl.sx), 0.6), np.full(len(ctrl.su), 0.6))[1]  # noqa: E731
    plain = dataclasses.replace(ctrl.problem.primary.data, state_error_cov=None)
    cs = _bundle(P4Problem(plain, solver="structured"), tmp_path / "plain")
    assert np.all(rows_of(cc) <= rows_of(cs)) and np.any(rows_of(cc) < rows_of(cs) - 1e-12)
