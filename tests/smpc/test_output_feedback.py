"""smpc.output_feedback: P4 on the Kalman estimate, chance constraints on the true state.

Checked against a Monte Carlo of the true closed loop (plant, filter, the plan's affine law), against
the state-feedback SMPC in the limit V -> 0, against a joint Lyapunov equation, and on bad inputs.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from plants.ampyc_linear.model import NOTEBOOK, segway_constraints, segway_system, segway_weights
from smpc.errors import ValidationError
from smpc.kalman import KalmanFilter, TimeVaryingKalmanFilter
from smpc.output_feedback import OutputFeedbackSMPC, observer_gain_sweep, stationary_output_feedback_covariance
from smpc.sdp.p4 import Level
from smpc.simulation import simulate
from smpc.stochastic import SMPCConfig, StochasticMPC
from smpc.systems import LTISystem

C_POS = np.array([[1.0, 0.0]])          # position-only measurement
V_POS = np.array([[np.deg2rad(1.0) ** 2]])  # (1 deg)^2
CFG = SMPCConfig(N=10)


@pytest.fixture(scope="module")
def segway() -> tuple:
    Q, R = segway_weights()
    return segway_system(), Q, R, segway_constraints()


@pytest.fixture(scope="module")
def ofb(segway) -> OutputFeedbackSMPC:
    sysd, Q, R, cons = segway
    return OutputFeedbackSMPC(sysd, NOTEBOOK.W, V_POS, Q, R, cons, CFG, C=C_POS)


def _closed_loop_samples(ctrl: OutputFeedbackSMPC, plan, xhat0: np.ndarray, n_samples: int,
                         rng: np.random.Generator) -> np.ndarray:
    """True states x(0..N) of the loop plant + filter + plan's law, x(0) | xhat(0) ~ N(xhat0, P_e) (Gaussian)."""
    ms = ctrl.measured_system
    A, B, C, F, L = ms.A, ms.B, ms.C, ms.F, ctrl.gains.L
    n, N = A.shape[0], plan.K.shape[0]
    x = xhat0 + rng.standard_normal((n_samples, n)) @ np.linalg.cholesky(ctrl.P_e).T
    xh = np.tile(xhat0, (n_samples, 1))
    cw, cv = np.linalg.cholesky(ctrl.process_W), np.linalg.cholesky(ctrl.V)
    out = np.empty((N + 1, n_samples, n))
    out[0] = x
    for i in range(N):
        u = plan.ubar[i] + (xh - plan.xbar[i]) @ plan.K[i].T
        x = x @ A.T + u @ B.T + rng.standard_normal((n_samples, F.shape[1])) @ cw.T @ F.T
        y = x @ C.T + rng.standard_normal((n_samples, C.shape[0])) @ cv.T
        prior = xh @ A.T + u @ B.T
        xh = prior + (y - prior @ C.T) @ L.T
        out[i + 1] = x
    return out


def test_true_state_covariance_matches_monte_carlo(ofb) -> None:
    x0 = NOTEBOOK.x0  # (20 deg, 30 deg/s): the position bound binds along the plan, the gains are optimised
    res = ofb.step(x0)
    plan = res.plan
    assert res.exit_code == 0 and np.any(np.abs(plan.K[1:]) > 1e-6)
    cov = ofb.true_state_covariance(plan)
    n_s = 100_000
    xs = _closed_loop_samples(ofb, plan, x0, n_s, np.random.default_rng(20261224))
    N = plan.K.shape[0]
    # reason: the mean follows (6.6) exactly; 5 standard errors per entry (11 x 2 entries, Gaussian)
    se = np.sqrt(np.einsum("ijj->ij", cov) / n_s)
    assert np.all(np.abs(xs.mean(axis=1) - plan.xbar) <= 5 * se + 1e-12)
    # reason: Gaussian loop, so (n-1) b' Sigma_hat b / b' Sigma b ~ chi2(n-1) for every fixed direction b; the
    # directions are the constraint rows and the eigenvectors of Sigma (together they pin the whole 2 x 2
    # matrix), 4 per step at i = 1..N, two-sided at a total level 1e-3 (Bonferroni over the 4 N tests)
    lo, hi = stats.chi2.ppf([0.5e-3 / (4 * N), 1 - 0.5e-3 / (4 * N)], n_s - 1) / (n_s - 1)
    for i in range(1, N + 1):
        Sh = np.cov(xs[i].T)
        dirs = np.vstack([np.eye(2), np.linalg.eigh(cov[i])[1].T])
        ratio = np.einsum("ij,jk,ik->i", dirs, Sh, dirs) / np.einsum("ij,jk,ik->i", dirs, cov[i], dirs)
        assert np.all((ratio > lo) & (ratio < hi)), (i, ratio, lo, hi)


