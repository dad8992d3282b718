"""Noise models of the gap diagnosis (issue 24): whitening, AR fits, window medians, the floors under coloured
noise, the power figures, and the diagnosis of a toy with strongly coloured noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
import scipy.stats

from smpc.errors import ValidationError
from smpc.gap import GapConfig, diagnose
from smpc.gap.data import GapData
from smpc.gap.noise import (ChannelNoise, NoiseModel, ar_autocorrelation, noise_from_residuals, noise_from_rest,
                            projected_floors, quantisation_step, whiten_segments)
from smpc.gap.lines import near_mains
from smpc.gap.power import detectable_excess
from tests.smpc.gap.test_prediction import TS
from tests.smpc.gap.test_verdict import ToyLibrary, _coloured_log


def _ar_draws(ar: tuple[float, ...], rows: int, L: int, seed: int) -> np.ndarray:
    """Stationary unit-variance AR segments by the Cholesky factor of the correlation (independent of the
    Levinson recursion the whitening uses)."""
    C = np.linalg.cholesky(scipy.linalg.toeplitz(ar_autocorrelation(ar, L)))
    return np.random.default_rng(seed).standard_normal((rows, L)) @ C.T


def test_ar1_autocorrelation_is_the_closed_form() -> None:
    # reason: for AR(1) rho_k = phi^k exactly
    assert ar_autocorrelation((0.7,), 6) == pytest.approx(0.7 ** np.arange(6), abs=1e-12)


@pytest.mark.parametrize("ar", [(0.9,), (0.5, -0.3), (1.2, -0.5, 0.1)])
def test_whitening_gives_unit_white_innovations(ar: tuple[float, ...]) -> None:
    # reason: the whitening is the exact Cholesky whitening of a stationary segment, so every sample (the first p
    # included) has unit variance and no lag correlation; 20000 draws: the variance's sd is 0.01, a correlation's
    # 0.007, so 0.05 and 0.04 are 5 sd
    e = whiten_segments(_ar_draws(ar, 20000, 40, 1), ar)
    assert np.var(e, axis=0) == pytest.approx(np.ones(40), abs=0.05)
    c = np.corrcoef(e[:, :6].T)
    assert np.max(np.abs(c - np.eye(6))) < 0.04


def test_noise_log_recovers_an_ar1_and_keeps_white_noise_white() -> None:
    # reason: a long log at rest is pure noise: the AR(1) coefficient's sd is sqrt((1 - phi^2) / N) = 0.004 at
    # N = 20000, so 0.02 is 5 sd; white noise gets order 0 by BIC and its sd within 2 % (sd of the estimate 0.5 %)
    rng = np.random.default_rng(3)
    N = 20000
    c = scipy.signal.lfilter([1.0], [1.0, -0.8], rng.standard_normal(N)) * 1e-3
    w = 2e-3 * rng.standard_normal(N)
    d = GapData("rest", np.arange(N) * TS, np.zeros((N, 1)), np.column_stack([c, w]), ("a", "b"))
    m = noise_from_rest([d], d.output_names)
    assert m.source == "noise_log"
    assert len(m.channels[0].ar) >= 1 and m.channels[0].ar[0] == pytest.approx(0.8, abs=0.02)
    assert m.channels[0].std == pytest.approx(1e-3 / math.sqrt(1 - 0.64), rel=0.05)  # sd of AR(1): 1e-3/0.6
    assert m.channels[1].ar == () and m.channels[1].std == pytest.approx(2e-3, rel=0.02)
    with pytest.raises(ValidationError):
        noise_from_rest([], ("a",))


def test_residual_windows_find_colour_and_leave_white_noise_white() -> None:
    # reason: 32 windows of 100 samples of AR(1) noise at 0.6 (plus 30 % white): the model must be coloured with a
    # lag-one correlation near the truth's and the marginal sd within 15 % (the estimate over 32 windows scatters
    # by about 5 %, measured); white windows must give no colour (BIC favours order 0 by about 2 there)
    rng = np.random.default_rng(5)
    x = scipy.signal.lfilter([math.sqrt(1 - 0.36)], [1.0, -0.6], rng.standard_normal(3200)) + 0.3 * rng.standard_normal(3200)
    m, _ = noise_from_residuals([x.reshape(32, 100, 1)], ["a"], [1.0])
    assert m is not None and m.source == "residual_windows"
    rho1 = ar_autocorrelation(m.channels[0].ar, 2)[1]
    assert rho1 == pytest.approx(0.6 / 1.09, abs=0.1)  # lag-1 correlation of AR(1) 0.6 + 30 % white: 0.55
    assert m.channels[0].std == pytest.approx(math.sqrt(1.09), rel=0.15)
    m0, _ = noise_from_residuals([rng.standard_normal((32, 100, 1))], ["a"], [1.0])
    assert m0 is None


def test_a_bin_the_state_fit_removes_leaves_its_group_s_other_bins_in_the_fit() -> None:
    # reason: 28 windows of 100 samples of 80 % AR(1) at 0.7 beside 20 % white noise, a state fit that takes the
    # window's 4th harmonic (its bin depleted to 0 in every window, as the arm's flexible mode on the 200 Hz gauge):
    # the marginal sd of the fitted model must be within 10 % of the truth on every one of 20 draws (measured: at
    # most 6.2 % off, sd 2.6 %). Dropping that bin's whole group (the rule before) moved the lowest fitted frequency
    # from 6 to 12 Hz, below which this colour holds half its variance: 3 of the same 20 draws more than 10 % off,
    # one by 48 % (measured)
    M, L, t = 28, 100, np.arange(100)
    Q, _ = np.linalg.qr(np.column_stack([np.cos(2 * np.pi * 4 * t / L), np.sin(2 * np.pi * 4 * t / L)]))
    Qs = np.broadcast_to(Q, (M, L, 2)).copy()
    C = np.linalg.cholesky(scipy.linalg.toeplitz(0.7 ** np.arange(L)))
    off = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        x = math.sqrt(0.8) * rng.standard_normal((M, L)) @ C.T + math.sqrt(0.2) * rng.standard_normal((M, L))
        x = x - np.einsum("mlk,mk->ml", Qs, np.einsum("mlk,ml->mk", Qs, x))
        m, _ = noise_from_residuals([x.reshape(M, L, 1)], ["a"], [1.0], None, [Qs])
        assert m is not None and not m.channels[0].white
        off.append(abs(m.channels[0].std - 1.0))
    assert max(off) < 0.1


def test_projected_floors_match_monte_carlo() -> None:
    # reason: the closed forms of E||(I - P) n||^2 and E||W (I - P) n||^2 per channel against 4000 draws of AR noise
    # projected on a random orthonormal basis (S = 3 segments, L = 30, p = 2 channels, n = 4 states): the sample
    # means' standard errors are below 0.3, so 1.5 is 5 se; white noise: both N_c - tr G_c
    rng = np.random.default_rng(7)
    S, L, p, n = 3, 30, 2, 4
    Q = np.linalg.qr(rng.standard_normal((S, L * p, n)))[0]
    model = NoiseModel((ChannelNoise(1.0, (0.8,)), ChannelNoise(1.0, ())), "given")
    valid = np.ones((S * L, p), dtype=bool)
    marg, white = projected_floors(Q, valid, model)
    D = 4000
    e = np.stack([_ar_draws((0.8,), D * S, L, 11).reshape(D, S, L), rng.standard_normal((D, S, L))], axis=-1)
    r = e.reshape(D, S, L * p)
    r = r - np.einsum("sln,dsn->dsl", Q, np.einsum("sln,dsl->dsn", Q, r))
    r = r.reshape(D, S, L, p)
    mc = np.sum(r ** 2, axis=(1, 2)).mean(axis=0)
    rw = r.copy()
    rw[..., 0] = whiten_segments(r[..., 0], (0.8,))
    mcw = np.sum(rw ** 2, axis=(1, 2)).mean(axis=0)
    assert marg == pytest.approx(mc, abs=1.5)
    assert white == pytest.approx(mcw, abs=1.5)
    G1 = np.einsum("sla,slb->ab", Q.reshape(S, L, p, n)[:, :, 1], Q.reshape(S, L, p, n)[:, :, 1])
    assert marg[1] == pytest.approx(S * L - np.trace(G1), abs=1.5)


def test_quantisation_step_and_detectable_excess() -> None:
    # reason: readings on a 0.01 grid have that step; noise off the grid has none. For white noise the channel
    # gap's null sd is sqrt(2 / N), so the detectable excess is max(material, (z_{1 - alpha/p} + z_{0.9}) sqrt(2/N))
    y = np.round(np.random.default_rng(1).standard_normal(500), 2)
    assert quantisation_step(y) == pytest.approx(0.01, rel=1e-6)
    assert quantisation_step(np.random.default_rng(1).standard_normal(500)) is None
    short = [_coloured_log(1, K=200, coloured=0.0)]
    from smpc.gap.prediction import predict
    from tests.smpc.gap.test_prediction import ToyFamily

    pr = [predict(ToyFamily(False), np.zeros(0), d, np.array([1e-3]), segment_samples=50) for d in short]
    z = scipy.stats.norm.isf(0.01) + scipy.stats.norm.isf(0.1)
    assert detectable_excess(pr, 0.01, 0.15)["y"] == pytest.approx(max(0.15, z * math.sqrt(2 / 200)), rel=1e-9)


def test_strongly_coloured_noise_is_none_and_the_noise_model_says_so() -> None:
    # reason (issue 24, class 1): exact-model data whose noise is mostly AR(1) at 0.9 (3 x the white part's sd): the
    # model-free white floor sees the colour as a gap (excess ~ 1 floor unit: material), the window medians of
    # the base residual find the colour and the verdict is none; a noise log at rest gives the same verdict and says
    # it was the source
    cfg = GapConfig(segment_s=0.5)
    tr, te = [_coloured_log(1, coloured=3.0)], [_coloured_log(2, coloured=3.0)]
    white = diagnose(tr, te, ToyLibrary(), GapConfig(segment_s=0.5, noise_model="white"))
    assert white.material
    d = diagnose(tr, te, ToyLibrary(), cfg)
    assert d.verdict == "none" and not d.material
    assert d.noise["source"] == "residual_windows" and d.noise["channels"]["y"]["order"] >= 1
    assert d.detectable is not None and d.detectable["y"] >= 0.15
    doc = d.as_dict()
    assert set(doc["seconds"]) >= {"total", "noise", "baseline", "candidates", "selection", "power", "answer"}
    # a log at rest: the same sensor noise alone (white sd 1e-3 plus 3e-3 of AR(1) at 0.9)
    g = np.random.default_rng(9)
    noise = 1e-3 * (g.standard_normal(4000) + 3.0 * scipy.signal.lfilter([math.sqrt(1 - 0.81)], [1.0, -0.9],
                                                                           g.standard_normal(4000)))
    rest = GapData("rest", np.arange(4000) * TS, np.zeros((4000, 1)), noise[:, None], ("y",))
    n = diagnose(tr, te, ToyLibrary(), cfg, noise=noise_from_rest([rest], ("y",)))
    assert n.verdict == "none" and n.noise["source"] == "noise_log"


def test_strong_colour_in_100_sample_windows_is_none_on_eight_draws() -> None:
    # reason (issue 24, class 1, on draws the set was not tuned on): the toy's AR(0.9) + white noise (an ARMA(1, 1))
    # in windows of 100 samples (1 s segments at 100 Hz, as 0.5 s at 200 Hz). Four bins per group of the window
    # medians left 12 groups there, which capped the AR order at 2, and one of these eight draws (logs 11 / 12) was
    # called a gap (measured); with groups enough for MAX_ORDER (16) the order reaches 3 on most draws and every
    # draw is none
    cfg = GapConfig(segment_s=1.0)
    orders = []
    for s in range(1, 9):
        d = diagnose([_coloured_log(2 * s + 1, coloured=3.0)], [_coloured_log(2 * s + 2, coloured=3.0)], ToyLibrary(),
                     cfg)
        assert d.verdict == "none", (s, d.reason)
        assert d.noise["residual_windows"]["samples"] == 100
        orders.append(d.noise["channels"]["y"]["order"])
    assert max(orders) > 2


def _with_line(d: GapData, f: float, amp: float, phase: float) -> GapData:
    return GapData(d.name, d.t, d.u, d.y + amp * np.sin(2 * math.pi * f * d.t + phase)[:, None], d.output_names)


def test_mains_pickup_is_found_removed_and_reported() -> None:
    # reason (issue 24): a coherent line of 1.5 x the white noise's sd on exact-model data leaves 1.1 floor units
    # (amplitude^2 / 2 over sigma^2) under the white floor: material. At 20 Hz (60 Hz hum's 2nd harmonic, 120 Hz,
    # aliased at 100 Hz sampling) the
    # diagnosis finds it in every log (window-median periodogram 8 x its neighbours, per-window phasors coherent),
    # removes each log's fitted sinusoid and the verdict is none, with the line's frequency (within a grid step,
    # 0.01 bin) and amplitude (within 10 %: its least-squares sd is sigma sqrt(2 / K) = 3 % of it) reported. The
    # same line at 23 Hz, near no mains harmonic nor alias, is not removed by default (a self-sustained oscillation
    # of a loop is as coherent), only with ``line_mains_hz=None``
    def logs(f: float) -> tuple[list[GapData], list[GapData]]:
        return ([_with_line(_coloured_log(1, coloured=0.0), f, 1.5e-3, 0.3)],
                [_with_line(_coloured_log(2, coloured=0.0), f, 1.5e-3, 2.0)])

    tr, te = logs(20.0)
    white = diagnose(tr, te, ToyLibrary(), GapConfig(segment_s=0.5, noise_model="white"))
    assert white.material
    d = diagnose(tr, te, ToyLibrary(), GapConfig(segment_s=0.5))
    assert d.verdict == "none" and not d.material
    (line,) = d.noise["lines"]
    assert line["hz"] == pytest.approx(20.0, abs=0.02)
    assert all(a == pytest.approx(1.5e-3, rel=0.1) for a in line["amplitude"].values())
    tr, te = logs(23.0)
    d = diagnose(tr, te, ToyLibrary(), GapConfig(segment_s=0.5))
    assert "lines" not in d.noise and d.material
    d = diagnose(tr, te, ToyLibrary(), GapConfig(segment_s=0.5, line_mains_hz=None))
    assert d.verdict == "none" and d.noise["lines"][0]["hz"] == pytest.approx(23.0, abs=0.02)


def test_mains_harmonics_and_their_aliases() -> None:
    # reason: aliases by hand: 60 Hz at 100 Hz sampling shows at 40 Hz and its 2nd harmonic (120 Hz) at 20 Hz; 50
    # Hz's 3rd (150 Hz) is the Nyquist frequency of 300 Hz sampling and shows at 100 Hz at 250 Hz; 16.3 Hz at 200 Hz
    # is none of them (nearest: 20 Hz, the 3rd and 7th of 60 Hz aliased, 3.7 Hz away against tolerances of 0.9
    # and 2.1 Hz plus the 0.5 Hz resolution); 0.5 % of 50 Hz is 0.25 Hz (at 200 Hz 50.3 Hz is also the 3rd harmonic's
    # alias, within 0.75 Hz)
    assert near_mains(40.0, 0.01, (60.0,), 0.0) and near_mains(20.0, 0.01, (60.0,), 0.0)
    assert near_mains(150.0, 1 / 300.0, (50.0,), 0.0) and near_mains(100.0, 1 / 250.0, (50.0,), 0.0)
    assert not near_mains(16.3, 0.005, (50.0, 60.0), 0.5)
    assert near_mains(50.2, 0.001, (50.0,), 0.0) and not near_mains(50.3, 0.001, (50.0,), 0.0)  # at 1 kHz: no alias
    with pytest.raises(ValidationError, match="line_mains_hz"):
        GapConfig(line_mains_hz=(50.0, -1.0))


def test_a_line_of_random_phase_per_window_is_not_pickup() -> None:
    # reason: a resonance excited window by window has no common phase: the same 20 Hz power (where 60 Hz hum's 2nd
    # harmonic shows at 100 Hz) with a fresh random phase in every 0.5 s window is not removed as pickup (coherence about 1 / M),
    # so it stays a material gap
    def jumbled(seed: int) -> GapData:
        d = _coloured_log(seed, coloured=0.0)
        ph = np.repeat(np.random.default_rng(seed + 50).uniform(0, 2 * math.pi, d.K // 50 + 1), 50)[:d.K]
        return GapData(d.name, d.t, d.u, d.y + 1.5e-3 * np.sin(2 * math.pi * 20.0 * d.t + ph)[:, None], d.output_names)

    d = diagnose([jumbled(1)], [jumbled(2)], ToyLibrary(), GapConfig(segment_s=0.5))
    assert "lines" not in d.noise and d.material
