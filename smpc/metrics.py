"""Performance and constraint metrics of closed-loop trajectories (pure functions on arrays).

Used by the chapter 5 comparisons and the Monte Carlo studies. Times in s; the
caller chooses units for the signals (the comparison tables use deg, mm, N m).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError

__all__ = ["settling_time", "settling_times", "overshoot", "peak_abs", "violation_fraction", "violation_time_fraction"]


def _pair(t: ArrayLike, y: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t = np.asarray(t, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float).reshape(-1)
    if t.shape != y.shape:
        raise ValidationError("y", f"expected {t.size} values (as many as t), got {y.size}")
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValidationError("t", "expected at least 2 strictly increasing times")
    return t, y


def settling_time(t: ArrayLike, y: ArrayLike, target: float, *, start: float | None = None, band: float = 0.02) -> float:
    """Time after which ``|y - target|`` stays within ``band * |target - y(0)|`` (2 % band by default).

    Parameters
    ----------
    t, y : (K,) arrays
        Trajectory (t increasing).
    target : float
        Final value.
    start : float, optional
        Initial value defining the step size (default ``y[0]``).
    band : float
        Relative band.

    Returns
    -------
    float
        Seconds from ``t[0]`` to the last exit from the band (0 if always inside);
        ``inf`` if the trajectory ends outside the band.
    """
    t, y = _pair(t, y)
    y0 = float(y[0]) if start is None else float(start)
    if band * abs(target - y0) <= 0:
        raise ValidationError("target", "the step size is zero: settling time undefined")
    return float(settling_times(t, y[None, :], target, band=band, start=[y0])[0])



def settling_times(t: ArrayLike, Y: ArrayLike, target: float, *, band: float = 0.02,
                   start: ArrayLike | None = None) -> NDArray[np.float64]:
    """:func:`settling_time` of every row of ``Y`` at once (the computation behind it).

    Parameters
    ----------
    t : (K,) array
        Times, strictly increasing [s].
    Y : (R, K) array
        One trajectory per row.
    target : float
    band : float
    start : (R,) array, optional
        Initial values defining each row's step size (default: each row's first value).

    Returns
    -------
    (R,) array
        Per row, the time from ``t[0]`` to the last exit from the band (0 if always inside, ``inf``
        if the row ends outside), ``nan`` where :func:`settling_time` raises (a zero step).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[1] != t.size:
        raise ValidationError("Y", f"expected an (R, {t.size}) array (one row per trajectory), got shape {Y.shape}")
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValidationError("t", "expected at least 2 strictly increasing times")
    y0 = Y[:, 0] if start is None else np.asarray(start, dtype=float).reshape(-1)
    if y0.shape != (Y.shape[0],):
        raise ValidationError("start", f"expected {Y.shape[0]} values (one per row), got {y0.size}")
    tol = band * np.abs(target - y0)
    outside = np.abs(Y - target) > tol[:, None]
    K = t.size
    # index of the last sample outside the band (-1: none)
    last = K - 1 - np.argmax(outside[:, ::-1], axis=1)
    last = np.where(outside.any(axis=1), last, -1)
    out = np.where(last < 0, 0.0, t[np.clip(last + 1, 0, K - 1)] - t[0])
    out = np.where(outside[:, -1], np.inf, out)
    return np.where(tol <= 0, np.nan, out)  # settling_time raises exactly there (a NaN tol does not)


def overshoot(y: ArrayLike, target: float, start: float) -> float:
    """Largest excursion beyond ``target`` in the direction of the step (>= 0, units of y)."""
    y = np.asarray(y, dtype=float).reshape(-1)
    direction = np.sign(target - start)
    if direction == 0:
        raise ValidationError("target", "target equals start: overshoot undefined")
    return float(max(0.0, np.max(direction * (y - target))))


def peak_abs(y: ArrayLike) -> float:
    """``max |y|``."""
    return float(np.max(np.abs(np.asarray(y, dtype=float))))


def violation_fraction(y: ArrayLike, bound: float, *, tol: float = 0.0) -> float:
    """Fraction of samples with ``|y| > bound + tol``."""
    y = np.asarray(y, dtype=float).reshape(-1)
    return float(np.mean(np.abs(y) > bound + tol))


def violation_time_fraction(t: ArrayLike, y: ArrayLike, bound: float, *, tol: float = 0.0) -> float:
    """Fraction of the time span during which ``|y| > bound + tol``, on a (fine) grid.

    Each interval ``[t_j, t_j+1]`` counts by the share of it that is outside,
    from a linear interpolation of ``|y|`` (exact crossings for piecewise-linear signals).
    """
    t, y = _pair(t, y)
    a = np.abs(y) - (bound + tol)
    a0, a1 = a[:-1], a[1:]
    dt = np.diff(t)
    frac = np.where((a0 > 0) & (a1 > 0), 1.0, 0.0)
    cross = (a0 > 0) != (a1 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(a0 > 0, a0 / (a0 - a1), a1 / (a1 - a0))
    frac = np.where(cross, share, frac)
    return float(np.sum(frac * dt) / (t[-1] - t[0]))
