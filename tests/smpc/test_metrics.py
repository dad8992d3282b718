"""Closed-loop metrics on signals with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.metrics import overshoot, peak_abs, settling_time, settling_times, violation_fraction, violation_time_fraction


def test_settling_time_first_order() -> None:
    """y = 1 - e^{-t/tau}: enters the 2 % band at t = tau ln 50."""
    t = np.linspace(0, 10, 100001)
    y = 1 - np.exp(-t / 0.5)
    assert settling_time(t, y, 1.0) == pytest.approx(0.5 * np.log(50), abs=2e-4)
    assert settling_time(t, y[::-1] * 0 + 1.0, 1.0, start=0.0) == 0.0
    assert settling_time(t[:100], y[:100], 1.0) == float("inf")


def test_overshoot_second_order() -> None:
    """Underdamped step: overshoot = exp(-pi zeta / sqrt(1 - zeta^2)) of the step."""
    zeta, wn = 0.3, 4.0
    t = np.linspace(0, 6, 60001)
    wd = wn * np.sqrt(1 - zeta**2)
    y = -np.pi + np.pi * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t)))
    assert overshoot(y, 0.0, -np.pi) == pytest.approx(np.pi * np.exp(-np.pi * zeta / np.sqrt(1 - zeta**2)), rel=1e-6)
    assert peak_abs([-3.0, 2.0]) == 3.0


def test_violation_fractions() -> None:
    """sin on a full period, bound sin(pi/6) = 0.5: |sin| > 0.5 for 2/3 of the time."""
    t = np.linspace(0, 2 * np.pi, 20001)
    y = np.sin(t)
    assert violation_time_fraction(t, y, 0.5) == pytest.approx(2 / 3, abs=1e-6)
    assert violation_fraction(y, 0.5) == pytest.approx(2 / 3, abs=1e-3)
    assert violation_time_fraction(t, y, 2.0) == 0.0


def test_errors_name_the_argument() -> None:
    with pytest.raises(ValidationError, match="^y"):
        settling_time([0, 1], [0, 1, 2], 1.0)
    with pytest.raises(ValidationError, match="^t"):
        violation_time_fraction([0, 0], [1, 1], 0.5)
    with pytest.raises(ValidationError, match="^target"):
        overshoot([0, 1], 0.0, 0.0)


def _settling_reference(t: np.ndarray, y: np.ndarray, target: float, band: float = 0.02) -> float:
    """The definition, sample by sample from the end: the last sample outside the band."""
    tol = band * abs(target - y[0])
    if tol <= 0:
        return float("nan")
    if abs(y[-1] - target) > tol:
        return float("inf")
    for k in range(len(y) - 2, -1, -1):
        if abs(y[k] - target) > tol:
            return float(t[k + 1] - t[0])
    return 0.0


def test_settling_times_equal_settling_time_row_by_row() -> None:
    """The vectorised form (behind settling_time, and the Monte Carlo assembly's): the same float as a
    sample-by-sample reference for every row (first-order responses with noise) and as settling_time,
    and the edge cases: always inside (0), ending outside (inf), a zero step (settling_time raises:
    nan), a NaN start (0: no comparison with a NaN band is true)."""
    rng = np.random.default_rng(2)
    t = 0.02 * np.arange(251)
    Y = -1.0 * np.exp(-t / rng.uniform(0.1, 2.0, (64, 1))) + rng.normal(0, 0.01, (64, t.size))
    Y[0] = 0.001 * np.sin(t) - 1.0  # ends outside the 2 % band of 0
    Y[1] = 0.0  # zero step
    Y[2, 0] = np.nan
    Y[3] = np.linspace(-1.0, 0.0, t.size) ** 3  # inside only at the very end
    got = settling_times(t, Y, 0.0)
    for r in range(Y.shape[0]):
        ref = _settling_reference(t, Y[r], 0.0)
        try:
            one = settling_time(t, Y[r], 0.0)
        except ValidationError:
            one = np.nan
        for want in (ref, one):
            assert (np.isnan(got[r]) and np.isnan(want)) or got[r] == want, r
    assert got[0] == np.inf and np.isnan(got[1]) and got[2] == 0.0 and 0 < got[3] < t[-1]
    with pytest.raises(ValidationError, match="^Y"):
        settling_times(t, Y[:, :10], 0.0)
