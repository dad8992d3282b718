"""Ranking, acceptance and the single-effect verdict: every single effect fitted and ranked, the single-effect
verdict (confounded candidates, partial answers, a chaotic model judged at its horizon); several effects at once
(forward selection, the final model's smooth-effect check) are :mod:`smpc.gap.several`'s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.gap.baseline import Baseline
from smpc.gap.config import GapConfig
from smpc.gap.data import GapData
from smpc.gap.family import CandidateLibrary, ModelFamily
from smpc.gap.fitting import FitMemo, predict_logs
from smpc.gap.horizon import horizon_length, predictability_horizons
from smpc.gap.localize import Localization
from smpc.gap.prediction import Prediction, noise_floor_gap, pooled_gap
from smpc.gap.results import CandidateFit, RankedEffect, SelectionStep
from smpc.gap.scoring import closure_to_floor, flagged_energies, improvements, material_closure
from smpc.gap.structure import fit_with_structures, structure_flips
from smpc.gap.verdict import experiment_closure, form_mismatch_tests, parameters_at_bound

__all__ = ['VerdictState', 'HorizonFit', 'rank_candidates', 'single_fit', 'fitted_candidates', 'single_effect', 'confounded_choice', 'form_mismatch_of']


@dataclass
class VerdictState:
    """The verdict as it is being decided (mutable while :func:`diagnose` runs)."""

    verdict: str = "none"
    reason: str = "the localisation flagged nothing: the gap is at the noise floor"
    form_mismatch: bool = False
    confounded: list[tuple[str, str]] = field(default_factory=list)
    substitutes: list[tuple[str, float]] = field(default_factory=list)
    """Additions rejected as substitutes of the current model, each with its complement share
    (:func:`smpc.gap.several._complement_share`)."""
    separating: dict[str, str] = field(default_factory=dict)
    steps: list[SelectionStep] = field(default_factory=list)
    final_preds: list[Prediction] = field(default_factory=list)
    loc_after: Localization | None = None
    horizon: HorizonFit | None = None
    partial: RankedEffect | None = None
    """The best accepted single effect when it is ``unexplained`` only as one effect (it closes less than
    ``min_closure`` alone, or cannot act on a flagged channel): forward selection may complete it
    (:func:`smpc.gap.several.complete_partial`)."""
    own_side: dict[tuple[str, bool], CandidateFit] = field(default_factory=dict)
    """Single fits of one-parameter effects on one side of their neutral value (``(effect, above)``), memoised
    (:func:`smpc.gap.several._own_side_single`)."""


@dataclass(frozen=True)
class HorizonFit:
    """A chaotic candidate judged on segments of its predictability horizon (:func:`_judged_at_horizon`)."""

    segment_s: float
    unpredictable: int
    segments: int
    fit: CandidateFit
    base_te: list[Prediction]
    base_energies: list[tuple[str, float]]
    gap_before: float
    floor: float
    closure: float

    def as_dict(self) -> dict[str, Any]:
        return {"segment_s": self.segment_s, "unpredictable_segments": self.unpredictable, "segments": self.segments,
                "gap_before": self.gap_before, "gap_after": self.fit.test_gap, "gap_floor": self.floor,
                "closure_to_floor": self.closure, "params": dict(self.fit.params),
                "closure_per_experiment": experiment_closure(self.base_te, self.fit.test_predictions)}


def rank_candidates(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                     b: Baseline) -> tuple[dict[str, CandidateFit], list[RankedEffect]]:
    """Every single effect fitted (:func:`fitted_candidates`) and ranked by its held-out gap (with BIC,
    improvements, closures)."""
    channels_of = getattr(library, "effect_channels", lambda effect: None)
    is_shape = getattr(library, "param_is_shape", lambda name: False)
    loc, gap_before, floor = b.loc, b.gap_before, b.floor
    fits = fitted_candidates(train, test, library, cfg, b)
    ranked: list[RankedEffect] = []
    for eid, fit in fits.items():
        fam = library.family((eid,))
        imp = improvements(loc, b.base_energies, fit.test_predictions, library.regimes, cfg) if loc.significant else ()
        wins = fit.bic < b.bic_base
        shrink = 1.0 - fit.test_gap / gap_before if gap_before > 0 else 0.0
        acc = bool(loc.significant and fit.test_gap < gap_before and wins and imp)
        chc = material_closure(b.material, fit.test_predictions)
        reach = channels_of(eid)
        # a channel outside the effect's physical reach whose excess the fit closes anyway (>= min_closure) was
        # the base's echo of the other channels (the segment states are fitted to all of them): reached
        unreached = tuple(ch for ch, c in chc.items() if reach is not None and ch not in reach and c < cfg.min_closure)
        ranked.append(RankedEffect(eid, fit.test_gap, shrink, closure_to_floor(gap_before, fit.test_gap, floor), fit.params,
                                   fit.bic, fit.bic - b.bic_base, wins, imp, acc, fit.seconds, chc, unreached,
                                   tuple(parameters_at_bound(fam, fit.theta, is_shape, cfg.bound_tol)), fit.polished))
    ranked.sort(key=lambda r: r.gap_after)
    return fits, ranked


def single_fit(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
               b: Baseline, eid: str, refine: str = "full", memo: FitMemo | None = None) -> CandidateFit:
    """The single effect ``eid`` fitted from its starts (``family.starts`` of the baseline's hints), every
    structure, as a nonsmooth or smooth family (the library's ``effect_is_smooth``); ``refine``, ``memo``:
    :func:`smpc.gap.fitting.fit_candidate`'s."""
    fam = library.family((eid,))
    smooth = bool(getattr(library, "effect_is_smooth", lambda effect: False)(eid))
    return fit_with_structures(fam, train, test, cfg, train_sigma=b.ts, test_sigma=b.vs, starts=fam.starts(b.hints),
                               effects=(eid,), smooth=smooth, base_cost=b.bic_base, refine=refine, memo=memo)


def fitted_candidates(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                      b: Baseline) -> dict[str, CandidateFit]:
    """Every single effect's fit; a nonsmooth one in full only where it can matter.

    A nonsmooth candidate (the library's ``effect_is_smooth`` False) is fitted by least squares alone first, every
    structure (``refine="least_squares"``: without the Nelder-Mead polish), and in full (``refine="full"``,
    reusing those least squares: the same fit as without this rule) only where its held-out excess over the noise
    floor is at most ``cfg.polish_reach`` times the smallest excess of any candidate, plus ``margin - 1`` floor
    units. The others keep their least-squares fits (``polished`` False). Measured, the full fit's held-out excess
    against the least-squares fit's: 0.62 (the independent benchmark's backlash log 7001), 0.29 (friction on its
    time-delay log 7001, where least squares ends above the base model and the polish falls back near it), 0.15
    (the blind finite-element arm's motor-side backlash: ``GapConfig.polish_reach`` 10 for it); the
    full fit of a candidate beyond the reach changes no decision (it cannot become the verdict, be confounded with
    it or be accepted in its place), and is 30-80 % more than least squares alone (34 s against 6 s for the
    backlash on the time-delay log, where its polish also passes the gate that fits the other sensor side from
    every start). Candidates are taken best first, each full fit lowering the smallest excess the others are
    judged against. A smooth candidate whose family has an ``extension`` (the softening law's knee) is fitted in its
    nested form first (``refine="nested"``) and its extension tried by the same rule, within ``polish_reach`` times
    the smallest excess (without the ``margin - 1`` floor units): the knee, tried on every log, cost 6-21 s on the
    speed benchmark's delay, payload, gauge offset and gauge nonlinearity cases, where the softening is not the best
    candidate.
    """
    smooth_of = getattr(library, "effect_is_smooth", lambda effect: False)
    memos: dict[str, FitMemo] = {eid: {} for eid in library.effect_ids}

    def fit(eid: str, refine: str) -> CandidateFit:
        return single_fit(train, test, library, cfg, b, eid, refine, memos[eid])

    def first_refine(eid: str) -> str:
        if not smooth_of(eid):
            return "least_squares"
        return "nested" if getattr(library.family((eid,)), "extension", ()) else "full"

    fits = {eid: fit(eid, first_refine(eid)) for eid in library.effect_ids}
    for eid in sorted((e for e in fits if not fits[e].polished), key=lambda e: fits[e].test_gap):
        best = min(max(f.test_gap - b.floor, 0.0) for f in fits.values())
        # a smooth candidate's extension without the margin term: near the floor it refines a law the data barely
        # see (the speed benchmark's gauge nonlinearity, 0.02 floor units of excess: the softening's knee, 21 s,
        # fitted at a depth of 0.011, 0.43 floor units away)
        slack = 0.0 if smooth_of(eid) else (cfg.margin - 1.0) * b.floor
        reach = math.inf if math.isinf(cfg.polish_reach) else cfg.polish_reach * best + slack
        if fits[eid].test_gap - b.floor <= reach:
            first, full = fits[eid], fit(eid, "full")
            fits[eid] = dataclasses.replace(full, nfev=first.nfev + full.nfev, seconds=first.seconds + full.seconds)
    return fits


def single_effect(library: CandidateLibrary, cfg: GapConfig, b: Baseline, fits: dict[str, CandidateFit],
                   ranked: list[RankedEffect], v: VerdictState) -> None:
    """The best accepted single effect (confounded ones named with their separating experiment), or why
    none is the cause; a nonsmooth effect that closes most of the gap may be a partial (form_mismatch) answer."""
    v.verdict = "unexplained"
    floor, gap_before = b.floor, b.gap_before
    accepted_rows = [r for r in ranked if r.accepted]
    if not accepted_rows:
        v.reason = "no candidate lowers the held-out gap, wins on BIC and improves what the localisation flagged"
        return
    best = accepted_rows[0]
    tol = cfg.confound_tol * max(best.gap_after - floor, 0.0) + 1e-3 * max(gap_before - floor, 0.0)
    group = [r for r in accepted_rows if r.gap_after - best.gap_after <= tol]
    for r in group[1:]:
        v.confounded.append((best.effect, r.effect))
        v.separating[f"{best.effect}|{r.effect}"] = library.separating_experiment(best.effect, r.effect)
    choice = confounded_choice(group)
    smooth = bool(getattr(library, "effect_is_smooth", lambda effect: False)(choice.effect))
    closure, fit, base_te, energies, at = choice.closure, fits[choice.effect], b.base_te, b.base_energies, ""
    if not smooth and closure < cfg.min_closure and not choice.cannot_reach and cfg.horizon_halvings > 0:
        hz = _judged_at_horizon(library, cfg, b, fit, choice.effect)
        if hz is not None:
            v.horizon = hz
            closure, fit, base_te, energies = hz.closure, hz.fit, hz.base_te, hz.base_energies
            at = (f" on segments of {1e3 * hz.segment_s:.4g} ms, its predictability horizon (the fitted model is "
                  f"chaotic: a displacement of {cfg.horizon_eps:g} of its state scale reaches the noise floor within "
                  f"{hz.unpredictable} of {hz.segments} held-out segments of {cfg.segment_s:g} s, over which it closes "
                  f"{100 * choice.closure:.1f} %)")
    why = ""
    checked = not smooth and closure >= cfg.partial_closure and not choice.cannot_reach
    if checked and (closure < cfg.min_closure or v.horizon is not None):
        # a partial answer, or a verdict reached only at the horizon: the physical tests must hold too
        checked, why = form_mismatch_of(library, (choice.effect,), fit, b.loc, base_te, energies, cfg,
                                      cfg.partial_closure)
    if checked and closure < cfg.min_closure:
        v.verdict, v.form_mismatch = choice.effect, True
        v.reason = (f"{choice.effect} (a nonsmooth effect) closes {100 * closure:.1f} % of the gap down to the "
                    f"noise floor{at} (< {100 * cfg.min_closure:.0f} %, >= {100 * cfg.partial_closure:.0f} %); its "
                    "closure holds on every held-out experiment, every flagged structure closes and no physical "
                    "parameter sits at a bound: the right effect in a form the library does not have exactly "
                    "(form_mismatch)")
    elif closure < cfg.min_closure or (v.horizon is not None and not checked):
        v.partial = choice if v.horizon is None else None
        v.reason = (f"the best accepted candidate, {choice.effect}, closes {100 * closure:.1f} % of the gap "
                    f"down to the noise floor{at}" + (f" (< {100 * cfg.min_closure:.0f} %)" if closure < cfg.min_closure
                                                      else "") + (f", and {why}" if why else "")
                    + ": at most part of the cause")
    elif choice.cannot_reach:
        # several effects may be at work, but one that cannot produce a flagged channel's residual does not lead
        # them: the best accepted candidate that can is the selection's start
        v.partial = next((r for r in accepted_rows if not r.cannot_reach), None)
        v.reason = (f"the best accepted candidate, {choice.effect}, closes {100 * closure:.1f} % of the pooled "
                    f"gap but cannot act on {', '.join(choice.cannot_reach)}, where the localisation flagged "
                    "structure: it is not the cause")
    else:
        v.verdict = choice.effect
        v.reason = (f"{choice.effect} is accepted (lower held-out gap, lower BIC, improves what was flagged) and "
                    f"closes {100 * closure:.1f} % of the gap down to the noise floor{at}"
                    + ("; its closure holds on every held-out experiment and every flagged structure closes there"
                       if v.horizon is not None else ""))


def _judged_at_horizon(library: CandidateLibrary, cfg: GapConfig, b: Baseline, fit: CandidateFit,
                       eid: str) -> HorizonFit | None:
    """The fitted candidate ``eid`` and the base on the held-out logs over segments no longer than the
    candidate's predictability horizon (:mod:`smpc.gap.horizon`); ``None`` when it is not chaotic there."""
    fam = library.family((eid,))
    preds = list(fit.test_predictions)
    hs = [predictability_horizons(fam, fit.theta, p, eps=cfg.horizon_eps)[0] for p in preds]
    L = min(p.length for p in preds)
    Lh = horizon_length(np.concatenate(hs), L, max_halvings=cfg.horizon_halvings)
    if Lh is None:
        return None
    cfg_h = dataclasses.replace(cfg, segment_s=round(Lh * preds[0].data.Ts, 12))
    test = [p.data for p in preds]
    base = library.family(())
    base_te = predict_logs(base, np.asarray(base.initial, float), test, b.vs, cfg_h)
    # refitted on the training logs over the same segments, from the standard fit: over longer ones the
    # chaotic segments' residual, which no parameter can remove, dominates the cost the fit follows
    train_h = [p.data for p in b.base_tr]
    fit_h = fit_with_structures(fam, train_h, test, cfg_h, train_sigma=b.ts, test_sigma=b.vs,
                                starts=[_preferred_structure(fam, fit.theta, train_h, b, cfg_h)], effects=fit.effects,
                                smooth=False)
    gb, fl = pooled_gap(base_te), noise_floor_gap(base_te)
    unpredictable = int(sum(np.count_nonzero(h < p.length) for h, p in zip(hs, preds)))
    return HorizonFit(cfg_h.segment_s, unpredictable, sum(p.starts.size for p in preds), fit_h, base_te,
                    flagged_energies(b.loc, base_te, library.regimes), gb, fl, closure_to_floor(gb, fit_h.test_gap, fl))


def _preferred_structure(fam: ModelFamily, theta: NDArray[np.float64], train: Sequence[GapData], b: Baseline,
                         cfg: GapConfig) -> NDArray[np.float64]:
    """``theta``, or ``theta`` with one structural parameter (``fam.structural``, optional) moved to a bound of it,
    whichever has the lowest training cost over ``cfg``'s segments: the structure a refit there holds first.

    Over a chaotic fit's horizon the structure the standard segments chose need not be the better one, and
    :func:`smpc.gap.structure.fit_with_structures` refits the other structure only after fitting the held one in
    full. Measured on the speed benchmark's backlash log (``bench_gap_diagnosis``, independent backlash m0): the
    standard fit reads the play on the arm side (held-out 30.1 against 33.9 on the motor side); refitted over its 60 ms
    horizon the arm side took 25.8 s and was then replaced by the motor side (20.4 s; 1.47 against 1.77 floor
    units), whose flipped start already cost less there."""
    flips = structure_flips(fam, {j: float(theta[j]) for j in getattr(fam, "structural", ())})
    if not flips:
        return theta
    cands = [np.asarray(theta, dtype=float)]
    for j, bound in flips:
        th = cands[0].copy()
        th[j] = bound
        cands.append(th)
    costs = [float(sum(p.sse for p in predict_logs(fam, th, train, b.ts, cfg))) for th in cands]
    return cands[int(np.argmin(costs))]


def confounded_choice(group: Sequence[RankedEffect]) -> RankedEffect:
    """The verdict among candidates the held-out data cannot tell apart.

    One whose physical parameters sit inside their ranges comes before one that stretches a parameter to
    its physical limit (a wrong effect mimicking another does that: measured on the independent benchmark,
    a cable spring with its damping at the 0.05 N m s/rad bound stood in for Coulomb friction, 87.1 against
    friction's 87.9 % closure); then the fewest fitted parameters (the simplest model within the noise of
    the best), then the lowest BIC.
    """
    return min(group, key=lambda r: (bool(r.at_bound), len(r.params), r.bic))


def form_mismatch_of(library: CandidateLibrary, current: tuple[str, ...], fit: CandidateFit, loc: Localization,
                   base_te: Sequence[Prediction], base_energies: list[tuple[str, float]],
                   cfg: GapConfig, min_closure: float | None = None) -> tuple[bool, str]:
    """:func:`smpc.gap.verdict.form_mismatch_tests` on the final model ``current`` (fitted as ``fit``)."""
    is_shape = getattr(library, "param_is_shape", lambda name: False)
    per_exp = experiment_closure(base_te, fit.test_predictions)
    after = dict(flagged_energies(loc, list(fit.test_predictions), library.regimes))
    bound = parameters_at_bound(library.family(current), fit.theta, is_shape, cfg.bound_tol)
    return form_mismatch_tests(per_exp, base_energies, after, bound,
                               min_closure=cfg.min_closure if min_closure is None else min_closure,
                               item_closure=cfg.item_closure, material_excess=cfg.material_excess)
