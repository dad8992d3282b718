"""Estimators of a Monte Carlo study: violation probabilities with exact intervals, bootstrap summaries, histograms.

Violation probability
    For a constraint and a time step, ``k`` of the ``n`` successful runs violate it:
    ``p_hat = k / n`` with the exact (Clopper-Pearson) interval
    ``scipy.stats.binomtest(k, n).proportion_ci(confidence_level, method="exact")``,
    whose coverage is at least the nominal level for every true ``p``. "Overall" is the
    event "violated at some step of the run". An estimate is *flagged* when its whole
    interval lies above the design probability (``ci_low > p``): the data then reject
    ``P(violation) <= p`` at level ``(1 - confidence) / 2``.
Bootstrap
    Means of per-run metrics with percentile intervals from ``scipy.stats.bootstrap``,
    seeded (the results are reproducible).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError

__all__ = ["clopper_pearson", "ViolationEstimate", "estimate_violation", "BootstrapSummary", "bootstrap_mean",
           "exit_code_histogram", "distribution_summary"]


@functools.lru_cache(maxsize=65536)
def _cp(k: int, n: int, confidence: float) -> tuple[float, float]:
    # the Clopper-Pearson bounds are beta quantiles (the same interval as scipy's
    # binomtest(...).proportion_ci(method="exact"), which finds them by root search, ~100x slower)
    a = 1.0 - confidence
    low = 0.0 if k == 0 else float(scipy.stats.beta.ppf(a / 2, k, n - k + 1))
    high = 1.0 if k == n else float(scipy.stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return low, high


def clopper_pearson(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Exact two-sided interval for a binomial proportion (``(nan, nan)`` when ``n = 0``).

    Parameters
    ----------
    k : int
        Successes (violations), ``0 <= k <= n``.
    n : int
        Trials (runs).
    confidence : float
        Confidence level in (0, 1).
    """
    if n == 0:
        return (math.nan, math.nan)
    if not 0 <= k <= n:
        raise ValidationError("k", f"expected 0 <= k <= n = {n}, got {k}")
    if not 0 < confidence < 1:
        raise ValidationError("confidence", f"expected a level in (0, 1), got {confidence}")
    return _cp(int(k), int(n), float(confidence))


@dataclass(frozen=True)
class ViolationEstimate:
    """Estimated violation probability of one chance constraint (overall or at one step).

    Attributes
    ----------
    controller, constraint : str
    p_design : float
        Design probability p.
    p_hat : float
        ``k / n`` (NaN when ``n = 0``).
    ci_low, ci_high : float
        Clopper-Pearson bounds.
    n, k : int
        Runs counted and runs violating.
    above_design : bool
        ``ci_low > p_design``.
    step : int or None
        Time step (``None``: overall, any step).
    """

    controller: str
    constraint: str
    p_design: float
    p_hat: float
    ci_low: float
    ci_high: float
    n: int
    k: int
    above_design: bool
    step: int | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {f: getattr(self, f) for f in _VIOLATION_FIELDS}  # asdict's deep copy is 10x slower here
        if self.step is None:
            d.pop("step")
        return d


_VIOLATION_FIELDS = tuple(f.name for f in fields(ViolationEstimate))


def estimate_violation(controller: str, constraint: str, p_design: float, k: int, n: int, *,
                       step: int | None = None, confidence: float = 0.95) -> ViolationEstimate:
    """One :class:`ViolationEstimate` from the counts."""
    lo, hi = clopper_pearson(k, n, confidence)
    p_hat = k / n if n else math.nan
    return ViolationEstimate(controller, constraint, float(p_design), p_hat, lo, hi, int(n), int(k),
                             bool(n and lo > p_design), step)


@dataclass(frozen=True)
class BootstrapSummary:
    """Mean of a per-run metric with its bootstrap interval.

    Attributes
    ----------
    mean, ci_low, ci_high : float
    n : int
        Finite values used.
    """

    mean: float
    ci_low: float
    ci_high: float
    n: int


def bootstrap_mean(values: ArrayLike, *, seed: int = 0, confidence: float = 0.95, n_resamples: int = 2000) -> BootstrapSummary:
    """Mean of the finite ``values`` with a percentile bootstrap interval (``scipy.stats.bootstrap``).

    A single value (or identical values) gives a degenerate interval equal to the mean.
    """
    x = np.asarray(values, dtype=float).reshape(-1)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return BootstrapSummary(math.nan, math.nan, math.nan, 0)
    mean = float(np.mean(x))
    if x.size == 1 or np.all(x == x[0]):
        return BootstrapSummary(mean, mean, mean, int(x.size))
    res = scipy.stats.bootstrap((x,), np.mean, confidence_level=confidence, n_resamples=n_resamples,
                                method="percentile", rng=np.random.default_rng(seed), vectorized=True)
    return BootstrapSummary(mean, float(res.confidence_interval.low), float(res.confidence_interval.high), int(x.size))


def exit_code_histogram(codes: NDArray[np.integer], valid: NDArray[np.bool_] | None = None) -> dict[str, int] | None:
    """Counts of the exit codes 0-6 over all steps (of the valid runs), and ``"failed"``: steps with code 7
    (no level gave a plan; the controller's fallback law acted); ``None`` when no step reported one."""
    c = np.asarray(codes)
    if valid is not None:
        c = c[np.asarray(valid, dtype=bool)]
    if not np.any(c >= 0):
        return None
    out = {str(i): int(np.sum(c == i)) for i in range(7)}
    out["failed"] = int(np.sum(c == 7))
    return out


def distribution_summary(values: ArrayLike) -> dict[str, float | int]:
    """``n``, mean, median, p95, p99, max of the finite values (solve times)."""
    x = np.asarray(values, dtype=float).reshape(-1)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0}
    return {"n": int(x.size), "mean": float(x.mean()), "median": float(np.median(x)),
            "p95": float(np.quantile(x, 0.95)), "p99": float(np.quantile(x, 0.99)), "max": float(x.max())}
