"""Which noise model a diagnosis uses, and the figures that describe it (:func:`smpc.gap.diagnose`).

Order of the sources (:mod:`smpc.gap.noise`): a noise log at rest when the user gives one (used on every channel);
otherwise, per channel, the residual-window model of the base model's residual (``GapConfig.noise_model =
"auto"``) where it is needed and holds. Needed: the channel's white model-free floor leaves an excess over all
logs that is material or beyond its scatter (one-sided at the diagnosis's level over the channels; a weak colour,
the independent benchmark's default 8 % of AR(1) at 0.7, leaves 0.05-0.1 floor units, below materiality, which
the scatter of short logs makes material on some). Holds: under the residual-window model the channel's excess is
not material on the training logs nor on the held-out logs, and its whitened residual passes the whiteness test
(Ljung-Box against its projected reference, Bonferroni over the logs, at the diagnosis's level) on every log: its
residual is then the stationary noise of the model. Elsewhere the model-free white floor of each log stays, so a
gap keeps the floor it had before issue 24 (on the rig benchmark's effect logs the window medians take a gap that
fills the windows for colour, and the excess under it stays material; on its withheld second-mode log the hub
angle's 0.2 floor units of excess would pass as noise over all logs pooled, not on the held-out log).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
import scipy.stats

from smpc.gap.localize import ljung_box, ljung_box_reference
from smpc.gap.noise import NoiseModel, noise_from_residuals
from smpc.gap.power import gap_sd
from smpc.gap.prediction import Prediction, channel_floors
from smpc.gap.verdict import channel_gaps

__all__ = ["choose_noise", "noise_summary", "channel_excess_all"]


def channel_excess_all(preds: Sequence[Prediction]) -> np.ndarray:
    """Per channel, the excess over its own floor pooled over ``preds`` [floor units]: the larger of the marginal
    and (for coloured noise) the whitened residual's."""
    ex = channel_gaps(preds) - channel_floors(preds)
    if any(p.noise is not None and not p.noise.white for p in preds):
        ex = np.maximum(ex, channel_gaps(preds, whitened=True) - channel_floors(preds, whitened=True))
    return ex


def choose_noise(base: Sequence[Prediction], white: Sequence[NoiseModel], mode: str, noise_log: NoiseModel | None,
                 material: float, repredict: Callable[[list[NoiseModel]], list[Prediction]], n_train: int,
                 alpha: float) -> tuple[list[NoiseModel], list[Prediction], dict[str, Any]]:
    """The noise model of each log and the base predictions under it (``base`` and ``white`` in the same order).

    Parameters
    ----------
    base : predictions of the base model under ``white``
    white : each log's white model-free model
    mode : ``GapConfig.noise_model``
    noise_log : the model of a log at rest, if given
    material : ``GapConfig.material_excess``
    repredict : the base predictions under other models (same order)
    n_train : how many of the logs (the first) are training logs
    alpha : level of the whiteness test of an adopted channel

    Returns
    -------
    (models, predictions, evidence)
    """
    if noise_log is not None:
        return [noise_log] * len(base), repredict([noise_log] * len(base)), {}
    if mode == "white":
        return list(white), list(base), {}
    names = base[0].data.output_names
    z = float(scipy.stats.norm.isf(alpha / len(names)))
    need = channel_excess_all(base) >= np.minimum(material, [z * gap_sd(base, c) for c in range(len(names))])
    if not np.any(need):
        return list(white), list(base), {"residual_windows": "not needed: no channel's white floor leaves an "
                                                               "excess that is material or beyond its scatter"}
    windows = [(p.residual * p.sigma).reshape(p.starts.size, p.length, -1) for p in base]
    std = np.sqrt(np.mean([m.std ** 2 for m in white], axis=0))
    steps = [white[0].channels[c].quantisation_step for c in range(len(names))]
    model, ev = noise_from_residuals(windows, names, std, steps, [p.state_basis for p in base])
    if model is None:
        return list(white), list(base), ev
    adopt = {int(c) for c in np.flatnonzero(need)}
    while adopt:  # each pass drops at least one channel, so it ends; a channel's test depends on the others' models
        models = [_mixed(w, model, adopt, names) for w in white]
        preds = repredict(models)
        held = {c for c in adopt if _holds(preds, c, material, n_train, alpha)}
        if held == adopt:
            break
        adopt = held
    if not adopt:
        return list(white), list(base), {**ev, "rejected": "the window-median model leaves a material excess "
                                                           "on every channel that needed it (a gap, not noise)"}
    return models, preds, ev


def _holds(preds: Sequence[Prediction], c: int, material: float, n_train: int, alpha: float) -> bool:
    """Whether channel ``c``'s residual is the noise of its model: no material excess on the training nor on the
    held-out logs, and white after whitening on every log."""
    for part in (preds[:n_train], preds[n_train:]):
        if part and channel_excess_all(part)[c] >= material:
            return False
    for p in preds:
        Q, _ = ljung_box(p.white_residual[:, c])
        if ljung_box_reference(p, c, Q)[0] * len(preds) < alpha:
            return False
    return True


def _mixed(white: NoiseModel, model: NoiseModel, adopt: set[int], names: Sequence[str]) -> NoiseModel:
    """``model``'s channels in ``adopt``, ``white``'s elsewhere."""
    chans = tuple(model.channels[c] if c in adopt else white.channels[c] for c in range(len(names)))
    used = ", ".join(names[c] for c in sorted(adopt))
    return NoiseModel(chans, "residual_windows",
                      f"{used}: {model.detail}; elsewhere {white.source} ({white.detail})", model.evidence)


def noise_summary(models: Sequence[NoiseModel], logs: Sequence[Any], evidence: dict[str, Any]) -> dict[str, Any]:
    """JSON-ready: the source, the first log's model per channel (the shared one unless white per log), each
    log's standard deviation per channel, and the evidence of the window medians."""
    names = logs[0].output_names
    out = models[0].as_dict(names)
    out["logs"] = {d.name: {n: float(s) for n, s in zip(names, m.std)} for d, m in zip(logs, models)}
    out.update(evidence)
    return out
