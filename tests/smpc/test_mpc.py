"""LinearMPC: Comparison 1 (MPC with S = P equals LQR), Comparison 2 (constraints), failures, validation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from smpc.controllers import Controller, SolverStatus
from smpc.errors import ValidationError
from smpc.mpc import LinearMPC, MPCPlan
from smpc.qp.backends import QPBackend, RawResult, available_backends, get_backend
from smpc.qp.condensed import box_constraints

TS = 0.03
Q1 = np.diag([100.0, 1.0, 1.0, 1.0])
R1 = np.array([[1000.0]])
N = 40
TAU_MAX = 0.214
CHI2_MAX = 0.002
REF = np.array([np.pi, 0.0, 0.0, 0.0])   # 180 deg rest-to-rest: from x0 = 0 to alpha = pi
STEPS = 300                              # 9 s: the manoeuvre has settled well before


@pytest.fixture(scope="module")
def sysd(arm1):  # type: ignore[no-untyped-def]
    """The thesis's control model (one flexural mode) sampled at Ts = 0.03 s."""
    return arm1.discrete(TS)


def chi2_rows() -> tuple[np.ndarray, np.ndarray]:
    return box_constraints([-np.inf, -CHI2_MAX, -np.inf, -np.inf], [np.inf, CHI2_MAX, np.inf, np.inf])


def comparison2(sysd, **kw):  # type: ignore[no-untyped-def]
    return LinearMPC(sysd, Q1, R1, N, S="lqr", u_min=-TAU_MAX, u_max=TAU_MAX, state_constraints=chi2_rows(), **kw)


def closed_loop(ctrl, sysd, x0, steps=STEPS, ref=REF):  # type: ignore[no-untyped-def]
    """Nominal closed loop x+ = A x + B u; returns states (steps+1, n), inputs (steps, m), step results."""
    x = np.array(x0, dtype=float)
    xs, us, res = [x], [], []
    for _ in range(steps):
        r = ctrl.step(x, ref)
        res.append(r)
        us.append(r.u)
        x = sysd.A @ x + sysd.B @ r.u
        xs.append(x)
    return np.array(xs), np.array(us), res


def lqr_closed_loop(sysd, Q, R, x0, steps=STEPS, ref=REF):  # type: ignore[no-untyped-def]
    """The LQR of (5.3) computed here independently: u = -(R + B'PB)^-1 B'PA (x - x_ref)."""
    A, B = sysd.A, sysd.B
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    x = np.array(x0, dtype=float)
    xs, us = [x], []
    for _ in range(steps):
        u = -K @ (x - ref)
        us.append(u)
        x = A @ x + B @ u
        xs.append(x)
    return np.array(xs), np.array(us)


# --- Comparison 1 ---------------------------------------------------------------------------
@pytest.mark.parametrize("solver", available_backends())
def test_comparison1_unconstrained_mpc_equals_lqr(sysd, solver: str) -> None:  # type: ignore[no-untyped-def]
    mpc = LinearMPC(sysd, Q1, R1, N, S="lqr", solver=solver)
    X, U, res = closed_loop(mpc, sysd, np.zeros(4))
    Xl, Ul = lqr_closed_loop(sysd, Q1, R1, np.zeros(4))
    assert all(r.status is SolverStatus.OPTIMAL for r in res), "every unconstrained QP is solved"
    scale_x = np.abs(Xl).max(axis=0)
    assert np.all(np.abs(X - Xl).max(axis=0) <= 1e-8 * np.maximum(scale_x, 1.0)), (
        f"{solver}: with S = P the MPC closed loop must coincide with the LQR one (Comparison 1), "
        f"max state error {np.abs(X - Xl).max(axis=0)}")
    assert np.abs(U - Ul).max() <= 1e-8 * max(1.0, np.abs(Ul).max()), "and so must the torques"
    assert abs(Xl[-1, 0] - np.pi) < 1e-3, "the 180 deg manoeuvre has settled at alpha = pi (the test is not vacuous)"
    assert mpc.backend.setup_count == 1, "the QP is set up once for the whole run; steps only update vectors"


def test_explicit_P_equals_lqr_option(sysd) -> None:  # type: ignore[no-untyped-def]
    a = LinearMPC(sysd, Q1, R1, N, S="lqr")
    P = scipy.linalg.solve_discrete_are(sysd.A, sysd.B, Q1, R1)
    assert np.allclose(a.P, P, rtol=1e-12), "S='lqr' is the DARE solution of (5.3)"
    b = LinearMPC(sysd, np.diag(Q1), 1000.0, N, S=P)
    x = np.array([0.3, 0.001, -0.2, 0.01])
    assert np.allclose(a.step(x, REF).u, b.step(x, REF).u, atol=1e-12), (
        "S='lqr' and S=P given explicitly (weights as diagonal/scalar) define the same controller")


