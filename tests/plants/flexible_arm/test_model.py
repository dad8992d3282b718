"""State-space model (3.62): structure, sign convention, frequency response, discretisation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from plants.flexible_arm.model import ArmModel, arm_model
from smpc.errors import ValidationError


def test_structure_one_mode(arm1: ArmModel) -> None:
    s = arm1.continuous
    w, sl, g = arm1.omegas[0], arm1.hub_slopes[0], arm1.tip_gains[0]
    A = np.array([[0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0], [0, -w * w, 0, -2 * 0.034 * w]])
    np.testing.assert_allclose(s.A, A, rtol=1e-14)
    np.testing.assert_allclose(s.B[:, 0], [0, 0, 1 / arm1.params.J, sl], rtol=1e-14)
    np.testing.assert_allclose(s.C, [[1, sl, 0, 0], [0, g, 0, 0]], rtol=1e-14)
    np.testing.assert_array_equal(s.F, s.B)
    assert s.state_names == ("alpha", "delta1", "alpha_dot", "delta1_dot")
    assert s.output_names == ("theta_hub", "w_tip")


def test_sign_convention(arm3: ArmModel) -> None:
    """A positive torque step: hub accelerates positively, the tip first deflects negatively."""
    d = arm3.discrete(1e-3)
    x = np.zeros(d.n_states)
    ys = []
    for _ in range(10):
        x = d.A @ x + d.B[:, 0] * 0.1
        ys.append(d.C @ x)
    ys = np.array(ys)
    assert np.all(ys[:, 0] > 0) and np.all(np.diff(ys[:, 0]) > 0)
    assert np.all(ys[:, 1] < 0)


def test_frequency_response_is_the_modal_sum(arm3: ArmModel) -> None:
    """Independent assembly: G_w(s) = sum phi_c phi' / (s^2 + 2 xi w s + w^2);
    G_theta(s) = 1/(J s^2) + sum phi'^2 / (s^2 + 2 xi w s + w^2)."""
    s_ = arm3.continuous
    xi, J = arm3.xi, arm3.J
    for f in [0.3, 5.0, 17.0, 40.0]:
        s = 2j * np.pi * f
        G = s_.C @ np.linalg.solve(s * np.eye(s_.n_states) - s_.A, s_.B)
        den = s**2 + 2 * xi * arm3.omegas * s + arm3.omegas**2
        g_theta = 1 / (J * s**2) + np.sum(arm3.hub_slopes**2 / den)
        g_w = np.sum(arm3.tip_gains * arm3.hub_slopes / den)
        np.testing.assert_allclose(G[:, 0], [g_theta, g_w], rtol=1e-10)


@pytest.mark.parametrize("Ts", [0.03, 0.02, 0.005, 1e-3])
def test_discrete_matches_cont2discrete(arm3: ArmModel, Ts: float) -> None:
    """Exact ZOH equals scipy.signal.cont2discrete('zoh') to 1e-12 (relative to the entry scale)."""
    c = arm3.continuous
    d = arm3.discrete(Ts)
    Ad, Bd, *_ = scipy.signal.cont2discrete((c.A, c.B, c.C, np.zeros((2, 1))), Ts, method="zoh")
    assert np.max(np.abs(d.A - Ad)) < 1e-12 * max(1, np.max(np.abs(Ad)))
    assert np.max(np.abs(d.B - Bd)) < 1e-12 * max(1, np.max(np.abs(Bd)))
    # and Ad is the matrix exponential itself
    assert np.max(np.abs(d.A - scipy.linalg.expm(c.A * Ts))) < 1e-12 * max(1, np.max(np.abs(Ad)))


def test_rigid_mode_discretisation_closed_form(arm1: ArmModel) -> None:
    """The rigid mode is a double integrator: B_d[alpha] = Ts^2/(2J), B_d[alpha'] = Ts/J."""
    Ts = 0.03
    d = arm1.discrete(Ts)
    assert d.B[0, 0] == pytest.approx(Ts**2 / (2 * arm1.J), rel=1e-12)
    assert d.B[2, 0] == pytest.approx(Ts / arm1.J, rel=1e-12)


def test_integral_state(arm1: ArmModel) -> None:
    aug = arm1.with_integral()
    assert aug.system.n_states == 5 and aug.system.state_names[-1] == "int_e_theta"
    np.testing.assert_allclose(aug.system.A[4, :4], -arm1.continuous.C[0])
    d = arm1.with_integral(0.03)
    assert d.system.Ts == 0.03 and d.ref_matrix[4, 0] == pytest.approx(0.03)


def test_offsets_inertia_choice(default_params) -> None:  # noqa: ANN001
    m = ArmModel(default_params, 1, inertia="offsets")
    assert m.J == pytest.approx(default_params.J_with_offsets)
    assert m.continuous.metadata["J_source"] == "offsets"
    with pytest.raises(ValidationError, match="^inertia"):
        ArmModel(default_params, 1, inertia="other")  # type: ignore[arg-type]


def test_bad_arguments() -> None:
    with pytest.raises(ValidationError, match="^n_modes"):
        arm_model(n_modes=0)
    with pytest.raises(ValidationError, match="^xi"):
        arm_model(xi=-0.1)


def test_to_control(arm1: ArmModel) -> None:
    control = pytest.importorskip("control")
    cs = arm1.discrete(0.03).to_control()
    assert isinstance(cs, control.StateSpace) and cs.dt == pytest.approx(0.03)
