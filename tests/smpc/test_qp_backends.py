"""QP backends: registry, status maps, KKT conditions, and agreement on the arm's Comparison 2 QP."""

from __future__ import annotations

import numpy as np
import pytest

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.mpc import lqr_terminal_weight
from smpc.qp import backends as bk
from smpc.qp.backends import BackendUnavailableError, QPBackend, available_backends, get_backend, known_backends
from smpc.qp.condensed import CondensedQP, MPCProblem, box_constraints, condense

BACKENDS = available_backends()
TS = 0.03
TAU_MAX = 0.214     # Constraint 41, N m
CHI2_MAX = 0.002    # Constraint 42 (Comparison 2)
REF = np.array([np.pi, 0.0, 0.0, 0.0])


# --- fixtures --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def comparison2(arm1) -> CondensedQP:  # type: ignore[no-untyped-def]
    """The QP of Comparison 2: Q = diag(100,1,1,1), R = 1000, N = Nc = 40, S = P, |tau| <= 0.214, |chi2| <= 0.002."""
    sysd = arm1.discrete(TS)
    Q, R = np.diag([100.0, 1, 1, 1]), np.array([[1000.0]])
    P = lqr_terminal_weight(sysd.A, sysd.B, Q, R)
    G, g = box_constraints([-np.inf, -CHI2_MAX, -np.inf, -np.inf], [np.inf, CHI2_MAX, np.inf, np.inf])
    return condense(MPCProblem(sysd.A, sysd.B, Q, R, 40, S=P, u_min=-TAU_MAX, u_max=TAU_MAX, G=G, g=g))


def random_arm_states(rng: np.random.Generator, count: int) -> np.ndarray:
    """States around a 180 deg manoeuvre: alpha in [0, 2 pi], |delta1| <= 0.004 (twice the bound), |alpha'| <= 2 rad/s,
    |delta1'| <= 0.3; about a fifth of them make the QP infeasible (deflection already too large to recover)."""
    return np.column_stack([rng.uniform(0, 2 * np.pi, count), rng.uniform(-0.004, 0.004, count),
                            rng.uniform(-2, 2, count), rng.uniform(-0.3, 0.3, count)])


def solve_state(backend: QPBackend, qp: CondensedQP, x: np.ndarray) -> bk.QPSolution:
    return backend.solve(qp.H, qp.linear_term(x, REF), qp.A_ineq, None, qp.upper(x), lb=qp.lb, ub=qp.ub)


def small_qp() -> dict:
    """min (x1-1)^2 + (x2-2)^2 s.t. x1 + x2 <= 1, x2 <= 0.2: solution (0.8, 0.2), multipliers 0.4 and 3.2."""
    return dict(H=2 * np.eye(2), f=np.array([-2.0, -4.0]), A_ineq=np.array([[1.0, 1.0]]), l=None, u=np.array([1.0]),
                ub=np.array([np.inf, 0.2]))


def kkt_residuals(H, f, A, u, lb, ub, s: bk.QPSolution) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """KKT of min 0.5x'Hx + f'x s.t. A x <= u, lb <= x <= ub, with the module's sign convention."""
    x, y, yb = s.x, s.y_ineq, s.y_bounds
    slack = u - A @ x
    return {
        "stationarity": float(np.max(np.abs(H @ x + f + A.T @ y + yb))),
        "primal": float(max(0.0, -slack.min(initial=np.inf), np.max(x - ub), np.max(lb - x))),
        "dual_sign": float(max(0.0, -y.min(initial=np.inf))),
        "complementarity": float(max(np.max(np.abs(y * slack), initial=0.0),
                                     np.max(np.abs(np.maximum(yb, 0) * (ub - x))[np.isfinite(ub)], initial=0.0),
                                     np.max(np.abs(np.minimum(yb, 0) * (x - lb))[np.isfinite(lb)], initial=0.0))),
    }


