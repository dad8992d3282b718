"""Power of a diagnosis: how large a gap the logs could have shown, and whether they could show the library's effects.

A verdict ``none`` says that no channel's held-out excess over the noise floor is material. That means something
only where an excess of the library's smallest effects would have been seen:

* :func:`detectable_excess`: per channel, the smallest excess over the floor [floor units] the logs detect, the
  larger of the materiality threshold and ``(z_{1 - alpha / p} + z_{0.9}) sd``, where ``sd`` is the standard
  deviation of the channel's gap under the noise model (``sqrt(2 sum_s ||R_s||_F^2) / N``: ``sqrt(2 / N)`` for white
  noise; coloured noise has fewer independent values). An excess that large is material and exceeds the null's
  one-sided ``1 - alpha / p`` quantile with probability 0.9.
* :func:`effect_excess`: the excess an effect at a given size would leave in the base model's residual on the same
  logs, ``mean((r_base - r_effect)^2)`` per channel (both predictions fit their segment states to the same data,
  so the difference is the effect's output with what the states absorb of it projected out).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import scipy.stats
from numpy.typing import NDArray

from smpc.gap.noise import ar_autocorrelation
from smpc.gap.prediction import Prediction

__all__ = ["detectable_excess", "effect_excess", "gap_sd", "POWER"]

#: Probability with which an excess of the detectable size is seen.
POWER = 0.9


def gap_sd(preds: Sequence[Prediction], c: int) -> float:
    """Standard deviation of channel ``c``'s gap pooled over ``preds`` under their noise models [floor units]:
    ``sqrt(2 sum_s ||R_s||_F^2) / N``, ``R_s`` the (L, L) correlation of a segment (``sqrt(2 / N)`` for white
    noise), ``N`` the channel's valid values; the state fit's projection, which takes ``n`` of each segment's
    dimensions, is left out (an upper bound)."""
    var, n = 0.0, 0
    for pr in preds:
        L = pr.length
        ar = pr.noise.channels[c].ar if pr.noise is not None else ()
        rho = ar_autocorrelation(ar, L)
        fro = L + 2.0 * float(np.sum((L - np.arange(1, L)) * rho[1:] ** 2))
        var += 2.0 * pr.starts.size * fro
        n += int(np.count_nonzero(pr.valid[:, c]))
    return math.sqrt(var) / max(n, 1)


def detectable_excess(preds: Sequence[Prediction], alpha: float, material: float) -> dict[str, float]:
    """``{channel: smallest detectable excess over the floor}`` [floor units] of the logs ``preds``."""
    names = preds[0].data.output_names
    z = float(scipy.stats.norm.isf(alpha / len(names)) + scipy.stats.norm.isf(1.0 - POWER))
    return {ch: float(max(material, z * gap_sd(preds, c))) for c, ch in enumerate(names)}


def effect_excess(base: Sequence[Prediction], effect: Sequence[Prediction]) -> dict[str, float]:
    """``{channel: mean squared difference of the two models' normalised residuals}`` [floor units], pooled over logs."""
    names = base[0].data.output_names
    sse = np.zeros(len(names))
    cnt = np.zeros(len(names))
    for b, e in zip(base, effect):
        d: NDArray[np.float64] = (b.residual - e.residual) * b.valid
        sse += np.sum(d ** 2, axis=0)
        cnt += np.count_nonzero(b.valid, axis=0)
    return {ch: float(sse[c] / max(cnt[c], 1)) for c, ch in enumerate(names)}
