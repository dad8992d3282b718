"""smpc.lqr: DARE/CARE gains (u = K x convention), terminal cost (6.16), the LQR controller."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from smpc.controllers import Controller, SolverStatus
from smpc.errors import ValidationError
from smpc.lqr import LQRController, dlqr, is_stabilizable, lqr_continuous, terminal_cost

Q_ARM = np.diag([100.0, 1.0, 1.0, 1.0])  # Table 5.1
R_ARM = np.array([[1000.0]])


def _scalar_dare(a: float, b: float, q: float, r: float) -> float:
    """Positive root of b^2 P^2 + (r - a^2 r - q b^2) P - q r = 0.

    Derivation: the scalar DARE P = q + a^2 P - a^2 b^2 P^2 / (r + b^2 P), multiplied
    by (r + b^2 P), gives r P + b^2 P^2 = q r + q b^2 P + a^2 r P. The product of
    the roots is -q r / b^2 < 0, so exactly one root is positive. Computed in the
    cancellation-free form 2c / (-beta - sqrt(.)) when beta > 0.
    """
    alpha, beta, c = b * b, r - a * a * r - q * b * b, -q * r
    disc = math.sqrt(beta * beta - 4 * alpha * c)
    return (-beta + disc) / (2 * alpha) if beta <= 0 else (2 * c) / (-beta - disc)


@pytest.mark.parametrize("a, b, q, r", [(1.2, 0.5, 2.0, 3.0), (0.5, 1.0, 1.0, 1.0), (1.0, 0.03, 100.0, 1000.0),
                                        (-2.0, 1.5, 0.1, 10.0), (0.9, 2.0, 5.0, 1e-3)])
def test_dlqr_scalar_closed_form(a: float, b: float, q: float, r: float) -> None:
    """Scalar case against the closed form: P from the quadratic, K = -a b P / (r + b^2 P), to 1e-12."""
    res = dlqr([[a]], [[b]], [[q]], [[r]])
    P = _scalar_dare(a, b, q, r)
    K = -a * b * P / (r + b * b * P)
    # relative agreement to 1e-12: the closed form is exact, scipy's Schur method is backward stable
    assert abs(res.P[0, 0] - P) <= 1e-12 * max(1.0, abs(P))
    assert abs(res.K[0, 0] - K) <= 1e-12 * max(1.0, abs(K))
    # closed-loop pole a + b K inside the unit circle: the DARE solution is the stabilising one
    assert abs(res.closed_loop_poles[0] - (a + b * K)) < 1e-12
    assert abs(a + b * K) < 1.0


def test_dlqr_matches_python_control_on_the_arm(arm1) -> None:
    """Arm at Ts = 0.03 s, Q = diag(100,1,1,1), R = 1000: same K (opposite sign convention) and P as control.dlqr."""
    control = pytest.importorskip("control")
    d = arm1.discrete(0.03)
    res = dlqr(d.A, d.B, Q_ARM, R_ARM)
    Kc, Sc, Ec = control.dlqr(d.A, d.B, Q_ARM, R_ARM)
    Kc, Sc = np.asarray(Kc), np.asarray(Sc)
    # python-control returns the u = -K x gain; ours is for u = K x
    assert np.max(np.abs(res.K + Kc)) <= 1e-8 * np.max(np.abs(Kc))
    assert np.max(np.abs(res.P - Sc)) <= 1e-8 * np.max(np.abs(Sc))
    # same closed-loop poles as python-control reports
    assert np.allclose(np.sort_complex(res.closed_loop_poles), np.sort_complex(np.asarray(Ec)), rtol=1e-8, atol=1e-10)


def test_dlqr_dare_residual_and_stability(arm1) -> None:
    """P satisfies (5.3) with a tiny relative residual, and A + B K is Schur stable (closed loop stable)."""
    d = arm1.discrete(0.03)
    res = dlqr(d.A, d.B, Q_ARM, R_ARM)
    A, B, P, K = d.A, d.B, res.P, res.K
    resid = A.T @ P @ A - P + Q_ARM - A.T @ P @ B @ np.linalg.solve(R_ARM + B.T @ P @ B, B.T @ P @ A)
    assert np.max(np.abs(resid)) <= 1e-9 * np.max(np.abs(P))
    # K is minus the thesis's (5.3) gain (R + B'PB)^-1 B'PA
    assert np.allclose(K, -np.linalg.solve(R_ARM + B.T @ P @ B, B.T @ P @ A), rtol=1e-12, atol=0)
    assert np.max(np.abs(np.linalg.eigvals(A + B @ K))) < 1.0
    # P symmetric positive definite (Q > 0 on the observable rigid mode makes the cost strictly positive)
    assert np.allclose(P, P.T, rtol=0, atol=1e-12 * np.max(np.abs(P)))
    assert np.linalg.eigvalsh(P).min() > 0


def test_dlqr_cross_term_matches_completed_square(rng: np.random.Generator) -> None:
    """With N, the problem equals one without cross term on (A - B R^-1 N', Q - N R^-1 N'): same P, K shifted by -R^-1 N'."""
    n, m = 3, 2
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    R = np.diag([1.0, 2.0])
    N = 0.1 * rng.normal(size=(n, m))
    Q = np.eye(n) + N @ np.linalg.solve(R, N.T)
    res = dlqr(A, B, Q, R, N)
    Rinv_Nt = np.linalg.solve(R, N.T)
    ref = dlqr(A - B @ Rinv_Nt, B, Q - N @ Rinv_Nt, R)
    assert np.allclose(res.P, ref.P, rtol=1e-9, atol=1e-9)
    assert np.allclose(res.K, ref.K - Rinv_Nt, rtol=1e-9, atol=1e-9)


