"""Characteristic equation (3.36), mode shapes and their properties.

Independent checks: the thesis's numbers (Section 4.4, Tables 5.2-5.5), the
closed-form clamped-free / pinned-free limits, and a finite-element model of
the same beam (Hermite cubic elements) that finds the eigenvalues without any
root bracketing, so a missed or duplicated root would show.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from plants.flexible_arm.modes import (
    BeamBoundary,
    angular_momentum_residual,
    characteristic_determinant,
    characteristic_function,
    characteristic_roots,
    characteristic_values,
    clamped_free_roots,
    compute_modes,
    modal_mass,
    modal_stiffness,
    pinned_free_roots,
)
from plants.flexible_arm.params import ArmParameters, get_parameters


def fe_frequencies(bc: BeamBoundary, n_el: int = 80) -> np.ndarray:
    """Natural frequencies [rad/s] of the flexural modes from an Euler-Bernoulli FE model.

    Beam pinned at x = 0 (w = 0) with a rotary inertia J0 on the root slope (clamped
    when J0 = inf), tip mass Mp and rotary inertia Jp. The zero eigenvalue of the
    rigid rotation (pinned hub) is dropped.
    """
    h = bc.L / n_el
    k = bc.EI / h**3 * np.array([[12, 6 * h, -12, 6 * h], [6 * h, 4 * h * h, -6 * h, 2 * h * h],
                                 [-12, -6 * h, 12, -6 * h], [6 * h, 2 * h * h, -6 * h, 4 * h * h]])
    m = bc.rho * h / 420 * np.array([[156, 22 * h, 54, -13 * h], [22 * h, 4 * h * h, 13 * h, -3 * h * h],
                                     [54, 13 * h, 156, -22 * h], [-13 * h, -3 * h * h, -22 * h, 4 * h * h]])
    nd = 2 * (n_el + 1)
    K = np.zeros((nd, nd))
    M = np.zeros((nd, nd))
    for e in range(n_el):
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += k
        M[s, s] += m
    M[-2, -2] += bc.Mp
    M[-1, -1] += bc.Jp
    if math.isinf(bc.J0):
        keep = np.arange(2, nd)
    else:
        M[1, 1] += bc.J0
        keep = np.arange(1, nd)
    w2 = scipy.linalg.eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True)
    w = np.sqrt(np.clip(w2, 0, None))
    return w[1:] if not math.isinf(bc.J0) else w


def test_thesis_frequencies(default_params: ArmParameters) -> None:
    """Section 4.4: 45.65, 114.47, 266.47 rad/s (7.26, 18.21, 42.41 Hz), within 0.5 %."""
    modes = compute_modes(BeamBoundary.from_params(default_params), 3)
    np.testing.assert_allclose([m.omega for m in modes], [45.65, 114.47, 266.47], rtol=5e-3)
    np.testing.assert_allclose([m.frequency_hz for m in modes], [7.26, 18.21, 42.41], rtol=5e-3)
    # REFERENCE.md's independent check with the same set: 45.67, 114.47, 266.59
    np.testing.assert_allclose([m.omega for m in modes], [45.67, 114.47, 266.59], atol=0.006)


def test_thesis_modal_gains(default_params: ArmParameters) -> None:
    """|phi'_p1(0)| = 35.84, |phi_c1(L)| = 14.33 with opposite signs; mode 2: 17.81, 6.88 (0.5 %)."""
    m1, m2 = compute_modes(BeamBoundary.from_params(default_params), 2)
    assert m1.slope_at_hub == pytest.approx(35.84, rel=5e-3)
    assert m1.tip_deflection_gain == pytest.approx(-14.33, rel=5e-3)
    assert m2.slope_at_hub == pytest.approx(17.81, rel=5e-3)
    assert m2.tip_deflection_gain == pytest.approx(-6.88, rel=5e-3)
    # the constraint pairs of Tables 5.2/5.4/5.5: |chi2| <= 0.002/0.003/0.004 <-> |w(L)| <= 28/43/57 mm
    for chi2, wmm in [(0.002, 28), (0.003, 43), (0.004, 57)]:
        assert abs(m1.tip_deflection_gain) * chi2 * 1e3 == pytest.approx(wmm, abs=0.7)


