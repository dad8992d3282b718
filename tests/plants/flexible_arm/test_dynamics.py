"""Nonlinear arm: RK4 against the exact linear solution, friction regimes, saturation."""

from __future__ import annotations

import numpy as np
import pytest

from plants.flexible_arm.actuator import TorqueSaturation
from plants.flexible_arm.dynamics import ArmDynamics, simulate_open_loop
from plants.flexible_arm.friction import KarnoppFriction
from plants.flexible_arm.model import ArmModel
from smpc.errors import ValidationError


def test_linear_part_matches_exact_discretisation(arm3: ArmModel, rng: np.random.Generator) -> None:
    """No friction, no saturation: RK4 converges to the exact ZOH model at 4th order.

    The error is below 1e-7 (relative) with h = 1e-4 s and falls by 2^4 = 16 (12..20)
    when h is halved, the signature of a correct RK4 on the linear part.
    """
    dyn = ArmDynamics(arm3)
    tau = rng.uniform(-0.1, 0.1, 200)
    d = arm3.discrete(1e-3)
    x = np.zeros(8)
    for k in range(200):
        x = d.A @ x + d.B[:, 0] * tau[k]
    errs = []
    for sub in (5, 10):
        tr = simulate_open_loop(dyn, np.zeros(8), tau, 1e-3, substeps=sub)
        scale = np.max(np.abs(tr.x), axis=0)
        errs.append(np.max(np.abs(tr.x[-1] - x) / scale))
    assert errs[1] < 1e-7
    assert 12 < errs[0] / errs[1] < 20


def test_stiction_holds_the_hub(arm1: ArmModel) -> None:
    """A torque below tau_s from rest does not move the hub (Karnopp stick)."""
    dyn = ArmDynamics(arm1, KarnoppFriction(0.065, 0.0055, 1e-3))
    tr = simulate_open_loop(dyn, np.zeros(4), np.full(500, 0.04), 1e-3)
    vel = np.array([dyn.hub_velocity(x) for x in tr.x])
    assert np.max(np.abs(vel)) < 1e-3
    assert np.max(np.abs(tr.y[:, 0])) < 1e-5


def test_slip_obeys_momentum_balance(arm1: ArmModel) -> None:
    """Always slipping forward: J alpha'(T) = (tau - tau_c) T (rigid-body momentum, (3.59))."""
    fr = KarnoppFriction(0.065, 0.0055, 1e-3)
    dyn = ArmDynamics(arm1, fr)
    x0 = np.array([0.0, 0.0, 10.0, 0.0])  # already moving at 10 rad/s
    T, tau = 0.5, 0.1
    tr = simulate_open_loop(dyn, x0, np.full(500, tau), T / 500)
    vel = np.array([dyn.hub_velocity(x) for x in tr.x])
    assert np.all(vel > fr.d)
    assert arm1.J * (tr.x[-1, 2] - 10.0) == pytest.approx((tau - fr.tau_c) * T, rel=1e-9)
    np.testing.assert_allclose(tr.tau_friction, fr.tau_c)


def test_saturation_limits_applied_torque(arm1: ArmModel) -> None:
    sat = TorqueSaturation(0.214)
    dyn = ArmDynamics(arm1, None, sat)
    tr = simulate_open_loop(dyn, np.zeros(4), np.full(100, 1.0), 1e-3)
    np.testing.assert_allclose(tr.tau_applied, 0.214)
    assert arm1.J * tr.x[-1, 2] == pytest.approx(0.214 * 0.1, rel=1e-9)


def test_bad_inputs(arm1: ArmModel) -> None:
    dyn = ArmDynamics(arm1)
    with pytest.raises(ValidationError, match="^x0"):
        simulate_open_loop(dyn, np.zeros(3), np.zeros(5), 1e-3)
    with pytest.raises(ValidationError, match="^torque"):
        simulate_open_loop(dyn, np.zeros(4), [0.0, np.nan], 1e-3)
    with pytest.raises(ValidationError, match="^dt"):
        simulate_open_loop(dyn, np.zeros(4), np.zeros(5), -1.0)
