"""Narrowband pickup (mains hum) in the logs: found in the base model's residual windows and removed.

A mains line is a sinusoid of fixed frequency whose amplitude and phase stay put over a whole log: it is in every
shooting window at the same power, and its per-window phasors (taken against absolute time) agree. A gap at one
frequency is neither: a resonance excited by a sweep or a multisine changes amplitude and phase from window to
window (it is the response to the motion). :func:`find_lines` looks for bins of the window-median periodogram
``LINE_RATIO`` times above the median of the bins around them, refines each one's frequency on the whole logs,
and keeps it only where its per-window phasors are coherent in every log (``|sum z_w|^2 / (M sum |z_w|^2) >=
COHERENCE``; random phases give about ``1 / M``) and the segment-state fit leaves that frequency alone (the
median depletion of its bin, :func:`smpc.gap.noise.depletion`, at least ``FREE``: a gap the state fit cannot take,
a constant gauge offset, leaves the same projection residual in every window, a coherent oscillation at the
flexural mode's frequency, measured at 8 Hz on the rig benchmark's offset logs), and the neighbouring harmonics
of the window rate are not coherent as well (that waveform, repeated in every window, is coherent at all of
them: 0.94-0.99 at 6-12 Hz on those logs; a line is coherent at its own frequency only). Only lines near a
harmonic of the mains (``GapConfig.line_mains_hz``: 50 and 60 Hz, harmonics up to the 10th, their aliases at the
sample rate, within ``MAINS_TOLERANCE``) are kept: a loop's self-sustained oscillation is as coherent as pickup (a
16.3 Hz oscillation of the delayed strain-rate loop on the extended set's ``ind:time_delay/m0/200hz-tipfb-multisine/s5``
was removed as pickup, which spoilt the delay's fit). :func:`remove_lines` subtracts each log's least-squares sinusoid
at that frequency from its measurements, so the rest of the diagnosis sees the logs without the pickup (the noise
model reports it, :mod:`smpc.gap.floor`).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.gap.data import GapData
from smpc.gap.noise import depletion
from smpc.gap.prediction import Prediction

__all__ = ["find_lines", "remove_lines", "near_mains", "LINE_RATIO", "COHERENCE", "FREE", "MAINS_HARMONICS",
           "MAINS_TOLERANCE"]

#: Window-median periodogram over the median of the surrounding bins that marks a candidate line.
LINE_RATIO = 8.0
#: Phase coherence of the per-window phasors a line needs in every log.
COHERENCE = 0.5
#: Least median share of a line's bin the segment-state fit must leave (50 Hz at 200 Hz on the arm: 0.99).
FREE = 0.9
_MAX_LINES = 3
#: Mains harmonics considered (their aliases at the sample rate included).
MAINS_HARMONICS = 10
#: Tolerance of a line's frequency about a mains harmonic, as a share of that harmonic: the 0.5 % (0.25 Hz at 50 Hz)
#: a public grid holds its frequency within (0.2 Hz in normal operation in Europe). A wider one reaches far at high
#: harmonics, which alias anywhere: at 1 % the 7th of 60 Hz (420 Hz, aliased to 20 Hz at 200 Hz sampling) would
#: take a 16.3 Hz oscillation.
MAINS_TOLERANCE = 0.005


def near_mains(f: float, Ts: float, mains: Sequence[float], resolution: float) -> bool:
    """Whether ``f`` [Hz] lies within ``MAINS_TOLERANCE`` of a harmonic ``k f_0`` (``k <= MAINS_HARMONICS``) of a
    mains frequency ``f_0`` in ``mains``, or of that harmonic's alias at the sample time ``Ts`` [s], plus
    ``resolution`` [Hz] (a quarter of the window's bin: the refined frequency's grid)."""
    fs = 1.0 / Ts
    for f0 in mains:
        for k in range(1, MAINS_HARMONICS + 1):
            h = k * f0
            alias = abs((h + fs / 2.0) % fs - fs / 2.0)
            if abs(f - alias) <= MAINS_TOLERANCE * h + resolution:
                return True
    return False


def _phasors(p: Prediction, c: int, f: float) -> NDArray[np.complex128]:
    """Per window, ``sum_k e_k exp(-2 pi i f t_k)`` of the residual [output units] against absolute time."""
    e = (p.residual[:, c] * p.sigma[c]).reshape(p.starts.size, p.length)
    t = p.t.reshape(p.starts.size, p.length)
    return np.sum(e * np.exp(-2j * math.pi * f * t), axis=1)


def _coherence(z: NDArray[np.complex128]) -> float:
    d = float(np.sum(np.abs(z) ** 2))
    return float(np.abs(np.sum(z)) ** 2 / (z.size * d)) if d > 0 else 0.0


def find_lines(preds: Sequence[Prediction], mains: Sequence[float] | None) -> list[tuple[int, float]]:
    """``[(channel, frequency [Hz])]`` of coherent narrowband lines in the base residual of every log (logs of one
    sample time and segment length; otherwise none); with ``mains`` (``GapConfig.line_mains_hz``), only near a
    mains harmonic or its alias (:func:`near_mains`), with ``None`` at any frequency."""
    if len({(round(p.data.Ts, 9), p.length) for p in preds}) != 1 or preds[0].length < 32:
        return []
    Ts, L = preds[0].data.Ts, preds[0].length
    out: list[tuple[int, float]] = []
    for c in range(preds[0].residual.shape[1]):
        W = np.concatenate([(p.residual[:, c] * p.sigma[c]).reshape(p.starts.size, L) for p in preds])
        if W.shape[0] < 4:
            continue
        med = np.median(np.abs(np.fft.rfft(W - W.mean(axis=1, keepdims=True), axis=1)) ** 2, axis=0)
        nb = med.size
        free = np.ones(nb)
        if all(p.state_basis is not None for p in preds):
            free = np.median(np.concatenate([depletion(np.asarray(p.state_basis), p.residual.shape[1])[:, :, c]
                                             for p in preds]),
                             axis=0)
        ratio = np.zeros(nb)
        for j in range(3, nb - 1):
            around = np.r_[med[max(2, j - 8):j - 1], med[j + 2:min(nb - 1, j + 9)]]
            ratio[j] = med[j] / np.median(around) if around.size >= 4 and np.median(around) > 0 else 0.0
        for j in np.argsort(ratio)[::-1][:_MAX_LINES]:
            if ratio[j] < LINE_RATIO:
                break
            if free[j] < FREE:
                continue
            f = _refine(preds, c, j / (L * Ts), 0.5 / (L * Ts))
            if free[int(round(f * L * Ts))] < FREE:
                continue  # the refined frequency fell into the state fit's band
            if mains is not None and not near_mains(f, Ts, mains, 0.25 / (L * Ts)):
                continue  # not where mains pickup sits: a self-sustained oscillation is as coherent
            if any(cc == c and abs(ff - f) < 1.5 / (L * Ts) for cc, ff in out):
                continue  # a line between two bins shows in both
            # a waveform repeated in every window (what the state fit leaves of a constant offset) is coherent at
            # every harmonic of the window rate, a line at its own frequency only
            periodic = any(all(_coherence(_phasors(p, c, h / (L * Ts))) >= COHERENCE for p in preds) for h in (j - 1, j + 1))
            if not periodic and all(_coherence(_phasors(p, c, f)) >= COHERENCE for p in preds):
                out.append((c, f))
    return out


def _refine(preds: Sequence[Prediction], c: int, f0: float, df: float) -> float:
    """The frequency within ``f0 +- df`` (half a bin) of the largest pooled whole-log periodogram (grid of 401
    points)."""
    fs = np.linspace(f0 - df, f0 + df, 401)
    power = np.zeros(fs.size)
    for p in preds:
        e = p.residual[:, c] * p.sigma[c]
        power += np.abs(np.exp(-2j * math.pi * np.outer(fs, p.t)) @ e) ** 2
    return float(fs[int(np.argmax(power))])


def remove_lines(logs: Sequence[GapData], preds: Sequence[Prediction], lines: Sequence[tuple[int, float]]
                 ) -> tuple[list[GapData], list[dict[str, Any]]]:
    """Each log with its least-squares sinusoid at every line subtracted from the line's channel (fitted on the
    base residual, subtracted from every sample); and per line ``{"channel", "hz", "amplitude"}`` (per log)."""
    names = logs[0].output_names
    ys = [np.array(d.y, dtype=float) for d in logs]
    info = []
    for c, f in lines:
        amps = {}
        for d, p, y in zip(logs, preds, ys):
            e = p.residual[:, c] * p.sigma[c]
            A = np.column_stack([np.sin(2 * math.pi * f * p.t), np.cos(2 * math.pi * f * p.t)])
            ab = np.linalg.lstsq(A, e, rcond=None)[0]
            y[:, c] -= ab[0] * np.sin(2 * math.pi * f * d.t) + ab[1] * np.cos(2 * math.pi * f * d.t)
            amps[d.name] = float(math.hypot(ab[0], ab[1]))
        info.append({"channel": names[c], "hz": f, "amplitude": amps})
    out = [GapData(d.name, d.t, d.u, y, d.output_names, dict(d.metadata), d.valid) for d, y in zip(logs, ys)]
    return out, info