def test_table_4_11_first_frequency() -> None:
    """REFERENCE.md: with Table 4.11's J0 and Jp the first frequency is 30.5 rad/s, not 45.65."""
    m = compute_modes(BeamBoundary.from_params(get_parameters("table_4_11")), 1)[0]
    assert m.omega == pytest.approx(30.5, abs=0.1)


def test_clamped_hub_frequency(default_params: ArmParameters) -> None:
    """Section 4.5: with the motor clamped the arm oscillates at about 1 Hz; REFERENCE: 1.2 Hz +- 0.1."""
    p = default_params
    m = compute_modes(BeamBoundary(p.L, p.rho, p.EI, math.inf, p.Mp, p.Jp), 1)[0]
    assert abs(m.frequency_hz - 1.2) <= 0.1
    # Rayleigh estimate with the static tip-load shape: k = 3EI/L^3, m = Mp + 33/140 rho L
    k = 3 * p.EI / p.L**3
    m_eff = p.Mp + 33 / 140 * p.rho * p.L
    assert m.omega == pytest.approx(math.sqrt(k / m_eff), rel=0.02)


def test_orthonormality_and_stiffness(arm3) -> None:  # noqa: ANN001
    """Mass-weighted inner products are the identity (1e-6); EI int phi_i'' phi_j'' = w_i^2 delta_ij."""
    modes = compute_modes(BeamBoundary.from_params(arm3.params), 6)
    G = np.array([[modal_mass(a, b) for b in modes] for a in modes])
    assert np.max(np.abs(G - np.eye(6))) < 1e-6
    K = np.array([[modal_stiffness(a, b) for b in modes] for a in modes])
    w2 = np.array([m.omega**2 for m in modes])
    assert np.max(np.abs(K - np.diag(w2)) / w2[:, None]) < 1e-6


def test_angular_momentum_condition(default_params: ArmParameters) -> None:
    """(3.57): rho int x phi + J0 phi'(0) + Mp L phi(L) + Jp phi'(L) = 0 within 1e-9."""
    for m in compute_modes(BeamBoundary.from_params(default_params), 6):
        assert abs(angular_momentum_residual(m)) < 1e-9


def test_boundary_conditions_hold(default_params: ArmParameters) -> None:
    """Each computed shape satisfies the four boundary conditions of (3.53) with F = 0."""
    p = default_params
    for m in compute_modes(BeamBoundary.from_params(p), 4):
        w2 = m.omega**2
        d = m.derivative
        scale = p.EI * abs(float(d(0.0, 2))) + p.J0 * w2 * abs(m.slope_at_hub) + 1.0
        assert abs(float(d(0.0, 0))) < 1e-10
        assert abs(p.EI * float(d(0.0, 2)) + p.J0 * w2 * float(d(0.0, 1))) < 1e-9 * scale
        assert abs(p.EI * float(d(p.L, 2)) - p.Jp * w2 * float(d(p.L, 1))) < 1e-9 * scale
        assert abs(p.EI * float(d(p.L, 3)) + p.Mp * w2 * float(d(p.L, 0))) < 1e-9 * scale * m.beta


def test_thesis_coefficients_reproduce_the_shape(default_params: ArmParameters) -> None:
    m = compute_modes(BeamBoundary.from_params(default_params), 2)[1]
    A, B, C, D = m.thesis_coefficients
    x = np.linspace(0, default_params.L, 7)
    b = m.beta
    direct = A * np.sin(b * x) + B * np.cos(b * x) + C * np.sinh(b * x) + D * np.cosh(b * x)
    np.testing.assert_allclose(direct, m(x), atol=1e-9)


def test_scaled_function_has_the_sign_of_3_36(default_params: ArmParameters) -> None:
    """The bounded-basis function equals (3.36) times a positive factor: same sign everywhere."""
    bc = BeamBoundary.from_params(default_params)
    for lam in np.linspace(0.3, 12.0, 157):
        a, b = characteristic_function(lam, bc), characteristic_determinant(lam, bc)
        if abs(a) > 1e-9:
            assert np.sign(a) == np.sign(b)


