"""smpc.kalman: steady-state and time-varying filters of (5.13), checked algebraically and by Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from smpc.errors import ValidationError
from smpc.kalman import KalmanFilter, TimeVaryingKalmanFilter, steady_state_kalman
from smpc.systems import LTISystem

TS = 0.03
QN_ARM = 100.0 * np.eye(4)  # Table 5.1: Kalman Qdiag [100, 100, 100, 100]
RN_ARM = np.eye(2)          # Rdiag [1, 1]


def _chi2_interval(dof: int, level: float = 0.999) -> tuple[float, float]:
    a = (1.0 - level) / 2.0
    return float(stats.chi2.ppf(a, dof)), float(stats.chi2.ppf(1.0 - a, dof))


def test_steady_state_covariance_solves_the_filter_dare(arm1) -> None:
    """Pbar solves Pbar = A Pbar A' - A Pbar C'(C Pbar C' + R)^-1 C Pbar A' + Q to 1e-9 relative; P_post, L consistent."""
    d = arm1.discrete(TS)
    g = steady_state_kalman(d.A, d.C, QN_ARM, RN_ARM)
    A, C, Pb = d.A, d.C, g.P_prior
    S = C @ Pb @ C.T + RN_ARM
    resid = A @ Pb @ A.T - A @ Pb @ C.T @ np.linalg.solve(S, C @ Pb @ A.T) + QN_ARM - Pb
    assert np.max(np.abs(resid)) <= 1e-9 * np.max(np.abs(Pb))
    # gain and posterior as in (5.13): L = Pbar C' S^-1, P = Pbar - L C Pbar, and Pbar = A P A' + Q (prediction)
    assert np.allclose(g.L, Pb @ C.T @ np.linalg.inv(S), rtol=1e-10, atol=1e-12)
    assert np.allclose(g.P_post, Pb - g.L @ C @ Pb, rtol=1e-10, atol=1e-12)
    assert np.allclose(A @ g.P_post @ A.T + QN_ARM, Pb, rtol=1e-9, atol=1e-9)
    # error dynamics stable (the double integrator of the rigid mode is detectable through theta_hub)
    assert np.max(np.abs(g.error_poles)) < 1.0
    # filtering can only reduce the uncertainty: P_post <= P_prior
    assert np.linalg.eigvalsh(Pb - g.P_post).min() > -1e-9


def test_steady_state_is_the_limit_of_the_time_varying_filter(arm1) -> None:
    """Starting from P0 = I, the Riccati recursion of (5.13) converges to Pbar, P_post and L (to 1e-9 relative)."""
    d = arm1.discrete(TS)
    ss = KalmanFilter(d, QN_ARM, RN_ARM)
    tv = TimeVaryingKalmanFilter(d, QN_ARM, RN_ARM, P0=np.eye(4))
    u = np.zeros(1)
    y = np.zeros(2)
    tv.update(y)
    for _ in range(3000):
        tv.update(y, u)
    assert np.max(np.abs(tv.P - ss.gains.P_post)) <= 1e-9 * np.max(np.abs(ss.gains.P_post))
    assert np.max(np.abs(tv.gain - ss.L)) <= 1e-9 * np.max(np.abs(ss.L))
    tv.predict(u)
    assert np.max(np.abs(tv.P - ss.gains.P_prior)) <= 1e-9 * np.max(np.abs(ss.gains.P_prior))


def test_time_varying_with_steady_p0_equals_steady_filter(arm1, rng: np.random.Generator) -> None:
    """Default P0 = Pbar: the time-varying filter then reproduces the steady-state estimates step by step."""
    d = arm1.discrete(TS)
    ss = KalmanFilter(d, QN_ARM, RN_ARM)
    tv = TimeVaryingKalmanFilter(d, QN_ARM, RN_ARM)
    u_prev = None
    for _ in range(50):
        y = rng.normal(size=2)
        a, b = ss.update(y, u_prev), tv.update(y, u_prev)
        assert np.allclose(a, b, rtol=1e-9, atol=1e-9)
        u_prev = rng.normal(size=1)


def test_update_order_matches_513(arm1) -> None:
    """update(y(k+1), u(k)) = A x(k|k) + B u(k) + L [y(k+1) - C (A x(k|k) + B u(k))], as printed in (5.13)."""
    d = arm1.discrete(TS)
    kf = KalmanFilter(d, QN_ARM, RN_ARM, x0=[0.1, 0.0, 0.0, 0.0])
    y0 = np.array([0.12, -0.001])
    x00 = kf.update(y0, np.array([99.0]))   # first call after reset: u_prev unused (x0 is the prior of y0)
    assert np.allclose(x00, np.array([0.1, 0, 0, 0]) + kf.L @ (y0 - d.C @ [0.1, 0, 0, 0]))
    u0, y1 = np.array([0.05]), np.array([0.13, -0.002])
    pred = d.A @ x00 + d.B @ u0
    x11 = kf.update(y1, u0)
    assert np.allclose(x11, pred + kf.L @ (y1 - d.C @ pred), rtol=1e-13, atol=1e-15)
    assert kf.is_posterior
    with pytest.raises(ValidationError, match=r"^u_prev: "):
        kf.update(y1)  # a posterior needs the input applied since to predict
    with pytest.raises(ValidationError, match=r"^y: "):
        kf.correct(y1)  # two corrections with no prediction in between
    kf.reset()
    assert not kf.is_posterior and np.allclose(kf.x_hat, [0.1, 0, 0, 0])


def _run_filter(sys_d: LTISystem, Qn: np.ndarray, Rn: np.ndarray, filt, runs: int, steps: int,
                rng: np.random.Generator, x0_cov: np.ndarray) -> np.ndarray:
    """Independent runs of plant + filter; returns x(K) - x(K|K) at the last sample K of each run.

    The plant is simulated with exactly the model of (5.13): x+ = A x + B u + v_x, y = C x + v_y,
    v_x ~ N(0, Qn), v_y ~ N(0, Rn), x(0) ~ N(x0, x0_cov), the filter reset to the prior x0.
    """
    n, m, p = sys_d.n_states, sys_d.n_inputs, sys_d.n_outputs
    Lq = np.linalg.cholesky(Qn)
    Lr = np.linalg.cholesky(Rn)
    L0 = np.linalg.cholesky(x0_cov)
    x0 = np.full(n, 0.1)
    errs = np.empty((runs, n))
    for i in range(runs):
        filt.reset(x0)
        x = x0 + L0 @ rng.normal(size=n)
        u_prev = None
        xh = x0
        for k in range(steps):
            y = sys_d.C @ x + Lr @ rng.normal(size=p)
            xh = filt.update(y, u_prev)
            if k == steps - 1:
                break
            u = np.full(m, 0.01 * np.sin(0.3 * k))
            x = sys_d.A @ x + sys_d.B @ u + Lq @ rng.normal(size=n)
            u_prev = u
        errs[i] = x - xh
    return errs


def _chi2_statistic(errs: np.ndarray, P: np.ndarray) -> float:
    """sum_i e_i' P^-1 e_i ~ chi2(runs * n) when the e_i are independent N(0, P)."""
    W = np.linalg.solve(np.linalg.cholesky(P), errs.T)
    return float(np.sum(W * W))


def test_monte_carlo_scalar_error_variance_matches_P(rng: np.random.Generator) -> None:
    """Scalar x+ = 0.95 x + u + v_x, y = x + v_y: empirical var(x - x(k|k)) matches P_post within a 99.9 % chi2 interval."""
    sys_d = LTISystem([[0.95]], [[1.0]], [[1.0]], None, None, 0.1)
    Qn, Rn = np.array([[0.5]]), np.array([[2.0]])
    kf = KalmanFilter(sys_d, Qn, Rn)
    runs = 3000
    errs = _run_filter(sys_d, Qn, Rn, kf, runs, 5, rng, kf.gains.P_prior)  # start stationary: x(0) ~ N(x0, Pbar)
    stat = _chi2_statistic(errs, kf.gains.P_post)
    lo, hi = _chi2_interval(runs)
    assert lo < stat < hi, (stat, lo, hi)
    # and the mean error is zero (unbiased filter): |mean| within 4 standard errors
    assert abs(errs.mean()) < 4 * np.sqrt(kf.gains.P_post[0, 0] / runs)


def test_monte_carlo_arm_error_covariance_matches_P(arm1, rng: np.random.Generator) -> None:
    """Arm, Ts = 0.03, Qn = 100 I4, Rn = I2 (Table 5.1): e' P^-1 e summed over runs is chi2(4 runs)."""
    d = arm1.discrete(TS)
    kf = KalmanFilter(d, QN_ARM, RN_ARM)
    runs = 800
    errs = _run_filter(d, QN_ARM, RN_ARM, kf, runs, 8, rng, kf.gains.P_prior)
    stat = _chi2_statistic(errs, kf.gains.P_post)
    lo, hi = _chi2_interval(runs * 4)
    assert lo < stat < hi, (stat, lo, hi)


def test_monte_carlo_time_varying_transient(arm1, rng: np.random.Generator) -> None:
    """From x(0) ~ N(x0, P0) the time-varying filter's P(k|k) is the exact error covariance at every k, here k = 3."""
    d = arm1.discrete(TS)
    P0 = np.diag([1.0, 1e-4, 1.0, 1e-2])
    tv = TimeVaryingKalmanFilter(d, QN_ARM, RN_ARM, P0=P0)
    runs = 800
    errs = _run_filter(d, QN_ARM, RN_ARM, tv, runs, 4, rng, P0)
    stat = _chi2_statistic(errs, tv.P)  # tv.P is P(3|3), the same for every run
    lo, hi = _chi2_interval(runs * 4)
    assert lo < stat < hi, (stat, lo, hi)


def test_disturbance_form_uses_F_W_F(arm1) -> None:
    """process_noise='disturbance': Qn is the covariance of w and the state covariance is F Qn F'."""
    d = arm1.discrete(TS)
    W = np.array([[4e-4]])
    kf = KalmanFilter(d, W, RN_ARM * 1e-4, process_noise="disturbance")
    assert np.allclose(kf.Qn, d.F @ W @ d.F.T)
    ref = steady_state_kalman(d.A, d.C, d.F @ W @ d.F.T, RN_ARM * 1e-4)
    assert np.allclose(kf.L, ref.L)


def test_validation_names_the_field(arm1) -> None:
    """Rejected arguments are named first in the message."""
    d = arm1.discrete(TS)
    with pytest.raises(ValidationError, match=r"^Rn: expected a positive definite"):
        KalmanFilter(d, QN_ARM, np.zeros((2, 2)))
    with pytest.raises(ValidationError, match=r"^Qn: expected 4 rows"):
        KalmanFilter(d, np.eye(3), RN_ARM)
    with pytest.raises(ValidationError, match=r"^system: the Kalman filter needs a discrete"):
        KalmanFilter(arm1.continuous, QN_ARM, RN_ARM)
    # only the tip deflection measured: the rigid mode (alpha) is unobservable, (A, C) not detectable
    with pytest.raises(ValidationError, match=r"^C: \(A, C\) is not detectable"):
        KalmanFilter(d.with_outputs(d.C[1:2, :]), QN_ARM, RN_ARM[:1, :1])
    with pytest.raises(ValidationError, match=r"^y: expected 2 values"):
        KalmanFilter(d, QN_ARM, RN_ARM).update(np.zeros(3))
    with pytest.raises(ValidationError, match=r"^process_noise: "):
        KalmanFilter(d, QN_ARM, RN_ARM, process_noise="other")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match=r"^P0: expected a positive semidefinite"):
        TimeVaryingKalmanFilter(d, QN_ARM, RN_ARM, P0=-np.eye(4))
