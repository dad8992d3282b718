"""Thesis 2.3.1 / 4.4: linear sensor calibration ``y = theta1 x + theta2`` by least squares."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from plants.flexible_arm.identification.checks import FloatArray, checked_vector, same_length
from smpc.errors import ValidationError


@dataclass(frozen=True)
class LinearFit:
    """Least-squares line ``y = gain * x + offset``.

    Attributes
    ----------
    gain, offset : float
        theta1 [y-unit / x-unit] and theta2 [y-unit]; ``offset`` is 0 when
        fitted without intercept.
    gain_se, offset_se : float
        Standard errors from ``s^2 (X'X)^-1`` (``offset_se`` is 0 without intercept).
    residual_std : float
        ``s = sqrt(SS_res / (n - p))`` [y-unit], p = number of fitted parameters.
    r_squared : float
        ``1 - SS_res / SS_tot`` with the *centred* total sum of squares (also
        for the zero-intercept fit, so it can be negative there).
    n_samples : int
        Number of pairs.
    fit_intercept : bool
        Whether ``offset`` was fitted.
    """

    gain: float
    offset: float
    gain_se: float
    offset_se: float
    residual_std: float
    r_squared: float
    n_samples: int
    fit_intercept: bool

    def predict(self, x: ArrayLike) -> FloatArray:
        """``gain * x + offset``."""
        return self.gain * np.asarray(x, dtype=float) + self.offset


def fit_linear(x: ArrayLike, y: ArrayLike, *, fit_intercept: bool = True) -> LinearFit:
    """Fit ``y = theta1 x + theta2`` by linear least squares (:func:`numpy.linalg.lstsq`).

    The calibrations of the thesis: the potentiometer look-up table (2.3.1,
    ``theta[deg] = 68.1027 V - 109.0188``: x = voltage [V], y = angle [deg])
    and the strain gauge against the laser (4.4, ``w[mm] = 7.506 V``, fitted
    with ``fit_intercept=False`` since theta2 = 0).

    Parameters
    ----------
    x, y : (n,) arrays
        Regressor and response (any consistent units).
    fit_intercept : bool
        Fit theta2 (default) or force it to 0.

    Returns
    -------
    LinearFit
    """
    xv = checked_vector("x", x, min_size=1)
    yv = checked_vector("y", y, min_size=1)
    same_length("y", yv, "x", xv)
    p = 2 if fit_intercept else 1
    n = xv.size
    if n <= p:
        raise ValidationError("x", f"expected more than {p} samples to fit {p} parameter(s) with an error estimate, got {n}")
    X = np.column_stack([xv, np.ones(n)]) if fit_intercept else xv[:, None]
    if np.ptp(xv) == 0 and (fit_intercept or not np.any(xv)):
        raise ValidationError("x", "all regressor values are equal: the slope is not identifiable")
    theta, _, rank, _ = np.linalg.lstsq(X, yv, rcond=None)
    if rank < p:
        raise ValidationError("x", "the regressor matrix is rank deficient")
    res = yv - X @ theta
    ss_res = float(res @ res)
    s2 = ss_res / (n - p)
    cov = s2 * np.linalg.inv(X.T @ X)
    ss_tot = float(np.sum((yv - yv.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else (1.0 if ss_res == 0 else 0.0)
    gain = float(theta[0])
    offset = float(theta[1]) if fit_intercept else 0.0
    return LinearFit(gain, offset, float(math.sqrt(cov[0, 0])),
                     float(math.sqrt(cov[1, 1])) if fit_intercept else 0.0,
                     float(math.sqrt(s2)), float(r2), n, bool(fit_intercept))
