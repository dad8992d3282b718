"""IntegralAction: exact propagation of the integral state and offset rejection."""

from __future__ import annotations

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.integral import IntegralAction
from smpc.lqr import LQRController
from smpc.simulation import LinearPlant, simulate
from smpc.systems import LTISystem, augment_integral


def _plant() -> LTISystem:
    # a damped double integrator with a disturbance entering like the input
    return LTISystem([[0.0, 1.0], [0.0, -0.5]], [[0.0], [1.0]], [[1.0, 0.0]], F=[[0.0], [1.0]])


def test_integral_removes_a_constant_disturbance_offset() -> None:
    """With a constant input disturbance a plain LQR leaves an offset d/K1; with integral action
    the output converges to the reference (type-1 loop)."""
    sysc = _plant()
    Ts = 0.05
    aug = augment_integral(sysc.discretize(Ts), 0)
    ctrl = IntegralAction(LQRController(aug.system, np.diag([10.0, 1.0, 5.0]), [[0.1]]), aug)
    plain = LQRController(sysc.discretize(Ts), np.diag([10.0, 1.0]), [[0.1]])
    ref = np.array([1.0, 0.0])
    w = np.full((800, 1), 0.3)
    r_int = simulate(LinearPlant(sysc), ctrl, duration=40.0, feedback="true_state", reference=ref, disturbance=w)
    r_plain = simulate(LinearPlant(sysc), plain, duration=40.0, feedback="true_state", reference=ref, disturbance=w)
    e_int = np.abs(r_int.y_true[:, 0] - 1.0)
    e_plain = abs(r_plain.y_true[-1, 0] - 1.0)
    assert e_plain > 0.01
    assert e_int[-1] < 1e-9  # type-1 loop: the error decays to zero (slowest pole 0.964 per sample)


def test_integral_state_follows_the_augmented_model() -> None:
    """The wrapper's z is the design model's accumulator z+ = z + Ts (r - C x) (1e-12):
    simulating the discrete augmented model with the wrapper's inputs reproduces z."""
    sysc = _plant()
    Ts = 0.1
    aug = augment_integral(sysc.discretize(Ts), 0)
    ctrl = IntegralAction(LQRController(aug.system, np.diag([10.0, 1.0, 5.0]), [[0.1]]), aug)
    ctrl.reset()
    xa = np.array([0.2, 0.0, 0.0])
    ref = np.array([1.0, 0.0])
    for _ in range(30):
        u = ctrl.step(xa[:2], ref).u
        xa = aug.system.A @ xa + aug.system.B @ u + aug.ref_matrix[:, 0] * 1.0
        assert ctrl.z == pytest.approx(xa[2], abs=1e-12)


def test_checks() -> None:
    sysc = _plant()
    aug = augment_integral(sysc, 0)
    with pytest.raises(ValidationError, match="^augmentation"):
        IntegralAction(LQRController(aug.discretize(0.1).system, np.eye(3), [[1.0]]), aug)
    d = aug.discretize(0.1)
    with pytest.raises(ValidationError, match="^x"):
        IntegralAction(LQRController(d.system, np.eye(3), [[1.0]]), d).step(np.zeros(3))