# --- registry ----------------------------------------------------------------------------------
def test_registry_lists_the_required_backends() -> None:
    assert set(known_backends()) >= {"piqp", "clarabel", "osqp", "daqp"}, "the four backends of the house plan are registered"
    assert BACKENDS[0] == "piqp", "PIQP is the default and listed first"
    assert {"piqp", "clarabel"} <= set(BACKENDS), "PIQP and Clarabel are project dependencies and must be available"
    try:
        import daqp  # noqa: F401
        has_daqp = True
    except ImportError:
        has_daqp = False
    assert ("daqp" in BACKENDS) == has_daqp, "DAQP is listed exactly when it imports"


def test_unknown_backend_names_the_option() -> None:
    with pytest.raises(ValidationError) as e:
        get_backend("gurobi")
    assert e.value.field == "solver", "an unknown backend is a 'solver' error"
    assert "piqp" in str(e.value) and "clarabel" in str(e.value), "the message lists the known backends"


def test_not_installed_backend_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    class Missing(bk.PIQPBackend):
        name = "missing"
        module = "no_such_qp_package_for_tests"
        install_hint = "pip install no-such-qp"
        _available = None

    monkeypatch.setitem(bk._REGISTRY, "missing", Missing)
    assert "missing" in known_backends() and "missing" not in available_backends(), (
        "a registered backend whose package does not import is known but not available")
    with pytest.raises(BackendUnavailableError) as e:
        get_backend("missing")
    assert e.value.field == "solver" and "pip install no-such-qp" in str(e.value), (
        "the error names the option and how to install it")
    assert isinstance(e.value, ImportError) and isinstance(e.value, ValidationError), (
        "catchable both as an ImportError and as a ValidationError")


@pytest.mark.parametrize("name", BACKENDS)
def test_unknown_setting_is_refused(name: str) -> None:
    b = get_backend(name, no_such_setting=1)
    with pytest.raises(ValidationError) as e:
        b.solve(**small_qp())
    assert e.value.field == "solver_options", "a misspelt solver option must not be silently ignored"


# --- status maps -------------------------------------------------------------------------------
def _raw_statuses(name: str) -> list[str]:
    if name == "piqp":
        import piqp
        return list(piqp.Status.__members__)
    if name == "clarabel":
        import clarabel
        return [k for k in vars(clarabel.SolverStatus) if k[0].isupper()]
    if name == "osqp":
        import osqp
        return list(osqp.SolverStatus.__members__)
    return list(bk.DAQPBackend.STATUS_MAP)


@pytest.mark.parametrize("name", BACKENDS)
def test_status_map_covers_solver_and_only_solved_is_optimal(name: str) -> None:
    cls = bk._REGISTRY[name]
    raw = _raw_statuses(name)
    missing = [r for r in raw if r not in cls.STATUS_MAP]
    assert not missing, f"every status the installed {name} can return must be mapped explicitly: {missing}"
    optimal = [r for r in raw if cls.map_status(r) is SolverStatus.OPTIMAL]
    assert len(optimal) == 1, f"exactly one raw status (fully solved) maps to OPTIMAL, got {optimal}"
    for r in raw:
        low = r.lower()
        if "inaccurate" in low or "almost" in low or "infeasible" in low or "max" in low:
            assert cls.map_status(r) is not SolverStatus.OPTIMAL, f"{r} must never be reported OPTIMAL"
        if "infeasible" in low and "dual" not in low:
            assert cls.map_status(r) is SolverStatus.INFEASIBLE, f"{r} is primal infeasibility"
        if "max_iter" in low or "maxiter" in low or low == "maxiterations":
            assert cls.map_status(r) is SolverStatus.MAX_ITERATIONS, f"{r} is an iteration cap"
        if ("inaccurate" in low or "almostsolved" in low) and "infeasible" not in low:
            assert cls.map_status(r) is SolverStatus.INACCURATE, f"{r} is a reduced-accuracy solution"
    assert cls.map_status("something new") is SolverStatus.ERROR, "an unknown raw status is an ERROR, not a success"


