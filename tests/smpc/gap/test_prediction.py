"""Multiple-shooting prediction and bounded least-squares fits on a toy family (generic: no plant)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.gap.attribution import GapConfig, fit_candidate
from smpc.gap.data import GapData
from smpc.gap.prediction import noise_floor_gap, pooled_gap, predict

TS = 0.01


class ToyFamily:
    """Double integrator with an input gain and an output offset: y = [position], x = [position, velocity].

    theta = [gain] (fitted) or [] (gain 1, the 'base'). ``offset`` is a fixed output offset of the data generator.
    """

    def __init__(self, fit_gain: bool) -> None:
        self.param_names = ("gain",) if fit_gain else ()
        self.lower = np.array([0.1]) if fit_gain else np.zeros(0)
        self.upper = np.array([5.0]) if fit_gain else np.zeros(0)
        self.initial = np.array([1.0]) if fit_gain else np.zeros(0)
        self.diff_step = np.array([1e-4]) if fit_gain else np.zeros(0)
        self.Ad = np.array([[1.0, TS], [0.0, 1.0]])
        self.Bd = np.array([0.5 * TS * TS, TS])

    def n_states(self, theta: Any) -> int:
        return 2

    def state_scale(self, theta: Any) -> np.ndarray:
        return np.array([1.0, 1.0])

    def is_linear(self, theta: Any) -> bool:
        return True

    def starts(self, hint: dict) -> list[np.ndarray]:
        return [self.initial.copy()]

    def simulate_segments(self, theta: Any, data: GapData, starts: np.ndarray, length: int, x0: np.ndarray, *,
                          linearize: bool = False, return_state: bool = False) -> Any:
        g = float(theta[0]) if len(theta) else 1.0
        X = np.array(x0, dtype=float)
        Y = np.empty((starts.size, length, 1))
        for i in range(length):
            Y[:, i, 0] = X[:, 0]
            X = X @ self.Ad.T + np.outer(g * data.u[starts + i, 0], self.Bd)
        return (Y, X) if return_state else Y


def _log(gain: float, noise: float, seed: int, K: int = 1000, quad: float = 0.0, wobble: float = 0.0) -> GapData:
    """A toy log: input gain ``gain``, an input term ``quad u |u|``, an output sinusoid of amplitude ``wobble``
    (3 Hz) and white noise ``noise``."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(K)
    x = np.zeros(2)
    fam = ToyFamily(False)
    y = np.empty(K)
    for k in range(K):
        y[k] = x[0]
        x = fam.Ad @ x + fam.Bd * (gain * u[k] + quad * u[k] * abs(u[k]))
    y = y + wobble * np.sin(2 * np.pi * 3.0 * np.arange(K) * TS)
    return GapData(f"toy{seed}", np.arange(K) * TS, u, y + noise * rng.standard_normal(K), ("pos",))


def test_noise_free_prediction_is_exact() -> None:
    # reason: the family is affine in the segment state, so one Gauss-Newton step recovers it exactly;
    # residual only from rounding (values ~ 1, so < 1e-9 in units of sigma = 1e-6).
    d = _log(1.0, 0.0, 1)
    p = predict(ToyFamily(False), np.zeros(0), d, np.array([1e-6]), segment_samples=100)
    assert np.max(np.abs(p.residual)) < 1e-3
    assert p.starts.tolist() == list(range(0, 1000, 100))


def test_gap_of_right_model_is_the_noise_floor() -> None:
    # reason: with white noise of known sigma the normalised SSE is chi2 with N - S n dof:
    # gap = 1 - 20/1000 = 0.98 in expectation, sd sqrt(2/1000) = 0.045.
    d = _log(1.0, 0.01, 2)
    p = predict(ToyFamily(False), np.zeros(0), d, np.array([0.01]), segment_samples=100)
    assert noise_floor_gap([p]) == pytest.approx(0.98, abs=1e-12)
    assert pooled_gap([p]) == pytest.approx(0.98, abs=0.15)