def _random_stabilizable(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    r = np.random.default_rng(seed)
    n, m = int(r.integers(1, 6)), int(r.integers(1, 3))
    A = r.normal(size=(n, n)) * 0.8
    B = r.normal(size=(n, m))
    G = r.normal(size=(n, n))
    Q = G @ G.T + 1e-3 * np.eye(n)
    H = r.normal(size=(m, m))
    R = H @ H.T + 0.1 * np.eye(m)
    return A, B, Q, R


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(min_value=0, max_value=2**31 - 1))
def test_terminal_cost_equals_dare_solution_for_the_lqr_gain(seed: int) -> None:
    """Property: (6.16) with K = K_LQ gives back the DARE P (P = Q + K'RK + Ac'P Ac is the DARE at the optimum)."""
    A, B, Q, R = _random_stabilizable(seed)
    res = dlqr(A, B, Q, R)
    S = terminal_cost(A, B, res.K, Q, R)
    assert np.max(np.abs(S - res.P)) <= 1e-7 * max(1.0, np.max(np.abs(res.P)))
    # the closed loop of the LQR gain is stable
    assert np.max(np.abs(res.closed_loop_poles)) < 1.0


def test_terminal_cost_is_the_closed_loop_cost(arm1) -> None:
    """x0' P x0 equals the summed stage cost of u = K x from x0 (meaning of (6.16)), for a non-optimal K too."""
    d = arm1.discrete(0.03)
    K = dlqr(d.A, d.B, Q_ARM, 10 * R_ARM).K  # stabilising, but not optimal for (Q_ARM, R_ARM)
    P = terminal_cost(d.A, d.B, K, Q_ARM, R_ARM)
    x = np.array([0.3, 0.001, -0.2, 0.01])
    x0 = x.copy()
    J = 0.0
    for _ in range(20000):
        u = K @ x
        J += x @ Q_ARM @ x + u @ R_ARM @ u
        x = d.A @ x + d.B @ u
    assert abs(J - x0 @ P @ x0) <= 1e-8 * J
    with pytest.raises(ValidationError, match=r"^K: A \+ B K is not Schur stable"):
        terminal_cost(d.A, d.B, np.zeros((1, 4)), Q_ARM, R_ARM)  # open loop has the rigid double integrator


def test_lqr_continuous_care_and_sign(arm1) -> None:
    """CARE residual small, K = -R^-1 B'P (u = K x), A + B K Hurwitz; matches control.lqr when available."""
    c = arm1.continuous
    Q = np.diag([50.0, 1.0, 1.0, 1.0])
    res = lqr_continuous(c.A, c.B, Q, R_ARM)
    A, B, P = c.A, c.B, res.P
    resid = A.T @ P + P @ A + Q - P @ B @ np.linalg.solve(R_ARM, B.T @ P)
    assert np.max(np.abs(resid)) <= 1e-9 * max(1.0, np.max(np.abs(P)))
    assert np.allclose(res.K, -np.linalg.solve(R_ARM, B.T @ P))
    assert np.max(res.closed_loop_poles.real) < 0
    control = pytest.importorskip("control")
    Kc, _, _ = control.lqr(A, B, Q, R_ARM)
    assert np.allclose(res.K, -np.asarray(Kc), rtol=1e-8, atol=1e-12)