# --- solving ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", BACKENDS)
def test_small_qp_and_kkt(name: str) -> None:
    d = small_qp()
    s = get_backend(name).solve(**d)
    assert s.status is SolverStatus.OPTIMAL and s.backend == name, f"{name} solves a well-posed QP"
    assert np.allclose(s.x, [0.8, 0.2], atol=1e-7), "known minimiser (0.8, 0.2)"
    assert np.allclose(s.y_ineq, [0.4], atol=1e-6) and np.allclose(s.y_bounds, [0.0, 3.2], atol=1e-6), (
        "multipliers follow the common convention H x + f + A'y + y_b = 0, y > 0 at an active upper side")
    assert np.isclose(s.objective, 0.5 * s.x @ d["H"] @ s.x + d["f"] @ s.x), "objective is 0.5 x'Hx + f'x"
    assert s.solve_time_s > 0 and s.iterations >= 0, "time and iterations are reported"


@pytest.mark.parametrize("name", BACKENDS)
def test_lower_sides_and_sign_convention(name: str) -> None:
    # min (x1+1)^2 + (x2+2)^2  s.t. -0.5 <= x1 + x2, x1 >= 0.5: solution (0.5, -1), multipliers -2 (row), -1 (x1)
    s = get_backend(name).solve(2 * np.eye(2), np.array([2.0, 4.0]), np.array([[1.0, 1.0]]), np.array([-0.5]), None,
                                lb=np.array([0.5, -np.inf]))
    assert s.status is SolverStatus.OPTIMAL, "well-posed"
    assert np.allclose(s.x, [0.5, -1.0], atol=1e-7), "x1 at its lower bound, x1 + x2 at its lower side"
    assert np.allclose(s.y_ineq, [-2.0], atol=1e-6) and np.allclose(s.y_bounds, [-1.0, 0.0], atol=1e-6), (
        "an active lower side has a negative multiplier")
    assert np.allclose(2 * s.x + np.array([2.0, 4.0]) + s.y_ineq[0] + s.y_bounds, 0, atol=1e-6), "stationarity"


@pytest.mark.parametrize("name", BACKENDS)
def test_infeasible_is_reported(name: str) -> None:
    # x1 + x2 <= -1 and x1 + x2 >= 1 via one-sided rows, and 0 <= x
    A = np.array([[1.0, 1.0], [-1.0, -1.0]])
    s = get_backend(name).solve(2 * np.eye(2), np.zeros(2), A, None, np.array([1.0, -2.0]), lb=np.zeros(2))
    assert s.status is SolverStatus.INFEASIBLE, f"{name} must report an infeasible QP as INFEASIBLE, got {s.status} ({s.raw_status})"
    assert np.all(np.isnan(s.x)) and np.isnan(s.objective), "no minimiser is returned for an infeasible QP"


def test_crossed_bounds_are_infeasible_without_solving() -> None:
    b = get_backend("piqp")
    s = b.solve(np.eye(1), np.zeros(1), np.ones((1, 1)), np.array([1.0]), np.array([0.0]))
    assert s.status is SolverStatus.INFEASIBLE and b.setup_count == 0, "l > u is infeasible on its face"


@pytest.mark.parametrize("name, setting", [("piqp", {"max_iter": 1}), ("clarabel", {"max_iter": 1}),
                                           ("osqp", {"max_iter": 1, "polishing": False}), ("daqp", {"iter_limit": 1})])
def test_iteration_cap_is_max_iterations(name: str, setting: dict, comparison2: CondensedQP) -> None:
    if name not in BACKENDS:
        pytest.skip(f"{name} not installed")
    x = np.array([0.0, 0.001, 1.0, 0.0])
    s = solve_state(get_backend(name, **setting), comparison2, x)
    assert s.status is SolverStatus.MAX_ITERATIONS, f"one iteration cannot solve Comparison 2; got {s.status} ({s.raw_status})"


