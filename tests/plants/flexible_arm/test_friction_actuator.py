"""Karnopp (3.61) and Stribeck friction; torque saturation."""

from __future__ import annotations

import numpy as np
import pytest

from plants.flexible_arm.actuator import TorqueSaturation, drive_torque_limit
from plants.flexible_arm.friction import FrictionModel, KarnoppFriction, StribeckFriction
from smpc.errors import ValidationError

K = KarnoppFriction(tau_s=0.065, tau_c=0.0055, d=1e-3)


def test_karnopp_regimes() -> None:
    # slipping: Coulomb torque opposing... in the direction of motion (friction is subtracted from tau)
    assert K.torque(0.5, 0.2) == pytest.approx(0.0055)
    assert K.torque(-0.5, 0.2) == pytest.approx(-0.0055)
    # at rest, below breakaway: friction balances the holding torque exactly (stick)
    assert K.torque(0.0, 0.03) == pytest.approx(0.03)
    assert K.torque(5e-4, -0.03) == pytest.approx(-0.03)
    # at rest, above breakaway: saturated at tau_s
    assert K.torque(0.0, 0.2) == pytest.approx(0.065)
    assert K.torque(0.0, -0.2) == pytest.approx(-0.065)
    np.testing.assert_allclose(K.torque(np.array([0.5, 0.0]), np.array([0.0, 0.01])), [0.0055, 0.01])
    assert isinstance(K, FrictionModel)


def test_stribeck_limits() -> None:
    s = StribeckFriction(0.065, 0.0055, 1e-3, v_s=0.05, delta=2.0, sigma=0.01)
    # just outside the dead zone the slip torque is near tau_s, far away it tends to tau_c + sigma v
    assert s.slip_torque(1.001e-3) == pytest.approx(0.065, rel=1e-3)
    assert s.slip_torque(10.0) == pytest.approx(0.0055 + 0.1, rel=1e-9)
    assert s.slip_torque(-10.0) == pytest.approx(-(0.0055 + 0.1), rel=1e-9)
    # at v = v_s the excess has decayed by e^-1
    assert s.slip_torque(0.05) == pytest.approx(0.0055 + (0.065 - 0.0055) / np.e + 0.0005, rel=1e-12)
    assert s.torque(0.0, 0.02) == pytest.approx(0.02)


def test_friction_validation() -> None:
    with pytest.raises(ValidationError, match="^tau_c"):
        KarnoppFriction(0.01, 0.02, 1e-3)
    with pytest.raises(ValidationError, match="^d"):
        KarnoppFriction(0.065, 0.0055, 0.0)
    with pytest.raises(ValidationError, match="^v_s"):
        StribeckFriction(0.065, 0.0055, 1e-3, v_s=-1)


def test_saturation() -> None:
    sat = TorqueSaturation(drive_torque_limit())
    assert sat.tau_max == pytest.approx(0.0611 * 3.51)
    np.testing.assert_allclose(sat.apply([-1.0, 0.1, 1.0]), [-sat.tau_max, 0.1, sat.tau_max])
    np.testing.assert_array_equal(sat.is_saturated([-1.0, 0.1, 1.0]), [True, False, True])
    asym = TorqueSaturation(0.2, -0.1)
    assert asym.apply(-0.5) == -0.1
    with pytest.raises(ValidationError, match="^tau_max"):
        TorqueSaturation(0.0)
    with pytest.raises(ValidationError, match="^tau_min"):
        TorqueSaturation(0.2, 0.1)
