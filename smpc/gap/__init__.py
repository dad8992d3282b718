"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect causes it, how far it shrinks.

Generic (no plant knowledge): it works on a :class:`~smpc.gap.family.ModelFamily`
(a parametrised simulator) and a :class:`~smpc.gap.family.CandidateLibrary`
(the base model augmented with named effects); the flexible arm's library is
:mod:`plants.flexible_arm.gap_effects`.

* :mod:`smpc.gap.prediction`: multiple-shooting prediction, normalised residuals, the gap metric;
* :mod:`smpc.gap.noise`, :mod:`smpc.gap.floor`, :mod:`smpc.gap.lines`: the channels' noise models (coloured,
  quantised, narrowband pickup), which one a diagnosis uses, mains lines removed;
* :mod:`smpc.gap.power`: the smallest detectable excess and whether the logs could show an effect;
* :mod:`smpc.gap.localize`: Ljung-Box, input cross-correlation, bands (H1 + coherence, residual
  spectrum), windows, regimes, Holm / Benjamini-Hochberg corrected flags;
* :mod:`smpc.gap.config`, :mod:`smpc.gap.results`: settings and what comes back; :mod:`smpc.gap.fitting`: bounded
  least-squares fits; :mod:`smpc.gap.selection`: BIC, ranking, acceptance, confounding,
  forward selection; :mod:`smpc.gap.attribution`: :func:`diagnose`;
* :mod:`smpc.gap.report`: markdown page and figures.
"""

from smpc.gap.attribution import (
           METRIC,
           CandidateFit,
           GapConfig,
           GapDiagnosis,
           RankedEffect,
           SelectionStep,
           diagnose,
           fit_candidate,
)
from smpc.gap.data import GapData, estimate_noise_std
from smpc.gap.family import CandidateLibrary, ModelFamily, RegimeSpec
from smpc.gap.localize import Finding, Localization, localize
from smpc.gap.noise import ChannelNoise, NoiseModel, noise_from_rest
from smpc.gap.prediction import Prediction, noise_floor_gap, pooled_gap, predict

__all__ = ["METRIC", "CandidateFit", "GapConfig", "GapDiagnosis", "RankedEffect", "SelectionStep", "diagnose",
           "fit_candidate", "GapData", "estimate_noise_std", "CandidateLibrary", "ModelFamily", "RegimeSpec",
           "Finding", "Localization", "localize", "Prediction", "noise_floor_gap", "pooled_gap", "predict",
           "ChannelNoise", "NoiseModel", "noise_from_rest"]
