"""Structural choices of a candidate family: parameters that choose between two structures at their bounds.

Which side of a gearbox's play an angle sensor reads is not a size but a structure; the arm's library fits it as
the share of the play the sensor sees (1 motor side, 0 arm side), so a fit can move it, but least squares and
the simplex follow the cost from the best start and stop where the path crosses a ridge (measured on the
independent arm's arm-side play, seed 8300: from the motor-side start the fit ended at 0.87, where the arm side,
the other parameters as fitted, costs 24 % less). So after the fit each bound of such a parameter is tried with
the other parameters as fitted, and where one lowers the training cost the candidate is refitted from it and
kept if its BIC is lower (:func:`fit_structures`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.gap.config import GapConfig
from smpc.gap.data import GapData
from smpc.gap.family import ModelFamily
from smpc.gap.fitting import fit_candidate, predict_logs
from smpc.gap.noise import NoiseModel
from smpc.gap.results import CandidateFit

__all__ = ["fit_structures"]


def fit_structures(family: ModelFamily, fit: CandidateFit, train: Sequence[GapData], test: Sequence[GapData],
                   cfg: GapConfig, train_sigma: Sequence[NoiseModel | NDArray[np.float64]],
                   test_sigma: Sequence[NoiseModel | NDArray[np.float64]], smooth: bool = True) -> CandidateFit:
    """``fit`` with each structural parameter (``family.structural``, optional) searched at its bounds.

    For each structural index ``j`` and each bound of it not within 1e-6 of the range from the fitted value, the
    training cost (sum of squared normalised residuals) with ``theta[j]`` at that bound and the others as fitted;
    the best that lowers the fitted cost is the start of a refit (:func:`smpc.gap.fitting.fit_candidate`, that
    one start), kept where its BIC is below the fit's. Returns ``fit`` itself where nothing is better.
    """
    idx = tuple(getattr(family, "structural", ()))
    if not idx:
        return fit
    lo, hi = np.asarray(family.lower, float), np.asarray(family.upper, float)

    def cost(th: NDArray[np.float64]) -> float:
        return float(sum(p.sse for p in predict_logs(family, th, train, train_sigma, cfg)))

    best_c, best_th = cost(fit.theta), None
    for j in idx:
        for bound in (lo[j], hi[j]):
            if abs(fit.theta[j] - bound) <= 1e-6 * max(hi[j] - lo[j], 1e-12):
                continue
            th = fit.theta.copy()
            th[j] = bound
            c = cost(th)
            if np.isfinite(c) and c < best_c:
                best_c, best_th = c, th
    if best_th is None:
        return fit
    refit = fit_candidate(family, train, test, cfg, train_sigma=train_sigma, test_sigma=test_sigma, starts=[best_th],
                          effects=fit.effects, smooth=smooth)
    if refit.bic >= fit.bic:
        return fit
    return CandidateFit(refit.effects, refit.params, refit.theta, refit.train_gap, refit.test_gap, refit.bic,
                        fit.nfev + refit.nfev, fit.seconds + refit.seconds, refit.test_predictions)