def test_validation_names_the_field() -> None:
    """Every rejected argument is named at the start of the message."""
    A, B = np.eye(2), np.ones((2, 1))
    with pytest.raises(ValidationError, match=r"^B: expected 2 rows"):
        dlqr(A, np.ones((3, 1)), np.eye(2), [[1.0]])
    with pytest.raises(ValidationError, match=r"^Q: expected a positive semidefinite"):
        dlqr(A, B, -np.eye(2), [[1.0]])
    with pytest.raises(ValidationError, match=r"^R: expected a positive definite"):
        dlqr(A, B, np.eye(2), [[0.0]])
    with pytest.raises(ValidationError, match=r"^Q: expected 2 rows"):
        dlqr(A, B, np.eye(3), [[1.0]])
    with pytest.raises(ValidationError, match=r"^N: expected a positive semidefinite"):
        dlqr(A, B, np.eye(2), [[1.0]], N=[[5.0], [0.0]])  # Q - N R^-1 N' indefinite
    # an unstable mode (2.0) that B cannot reach: no stabilising gain exists
    with pytest.raises(ValidationError, match=r"^B: \(A, B\) is not stabilisable"):
        dlqr(np.diag([2.0, 0.5]), [[0.0], [1.0]], np.eye(2), [[1.0]])
    with pytest.raises(ValidationError, match=r"^B: \(A, B\) is not stabilisable"):
        lqr_continuous(np.diag([1.0, -1.0]), [[0.0], [1.0]], np.eye(2), [[1.0]])
    # an unobservable (Q = 0) mode on the unit circle: the DARE has no stabilising solution
    with pytest.raises(ValidationError, match=r"^Q: "):
        dlqr([[1.0]], [[1.0]], [[0.0]], [[1.0]])
    # a stable uncontrollable mode is fine (stabilisable, not controllable)
    assert is_stabilizable(np.diag([0.5, 1.5]), [[0.0], [1.0]])
    assert not is_stabilizable(np.diag([1.5, 0.5]), [[0.0], [1.0]])


def test_lqr_controller_law_saturation_and_protocol(arm1) -> None:
    """u = K (x - ref); clipping flagged in info; implements the Controller protocol; regulates the arm to the target."""
    d = arm1.discrete(0.03)
    ctl = LQRController(d, Q_ARM, R_ARM, u_min=-0.214, u_max=0.214)
    assert isinstance(ctl, Controller)
    assert ctl.Ts == 0.03 and ctl.n_inputs == 1
    x = np.array([0.01, 0.0, 0.0, 0.0])
    ref = np.array([0.02, 0.0, 0.0, 0.0])
    r = ctl.step(x, ref)
    assert r.status is SolverStatus.NOT_APPLICABLE and r.status.usable
    assert np.allclose(r.u, ctl.K @ (x - ref))  # small error: not clipped
    assert r.info["saturated"] is False
    big = ctl.step(np.zeros(4), np.array([math.pi, 0, 0, 0]))
    assert big.info["saturated"] is True and big.u[0] == pytest.approx(0.214)  # K (0 - pi e1) > 0.214: clipped
    assert abs(big.info["u_unsaturated"][0]) > 0.214
    # closed loop (linear, saturated) reaches a 180 deg target: the LQR stabilises the rigid mode
    xk = np.zeros(4)
    target = np.array([math.pi, 0, 0, 0])
    for _ in range(1000):
        xk = d.A @ xk + d.B @ ctl.step(xk, target).u
    assert abs(xk[0] - math.pi) < 1e-3 and np.max(np.abs(xk[1:])) < 1e-3
    with pytest.raises(ValidationError, match=r"^system: LQRController needs a discrete"):
        LQRController(arm1.continuous, Q_ARM, R_ARM)
    with pytest.raises(ValidationError, match=r"^x: expected 4 values"):
        ctl.step(np.zeros(3))
    with pytest.raises(ValidationError, match=r"^u_min: must be <= u_max"):
        LQRController(d, Q_ARM, R_ARM, u_min=1.0, u_max=0.0)


def test_unconstrained_finite_horizon_with_S_equal_P_is_lqr(arm1) -> None:
    """(5.5) with S = P: the Riccati recursion stays at P, so K(0) is the LQR gain (Comparison 1)."""
    d = arm1.discrete(0.03)
    res = dlqr(d.A, d.B, Q_ARM, R_ARM)
    A, B, P = d.A, d.B, np.array(res.P)
    for _ in range(40):
        P = Q_ARM + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(R_ARM + B.T @ P @ B, B.T @ P @ A)
    K0 = -np.linalg.solve(R_ARM + B.T @ P @ B, B.T @ P @ A)
    assert np.allclose(K0, res.K, rtol=1e-9, atol=1e-12)
    assert scipy.linalg.norm(P - res.P) <= 1e-9 * scipy.linalg.norm(res.P)
