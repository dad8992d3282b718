"""Picklable primary factories for the process-worker tests (a ``spawn`` child imports this module)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from smpc.controllers import SolverStatus, StepResult


class _Zero:
    """Answers zero torque with status OPTIMAL and exit code 0 (a primary whose answer costs nothing)."""

    n_inputs = 1

    def reset(self) -> None:
        pass

    def step(self, x: Any, ref: Any = None) -> StepResult:
        return StepResult(np.zeros(1), SolverStatus.OPTIMAL, 0.0, 0)


@dataclass(frozen=True)
class ZeroPrimary:
    """Factory of :class:`_Zero` (the inner controller of an injected slow primary)."""

    def __call__(self) -> _Zero:
        return _Zero()


class _Dying:
    """Answers zero torque, then ends its own process at step ``die_at`` (a crashed primary)."""

    n_inputs = 1

    def __init__(self, die_at: int) -> None:
        self.die_at, self.calls = die_at, 0

    def reset(self) -> None:
        pass

    def step(self, x: Any, ref: Any = None) -> StepResult:
        self.calls += 1
        if self.calls >= self.die_at:
            os._exit(3)
        return StepResult(np.zeros(1), SolverStatus.OPTIMAL, 0.0, 0)


@dataclass(frozen=True)
class DyingPrimary:
    """Factory of :class:`_Dying`."""

    die_at: int = 5

    def __call__(self) -> _Dying:
        return _Dying(self.die_at)


@dataclass(frozen=True)
class FailingFactory:
    """A factory that raises while building (the loop must report it, naming the error)."""

    def __call__(self) -> Any:
        raise RuntimeError("injected construction failure")


class FakePanic(BaseException):
    """As pyo3's PanicException (a Rust solver's panic): a BaseException, which ``except Exception`` misses."""


class _Panicking:
    """Answers zero torque, then panics at every step from ``panic_at`` on (a solver that keeps failing)."""

    n_inputs = 1

    def __init__(self, panic_at: int) -> None:
        self.panic_at, self.calls = panic_at, 0

    def reset(self) -> None:
        pass

    def step(self, x: Any, ref: Any = None) -> StepResult:
        self.calls += 1
        if self.calls >= self.panic_at:
            raise FakePanic("Eigval error: Eigen(1)")
        return StepResult(np.zeros(1), SolverStatus.OPTIMAL, 0.0, 0)


@dataclass(frozen=True)
class PanickingPrimary:
    """Factory of :class:`_Panicking`."""

    panic_at: int = 5

    def __call__(self) -> _Panicking:
        return _Panicking(self.panic_at)
