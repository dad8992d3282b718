"""smpc.classic: PD (5.2), SISO lead loop (4.7.2), LQ + observer + integral (4.7.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal

from smpc.classic import LQObserverIntegral, PDController, SISOController, design_lq_observer_integral
from smpc.controllers import Controller, SolverStatus
from smpc.errors import ValidationError

Q_473 = np.diag([50.0, 1.0, 1.0, 1.0, 0.05])  # thesis 4.7.3
R_473 = 1000.0
POLES_473 = [-5.0, -5.0, -10.0, -10.0]
NUM_472, DEN_472 = [5.0, 5.0], list(np.polymul([1.0, 5.0], [1.0, 300.0]))  # R(s) = 5(s+1)/((s+5)(s+300))
DEG = 180.0 / math.pi


# ------------------------------------------------------------------ PD
def test_pd_law_backward_difference_on_known_inputs() -> None:
    """u = Kp (r - y) - Kd (y_k - y_{k-1}) / Ts (gains per rad); derivative 0 at the first sample."""
    pd = PDController(2.0, 0.5, 0.1, gains_per="rad")
    assert isinstance(pd, Controller) and pd.n_inputs == 1 and pd.Ts == 0.1
    r1 = pd.step(np.array([0.1, 0.0]), 1.0)
    assert r1.status is SolverStatus.NOT_APPLICABLE
    assert r1.u == pytest.approx([2.0 * 0.9])                          # no previous sample: P term only
    assert pd.step(np.array([0.3, 0.0]), 1.0).u == pytest.approx([2.0 * 0.7 - 0.5 * 0.2 / 0.1])
    # derivative on the measurement: a reference step causes no derivative kick
    assert pd.step(np.array([0.3, 0.0]), 2.0).u == pytest.approx([2.0 * 1.7])
    pd.reset()  # forgets y_{k-1}: derivative 0 again
    assert pd.step(np.array([0.5, 0.0]), 1.0).u == pytest.approx([2.0 * 0.5])


def test_pd_derivative_on_error_and_degrees() -> None:
    """derivative_on='error': u = Kp e + Kd de/dt (kicks on a reference step); 'deg' multiplies the rad error by 180/pi."""
    pd = PDController(2.0, 0.5, 0.1, derivative_on="error", gains_per="rad")
    pd.step(np.array([0.0]), 0.0)
    assert pd.step(np.array([0.0]), 1.0).u == pytest.approx([2.0 + 0.5 * 1.0 / 0.1])
    slow = PDController(0.0006, 0.001, 0.001)  # thesis slow PD, gains per degree (default)
    # a 180 deg step from rest asks Kp * 180 = 0.108 N m (Fig. 5.3 peaks near 0.1 N m; per radian it would be 0.0019)
    assert slow.step(np.array([0.0, 0.0]), math.pi).u == pytest.approx([0.108])
    # hub moving at 1 rad/s = 57.3 deg/s: derivative term -Kd * 57.3 deg/s
    slow.reset()
    slow.step(np.array([0.0]), 0.0)
    assert slow.step(np.array([0.001]), 0.0).u == pytest.approx([-0.0006 * 0.001 * DEG - 0.001 * DEG])


def test_pd_filtered_derivative() -> None:
    """Filtered derivative s/(tau s + 1) by backward Euler: known first values, and it tends to the slope of a ramp."""
    Ts, tau = 0.1, 0.2
    pd = PDController(0.0, 1.0, Ts, derivative="filtered", tau=tau, gains_per="rad")
    assert pd.step(np.array([0.0]), 0.0).u == pytest.approx([0.0])
    u = pd.step(np.array([0.2]), 0.0).u  # d = (tau * 0 + 0.2) / (tau + Ts)
    assert u == pytest.approx([-0.2 / 0.3])
    for k in range(2, 200):              # ramp of slope 2: the filter's steady state is the slope
        u = pd.step(np.array([0.2 * k]), 0.0).u
    assert u == pytest.approx([-2.0], rel=1e-9)
    with pytest.raises(ValidationError, match=r"^tau: the filtered derivative needs"):
        PDController(1.0, 1.0, 0.1, derivative="filtered")
    with pytest.raises(ValidationError, match=r"^gains_per: "):
        PDController(1.0, 1.0, 0.1, gains_per="grad")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match=r"^Ts: must be > 0"):
        PDController(1.0, 1.0, 0.0)
    with pytest.raises(ValidationError, match=r"^x: expected at least 2"):
        PDController(1.0, 1.0, 0.1, output_index=1).step(np.array([0.0]))


def test_slow_pd_rest_to_rest_on_the_arm(arm1) -> None:
    """Thesis slow PD, 180 deg step on the linear 1-mode arm (no friction): near 180 deg at 5 s, torque peak 0.108 N m,
    tip deflection a few cm (Figs 5.1-5.3 scale: deflection within -30..10 mm)."""
    Ts = 0.001
    d = arm1.discrete(Ts)
    pd = PDController(0.0006, 0.001, Ts)
    x = np.zeros(4)
    U, W = [], []
    for _ in range(5000):
        y = d.C @ x
        u = pd.step(y, math.pi).u
        x = d.A @ x + d.B @ u
        U.append(u[0])
        W.append(y[1])
    assert max(U) == pytest.approx(0.108, rel=1e-9)
    assert abs(math.degrees((d.C @ x)[0]) - 180.0) < 5.0
    assert -0.030 < min(W) < -0.010 and max(W) < 0.010


def test_sampled_pd_stability_limits_stated_in_the_docstring(arm1) -> None:
    """Slow PD with a backward difference: stable at Ts = 15 ms, unstable at 30 ms; fast PD: stable at 0.5 ms, not at 1 ms."""
    def final_error(kp: float, kd: float, Ts: float, steps: int) -> float:
        d = arm1.discrete(Ts)
        pd = PDController(kp, kd, Ts)
        x = np.array([0.01, 0.0, 0.0, 0.0])
        for _ in range(steps):
            x = d.A @ x + d.B @ pd.step(d.C @ x, 0.0).u
        return float(np.max(np.abs(x)))
    assert final_error(0.0006, 0.001, 0.015, 3000) < 0.01     # 45 s: decaying
    assert final_error(0.0006, 0.001, 0.03, 1500) > 1.0       # 45 s: growing (spectral radius 1.25)
    assert final_error(0.05, 0.03, 0.0005, 4000) < 0.01       # 2 s
    assert final_error(0.05, 0.03, 0.001, 1000) > 1.0         # 1 s: growing (spectral radius 1.07)


# ------------------------------------------------------------------ SISO (4.7.2)
def test_siso_dc_gain_and_low_frequency_response() -> None:
    """Tustin keeps the DC gain exactly (5 * 1 / (5 * 300)) and matches R(jw) within 1 % well below 2/Ts."""
    Ts = 0.005
    c = SISOController(NUM_472, DEN_472, Ts)
    assert isinstance(c, Controller)
    assert c.dc_gain() == pytest.approx(5.0 * 1.0 / (5.0 * 300.0), rel=1e-12)
    w = np.array([1e-3, 0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0])
    Hd = c.frequency_response(w)
    Hc = c.continuous_frequency_response(w)
    assert np.max(np.abs(Hd - Hc) / np.abs(Hc)) < 0.01
    # independent evaluation of the same discretisation (scipy's transfer-function form of Tustin)
    numd, dend, _ = scipy.signal.cont2discrete((NUM_472, DEN_472), Ts, method="bilinear")
    _, Href = scipy.signal.freqz(np.ravel(numd), dend, worN=w * Ts)
    assert np.allclose(Hd, Href, rtol=1e-9)


def test_siso_difference_equation_keeps_state_and_units() -> None:
    """Constant error: u converges to DC gain x error in degrees; reset zeroes the state; ZOH variant has the same DC gain."""
    Ts = 0.005
    c = SISOController(NUM_472, DEN_472, Ts)
    e_rad = 0.01
    first = c.step(np.array([0.0, 0.0]), e_rad).u[0]
    Dd = c.matrices[3][0, 0]
    assert first == pytest.approx(Dd * e_rad * DEG)  # state zero after construction: u(0) = Dd e(0)
    for _ in range(4000):                              # 20 s >> 1/5 s time constant of the slowest pole
        u = c.step(np.array([0.0, 0.0]), e_rad).u[0]
    assert u == pytest.approx(e_rad * DEG / 300.0, rel=1e-9)
    c.reset()
    assert c.step(np.array([0.0, 0.0]), e_rad).u[0] == pytest.approx(first)
    z = SISOController(NUM_472, DEN_472, Ts, method="zoh", gains_per="rad")
    assert z.dc_gain() == pytest.approx(1.0 / 300.0, rel=1e-9)
    with pytest.raises(ValidationError, match=r"^num: R\(s\) must be proper"):
        SISOController([1.0, 2.0, 3.0], [1.0, 1.0], Ts)
    with pytest.raises(ValidationError, match=r"^method: "):
        SISOController(NUM_472, DEN_472, Ts, method="euler")
    with pytest.raises(ValidationError, match=r"^ref: expected a scalar"):
        c.step(np.array([0.0, 0.0]), np.array([1.0, 2.0]))


# ------------------------------------------------------------------ LQ + observer + integral (4.7.3)
@pytest.fixture(scope="module")
def design(arm1):
    return design_lq_observer_integral(arm1.continuous, Q_473, R_473, POLES_473)


def _sorted(z: np.ndarray) -> np.ndarray:
    return np.sort_complex(np.round(np.asarray(z, dtype=complex), 9))


def test_observer_eigenvalues_are_the_requested_ones(design, arm1) -> None:
    """eig(A + L C) = (-5, -5, -10, -10) to 1e-6: two outputs make the double poles placeable."""
    c = arm1.continuous
    eig = np.linalg.eigvals(c.A + design.L @ c.C)
    assert np.allclose(_sorted(eig), _sorted(np.array(POLES_473)), atol=1e-6)
    assert design.L.shape == (4, 2)


def test_lq_gain_and_separation_principle(design, arm1) -> None:
    """K from the CARE of the augmented model; closed loop = eig(A_aug + B_aug K) together with the observer poles."""
    aug = arm1.with_integral()
    P = design.lq.P
    A, B = aug.system.A, aug.system.B
    assert np.allclose(design.lq.K, -(B.T @ P) / R_473)  # u = K chi; the thesis's K = R^-1 B'P has the other sign
    assert np.allclose(np.hstack([design.K_x, design.K_v]), design.lq.K)
    cl = np.linalg.eigvals(design.closed_loop_matrix())
    union = np.concatenate([np.linalg.eigvals(A + B @ design.lq.K), np.array(POLES_473, dtype=complex)])
    assert np.allclose(_sorted(cl), _sorted(union), atol=1e-6)
    assert np.max(cl.real) < 0
    # the integral pole is very slow with Q[v, v] = 0.05, R = 1000 (explains the thesis's residual error after 5 s)
    assert np.min(np.abs(design.controller_poles)) < 0.05


def _closed_loop_discrete(ctl: LQObserverIntegral, d, r: float, torque_offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Discrete closed loop z = [x; xi] of the plant (exact ZOH) and the discretised controller: z+ = M z + g."""
    Ad, Bd, Cd, Dd = ctl.matrices
    n, nc, p = d.n_states, Ad.shape[0], d.n_outputs
    M = np.zeros((n + nc, n + nc))
    M[:n, :n] = d.A + d.B @ Dd[:, :p] @ d.C
    M[:n, n:] = d.B @ Cd
    M[n:, :n] = Bd[:, :p] @ d.C
    M[n:, n:] = Ad
    g = np.concatenate([d.B[:, 0] * (Dd[0, p] * r + torque_offset), Bd[:, p] * r])
    return M, g