@pytest.mark.parametrize("name", BACKENDS)
def test_setup_once_then_update(name: str, comparison2: CondensedQP) -> None:
    b = get_backend(name)
    rng = np.random.default_rng(7)
    for x in random_arm_states(rng, 5):
        solve_state(b, comparison2, x)
    assert b.setup_count == 1, "same H and A_ineq: the solver is set up once and then only vectors are updated"
    b.solve(comparison2.H * 2.0, comparison2.linear_term(REF, REF), comparison2.A_ineq, None, comparison2.upper(REF),
            lb=comparison2.lb, ub=comparison2.ub)
    assert b.setup_count == 2, "a different H forces a new setup"
    b.reset()
    solve_state(b, comparison2, REF)
    assert b.setup_count == 3, "reset drops the solver object"


@pytest.mark.parametrize("name", BACKENDS)
def test_update_path_matches_fresh_setup(name: str, comparison2: CondensedQP) -> None:
    rng = np.random.default_rng(11)
    reused = get_backend(name)
    for x in random_arm_states(rng, 6):
        a = solve_state(reused, comparison2, x)
        b = solve_state(get_backend(name), comparison2, x)
        assert a.status is b.status, "updating vectors must give the same outcome as a fresh setup"
        if a.status is SolverStatus.OPTIMAL:
            assert np.max(np.abs(a.x - b.x)) < 1e-6, "updating vectors must give the same solution as a fresh setup"


@pytest.mark.parametrize("name", BACKENDS)
def test_kkt_on_comparison2(name: str, comparison2: CondensedQP) -> None:
    qp = comparison2
    rng = np.random.default_rng(3)
    checked = 0
    for x in random_arm_states(rng, 30):
        s = solve_state(get_backend(name), qp, x)
        if s.status is not SolverStatus.OPTIMAL:
            continue
        f = qp.linear_term(x, REF)
        r = kkt_residuals(qp.H, f, qp.A_ineq, qp.upper(x), qp.lb, qp.ub, s)
        scale = np.abs(f).max()
        assert r["stationarity"] <= 1e-6 * scale, f"{name}: H z + f + A'y + y_b = 0 (relative to |f| = {scale:.3g}): {r}"
        assert r["primal"] <= 1e-8, f"{name}: constraints and input bounds hold: {r}"
        assert r["dual_sign"] <= 1e-6 * scale, f"{name}: multipliers of upper-only rows are >= 0: {r}"
        assert r["complementarity"] <= 1e-6 * scale * 1e-3, f"{name}: only active constraints carry multipliers: {r}"
        checked += 1
    assert checked >= 20, "most of these states give a feasible QP"


def test_piqp_vs_other_solvers_on_200_states(comparison2: CondensedQP) -> None:
    """Comparison 2 QP at 200 seeded random states: PIQP and Clarabel (and OSQP/DAQP when present) agree to 1e-6 N m."""
    qp = comparison2
    rng = np.random.default_rng(20261213)
    states = random_arm_states(rng, 200)
    solvers = {name: get_backend(name) for name in BACKENDS}
    infeasible = 0
    worst = {name: 0.0 for name in BACKENDS}
    for x in states:
        sols = {name: solve_state(b, qp, x) for name, b in solvers.items()}
        statuses = {name: s.status for name, s in sols.items()}
        assert len(set(statuses.values())) == 1, f"all solvers must agree on feasibility at x = {x}: {statuses}"
        if sols["piqp"].status is SolverStatus.INFEASIBLE:
            infeasible += 1
            continue
        assert sols["piqp"].status is SolverStatus.OPTIMAL, f"feasible states are solved to optimality: {statuses}"
        for name, s in sols.items():
            worst[name] = max(worst[name], float(np.max(np.abs(s.x - sols["piqp"].x))))
    assert 10 <= infeasible <= 100, f"the sample must exercise both outcomes (infeasible: {infeasible} of 200)"
    for name, w in worst.items():
        assert w <= 1e-6, f"{name} and PIQP moves must agree to 1e-6 N m on every feasible state (worst {w:.2e})"


