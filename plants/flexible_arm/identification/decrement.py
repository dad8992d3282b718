"""Thesis 4.5: damping by the logarithmic decrement ((4.7), (4.8) and the exact relation)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from plants.flexible_arm.identification.checks import FloatArray, checked_vector, same_length, uniform_time
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar


def damping_from_decrement(eta: float) -> float:
    """Exact damping ratio from the logarithmic decrement: ``xi = eta / sqrt(4 pi^2 + eta^2)``.

    Inverse of ``eta = 2 pi xi / sqrt(1 - xi^2)`` ((4.7) evaluated over one
    damped period); the thesis's (4.8) approximates it by ``eta / (2 pi)``.
    """
    e = real_scalar("eta", eta)
    return e / math.sqrt(4.0 * math.pi**2 + e * e)


@dataclass(frozen=True)
class LogDecrementResult:
    """Result of :func:`log_decrement`.

    Attributes
    ----------
    xi : float
        Damping ratio from the mean decrement, exact relation ``eta / sqrt(4 pi^2 + eta^2)``.
    xi_approx : float
        The thesis's (4.8): ``eta / (2 pi)``.
    eta : float
        Mean logarithmic decrement over the used pairs.
    etas : (k,) array
        ``ln(y_i / y_{i+1})`` per pair of consecutive peaks one period apart (4.7)
        (positive peaks first, then negative ones if used).
    peak_times, peak_values : (p,) arrays
        Times [s] and (detrended) values of the accepted positive peaks
        (parabolically refined when ``refine``).
    trough_times, trough_values : (q,) arrays
        The same for the negative peaks (empty unless ``use_negative``); values are negative.
    period : float
        Damped period T_d [s] from the mean spacing of the used pairs.
    damped_frequency : float
        ``w_d = 2 pi / T_d`` [rad/s].
    damped_frequency_hz : float
        ``1 / T_d`` [Hz].
    natural_frequency : float
        ``w_0 = w_d / sqrt(1 - xi^2)`` [rad/s].
    noise_std : float
        Noise standard deviation used for the thresholds [signal unit].
    offset : float
        Value subtracted from the signal before the peak search [signal unit].
    """

    xi: float
    xi_approx: float
    eta: float
    etas: FloatArray
    peak_times: FloatArray
    peak_values: FloatArray
    trough_times: FloatArray
    trough_values: FloatArray
    period: float
    damped_frequency: float
    damped_frequency_hz: float
    natural_frequency: float
    noise_std: float
    offset: float


def _robust_noise_std(y: FloatArray) -> float:
    """White-noise std from the median absolute second difference: ``MAD(diff2) / 0.6745 / sqrt(6)``.

    The second difference of a smooth, densely sampled signal is tiny, so it
    is dominated by the noise (variance 6 sigma^2).
    """
    if y.size < 5:
        return 0.0
    d2 = np.diff(y, 2)
    return float(np.median(np.abs(d2 - np.median(d2))) / 0.6744897501960817 / math.sqrt(6.0))


def _dominant_period(y: FloatArray, dt: float) -> float:
    """Period [s] of the largest spectral peak (Hann window, 8x zero padding)."""
    n = y.size
    nfft = int(2 ** math.ceil(math.log2(8 * n)))
    spec = np.abs(np.fft.rfft(y * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, dt)
    spec[f < 2.0 / (n * dt)] = 0.0      # below two cycles per record: not an oscillation
    k = int(np.argmax(spec))
    if spec[k] <= 0 or f[k] <= 0:
        raise ValidationError("y", "no oscillation found in the signal")
    return 1.0 / float(f[k])


def _refine_extrema(t: FloatArray, y: FloatArray, idx: NDArray[np.intp], half_width: int) -> tuple[FloatArray, FloatArray]:
    """Vertex of a least-squares parabola through ``+-half_width`` samples around each maximum."""
    times = np.empty(idx.size)
    values = np.empty(idx.size)
    for j, k in enumerate(idx):
        lo, hi = max(0, k - half_width), min(y.size, k + half_width + 1)
        if hi - lo < 3:
            times[j], values[j] = t[k], y[k]
            continue
        tau = t[lo:hi] - t[k]
        c2, c1, c0 = np.polyfit(tau, y[lo:hi], 2)
        if c2 < 0:
            tv = -c1 / (2.0 * c2)
            if abs(tv) <= tau[-1] - tau[0]:
                times[j], values[j] = t[k] + tv, c0 - c1 * c1 / (4.0 * c2)
                continue
        times[j], values[j] = t[k], y[k]
    return times, values


def _extrema(t: FloatArray, y: FloatArray, dt: float, period: float, min_height: float, prominence: float,
             refine: bool, refine_fraction: float, max_peaks: int | None) -> tuple[FloatArray, FloatArray]:
    distance = max(1, int(round(0.6 * period / dt)))
    idx, _ = scipy.signal.find_peaks(y, height=min_height, prominence=prominence, distance=distance)
    if max_peaks is not None:
        idx = idx[:max_peaks]
    if refine:
        return _refine_extrema(t, y, idx, max(1, int(round(refine_fraction * period / dt))))
    return t[idx].astype(float), y[idx].astype(float)


def _pairs(times: FloatArray, values: FloatArray, period: float, tol: float) -> tuple[FloatArray, FloatArray]:
    """Decrements and spacings of consecutive peaks whose spacing is within ``tol`` of ``period``."""
    if times.size < 2:
        return np.zeros(0), np.zeros(0)
    sp = np.diff(times)
    ok = (np.abs(sp - period) <= tol * period) & (values[:-1] > 0) & (values[1:] > 0)
    etas = np.log(values[:-1][ok] / values[1:][ok])
    return etas, sp[ok]


def log_decrement(t: ArrayLike, y: ArrayLike, *, detrend: bool = True, use_negative: bool = False,
                  period: float | None = None, noise_std: float | None = None, min_snr: float = 10.0,
                  min_amplitude: float | None = None, max_peaks: int | None = None, refine: bool = True,
                  refine_fraction: float = 0.125, period_tolerance: float = 0.25) -> LogDecrementResult:
    """Damping ratio of a free decay by the logarithmic decrement (4.5, (4.7)-(4.8)).

    For ``x = X e^{-xi w0 t} cos(w_d t + phi)`` the ratio of two peaks one
    damped period ``T = 2 pi / w_d`` apart is ``e^{xi w0 T}``, so
    ``eta = ln(x_i / x_{i+1}) = 2 pi xi / sqrt(1 - xi^2)`` (4.7), whatever the
    pair; the thesis averages eta over the pairs and uses ``xi ~ eta / (2 pi)``
    (4.8). Here ``xi = eta / sqrt(4 pi^2 + eta^2)`` (exact) and the
    approximation is reported as ``xi_approx``.

    Peak search (:func:`scipy.signal.find_peaks`) on the signal minus its mean
    (``detrend``; the mean of a finite decay is not exactly its centre line:
    for the 15 s, 1.2 Hz, xi = 0.034 test signal it biases xi by +0.3 %, so
    pass ``detrend=False`` for a signal known to be centred): minimum spacing ``0.6 T``; height at least ``min_amplitude``
    (default ``min_snr`` times the noise std, so the last, noise-dominated peaks
    are left out); prominence at least 4 noise stds. Each peak is then refined
    by the vertex of a least-squares parabola over ``+-refine_fraction T``
    (which averages the noise instead of picking its maximum, an upward bias).
    Only pairs of *consecutive* accepted peaks whose spacing is within
    ``period_tolerance`` of ``T`` are used (a missed peak breaks a pair, it
    does not create a two-period decrement). Since consecutive decrements
    telescope, the mean is ``ln(x_first / x_last) / pairs`` over each unbroken
    run.

    Parameters
    ----------
    t : (n,) array
        Uniformly sampled, strictly increasing times [s].
    y : (n,) array
        Free-decay signal (any unit; the decrement is unit-free).
    detrend : bool
        Subtract the mean of ``y`` first.
    use_negative : bool
        Also use the negative peaks (of ``-y``); their decrements are appended.
    period : float or None
        Expected damped period T [s]; ``None`` estimates it from the largest
        spectral peak of the signal. It sets the peak spacing, the refinement
        window and the pair test; the reported period is measured from the peaks.
    noise_std : float or None
        Noise standard deviation [signal unit]; ``None`` estimates it robustly
        from the median absolute second difference.
    min_snr : float
        Height threshold in noise stds when ``min_amplitude`` is ``None``.
    min_amplitude : float or None
        Explicit minimum peak height (after detrending) [signal unit].
    max_peaks : int or None
        Use only the first ``max_peaks`` accepted peaks (of each sign); a
        window on the start of the decay.
    refine : bool
        Parabolic refinement of peak times and values.
    refine_fraction : float
        Half-width of the refinement window as a fraction of T (0 < . <= 0.25).
    period_tolerance : float
        Relative tolerance on the spacing of a pair (0 < . < 0.5).

    Returns
    -------
    LogDecrementResult

    Raises
    ------
    ValidationError
        Bad arguments (named), or fewer than two peaks one period apart (``y``).
    """
    tv = checked_vector("t", t, min_size=8)
    yv = checked_vector("y", y, min_size=8)
    same_length("y", yv, "t", tv)
    dt = uniform_time("t", tv)
    real_scalar("min_snr", min_snr, nonnegative=True)
    rf = real_scalar("refine_fraction", refine_fraction, positive=True, high=0.25)
    tol = real_scalar("period_tolerance", period_tolerance, positive=True, high=0.5, high_inclusive=False)
    if max_peaks is not None:
        max_peaks = positive_int("max_peaks", max_peaks, minimum=2)
    offset = float(yv.mean()) if detrend else 0.0
    y0 = yv - offset
    sigma = _robust_noise_std(y0) if noise_std is None else real_scalar("noise_std", noise_std, nonnegative=True)
    T = _dominant_period(y0, dt) if period is None else real_scalar("period", period, positive=True)
    if T < 4 * dt:
        raise ValidationError("period", f"a period of {T:g} s is under 4 samples (dt = {dt:g} s)")
    hmin = min_snr * sigma if min_amplitude is None else real_scalar("min_amplitude", min_amplitude, nonnegative=True)
    prom = 4.0 * sigma
    pt, pv = _extrema(tv, y0, dt, T, hmin, prom, refine, rf, max_peaks)
    etas, spacing = _pairs(pt, pv, T, tol)
    if use_negative:
        qt, qv = _extrema(tv, -y0, dt, T, hmin, prom, refine, rf, max_peaks)
        e2, s2 = _pairs(qt, qv, T, tol)
        etas, spacing = np.concatenate([etas, e2]), np.concatenate([spacing, s2])
        qv = -qv
    else:
        qt = qv = np.zeros(0)
    if etas.size == 0:
        raise ValidationError("y", f"need at least two peaks one period (T = {T:.4g} s) apart above {hmin:.3g}; "
                                   f"found {pt.size} peak(s)")
    eta = float(etas.mean())
    xi = damping_from_decrement(eta)
    Td = float(spacing.mean())
    wd = 2.0 * math.pi / Td
    w0 = wd / math.sqrt(1.0 - xi * xi)
    for arr in (etas, pt, pv, qt, qv):
        arr.setflags(write=False)
    return LogDecrementResult(xi, eta / (2.0 * math.pi), eta, etas, pt, pv, qt, qv, Td, wd, 1.0 / Td, w0, sigma, offset)