def test_step_response_120_deg_zero_steady_state_error(arm1) -> None:
    """120 deg step on the linear 1-mode arm at Ts = 0.005 s: reaches the reference; the integral removes the error."""
    Ts = 0.005
    d = arm1.discrete(Ts)
    ctl = LQObserverIntegral(arm1.continuous, Q_473, R_473, POLES_473, Ts)
    assert isinstance(ctl, Controller) and ctl.Ts == Ts
    r = math.radians(120.0)
    x = np.zeros(4)
    th = []
    for _ in range(int(20.0 / Ts)):
        y = d.C @ x
        u = ctl.step(y, r).u
        x = d.A @ x + d.B @ u
        th.append(y[0])
    th_deg = np.degrees(th)
    # the hub gets there within about 2 s (state reference + feed-forward), no runaway
    assert abs(th_deg[int(2.0 / Ts)] - 120.0) < 8.0
    assert np.max(th_deg) < 135.0
    # the observer tracks the true state (not exactly: the emulated observer integrates the controller's
    # continuous u while the plant gets it held, an O(Ts) error while the hub still creeps; 1e-4 rad = 0.006 deg)
    assert np.max(np.abs(ctl.x_hat - x)) < 1e-4
    # 20 s in, the slow integral pole (~ -0.03 rad/s) still leaves a small offset ...
    assert abs(th_deg[-1] - 120.0) < 2.0
    # ... and the same loop (same matrices, checked against the simulation) converges to exactly 120 deg
    M, g = _closed_loop_discrete(ctl, d, r, 0.0)
    z = np.zeros(M.shape[0])
    for _ in range(3):
        z = M @ z + g
    ctl.reset()
    x = np.zeros(4)
    for _ in range(3):
        x = d.A @ x + d.B @ ctl.step(d.C @ x, r).u
    assert np.allclose(z[:4], x, rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(np.linalg.eigvals(M))) < 1.0       # discrete closed loop stable
    z_ss = np.linalg.solve(np.eye(M.shape[0]) - M, g)        # its unique equilibrium
    assert abs((d.C @ z_ss[:4])[0] - r) < 1e-9              # zero steady-state error
    z250 = np.linalg.matrix_power(M, int(250 / Ts)) @ (np.zeros_like(z_ss) - z_ss) + z_ss
    assert abs(math.degrees((d.C @ z250[:4])[0]) - 120.0) < 0.01  # after 250 s the residual is below 0.01 deg


