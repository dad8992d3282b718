"""Tests of the chapter-4 identification procedures (plants/flexible_arm/identification.py).

Every tolerance says why it is what it is. "Thesis" values are the printed
results of Bossi (2009), chapter 4; the module computes them from the
printed *inputs* (dimensions, coordinates, masses, displacements).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.integrate
import scipy.signal

from plants.flexible_arm import identification as idf
from plants.flexible_arm.actuator import TorqueSaturation
from plants.flexible_arm.model import arm_model
from plants.flexible_arm.params import get_parameters
from plants.flexible_arm.sensors import (POTENTIOMETER_CALIBRATION, STRAIN_GAUGE_CALIBRATION, potentiometer,
                                         strain_gauge)
from smpc.errors import ValidationError

FORK_NAMES = ("F1", "F2", "F3", "F4", "F5", "F6", "F7")


def rel(a: float, b: float) -> float:
    return abs(a - b) / abs(b)


# ============================================================================
# 4.2.1 motor-fork inertia (Tables 4.2-4.5)
# ============================================================================

# Table 4.3 (printed)
T43_VOLUME = dict(F1=1.2461e-5, F2=2.9625e-6, F3=2.1875e-5, F4=2.9625e-6, F5=1.2838e-5, F6=5.7879e-6, F7=5.4699e-6)
T43_MASS = dict(F1=0.033769, F2=0.0080284, F3=0.059281, F4=0.0080284, F5=0.034791, F6=0.014664, F7=0.015685)
T43_FORK_VOLUME, T43_FORK_MASS = 6.2698e-5, 0.1742
# Table 4.4 distances r (4.1)
T44_R = dict(F1=0.024026, F2=0.080322, F3=0.078659, F4=0.080322, F5=0.024026, F6=0.005, F7=0.005)
# Table 4.5: centroidal and axis inertias
T45_JBAR = dict(F1=2.1581e-5, F2=7.6281e-7, F3=1.5986e-5, F4=7.6281e-7, F5=2.2234e-5, F6=2.0774e-6, F7=2.2221e-6)
T45_J = dict(F1=4.1075e-5, F2=5.2559e-5, F3=3.8277e-4, F4=5.2559e-5, F5=4.2317e-5, F6=2.4439e-6, F7=2.6142e-6)

TABLE_TOL = 0.005   # 0.5 %: the thesis prints 5 significant digits and rounds intermediate values


@pytest.fixture(scope="module")
def fork() -> idf.MotorForkInertia:
    return idf.fork_inertia()


@pytest.mark.parametrize("name", ["F1", "F2", "F3", "F4", "F5"])
def test_fork_part_volumes_match_table_4_3(fork: idf.MotorForkInertia, name: str) -> None:
    # Table 4.3, volume column; F6, F7 and the total are misprinted (next test)
    assert rel(fork.fork.part(name).volume, T43_VOLUME[name]) < TABLE_TOL


def test_table_4_3_volume_typos_are_documented(fork: idf.MotorForkInertia) -> None:
    # The printed masses follow m = 2710 V with the cavity rules of 4.2.1; three printed volumes do not:
    v6 = 0.01 * 0.04 * 0.015 - math.pi * 0.005**2 * 0.015 / 2   # F6: upper cavity r1
    v7 = 0.01 * 0.04 * 0.015 - math.pi * 0.003**2 * 0.015 / 2   # F7: lower cavity r2
    assert fork.fork.part("F6").volume == pytest.approx(v6, rel=1e-12)
    assert fork.fork.part("F7").volume == pytest.approx(v7, rel=1e-12)
    # the printed masses are 2710 x these volumes (analytic, 5 printed digits)
    assert rel(2710 * v6, T43_MASS["F6"]) < 1e-4 and rel(2710 * v7, T43_MASS["F7"]) < 1e-4
    # ... while the printed F6 volume is F7's and the printed F7 volume is neither
    assert rel(T43_VOLUME["F6"], v7) < 1e-4
    assert rel(T43_VOLUME["F7"], v6) > 0.01
    # fork total: the parts sum to 0.1742 kg / 2710, not to the printed 6.2698e-5 m^3
    assert rel(fork.fork.volume, T43_FORK_MASS / 2710) < 1e-3
    assert rel(fork.fork.volume, T43_FORK_VOLUME) > 0.02


@pytest.mark.parametrize("name", FORK_NAMES)
def test_fork_part_masses_match_table_4_3(fork: idf.MotorForkInertia, name: str) -> None:
    assert rel(fork.fork.part(name).mass, T43_MASS[name]) < TABLE_TOL


def test_fork_total_mass_matches_table_4_3(fork: idf.MotorForkInertia) -> None:
    assert rel(fork.fork.mass, T43_FORK_MASS) < TABLE_TOL


@pytest.mark.parametrize("name", FORK_NAMES)
def test_fork_distances_match_table_4_4(fork: idf.MotorForkInertia, name: str) -> None:
    # (4.1) on Table 4.4's coordinates; 0.05 %: F4's y is printed 0.08016 (F2: 0.080167), both print r = 0.080322
    assert rel(fork.fork.part(name).r, T44_R[name]) < 5e-4


@pytest.mark.parametrize("name", FORK_NAMES)
def test_fork_centroidal_inertias_match_table_4_5(fork: idf.MotorForkInertia, name: str) -> None:
    assert rel(fork.fork.part(name).J_bar, T45_JBAR[name]) < TABLE_TOL


@pytest.mark.parametrize("name", FORK_NAMES)
def test_fork_axis_inertias_match_table_4_5(fork: idf.MotorForkInertia, name: str) -> None:
    assert rel(fork.fork.part(name).J, T45_J[name]) < TABLE_TOL


def test_J_fork_and_J0(fork: idf.MotorForkInertia) -> None:
    # 4.2.1: J_fork = 5.7634e-4, J0 = J_fork + J_hub = 5.7775e-4 (thesis)
    assert rel(fork.J_fork, 5.7634e-4) < TABLE_TOL
    assert rel(fork.J0, 5.7775e-4) < TABLE_TOL
    assert fork.J0 - fork.J_fork == pytest.approx(1.41e-6, rel=1e-12)
    # the default parameter set carries the thesis's J0
    assert rel(fork.J0, get_parameters("default").J0) < TABLE_TOL


def test_part_axis_inertia_is_huygens_steiner(fork: idf.MotorForkInertia) -> None:
    # (4.4) row by row (exact identity)
    for p in fork.fork.parts:
        assert p.J == pytest.approx(p.J_bar + p.mass * p.r**2, rel=1e-12)


# --- independent checks of the shape formulas --------------------------------

@pytest.mark.parametrize("a,b,c", [(0.01, 0.0395, 0.015), (0.03, 0.02, 0.05)])
def test_triangular_prism_formula_4_3_matches_numerical_integration(a: float, b: float, c: float) -> None:
    # the prism of Figure 4.2: x in [-a/2, a/2], y in [-b/3, 2b/3], z from -c/3 to z = -c y / b + c/3
    rho = 2710.0
    zlo = lambda x, y: -c / 3          # noqa: E731
    zhi = lambda x, y: -c * y / b + c / 3  # noqa: E731
    V0 = a * b * c    # absolute tolerances scaled to each integral's size (1e-12 relative)
    vol, _ = scipy.integrate.tplquad(lambda z, y, x: 1.0, -a / 2, a / 2, -b / 3, 2 * b / 3, zlo, zhi,
                                     epsabs=1e-12 * V0, epsrel=1e-12)
    ymom, _ = scipy.integrate.tplquad(lambda z, y, x: y, -a / 2, a / 2, -b / 3, 2 * b / 3, zlo, zhi,
                                      epsabs=1e-12 * V0 * b, epsrel=1e-12)
    J, _ = scipy.integrate.tplquad(lambda z, y, x: rho * (x * x + y * y), -a / 2, a / 2, -b / 3, 2 * b / 3, zlo, zhi,
                                   epsabs=1e-12 * rho * V0 * (a * a + b * b), epsrel=1e-12)
    assert vol == pytest.approx(a * b * c / 2, rel=1e-9)      # V = abc/2 (4.2.1)
    assert abs(ymom) < 1e-9 * vol * b                          # the frame's origin is the CoM
    m = rho * vol
    assert idf.triangular_prism_inertia(m, a, b) == pytest.approx(J, rel=1e-8)  # quadrature accuracy


def test_parallelepiped_formula_4_2_matches_numerical_integration() -> None:
    a, b, m = 0.01, 0.087, 0.033769
    # inertia per unit thickness of the a x b rectangle about its centre (uniform density m / (a b))
    J, _ = scipy.integrate.dblquad(lambda y, x: (x * x + y * y) * m / (a * b), -a / 2, a / 2, -b / 2, b / 2,
                                   epsabs=0, epsrel=1e-12)
    assert idf.parallelepiped_inertia(m, a, b) == pytest.approx(J, rel=1e-9)


def test_triangular_prism_formula_by_monte_carlo() -> None:
    # second independent check: uniform samples of the prism (seeded); 1 % = ~10 standard errors at 2e5 samples
    a, b, c = 0.01, 0.0395, 0.015
    rng = np.random.default_rng(7)
    n = 200_000
    x = rng.uniform(-a / 2, a / 2, n)
    y = rng.uniform(-b / 3, 2 * b / 3, n)
    z = rng.uniform(-c / 3, 2 * c / 3, n)
    inside = z <= -c * y / b + c / 3
    m = 1.0
    J_mc = m * float(np.mean(x[inside] ** 2 + y[inside] ** 2))
    assert rel(J_mc, idf.triangular_prism_inertia(m, a, b)) < 0.01
    assert rel(inside.mean(), 0.5) < 0.01   # half the bounding box: V = abc/2


def test_composite_inertia_parallel_axis_property() -> None:
    # about any axis = about the composite CoM + M d^2 (exact identity)
    about_origin = idf.composite_inertia(idf.FORK_PARTS, axis=(0.0, 0.0))
    about_com = idf.composite_inertia(idf.FORK_PARTS, axis=None)
    d2 = about_origin.com[0] ** 2 + about_origin.com[1] ** 2
    assert about_origin.J == pytest.approx(about_com.J + about_origin.mass * d2, rel=1e-12)


# ============================================================================
# 4.2.2 payload inertia and the total inertia with offsets
# ============================================================================

@pytest.fixture(scope="module")
def payload() -> idf.CompositeInertia:
    return idf.payload_inertia()


@pytest.mark.parametrize("name,V,m", [("P1", 7.2e-6, 0.019512), ("P2", 4.32e-5, 0.11707), ("P3", 6.24e-6, 0.01691)])
def test_payload_volumes_and_masses_match_table_4_7(payload: idf.CompositeInertia, name: str, V: float, m: float) -> None:
    assert rel(payload.part(name).volume, V) < TABLE_TOL
    assert rel(payload.part(name).mass, m) < TABLE_TOL


@pytest.mark.parametrize("name,J", [("P1", 2.9674e-6), ("P2", 1.7014e-5), ("P3", 4.0134e-6), ("air-pad", 1.1953e-6)])
def test_payload_centroidal_inertias_match_4_2_2(payload: idf.CompositeInertia, name: str, J: float) -> None:
    assert rel(payload.part(name).J_bar, J) < TABLE_TOL


def test_sphere_inertia_vs_thesis() -> None:
    # the thesis prints Jsph = 1.0162e-7, 0.6 % below 2/5 m r^2 = 1.0224e-7 (analytic): 1 % tolerance
    J = idf.payload_inertia().part("sphere").J_bar
    assert J == pytest.approx(0.4 * 0.0071 * 0.006**2, rel=1e-12)
    assert rel(J, 1.0162e-7) < 0.01


def test_payload_inertia_about_its_com(payload: idf.CompositeInertia) -> None:
    # 4.2.2: Jp = 1.1606e-4 (thesis); the composite-CoM sum gives 1.1616e-4 (0.09 %)
    assert rel(payload.J, 1.1606e-4) < TABLE_TOL
    # the axis is the composite centre of mass
    assert payload.axis == pytest.approx(payload.com)


def test_total_inertia_with_offsets(fork: idf.MotorForkInertia, payload: idf.CompositeInertia) -> None:
    # 4.2.2: J = 0.0493 with rho = 0.0903 (= A rho_link = 6.45e-5 x 1400), D1, D2, L of Table 4.9, Mp = 0.163
    J = idf.total_inertia_with_offsets(fork.J0, payload.J, 6.45e-5 * 1400, 0.387, 0.1065, 0.0321, 0.163)
    assert rel(J, 0.0493) < TABLE_TOL
    # same formula as ArmParameters.J_with_offsets (exact identity on the default set)
    p = get_parameters("default")
    assert idf.total_inertia_with_offsets(p.J0, p.Jp, p.rho, p.L, p.D1, p.D2, p.Mp) == pytest.approx(p.J_with_offsets, rel=1e-12)


def test_inertia_bad_inputs_name_the_argument() -> None:
    with pytest.raises(ValidationError) as e:
        idf.RigidPart("X", "box", -0.01, 0.02, 0.03, 0.0, 0.0)
    assert e.value.field == "a"
    with pytest.raises(ValidationError) as e:
        idf.RigidPart("X", "box", 0.01, 0.02, 0.03, 0.0, 0.0, mass=-0.1)
    assert e.value.field == "mass"
    with pytest.raises(ValidationError) as e:
        idf.RigidPart("X", "box", 0.01, 0.02, 0.03, 0.0, 0.0, removed_volume=1.0)
    assert e.value.field == "removed_volume"
    with pytest.raises(ValidationError) as e:
        idf.RigidPart("X", "cone", 0.01, 0.02, 0.03, 0.0, 0.0)  # type: ignore[arg-type]
    assert e.value.field == "shape"
    with pytest.raises(ValidationError) as e:
        idf.parallelepiped_inertia(-1.0, 0.1, 0.1)
    assert e.value.field == "mass"
    with pytest.raises(ValidationError) as e:
        idf.composite_inertia([idf.FORK_PARTS[0], idf.FORK_PARTS[0]])
    assert e.value.field == "parts"
    with pytest.raises(ValidationError) as e:
        idf.composite_inertia(idf.FORK_PARTS, density=-2710)
    assert e.value.field == "density"
    with pytest.raises(ValidationError) as e:
        idf.total_inertia_with_offsets(5e-4, 1e-4, 0.09, 0.387, 0.1, 0.03, -0.163)
    assert e.value.field == "Mp"


# ============================================================================
# 4.3 Young's modulus (Table 4.10)
# ============================================================================

T410_E_GPA = np.array([6.6867, 6.4081, 6.4081, 6.4081, 6.4081])


def test_youngs_modulus_per_row_matches_table_4_10() -> None:
    r = idf.youngs_modulus_cantilever(idf.CANTILEVER_APPLIED_MASS, idf.CANTILEVER_DISPLACEMENT)
    # 1 %: the thesis's numbers imply g l^3 / I 0.12 % below 9.80665 x 0.387^3 / 2.954e-11
    np.testing.assert_allclose(r.E / 1e9, T410_E_GPA, rtol=0.01)
    # rows 2-5 have m1 + m2 [kg] == Delta [m] numerically, hence the identical values (exact)
    np.testing.assert_allclose(r.E[1:], r.E[1], rtol=1e-12)
    assert r.force == pytest.approx((idf.CANTILEVER_APPLIED_MASS + 0.019) * 9.80665, rel=1e-12)


def test_youngs_modulus_least_squares_slope_on_synthetic_data() -> None:
    # known E, 10 loads, displacement noise 0.2 mm and a 1 mm zero offset of the dial (seeded)
    E_true, l, I = 6.4e9, 0.387, 2.954e-11
    m1 = np.linspace(0.005, 0.05, 10)
    F = (m1 + 0.019) * 9.80665
    rng = np.random.default_rng(11)
    delta = F * l**3 / (3 * I * E_true) + 0.001 + rng.normal(0, 2e-4, m1.size)
    r = idf.youngs_modulus_cantilever(m1, delta)
    assert abs(r.E_ls - E_true) < 3 * r.E_ls_se       # within 3 standard errors
    assert rel(r.E_ls, E_true) < 0.02                 # and 2 % (SE here ~0.6 %)
    # the per-row formula is biased by the zero offset; the slope is not
    assert rel(r.E_mean, E_true) > 0.02


def test_youngs_modulus_through_origin_is_the_ls_formula() -> None:
    # analytic: k = sum F Delta / sum Delta^2 for the zero-intercept fit
    r = idf.youngs_modulus_cantilever(idf.CANTILEVER_APPLIED_MASS, idf.CANTILEVER_DISPLACEMENT, fit_intercept=False)
    F, d = r.force, r.displacement
    k = float(F @ d / (d @ d))
    assert r.E_ls == pytest.approx(k * 0.387**3 / (3 * 2.954e-11), rel=1e-12)


def test_youngs_modulus_bad_inputs() -> None:
    with pytest.raises(ValidationError) as e:
        idf.youngs_modulus_cantilever([0.005, 0.01, 0.015], [0.023, 0.029])
    assert e.value.field == "displacement"
    with pytest.raises(ValidationError) as e:
        idf.youngs_modulus_cantilever([0.005, -0.01, 0.015], [0.023, 0.029, 0.034])
    assert e.value.field == "applied_mass"
    with pytest.raises(ValidationError) as e:
        idf.youngs_modulus_cantilever([0.005, 0.01, 0.015], [0.023, 0.0, 0.034])
    assert e.value.field == "displacement"
    with pytest.raises(ValidationError) as e:
        idf.youngs_modulus_cantilever([0.005, 0.01, 0.015], [0.023, 0.029, 0.034], I=0.0)
    assert e.value.field == "I"


# ============================================================================
# 2.3.1 / 4.4 linear calibrations
# ============================================================================

def test_potentiometer_calibration_recovered() -> None:
    # Fig. 2.6: angle [deg] vs voltage; reference angles with 0.2 deg error, potentiometer voltage with
    # 2 mV noise and the 16-bit ADC (seeded)
    rng = np.random.default_rng(5)
    angle_deg = np.linspace(0.0, 180.0, 60)
    sensor = potentiometer(noise_std=0.002)
    volts = POTENTIOMETER_CALIBRATION.si_to_volts(sensor.measure(np.deg2rad(angle_deg), rng))
    ref = angle_deg + rng.normal(0.0, 0.2, angle_deg.size)
    fit = idf.fit_linear(volts, ref)
    for est, se, true in ((fit.gain, fit.gain_se, 68.1027), (fit.offset, fit.offset_se, -109.0188)):
        assert abs(est - true) < 3 * se          # 3 standard errors
        assert rel(est, true) < 0.005            # and 0.5 %
    assert fit.r_squared > 0.999
    assert 0.1 < fit.residual_std < 0.4          # ~ the 0.2 deg reference error (+ 0.14 deg from the voltage noise)


def test_strain_gauge_calibration_zero_intercept() -> None:
    # Fig. 4.7: laser deflection [mm] vs strain-gauge voltage, theta2 = 0; a clamped free decay (seeded)
    rng = np.random.default_rng(6)
    t = np.arange(0, 10, 0.01)
    w_true = 0.04 * np.exp(-0.034 * 7.5 * t) * np.cos(7.5 * t)     # m
    volts = STRAIN_GAUGE_CALIBRATION.si_to_volts(strain_gauge(noise_std=0.005).measure(w_true, rng))
    laser_mm = w_true * 1e3 + rng.normal(0.0, 0.1, t.size)
    fit = idf.fit_linear(volts, laser_mm, fit_intercept=False)
    assert abs(fit.gain - 7.506) < 3 * fit.gain_se
    assert rel(fit.gain, 7.506) < 0.005
    assert fit.offset == 0.0 and fit.offset_se == 0.0 and not fit.fit_intercept


def test_fit_linear_standard_error_matches_monte_carlo() -> None:
    # the reported gain SE is the spread of the estimate over repeated experiments (200 seeds: SE of a std ~5 %)
    x = np.linspace(0, 1, 30)
    gains, ses = [], []
    for seed in range(200):
        y = 2.0 * x + 1.0 + np.random.default_rng(seed).normal(0, 0.1, x.size)
        f = idf.fit_linear(x, y)
        gains.append(f.gain)
        ses.append(f.gain_se)
    assert rel(float(np.std(gains, ddof=1)), float(np.mean(ses))) < 0.15
    assert abs(np.mean(gains) - 2.0) < 4 * np.std(gains) / math.sqrt(200)   # unbiased


def test_fit_linear_exact_data() -> None:
    f = idf.fit_linear([1.0, 2.0, 3.0, 4.0], [3.0, 5.0, 7.0, 9.0])
    assert f.gain == pytest.approx(2.0) and f.offset == pytest.approx(1.0)
    assert f.r_squared == pytest.approx(1.0) and f.residual_std < 1e-12
    assert f.predict([10.0]) == pytest.approx([21.0])


def test_fit_linear_bad_inputs() -> None:
    with pytest.raises(ValidationError) as e:
        idf.fit_linear([1.0, 2.0, 3.0], [1.0, 2.0])
    assert e.value.field == "y"
    with pytest.raises(ValidationError) as e:
        idf.fit_linear([1.0, 2.0], [1.0, 2.0])
    assert e.value.field == "x"
    with pytest.raises(ValidationError) as e:
        idf.fit_linear([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])
    assert e.value.field == "x"
    with pytest.raises(ValidationError) as e:
        idf.fit_linear([1.0, 2.0, np.nan], [1.0, 2.0, 3.0])
    assert e.value.field == "x"


# ============================================================================
# 4.5 damping by the logarithmic decrement
# ============================================================================

XI, W0 = 0.034, 2 * math.pi * 1.2
WD = W0 * math.sqrt(1 - XI**2)
T_DECAY = np.arange(15000) * 1e-3          # 15 s at 1 kHz
X_DECAY = np.exp(-XI * W0 * T_DECAY) * np.cos(WD * T_DECAY)


def noisy_decay(seed: int) -> np.ndarray:
    # additive white noise, 1 % of the initial amplitude
    return X_DECAY + 0.01 * np.random.default_rng(seed).standard_normal(T_DECAY.size)


def test_log_decrement_recovers_damping_with_noise() -> None:
    r = idf.log_decrement(T_DECAY, noisy_decay(0))
    assert rel(r.xi, XI) < 0.02                       # brief: 2 %
    assert rel(r.damped_frequency, WD) < 0.005        # peak spacing over ~10 periods
    assert rel(r.natural_frequency, W0) < 0.005
    assert r.damped_frequency_hz == pytest.approx(r.damped_frequency / (2 * math.pi))
    assert r.etas.size >= 5                           # peaks above 10 noise stds only
    assert rel(r.noise_std, 0.01) < 0.1               # robust noise estimate
    assert r.xi_approx == pytest.approx(r.eta / (2 * math.pi))


def test_log_decrement_unbiased_over_seeds() -> None:
    # mean over 20 seeds within 1 % (the seed-to-seed spread is ~0.5 %, so the mean's SE is ~0.1 %)
    xs = [idf.log_decrement(T_DECAY, noisy_decay(100 + s)).xi for s in range(20)]
    assert rel(float(np.mean(xs)), XI) < 0.01


def test_log_decrement_negative_peaks_too() -> None:
    r = idf.log_decrement(T_DECAY, noisy_decay(1), use_negative=True)
    assert rel(r.xi, XI) < 0.02
    assert r.trough_values.size > 0 and np.all(r.trough_values < 0)


def test_log_decrement_exact_on_noise_free_signal() -> None:
    # analytic: eta = 2 pi xi / sqrt(1 - xi^2) for every pair (4.7); parabolic refinement error ~1e-5
    r = idf.log_decrement(T_DECAY, X_DECAY, detrend=False)
    assert r.eta == pytest.approx(2 * math.pi * XI / math.sqrt(1 - XI**2), rel=1e-3)
    assert r.xi == pytest.approx(XI, rel=1e-3)
    # (4.8) is the small-damping approximation: xi_approx = xi / sqrt(1 - xi^2)
    assert r.xi_approx == pytest.approx(XI / math.sqrt(1 - XI**2), rel=1e-3)


def test_damping_from_decrement_inverts_4_7() -> None:
    for xi in (0.001, 0.034, 0.3, 0.9):
        eta = 2 * math.pi * xi / math.sqrt(1 - xi**2)
        assert idf.damping_from_decrement(eta) == pytest.approx(xi, rel=1e-12)


def test_log_decrement_bad_inputs() -> None:
    with pytest.raises(ValidationError) as e:    # a single peak: no pair
        t = np.arange(1000) * 1e-3
        idf.log_decrement(t, np.sin(np.pi * t), detrend=False, period=2.0)
    assert e.value.field == "y"
    with pytest.raises(ValidationError) as e:
        idf.log_decrement(T_DECAY, X_DECAY[:-1])
    assert e.value.field == "y"
    with pytest.raises(ValidationError) as e:
        t_bad = T_DECAY.copy()
        t_bad[5] = t_bad[4]
        idf.log_decrement(t_bad, X_DECAY)
    assert e.value.field == "t"
    with pytest.raises(ValidationError) as e:
        idf.log_decrement(T_DECAY, X_DECAY, max_peaks=1)
    assert e.value.field == "max_peaks"
    with pytest.raises(ValidationError) as e:
        idf.log_decrement(T_DECAY, X_DECAY, period=-1.0)
    assert e.value.field == "period"


# ============================================================================
# 4.4 natural frequencies from a swept sine (Figure 4.5)
# ============================================================================

@pytest.fixture(scope="module")
def swept() -> tuple[object, idf.ChirpSignal, idf.SweptSineResult]:
    # 1 -> 50 Hz in 30 s, 0.02 N m (|w_tip| stays under ~51 mm, inside the +-75 mm of the strain-gauge channel),
    # three flexural modes, exact ZOH model at 1 kHz, strain gauge with 10 mV (0.075 mm) noise, seeded
    model = arm_model(n_modes=3)
    chirp = idf.linear_chirp(duration=30.0, dt=1e-3, f0=1.0, f1=50.0, amplitude=0.02)
    sd = model.discrete(1e-3)
    _, y, _ = scipy.signal.dlsim((sd.A, sd.B, sd.C, sd.D, 1e-3), chirp.u)
    w = strain_gauge(noise_std=0.01).measure(y[:, 1], np.random.default_rng(2))
    result = idf.identify_resonances(chirp.u, w, 1000.0, band=(2.0, 45.0), resolution_hz=0.1)
    return model, chirp, result


def test_swept_sine_finds_first_two_modes(swept) -> None:
    model, _, r = swept
    f_model = model.omegas / (2 * math.pi)          # 7.27, 18.22, 42.43 Hz
    peaks = r.peaks
    assert peaks.count >= 2
    assert rel(peaks.f_hz[0], f_model[0]) < 0.02    # brief: first mode within 2 %
    assert rel(peaks.f_hz[1], f_model[1]) < 0.05    # second within 5 % (28 dB weaker, swept past quickly)
    assert peaks.omega == pytest.approx(2 * math.pi * peaks.f_hz)
    assert np.all(peaks.coherence[:2] > 0.9)        # the peaks are real response, not noise
    assert r.response.resolution_hz <= 0.1


def test_h1_estimate_matches_model_frequency_response(swept) -> None:
    # |H1| against the exact transfer function w_tip/tau of the continuous model, 3-30 Hz. A single bin of a
    # 30 s chirp with 0.075 mm noise scatters by up to ~9 % (seeds 0-5), so compare the mean ratio over the
    # +-0.5 Hz around each frequency (11 bins): 3 %. (Noise-free the single-bin error is < 1 %.)
    model, _, r = swept
    sc = model.continuous
    f = r.response.f_hz

    def G(fk: float) -> complex:
        return complex((sc.C[1] @ np.linalg.solve(2j * math.pi * fk * np.eye(sc.n_states) - sc.A, sc.B))[0])

    for fr in (3.0, 5.0, 10.0, 15.0, 25.0, 30.0):
        ks = np.nonzero(np.abs(f - fr) <= 0.5 + 1e-9)[0]
        ratio = np.mean([abs(r.response.H[k]) / abs(G(f[k])) for k in ks])
        assert abs(ratio - 1.0) < 0.03, fr
    k3 = int(np.argmin(np.abs(f - 3.0)))
    assert r.response.H[k3].real < 0     # the tip lags the hub (sign convention of the model)


def test_linear_chirp_signal() -> None:
    ch = idf.linear_chirp(duration=2.0, dt=1e-3, f0=1.0, f1=10.0, amplitude=0.5)
    assert ch.t.size == 2000 and np.max(np.abs(ch.u)) <= 0.5 + 1e-12
    # instantaneous frequency f0 + (f1 - f0) t / T (analytic) from the phase derivative
    phase = np.unwrap(np.angle(scipy.signal.hilbert(ch.u)))
    f_inst = np.gradient(phase, ch.t) / (2 * math.pi)
    mid = slice(500, 1500)
    np.testing.assert_allclose(f_inst[mid], 1.0 + 9.0 * ch.t[mid] / 2.0, rtol=0.05)


def test_swept_sine_bad_inputs() -> None:
    u = np.sin(np.arange(1000) * 0.1)
    with pytest.raises(ValidationError) as e:
        idf.h1_frequency_response(u, u[:-1], 1000.0)
    assert e.value.field == "y"
    with pytest.raises(ValidationError) as e:
        idf.h1_frequency_response(u, u, 1000.0, nperseg=5000)
    assert e.value.field == "nperseg"
    with pytest.raises(ValidationError) as e:
        idf.h1_frequency_response(u, u, 1000.0, resolution_hz=0.1)   # needs 10000-sample segments
    assert e.value.field == "resolution_hz"
    resp = idf.h1_frequency_response(u, u, 1000.0, nperseg=256)
    with pytest.raises(ValidationError) as e:
        idf.find_resonances(resp, band=(45.0, 2.0))
    assert e.value.field == "band"
    with pytest.raises(ValidationError) as e:
        idf.linear_chirp(dt=0.01, f1=50.0)
    assert e.value.field == "f1"


# ============================================================================
# 4.6 Coulomb friction from the equivalent damping of a free hub oscillation
# ============================================================================

TAU_C_TRUE = 0.0055
TAU_C_GRID = np.linspace(0.001, 0.010, 10)


@pytest.fixture(scope="module")
def friction_experiment() -> idf.FreeDecayExperiment:
    # one-mode model, hub free, zero torque, 50 mm initial tip deflection, 1 s at dt = 1 ms
    m = arm_model()
    p = m.params
    return idf.FreeDecayExperiment(m, p.tau_s, p.d, tip_deflection0=0.05, duration=1.0, dt=1e-3,
                                   saturation=TorqueSaturation(p.tau_max))


@pytest.fixture(scope="module")
def friction_measurement(friction_experiment):
    # "measured": the nonlinear simulation with tau_c = 0.0055, integrated 4x finer than the candidate
    # simulations (so the data do not come from the very same discretisation), w_tip through the strain
    # gauge (10 mV = 0.075 mm noise, 16-bit ADC), seeded
    t, w = dataclasses.replace(friction_experiment, substeps=4).deflection(TAU_C_TRUE)
    return t, strain_gauge(noise_std=0.01).measure(w, np.random.default_rng(4))


@pytest.fixture(scope="module")
def friction_result(friction_experiment, friction_measurement) -> idf.CoulombFrictionResult:
    t, w = friction_measurement
    return idf.identify_coulomb_friction(t, w, friction_experiment, TAU_C_GRID)


def test_coulomb_friction_recovered(friction_result) -> None:
    # brief: within 10 % (measured here: ~0.2 %; the same model generated the data)
    assert rel(friction_result.tau_c, TAU_C_TRUE) < 0.10


def test_gamma_is_monotone_and_brackets_the_measurement(friction_result) -> None:
    g = friction_result.gamma
    assert friction_result.increasing and np.all(np.diff(g) > 0)
    assert g[0] < friction_result.varsigma < g[-1]
    # the interpolant passes through the grid and gives varsigma at the estimate
    np.testing.assert_allclose(friction_result.gamma_at(TAU_C_GRID), g, rtol=1e-12)
    assert float(friction_result.gamma_at(friction_result.tau_c)) == pytest.approx(friction_result.varsigma, rel=1e-9)
    # friction adds to the structural damping xi = 0.034 even at the smallest candidate
    assert g[0] > 0.034


def test_equivalent_damping_window_uses_slipping_peaks(friction_result, friction_experiment) -> None:
    m = friction_result.measured
    assert m.peak_times.size == 3 and m.etas.size == 2
    # one free-arm period (7.27 Hz) apart, not the ~1.2 Hz of the stuck hub
    np.testing.assert_allclose(np.diff(m.peak_times), friction_experiment.period, rtol=0.05)
    # with Coulomb friction the decrement grows as the amplitude falls (linear, not exponential, decay)
    assert m.etas[1] > m.etas[0]


def test_friction_bad_inputs(friction_experiment, friction_measurement) -> None:
    t, w = friction_measurement
    with pytest.raises(ValidationError) as e:
        idf.identify_coulomb_friction(t, w, friction_experiment, [0.004, 0.003, 0.005])
    assert e.value.field == "tau_c_grid"
    with pytest.raises(ValidationError) as e:
        idf.identify_coulomb_friction(t, w, friction_experiment, [0.001, 0.002])
    assert e.value.field == "tau_c_grid"
    with pytest.raises(ValidationError) as e:    # the measurement's damping lies above gamma on this grid
        idf.identify_coulomb_friction(t, w, friction_experiment, [0.0005, 0.001, 0.002])
    assert e.value.field == "w"
    with pytest.raises(ValidationError) as e:
        idf.equivalent_damping(t, w, friction_experiment.period, n_peaks=1)
    assert e.value.field == "n_peaks"
    with pytest.raises(ValidationError) as e:
        idf.FreeDecayExperiment(friction_experiment.model, 0.065, 1e-5, tip_deflection0=0.0)
    assert e.value.field == "tip_deflection0"
