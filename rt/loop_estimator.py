"""The estimator of :func:`rt.loop.run_loop`: a Kalman filter that propagates open loop over a bad sample
(:class:`LoopEstimator`, :func:`make_estimator`)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError


class LoopEstimator:
    """A Kalman filter (:class:`smpc.kalman.KalmanFilter`) with the loop's bad-sample rule.

    The first good measurement initialises the prior with ``pinv(C) y`` (as the C controller does);
    a bad sample (``y is None``) propagates the estimate open loop, ``x = A x + B u_prev``.
    """

    def __init__(self, kalman: Any) -> None:
        s = getattr(kalman, "system", None)
        if s is None or not hasattr(kalman, "update") or not hasattr(kalman, "reset"):
            raise ValidationError("estimator", f"expected a KalmanFilter, got {type(kalman).__name__}")
        self.kf = kalman
        self.A, self.B, self.C = np.asarray(s.A), np.asarray(s.B), np.asarray(s.C)
        self.n_states = int(self.A.shape[0])
        self.reset()

    def reset(self) -> None:
        self.x: NDArray[np.float64] | None = None
        self._coasting = False

    def step(self, y: NDArray[np.float64] | None, u_prev: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The estimate ``x(k|k)`` (``None`` until the first good measurement)."""
        if self.x is None:
            if y is None:
                return None
            self.kf.reset(x0=np.linalg.pinv(self.C) @ y)
            self.x = np.asarray(self.kf.update(y), dtype=float)
        elif y is None:
            self.x = self.A @ self.x + self.B @ u_prev
            self._coasting = True
        elif self._coasting:
            self.kf.reset(x0=self.A @ self.x + self.B @ u_prev)
            self.x = np.asarray(self.kf.update(y), dtype=float)
            self._coasting = False
        else:
            self.x = np.asarray(self.kf.estimate(y, u_prev), dtype=float)
        return self.x.copy()


def make_estimator(system: Any, W: ArrayLike, Rn: ArrayLike = (1e-6, 1e-6)) -> LoopEstimator:
    """Steady-state Kalman filter of ``system`` with ``Qn = F W F' + 1e-12 I`` (as ``smpc rt build``).

    Parameters
    ----------
    system : LTISystem
        Discrete model with ``F``.
    W : float or (q, q) array
        Disturbance covariance.
    Rn : sequence of float
        Measurement variances (one per output).
    """
    from smpc.kalman import KalmanFilter

    Wm = np.atleast_2d(np.asarray(W, dtype=float))
    Qn = system.F @ Wm @ system.F.T + 1e-12 * np.eye(system.n_states)
    Rv = np.asarray(Rn, dtype=float).reshape(-1)
    if Rv.size != system.n_outputs:
        raise ValidationError("Rn", f"expected {system.n_outputs} variances (one per output), got {Rv.size}")
    return LoopEstimator(KalmanFilter(system, Qn, np.diag(Rv)))
