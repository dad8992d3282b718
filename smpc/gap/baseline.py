"""The base model on every log: the noise model chosen, the localisation of its residuals, the gap,
the floor, the materiality and the hints the candidates start from (:func:`compute_baseline`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from smpc.errors import ValidationError
from smpc.gap.config import GapConfig
from smpc.gap.data import GapData
from smpc.gap.family import CandidateLibrary
from smpc.gap.fitting import predict_logs, white_noise_models
from smpc.gap.floor import channel_excess_all, choose_noise, noise_summary
from smpc.gap.lines import find_lines, remove_lines
from smpc.gap.localize import Localization, localize, residual_peak_hz
from smpc.gap.noise import NoiseModel
from smpc.gap.prediction import Prediction, noise_floor_gap, pooled_gap
from smpc.gap.scoring import flagged_energies, material_channels
from smpc.gap.verdict import channel_excess, finding_remarks

__all__ = ['check_logs', 'Baseline', 'compute_baseline', 'held_out_excess']


def check_logs(train: Sequence[GapData], test: Sequence[GapData]) -> None:
    if not train:
        raise ValidationError("train", "need at least one training log")
    if not test:
        raise ValidationError("test", "need at least one held-out log (another experiment)")
    names = train[0].output_names
    for d in list(train) + list(test):
        if d.output_names != names:
            raise ValidationError("test", f"log {d.name} has channels {d.output_names}, expected {names}")


@dataclass
class Baseline:
    """The base model's predictions and what the localisation made of them (one diagnosis)."""

    ts: list[NoiseModel]
    vs: list[NoiseModel]
    base_tr: list[Prediction]
    base_te: list[Prediction]
    loc: Localization
    loc_kw: dict[str, Any]
    gap_before: float
    floor: float
    bic_base: float
    hints: Any
    material: dict[int, tuple[str, float, float]]
    excess: dict[str, float]
    is_material: bool
    remarks: tuple[str, ...]
    base_energies: list[tuple[str, float]]
    noise: dict[str, Any] = field(default_factory=dict)
    train: list[GapData] = field(default_factory=list)
    test: list[GapData] = field(default_factory=list)


def held_out_excess(preds: Sequence[Prediction], floor: float) -> dict[str, float]:
    """``{channel: held-out excess over the floor}`` [floor units] of a model's held-out predictions ``preds``, as
    materiality judges it (``GapConfig.material_excess``): against the pooled ``floor`` (white noise), or, where a
    log's noise model is coloured, each channel against its own floor (the state fit absorbs more of a low-pass
    channel's noise), the larger of the marginal and the whitened residual's excess (a noise model fitted to the
    quiet windows leaves a gap in the other windows above it)."""
    if all(p.noise is None or p.noise.white for p in preds):
        return channel_excess(preds, floor)
    names = preds[0].data.output_names
    ex = channel_excess_all(preds)
    return {ch: float(ex[c]) for c, ch in enumerate(names)}


def compute_baseline(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
              noise_log: NoiseModel | None = None, stages: dict[str, float] | None = None) -> Baseline:
    """The base model on every log under the chosen noise model (:func:`smpc.gap.floor.choose_noise`), the
    localisation of its residuals, the gap, the floor, the materiality (marginal and whitened excess), the hints."""
    stages = {} if stages is None else stages
    t0 = time.perf_counter()
    names = train[0].output_names
    ts, vs = white_noise_models(train, cfg), white_noise_models(test, cfg)
    base = library.family(())
    th0 = np.asarray(base.initial, float)
    base_tr = predict_logs(base, th0, train, ts, cfg)
    base_te = predict_logs(base, th0, test, vs, cfg)
    ev: dict[str, Any] = {}
    auto = cfg.noise_std is None and cfg.noise_model == "auto"
    lines = find_lines(base_tr + base_te, cfg.line_mains_hz) if auto else []
    if lines:  # narrowband pickup: removed from the logs, reported with the noise model
        logs, ev["lines"] = remove_lines(list(train) + list(test), base_tr + base_te, lines)
        train, test = logs[:len(train)], logs[len(train):]
        ts, vs = white_noise_models(train, cfg), white_noise_models(test, cfg)
        base_tr = predict_logs(base, th0, train, ts, cfg)
        base_te = predict_logs(base, th0, test, vs, cfg)
    if cfg.noise_std is None or noise_log is not None:
        def repredict(models: list[NoiseModel]) -> list[Prediction]:
            return predict_logs(base, th0, list(train) + list(test), models, cfg)

        models, preds, ev_noise = choose_noise(base_tr + base_te, ts + vs, cfg.noise_model, noise_log,
                                               cfg.material_excess, repredict, len(train), cfg.alpha)
        ev.update(ev_noise)
        ts, vs = models[:len(train)], models[len(train):]
        base_tr, base_te = preds[:len(train)], preds[len(train):]
    summary = noise_summary(ts + vs, list(train) + list(test), ev)
    stages["noise"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    loc_kw: dict[str, Any] = dict(alpha=cfg.alpha, correction=cfg.correction, margin=cfg.margin)
    loc = localize(base_tr + base_te, library.regimes, **loc_kw)
    gap_before = pooled_gap(base_te)
    floor = noise_floor_gap(base_te)
    peak: dict[str, float] = {}
    for c, ch in enumerate(names):
        f = residual_peak_hz(base_tr, c)
        if f:
            peak[ch] = f
    excess = held_out_excess(base_te, floor)
    out = Baseline(ts, vs, base_tr, base_te, loc, loc_kw, gap_before, floor, sum(p.sse for p in base_tr),
                    library.hints(peak), material_channels(loc, base_te, floor, cfg) if loc.significant else {},
                    excess, max(excess.values()) >= cfg.material_excess,
                    tuple(finding_remarks(loc)) if loc.significant else (),
                    flagged_energies(loc, base_te, library.regimes) if loc.significant else [], summary,
                    list(train), list(test))
    stages["baseline"] = time.perf_counter() - t0
    return out