@pytest.mark.parametrize("J0,closed_form", [(math.inf, clamped_free_roots), (0.0, pinned_free_roots)])
def test_limits_match_closed_forms(J0: float, closed_form) -> None:  # noqa: ANN001
    """J0 -> inf: 1 + cos cosh = 0 (clamped-free); J0 -> 0: tan = tanh (pinned-free); Mp = Jp = 0."""
    bc = BeamBoundary(1.0, 1.0, 1.0, J0, 0.0, 0.0)
    np.testing.assert_allclose(characteristic_roots(bc, 6), closed_form(6), rtol=1e-12)
    # textbook values
    ref = [1.875104, 4.694091, 7.854757] if math.isinf(J0) else [3.926602, 7.068583, 10.210176]
    np.testing.assert_allclose(closed_form(3), ref, atol=1e-6)


def test_limits_are_continuous(default_params: ArmParameters) -> None:
    """A very large / very small finite J0 approaches the clamped / pinned roots."""
    p = default_params
    big = characteristic_roots(BeamBoundary(p.L, p.rho, p.EI, 1e6, 0, 0), 3)
    small = characteristic_roots(BeamBoundary(p.L, p.rho, p.EI, 1e-12, 0, 0), 3)
    np.testing.assert_allclose(big, clamped_free_roots(3), rtol=1e-6)
    np.testing.assert_allclose(small, pinned_free_roots(3), rtol=1e-6)


@pytest.mark.parametrize("name", ["default", "table_4_11"])
def test_against_finite_elements(name: str) -> None:
    """First 6 frequencies agree with an 80-element FE model (FE converges like h^4: 1e-5 here)."""
    bc = BeamBoundary.from_params(get_parameters(name))
    w = [m.omega for m in compute_modes(bc, 6)]
    np.testing.assert_allclose(w, fe_frequencies(bc)[:6], rtol=1e-5)


@settings(max_examples=25, deadline=None)
@given(
    j0=st.one_of(st.floats(0.0, 1.0), st.just(math.inf)),
    mp=st.floats(0.0, 5.0),
    jp=st.floats(0.0, 0.05),
)
def test_no_missed_or_duplicated_roots(j0: float, mp: float, jp: float) -> None:
    """Property: for any inertia ratios the bracketed roots are the FE eigenvalues, ascending, none missing."""
    bc = BeamBoundary(0.387, 0.09, 6.4081e9 * 2.95e-11, j0, mp, jp)
    lams = characteristic_roots(bc, 5)
    assert np.all(np.diff(lams) > 1e-3)
    w = np.array([bc.omega(x) for x in lams])
    np.testing.assert_allclose(w, fe_frequencies(bc, 60)[:5], rtol=5e-5)


def test_mode_sign_convention(default_params: ArmParameters) -> None:
    for m in compute_modes(BeamBoundary.from_params(default_params), 4):
        assert m.slope_at_hub > 0


@settings(max_examples=40, deadline=None)
@given(j0=st.floats(0.0, 20.0), mp=st.floats(0.0, 5.0), jp=st.floats(0.0, 5.0), clamped=st.booleans())
def test_batched_characteristic_values_equal_the_scalar_function(j0: float, mp: float, jp: float,
                                                                 clamped: bool) -> None:
    # reason: the root search reads the signs of the grid's values from the batched form; it must be the scalar
    # function's rows and determinant (rows scaled to O(1): equal to 1e-12 absolute, rounding of a 4 x 4 LU), over
    # hub inertias from none to 20 x the beam's (or clamped), payload mass and inertia up to 5 x
    from plants.flexible_arm.params import get_parameters

    bc0 = BeamBoundary.from_params(get_parameters())
    rl3 = bc0.rho * bc0.L ** 3
    bc = BeamBoundary(bc0.L, bc0.rho, bc0.EI, math.inf if clamped else j0 * rl3, mp * bc0.rho * bc0.L, jp * rl3)
    grid = np.arange(5e-3, 4 * math.pi, 0.01)
    scalar = np.array([characteristic_function(x, bc) for x in grid])
    batched = characteristic_values(grid, bc)
    assert batched.shape == grid.shape
    assert np.max(np.abs(batched - scalar)) <= 1e-12