def test_fit_recovers_input_gain_and_closes_the_gap() -> None:
    # reason: the data's gain is 1.3; bounded least squares on the prediction error must find it within
    # 1 % (noise 1e-5, within-segment response ~ 1e-3) and bring the held-out gap to the floor (0.98 +- 0.15).
    train, test = [_log(1.3, 1e-5, 3)], [_log(1.3, 1e-5, 4)]
    cfg = GapConfig(segment_s=1.0, noise_std=(1e-5,))
    base = fit_candidate(ToyFamily(False), train, test, cfg)
    fit = fit_candidate(ToyFamily(True), train, test, cfg)
    assert fit.params["gain"] == pytest.approx(1.3, rel=0.01)
    assert base.test_gap > 100.0
    assert fit.test_gap == pytest.approx(0.98, abs=0.15)


def test_censored_values_take_no_part_in_fit_or_gap() -> None:
    # reason: a sensor at the end of its range reports its limit, not the value; clipping the peaks of
    # a noise-free log leaves the right model exact on every valid value (the state fits use the valid
    # values only) and the gap counts valid values only; the same clipped log without the mask is far
    # off (the clipped samples act as outliers of hundreds of sigma)
    from smpc.gap.data import range_censored

    d = _log(1.0, 0.0, 3)
    lim = 0.85 * float(np.max(np.abs(d.y)))
    yc = np.clip(d.y, -lim, lim)
    cens = range_censored(yc, [-lim], [lim])
    assert 0 < int(cens.sum()) < d.K // 4
    masked = GapData("clipped", d.t, d.u, yc, ("pos",), valid=~cens)
    p = predict(ToyFamily(False), np.zeros(0), masked, np.array([1e-6]), segment_samples=100)
    assert p.n_values == d.K - int(cens.sum())
    assert np.all(p.residual[cens[p.index]] == 0.0)
    assert np.max(np.abs(p.residual)) < 1e-3
    # the prediction covers the censored samples too (beyond the limit, where the true value was) in
    # every segment whose valid values determine its state (two or more of them); a segment with none
    # has no state estimate (the minimum-norm fit, zero)
    seg_valid = p.valid.reshape(p.starts.size, p.length).sum(axis=1)
    ok = np.repeat(seg_valid >= 2, p.length) & cens[p.index, 0]
    assert ok.sum() > 0
    assert np.max(np.abs(p.y_pred[ok, 0] - d.y[p.index][ok, 0])) < 1e-8
    unmasked = predict(ToyFamily(False), np.zeros(0), GapData("raw", d.t, d.u, yc, ("pos",)), np.array([1e-6]),
                       segment_samples=100)
    assert unmasked.gap > 1e4