def test_short_horizon_without_terminal_weight_differs_from_lqr(sysd) -> None:  # type: ignore[no-untyped-def]
    mpc = LinearMPC(sysd, Q1, R1, 5)        # S = Q
    Xl, _ = lqr_closed_loop(sysd, Q1, R1, np.zeros(4), steps=30)
    X, _, _ = closed_loop(mpc, sysd, np.zeros(4), steps=30)
    assert np.abs(X - Xl).max() > 1e-3, "S = Q with N = 5 is not the LQR: the equality above depends on S = P"


# --- Comparison 2 ---------------------------------------------------------------------------
def test_comparison2_constraints_hold_and_bind(sysd) -> None:  # type: ignore[no-untyped-def]
    mpc = comparison2(sysd)
    X, U, res = closed_loop(mpc, sysd, np.zeros(4))
    assert all(r.status is SolverStatus.OPTIMAL for r in res), "the nominal manoeuvre stays feasible at every sample"
    assert np.abs(U).max() <= TAU_MAX + 1e-9, "Constraint 41 |tau| <= 0.214 holds at every sample"
    assert np.abs(X[:, 1]).max() <= CHI2_MAX + 1e-9, "Constraint 42 |chi2| <= 0.002 holds at the sampling instants"
    assert np.abs(U).max() > TAU_MAX - 1e-6 and np.abs(X[:, 1]).max() > CHI2_MAX - 1e-6, (
        "both constraints are active at some point (otherwise this test would not exercise them)")
    Xl, Ul = lqr_closed_loop(sysd, Q1, R1, np.zeros(4))
    assert np.abs(Ul).max() > TAU_MAX or np.abs(Xl[:, 1]).max() > CHI2_MAX, (
        "the unconstrained LQR violates them, so the constrained MPC is doing something")
    assert abs(X[-1, 0] - np.pi) < 1e-3 and np.abs(X[-1, 1:]).max() < 1e-3, "the arm reaches the target at rest"
    assert mpc.backend.setup_count == 1, "solver set up once; each step updates f and the bounds only"


def test_plan_is_the_receding_horizon_prediction(sysd) -> None:  # type: ignore[no-untyped-def]
    mpc = comparison2(sysd)
    x = np.array([0.5, 0.0005, 0.8, 0.02])
    r = mpc.step(x, REF)
    assert isinstance(r.plan, MPCPlan) and r.plan.U.shape == (N, 1) and r.plan.X.shape == (N + 1, 4), "plan shapes"
    assert np.array_equal(r.u, r.plan.U[0]), "receding horizon: the first planned move is applied"
    assert np.allclose(r.plan.X[0], x) and np.allclose(r.plan.X[1], sysd.A @ x + sysd.B @ r.u), "X starts at x(k)"
    for i in range(N):
        assert np.allclose(r.plan.X[i + 1], sysd.A @ r.plan.X[i] + sysd.B @ r.plan.U[i], atol=1e-12), (
            "plan X follows the model under plan U")
    assert np.abs(r.plan.X[1:, 1]).max() <= CHI2_MAX + 1e-9, "the plan respects the deflection bound over the horizon"
    assert r.info["iterations"] > 0 and r.info["backend"] == "piqp" and r.solve_time_s > 0, "diagnostics recorded"


@pytest.mark.parametrize("tail", ["hold", "zero"])
def test_control_horizon_tail(sysd, tail: str) -> None:  # type: ignore[no-untyped-def]
    mpc = LinearMPC(sysd, Q1, R1, N, Nc=10, S="lqr", u_min=-TAU_MAX, u_max=TAU_MAX, input_tail=tail)  # type: ignore[arg-type]
    r = mpc.step(np.zeros(4), REF)
    assert r.status is SolverStatus.OPTIMAL, "feasible"
    expected = r.plan.U[9] if tail == "hold" else np.zeros(1)
    assert np.all(r.plan.U[10:] == expected), f"after Nc = 10 the inputs are {'held at the last move' if tail == 'hold' else 'zero'}"
    assert mpc.qp.n_variables == 10, "only Nc moves are decision variables"