def test_plan_covariance_covers_the_true_state(ofb) -> None:
    # the SDP's X(i) (the joint relaxation, X(i+1) >= (6.7)) plus P_e must bound the true state's covariance
    # along every constraint row; reason for the slack: the regularisation eta = 1e-6 (scaled) per stage
    plan = ofb.step(NOTEBOOK.x0).plan
    cov = ofb.true_state_covariance(plan)
    Bx = ofb.sx.directions
    used = np.einsum("ij,tjk,ik->ti", Bx, plan.X[1:] + ofb.P_e, Bx)
    true = np.einsum("ij,tjk,ik->ti", Bx, cov[1:], Bx)
    assert np.all(used >= true * (1 - 1e-3))
    # and the P_e part is real: the estimate's covariance alone is below the true one by b' P_e b
    assert np.allclose(used - np.einsum("ij,tjk,ik->ti", Bx, plan.X[1:], Bx), np.einsum("ij,jk,ik->i", Bx, ofb.P_e, Bx))


def test_error_covariance_moves_only_the_right_sides(ofb) -> None:
    # P_e is data: each state row's bound drops by kx * b' P_e b, the i = 1 variance grows by b' P_e b
    px, pu = ofb.sx.probabilities, ofb.su.probabilities
    with_e = ofb.problem.scaled.kappas(px, pu)
    sf_like = StochasticMPC(ofb.system, ofb.W, ofb.Q, ofb.R, ofb.constraints, CFG)
    without = sf_like.problem.scaled.kappas(px, pu)
    var_e = np.einsum("ij,jk,ik->i", ofb.sx.directions, ofb.P_e, ofb.sx.directions)
    np.testing.assert_allclose(without["rx"] - with_e["rx"], with_e["kx"] * var_e, rtol=1e-12)
    var1 = np.einsum("ij,jk,ik->i", ofb.problem.scaled.Bxs, ofb.problem.scaled.X1s, ofb.problem.scaled.Bxs)
    k1 = np.sqrt((1 - px) / px)
    np.testing.assert_allclose(with_e["rx1"], ofb.sx.bounds - np.sqrt(var1 + var_e) * k1, rtol=1e-12)
    for key in ("ku", "ru", "ru0", "kx"):
        np.testing.assert_array_equal(with_e[key], without[key])  # the inputs depend on the estimate only


def test_structured_solver_answers_and_clarabel_agrees(segway, ofb) -> None:
    sol = ofb.problem.solve(Level.P3, NOTEBOOK.x0, ofb.sx.probabilities, ofb.su.probabilities)
    assert sol.feasible and sol.info.get("solver") == "structured" and not sol.info.get("fallback")
    sysd, Q, R, cons = segway
    ref = OutputFeedbackSMPC(sysd, NOTEBOOK.W, V_POS, Q, R, cons, SMPCConfig(N=10, solver="CLARABEL"), C=C_POS)
    got = ref.problem.solve(Level.P3, NOTEBOOK.x0, ofb.sx.probabilities, ofb.su.probabilities)
    assert got.info.get("solver") == "clarabel"
    # reason: the same convex problem by two solvers; Clarabel's interior point stops at ~1e-8 relative
    np.testing.assert_allclose(sol.ubar, got.ubar, atol=1e-5 * NOTEBOOK.input_bound)


def test_v_to_zero_and_filter_at_the_true_state_is_state_feedback(segway) -> None:
    sysd, Q, R, cons = segway
    # all states measured, V -> 0: L -> C^-1, L S L' -> F W F', P_e -> 0. The filter refuses an Rn below 1e-10
    # (absolute), so the limit is taken in the dimensionless ratio V / (C Pbar C') = 2e-17: a sensor of gain
    # 1e5 per unit with V = 1e-9 reads the state with an error variance of 1e-19
    gain, V = 1e5, 1e-9 * np.eye(2)
    of = OutputFeedbackSMPC(sysd, NOTEBOOK.W, V, Q, R, cons, CFG, C=gain * np.eye(2))
    sf = StochasticMPC(sysd, NOTEBOOK.W, Q, R, cons, CFG)
    rng = np.random.default_rng(7)
    x = NOTEBOOK.x0.copy()
    filt = of.make_observer(x0=x)  # started at the true state
    u_prev = np.zeros(1)
    for _ in range(15):
        xhat = filt.estimate(gain * x + np.sqrt(1e-9) * rng.standard_normal(2), u_prev)
        r_of, r_sf = of.step(xhat), sf.step(x)
        assert r_of.exit_code == r_sf.exit_code
        # reason: the data differ by O(V / C Pbar C') = 2e-17 and the estimate by sqrt(1e-19) = 3e-10 (times the gains)
        assert np.max(np.abs(r_of.u - r_sf.u)) <= 1e-8
        np.testing.assert_allclose(r_of.plan.ubar, r_sf.plan.ubar, rtol=0, atol=1e-8)
        u_prev = np.array(r_sf.u)
        x = sysd.A @ x + sysd.B @ u_prev + np.sqrt(NOTEBOOK.noise_variance) * rng.standard_normal(2)


