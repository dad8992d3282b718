"""Controller factories and study builders used by the Monte Carlo tests (importable by spawned workers)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from smpc.lqr import LQRController
from smpc.montecarlo import Study, study_from_dict
from smpc.montecarlo.builtins import weight_matrix

ARM_CONSTRAINTS = [
    {"name": "chi1", "signal": "state", "index": 0, "lower": -3.141592653589793, "upper": 0.5236, "p": 0.6},
    {"name": "chi2", "signal": "state", "index": 1, "lower": -0.0021, "upper": 0.0021, "p": 0.6},
    {"name": "chi4", "signal": "state", "index": 3, "lower": -0.02, "upper": 0.02, "p": 0.6},
    {"name": "tau", "signal": "input", "index": 0, "lower": -0.124, "upper": 0.124, "p": 0.6},
]


class WrappedLQR:
    """An LQR that is *not* recognised as a fixed law (so it runs in the plain loop), with run hooks."""

    fail_run: int | None = None
    fail_step: int = 5
    panic: bool = False
    sleep_s: float = 0.0

    def __init__(self, inner: LQRController) -> None:
        self.inner = inner
        self.Ts = inner.Ts
        self.n_inputs = inner.n_inputs
        self._fail = False
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def begin_run(self, index: int, seed: Any) -> None:
        self._fail = index == self.fail_run
        if self.sleep_s:
            time.sleep(self.sleep_s)

    def step(self, x: np.ndarray, ref: np.ndarray | None = None) -> Any:
        self._k += 1
        if self._fail and self._k > self.fail_step:
            if self.panic:  # as pyo3's PanicException: a BaseException, not an Exception
                raise FakePanic("injected panic: Eigval error: Eigen(1)")
            raise RuntimeError("injected solver failure")
        return self.inner.step(x, ref)


def _lqr(params: dict[str, Any], system: Any) -> LQRController:
    return LQRController(system, weight_matrix("Q", params["Q"], system.n_states),
                         weight_matrix("R", params["R"], system.n_inputs),
                         u_min=params.get("u_min"), u_max=params.get("u_max"))


class FakePanic(BaseException):
    """Stands in for ``pyo3_runtime.PanicException`` (derives from BaseException)."""


def failing_lqr(params: dict[str, Any], system: Any, study: Study) -> WrappedLQR:
    """LQR whose run ``params['fail_run']`` raises at step 6 (a BaseException when ``params['panic']``)."""
    c = WrappedLQR(_lqr(params, system))
    c.fail_run = int(params["fail_run"])
    c.panic = bool(params.get("panic", False))
    return c


def slow_lqr(params: dict[str, Any], system: Any, study: Study) -> WrappedLQR:
    """LQR that sleeps ``params['sleep_s']`` before each run (to interrupt a study in the middle)."""
    c = WrappedLQR(_lqr(params, system))
    c.sleep_s = float(params["sleep_s"])
    return c


def arm_study(*, runs: int = 8, steps: int = 60, controllers: list[dict[str, Any]] | None = None,
              estimator: str = "kalman", seed: int = 12345, name: str = "t_arm") -> Study:
    """The arm setting of the shipped studies, small."""
    est: dict[str, Any] = ({"kind": "kalman", "process_noise": "disturbance", "Qn": [4e-4], "Rn": [2.5e-7, 4e-8]}
                           if estimator == "kalman" else {"kind": estimator})
    ctrls = controllers or [{"name": "lqr", "kind": "lqr",
                             "params": {"Q": [50, 1, 1, 1], "R": [100], "u_min": -0.214, "u_max": 0.214}}]
    return study_from_dict({
        "name": name, "runs": runs, "seed": seed, "Ts": 0.02, "steps": steps, "reference": [0, 0, 0, 0],
        "plant": {"kind": "experiments.studies:flexible_arm_plant", "n_modes": 1},
        "initial_state": {"kind": "gaussian", "mean": [-1.5707963267948966, 0, 0, 0], "std": [0.0087, 0, 0, 0]},
        "process_noise": {"kind": "gaussian", "variance": [4e-4]},
        "measurement_noise": {"kind": "gaussian", "std": [5e-4, 2e-4]},
        "estimator": est,
        "constraints": ARM_CONSTRAINTS,
        "controllers": ctrls,
        "metrics": {"cost_Q": [50, 1, 1, 1], "cost_R": [100]},
    })
