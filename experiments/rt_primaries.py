"""Picklable factories of primary controllers for the process worker of :func:`rt.loop.run_loop`.

With ``primary_worker="process"`` the primary is *built inside* a child process (an SDP problem
compiled by cvxpy is not picklable), so :func:`rt.loop.run_loop` is given a factory: a
picklable zero-argument callable that returns the controller. The factories here are frozen
dataclasses (picklable by value, importable by a ``spawn`` child):

- :class:`Chapter6SDP`: the chapter 6 :class:`smpc.stochastic.StochasticMPC` (Problem P4 via
  Algorithm 1) of :func:`experiments.chapter6.build_controllers`, with one untimed warm-up solve
  (cvxpy's one-off cost) before the loop starts;
- :class:`Tightened`: the offline-tightened QP SMPC of ``smpc rt build`` (a fast primary);
- :class:`Slowed`: fault injection, wraps another factory and sleeps ``delay`` seconds before
  every step (a primary slower than the loop's budget).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike

from smpc.errors import ValidationError

__all__ = ["Chapter6SDP", "Tightened", "Slowed", "SlowedController"]


def _finite_positive(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
        raise ValidationError(name, f"expected a positive finite number, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class _SampledArm:
    """The fields every factory here shares: the sampling period and the torque noise, both validated."""

    Ts: float = 0.02
    W: float = 4e-4

    def __post_init__(self) -> None:
        _finite_positive("Ts", self.Ts)
        _finite_positive("W", self.W)


@dataclass(frozen=True)
class Chapter6SDP(_SampledArm):
    """Build the chapter 6 SDP SMPC (``StochasticMPC``, :class:`experiments.chapter6.Chapter6Config`).

    Parameters
    ----------
    Ts : float
        Sampling period [s].
    W : float
        Torque noise variance [(N m)^2].
    warm_up : bool
        Solve once at the manoeuvre's start ``[theta0, 0, 0, 0]`` (then ``reset()``) so the first
        sample of the loop does not pay cvxpy's one-off cost.
    theta0 : float
        Hub angle of the warm-up state [rad].
    solver : str
        The SDP solver (:attr:`smpc.stochastic.SMPCConfig.solver`): ``"structured"`` (the default), or
        ``"CLARABEL"`` (the interior-point reference, 20-100x slower: a primary that misses its budget).
    """

    warm_up: bool = True
    theta0: float = -math.pi / 2
    solver: str = "structured"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (isinstance(self.theta0, (int, float)) and math.isfinite(self.theta0)):
            raise ValidationError("theta0", f"expected a finite angle [rad], got {self.theta0!r}")

    def __call__(self) -> Any:
        from experiments.chapter6 import Chapter6Config, build_controllers

        ctrl = build_controllers(Chapter6Config(Ts=float(self.Ts), W=float(self.W), solver=self.solver))["smpc"]
        if self.warm_up:
            ctrl.step(np.array([self.theta0, 0.0, 0.0, 0.0]))
            ctrl.reset()
        return ctrl


@dataclass(frozen=True)
class Tightened(_SampledArm):
    """Build the offline-tightened SMPC of ``smpc rt build`` (:func:`rt.build.make_controller`) for the
    sampling period ``Ts`` [s] and the torque noise variance ``W`` [(N m)^2] (:class:`_SampledArm`)."""

    def __call__(self) -> Any:
        from rt.build import BuildConfig, ProblemConfig, make_controller

        ctrl, _ = make_controller(BuildConfig(problem=ProblemConfig(Ts=float(self.Ts), W=float(self.W))))
        return ctrl


class SlowedController:
    """A controller whose every ``step`` first sleeps ``delay`` seconds (made by :class:`Slowed`).

    Parameters
    ----------
    inner : Controller
        The controller answering after the sleep.
    delay : float
        Sleep before each step [s].
    """

    def __init__(self, inner: Any, delay: float) -> None:
        self.inner = inner
        self.delay = _finite_positive("delay", delay)
        self.n_inputs = int(getattr(inner, "n_inputs", 1))
        self.Ts = getattr(inner, "Ts", None)
        self.calls = 0

    def reset(self) -> None:
        """Reset the inner controller."""
        self.inner.reset()

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> Any:
        """Sleep ``delay``, then the inner controller's ``step(x)``."""
        self.calls += 1
        time.sleep(self.delay)
        return self.inner.step(x) if ref is None else self.inner.step(x, ref)


@dataclass(frozen=True)
class Slowed:
    """Fault injection: the primary built by ``inner``, sleeping ``delay`` s before every step.

    Parameters
    ----------
    inner : callable
        A picklable factory (:class:`Tightened`, :class:`Chapter6SDP`, ...).
    delay : float
        Sleep before each step [s] (longer than the loop's budget: the fallback acts every step).
    """

    inner: Callable[[], Any]
    delay: float

    def __post_init__(self) -> None:
        if not callable(self.inner):
            raise ValidationError("inner", f"expected a controller factory, got {type(self.inner).__name__}")
        _finite_positive("delay", self.delay)

    def __call__(self) -> SlowedController:
        return SlowedController(self.inner(), self.delay)
