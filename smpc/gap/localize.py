"""Where the gap lies: statistics of the normalised prediction residual, with corrected flags.

Every statistic works on residuals in units of the channel's noise floor, whitened by the channel's noise
model (:attr:`smpc.gap.prediction.Prediction.white_residual`: the residual itself for white noise), so that
under "no gap" they are white with unit variance whatever the sensor noise's colour. Tests and their null
distributions:

* channel whiteness: Ljung-Box ``Q = N (N + 2) sum_k rho_k^2 / (N - k)`` against the distribution of
  ``Q`` for white noise with the segment states projected out (:func:`ljung_box_reference`; ``chi2(h)``
  is the reference only for iid residuals);
* residual-input cross-correlation at lags 1..M (input leading): ``z = sqrt(N) rho(tau)``
  is standard normal for a white residual whatever the input's colour; the max-|z| test
  is Bonferroni-corrected over the lags and the peak lag is reported;
* bands: periodogram power of the residual in a frequency band over the noise floor,
  ``2 B ratio ~ chi2(2 B)`` (B periodogram bins);
* time windows (the shooting segments): ``sum r^2 ~ chi2(L p - n)``;
* regimes (hub velocity near zero / moving / reversals / direction, deflection amplitude,
  torque near saturation): ``sum r^2 ~ chi2(count p)``, and an F test against the rest.

Floor-based tests (bands, windows, regimes) also need a practical margin
(``ratio >= margin``), because the floor is itself estimated from the data.
All p-values of one diagnosis are corrected together by Holm's step-down
method (family-wise error rate ``alpha``); Benjamini-Hochberg (false-discovery
rate) is available.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import scipy.linalg
import scipy.signal
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.gap.family import RegimeSpec
from smpc.gap.noise import ar_autocorrelation, whiten_segments
from smpc.gap.prediction import Prediction

__all__ = ["ljung_box", "input_cross_correlation", "band_power_test", "holm", "benjamini_hochberg",
           "fit_percent", "h1_estimate", "regime_masks", "Finding", "Localization", "localize",
           "DEFAULT_BANDS_HZ"]

#: Octave band edges [Hz] (cut at the Nyquist frequency).
DEFAULT_BANDS_HZ = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0)


def _vec(name: str, x: ArrayLike) -> NDArray[np.float64]:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.size < 8 or not np.all(np.isfinite(a)):
        raise ValidationError(name, f"expected at least 8 finite values, got {a.size}")
    return a


def _ljung_box_many(x: NDArray[np.float64], h: int) -> NDArray[np.float64]:
    """Ljung-Box statistics of each row of ``x`` (M, N)."""
    N = x.shape[1]
    x = x - x.mean(axis=1, keepdims=True)
    d = np.maximum(np.einsum("mn,mn->m", x, x), 1e-300)
    rho = np.stack([np.einsum("mn,mn->m", x[:, k:], x[:, :-k]) for k in range(1, h + 1)], axis=1) / d[:, None]
    return N * (N + 2) * np.sum(rho ** 2 / (N - np.arange(1, h + 1))[None, :], axis=1)


def ljung_box_reference(pred: Prediction, channel: int, Q: float, lags: int = 20, draws: int = 300,
                        seed: int = 20261217) -> tuple[float, float, float]:
    """p-value of a Ljung-Box statistic of a multiple-shooting residual against its own null distribution.

    Under an exact model the residual is white noise with each segment's fitted state projected out
    (``r = (I - Q Q') e`` per segment, ``Q`` = :attr:`Prediction.state_basis`): it is not iid, its
    autocorrelations are biased and ``Q`` is not ``chi2(h)``. Measured on the arm's one-mode model at
    200 Hz (4 states per 100-sample segment, 4000 draws): mean ``Q`` 25.3 instead of 20, and the
    ``chi2(20)`` test rejected 5.4 % of exact-model residuals at the 1 % level. The reference here is
    ``draws`` such projected noise residuals (seeded, deterministic; coloured by the prediction's noise model and
    whitened as :attr:`Prediction.white_residual` is, where the model is coloured), summarised by the scaled
    chi-square with their mean and variance (Satterthwaite): ``Q / a ~ chi2(nu)``, ``a nu = mean``,
    ``2 a^2 nu = var``.

    Returns
    -------
    (p_value, mean, variance) : the reference's p-value for ``Q`` and its moments.
    """
    B = pred.state_basis
    S, L = pred.starts.size, pred.length
    p = pred.residual.shape[1]
    N = S * L
    h = int(min(lags, N // 4))
    rng = np.random.default_rng(seed)
    valid = pred.valid.reshape(S, L * p)
    e = rng.standard_normal((draws, S, L * p))
    noise = pred.noise
    coloured = noise is not None and not noise.white
    if noise is not None and coloured:  # the channels' coloured noise, unit marginal variance (Cholesky factor of its correlation)
        e = e.reshape(draws, S, L, p)
        for c, ch in enumerate(noise.channels):
            if ch.ar:
                C = np.linalg.cholesky(scipy.linalg.toeplitz(ar_autocorrelation(ch.ar, L)))
                e[..., c] = e[..., c] @ C.T
        e = e.reshape(draws, S, L * p)
    e = e * valid[None]
    if B is not None:
        e = e - np.einsum("sln,msn->msl", B, np.einsum("sln,msl->msn", B, e))
    x = e.reshape(draws, S, L, p)[..., channel]
    if noise is not None and coloured:
        x = whiten_segments(x, noise.channels[channel].ar)
    x = x.reshape(draws, N)
    q = _ljung_box_many(x, h)
    mean, var = float(np.mean(q)), float(np.var(q))
    a = var / (2.0 * mean) if mean > 0 else 1.0
    nu = mean / a if a > 0 else float(h)
    return float(scipy.stats.chi2.sf(Q / a, nu)), mean, var


def ljung_box(r: ArrayLike, lags: int = 20) -> tuple[float, float]:
    """Ljung-Box portmanteau test of whiteness.

    Parameters
    ----------
    r : (N,) array
        Residual (any units).
    lags : int
        Number of autocorrelation lags h.

    Returns
    -------
    (Q, p_value)
        ``Q = N (N + 2) sum_{k=1}^{h} rho_k^2 / (N - k)`` and ``P(chi2(h) >= Q)``.
    """
    x = _vec("r", r)
    N = x.size
    h = int(min(lags, N // 4))
    if h < 1:
        raise ValidationError("lags", f"needs N >= 4 per lag, got N={N}")
    x = x - x.mean()
    d = float(x @ x)
    if d == 0:
        return 0.0, 1.0
    rho = np.array([float(x[k:] @ x[:-k]) / d for k in range(1, h + 1)])
    Q = float(N * (N + 2) * np.sum(rho ** 2 / (N - np.arange(1, h + 1))))
    return Q, float(scipy.stats.chi2.sf(Q, h))


def input_cross_correlation(r: ArrayLike, u: ArrayLike, max_lag: int) -> tuple[NDArray[np.float64], int, float]:
    """Cross-correlation of a residual with the input leading by 1..``max_lag`` samples.

    Parameters
    ----------
    r, u : (N,) arrays
    max_lag : int

    Returns
    -------
    rho : (max_lag,) array
        ``rho[tau - 1] = corr(r_k, u_{k - tau})``.
    peak_lag : int
        Lag of the largest ``|rho|`` [samples].
    p_value : float
        Bonferroni-corrected over lags: ``min(1, M * 2 (1 - Phi(sqrt(N) max|rho|)))``.
    """
    x = _vec("r", r)
    v = _vec("u", u)
    if x.size != v.size:
        raise ValidationError("u", f"expected {x.size} values like r, got {v.size}")
    M = int(max(1, min(max_lag, x.size // 4)))
    x = x - x.mean()
    v = v - v.mean()
    sx, sv = float(np.sqrt(x @ x)), float(np.sqrt(v @ v))
    if sx == 0 or sv == 0:
        return np.zeros(M), 1, 1.0
    rho = np.array([float(x[t:] @ v[:-t]) / (sx * sv) for t in range(1, M + 1)])
    k = int(np.argmax(np.abs(rho)))
    z = math.sqrt(x.size) * abs(rho[k])
    p = min(1.0, M * 2.0 * float(scipy.stats.norm.sf(z)))
    return rho, k + 1, p


def band_power_test(r: ArrayLike, fs: float, band: tuple[float, float]) -> tuple[float, float, int]:
    """Residual power in a band relative to a unit white floor.

    Parameters
    ----------
    r : (N,) array
        Residual in noise-floor units (white unit variance under the null).
    fs : float
        Sampling frequency [Hz].
    band : (f_lo, f_hi)
        [Hz]; bins with ``f_lo <= f < f_hi``.

    Returns
    -------
    (ratio, p_value, bins)
        Mean periodogram ordinate / 1 (the floor), ``P(chi2(2B) >= 2 B ratio)``, and B.
    """
    x = _vec("r", r)
    N = x.size
    X = np.fft.rfft(x - x.mean())
    f = np.fft.rfftfreq(N, 1.0 / fs)
    P = (np.abs(X) ** 2) / N  # E = 1 for unit white noise
    sel = (f >= band[0]) & (f < band[1]) & (f > 0) & (f < fs / 2)
    B = int(np.count_nonzero(sel))
    if B == 0:
        return float("nan"), 1.0, 0
    ratio = float(np.mean(P[sel]))
    return ratio, float(scipy.stats.chi2.sf(2 * B * ratio, 2 * B)), B


def holm(p: ArrayLike) -> NDArray[np.float64]:
    """Holm step-down adjusted p-values (family-wise error rate)."""
    a = np.asarray(p, dtype=float).reshape(-1)
    m = a.size
    if m == 0:
        return a
    order = np.argsort(a)
    adj = np.empty(m)
    run = 0.0
    for i, j in enumerate(order):
        run = max(run, min(1.0, (m - i) * a[j]))
        adj[j] = run
    return adj


def benjamini_hochberg(p: ArrayLike) -> NDArray[np.float64]:
    """Benjamini-Hochberg adjusted p-values (false-discovery rate)."""
    a = np.asarray(p, dtype=float).reshape(-1)
    m = a.size
    if m == 0:
        return a
    order = np.argsort(a)
    ranked = a[order] * m / np.arange(1, m + 1)
    ranked = np.minimum.accumulate(ranked[::-1])[::-1]
    adj = np.empty(m)
    adj[order] = np.minimum(ranked, 1.0)
    return adj


def fit_percent(y: ArrayLike, y_pred: ArrayLike) -> float:
    """NRMSE fit ``100 (1 - ||y - y_pred|| / ||y - mean(y)||)`` [%] (100 = perfect, can be negative)."""
    a, b = _vec("y", y), _vec("y_pred", y_pred)
    d = float(np.linalg.norm(a - a.mean()))
    return float(100.0 * (1.0 - np.linalg.norm(a - b) / d)) if d > 0 else float("nan")


def h1_estimate(u: ArrayLike, y: ArrayLike, fs: float, nperseg: int) -> tuple[NDArray[np.float64], NDArray[np.complex128], NDArray[np.float64]]:
    """H1 frequency-response estimate ``S_uy / S_uu`` and the coherence (Welch, Hann, 50 % overlap).

    Returns
    -------
    f [Hz], H (complex, output units per input unit), coherence in [0, 1].
    """
    a, b = _vec("u", u), _vec("y", y)
    nper = int(min(nperseg, a.size))
    f, Suu = scipy.signal.welch(a, fs, nperseg=nper)
    _, Suy = scipy.signal.csd(a, b, fs, nperseg=nper)
    _, C = scipy.signal.coherence(a, b, fs, nperseg=nper)
    H = np.where(Suu > 0, Suy / np.where(Suu > 0, Suu, 1.0), 0.0)
    return f, H, C


def _velocity(theta: NDArray[np.float64], Ts: float) -> NDArray[np.float64]:
    win = int(max(5, 2 * round(0.01 / Ts) + 1))
    if win >= theta.size:
        return np.gradient(theta, Ts)
    return scipy.signal.savgol_filter(theta, win, 2, deriv=1, delta=Ts)


def regime_masks(pred: Prediction, spec: RegimeSpec, deflection_max: float | None = None) -> dict[str, NDArray[np.bool_]]:
    """Boolean masks over the prediction's samples, one per operating regime.

    Regimes: ``velocity:near_zero``, ``velocity:moving``, ``velocity:reversal``, ``direction:positive``,
    ``direction:negative``, ``deflection:low|mid|high`` (thirds of ``deflection_max``, default the
    log's max), ``torque:near_saturation``, ``torque:below_saturation``.
    """
    d = pred.data
    idx = pred.index
    th = d.y[:, spec.position_channel]
    v = _velocity(th, d.Ts)[idx]
    masks: dict[str, NDArray[np.bool_]] = {}
    vt = spec.velocity_threshold
    masks["velocity:near_zero"] = np.abs(v) < vt
    masks["velocity:moving"] = np.abs(v) >= vt
    vs = _velocity(th, d.Ts)
    sgn = np.sign(np.where(np.abs(vs) >= 0.2 * vt, vs, 0.0))
    nz = np.flatnonzero(sgn)
    rev = np.zeros(d.K, dtype=bool)
    if nz.size > 1:
        flips = nz[1:][sgn[nz[1:]] != sgn[nz[:-1]]]
        wn = int(round(spec.reversal_window_s / d.Ts))
        for f in flips:
            rev[max(0, f - wn):f + wn + 1] = True
    masks["velocity:reversal"] = rev[idx]
    masks["direction:positive"] = v >= vt
    masks["direction:negative"] = v <= -vt
    if spec.deflection_channel is not None:
        wabs = np.abs(d.y[idx, spec.deflection_channel])
        wm = float(deflection_max if deflection_max else np.max(np.abs(d.y[:, spec.deflection_channel])))
        if wm > 0:
            masks["deflection:low"] = wabs < wm / 3
            masks["deflection:mid"] = (wabs >= wm / 3) & (wabs < 2 * wm / 3)
            masks["deflection:high"] = wabs >= 2 * wm / 3
    if spec.input_limit is not None:
        ua = np.abs(d.u[idx, 0])
        masks["torque:near_saturation"] = ua >= spec.near_limit * spec.input_limit
        masks["torque:below_saturation"] = ua < spec.near_limit * spec.input_limit
    return masks


@dataclass(frozen=True)
class Finding:
    """One localisation test.

    Attributes
    ----------
    kind : {"whiteness", "input_xcorr", "band", "window", "regime"}
    name : str
        Channel, band ``"4-8 Hz"``, window ``"log:t0-t1"`` or regime ``"velocity:near_zero"``.
    log : str
        Log name (``"*"`` when pooled over logs).
    channel : str
        Output channel (``"*"``: all channels pooled).
    statistic : float
        Q, max |z|, power ratio or energy ratio (1 = noise floor) depending on ``kind``.
    p_value, p_adjusted : float
    flagged : bool
        ``p_adjusted < alpha`` (and ``statistic >= margin`` for floor-based tests).
    details : dict
        Kind-specific figures (peak lag, H1 magnitudes, coherence, share of energy, ...).
    """

    kind: str
    name: str
    log: str
    channel: str
    statistic: float
    p_value: float
    p_adjusted: float
    flagged: bool
    details: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "log": self.log, "channel": self.channel,
                "statistic": _num(self.statistic), "p_value": _num(self.p_value), "p_adjusted": _num(self.p_adjusted),
                "flagged": self.flagged, **{k: _num(v) if isinstance(v, float) else v for k, v in self.details.items()}}


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)


@dataclass(frozen=True)
class Localization:
    """All localisation findings of one model on a set of logs.

    Attributes
    ----------
    findings : tuple of Finding
    alpha : float
    correction : {"holm", "bh"}
    """

    findings: tuple[Finding, ...]
    alpha: float
    correction: str

    @property
    def significant(self) -> bool:
        """True when any finding is flagged."""
        return any(f.flagged for f in self.findings)

    def flagged(self, kind: str | None = None) -> list[Finding]:
        return [f for f in self.findings if f.flagged and (kind is None or f.kind == kind)]

    def of_kind(self, kind: str) -> list[Finding]:
        return [f for f in self.findings if f.kind == kind]

    def as_dict(self) -> dict[str, Any]:
        groups = {"channels": ("whiteness", "input_xcorr"), "bands": ("band",), "windows": ("window",),
                  "regimes": ("regime",)}
        out: dict[str, Any] = {"alpha": self.alpha, "correction": self.correction, "significant": self.significant}
        for key, kinds in groups.items():
            out[key] = [f.as_dict() for f in self.findings if f.kind in kinds]
        return out


def band_energy(preds: Sequence[Prediction], band: tuple[float, float], channel: int) -> tuple[float, int]:
    """Pooled periodogram power ratio of ``channel`` in ``band`` over logs and its bin count."""
    tot, nb = 0.0, 0
    for p in preds:
        ratio, _, B = band_power_test(p.white_residual[:, channel], 1.0 / p.data.Ts, band)
        if B:
            tot += ratio * B
            nb += B
    return (tot / nb if nb else float("nan")), nb


def regime_energy(preds: Sequence[Prediction], spec: RegimeSpec,
                  deflection_max: float | None = None) -> dict[str, tuple[float, int, int]]:
    """Per regime: pooled mean squared normalised residual over the values that count (all channels,
    censored values left out), the number of samples and the number of values that count."""
    acc: dict[str, list[float]] = {}
    for p in preds:
        e = np.sum(p.white_residual ** 2, axis=1)
        nv = np.count_nonzero(p.valid, axis=1)
        for name, m in regime_masks(p, spec, deflection_max).items():
            a = acc.setdefault(name, [0.0, 0.0, 0.0])
            a[0] += float(np.sum(e[m]))
            a[1] += float(np.count_nonzero(m))
            a[2] += float(np.sum(nv[m]))
    return {k: ((v[0] / v[2]) if v[2] else float("nan"), int(v[1]), int(v[2])) for k, v in acc.items()}


def localize(preds: Sequence[Prediction], spec: RegimeSpec, *, alpha: float = 0.01, correction: str = "holm",
             margin: float = 1.25, lb_lags: int = 20, xcorr_lag_s: float = 0.05,
             bands_hz: Sequence[float] = DEFAULT_BANDS_HZ, h1_nperseg_s: float = 1.0,
             deflection_max: float | None = None) -> Localization:
    """Localise the gap of one model over several logs.

    Parameters
    ----------
    preds : sequence of Prediction
        The model's multiple-shooting predictions (one per log).
    spec : RegimeSpec
    alpha : float
        Level of the corrected tests.
    correction : {"holm", "bh"}
        Holm (family-wise error rate, default) or Benjamini-Hochberg (false-discovery rate).
    margin : float
        Minimum ratio to the noise floor for a floor-based test to flag.
    lb_lags : int
        Ljung-Box lags.
    xcorr_lag_s : float
        Largest input lead of the cross-correlation test [s].
    bands_hz : sequence of float
        Band edges [Hz].
    h1_nperseg_s : float
        Welch segment length of the H1 estimates [s].
    deflection_max : float, optional
        Scale of the deflection regimes (default: each log's max).

    Returns
    -------
    Localization
    """
    if correction not in ("holm", "bh"):
        raise ValidationError("correction", f"expected 'holm' or 'bh', got {correction!r}")
    if not preds:
        raise ValidationError("preds", "need at least one prediction")
    raw: list[tuple[str, str, str, str, float, float, bool, dict[str, Any]]] = []  # kind,name,log,ch,stat,p,floor,details
    for p in preds:
        raw += _log_tests(p, lb_lags, xcorr_lag_s)
    raw += _band_tests(preds, bands_hz, h1_nperseg_s)
    raw += _regime_tests(preds, spec, deflection_max)
    pvals = np.array([r[5] for r in raw])
    adj = holm(pvals) if correction == "holm" else benjamini_hochberg(pvals)
    findings = []
    for (kind, name, log, ch, stat, pv, floor, det), pa in zip(raw, adj):
        flag = bool(pa < alpha) and (not floor or (math.isfinite(stat) and stat >= margin))
        findings.append(Finding(kind, name, log, ch, float(stat), float(pv), float(pa), flag, det))
    return Localization(tuple(findings), alpha, correction)


_Row = tuple[str, str, str, str, float, float, bool, dict[str, Any]]


def _log_tests(p: Prediction, lb_lags: int, xcorr_lag_s: float) -> list[_Row]:
    """One log's tests: whiteness (Ljung-Box against the projected reference) and input cross-correlation
    per channel, and the chi-squared energy of each shooting segment (the windows)."""
    raw: list[_Row] = []
    names = p.data.output_names
    M = int(max(1, round(xcorr_lag_s / p.data.Ts)))
    for c, ch in enumerate(names):
        r = p.white_residual[:, c]
        Q, pq_iid = ljung_box(r, lb_lags)
        pq, q_mean, _ = ljung_box_reference(p, c, Q, lb_lags) if p.state_basis is not None else (pq_iid, math.nan, 0)
        fit = fit_percent(p.y_meas[:, c], p.y_pred[:, c])
        nvc = max(1, int(np.count_nonzero(p.valid[:, c])))
        raw.append(("whiteness", ch, p.data.name, ch, Q, pq, False,
                    {"fit_percent": fit, "gap": float(np.sum(p.residual[:, c] ** 2)) / nvc,
                     "whitened_gap": float(np.sum(r ** 2)) / nvc, "noise_std": float(p.sigma[c]),
                     "p_chi2": pq_iid, "reference_mean_Q": q_mean}))
        rho, lag, px = input_cross_correlation(r, p.u[:, 0], M)
        raw.append(("input_xcorr", ch, p.data.name, ch, float(math.sqrt(r.size) * np.max(np.abs(rho))), px, False,
                    {"peak_lag_samples": lag, "peak_lag_s": lag * p.data.Ts, "peak_rho": float(rho[lag - 1])}))
    # windows = shooting segments
    L = p.length
    e = np.sum(p.white_residual ** 2, axis=1)
    nv = np.count_nonzero(p.valid, axis=1)
    tot = float(np.sum(e))
    for s, st in enumerate(p.starts):
        es = float(np.sum(e[s * L:(s + 1) * L]))
        dof = int(np.sum(nv[s * L:(s + 1) * L])) - p.n_states  # censored values carry no residual
        ratio = es / max(dof, 1)
        pv = float(scipy.stats.chi2.sf(es, max(dof, 1)))
        t0, t1 = float(p.data.t[st]), float(p.data.t[min(st + L, p.data.K) - 1])
        raw.append(("window", f"{t0:.2f}-{t1:.2f} s", p.data.name, "*", ratio, pv, True,
                    {"t_start": t0, "t_end": t1, "share": es / tot if tot > 0 else 0.0}))
    return raw


def _band_tests(preds: Sequence[Prediction], bands_hz: Sequence[float], h1_nperseg_s: float) -> list[_Row]:
    """Band-power tests pooled over logs, per channel, with the H1 estimates of measured and model response."""
    raw: list[_Row] = []
    fs0 = 1.0 / preds[0].data.Ts
    edges = [b for b in bands_hz if b < fs0 / 2] + [fs0 / 2]
    names = preds[0].data.output_names
    for c, ch in enumerate(names):
        h1 = []
        for p in preds:
            nper = int(round(h1_nperseg_s / p.data.Ts))
            f, Hm, Cm = h1_estimate(p.u[:, 0], p.y_meas[:, c], 1.0 / p.data.Ts, nper)
            _, Hp, _ = h1_estimate(p.u[:, 0], p.y_pred[:, c], 1.0 / p.data.Ts, nper)
            h1.append((f, Hm, Cm, Hp))
        for lo, hi in zip(edges[:-1], edges[1:]):
            if hi <= lo:
                continue
            tot, nb = 0.0, 0
            for p in preds:
                ratio, _, B = band_power_test(p.white_residual[:, c], 1.0 / p.data.Ts, (lo, hi))
                tot += (ratio * B) if B else 0.0
                nb += B
            if nb == 0:
                continue
            ratio = tot / nb
            pv = float(scipy.stats.chi2.sf(2 * nb * ratio, 2 * nb))
            mags_m, mags_p, cohs = [], [], []
            for f, Hm, Cm, Hp in h1:
                sel = (f >= lo) & (f < hi)
                if np.any(sel):
                    mags_m.append(np.mean(np.abs(Hm[sel])))
                    mags_p.append(np.mean(np.abs(Hp[sel])))
                    cohs.append(np.mean(Cm[sel]))
            det = {"f_lo_hz": lo, "f_hi_hz": hi, "bins": nb}
            if mags_m:
                det.update({"h1_measured_mag": float(np.mean(mags_m)), "h1_model_mag": float(np.mean(mags_p)),
                            "coherence": float(np.mean(cohs))})
            raw.append(("band", f"{lo:g}-{hi:g} Hz", "*", ch, ratio, pv, True, det))
    return raw


def _regime_tests(preds: Sequence[Prediction], spec: RegimeSpec, deflection_max: float | None) -> list[_Row]:
    """Regime energies pooled over logs and channels (censored values left out), against chi-squared and
    against the rest of the data (F test)."""
    raw: list[_Row] = []
    reg = regime_energy(preds, spec, deflection_max)
    total_e = sum(float(np.sum(p.white_residual ** 2)) for p in preds)
    total_n = sum(int(np.count_nonzero(p.valid)) for p in preds)
    for name, (ratio, count, nu) in reg.items():
        if nu == 0:
            raw.append(("regime", name, "*", "*", float("nan"), 1.0, True, {"samples": count}))
            continue
        pv = float(scipy.stats.chi2.sf(ratio * nu, nu))
        rest_n = total_n - nu
        rest = (total_e - ratio * nu) / rest_n if rest_n > 0 else float("nan")
        pf = float(scipy.stats.f.sf(ratio / rest, nu, rest_n)) if rest_n > 0 and rest > 0 else 1.0
        raw.append(("regime", name, "*", "*", ratio, pv, True,
                    {"samples": count, "ratio_to_rest": ratio / rest if rest and rest > 0 else None, "p_vs_rest": pf}))
    return raw


def residual_peak_hz(preds: Sequence[Prediction], channel: int, f_min: float = 10.0) -> float | None:
    """Frequency of the largest residual periodogram ordinate above ``f_min`` [Hz], pooled over logs."""
    best, fbest = 0.0, None
    for p in preds:
        x = p.residual[:, channel]
        f, P = scipy.signal.periodogram(x - x.mean(), 1.0 / p.data.Ts)
        sel = f >= f_min
        if np.any(sel):
            i = int(np.argmax(np.where(sel, P, -np.inf)))
            if P[i] > best:
                best, fbest = float(P[i]), float(f[i])
    return fbest