def test_range_censored_marks_both_ends_and_validates() -> None:
    from smpc.errors import ValidationError
    from smpc.gap.data import range_censored

    y = np.array([[-2.0, 0.0], [-1.0, 5.0], [0.0, 9.95], [1.0, 10.0]])
    c = range_censored(y, [-1.0, -np.inf], [1.0, 10.0], [0.0, 0.1])
    assert c.tolist() == [[True, False], [True, False], [False, True], [True, True]]
    with pytest.raises(ValidationError, match="lower"):
        range_censored(y, [1.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValidationError, match="valid"):
        GapData("x", np.arange(10) * TS, np.zeros(10), np.zeros(10), valid=np.ones(9, dtype=bool))


class NestedToy(ToyFamily):
    """The toy with an input gain and an extension: a term ``c u |u|`` (neutral 0) beside the gain."""

    extension = (1,)

    def __init__(self) -> None:
        super().__init__(True)
        self.param_names = ("gain", "quad")
        self.lower, self.upper = np.array([0.1, -1.0]), np.array([5.0, 1.0])
        self.initial, self.diff_step = np.array([1.0, 0.0]), np.array([1e-4, 1e-4])

    def starts(self, hint: dict) -> list[np.ndarray]:
        return [self.initial.copy(), np.array([1.0, 0.3])]

    def simulate_segments(self, theta: Any, data: GapData, starts: np.ndarray, length: int, x0: np.ndarray, *,
                          linearize: bool = False, return_state: bool = False) -> Any:
        X = np.array(x0, dtype=float)
        Y = np.empty((starts.size, length, 1))
        for i in range(length):
            Y[:, i, 0] = X[:, 0]
            u = data.u[starts + i, 0]
            X = X @ self.Ad.T + np.outer(theta[0] * u + theta[1] * u * np.abs(u), self.Bd)
        return (Y, X) if return_state else Y


def test_an_extension_is_fitted_where_the_nested_form_explains_the_gap() -> None:
    # reason: the data have gain 1.3 and a term 0.2 u|u|; the gain alone removes most of the misfit, more than
    # extension_gate (0.5) of it, so the extension is fitted too and both are recovered within 2 % (noise 1e-5)
    train, test = [_log(1.3, 1e-5, 5, quad=0.2)], [_log(1.3, 1e-5, 6, quad=0.2)]
    fit = fit_candidate(NestedToy(), train, test, GapConfig(segment_s=1.0, noise_std=(1e-5,)))
    assert fit.params["gain"] == pytest.approx(1.3, rel=0.02)
    assert fit.params["quad"] == pytest.approx(0.2, rel=0.02)
    assert fit.test_gap == pytest.approx(0.98, abs=0.15)


def test_a_nested_fit_leaves_the_extension_and_a_full_fit_after_it_gives_the_full_numbers() -> None:
    # reason: refine="nested" (the ranking's first pass for a smooth family with an extension) must fit the nested
    # form only: on the log of the test above (gain 1.3, 0.2 u|u|) the extension stays exactly neutral, the gain
    # takes up what it can (not 1.3 within 2 %) and the fit is not polished; a "full" fit after it with the same memo
    # is the full fit without a memo (the same numbers: it reuses the nested least squares)
    from smpc.gap.fitting import FitMemo

    train, test = [_log(1.3, 1e-5, 5, quad=0.2)], [_log(1.3, 1e-5, 6, quad=0.2)]
    cfg = GapConfig(segment_s=1.0, noise_std=(1e-5,))
    memo: FitMemo = {}
    nested = fit_candidate(NestedToy(), train, test, cfg, refine="nested", memo=memo)
    assert nested.params["quad"] == 0.0 and not nested.polished
    assert nested.test_gap > 2.0
    full = fit_candidate(NestedToy(), train, test, cfg, refine="full", memo=memo)
    alone = fit_candidate(NestedToy(), train, test, cfg)
    assert full.polished and np.array_equal(full.theta, alone.theta)
    assert full.nfev < alone.nfev


def test_an_extension_is_left_neutral_where_the_nested_form_explains_little() -> None:
    # reason: here the misfit is mostly an output sinusoid (1e-3, against a response of ~1e-3) that neither
    # parameter can follow, the gain is 1.1 and the data have no u|u| term: the nested fit removes less than
    # half of the misfit and no extension start lowers its cost, so the extension keeps its neutral value
    # exactly and costs fewer evaluations than when the gate forces it (extension_gate = 0)
    train, test = [_log(1.1, 1e-5, 7, wobble=1e-3)], [_log(1.1, 1e-5, 8, wobble=1e-3)]
    cfg = GapConfig(segment_s=1.0, noise_std=(1e-5,))
    nested = fit_candidate(NestedToy(), train, test, cfg)
    forced = fit_candidate(NestedToy(), train, test, GapConfig(segment_s=1.0, noise_std=(1e-5,), extension_gate=0.0))
    assert nested.params["quad"] == 0.0
    assert nested.nfev < forced.nfev
    with pytest.raises(ValidationError, match="^extension_gate"):
        GapConfig(extension_gate=1.5)