def test_integral_of_measurement_rejects_a_torque_offset(arm1) -> None:
    """A constant 0.01 N m torque offset: zero steady-state error when the measured angle is integrated; the
    thesis's printed variant (integral of the estimate C1 x_hat) keeps an offset."""
    Ts = 0.005
    d = arm1.discrete(Ts)
    r = math.radians(120.0)
    errs = {}
    for integral_of in ("measurement", "estimate"):
        ctl = LQObserverIntegral(arm1.continuous, Q_473, R_473, POLES_473, Ts, integral_of=integral_of)
        M, g = _closed_loop_discrete(ctl, d, r, 0.01)
        assert np.max(np.abs(np.linalg.eigvals(M))) < 1.0
        z_ss = np.linalg.solve(np.eye(M.shape[0]) - M, g)
        errs[integral_of] = math.degrees((d.C @ z_ss[:4])[0] - r)
    assert abs(errs["measurement"]) < 1e-7
    assert abs(errs["estimate"]) > 1.0


def test_lq_observer_variants_and_validation(arm1) -> None:
    """Tustin emulation is stable too; 'integral' reference enters only through v; bad inputs name their field."""
    Ts = 0.005
    d = arm1.discrete(Ts)
    c = arm1.continuous
    t = LQObserverIntegral(c, Q_473, R_473, POLES_473, Ts, method="tustin")
    M, _ = _closed_loop_discrete(t, d, 0.0, 0.0)
    assert np.max(np.abs(np.linalg.eigvals(M))) < 1.0
    lit = design_lq_observer_integral(c, Q_473, R_473, POLES_473, reference="integral")
    assert np.all(lit.N_r == 0) and np.all(lit.controller.D == 0)
    with pytest.raises(ValidationError, match=r"^observer_poles: expected 4 poles"):
        design_lq_observer_integral(c, Q_473, R_473, [-5.0, -10.0])
    with pytest.raises(ValidationError, match=r"^observer_poles: a pole repeated 3 times"):
        design_lq_observer_integral(c, Q_473, R_473, [-5.0, -5.0, -5.0, -10.0])  # rank C = 2
    with pytest.raises(ValidationError, match=r"^observer_poles: must lie in the open left"):
        design_lq_observer_integral(c, Q_473, R_473, [-5.0, -5.0, -10.0, 1.0])
    with pytest.raises(ValidationError, match=r"^system: the 4.7.3 design is continuous"):
        design_lq_observer_integral(d, Q_473, R_473, POLES_473)
    with pytest.raises(ValidationError, match=r"^Q: expected 5 rows"):
        design_lq_observer_integral(c, np.eye(4), R_473, POLES_473)
    with pytest.raises(ValidationError, match=r"^x: expected the 2 measured outputs"):
        t.step(np.zeros(3), 0.0)