def test_kalman_split_matches_the_joint_lyapunov_equation(ofb) -> None:
    # independent of the orthogonality argument: the joint (x, e) stationary covariance under u = K_LQ xhat
    # with the Kalman gain equals Cov(xhat) (Lyapunov with L S L') + P_e, and Cov(e) = P_e
    import scipy.linalg

    ms, K = ofb.measured_system, ofb.K_lq
    Sx, Se = stationary_output_feedback_covariance(ms, ofb.process_W, ofb.V, K, ofb.gains.L)
    Acl = ms.A + ms.B @ K
    Xh = scipy.linalg.solve_discrete_lyapunov(Acl, ofb.gains.L @ ofb.S @ ofb.gains.L.T)
    np.testing.assert_allclose(Se, ofb.P_e, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(Sx, Xh + ofb.P_e, rtol=1e-9, atol=1e-15)


def test_observer_gain_sweep_is_one_at_kalman_and_its_worst_row_is_smallest_there(ofb) -> None:
    sweep = observer_gain_sweep(ofb, (0.1, 0.3, 1.0, 3.0, 10.0))
    np.testing.assert_allclose(sweep[1.0], 1.0, rtol=1e-12)
    # the measured claim of the module notes: no gain of the sweep lowers the largest row variance
    assert all(np.max(r) >= 1.0 for r in sweep.values())
    # the table of the module notes and the concept page (rows: position upper/lower, velocity upper/lower),
    # to its 3 printed decimals
    quoted = {0.1: (0.919, 1.006), 0.3: (0.941, 1.004), 3.0: (1.110, 0.994), 10.0: (1.314, 0.982)}
    for alpha, (pos, vel) in quoted.items():
        np.testing.assert_allclose(sweep[alpha], [pos, pos, vel, vel], atol=5e-4)


def test_closed_loop_through_simulate_with_the_estimate(ofb) -> None:
    class DiscretePlant:  # the segway itself (Euler model), one step per sample, y = x1 + v
        n_inputs, n_outputs, n_disturbances, output_names = 1, 1, 2, ("position",)

        def __init__(self) -> None:
            self.ms = ofb.measured_system

        def reset(self, x0, rng) -> None:
            self.x, self.rng = np.array(x0, dtype=float), rng

        def advance(self, u, w, h) -> None:
            self.x = self.ms.A @ self.x + self.ms.B @ np.asarray(u) + self.ms.F @ w

        def state(self):
            return self.x.copy()

        def outputs(self):
            return self.ms.C @ self.x

        def measure(self):
            return self.outputs() + np.sqrt(V_POS[0, 0]) * self.rng.standard_normal(1)

        def signals(self):
            return {}

    steps = 40
    w = np.sqrt(NOTEBOOK.noise_variance) * np.random.default_rng(3).standard_normal((steps, 2))
    filt = ofb.make_observer(x0=NOTEBOOK.x0)
    res = simulate(DiscretePlant(), ofb, duration=steps * NOTEBOOK.dt, x0=NOTEBOOK.x0, estimator=filt,
                   feedback="estimate", disturbance=w, fine_steps=1, seed=5)
    assert np.all((res.exit_code >= 0) & (res.exit_code <= 6)) and np.all(np.isfinite(res.u))
    x_true = res.x_fine[res.sample_indices_in_fine()]
    err = x_true - res.x_hat
    # reason: e(k) ~ (0, P_e); 5 standard deviations per component over 40 samples (a filter fault would be far out)
    assert np.all(np.abs(err) <= 5 * np.sqrt(np.diag(ofb.P_e)))
    assert np.all(np.abs(res.u) <= NOTEBOOK.input_bound + 1e-9)
    assert np.abs(x_true[-1, 0]) < np.deg2rad(5)  # regulated from 20 deg


@pytest.mark.parametrize("kwargs, field", [
    (dict(V=np.array([[-1e-4]])), "V"),                         # not PSD
    (dict(V=np.array([[0.0]])), "V"),                           # PSD but singular: the gain needs S > 0
    (dict(C=np.array([[1.0, 0.0, 0.0]])), "C"),                 # wrong shape (3 columns, 2 states)
    (dict(C=np.zeros((0, 2))), "C"),                            # no output
    (dict(W=-np.eye(2)), "W"),                                  # process noise not PSD
])
def test_bad_inputs_are_refused_with_the_field(segway, kwargs, field) -> None:
    sysd, Q, R, cons = segway
    args = dict(W=NOTEBOOK.W, V=V_POS, C=C_POS) | kwargs
    with pytest.raises(ValidationError) as err:
        OutputFeedbackSMPC(sysd, args["W"], args["V"], Q, R, cons, CFG, C=args["C"])
    assert err.value.field == field


def test_unobservable_pair_is_refused_with_field_C(segway) -> None:
    _, Q, R, cons = segway
    Ts = 0.1
    A = np.array([[1.0, Ts], [0.0, 1.0]])  # double integrator, velocity measured: the position (z = 1) is not
    sysd = LTISystem(A, np.array([[0.5 * Ts**2], [Ts]]), F=np.eye(2), Ts=Ts)
    with pytest.raises(ValidationError, match="not detectable") as err:
        OutputFeedbackSMPC(sysd, NOTEBOOK.W, V_POS, Q, R, cons, CFG, C=np.array([[0.0, 1.0]]))
    assert err.value.field == "C"


def test_observer_must_be_the_designs_steady_state_filter(segway, ofb) -> None:
    sysd, Q, R, cons = segway
    ms = ofb.measured_system
    for bad in (KalmanFilter(ms, NOTEBOOK.W, 4 * V_POS, process_noise="disturbance"),
                TimeVaryingKalmanFilter(ms, NOTEBOOK.W, V_POS, process_noise="disturbance"), object()):
        with pytest.raises(ValidationError) as err:
            OutputFeedbackSMPC(sysd, NOTEBOOK.W, V_POS, Q, R, cons, CFG, C=C_POS, observer=bad)
        assert err.value.field == "observer"
    good = KalmanFilter(ms, NOTEBOOK.W, V_POS, process_noise="disturbance")
    same = OutputFeedbackSMPC(sysd, NOTEBOOK.W, V_POS, Q, R, cons, CFG, C=C_POS, observer=good)
    np.testing.assert_array_equal(same.gains.L, ofb.gains.L)


def test_the_filter_that_runs_has_the_designs_innovation_and_error_covariances(ofb) -> None:
    # the filter handed to smpc.simulate (make_observer: current-estimate form, estimate(y, u_prev)) started
    # with the stationary prior error Pbar: its innovations must be white with covariance S and its error
    # x - x(k|k) of covariance P_e, the two numbers the tightening uses. Loop u = K_LQ xhat, 20000 samples.
    ms = ofb.measured_system
    rng = np.random.default_rng(11)
    n_steps = 20_000
    x = rng.standard_normal(2) @ np.linalg.cholesky(ofb.gains.P_prior).T  # x(0) - prior ~ (0, Pbar), prior 0
    filt = ofb.make_observer()
    u = np.zeros(1)
    nu, err = np.empty(n_steps), np.empty((n_steps, 2))
    cw = np.linalg.cholesky(ofb.process_W)
    for k in range(n_steps):
        xh = filt.estimate(ms.C @ x + np.sqrt(ofb.V[0, 0]) * rng.standard_normal(1), u)
        nu[k], err[k] = filt.last_innovation[0], x - xh
        u = ofb.K_lq @ xh
        x = ms.A @ x + ms.B @ u + cw @ rng.standard_normal(2)
    # reason: (n-1) s^2 / sigma^2 ~ chi2(n-1) for the Gaussian innovations, two-sided at 1e-3
    lo, hi = stats.chi2.ppf([5e-4, 1 - 5e-4], n_steps - 1) / (n_steps - 1)
    assert lo < nu.var(ddof=1) / ofb.S[0, 0] < hi
    # reason: white innovations: the lag-1 sample autocorrelation is ~N(0, 1/n); 4 standard deviations
    r1 = np.corrcoef(nu[:-1], nu[1:])[0, 1]
    assert abs(r1) < 4 / np.sqrt(n_steps)
    # reason: the error is an AR process (poles of (I - L C) A, |z| = 0.28, 0.82), so its sample covariance's relative
    # standard error is a few times sqrt(2/n) = 1 %: 6 % per entry of the whitened matrix
    Li = np.linalg.inv(np.linalg.cholesky(ofb.P_e))
    np.testing.assert_allclose(Li @ np.cov(err.T) @ Li.T, np.eye(2), atol=0.06)
