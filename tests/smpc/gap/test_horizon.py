"""The predictability horizon (smpc.gap.horizon) and the segment length a chaotic model is judged on."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.gap import GapConfig
from smpc.gap.horizon import horizon_length, predictability_horizons


class _Scalar:
    """x(k+1) = a x(k), read as y = x (the output of a sample is the state before its step)."""

    def __init__(self, a: float) -> None:
        self.a = a

    def state_scale(self, theta: np.ndarray) -> np.ndarray:
        return np.array([1.0])

    def simulate_segments(self, theta: np.ndarray, data: object, starts: np.ndarray, length: int,
                          x0: np.ndarray) -> np.ndarray:
        return (x0[:, 0][:, None] * self.a ** np.arange(length)[None, :])[:, :, None]


def _pred(S: int, L: int, sigma: float) -> SimpleNamespace:
    return SimpleNamespace(starts=np.arange(S) * L, length=L, n_states=1, x0=np.linspace(0.1, 0.5, S)[:, None],
                           data=None, sigma=np.array([sigma]))


def test_horizon_of_an_exponentially_growing_model_is_the_closed_form() -> None:
    # reason (closed form): a displacement eps of x = a x departs by eps a^i at sample i; the first sample
    # above the floor sigma is the least i with eps a^i > sigma: i = floor(log(sigma / eps) / log a) + 1
    # (a = 2, eps = 1e-3, sigma = 1: 2^10 = 1024 > 1000, i = 10), whatever the random direction (one state)
    for a, sigma in ((2.0, 1.0), (1.5, 0.3)):
        h, dev = predictability_horizons(_Scalar(a), np.zeros(0), _pred(4, 40, sigma), eps=1e-3)
        expect = math.floor(math.log(sigma / 1e-3) / math.log(a)) + 1
        assert np.all(h == expect), (a, h, expect)
        assert dev == pytest.approx(np.full(4, 1e-3 * a ** 39 / sigma), rel=1e-12)


def test_a_stable_model_stays_predictable() -> None:
    # reason: a contracting model never amplifies the displacement: every horizon is the whole segment
    h, dev = predictability_horizons(_Scalar(0.9), np.zeros(0), _pred(3, 50, 1e-2), eps=1e-3)
    assert np.all(h == 50)
    assert np.all(dev <= 1e-3 / 1e-2 + 1e-15)


def test_horizon_length_halves_to_the_shortest_horizon() -> None:
    # reason: the rule as documented: halve until no longer than the shortest horizon, at most max_halvings
    # times, never below min_samples; None when every segment is predictable
    assert horizon_length(np.array([100, 100]), 100) is None
    assert horizon_length(np.array([100, 60]), 100) == 50
    assert horizon_length(np.array([33, 100]), 100) == 25
    assert horizon_length(np.array([10, 100]), 100) == 12  # three halvings: 100, 50, 25, 12
    assert horizon_length(np.array([10]), 100, max_halvings=1) == 50
    assert horizon_length(np.array([3]), 20) == 10  # 20 -> 10; 5 would be below 8 samples
    assert horizon_length(np.array([3]), 12) is None  # 6 < 8: no shorter segment allowed


@pytest.mark.parametrize("field,value", [("horizon_halvings", -1), ("horizon_eps", 0.0)])
def test_config_names_the_bad_field(field: str, value: float) -> None:
    with pytest.raises(ValidationError, match=field):
        GapConfig(**{field: value})
