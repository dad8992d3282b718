"""What the classical output-feedback controllers share (:mod:`smpc.classic`, :mod:`smpc.lq_observer`).

A discrete state-space compensator with its state between steps (:class:`DiscreteStateSpace`), the
discretisation of a continuous one (:func:`discretize_compensator`: ZOH or Tustin, by
``scipy.signal.cont2discrete``), the checks of a measurement vector and of a scalar reference
that every ``step(x, ref)`` of those controllers applies, and the base of the controllers that run one
compensator (:class:`CompensatorController`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError

__all__ = ["CompensatorController", "DiscreteStateSpace", "discretize_compensator", "measurement_vector",
           "scalar_reference"]


def measurement_vector(name: str, x: ArrayLike, index: int) -> NDArray[np.float64]:
    """``x`` as a finite float vector with at least ``index + 1`` entries (errors name ``name``)."""
    try:
        y = np.asarray(x, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, "expected a real measurement vector") from exc
    if y.size <= index:
        raise ValidationError(name, f"expected at least {index + 1} measured outputs, got {y.size}")
    if not np.all(np.isfinite(y)):
        raise ValidationError(name, "all entries must be finite")
    return y


def scalar_reference(ref: ArrayLike | None) -> float:
    """The reference of the controlled output as a float (0 for ``None``; errors name ``ref``)."""
    if ref is None:
        return 0.0
    r = np.asarray(ref, dtype=float).reshape(-1)
    if r.size != 1:
        raise ValidationError("ref", f"expected a scalar reference of the controlled output, got shape {np.shape(ref)}")
    if not np.isfinite(r[0]):
        raise ValidationError("ref", "must be finite")
    return float(r[0])


class DiscreteStateSpace:
    """``xi+ = Ad xi + Bd v``, ``u = Cd xi + Dd v`` with state between steps (``xi`` starts at 0)."""

    def __init__(self, Ad: NDArray, Bd: NDArray, Cd: NDArray, Dd: NDArray) -> None:
        self.Ad, self.Bd, self.Cd, self.Dd = (np.array(M, dtype=float) for M in (Ad, Bd, Cd, Dd))
        for M in (self.Ad, self.Bd, self.Cd, self.Dd):
            M.setflags(write=False)
        self.xi = np.zeros(self.Ad.shape[0])

    def reset(self) -> None:
        self.xi = np.zeros(self.Ad.shape[0])

    def output_and_advance(self, v: NDArray) -> NDArray:
        u = self.Cd @ self.xi + self.Dd @ v
        self.xi = self.Ad @ self.xi + self.Bd @ v
        return u

    def frequency_response(self, omega: ArrayLike, Ts: float) -> NDArray[np.complex128]:
        """``H(e^{j w Ts}) = Cd (zI - Ad)^-1 Bd + Dd`` for each ``w`` [rad/s]; shape (len(w), outs, ins)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        n = self.Ad.shape[0]
        out = np.empty((w.size, self.Cd.shape[0], self.Bd.shape[1]), dtype=complex)
        for i, wi in enumerate(w):
            z = np.exp(1j * wi * Ts)
            out[i] = self.Cd @ np.linalg.solve(z * np.eye(n) - self.Ad, self.Bd) + self.Dd
        return out


_DISC_METHODS = {"zoh": "zoh", "tustin": "bilinear", "bilinear": "bilinear"}


def discretize_compensator(A: NDArray, B: NDArray, C: NDArray, D: NDArray, Ts: float, method: str) -> DiscreteStateSpace:
    """The continuous compensator ``(A, B, C, D)`` sampled at ``Ts`` [s] by ``method`` (``"zoh"`` or ``"tustin"``)."""
    if method not in _DISC_METHODS:
        raise ValidationError("method", f"expected 'zoh' or 'tustin' ('bilinear'), got {method!r}")
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, C, D), Ts, method=_DISC_METHODS[method])
    return DiscreteStateSpace(Ad, Bd, Cd, Dd)


class CompensatorController:
    """Base of the controllers whose law is one discrete compensator (:class:`DiscreteStateSpace`, ``_core``)
    run on each sample's measurements: :class:`smpc.classic.SISOController` (input: the error) and
    :class:`smpc.lq_observer.LQObserverIntegral` (inputs ``[y; r]``, state ``[x_hat; v]``)."""

    _core: DiscreteStateSpace
    n_inputs: int

    @property
    def matrices(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Discrete ``(Ad, Bd, Cd, Dd)`` of the compensator (its difference equation)."""
        c = self._core
        return c.Ad, c.Bd, c.Cd, c.Dd

    def reset(self) -> None:
        """Zero the compensator state (the LQ observer's: the estimate and the integrator)."""
        self._core.reset()

    def _respond(self, v: NDArray[np.float64], t0: float, info: Callable[[], dict[str, Any]]) -> StepResult:
        """One sample of the compensator on its input ``v``: ``u = Cd xi + Dd v``, then ``xi`` advanced; the
        step's result, ``(n_inputs,)`` ``u``, timed from ``t0`` (:func:`time.perf_counter`), with ``info()``
        read after the advance."""
        u = self._core.output_and_advance(v)
        return StepResult(np.asarray(u, dtype=float).reshape(self.n_inputs), SolverStatus.NOT_APPLICABLE,
                          time.perf_counter() - t0, info=info())
