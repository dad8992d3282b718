"""Localisation statistics on signals with a known answer (generic: no plant)."""

from __future__ import annotations

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.gap.data import GapData, estimate_noise_std
from smpc.gap.family import RegimeSpec
from smpc.gap.localize import (band_power_test, benjamini_hochberg, holm, input_cross_correlation, ljung_box,
                               localize)
from smpc.gap.prediction import Prediction

FS = 500.0  # Hz
N = 5000


def _prediction(residual: np.ndarray, u: np.ndarray, seed: int = 0) -> Prediction:
    """A Prediction whose normalised residual is ``residual`` (2 channels, sigma = 1)."""
    K = residual.shape[0]
    t = np.arange(K) / FS
    # measured outputs: smooth signals (the regimes are defined on them), independent of the residual
    y = np.column_stack([np.sin(2 * np.pi * 0.3 * t), 0.02 * np.sin(2 * np.pi * 1.1 * t)])
    d = GapData("synthetic", t, u, y, ("a", "b"))
    L = 250
    S = K // L
    idx = np.arange(S * L)
    return Prediction(d, np.ones(2), np.arange(S) * L, L, idx, y[idx] - residual[idx], residual[idx], np.zeros((S, 4)), 4)


def test_white_residual_is_not_flagged() -> None:
    # reason: under the null every test holds its level; with Holm at 1 % a seeded white
    # residual must flag nothing, and each band ratio is 1 within its chi2 spread.
    rng = np.random.default_rng(11)
    r = rng.standard_normal((N, 2))
    u = rng.standard_normal(N)
    loc = localize([_prediction(r, u)], RegimeSpec(input_limit=10.0), alpha=0.01)
    assert not loc.significant
    for f in loc.of_kind("band"):
        assert f.statistic == pytest.approx(1.0, abs=6.0 / np.sqrt(f.details["bins"]))
    Q, p = ljung_box(r[:, 0], 20)
    assert p > 0.01  # chi2(20): Q below 37.6 at 1 %
    assert Q == pytest.approx(20.0, abs=20.0)  # E[Q] = h, sd sqrt(2h) = 6.3


def test_sinusoidal_residual_flags_its_band_only() -> None:
    # reason: a 12 Hz sine of amplitude 0.5 adds 0.125 / (bin width) of power to the 8-16 Hz band
    # (ratio >> margin); the other bands stay white.
    rng = np.random.default_rng(12)
    r = rng.standard_normal((N, 2))
    t = np.arange(N) / FS
    r[:, 1] += 0.5 * np.sin(2 * np.pi * 12.0 * t)
    loc = localize([_prediction(r, rng.standard_normal(N))], RegimeSpec(input_limit=10.0), alpha=0.01)
    flagged = [(f.name, f.channel) for f in loc.flagged("band")]
    assert flagged == [("8-16 Hz", "b")]
    band = next(f for f in loc.of_kind("band") if f.name == "8-16 Hz" and f.channel == "b")
    # expected ratio 1 + N A^2 / 4 / B (periodogram of a sine: N A^2 / 4 in one bin)
    B = band.details["bins"]
    assert band.statistic == pytest.approx(1 + N * 0.25 / 4 / B, rel=0.15)


def test_delay_gives_cross_correlation_peak_at_its_lag() -> None:
    # reason: r_k = 0.3 u_{k-7} + e_k: corr(r_k, u_{k-7}) = 0.3 / sqrt(1.09) = 0.287, other lags ~ 0.
    rng = np.random.default_rng(13)
    u = rng.standard_normal(N)
    r = 0.3 * np.concatenate([np.zeros(7), u[:-7]]) + rng.standard_normal(N)
    rho, lag, p = input_cross_correlation(r, u, 25)
    assert lag == 7
    assert rho[6] == pytest.approx(0.3 / np.sqrt(1.09), abs=0.04)  # 3 sd of rho = 3/sqrt(N)
    assert p < 1e-10


def test_ljung_box_flags_ar1() -> None:
    # reason: AR(1) with phi = 0.3 has rho_1 = 0.3, so Q ~ N 0.09 = 450 >> chi2(20) quantiles.
    rng = np.random.default_rng(14)
    e = rng.standard_normal(N)
    x = np.empty(N)
    x[0] = e[0]
    for k in range(1, N):
        x[k] = 0.3 * x[k - 1] + e[k]
    Q, p = ljung_box(x, 20)
    assert Q == pytest.approx(N * 0.3 ** 2 / (1 - 0.3 ** 2) * (1 - 0.3 ** 2), rel=0.3)
    assert p < 1e-12


def test_band_power_of_white_noise_is_one() -> None:
    # reason: the periodogram of unit white noise has mean 1 per bin; over B bins the mean has sd 1/sqrt(B).
    rng = np.random.default_rng(15)
    ratio, p, B = band_power_test(rng.standard_normal(N), FS, (10.0, 100.0))
    assert B == 900  # (100 - 10) Hz / (500 / 5000) Hz
    assert ratio == pytest.approx(1.0, abs=4 / np.sqrt(B))


