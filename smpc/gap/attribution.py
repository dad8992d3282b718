"""Which effect causes the gap and how far it shrinks: fit, rank, accept, select, attribute.

For each candidate effect the base model is augmented with it and the
effect's few parameters are fitted on the *training* logs by bounded least
squares (:func:`scipy.optimize.least_squares`, trust-region reflective, in
coordinates normalised to the bounds, multi-start) on the multiple-shooting
prediction error. Each fit is then scored on the *held-out* logs (other
experiments): the gap metric is the mean squared prediction residual in
units of each channel's noise floor (1 = the noise floor).

Acceptance of an effect (all three):

1. it lowers the held-out gap;
2. it wins on the information criterion on the training logs:
   ``BIC = SSE + k ln(N)`` (SSE of the normalised residuals, k fitted parameters, N values) below
   the current model's;
3. it improves what the localisation flagged: the held-out excess energy
   (above the floor) of at least one flagged band, regime or channel falls by
   ``improve_fraction`` or more.

Verdict: ``none`` when the localisation flags nothing; otherwise the best
accepted effect by held-out gap if it closes at least ``min_closure`` of the
gap down to the noise floor *and* it can, by its physics, act on every output
channel where the localisation flagged structure with an excess of at least
``channel_min_excess`` over the floor (the library's ``effect_channels``: a
gauge-only torsional mode tuned onto the second flexural mode closes the
gauge's gap but cannot produce the second mode's hub-angle residual), else
``unexplained``. After forward selection, a model made only of *smooth*
effects (the library's ``effect_is_smooth``: everything but stick-slip
friction and backlash on the arm) must also bring the held-out gap below
``margin`` times the noise floor, the level below which the localisation
flags no excess: fitted by least squares, such a model reproduces a rig with
that effect to the noise, so what it leaves above the floor is something the
library lacks (measured on the benchmark's second seed set: a payload change
imitating a withheld cable spring closed 97.9 % of the gap but left 116 floor
units, while every correct smooth verdict ended at most 1.05 times the floor).
Nonsmooth effects keep only the closure test: their predictions jump with the
timing of each stick or gap crossing, and correct friction fits leave up to a
few percent of a large gap. The share of each flagged channel's excess that a
candidate closes is reported (``channel_closure``) but not used: a correct
stick-slip friction fit can leave most of a small hub-angle excess.

Candidates whose held-out gaps are within ``confound_tol`` of the best's reduction are *confounded*: the
held-out data cannot prefer one of them, so the verdict among them is the one
with the fewest fitted parameters (the "one standard error" rule of model
selection: the simplest model within the noise of the best), ties broken by
the lowest BIC; the library says which experiment would separate them. (Measured
on the withheld-effect benchmark: a 7 % gauge-scale error is reproduced to the
noise floor by a gauge-only torsional mode tuned onto the first flexural mode,
whose three parameters fit the training logs slightly better in-sample.) Greedy forward selection adds further effects while
the remaining gap is significant and an addition passes the same tests on
the remaining gap (:mod:`smpc.gap.several`: every remaining effect screened beside the current fit at each step;
additions the held-out data cannot tell apart are confounded, with their separating experiment; each named
effect's share of the closure). A best accepted effect that is ``unexplained`` only as a single effect (it closes
less than ``min_closure`` alone, or cannot act on a flagged channel) starts the selection too: a log with several
effects is named with all of them when together they close ``min_closure`` and reach every flagged channel.

The parts: :mod:`smpc.gap.config` (settings), :mod:`smpc.gap.results` (what comes back),
:mod:`smpc.gap.fitting` (a candidate's fit), :mod:`smpc.gap.scoring` (what a fit improves),
:mod:`smpc.gap.baseline` (the base model), :mod:`smpc.gap.selection` (ranking, acceptance),
:mod:`smpc.gap.several` (forward selection, shares of the closure),
:mod:`smpc.gap.answer` (the answer and the power of a ``none``); this module runs them (:func:`diagnose`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Sequence

from smpc.errors import ValidationError
from smpc.gap.answer import final_answer, library_power, power_verdict
from smpc.gap.baseline import check_logs, compute_baseline
from smpc.gap.config import METRIC, GapConfig
from smpc.gap.data import GapData
from smpc.gap.family import CandidateLibrary
from smpc.gap.fitting import fit_candidate
from smpc.gap.noise import NoiseModel
from smpc.gap.power import detectable_excess
from smpc.gap.prediction import pooled_gap
from smpc.gap.results import CandidateFit, GapDiagnosis, RankedEffect, SelectionStep
from smpc.gap.selection import VerdictState, confounded_choice, rank_candidates, single_effect
from smpc.gap.several import complete_partial, forward_selection

__all__ = ["GapConfig", "CandidateFit", "RankedEffect", "SelectionStep", "GapDiagnosis", "fit_candidate", "diagnose",
           "METRIC", "confounded_choice"]


def diagnose(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary,
             cfg: GapConfig = GapConfig(), noise: NoiseModel | None = None) -> GapDiagnosis:
    """Where the gap lies, which candidate effect causes it, how far it shrinks.

    Parameters
    ----------
    train : sequence of GapData
        Training logs (the fits).
    test : sequence of GapData
        Held-out logs (other experiments): ranking, acceptance and the gap numbers.
    library : CandidateLibrary
    cfg : GapConfig
    noise : NoiseModel, optional
        The channels' noise from a log at rest (:func:`smpc.gap.noise.noise_from_rest`); default: estimated from
        the logs (``cfg.noise_model``).

    Returns
    -------
    GapDiagnosis
    """
    t0 = time.perf_counter()
    check_logs(train, test)
    if noise is not None and len(noise.channels) != train[0].y.shape[1]:
        raise ValidationError("noise", f"expected a model of {train[0].y.shape[1]} channels, got {len(noise.channels)}")
    stages: dict[str, float] = {}
    b = compute_baseline(train, test, library, cfg, noise, stages)
    train, test = b.train, b.test  # without narrowband pickup, where the baseline found and removed some
    gap = b.loc.significant and b.is_material
    t1 = time.perf_counter()
    fits, ranked = rank_candidates(train, test, library, cfg, b) if gap or cfg.rank_without_gap else ({}, [])
    stages["candidates"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    v = VerdictState(final_preds=list(b.base_te))
    if b.loc.significant and not b.is_material:
        ch, ex = max(b.excess.items(), key=lambda kv: kv[1])
        v.reason = (f"the held-out gap ({b.gap_before:.4g}) has no material excess over the noise floor ({b.floor:.3g}; "
                    f"the largest, on {ch}, is {ex:.3g} < {cfg.material_excess:g} floor units): the {len(b.remarks)} "
                    "flagged localisation test(s) detect structure in a residual at the floor (see remarks), not a gap"
                    + ("" if cfg.rank_without_gap else "; no candidate fitted (GapConfig.rank_without_gap)"))
    elif b.loc.significant:
        single_effect(library, cfg, b, fits, ranked, v)
        if v.verdict not in ("none", "unexplained"):
            # a verdict judged at a chaotic model's horizon: no further effect is added on the standard segments,
            # where the residual it leaves is the chaos's, not another effect's
            forward_selection(train, test, library, cfg if v.horizon is None else dataclasses.replace(cfg, max_effects=1),
                               b, fits, ranked, v)
        else:  # one effect alone may be too little: a log with several effects reaches the selection all the same
            complete_partial(train, test, library, cfg, b, fits, ranked, v)
    elif not cfg.rank_without_gap:
        v.reason += "; no candidate fitted (GapConfig.rank_without_gap)"
    stages["selection"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    detectable = detectable_excess(b.base_te, cfg.alpha, cfg.material_excess)
    power = library_power(train, test, library, cfg, b, detectable) if cfg.power and v.verdict == "none" else None
    if power is not None:
        power_verdict(power, detectable, v, cfg.power_share)
    stages["power"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    answer = None
    if v.verdict not in ("none", "unexplained", "inconclusive"):
        hz = v.horizon
        answer = final_answer(library, tuple(s.effect for s in v.steps), train, b.ts,
                         b.base_te if hz is None else hz.base_te,
                         v.final_preds if hz is None else list(hz.fit.test_predictions),
                         b.floor if hz is None else hz.floor, v.form_mismatch,
                         v.steps[-1].params if hz is None else hz.fit.params,
                         cfg if hz is None else dataclasses.replace(cfg, segment_s=hz.segment_s), v)
    stages["answer"] = time.perf_counter() - t1
    substitutes = tuple(f"substitute {e}: beside the named effects it adds {share:.3g} of what it closes alone "
                        f"(< complement_share {cfg.complement_share:g}), not a second effect" for e, share in v.substitutes)
    return GapDiagnosis(METRIC, b.gap_before, b.floor, pooled_gap(b.base_tr), b.loc.significant, v.verdict,
                        tuple(ranked), tuple(s.effect for s in v.steps), tuple(v.steps), tuple(v.confounded),
                        v.separating, b.loc, v.loc_after, tuple(b.base_te), tuple(v.final_preds),
                        time.perf_counter() - t0, v.reason, b.is_material, b.remarks + substitutes, v.form_mismatch,
                        answer.remaining_excess if answer is not None else None, answer,
                        v.horizon.as_dict() if v.horizon is not None else None, b.noise, detectable, power,
                        {k: float(x) for k, x in stages.items()})