def test_output_constraints_equal_state_constraints(sysd) -> None:  # type: ignore[no-untyped-def]
    """|w_tip| <= |phi_c1(L)| 0.002 on the output y = C x is the same set as |chi2| <= 0.002."""
    c = abs(sysd.C[1, 1])
    a = comparison2(sysd)
    b = LinearMPC(sysd, Q1, R1, N, S="lqr", u_min=-TAU_MAX, u_max=TAU_MAX,
                  output_constraints=(np.array([[0.0, 1.0], [0.0, -1.0]]), np.array([c * CHI2_MAX, c * CHI2_MAX])))
    x = np.array([1.0, 0.001, 1.0, 0.05])
    ra, rb = a.step(x, REF), b.step(x, REF)
    assert ra.status is rb.status is SolverStatus.OPTIMAL, "both feasible"
    assert np.abs(ra.plan.U - rb.plan.U).max() < 1e-8, "output rows G_y C define the same constraint as the state rows"


# --- failures ---------------------------------------------------------------------------------
# delta1 beyond the bound and moving away: chi2 cannot be brought back within 0.002 at the next sample
X_INFEASIBLE = np.array([0.0, 0.0035, 0.0, 0.3])


def test_infeasible_is_reported_not_returned_as_control(sysd) -> None:  # type: ignore[no-untyped-def]
    r = comparison2(sysd).step(X_INFEASIBLE, REF)
    assert r.status is SolverStatus.INFEASIBLE, "an infeasible QP is reported as INFEASIBLE"
    assert np.all(np.isnan(r.u)) and r.plan is None, "default fallback: u is NaN and there is no plan"
    assert r.info["fallback"] == "nan" and not r.status.usable, "the fallback used is recorded"


def test_fallbacks(sysd) -> None:  # type: ignore[no-untyped-def]
    r = comparison2(sysd, fallback="zero").step(X_INFEASIBLE, REF)
    assert r.status is SolverStatus.INFEASIBLE and np.array_equal(r.u, [0.0]), "fallback='zero' returns 0 with the status kept"
    mpc = comparison2(sysd, fallback="shift")
    assert np.all(np.isnan(mpc.step(X_INFEASIBLE, REF).u)), "'shift' without a previous plan gives NaN"
    good = mpc.step(np.zeros(4), REF)
    r1, r2 = mpc.step(X_INFEASIBLE, REF), mpc.step(X_INFEASIBLE, REF)
    assert r1.status is SolverStatus.INFEASIBLE and np.array_equal(r1.u, good.plan.U[1]), (
        "'shift' applies the previous plan's next move")
    assert np.array_equal(r2.u, good.plan.U[2]), "and keeps walking along it while the QP stays infeasible"
    calls = []

    def brake(x, ref):  # type: ignore[no-untyped-def]
        calls.append(x)
        return [-0.1]

    r = comparison2(sysd, fallback=brake).step(X_INFEASIBLE, REF)
    assert np.array_equal(r.u, [-0.1]) and len(calls) == 1 and r.info["fallback"] == "brake", "a callable fallback is used"


def test_max_iterations_uses_fallback(sysd) -> None:  # type: ignore[no-untyped-def]
    mpc = comparison2(sysd, solver_options={"max_iter": 1})
    r = mpc.step(np.array([0.0, 0.001, 1.0, 0.0]), REF)
    assert r.status is SolverStatus.MAX_ITERATIONS and np.all(np.isnan(r.u)), (
        "an iteration cap is not a solution: reported as such, u is the fallback")


class _InaccurateStub(QPBackend):
    """A backend that returns the unconstrained minimiser flagged as inaccurate."""

    name = "stub"
    STATUS_MAP = {"meh": SolverStatus.INACCURATE}

    def _setup(self, d):  # type: ignore[no-untyped-def]
        self._solver = d

    def _update(self, d):  # type: ignore[no-untyped-def]
        pass

    def _solve(self, d, warm_start):  # type: ignore[no-untyped-def]
        return RawResult(np.linalg.solve(d.H, -d.f), None, None, "meh", 1)


def test_inaccurate_solution_is_returned_with_its_status(sysd) -> None:  # type: ignore[no-untyped-def]
    mpc = LinearMPC(sysd, Q1, R1, N, S="lqr", solver=_InaccurateStub())
    r = mpc.step(np.zeros(4), REF)
    assert r.status is SolverStatus.INACCURATE and np.isfinite(r.u).all() and r.plan is not None, (
        "an inaccurate solution is returned as u, flagged INACCURATE (never OPTIMAL)")


# --- protocol, reset, validation ------------------------------------------------------------------
def test_controller_protocol_and_reset(sysd) -> None:  # type: ignore[no-untyped-def]
    mpc = comparison2(sysd, solver="osqp") if "osqp" in available_backends() else comparison2(sysd)
    assert isinstance(mpc, Controller) and mpc.Ts == TS and mpc.n_inputs == 1, "LinearMPC implements Controller"
    xs = [np.zeros(4), np.array([0.2, 0.001, 0.5, 0.0]), np.array([1.0, -0.001, 1.0, 0.02])]
    first = [mpc.step(x, REF).u for x in xs]
    mpc.reset()
    again = [mpc.step(x, REF).u for x in xs]
    assert mpc.backend.setup_count == 2, "reset rebuilds the solver workspace (dropping any warm start)"
    assert all(np.allclose(a, b, atol=1e-7) for a, b in zip(first, again)), "after reset the controller repeats itself"