def test_holm_and_bh_adjusted_values() -> None:
    # reason: hand computation. Holm: sorted p (0.01, 0.03, 0.04) x (3, 2, 1) = (0.03, 0.06, 0.04) -> running max
    # (0.03, 0.06, 0.06). BH: p m / rank = (0.03, 0.045, 0.04) -> cumulative min from the top (0.03, 0.04, 0.04).
    p = [0.01, 0.04, 0.03]
    assert holm(p) == pytest.approx([0.03, 0.06, 0.06], abs=1e-12)
    assert benjamini_hochberg(p) == pytest.approx([0.03, 0.04, 0.04], abs=1e-12)


def test_noise_std_estimate_ignores_smooth_signal() -> None:
    # reason: the 4th difference removes a 3 Hz sine of amplitude 1 to (2 pi 3 / 500)^4 = 5e-5 of its
    # amplitude; the MAD estimate of sigma = 0.01 has ~1.7 % sd at N = 5000.
    rng = np.random.default_rng(16)
    t = np.arange(N) / FS
    y = np.sin(2 * np.pi * 3 * t) + 0.01 * rng.standard_normal(N)
    assert estimate_noise_std(y)[0] == pytest.approx(0.01, rel=0.06)


def test_bad_input_names_the_field() -> None:
    # reason: the error must name the offending argument
    with pytest.raises(ValidationError, match="^correction"):
        localize([_prediction(np.zeros((N, 2)), np.zeros(N))], RegimeSpec(), correction="bonferroni")
    with pytest.raises(ValidationError, match="^u"):
        input_cross_correlation(np.zeros(100), np.zeros(50), 5)


def test_noise_std_estimate_is_unbiased_and_efficient_on_quantised_noise() -> None:
    # reason: the arm's potentiometer noise (2 mV through the 16-bit ADC, 6.6 LSB) over K = 2500 samples:
    # the screened RMS of Delta^4 y has sd ~1/sqrt(2K) = 1.4 %; over 40 logs its mean is within 1 % of the true
    # sigma and its scatter below 2.5 %, smaller than the plain MAD estimator's on the same logs
    rng = np.random.default_rng(5)
    q, sigma, K = 3.63e-4, 2.38e-3, 2500
    est, mads = [], []
    for _ in range(40):
        y = q * np.round((0.3 * np.sin(np.arange(K) * 0.004) + sigma * rng.standard_normal(K)) / q)
        est.append(estimate_noise_std(y)[0])
        d4 = np.diff(y, 4)
        mads.append(1.4826 * np.median(np.abs(d4 - np.median(d4))) / np.sqrt(70))
    est, mads = np.array(est), np.array(mads)
    true = np.sqrt(sigma ** 2 + q ** 2 / 12)
    assert abs(np.mean(est) / true - 1) < 0.01
    assert np.std(est) / true < 0.025
    assert np.std(est) < np.std(mads)


def test_noise_std_estimate_screens_spikes_and_steps() -> None:
    # reason: 1 % spikes of 50 sigma and two reference steps would double a plain RMS; the screen removes them
    rng = np.random.default_rng(6)
    y = 0.01 * rng.standard_normal(N)
    y[rng.choice(N, N // 100, replace=False)] += 0.5
    y[N // 3:] += 2.0
    y[2 * N // 3:] -= 3.0
    assert estimate_noise_std(y)[0] == pytest.approx(0.01, rel=0.06)


def test_censored_values_do_not_dilute_regime_and_window_energies() -> None:
    # reason: a censored value (a sensor at its range end) carries no residual (zero by construction); the
    # regime and window energies are means over the values that count, so censoring a third of channel b
    # leaves a constant residual of 2 at energy 4 (a dilution would give 4 * (1 - 1/6) = 3.33)
    from smpc.gap.localize import regime_energy

    K = 5000
    r = np.full((K, 2), 2.0)
    t = np.arange(K) / FS
    y = np.column_stack([np.sin(2 * np.pi * 0.3 * t), 0.02 * np.sin(2 * np.pi * 1.1 * t)])
    valid = np.ones((K, 2), dtype=bool)
    valid[: K // 3, 1] = False
    d = GapData("censored", t, np.random.default_rng(3).standard_normal(K), y, ("a", "b"), valid=valid)
    r[~valid] = 0.0
    L = 250
    S = K // L
    idx = np.arange(S * L)
    p = Prediction(d, np.ones(2), np.arange(S) * L, L, idx, y[idx] - r[idx], r[idx], np.zeros((S, 4)), 0)
    spec = RegimeSpec(input_limit=10.0)
    for name, (mean, samples, values) in regime_energy([p], spec).items():
        if values:
            assert mean == pytest.approx(4.0, rel=1e-12), name
            assert samples <= values <= 2 * samples
    loc = localize([p], spec)
    for f in loc.of_kind("window"):
        assert f.statistic == pytest.approx(4.0, rel=1e-12)
    for f in loc.of_kind("regime"):
        assert f.details["samples"] <= K
