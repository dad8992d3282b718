"""Sensor noise models of the gap diagnosis: coloured, quantised, estimated so that a gap cannot pose as noise.

A channel's noise is a stationary autoregressive process ``n_k = sum_i a_i n_{k-i} + e_k`` (order 0: white),
of spectrum ``S(omega) = s^2 / |1 - sum_i a_i exp(-i omega i)|^2`` per periodogram bin (``E |X_j|^2 / N``), with
the converter's quantisation step reported beside it. Low-pass coloured noise (a filtered encoder, a
potentiometer amplifier) and narrowband pickup (mains hum: a pole pair near the unit circle) are such
processes; quantisation adds its white ``q^2 / 12``. Sources (which one a diagnosis uses: :mod:`smpc.gap.floor`):

* ``noise_log``: a log at rest the user supplies (:func:`noise_from_rest`): every sample is noise; the order
  (0..6) by BIC on its Whittle likelihood, the coefficients by maximising it.
* ``residual_windows``: the base model's residual on every log, cut into its shooting segments (the windows)
  (:func:`noise_from_residuals`). A gap is made by the motion, and the motion differs from window to window
  (steps, holds, a sweep, other experiments); the sensor's noise is the same in all of them. So the noise
  spectrum is an order statistic over the windows of the windowed periodogram at each frequency (the median:
  ``QUANTILE``), corrected for its bias as an order statistic of chi-squared variates and for each window's
  depletion by the segment-state fit, as in minimum-statistics noise estimation (R. Martin, "Noise power spectral
  density estimation based on optimal smoothing and minimum statistics", IEEE Trans. Speech Audio Process. 9(5),
  2001); an AR model is fitted to it by Whittle's likelihood. Colour is adopted only when it wins by ``BIC_GAIN``
  and shapes the spectrum (``MIN_RANGE``).
* ``difference``: white, of the model-free standard deviation of :func:`smpc.gap.data.estimate_noise_std` (high-order
  differences, which cancel smooth signal content).

A gap that sits in most windows at the same frequency with the same power can still enter the estimate: the
diagnosis adopts it on a channel only where the channel's excess under it is not material, judged on the
marginal and on the whitened residual (a model fitted to the typical window leaves the other windows' gap above
it) (:func:`smpc.gap.floor.choose_noise`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Sequence

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError

__all__ = ["ChannelNoise", "NoiseModel", "white_noise_model", "noise_from_rest", "noise_from_residuals",
           "quantisation_step", "ar_autocorrelation", "whiten_segments", "projected_floors", "depletion", "BIC_GAIN", "MIN_RANGE"]

#: BIC improvement over white noise a coloured model of the window-median spectrum needs (Kass and Raftery's
#: "very strong" evidence).
BIC_GAIN = 10.0
#: Ratio of the largest to the smallest spectral level of a coloured model over the bins fitted, below which the
#: colour is too slight to matter and the white model is kept: the localisation's margin (a band 1.25 times the
#: floor is what its band test flags). An AR(1) coefficient of 0.3 alone gives 3.4; the independent benchmark's
#: gauge, white 0.7 mV beside 0.6 mV of AR(1) colour at 0.9, gives 1.6-2.2 above the segment's second harmonic,
#: enough to leave 0.4 floor units of excess under the white floor.
MIN_RANGE = 1.25
#: Largest reflection coefficient of a fitted AR model: an AR(1) coefficient of 0.95 is a corner at 1.6 % of the
#: sampling rate (3.3 Hz at 200 Hz); a pole pair of radius 0.975 is a line 1.6 % wide. Nearer the unit circle the
#: fitted bins (above the segment's second harmonic) cannot tell the model from a random walk, whose marginal
#: variance is unbounded.
MAX_REFLECTION = 0.95
#: Highest AR order considered (mains pickup takes a pole pair beside the colour's one or two).
MAX_ORDER = 4
_GROUP = 4  # periodogram bins averaged per group of the window medians (at most)
#: Groups of the window medians wanted where the bins allow: an AR order ``p`` needs more than ``3 (p + 1)`` of them
#: (:func:`_select`), so ``MAX_ORDER`` needs 16. Four bins per group left 12 groups at 0.5 s windows of a 200 Hz log,
#: which capped the order at 2: a hub angle with AR(1) noise of 0.9 beside the sensor's white noise (an ARMA(1, 1),
#: which an AR model approximates only at higher orders) got AR(2) fits of 0.58-0.68 / 0.15-0.24 that left a
#: material marginal excess, so the colour was rejected and the no-effect log called a gap (measured on the
#: extended set's no-effect logs drawn again at seed indices 4-13, ``smpc gap benchmark --draws``: 4 of 10 AR(0.9)
#: logs and 6 of 10 second-order low-pass logs); with three bins per group (16 groups, orders up to 4) 0 of 10 and
#: 3 of 10. A group keeps two bins all the same where there are fewer (a 100 Hz log's 0.5 s windows: 23 usable
#: bins): the median of single bins, chi-squared with 2 degrees of freedom, scattered so that the toy AR(0.9) log of
#: ``tests/smpc/gap/test_noise.py`` left a marginal excess of 0.162 floor units (material) with one bin per group
#: and none with two (the grouping before).
_MIN_GROUPS = 3 * (MAX_ORDER + 1) + 1
#: The order statistic over windows taken as the noise level: the median. The minimum scatters by +-30 % over 32
#: windows (measured on AR(1) noise with a coefficient of 0.9), the lower quartile by about a third of that but
#: 4-8 % low on the independent benchmark's gauge, whose base residual varies slightly from window to window; a gap
#: in most windows that this lets in is caught by the adoption test (:func:`smpc.gap.floor.choose_noise`).
QUANTILE = 0.5
#: The lowest bins of a window that take no part (the mean and the segment's first harmonic). The first harmonic
#: is depleted by the state fit to 0.7 (hub angle) and 0.98 (gauge) on the independent arm's 200 Hz logs, which the
#: correction could carry; fitted (tried), it brings the AR fits nearer the truth below 6 Hz but turns 3 of 10
#: AR(0.9) no-effect logs ``unexplained`` (their held-out marginal excess meets its scatter), 153 of 160 either way
#: (docs/notes/issue24-weak-colour.md). Bins depleted below a half in most windows leave the grid
#: (:func:`_window_medians`).
_SKIP_BINS = 2


@dataclass(frozen=True)
class ChannelNoise:
    """One output channel's noise.

    Attributes
    ----------
    std : float
        Marginal standard deviation [output units] (the noise floor's unit).
    ar : tuple of float
        AR coefficients ``a_1..a_p`` (empty: white).
    quantisation_step : float or None
        The converter's step seen in the data [output units] (``None``: not quantised on a grid).
    """

    std: float
    ar: tuple[float, ...] = ()
    quantisation_step: float | None = None

    @property
    def white(self) -> bool:
        return not self.ar

    @property
    def innovation_std(self) -> float:
        """Standard deviation of the AR innovation ``e_k`` [output units]."""
        return float(self.std * math.sqrt(_innovation_var(self.ar)))

    def spectrum(self, f: ArrayLike, Ts: float) -> NDArray[np.float64]:
        """One-sided power spectral density [units^2 / Hz] at frequencies ``f`` [Hz] for sample time ``Ts`` [s]."""
        w = 2.0 * np.pi * np.asarray(f, dtype=float) * Ts
        s2 = self.std ** 2 * _innovation_var(self.ar)
        return 2.0 * Ts * s2 / _ar_gain(self.ar, w)

    def as_dict(self) -> dict[str, Any]:
        return {"std": self.std, "ar": list(self.ar), "order": len(self.ar), "innovation_std": self.innovation_std,
                "quantisation_step": self.quantisation_step}


@dataclass(frozen=True)
class NoiseModel:
    """The noise of every output channel of a log, and where it came from.

    Attributes
    ----------
    channels : tuple of ChannelNoise
    source : {"difference", "residual_windows", "noise_log", "given"}
    detail : str
        One sentence: what the source was (the log's name, the windows used, why colour was or was not adopted).
    """

    channels: tuple[ChannelNoise, ...]
    source: str
    detail: str = ""
    evidence: dict[str, Any] = field(default_factory=dict)

    @property
    def std(self) -> NDArray[np.float64]:
        return np.array([c.std for c in self.channels])

    @property
    def white(self) -> bool:
        return all(c.white for c in self.channels)

    def as_dict(self, names: Sequence[str]) -> dict[str, Any]:
        return {"source": self.source, "detail": self.detail,
                "channels": {n: c.as_dict() for n, c in zip(names, self.channels)}, **self.evidence}


def white_noise_model(sigma: ArrayLike, source: str = "difference", detail: str = "",
                      steps: Sequence[float | None] | None = None) -> NoiseModel:
    """A white model of standard deviations ``sigma`` (p,) [output units]."""
    s = np.asarray(sigma, dtype=float).reshape(-1)
    q = list(steps) if steps is not None else [None] * s.size
    return NoiseModel(tuple(ChannelNoise(float(v), (), qq) for v, qq in zip(s, q)), source, detail)


def quantisation_step(y: ArrayLike) -> float | None:
    """The common step of a quantised signal (the smallest nonzero change, when every change is a multiple of
    it to 1e-3), else ``None``."""
    d = np.abs(np.diff(np.asarray(y, dtype=float).reshape(-1)))
    d = d[d > 1e-12 * max(1.0, float(np.max(np.abs(y))) if np.size(y) else 1.0)]
    if d.size < 4:
        return None
    q = float(np.min(d))
    k = d / q
    return q if np.all(np.abs(k - np.round(k)) < 1e-3 * np.maximum(1.0, k)) else None


def _ar_gain(ar: ArrayLike, w: NDArray[np.float64]) -> NDArray[np.float64]:
    """``|1 - sum_i a_i exp(-i w i)|^2``."""
    A = np.ones_like(w, dtype=complex)
    for i, a in enumerate(np.asarray(ar, dtype=float).reshape(-1), start=1):
        A -= a * np.exp(-1j * w * i)
    return np.abs(A) ** 2


def _step_up(kappa: ArrayLike) -> NDArray[np.float64]:
    """AR coefficients from reflection coefficients (Levinson step-up); ``|kappa| < 1`` gives a stationary model."""
    a = np.zeros(0)
    for k in np.asarray(kappa, dtype=float).reshape(-1):
        a = np.concatenate([a - k * a[::-1], [k]])
    return a


@lru_cache(maxsize=256)
def _levinson(ar: tuple[float, ...], L: int) -> tuple[NDArray[np.float64], tuple[tuple[NDArray[np.float64], float], ...]]:
    """Unit-variance autocorrelation ``rho[0..L-1]`` of an AR model and the one-step predictors of its first ``p``
    samples (coefficients on the previous samples, most recent first, and the prediction-error variance)."""
    p = len(ar)
    # autocorrelation by the Yule-Walker equations of the AR model (solved for rho_0..rho_p, then the recursion)
    M = np.zeros((p + 1, p + 1))
    for k in range(p + 1):
        M[k, k] += 1.0
        for i, a in enumerate(ar, start=1):
            M[k, abs(k - i)] -= a
    rhs = np.zeros(p + 1)
    rhs[0] = 1.0
    g = np.linalg.solve(M, rhs)  # autocovariances for unit innovation variance
    rho = np.zeros(max(L, p + 1))
    rho[:p + 1] = g / g[0]
    for k in range(p + 1, rho.size):
        rho[k] = sum(a * rho[k - i] for i, a in enumerate(ar, start=1))
    preds: list[tuple[NDArray[np.float64], float]] = [(np.zeros(0), 1.0)]
    phi, v = np.zeros(0), 1.0
    for k in range(1, p):  # Durbin-Levinson: the predictor of sample k from the k before it
        kap = (rho[k] - float(phi @ rho[k - 1:0:-1])) / v if k > 1 else float(rho[1])
        phi = np.concatenate([phi - kap * phi[::-1], [kap]])
        v = v * (1.0 - kap ** 2)
        preds.append((phi.copy(), v))
    rho.setflags(write=False)
    return rho[:L], tuple(preds)


def _innovation_var(ar: Sequence[float]) -> float:
    """Innovation variance of a unit-marginal-variance AR model."""
    if not ar:
        return 1.0
    ar_t = tuple(float(a) for a in ar)
    rho, _ = _levinson(ar_t, len(ar_t) + 1)
    return float(1.0 - sum(a * rho[i] for i, a in enumerate(ar_t, start=1)))


def ar_autocorrelation(ar: Sequence[float], L: int) -> NDArray[np.float64]:
    """Autocorrelation ``rho[0..L-1]`` of the AR model (``rho[0] = 1``)."""
    if not ar:
        r = np.zeros(L)
        r[0] = 1.0
        return r
    return _levinson(tuple(float(a) for a in ar), int(L))[0].copy()


def whiten_segments(x: NDArray[np.float64], ar: Sequence[float]) -> NDArray[np.float64]:
    """Innovations of each row of ``x`` (S, L), in units of the marginal standard deviation: unit-variance white
    noise when the rows are the AR process (the exact Cholesky whitening of a stationary segment: the first ``p``
    samples by their Levinson predictors from the samples before them in the segment)."""
    if not ar:
        return x
    ar_t = tuple(float(a) for a in ar)
    p = len(ar_t)
    _, preds = _levinson(ar_t, p + 1)
    v = _innovation_var(ar_t)
    out = scipy.signal.lfilter(np.concatenate([[1.0], -np.asarray(ar_t)]), [1.0], x, axis=-1) / math.sqrt(v)
    for k in range(min(p, x.shape[-1])):
        phi, vk = preds[k]
        pred = x[..., k - 1::-1][..., :k] @ phi if k else 0.0
        out[..., k] = (x[..., k] - pred) / math.sqrt(vk)
    return out


def _whittle(I: NDArray[np.float64], w: NDArray[np.float64], p: int) -> tuple[NDArray[np.float64], float, float]:
    """AR(p) fit of spectral ordinates ``I`` (estimates of ``S(w)``) by Whittle's likelihood: ``(ar, s2, nll)``
    with ``nll = sum(log S + I / S)``, the innovation variance ``s2`` profiled out."""

    def profile(u: NDArray[np.float64]) -> tuple[float, NDArray[np.float64], float]:
        a = _step_up(MAX_REFLECTION * np.tanh(u))
        g = 1.0 / _ar_gain(a, w)
        s2 = float(np.mean(I / g))
        return float(np.sum(np.log(s2 * g)) + I.size), a, s2

    if p == 0:
        nll, a, s2 = profile(np.zeros(0))
        return a, s2, nll
    best = None
    for u0 in (np.zeros(p), np.full(p, 0.5), np.concatenate([[1.5], np.zeros(p - 1)])):
        r = scipy.optimize.minimize(lambda u: profile(u)[0], u0, method="Nelder-Mead",
                                    options={"xatol": 1e-5, "fatol": 1e-7, "maxfev": 400 * p})
        if best is None or r.fun < best.fun:
            best = r
    assert best is not None  # three starts were tried
    nll, a, s2 = profile(best.x)
    return a, s2, nll


def _select(I: NDArray[np.float64], w: NDArray[np.float64], nu: float, max_order: int
            ) -> tuple[NDArray[np.float64], float, dict[int, float]]:
    """Order by BIC (``nu / 2`` times the Whittle deviance, ``nu`` the ordinates' chi-squared degrees of freedom,
    plus ``(p + 1) log G``): the AR coefficients, innovation variance and the BIC of each order."""
    bic: dict[int, float] = {}
    fits = {}
    for p in range(0, max_order + 1):
        if I.size <= 3 * (p + 1):
            break
        a, s2, nll = _whittle(I, w, p)
        bic[p] = float(nu * nll + (p + 1) * math.log(I.size))
        fits[p] = (a, s2)
    best = min(bic, key=lambda k: bic[k])
    return fits[best][0], fits[best][1], bic


def _marginal_var(a: NDArray[np.float64], s2: float) -> float:
    return float(s2 / _innovation_var(tuple(a))) if a.size else float(s2)


def noise_from_rest(logs: Sequence[Any], names: Sequence[str], max_order: int = 6) -> NoiseModel:
    """The noise model of logs at rest (every sample noise): per channel, the mean (and a linear drift) removed,
    the AR order 0..``max_order`` by BIC on the Whittle likelihood of the pooled periodograms."""
    if not logs:
        raise ValidationError("noise_log", "give at least one log at rest")
    p = logs[0].y.shape[1]
    chans = []
    for c in range(p):
        Is, ws = [], []
        steps = []
        for d in logs:
            if d.y.shape[1] != p:
                raise ValidationError("noise_log", f"log {d.name} has {d.y.shape[1]} channels, expected {p}")
            x = scipy.signal.detrend(d.y[:, c])
            N = x.size
            X = np.fft.rfft(x)
            j = np.arange(1, (N - 1) // 2 + 1)
            Is.append(np.abs(X[j]) ** 2 / N)
            ws.append(2.0 * np.pi * j / N)
            steps.append(quantisation_step(d.y[:, c]))
        I, w = np.concatenate(Is), np.concatenate(ws)
        if I.size < 8:
            raise ValidationError("noise_log", f"needs at least 18 samples at rest, got {sum(d.K for d in logs)}")
        a, s2, _ = _select(I, w, 2.0, max_order)
        step = steps[0] if steps and all(s == steps[0] for s in steps) else None
        chans.append(ChannelNoise(math.sqrt(_marginal_var(a, s2)), tuple(float(v) for v in a), step))
    return NoiseModel(tuple(chans), "noise_log",
                      f"the log(s) at rest {', '.join(d.name for d in logs)} ({sum(d.K for d in logs)} samples): "
                      f"AR orders {', '.join(f'{n} {len(ch.ar)}' for n, ch in zip(names, chans))} by BIC")


def depletion(Q: NDArray[np.float64], p: int) -> NDArray[np.float64]:
    """(S, L // 2 + 1, p): the share of white noise at each periodogram bin of each segment and channel that is left
    after the state fit's projection onto ``Q`` (S, L * p, n), ``1 - ||Q_c' f_j||^2`` (``f_j`` the unit Fourier
    vector)."""
    S, Lp, n = Q.shape
    L = Lp // p
    F = np.fft.rfft(Q.reshape(S, L, p, n), axis=1)  # (S, bins, p, n)
    return 1.0 - np.sum(np.abs(F) ** 2, axis=3) / L


@lru_cache(maxsize=64)
def _order_bias(M: int, k: int, nu: int) -> tuple[float, float]:
    """Mean and variance of the ``k``-th smallest (1-based) of ``M`` independent ``chi2(nu) / nu`` variates (its
    CDF value is Beta(k, M - k + 1) distributed)."""
    u = np.linspace(0.0, 1.0, 4001)[1:-1]
    x = scipy.stats.chi2.ppf(u, nu) / nu
    wt = scipy.stats.beta.pdf(u, k, M - k + 1)
    m1 = float(np.trapezoid(x * wt, u))
    m2 = float(np.trapezoid(x * x * wt, u))
    return m1, max(m2 - m1 ** 2, 1e-12)


def _window_medians(Wc: NDArray[np.float64], dc: NDArray[np.float64], bins: NDArray[np.int_], B: int, k: int,
                    mean_min: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One channel's bias-corrected window medians: ``(S, omega)`` per group of ``B`` bins [output units^2 per
    bin, rad/sample].

    ``Wc`` (M, L) the windows, ``dc`` (M, L // 2 + 1) their depletion, ``bins`` the candidate bins, ``k`` the order
    statistic taken of ``M`` and ``mean_min`` its mean for chi-squared variates of ``2 B`` degrees of freedom. A bin
    depleted below a half in at least half of the windows (the segment state's own frequencies: the flexible mode's
    bin of a 0.5 s window on the gauge) leaves the grid, so that its group's other bins still count: before, the
    whole group went and the lowest fitted frequency of the independent gauge's 200 Hz log rose from 6 to 12 Hz,
    below which AR(0.7) colour holds half its variance. In a window where a remaining bin is depleted below a half
    the group is left out, and the group's median is taken over the windows that remain."""
    M, L = Wc.shape
    jj = bins[np.mean(dc[:, bins] < 0.5, axis=0) < 0.5]
    G = jj.size // B
    jj = jj[:G * B]
    wg = 2.0 * np.pi * jj.reshape(G, B).mean(axis=1) / L
    X = np.fft.rfft(Wc - Wc.mean(axis=1, keepdims=True), axis=1)
    d = dc[:, jj]
    P = (np.abs(X[:, jj]) ** 2 / L / np.maximum(d, 0.5)).reshape(M, G, B).mean(axis=2)
    P = np.where(d.reshape(M, G, B).min(axis=2) >= 0.5, P, np.inf)
    ok = np.isfinite(P).sum(axis=0)
    Smin = np.sort(P, axis=0)[k - 1] / mean_min
    for g_ in np.flatnonzero(ok < M):  # groups where some windows are left out: the median of those that remain
        kk = max(1, int(round(QUANTILE * ok[g_])))
        m_, _ = _order_bias(int(max(ok[g_], 1)), kk, 2 * B)
        Smin[g_] = np.sort(P[:, g_])[kk - 1] / m_ if ok[g_] >= 2 else np.nan
    fin = np.isfinite(Smin)
    return Smin[fin], wg[fin]


def noise_from_residuals(windows: Sequence[NDArray[np.float64]], names: Sequence[str],
                         white_std: ArrayLike, steps: Sequence[float | None] | None = None,
                         bases: Sequence[NDArray[np.float64] | None] | None = None
                         ) -> tuple[NoiseModel | None, dict[str, Any]]:
    """The noise model of a base model's residual windows (see the module text).

    Parameters
    ----------
    windows : sequence of (S_i, L, p) arrays
        Each log's residual in output units, per shooting segment (one log per entry; the most common ``L``
        is used).
    names : sequence of str
        Channel names (for the evidence).
    white_std : (p,) array
        Standard deviation of the channels where colour is not adopted [output units].
    steps : sequence of float or None, optional
        Quantisation step per channel (reported).
    bases : sequence of (S_i, L * p, n) arrays or None, optional
        Each log's segment-state basis (:attr:`smpc.gap.prediction.Prediction.state_basis`): the state fit
        removes its span from the residual, which depletes each window's periodogram at bin ``j`` by the factor
        ``1 - ||Q_c' f_j||^2`` (``f_j`` the unit Fourier vector on channel ``c``; exact for white noise); the
        periodograms are divided by it (a bin depleted below a half in at least half of the windows leaves the
        grid, elsewhere a group with such a bin is left out of that window's ordering: :func:`_window_medians`).

    Returns
    -------
    (model, evidence)
        ``model``: coloured (``residual_windows``) on the channels where colour wins, white of ``white_std``
        elsewhere; ``None`` where no channel's colour wins. ``evidence``: per channel the BIC of each order,
        the coloured model's spectral range and the number of windows.
    """
    Ls = [w.shape[1] for w in windows]
    L = max(set(Ls), key=Ls.count)
    keep = [i for i, w in enumerate(windows) if w.shape[1] == L]
    W = np.concatenate([windows[i] for i in keep], axis=0)  # (M, L, p)
    M, _, p = W.shape
    depl = np.ones((M, L // 2 + 1, p))
    if bases is not None and all(bases[i] is not None for i in keep):
        depl = np.concatenate([depletion(np.asarray(bases[i]), p) for i in keep], axis=0)
    usable = (L - 1) // 2 - _SKIP_BINS + 1
    # bins per group: up to _GROUP, at least 2 where the bins allow, else as many as leave _MIN_GROUPS groups
    B = max(1, min(_GROUP, usable // 6, max(2, usable // _MIN_GROUPS)))
    G = usable // B
    if M < 2 or G < 6:
        return None, {"residual_windows": f"too few windows ({M} of {L} samples) for window medians"}
    k = max(1, int(round(QUANTILE * M)))
    mean_min, var_min = _order_bias(M, k, 2 * B)
    nu = 2.0 * mean_min ** 2 / var_min  # the bias-corrected order statistic as a scaled chi-squared
    bins = np.arange(_SKIP_BINS, _SKIP_BINS + usable)
    ws = np.asarray(white_std, dtype=float).reshape(-1)
    chans = [ChannelNoise(float(ws[c]), (), steps[c] if steps is not None else None) for c in range(p)]
    ev: dict[str, Any] = {}
    adopted = []
    level = np.zeros(p)
    for c in range(p):
        Smin, wgc = _window_medians(W[:, :, c], depl[:, :, c], bins, B, k, mean_min)
        if Smin.size < 6:
            continue
        a, s2, bic = _select(Smin, wgc, nu, MAX_ORDER)
        gain = bic[0] - bic[len(a)]
        g = 1.0 / _ar_gain(a, wgc)
        rng = float(g.max() / g.min()) if a.size else 1.0
        ev[names[c]] = {"bic_by_order": {str(k): v for k, v in bic.items()}, "spectral_range": rng}
        if a.size and gain >= BIC_GAIN and rng >= MIN_RANGE:
            chans[c] = ChannelNoise(math.sqrt(_marginal_var(a, s2)), tuple(float(v) for v in a), chans[c].quantisation_step)
            adopted.append(names[c])
        else:  # white at the level of the quiet windows (used where another channel is coloured)
            level[c] = math.sqrt(float(np.mean(Smin)))
    evidence = {"residual_windows": {"windows": int(M), "samples": int(L), "channels": ev}}
    if not adopted:
        return None, evidence
    # the white channels at the quiet windows' level too: in a closed loop the coloured channel's noise drives the
    # plant, whose response the base model predicts from the logged input but the model-free estimate counts as
    # noise (measured: a gauge 22 % above its sensor's noise beside 6 mV of AR(1) noise on the potentiometer)
    chans = [ChannelNoise(level[c], (), ch.quantisation_step) if ch.white and level[c] > 0 else ch
             for c, ch in enumerate(chans)]
    return NoiseModel(tuple(chans), "residual_windows",
                      f"coloured noise on {', '.join(adopted)}: AR model of the median windowed periodogram of the "
                      f"base model's residual over {M} windows of {L} samples (all logs), bias-corrected", evidence), evidence


def projected_floors(Q: NDArray[np.float64], valid: NDArray[np.bool_], model: NoiseModel
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Expected sum of squared residuals of an exact model over one log, per channel, marginal and whitened.

    Parameters
    ----------
    Q : (S, L * p, n) array
        Orthonormal basis of each segment's weighted state sensitivity (rows sample-major, channel-minor).
    valid : (S * L, p) bool array
    model : NoiseModel

    Returns
    -------
    (marginal, whitened) : (p,) arrays
        With ``P = Q Q'`` per segment, ``R`` the noise's correlation (block-diagonal over channels, Toeplitz in
        time), ``W`` its whitening (``W_c R_c W_c' = I``), ``Q_c`` channel ``c``'s rows, ``A = Q' R Q``,
        ``A_c = Q_c' R_c Q_c``, ``G_c = Q_c' Q_c``, ``B_c = (W_c Q_c)' (W_c Q_c)``, summed over segments:
        ``E ||[(I - P) n]_c||^2 = N_c - 2 tr A_c + tr(A G_c)`` and ``E ||W_c [(I - P) n]_c||^2 = N_c - 2 tr G_c
        + tr(A B_c)`` (``N_c`` the channel's valid values). White noise: both ``N_c - tr G_c``.
    """
    S, Lp, n = Q.shape
    p = len(model.channels)
    L = Lp // p
    Nc = np.count_nonzero(valid, axis=0).astype(float)
    Qr = Q.reshape(S, L, p, n)
    Ac, Gc, Bc = (np.zeros((p, S, n, n)) for _ in range(3))
    for c, ch in enumerate(model.channels):
        Qc = Qr[:, :, c, :]  # (S, L, n)
        T = scipy.linalg.toeplitz(ar_autocorrelation(ch.ar, L))
        Ac[c] = np.einsum("sla,lm,smb->sab", Qc, T, Qc)
        Gc[c] = np.einsum("sla,slb->sab", Qc, Qc)
        Wq = whiten_segments(np.moveaxis(Qc, 1, 2), ch.ar)  # (S, n, L)
        Bc[c] = np.einsum("sal,sbl->sab", Wq, Wq)
    A = Ac.sum(axis=0)
    marg = Nc - 2.0 * np.einsum("csaa->c", Ac) + np.einsum("sab,csba->c", A, Gc)
    white = Nc - 2.0 * np.einsum("csaa->c", Gc) + np.einsum("sab,csba->c", A, Bc)
    return marg, white
