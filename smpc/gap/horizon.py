"""The predictability horizon of a fitted model, and the segment length a chaotic model is judged on.

A multiple-shooting prediction fits each segment's initial state and compares the model's trajectory with
the log over the segment. For a chaotic model (a rattling play behind a flexible arm is an impact
oscillator) that comparison fails over a segment longer than the model's predictability horizon even when
the model is exact: the best initial state the noisy data determine leaves an error that grows
exponentially along the segment, and the residual then measures the segment's length, not the model. The
remedy of the multiple-shooting literature for chaotic data (Baake, Baake, Bock and Briggs, Phys. Rev. A 45,
5524, 1992) is segments shorter than that horizon.

:func:`predictability_horizons` measures it on the model itself: each held-out segment is simulated from its
fitted state and from ``n_dirs`` states displaced by ``eps`` of the state scale in random directions; the
horizon is the first sample at which a displaced trajectory departs from the fitted one by more than the
noise floor of a channel (the model's own sensitivity, no data involved). A model that is not chaotic keeps
such a displacement far below the floor over any segment: on the independent benchmark's cogging logs
(out of the library) the fitted friction and backlash models stayed below 0.11 of the floor on every
held-out segment, while a backlash model fitted to a 0.8 deg play (one fit of log m1/s1) departed by up to 7
floor units, after 33-76 of 100 samples on 4 of 12 segments. :func:`horizon_length` turns the horizons into the segment length
the diagnosis judges such a model on.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.gap.prediction import Prediction

__all__ = ["predictability_horizons", "horizon_length"]


def predictability_horizons(family: Any, theta: NDArray[np.float64], pred: Prediction, *, eps: float = 1e-3,
                            n_dirs: int = 3, seed: int = 0) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Per segment of ``pred``: the first sample at which the model, started ``eps`` of its state scale away
    from the fitted state, departs from the fitted trajectory by more than the noise floor.

    Parameters
    ----------
    family : ModelFamily
        The model ``pred`` was made with (``simulate_segments``, ``state_scale``).
    theta : (q,) array
    pred : Prediction
        Its multiple-shooting prediction of a log (fitted segment states ``pred.x0``).
    eps : float
        Size of the displacement relative to :meth:`state_scale` (1e-3: a linear, stable model moves its
        outputs by well under a hundredth of the floor; a chaotic one amplifies it past the floor).
    n_dirs : int
        Random displacement directions per segment (seeded by ``seed``: the result is reproducible).

    Returns
    -------
    horizon : (S,) int array
        Samples [0, length]; ``length`` where no displaced trajectory reaches the floor.
    departure : (S,) array
        Largest departure over the segment [floor units].
    """
    rng = np.random.default_rng(seed)
    S, L, n = pred.starts.size, pred.length, pred.n_states
    if n == 0:
        return np.full(S, L, dtype=np.int64), np.zeros(S)
    scale = np.asarray(family.state_scale(theta), dtype=float)
    X = [pred.x0]
    for _ in range(n_dirs):
        d = rng.standard_normal((S, n))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        X.append(pred.x0 + eps * d * scale)
    Y = family.simulate_segments(theta, pred.data, np.tile(pred.starts, n_dirs + 1), L, np.concatenate(X))
    Y = Y.reshape(n_dirs + 1, S, L, -1)
    dev = np.max(np.abs(Y[1:] - Y[0][None]) / pred.sigma, axis=(0, 3))  # (S, L) [floor units]
    over = dev > 1.0
    horizon = np.where(over.any(axis=1), np.argmax(over, axis=1), L).astype(np.int64)
    return horizon, dev.max(axis=1)


def horizon_length(horizons: NDArray[np.int64], length: int, *, max_halvings: int = 3, min_samples: int = 8) -> int | None:
    """The segment length [samples] to judge a model on: ``length`` halved until it is no longer than the
    shortest horizon (at most ``max_halvings`` times, never below ``min_samples``); ``None`` when every
    segment stays predictable over ``length`` (the model is not chaotic on these logs)."""
    h = int(np.min(horizons)) if np.size(horizons) else length
    if h >= length:
        return None
    out = length
    for _ in range(max_halvings):
        if out <= h or out // 2 < min_samples:
            break
        out //= 2
    return out if out < length else None
