"""VirtualRig: integrator accuracy, stick/slip friction, and one test per unmodelled effect.

Each effect test checks the change its physics predicts, against the rig without it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plants.flexible_arm.effects import (
    EFFECT_TYPES, Backlash, CableSpring, Friction, PayloadMismatch, SecondMode, SensorNonlinearity, SensorOffset,
    SensorScale, StiffnessSoftening, TimeDelay, TorqueGain, TorsionalMode, make_effect,
)
from plants.flexible_arm.modes import BeamBoundary, compute_modes
from plants.flexible_arm.rig import VirtualRig
from smpc.errors import ValidationError

RNG = np.random.default_rng(1)


def run(rig: VirtualRig, u: np.ndarray, h: float, x0=None) -> dict[str, np.ndarray]:  # noqa: ANN001
    rig.reset(x0, np.random.default_rng(0))
    out = {"y": [rig.outputs()], "m": [rig.measure()], "s": [rig.signals()]}
    for uk in u:
        rig.advance([uk], [0.0], h)
        out["y"].append(rig.outputs())
        out["m"].append(rig.measure())
        out["s"].append(rig.signals())
    return {"y": np.array(out["y"]), "m": np.array(out["m"]),
            **{k: np.array([s[k] for s in out["s"]]) for k in out["s"][0]}}


def zero_crossing_freq(t: np.ndarray, x: np.ndarray) -> float:
    """Mean frequency [rad/s] from upward zero crossings (linear interpolation)."""
    i = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    tc = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
    return 2 * math.pi / float(np.mean(np.diff(tc)))


def test_canonical_ids() -> None:
    assert set(EFFECT_TYPES) == {"friction", "backlash", "time_delay", "torque_gain", "sensor_offset", "sensor_scale",
                                 "second_mode", "torsional_mode", "stiffness_softening", "payload_mismatch", "cable_spring",
                                 "sensor_nonlinearity"}
    assert make_effect("time_delay", delay=0.01) == TimeDelay(0.01)
    with pytest.raises(ValidationError, match="^effect"):
        make_effect("gremlins")
    with pytest.raises(ValidationError, match="^time_delay.lag"):
        make_effect("time_delay", lag=1)
    with pytest.raises(ValidationError, match="^effects"):
        VirtualRig(effects=[TimeDelay(), TimeDelay()])


def test_rk4_path_converges_at_fourth_order() -> None:
    """Forced RK4 on the linear rig vs its exact ZOH: halving the step cuts the error ~16x."""
    u = RNG.uniform(-0.1, 0.1, 100)
    exact = run(VirtualRig(effects=[SecondMode()]), u, 5e-3)["y"]
    errs = []
    for hs in (1e-3, 5e-4):
        y = run(VirtualRig(effects=[SecondMode()], integrator="rk4", max_step=hs), u, 5e-3)["y"]
        errs.append(np.max(np.abs(y - exact)) / np.max(np.abs(exact)))
    assert errs[1] < 1e-6
    assert 12 < errs[0] / errs[1] < 20


# ---------------------------------------------------------------- friction
def test_friction_hub_at_rest_stays_at_rest_below_breakaway() -> None:
    r = run(VirtualRig(effects=[Friction()]), np.full(300, 0.06), 1e-3)  # 0.06 < tau_s = 0.065
    assert np.max(np.abs(r["theta_fork"])) < 1e-12
    assert np.all(r["stuck"][1:] == 1.0)
    np.testing.assert_allclose(r["tau_friction"][1:], 0.06, rtol=1e-12)


def test_friction_hub_starts_moving_above_breakaway() -> None:
    r = run(VirtualRig(effects=[Friction()]), np.full(300, 0.07), 1e-3)
    assert r["theta_fork"][-1] > 1e-3 and r["stuck"][-1] == 0.0
    # once slipping forward the friction is the Coulomb level
    assert r["tau_friction"][-1] == pytest.approx(0.0055)


def test_friction_slip_momentum_balance() -> None:
    """Slipping forward throughout: J delta(alpha') = (tau - tau_c) T (rigid-body momentum)."""
    rig = VirtualRig(effects=[Friction()])
    x0 = np.array([0.0, 0.0, 10.0, 0.0])
    r = run(rig, np.full(500, 0.1), 1e-3, x0=x0)
    assert np.all(r["hub_velocity"] > 0)
    assert rig.model.J * (rig.state()[2] - 10.0) == pytest.approx((0.1 - 0.0055) * 0.5, rel=1e-8)


def test_friction_sticks_and_the_arm_rings_at_the_clamped_frequency() -> None:
    """Free decay from 30 mm: friction soon holds the hub, after which the tip oscillates like a
    clamped-hub arm. With one mode and theta_hub'' = 0 imposed, the frequency is exactly
    w1 sqrt((1/J) / (1/J + phi'^2)) (0.5 %), within 3 % of the true clamped-hub mode (1.197 Hz)."""
    rig = VirtualRig(effects=[Friction()])
    x0 = np.array([0.0, 0.03 / -14.3306, 0.0, 0.0])
    h = 1e-3
    r = run(rig, np.zeros(4000), h, x0=x0)
    stuck_from = int(np.flatnonzero(r["stuck"] == 0.0)[-1]) + 1
    assert stuck_from < 1000 and np.all(r["stuck"][stuck_from:] == 1.0)
    t = np.arange(r["w_flex"].size) * h
    w_stuck = zero_crossing_freq(t[stuck_from:], r["w_flex"][stuck_from:] - np.mean(r["w_flex"][stuck_from:]))
    J, s, w1 = rig.model.J, rig.model.hub_slopes[0], rig.model.omegas[0]
    assert w_stuck == pytest.approx(w1 * math.sqrt((1 / J) / (1 / J + s * s)), rel=5e-3)
    assert w_stuck == pytest.approx(rig.model.clamped_frequency(), rel=0.03)


def _presliding(presliding: float = 2e-3, zeta: float = 0.5) -> Friction:
    """The default friction with pre-sliding, the bristles damped at ``zeta`` on the arm's inertia."""
    J = VirtualRig().model.J
    k_b = 0.065 / presliding
    return Friction(presliding=presliding, bristle_damping=2 * zeta * math.sqrt(k_b * J))


def test_presliding_holds_the_hub_elastically_below_breakaway() -> None:
    """A constant 0.06 N m < tau_s on a hub at rest: the bristles (k_b = tau_s / presliding = 32.5 N m/rad)
    yield until, at rest again, every acceleration is zero, the beam is straight and the bristles carry the
    whole torque: theta = tau / k_b = 1.846e-3 rad exactly (1 %: the flexural mode's ringing left after 4 s).
    The rigid stick would not move at all."""
    fr = _presliding()
    r = run(VirtualRig(effects=[fr]), np.full(4000, 0.06), 1e-3)
    assert np.all(r["stuck"][1:] == 1.0)
    assert np.mean(r["theta_fork"][-1000:]) == pytest.approx(0.06 / fr.bristle_stiffness, rel=0.01)
    assert np.mean(r["tau_friction"][-1000:]) == pytest.approx(0.06, rel=0.01)


def test_presliding_breaks_away_at_the_presliding_displacement() -> None:
    """0.07 N m > tau_s: the hub deflects the bristles until their torque reaches tau_s, at an angle of at most
    the pre-sliding displacement (the damping's share makes it less), then slips at the Coulomb level."""
    fr = _presliding(zeta=0.05)
    r = run(VirtualRig(effects=[fr]), np.full(600, 0.07), 1e-3)
    last_stuck = int(np.flatnonzero(r["stuck"][1:] == 0.0)[0])  # before the first slipping sample (0: reset)
    assert last_stuck > 5  # it did pre-slide first (the rigid stick breaks away at once)
    assert 0.5 * fr.presliding < r["theta_fork"][last_stuck] <= fr.presliding * (1 + 1e-9)
    assert r["stuck"][-1] == 0.0 and r["theta_fork"][-1] > 10 * fr.presliding
    assert r["tau_friction"][-1] == pytest.approx(0.0055)


def test_presliding_tends_to_the_rigid_stick() -> None:
    """Free decay from 30 mm (the hub slips, stops, rings on the stick): as the pre-sliding displacement falls the
    hub follows the rigid stick ever closer. Measured: the largest hub-angle difference over 1.5 s falls as the
    square root of the displacement (0.55, 0.17, 0.055 mrad at 1e-4, 1e-5, 1e-6 rad: the stops come later by the
    time the bristles take to load, ~sqrt(presliding)); bounds: a factor > 2.5 per decade, below 0.1 mrad at 1e-6."""
    x0 = np.array([0.0, 0.03 / -14.3306, 0.0, 0.0])
    rigid = run(VirtualRig(effects=[Friction()]), np.zeros(1500), 1e-3, x0=x0)
    diff = [np.max(np.abs(run(VirtualRig(effects=[_presliding(p)]), np.zeros(1500), 1e-3, x0=x0)["theta_fork"]
                          - rigid["theta_fork"])) for p in (1e-5, 1e-6)]
    assert diff[1] < 1e-4 and diff[0] / diff[1] > 2.5


def test_presliding_is_validated_with_its_field() -> None:
    with pytest.raises(ValidationError, match="^friction.presliding"):
        Friction(presliding=-1e-3)
    with pytest.raises(ValidationError, match="^friction.tau_s"):
        Friction(tau_s=0.0, tau_c=0.0, presliding=1e-3)
    assert Friction().bristle_stiffness == 0.0 and Friction(presliding=1e-3).bristle_stiffness == pytest.approx(65.0)


# ---------------------------------------------------------------- backlash
def test_backlash_offsets_the_potentiometer_and_interrupts_torque() -> None:
    """Pushing forward the shaft leads the fork by the half gap; on reversal no torque
    reaches the fork for the transit time sqrt(2 * 2b * Jm / |tau|)."""
    bl = Backlash(half_gap=math.radians(0.2))
    rig = VirtualRig(effects=[bl])
    u = np.concatenate([np.full(200, 0.1), np.full(200, -0.1)])
    r = run(rig, u, 1e-4)
    i = 199  # end of the forward push
    assert r["y"][i, 0] - r["theta_fork"][i] == pytest.approx(bl.half_gap, rel=1e-9)
    assert r["y"][-1, 0] - r["theta_fork"][-1] == pytest.approx(-bl.half_gap, rel=1e-9)
    zero = np.flatnonzero(r["tau_transmitted"][201:] == 0.0)
    transit = math.sqrt(2 * 2 * bl.half_gap * bl.motor_inertia / 0.1)
    assert len(zero) * 1e-4 == pytest.approx(transit, abs=2.5e-4)  # resolved to the RK4 step (2e-4 s)


# ---------------------------------------------------------------- time delay
def test_time_delay_shifts_the_response() -> None:
    """A 3.7 ms delay (not a multiple of the 1 ms step) shifts every output by exactly 3.7 ms."""
    u = np.concatenate([np.zeros(5), RNG.uniform(-0.1, 0.1, 50)]).repeat(10)  # held 1 ms, 0.1 ms steps
    base = run(VirtualRig(), u, 1e-4)["y"]
    dl = run(VirtualRig(effects=[TimeDelay(0.0037)]), u, 1e-4)["y"]
    np.testing.assert_allclose(dl[37:], base[: len(base) - 37], atol=1e-12)


def test_time_delay_phase_is_minus_omega_delay() -> None:
    """Sinusoidal input at 2 Hz: the hub response's phase lag grows by omega * delay."""
    h, f, d = 1e-3, 2.0, 0.02
    t = np.arange(4000) * h
    u = 0.02 * np.sin(2 * math.pi * f * t)
    def phase(rig: VirtualRig) -> float:
        y = run(rig, u, h)["y"][1:, 1]
        win = slice(2000, 4000)  # whole periods after the transient
        c = np.exp(-2j * math.pi * f * t[win])
        return float(np.angle(np.sum(y[win] * c)))
    dphi = (phase(VirtualRig(effects=[TimeDelay(d)])) - phase(VirtualRig()) + math.pi) % (2 * math.pi) - math.pi
    assert dphi == pytest.approx(-2 * math.pi * f * d, abs=2e-3)


# ---------------------------------------------------------------- torque gain
def test_torque_gain_scales_the_response_and_the_limit() -> None:
    u = RNG.uniform(-0.1, 0.1, 200)
    base = run(VirtualRig(), u, 1e-3)["y"]
    g = run(VirtualRig(effects=[TorqueGain(0.8)]), u, 1e-3)["y"]
    np.testing.assert_allclose(g, 0.8 * base, rtol=1e-9, atol=1e-14)
    sat = run(VirtualRig(effects=[TorqueGain(0.8)]), np.full(10, 1.0), 1e-3)
    assert sat["tau_applied"][-1] == pytest.approx(0.8 * 0.0611 * 3.51)


# ---------------------------------------------------------------- sensors
def test_sensor_offset_and_scale() -> None:
    u = RNG.uniform(-0.1, 0.1, 100)
    off = SensorOffset(theta=0.01, w_tip=-0.002)
    r = run(VirtualRig(effects=[off], quantize=False), u, 1e-3)
    np.testing.assert_allclose(r["m"] - r["y"], np.tile([0.01, -0.002], (101, 1)), atol=1e-15)
    sc = SensorScale(theta=1.05, w_tip=0.9)
    r = run(VirtualRig(effects=[sc], quantize=False), u, 1e-3)
    np.testing.assert_allclose(r["m"], r["y"] * [1.05, 0.9], atol=1e-15)
    # with the ADC the error stays within half a step of the ideal reading
    r = run(VirtualRig(effects=[sc]), u, 1e-3)
    lsb_w = 7.506e-3 * 20 / 65536
    assert np.max(np.abs(r["m"][:, 1] - 0.9 * r["y"][:, 1])) <= lsb_w / 2 + 1e-12



def test_sensor_nonlinearity_bends_each_reading_by_its_law() -> None:
    # reason: each chain's characteristic x (1 + q r + c r^2), r = x / x_ref (50 mm, 1 rad), written out here,
    # before the scale; exact without the ADC and noise
    u = np.random.default_rng(3).uniform(-0.1, 0.1, 100)
    sn = SensorNonlinearity(w_quadratic=0.1, w_cubic=-0.2, theta_quadratic=0.05, theta_cubic=0.0)
    r = run(VirtualRig(effects=[sn, SensorScale(theta=1.0, w_tip=0.9)], quantize=False), u, 1e-3)
    th, w = r["y"][:, 0], r["y"][:, 1]
    np.testing.assert_allclose(r["m"][:, 1], 0.9 * w * (1 + 0.1 * w / 0.05 - 0.2 * (w / 0.05) ** 2), rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(r["m"][:, 0], th * (1 + 0.05 * th), rtol=1e-13, atol=1e-18)
    assert np.max(np.abs(w)) > 1e-3 and np.max(np.abs(th)) > 5e-3  # the input moved the arm (else this says nothing)
    with pytest.raises(ValidationError, match="^sensor_nonlinearity.w_ref"):
        SensorNonlinearity(w_ref=0.0)


# ---------------------------------------------------------------- modes
def _imag_poles(rig: VirtualRig) -> np.ndarray:
    ev = np.linalg.eigvals(rig.A)
    return np.sort(np.abs(ev.imag[ev.imag > 1e-6]))


def test_second_mode_adds_the_second_resonance() -> None:
    w = _imag_poles(VirtualRig(effects=[SecondMode()]))
    # damped frequencies of the two flexural modes: w_i sqrt(1 - xi^2)
    np.testing.assert_allclose(w, np.array([45.670, 114.466]) * math.sqrt(1 - 0.034**2), rtol=1e-4)
    assert VirtualRig(effects=[SecondMode(xi=0.01)]).A[5, 5] == pytest.approx(-2 * 0.01 * 114.466, rel=1e-4)


def test_torsional_mode_seen_by_gauge_only() -> None:
    rig = VirtualRig(effects=[TorsionalMode()])
    assert 2 * math.pi * 30 * math.sqrt(1 - 0.02**2) == pytest.approx(_imag_poles(rig)[-1], rel=1e-9)
    u = RNG.uniform(-0.1, 0.1, 300)
    base = run(VirtualRig(), u, 1e-3)["y"]
    tor = run(rig, u, 1e-3)["y"]
    np.testing.assert_allclose(tor[:, 0], base[:, 0], atol=1e-14)  # the hub does not see it
    assert np.max(np.abs(tor[:, 1] - base[:, 1])) > 1e-5


def test_stiffness_softening_lowers_the_frequency_with_amplitude() -> None:
    """Free oscillation (no friction): at 2 mm the frequency is the linear one (0.1 %),
    at 40 mm it is lower by about epsilon/5 * (harmonic-balance factor), i.e. a few per cent."""
    soft = StiffnessSoftening(epsilon=0.2, w_ref=0.02)
    h = 2e-4
    t = np.arange(5001) * h
    def freq(w0: float) -> float:
        x0 = np.array([0.0, w0 / -14.3306, 0.0, 0.0])
        r = run(VirtualRig(effects=[soft], params=None), np.zeros(5000), h, x0=x0)
        return zero_crossing_freq(t[:2500], r["w_flex"][:2500])
    lin = 45.670 * math.sqrt(1 - 0.034**2)
    small, large = freq(0.002), freq(0.04)
    assert small == pytest.approx(lin, rel=1e-3)
    assert large < small * 0.98


def test_payload_mismatch_changes_the_modes() -> None:
    rig = VirtualRig(effects=[PayloadMismatch(delta_mass=0.013)])
    p = rig.params
    assert p.Mp == pytest.approx(0.176)
    w1 = compute_modes(BeamBoundary.from_params(p), 1)[0].omega
    assert w1 < 45.67  # a heavier tip lowers the first frequency
    np.testing.assert_allclose(_imag_poles(rig)[0], w1 * math.sqrt(1 - 0.034**2), rtol=1e-9)
    assert rig.model.J > VirtualRig().model.J


def test_cable_spring_restores_the_hub() -> None:
    """Equilibrium under a constant torque is theta = tau / k; the rigid mode becomes an oscillator."""
    k = 0.02
    rig = VirtualRig(effects=[CableSpring(stiffness=k, damping=0.01)])
    xeq = -np.linalg.solve(rig.A, rig.B * 0.005)
    assert float(rig.theta_row @ xeq) == pytest.approx(0.005 / k, rel=1e-9)
    assert np.all(np.linalg.eigvals(rig.A).real < 0)  # damped spring: every mode decays
    r = run(rig, np.zeros(100), 1e-3, x0=np.array([0.5, 0.0, 0.0, 0.0]))
    assert r["theta_fork"][-1] < 0.5  # pulled back towards theta0 = 0


def test_with_effects_reuses_the_modes_and_equals_a_fresh_rig() -> None:
    """Adding mode-neutral effects to a built rig gives the same matrices as building it with them."""
    base = VirtualRig(effects=[SecondMode()])
    added = base.with_effects([TorsionalMode(), CableSpring()])
    fresh = VirtualRig(effects=[SecondMode(), TorsionalMode(), CableSpring()])
    np.testing.assert_allclose(added.A, fresh.A, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(added.B, fresh.B, rtol=1e-12, atol=1e-12)
    assert added.model is base.model  # the mode shapes were not recomputed
    assert "torsional_mode" not in base.effects  # the original is untouched
    with pytest.raises(ValidationError, match="^effects"):
        base.with_effects([PayloadMismatch()])
