"""Thesis 4.4: natural frequencies from a swept-sine response (chirp, H1 estimate, resonance peaks)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from plants.flexible_arm.identification.checks import FloatArray, checked_vector, same_length
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar


@dataclass(frozen=True)
class ChirpSignal:
    """A linear swept sine (Section 4.4: 1 -> 50 Hz in 30 s).

    Attributes
    ----------
    t : (n,) array
        Sample times ``k dt`` [s].
    u : (n,) array
        ``amplitude * cos(2 pi (f0 t + (f1 - f0) t^2 / (2 duration)))`` [input unit, e.g. N m].
    f0, f1 : float
        Start and end frequency [Hz].
    amplitude : float
        Amplitude [input unit].
    """

    t: FloatArray
    u: FloatArray
    f0: float
    f1: float
    amplitude: float


def linear_chirp(duration: float = 30.0, dt: float = 1e-3, f0: float = 1.0, f1: float = 50.0,
                 amplitude: float = 0.02) -> ChirpSignal:
    """A linear chirp (:func:`scipy.signal.chirp`, ``method="linear"``) sampled every ``dt``.

    Parameters
    ----------
    duration : float
        Sweep time [s] (30 in 4.4).
    dt : float
        Sample time [s]; ``f1`` must be below the Nyquist frequency ``1/(2 dt)``.
    f0, f1 : float
        Start and end frequencies [Hz] (1 and 50 in 4.4).
    amplitude : float
        Amplitude (a torque in N m for the arm; small enough to stay linear).
    """
    T = real_scalar("duration", duration, positive=True)
    h = real_scalar("dt", dt, positive=True)
    f0 = real_scalar("f0", f0, positive=True)
    f1 = real_scalar("f1", f1, positive=True)
    A = real_scalar("amplitude", amplitude, positive=True)
    if f1 >= 0.5 / h:
        raise ValidationError("f1", f"must be below the Nyquist frequency {0.5 / h:g} Hz, got {f1}")
    n = int(round(T / h))
    if n < 2:
        raise ValidationError("duration", f"expected at least 2 samples, got duration/dt = {T / h:g}")
    t = h * np.arange(n, dtype=float)
    u = A * scipy.signal.chirp(t, f0=f0, t1=T, f1=f1, method="linear")
    t.setflags(write=False)
    u.setflags(write=False)
    return ChirpSignal(t, u, f0, f1, A)


@dataclass(frozen=True)
class FrequencyResponse:
    """Empirical frequency response from input/output records.

    Attributes
    ----------
    f_hz : (k,) array
        Frequency grid [Hz] (0 .. fs/2, step ``fs / nperseg``).
    H : (k,) complex array
        H1 estimate ``S_uy / S_uu`` [output unit / input unit].
    coherence : (k,) array
        Magnitude-squared coherence ``|S_uy|^2 / (S_uu S_yy)`` in [0, 1].
    fs : float
        Sampling frequency [Hz].
    nperseg : int
        Welch segment length [samples].
    """

    f_hz: FloatArray
    H: NDArray[np.complex128]
    coherence: FloatArray
    fs: float
    nperseg: int

    @property
    def magnitude(self) -> FloatArray:
        """``|H|`` [output unit / input unit]."""
        return np.abs(self.H)

    @property
    def magnitude_db(self) -> FloatArray:
        """``20 log10 |H|`` [dB]."""
        return 20.0 * np.log10(np.maximum(np.abs(self.H), np.finfo(float).tiny))

    @property
    def omega(self) -> FloatArray:
        """Frequency grid [rad/s]."""
        return 2.0 * math.pi * self.f_hz

    @property
    def resolution_hz(self) -> float:
        """Grid step ``fs / nperseg`` [Hz]."""
        return self.fs / self.nperseg


def h1_frequency_response(u: ArrayLike, y: ArrayLike, fs: float, *, resolution_hz: float = 0.1,
                          nperseg: int | None = None, overlap: float = 0.5, window: str = "hann") -> FrequencyResponse:
    """H1 estimate of the frequency response ``y/u`` by Welch averaging.

    ``H1(f) = S_uy(f) / S_uu(f)`` (cross spectrum :func:`scipy.signal.csd`
    over input auto-spectrum :func:`scipy.signal.welch`; with scipy's
    convention ``S_uy = E[conj(U) Y]``), unbiased by output noise; coherence
    ``|S_uy|^2 / (S_uu S_yy)``.

    Parameters
    ----------
    u, y : (n,) arrays
        Input (e.g. torque [N m]) and output (e.g. w_tip [m]) samples.
    fs : float
        Sampling frequency [Hz].
    resolution_hz : float
        Wanted frequency step [Hz]; ``nperseg = ceil(fs / resolution_hz)`` when
        ``nperseg`` is not given (0.1 Hz or finer resolves the first mode, half-power
        width ``2 xi f1 ~ 0.5 Hz``).
    nperseg : int or None
        Explicit segment length [samples]; must not exceed ``n``.
    overlap : float
        Segment overlap fraction in [0, 1).
    window : str
        Window name for :func:`scipy.signal.get_window`.
    """
    uv = checked_vector("u", u, min_size=8)
    yv = checked_vector("y", y, min_size=8)
    same_length("y", yv, "u", uv)
    fs = real_scalar("fs", fs, positive=True)
    ov = real_scalar("overlap", overlap, low=0.0, high=1.0, high_inclusive=False)
    if nperseg is None:
        res = real_scalar("resolution_hz", resolution_hz, positive=True)
        nps = int(math.ceil(fs / res))
        if nps > uv.size:
            raise ValidationError("resolution_hz", f"{res:g} Hz needs segments of {nps} samples; the record has {uv.size}")
    else:
        nps = positive_int("nperseg", nperseg, minimum=8)
        if nps > uv.size:
            raise ValidationError("nperseg", f"must not exceed the record length {uv.size}, got {nps}")
    if not np.any(uv != uv[0]):
        raise ValidationError("u", "the input is constant: no excitation")
    nov = int(ov * nps)
    kw = dict(fs=fs, window=window, nperseg=nps, noverlap=nov, detrend="constant")
    f, Suu = scipy.signal.welch(uv, **kw)
    _, Syy = scipy.signal.welch(yv, **kw)
    _, Suy = scipy.signal.csd(uv, yv, **kw)
    tiny = np.finfo(float).tiny
    H = Suy / np.maximum(Suu, tiny)
    coh = np.abs(Suy) ** 2 / np.maximum(Suu * Syy, tiny)
    coh = np.clip(coh, 0.0, 1.0)
    for arr in (f, H, coh):
        arr.setflags(write=False)
    return FrequencyResponse(f, H, coh, fs, nps)


@dataclass(frozen=True)
class ResonancePeaks:
    """Resonance peaks picked on ``|H|`` (dB), sorted by frequency.

    Attributes
    ----------
    f_hz : (k,) array
        Peak frequencies after parabolic interpolation [Hz].
    omega : (k,) array
        The same in rad/s.
    magnitude : (k,) array
        Interpolated ``|H|`` at the peaks [output unit / input unit].
    magnitude_db : (k,) array
        The same in dB.
    prominence_db : (k,) array
        Prominence of each peak [dB] (:func:`scipy.signal.find_peaks`).
    coherence : (k,) array
        Coherence at the peak bins.
    index : (k,) int array
        Grid index of each peak bin.
    """

    f_hz: FloatArray
    omega: FloatArray
    magnitude: FloatArray
    magnitude_db: FloatArray
    prominence_db: FloatArray
    coherence: FloatArray
    index: NDArray[np.intp]

    @property
    def count(self) -> int:
        """Number of peaks."""
        return int(self.f_hz.size)


def find_resonances(response: FrequencyResponse, *, band: tuple[float, float] = (2.0, 45.0),
                    prominence_db: float = 6.0, min_coherence: float = 0.0) -> ResonancePeaks:
    """Resonance peaks of an estimated frequency response.

    :func:`scipy.signal.find_peaks` on ``20 log10 |H|`` restricted to
    ``band``, keeping peaks with at least ``prominence_db`` of prominence and
    coherence at least ``min_coherence``; each peak is refined by the vertex of
    the parabola through the peak bin and its two neighbours (in dB):
    ``p = (a - c) / (2 (a - 2b + c))``, ``f = f_k + p df``,
    ``|H|_dB = b - (a - c) p / 4``.

    Parameters
    ----------
    response : FrequencyResponse
        Output of :func:`h1_frequency_response`.
    band : (float, float)
        Search band [Hz]; for the arm's w_tip/torque the rigid mode is absent
        (w_tip only sees the flexural modes: the response is flat below the
        first resonance) but the chirp has no energy below f0, so start above it.
    prominence_db : float
        Minimum prominence [dB].
    min_coherence : float
        Minimum coherence at the peak bin, in [0, 1].
    """
    if not isinstance(response, FrequencyResponse):
        raise ValidationError("response", f"expected a FrequencyResponse, got {type(response).__name__}")
    try:
        lo, hi = (float(band[0]), float(band[1]))
    except (TypeError, ValueError, IndexError):
        raise ValidationError("band", f"expected (f_low, f_high) in Hz, got {band!r}") from None
    if not (0 <= lo < hi):
        raise ValidationError("band", f"expected 0 <= f_low < f_high, got {band!r}")
    prom = real_scalar("prominence_db", prominence_db, positive=True)
    cmin = real_scalar("min_coherence", min_coherence, low=0.0, high=1.0)
    f = response.f_hz
    sel = np.nonzero((f >= lo) & (f <= hi))[0]
    if sel.size < 3:
        raise ValidationError("band", f"fewer than 3 frequency bins in {band!r} Hz (step {response.resolution_hz:g} Hz)")
    mdb = response.magnitude_db
    local, props = scipy.signal.find_peaks(mdb[sel], prominence=prom)
    idx = sel[local]
    keep = (idx > 0) & (idx < f.size - 1) & (response.coherence[idx] >= cmin)
    idx, prominences = idx[keep], props["prominences"][keep]
    df = response.resolution_hz
    a, b, c = mdb[idx - 1], mdb[idx], mdb[idx + 1]
    den = a - 2.0 * b + c
    p = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
    p = np.clip(p, -0.5, 0.5)
    fk = f[idx] + p * df
    peak_db = b - 0.25 * (a - c) * p
    out = (fk, 2.0 * math.pi * fk, 10.0 ** (peak_db / 20.0), peak_db, prominences.astype(float),
           response.coherence[idx].astype(float), idx.astype(np.intp))
    for arr in out:
        arr.setflags(write=False)
    return ResonancePeaks(*out)


@dataclass(frozen=True)
class SweptSineResult:
    """Result of :func:`identify_resonances`: the estimated response and its peaks."""

    response: FrequencyResponse
    peaks: ResonancePeaks


def identify_resonances(u: ArrayLike, y: ArrayLike, fs: float, *, band: tuple[float, float] = (2.0, 45.0),
                        resolution_hz: float = 0.1, prominence_db: float = 6.0, min_coherence: float = 0.0,
                        overlap: float = 0.5) -> SweptSineResult:
    """Natural frequencies from a swept-sine test (4.4, Figure 4.5).

    :func:`h1_frequency_response` of ``y`` (the strain-gauge w_tip [m]) to
    ``u`` (the torque [N m]) followed by :func:`find_resonances`; see those
    for the parameters. Peak frequencies are in ``result.peaks.f_hz`` [Hz] and
    ``result.peaks.omega`` [rad/s].
    """
    resp = h1_frequency_response(u, y, fs, resolution_hz=resolution_hz, overlap=overlap)
    return SweptSineResult(resp, find_resonances(resp, band=band, prominence_db=prominence_db, min_coherence=min_coherence))