def test_piqp_vs_cvxpy_uncondensed(arm1, comparison2: CondensedQP) -> None:  # type: ignore[no-untyped-def]
    """An independent, non-condensed formulation in cvxpy (states as variables) gives the same first moves.

    cvxpy hands the sparse problem to PIQP's sparse interface when available (else Clarabel). The
    cost is divided by 1e4 and the deflection rows written in units of the bound: unscaled, Clarabel
    through cvxpy returns ``optimal_inaccurate`` or fails on several of these states.
    """
    cp = pytest.importorskip("cvxpy")
    solver = "PIQP" if "PIQP" in cp.installed_solvers() else "CLARABEL"
    opts = (dict(eps_abs=1e-12, eps_rel=1e-12) if solver == "PIQP"
            else dict(tol_gap_abs=1e-10, tol_gap_rel=1e-12, tol_feas=1e-10, tol_ktratio=1e-8))
    sysd = arm1.discrete(TS)
    A, B = sysd.A, sysd.B
    p = comparison2.problem
    N = 40
    X = cp.Variable((N + 1, 4))
    U = cp.Variable((N, 1))
    x0p = cp.Parameter(4)
    cons = [X[0] == x0p, cp.abs(U) <= TAU_MAX, cp.abs(X[1:, 1]) / CHI2_MAX <= 1.0]
    cons += [X[i + 1] == A @ X[i] + B @ U[i] for i in range(N)]
    cost = sum(cp.quad_form(X[i] - REF, p.Q) for i in range(1, N)) + cp.quad_form(X[N] - REF, p.S)
    cost += 1000.0 * cp.sum_squares(U)
    prob = cp.Problem(cp.Minimize(cost / 1e4), cons)
    rng = np.random.default_rng(5)
    compared = 0
    for x0 in random_arm_states(rng, 8) * np.array([1.0, 0.25, 1.0, 0.25]):  # mostly feasible states
        s = solve_state(get_backend("piqp"), comparison2, x0)
        x0p.value = x0
        prob.solve(solver=solver, **opts)
        if prob.status.startswith("infeasible"):
            assert s.status is SolverStatus.INFEASIBLE, "cvxpy and PIQP agree on infeasibility"
            continue
        assert prob.status == "optimal", f"cvxpy ({solver}) solves the feasible problem ({prob.status})"
        assert s.status is SolverStatus.OPTIMAL, "PIQP solves it too"
        assert np.max(np.abs(U.value.ravel() - s.x)) <= 1e-6, "uncondensed cvxpy and condensed PIQP moves agree to 1e-6 N m"
        c = comparison2.constant_term(x0, REF)
        assert np.isclose(prob.value * 1e4, s.objective + c, rtol=1e-8), "J (5.4) = QP objective (5.12) + constant term (5.11)"
        compared += 1
    assert compared >= 4, "enough feasible states compared"


class _FakePanic(BaseException):
    """As pyo3's PanicException (Clarabel's QP interface is Rust): a BaseException."""


@pytest.mark.parametrize("fault", ["panic", "nan"])
def test_a_failing_backend_is_an_error_status_never_an_exception(monkeypatch: pytest.MonkeyPatch, fault: str) -> None:
    """A panic inside the solver, or a 'solved' answer with NaN entries, gives status ERROR and a NaN
    solution; the backend is usable again afterwards (the same QP solved for real: z = -f / h)."""
    from smpc.qp.backends import RawResult, get_backend

    b = get_backend("clarabel")
    H, f = np.diag([2.0, 4.0]), np.array([-2.0, 4.0])
    real = b._solve

    def broken(d, ws):  # noqa: ANN001, ANN202
        if fault == "panic":
            raise _FakePanic("thread panicked: index out of bounds")
        good = real(d, ws)
        return RawResult(np.full(2, np.nan), None, None, good.raw_status, good.iterations)

    monkeypatch.setattr(b, "_solve", broken)
    sol = b.solve(H, f)
    assert sol.status is SolverStatus.ERROR and np.all(np.isnan(sol.x))
    assert ("_FakePanic" in sol.raw_status) if fault == "panic" else ("non-finite" in sol.raw_status)
    monkeypatch.undo()
    again = b.solve(H, f)
    assert again.status is SolverStatus.OPTIMAL
    np.testing.assert_allclose(again.x, [1.0, -1.0], atol=1e-7)
