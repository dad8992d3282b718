"""What a fitted model improves: the held-out excess energy of what the localisation flagged, the
material channels and their closure, the closure of a gap down to the noise floor.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from smpc.gap.config import GapConfig
from smpc.gap.localize import Localization, band_energy, regime_energy
from smpc.gap.prediction import Prediction, pooled_gap
from smpc.gap.verdict import channel_gaps

__all__ = ['flagged_energies', 'improvements', 'material_channels', 'material_closure', 'closure_to_floor']


def flagged_energies(loc: Localization, preds: Sequence[Prediction], spec: Any) -> list[tuple[str, float]]:
    """``(label, held-out excess energy)`` of what the localisation flagged, in report order: each
    flagged band (``band NAME CHANNEL``), regime (``regime NAME``) and whitened channel (``channel
    CH``, sorted); ``overall`` (the pooled gap) when only windows were flagged. :func:`improvements`
    compares two of these; the base's is computed once per localisation, not once per candidate."""
    out: list[tuple[str, float]] = []
    names = preds[0].data.output_names
    for f in loc.flagged("band"):
        band = (float(f.details["f_lo_hz"]), float(f.details["f_hi_hz"]))
        out.append((f"band {f.name} {f.channel}", float(band_energy(preds, band, names.index(f.channel))[0])))
    regs = loc.flagged("regime")
    if regs:
        re_ = regime_energy(preds, spec)
        out += [(f"regime {f.name}", float(re_.get(f.name, (math.nan, 0))[0])) for f in regs]
    chans = sorted({f.channel for f in loc.flagged() if f.kind in ("whiteness", "input_xcorr")})
    if chans:
        g = channel_gaps(preds)
        out += [(f"channel {ch}", float(g[names.index(ch)])) for ch in chans]
    if not out:  # only windows were flagged: the overall gap stands for them
        out.append(("overall", float(pooled_gap(preds))))
    return out


def improvements(loc: Localization, before: list[tuple[str, float]], after: Sequence[Prediction], spec: Any,
                  cfg: GapConfig) -> tuple[str, ...]:
    """Flagged bands, regimes and channels (:func:`flagged_energies` of the base, ``before``) whose
    held-out excess energy falls by ``improve_fraction`` with ``after``."""
    now = dict(flagged_energies(loc, after, spec))
    return tuple(label for label, b in before
                 if math.isfinite(b) and b > 1 and (b - now[label]) / (b - 1) >= cfg.improve_fraction)



def material_channels(loc: Localization, before: Sequence[Prediction], floor: float,
                       cfg: GapConfig) -> dict[int, tuple[str, float, float]]:
    """Flagged channels whose held-out excess over ``floor`` is at least ``cfg.channel_min_excess``:
    ``{index: (name, gap before, excess)}`` (computed once per diagnosis)."""
    names = before[0].data.output_names
    flagged = {f.channel for f in loc.flagged() if f.channel in names}
    b = channel_gaps(before)
    return {c: (ch, float(b[c]), float(b[c]) - floor) for c, ch in enumerate(names)
            if ch in flagged and float(b[c]) - floor >= cfg.channel_min_excess}


def material_closure(material: dict[int, tuple[str, float, float]],
                     after: Sequence[Prediction]) -> dict[str, float]:
    """Share of each material channel's excess (:func:`material_channels`) closed by ``after``."""
    if not material:
        return {}
    a = channel_gaps(after)
    return {ch: (b - float(a[c])) / ex for c, (ch, b, ex) in material.items()}


def closure_to_floor(before: float, after: float, floor: float) -> float:
    d = before - floor
    return float((before - after) / d) if d > 0 else 0.0
