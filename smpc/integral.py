"""Integral action around any state-feedback controller designed on an augmented model.

Comparison 5 of chapter 5 (and 4.7.3) add the integral of the hub-angle error
as a fifth state. The integral is a *controller* state: this wrapper keeps it
as the accumulator ``z+ = z + Ts (r - C_k x_hat)`` and hands the inner
controller the augmented state ``[x_hat; z]`` with the target ``[x_ref; 0]``
(an equilibrium of the augmented model when ``x_ref`` is one of the plant with
``u = 0`` and ``r = C_k x_ref``).

Design the inner controller on the discrete augmentation
``augment_integral(sysd, k)``, which has exactly this accumulator, so that the
design model and the implementation agree. The accumulator needs no model of
the plant, so the loop is offset-free under any constant disturbance; an
update through the exact-ZOH row of the augmented model would involve ``u``
and leave an offset of order ``Ts u`` whenever a disturbance holds the plant
still against a nonzero input.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import Controller, StepResult
from smpc.errors import ValidationError
from smpc.systems import IntegralAugmentation

__all__ = ["IntegralAction"]


class IntegralAction:
    """Wrap ``inner`` (designed on ``augmentation.system``) with an integral-of-error state.

    Parameters
    ----------
    inner : Controller
        Controller whose ``step`` takes the augmented state (n+1,) and target.
    augmentation : IntegralAugmentation
        The *discrete* augmentation the inner controller was designed on.

    Notes
    -----
    ``step(x_hat, ref)`` takes the plant state estimate (n,) and the target plant
    state ``x_ref`` (n,) (``None``: the origin); ``r = C_k x_ref``.
    """

    def __init__(self, inner: Controller, augmentation: IntegralAugmentation) -> None:
        sys = augmentation.system
        if sys.Ts is None:  # not sys.is_discrete
            raise ValidationError("augmentation", "expected the discrete augmentation (call .discretize(Ts))")
        if abs(float(sys.Ts) - float(inner.Ts)) > 1e-12:
            raise ValidationError("inner", f"sample time {inner.Ts} differs from the augmentation's {sys.Ts}")
        self.inner = inner
        self.aug = augmentation
        self.Ts = float(inner.Ts)
        self.n_inputs = inner.n_inputs
        n1 = sys.n_states
        self._n = n1 - 1
        self._ck = np.array(sys.C[augmentation.output_index, : self._n])
        self.z = 0.0

    def reset(self) -> None:
        self.z = 0.0
        self.inner.reset()

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (self._n,):
            raise ValidationError("x", f"expected the plant state ({self._n},), got {xv.shape}")
        xr = np.zeros(self._n) if ref is None else np.asarray(ref, dtype=float).reshape(-1)
        xa = np.append(xv, self.z)
        res = self.inner.step(xa, np.append(xr, 0.0))
        u = np.asarray(res.u, dtype=float)
        if np.all(np.isfinite(u)):
            self.z += self.Ts * float(self._ck @ xr - self._ck @ xv)
        info = {**res.info, "integral_state": self.z}
        return StepResult(res.u, res.status, res.solve_time_s, res.exit_code, res.plan, info)
