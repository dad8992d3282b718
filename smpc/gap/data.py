"""Logged experiments as the gap diagnosis sees them, and the sensor noise floor.

The diagnosis is generic: a log is a uniformly sampled input ``u`` (K, m) and
measured output ``y`` (K, p), whatever the plant. The noise floor of each
output channel is estimated from the data alone (model-free) by the robust
spread of the fourth difference, which cancels smooth signal content: for
white noise of standard deviation sigma, ``Delta^4 e`` has variance
``70 sigma^2`` (the sum of the squared binomial coefficients of order 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError

__all__ = ["GapData", "estimate_noise_std", "range_censored"]

_MAD_TO_STD = 1.4826  # MAD of a standard normal is 1/1.4826
_D4_GAIN = float(np.sqrt(70.0))
_SCREEN = 4.0  # screening threshold [sd] of the noise estimate
_LEAK_RATIO = 0.95  # a 6th/8th-difference estimate this much below the 4th's means smooth leakage
#: variance of a standard normal truncated to |z| <= _SCREEN: 1 - 2 c phi(c) / (2 Phi(c) - 1)
_TRUNC_VAR = float(1.0 - 2.0 * _SCREEN * math.exp(-0.5 * _SCREEN ** 2) / math.sqrt(2.0 * math.pi)
                   / math.erf(_SCREEN / math.sqrt(2.0)))


@dataclass(frozen=True, eq=False)
class GapData:
    """One logged experiment.

    Attributes
    ----------
    name : str
        Label used in reports (a file stem).
    t : (K,) array
        Sample times [s], uniform.
    u : (K, m) array
        Logged input (the command, in the plant's units).
    y : (K, p) array
        Measured outputs.
    output_names : tuple of str
        One name per output channel.
    metadata : dict
        Free-form (the log's sidecar).
    valid : (K, p) bool array, optional
        False where a measurement is censored: the sensor was at the end of its range (clipped), so
        the value only bounds the true one. Censored values take no part in the state fits and add
        nothing to the gap (:mod:`smpc.gap.prediction`). Default: every value valid.
    """

    name: str
    t: NDArray[np.float64]
    u: NDArray[np.float64]
    y: NDArray[np.float64]
    output_names: tuple[str, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)
    valid: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float).reshape(-1)
        u = np.asarray(self.u, dtype=float)
        y = np.asarray(self.y, dtype=float)
        if u.ndim == 1:
            u = u[:, None]
        if y.ndim == 1:
            y = y[:, None]
        K = t.size
        if K < 8:
            raise ValidationError("t", f"a log needs at least 8 samples, got {K}")
        if u.ndim != 2 or u.shape[0] != K:
            raise ValidationError("u", f"expected {K} rows (one per sample), got shape {u.shape}")
        if y.ndim != 2 or y.shape[0] != K:
            raise ValidationError("y", f"expected {K} rows (one per sample), got shape {y.shape}")
        for name, a in (("t", t), ("u", u), ("y", y)):
            if not np.all(np.isfinite(a)):
                raise ValidationError(name, "all values must be finite")
        dt = np.diff(t)
        if np.any(dt <= 0):
            raise ValidationError("t", "must be strictly increasing")
        Ts = float(np.median(dt))
        if np.max(np.abs(dt - Ts)) > 1e-6 * Ts + 1e-9:
            raise ValidationError("t", "sampling must be uniform")
        names = tuple(self.output_names) or tuple(f"y{i}" for i in range(y.shape[1]))
        if len(names) != y.shape[1]:
            raise ValidationError("output_names", f"expected {y.shape[1]} names, got {len(names)}")
        if self.valid is None:
            valid = np.ones(y.shape, dtype=bool)
        else:
            valid = np.asarray(self.valid)
            if valid.shape != y.shape or valid.dtype != bool:
                raise ValidationError("valid", f"expected a boolean array of shape {y.shape}, got "
                                               f"{valid.dtype} {valid.shape}")
            valid = valid.copy()
        for a in (t, u, y, valid):
            a.setflags(write=False)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "output_names", names)

    @cached_property
    def Ts(self) -> float:
        """Sample time [s] (computed once: the segment simulations read it thousands of times per fit; the data
        are read-only)."""
        return float(np.median(np.diff(self.t)))

    @property
    def K(self) -> int:
        """Number of samples."""
        return int(self.t.size)


def range_censored(y: ArrayLike, lower: ArrayLike, upper: ArrayLike, tol: ArrayLike = 0.0) -> NDArray[np.bool_]:
    """True where a measurement sits at the end of its sensor's range (within ``tol``).

    Parameters
    ----------
    y : (K, p) array
        Measurements.
    lower, upper : (p,) arrays
        Range of each channel in the units of ``y`` (``-inf`` / ``inf``: unbounded).
    tol : scalar or (p,) array
        Distance from an end that still counts as clipped (e.g. one quantisation step).

    Returns
    -------
    (K, p) bool array
        The censored values; ``~range_censored(...)`` is :attr:`GapData.valid`.
    """
    a = np.asarray(y, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    lo = np.broadcast_to(np.asarray(lower, dtype=float), (a.shape[1],))
    hi = np.broadcast_to(np.asarray(upper, dtype=float), (a.shape[1],))
    tl = np.broadcast_to(np.asarray(tol, dtype=float), (a.shape[1],))
    if np.any(lo >= hi):
        raise ValidationError("lower", f"expected lower < upper per channel, got {lo} and {hi}")
    return (a <= lo + tl) | (a >= hi - tl)


def _screened_difference_std(a: NDArray[np.float64], m: int) -> NDArray[np.float64]:
    """White-noise sd of each column of ``a`` from its MAD-screened ``m``-th difference (see
    :func:`estimate_noise_std`); the difference of white noise has sd ``sqrt(C(2m, m)) sigma``."""
    gain = math.sqrt(math.comb(2 * m, m))
    d = np.diff(a, n=m, axis=0)
    dev = d - np.median(d, axis=0)
    mad = np.median(np.abs(dev), axis=0)
    rms = np.sqrt(np.mean(d ** 2, axis=0)) / gain
    keep = np.abs(dev) <= _SCREEN * _MAD_TO_STD * mad
    n_in = np.maximum(np.sum(keep, axis=0), 1)
    screened = np.sqrt(np.sum(np.where(keep, dev, 0.0) ** 2, axis=0) / n_in / _TRUNC_VAR) / gain
    return np.where(mad > 0, screened, rms)


def estimate_noise_std(y: ArrayLike) -> NDArray[np.float64]:
    """Model-free white-noise standard deviation of each column of ``y``.

    Parameters
    ----------
    y : (K,) or (K, p) array
        Measured signal(s), K >= 8.

    Returns
    -------
    (p,) array
        Per column, in the units of ``y``: the 4th difference ``Delta^4 y`` (for white noise of
        standard deviation sigma its sd is ``sqrt(70) sigma``) is screened with its MAD
        (``|d - median| <= 4 * 1.4826 MAD``), and sigma is the root mean square of the retained
        values over ``sqrt(70)``, corrected for the truncation at 4 sd. Where the MAD is zero
        (quantised, almost constant data) the root mean square of all of ``Delta^4 y`` is used,
        and a column that never changes gets ``1e-12`` times its scale (never zero, so weights
        stay finite).

    Notes
    -----
    Smooth content leaks in as ``(omega Ts)^4`` times its amplitude: 3e-5 for a 7 Hz mode at
    2 ms, i.e. negligible below the Nyquist quarter; steps and spikes are screened out. The
    screened RMS is nearly as efficient as the plain RMS (sd of sigma about ``1/sqrt(2 K)``,
    1.4 % at K = 2500), where the MAD alone has about 1.65 times that and, on quantised data, takes
    discrete values (1.4 % steps for the arm's potentiometer): measured on the gap benchmark's
    logs, the MAD estimate of the potentiometer noise scattered by -8 to +5 % around its true value.
    At 200 Hz a chirp up to 25-30 Hz leaks into the 4th difference (the independent benchmark's gauge:
    2.5 times the true sd); the 6th and 8th differences, used when lower by more than 5 %, bring it
    back (see ``_LEAK_RATIO``).
    """
    a = np.asarray(y, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.shape[0] < 8:
        raise ValidationError("y", f"need at least 8 samples, got {a.shape[0]}")
    s = _screened_difference_std(a, 4)
    # smooth content near a quarter of the sampling rate leaks into the 4th difference (a 25 Hz chirp
    # at 200 Hz: (omega Ts)^4 / sqrt(70) = 4 % of its amplitude); higher orders leak less there, so
    # where one of them is lower by more than the estimate's scatter it is used (white noise: all
    # orders agree within about 2 %, and the 4th order is kept)
    if a.shape[0] >= 40:
        hi_order = np.minimum(_screened_difference_std(a, 6), _screened_difference_std(a, 8))
        s = np.where(hi_order < _LEAK_RATIO * s, hi_order, s)
    scale = np.maximum(np.max(np.abs(a), axis=0), 1e-300)
    return np.where(s > 0, s, 1e-12 * scale)