def test_ref_none_regulates_to_origin(sysd) -> None:  # type: ignore[no-untyped-def]
    mpc = LinearMPC(sysd, Q1, R1, N, S="lqr")
    x = np.array([0.3, 0.0, 0.0, 0.0])
    assert np.allclose(mpc.step(x).u, mpc.step(x, np.zeros(4)).u), "ref=None means the origin"
    assert np.allclose(mpc.step(x + REF, REF).u, mpc.step(x).u, atol=1e-9), (
        "any hub angle is an equilibrium with u = 0: regulating x - x_ref is translation invariant in alpha")


@pytest.mark.parametrize("kw, field", [
    (dict(Nc=41), "Nc"),
    (dict(N=0), "N"),
    (dict(S="riccati"), "S"),
    (dict(S=np.ones((3, 3))), "S"),
    (dict(Q=np.eye(3)), "Q"),
    (dict(R=0.0), "R"),
    (dict(u_min=0.3, u_max=0.2), "u_min"),
    (dict(state_constraints=(np.ones((2, 4)), np.ones(3))), "state_constraints"),
    (dict(state_constraints=np.ones((2, 4))), "state_constraints"),
    (dict(solver="cplex"), "solver"),
    (dict(solver_options={"no_such_option": 1}), "solver_options"),
    (dict(fallback="last"), "fallback"),
    (dict(input_tail="keep", Nc=5), "input_tail"),
    (dict(input_tail="zero", Nc=5, u_min=0.1, u_max=0.2), "tail"),
])
def test_validation_names_the_field(sysd, kw: dict, field: str) -> None:  # type: ignore[no-untyped-def]
    args = dict(Q=Q1, R=R1, N=N)
    args.update(kw)
    with pytest.raises(ValidationError) as e:
        LinearMPC(sysd, **args)  # type: ignore[arg-type]
    assert e.value.field == field, f"the error must name {field!r}, got {e.value.field!r}: {e.value}"


def test_step_arguments_are_validated(sysd, arm1) -> None:  # type: ignore[no-untyped-def]
    mpc = LinearMPC(sysd, Q1, R1, N)
    for bad, field in ((np.zeros(3), "x"), (np.array([0, np.nan, 0, 0]), "x")):
        with pytest.raises(ValidationError) as e:
            mpc.step(bad)
        assert e.value.field == field, "a wrong state vector is refused naming 'x'"
    with pytest.raises(ValidationError) as e:
        mpc.step(np.zeros(4), np.zeros(2))
    assert e.value.field == "ref", "ref is a target state of length n"
    with pytest.raises(ValidationError) as e:
        LinearMPC(arm1.continuous, Q1, R1, N)
    assert e.value.field == "system", "a continuous model is refused"
    with_d = sysd.with_outputs(sysd.C, np.ones((2, 1)))
    with pytest.raises(ValidationError) as e:
        LinearMPC(with_d, Q1, R1, N, output_constraints=(np.array([[1.0, 0.0]]), np.array([1.0])))
    assert e.value.field == "output_constraints", "output rows that see a feedthrough D are refused"


def test_backend_object_can_be_passed(sysd) -> None:  # type: ignore[no-untyped-def]
    b = get_backend("clarabel")
    mpc = comparison2(sysd, solver=b)
    assert mpc.backend is b and mpc.step(np.zeros(4), REF).info["backend"] == "clarabel", "a configured backend is used as given"


def test_solver_settings_is_a_deprecated_name_of_solver_options(sysd) -> None:  # type: ignore[no-untyped-def]
    # one name for a solver's own settings across the package (issue 27); the old one still works, warned
    with pytest.warns(DeprecationWarning, match="solver_options"):
        old = comparison2(sysd, solver_settings={"max_iter": 1})
    new = comparison2(sysd, solver_options={"max_iter": 1})
    x = np.array([0.3, 0.0, 0.0, 0.0])
    assert old.step(x).status is new.step(x).status  # the same setting reached the solver either way
    with pytest.raises(ValidationError) as e, pytest.warns(DeprecationWarning):
        comparison2(sysd, solver_settings={"max_iter": 1}, solver_options={"max_iter": 2})
    assert e.value.field == "solver_options"
