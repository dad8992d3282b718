"""Sampled-data loop: exactness on a linear plant, computation delay, inter-sample grid, statuses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.simulation import LinearPlant, simulate
from smpc.systems import LTISystem, zoh_discretize


@dataclass
class Gain:
    """u = -K x (test controller)."""

    K: np.ndarray
    Ts: float
    n_inputs: int = 1
    fail_at: int | None = None
    k: int = 0

    def reset(self) -> None:
        self.k = 0

    def step(self, x, ref=None):  # noqa: ANN001, ANN201
        self.k += 1
        if self.fail_at is not None and self.k == self.fail_at:
            return StepResult(np.array([np.nan]), SolverStatus.INFEASIBLE)
        return StepResult(-self.K @ x, SolverStatus.NOT_APPLICABLE)


def _plant() -> LinearPlant:
    A = np.array([[0.0, 1.0], [-4.0, -0.4]])
    return LinearPlant(LTISystem(A, [[0.0], [1.0]], F=[[0.0], [1.0]]))


def test_matches_discrete_recursion() -> None:
    """No delay: the loop equals x+ = Ad x + Bd u_k exactly (1e-12)."""
    plant = _plant()
    ctrl = Gain(np.array([[1.5, 0.8]]), 0.05)
    res = simulate(plant, ctrl, duration=2.0, x0=[1.0, 0.0], feedback="true_state", fine_steps=7)
    Ad, (Bd,) = zoh_discretize(plant.system.A, [plant.system.B], 0.05)
    x = np.array([1.0, 0.0])
    for k in range(40):
        np.testing.assert_allclose(res.x_hat[k], x, atol=1e-12)
        x = Ad @ x + Bd @ (-ctrl.K @ x)
    assert res.t_fine.size == 40 * 7 + 1
    idx = res.sample_indices_in_fine()
    np.testing.assert_allclose(res.y_fine[idx], res.y_true, atol=1e-12)


def test_computation_delay_splits_the_hold() -> None:
    """A delay of 0.4 Ts: over each sample the old command acts for 0.4 Ts, the new one for 0.6 Ts."""
    plant = _plant()
    Ts, d = 0.05, 0.02
    ctrl = Gain(np.array([[1.5, 0.8]]), Ts)
    res = simulate(plant, ctrl, duration=1.0, x0=[1.0, 0.0], feedback="true_state", computation_delay=d)
    A, B = plant.system.A, plant.system.B
    A1, (B1,) = zoh_discretize(A, [B], d)
    A2, (B2,) = zoh_discretize(A, [B], Ts - d)
    x, u_old = np.array([1.0, 0.0]), np.zeros(1)
    for k in range(20):
        np.testing.assert_allclose(res.x_hat[k], x, atol=1e-12)
        u = -ctrl.K @ x
        x = A2 @ (A1 @ x + B1 @ u_old) + B2 @ u
        u_old = u


def test_disturbance_enters_through_F() -> None:
    plant = _plant()
    ctrl = Gain(np.zeros((1, 2)), 0.1)
    w = np.full((10, 1), 0.3)
    res = simulate(plant, ctrl, duration=1.0, feedback="true_state", disturbance=w)
    Ad, (Fd,) = zoh_discretize(plant.system.A, [plant.system.F], 0.1)
    x = np.zeros(2)
    for _ in range(10):
        x = Ad @ x + Fd[:, 0] * 0.3
    np.testing.assert_allclose(res.x_fine[-1], x, atol=1e-12)


def test_infeasible_step_is_recorded_and_held() -> None:
    plant = _plant()
    ctrl = Gain(np.array([[1.0, 1.0]]), 0.1, fail_at=3)
    res = simulate(plant, ctrl, duration=1.0, x0=[1.0, 0.0], feedback="true_state")
    assert res.status[2] is SolverStatus.INFEASIBLE
    assert res.u[2, 0] == res.u[1, 0]  # held, never NaN
    assert np.all(np.isfinite(res.u))


def test_seed_reproducible_noise() -> None:
    sysc = LTISystem(np.array([[0.0, 1.0], [-4.0, -0.4]]), [[0.0], [1.0]])
    ctrl = Gain(np.zeros((1, 2)), 0.1)
    r1 = simulate(LinearPlant(sysc, [0.1, 0.1]), ctrl, duration=1.0, x0=[1, 0], seed=7)
    r2 = simulate(LinearPlant(sysc, [0.1, 0.1]), ctrl, duration=1.0, x0=[1, 0], seed=7)
    r3 = simulate(LinearPlant(sysc, [0.1, 0.1]), ctrl, duration=1.0, x0=[1, 0], seed=8)
    np.testing.assert_array_equal(r1.y_meas, r2.y_meas)
    assert not np.allclose(r1.y_meas, r3.y_meas)
    assert r1.metadata["seed"] == 7


def test_bad_arguments() -> None:
    plant = _plant()
    ctrl = Gain(np.zeros((1, 2)), 0.1)
    with pytest.raises(ValidationError, match="^duration"):
        simulate(plant, ctrl, duration=0.01)
    with pytest.raises(ValidationError, match="^feedback"):
        simulate(plant, ctrl, duration=1.0, feedback="magic")
    with pytest.raises(ValidationError, match="^computation_delay"):
        simulate(plant, ctrl, duration=1.0, computation_delay=-1)
    with pytest.raises(ValidationError, match="^disturbance"):
        simulate(plant, ctrl, duration=1.0, disturbance=np.zeros((3, 1)))
