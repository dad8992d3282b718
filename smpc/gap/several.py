"""Several effects at once: greedy forward selection from the single-effect verdict, the share of the closure
each named effect carries, and a best single effect that closes too little alone completed by others.

A rig has friction and a delay and more at the same time. One effect alone then cannot close a two-effect
gap, so the single-effect rules (``min_closure``, the channels an effect can reach) call its best candidate
``unexplained``; such a candidate is the start of forward selection all the same (:func:`complete_partial`),
and the model it leads to is the verdict when it closes ``min_closure`` of the gap and reaches every
flagged channel. Each step of the selection screens *every* remaining effect beside the current model's
fit, not the single-effect ranking: next to a large friction gap a delay alone closes little (measured on
the independent arm's friction + 8.5 ms delay log: 6 % alone, eighth of twelve, while friction alone closes
98 % and leaves 590 floor units), so a screen by the single ranking never tries it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError
from smpc.gap.baseline import Baseline, held_out_excess
from smpc.gap.config import GapConfig
from smpc.gap.data import GapData
from smpc.gap.family import BoundedFamily, CandidateLibrary, ModelFamily
from smpc.gap.fitting import predict_logs
from smpc.gap.horizon import horizon_length, predictability_horizons
from smpc.gap.localize import Localization, localize
from smpc.gap.prediction import noise_floor_gap, pooled_gap
from smpc.gap.results import CandidateFit, RankedEffect, SelectionStep
from smpc.gap.scoring import closure_to_floor, flagged_energies, improvements, material_closure
from smpc.gap.selection import VerdictState, form_mismatch_of, single_fit
from smpc.gap.structure import fit_with_structures
from smpc.gap.verdict import parameters_at_bound

__all__ = ["forward_selection", "complete_partial", "screen_additions", "closure_shares", "horizon_config"]


def _start_table(train: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig, b: Baseline,
                 current: tuple[str, ...], cur_fit: CandidateFit, remaining: Sequence[str]
                 ) -> tuple[float, dict[str, list[tuple[float, NDArray[np.float64]]]]]:
    """The current model's training cost and, per remaining effect, its starts beside the current fit (the current
    effects at their fitted values, the effect's own grid; the current model itself, the effect at its neutral
    values, left out where it has others) with their training costs, best first: two Gauss-Newton steps of the
    segment-state fit each (a ranking, not a fit)."""
    cfg2 = dataclasses.replace(cfg, nonlinear_steps=min(cfg.nonlinear_steps, 2))
    cur_cost = float(sum(p.sse for p in predict_logs(library.family(current), cur_fit.theta, train, b.ts, cfg2)))
    k = len(cur_fit.theta)
    table: dict[str, list[tuple[float, NDArray[np.float64]]]] = {}
    for eid in remaining:
        fam = library.family(current + (eid,))
        st = [np.concatenate([cur_fit.theta, s[k:]]) for s in fam.starts(b.hints)
              if np.allclose(s[:k], fam.initial[:k])]
        own = [s for s in st if not np.allclose(s[k:], fam.initial[k:])] or st
        costed = [(float(sum(p.sse for p in predict_logs(fam, s, train, b.ts, cfg2))), s) for s in own]
        table[eid] = sorted((c for c in costed if np.isfinite(c[0])), key=lambda c: c[0])
    return cur_cost, table


def screen_additions(train: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig, b: Baseline,
                     current: tuple[str, ...], cur_fit: CandidateFit,
                     remaining: Sequence[str]) -> list[tuple[float, str, NDArray[np.float64]]]:
    """Every remaining effect beside the current model's fit: its best start's training cost, best first.

    Each effect's starts (:meth:`ModelFamily.starts`) are evaluated with the current effects held at their fitted
    values, by two Gauss-Newton steps of the segment-state fit (a ranking, not a fit); only effects whose best
    start lowers the current model's training cost are returned, as ``(cost, effect, start)``.
    """
    cur_cost, table = _start_table(train, library, cfg, b, current, cur_fit, remaining)
    out = [(st[0][0], eid, st[0][1]) for eid, st in table.items() if st and st[0][0] < cur_cost]
    out.sort(key=lambda t: t[0])
    return out


def forward_selection(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                      b: Baseline, fits: dict[str, CandidateFit], ranked: list[RankedEffect], v: VerdictState) -> None:
    """Greedy forward selection from the single-effect verdict: add the screened effect (:func:`screen_additions`,
    the ``cfg.screen_top`` best) that lowers the held-out gap most while the localisation still flags structure,
    BIC falls, the flagged structure improves and it closes ``cfg.add_closure`` of the remaining gap; then the
    final model's smooth-effect check (form_mismatch or unexplained), its localisation and each effect's share of
    the closure (:func:`closure_shares`)."""
    floor, gap_before = b.floor, b.gap_before
    current: tuple[str, ...] = (v.verdict,)
    cur_fit = fits[v.verdict]
    fitted: dict[tuple[str, ...], CandidateFit] = {(e,): f for e, f in fits.items()}
    v.steps.append(SelectionStep(current, v.verdict, cur_fit.test_gap, 1 - cur_fit.test_gap / gap_before,
                                 closure_to_floor(gap_before, cur_fit.test_gap, floor), cur_fit.params))
    remaining = [e for e in library.effect_ids if e != v.verdict]
    while len(current) < cfg.max_effects and remaining:
        added = _best_addition(train, test, library, cfg, b, current, cur_fit, remaining, v, ranked, fits)
        if added is None:
            break
        fit, eid = added
        current = current + (eid,)
        cur_fit = fit
        fitted[current] = fit
        remaining.remove(eid)
        v.steps.append(SelectionStep(current, eid, fit.test_gap, 1 - fit.test_gap / gap_before,
                                     closure_to_floor(gap_before, fit.test_gap, floor), fit.params))
    if len(current) > 1 and v.steps[-1].closure >= cfg.min_closure:
        # the single effect's shortfall (a partial answer) is the other effects' share
        v.form_mismatch = False
    smooth_of = getattr(library, "effect_is_smooth", lambda effect: False)
    if all(smooth_of(e) for e in current) and cur_fit.test_gap > cfg.margin * floor:
        ok, why = form_mismatch_of(library, current, cur_fit, b.loc, b.base_te, b.base_energies, cfg)
        lead = (f"the best model the library offers, base + {' + '.join(current)} (smooth effects), closes "
                f"{100 * v.steps[-1].closure:.1f} % of the gap but leaves a held-out gap of {cur_fit.test_gap:.4g}, "
                f"above {cfg.margin:g} x the noise floor ({floor:.3g})")
        if ok:
            v.form_mismatch = True
            v.reason = (f"{lead}; its closure holds on every held-out experiment, every flagged structure "
                        "closes and no physical parameter sits at a bound: the right effect in a form the "
                        "library does not have exactly (form_mismatch)")
        else:
            v.reason = f"{lead}, and {why}: the rest is an effect the library lacks"
            v.verdict = "unexplained"
            v.steps = []
    if v.verdict != "unexplained":
        v.final_preds = list(cur_fit.test_predictions)
        fam = library.family(current)
        v.loc_after = localize(predict_logs(fam, cur_fit.theta, train, b.ts, cfg) + v.final_preds, library.regimes,
                               **b.loc_kw)
        v.steps = closure_shares(train, test, library, cfg, b, v.steps, fitted)
        if len(current) > 1 and " + ".join(current) not in v.reason:  # the single verdict's reason names one effect
            shares = ", ".join(f"{s.effect} {100 * (s.given_others or 0.0):.1f} %" for s in v.steps)
            v.reason += (f"; forward selection adds {', '.join(current[1:])}: base + {' + '.join(current)} closes "
                         f"{100 * v.steps[-1].closure:.1f} % (each effect's share given the others: {shares})")


def _screened(train: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig, b: Baseline,
              current: tuple[str, ...], cur_fit: CandidateFit, remaining: list[str],
              ranked: Sequence[RankedEffect], fittable: Callable[[str], bool] = lambda effect: True
              ) -> tuple[list[tuple[str, list[NDArray[np.float64]]]], list[tuple[str, list[NDArray[np.float64]]]]]:
    """The additions tried at a step, each with its ``cfg.addition_starts`` best starts (:func:`_start_table`'s
    order), in two rounds: first the ``cfg.screen_top`` best of :func:`screen_additions` (the effects whose best
    start beside the held current fit lowers its cost) and, where those are fewer, the best single effects that win
    on BIC and shrink the gap by 5 % alone; then, tried where none of the first round passes, the next
    ``cfg.screen_singles`` such single effects not among them. A single effect takes a slot only where
    ``fittable`` (the complement share's cap, :func:`_share_caps`, can reach ``cfg.complement_share``): one that no
    fit could pass would be skipped unfitted and leave its slot unused (the cable spring, second by single gap
    beside friction on the torque_gain + friction log, cap 0.056, took the slot of the torque gain).

    Either screen alone misses some: a delay beside a large friction gap closes 6 % alone (the single ranking's
    eighth), and a gain beside a fitted drag that compensated it loses at each of its grid starts (the toy of
    ``tests/smpc/gap/test_several.py``), as does a torque gain of 1.12 beside the friction fitted without it (the
    extended set's torque_gain + friction log: every start raises the held screen's cost, 6.5-fold at 1.25, and the
    cable spring, second by single gap, takes one slot of the second round; the joint fit from 1.25 closes 98.6 % of
    the 975 floor units friction leaves, from the current model itself, gain 1, 5-9 %; the gain alone, fitted to
    0.42, closes 16 times what it adds beside friction, so the complement share calls it a substitute). (Measured on
    the friction + delay log: the screen's 76 start evaluations beside the fitted friction take 5-9 s, a fit of
    friction + one more effect 30-60 s.)"""
    cur_cost, table = _start_table(train, library, cfg, b, current, cur_fit, remaining)
    held = sorted((st[0][0], eid) for eid, st in table.items() if st and st[0][0] < cur_cost)
    chosen = [eid for _, eid in held[: cfg.screen_top]]
    first = max(len(chosen), cfg.screen_top)
    for r in ranked:
        if len(chosen) >= first + cfg.screen_singles:
            break
        if (r.effect in table and table[r.effect] and r.wins_ic and r.shrink > 0.05 and r.effect not in chosen
                and fittable(r.effect)):
            chosen.append(r.effect)
    tried = [(eid, [s for _, s in table[eid][: cfg.addition_starts]]) for eid in chosen]
    return tried[:first], tried[first:]


def _best_addition(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                   b: Baseline, current: tuple[str, ...], cur_fit: CandidateFit, remaining: list[str],
                   v: VerdictState, ranked: Sequence[RankedEffect] = (),
                   alone: dict[str, CandidateFit] | None = None) -> tuple[CandidateFit, str] | None:
    """The screened effect (:func:`_screened`) whose addition to ``current`` lowers the held-out gap most, if it passes the tests
    (still flagged structure, lower gap and BIC, improves what is flagged, closes ``cfg.add_closure`` of the
    remaining gap: at the current model's predictability horizon where it is chaotic, :func:`_addition_closure`),
    against the current fit and against the current model refitted from the addition's values
    (:func:`_nested_reference`), and complements the current model rather than substituting for it
    (:func:`_complement_share` at least ``cfg.complement_share``; ``alone``: the single-effect fits). Additions
    that pass them too with a held-out gap within ``cfg.confound_tol`` of the best's remaining excess are
    confounded with it: the choice among them is that of :func:`smpc.gap.selection.confounded_choice`, and the
    pair with its separating experiment goes into ``v.confounded`` / ``v.separating``. Each addition is fitted
    from its starts in turn until a fit passes (:func:`_passes`), with the simplex polish where the model has a
    nonsmooth effect (as a single nonsmooth effect is fitted: with the scalar searches, the torque gain beside
    friction stopped at its start of 1.25, held-out gap 1544; with the simplex it reached 1.146, 14.9). Nothing is
    fitted where the current model leaves no material held-out excess on any channel (``cfg.material_excess``, as
    the base model's gap is judged), and an addition whose complement share cannot reach ``cfg.complement_share``
    whatever its fit (:func:`_share_caps`) is not fitted."""
    if cfg.add_closure > 0 and cur_fit.test_gap <= b.floor:
        # at or below the noise floor nothing is left to close: every addition's closure of the remaining gap is 0
        # (:func:`smpc.gap.scoring.closure_to_floor`), short of add_closure, so none is fitted
        return None
    if max(held_out_excess(list(cur_fit.test_predictions), b.floor).values()) < cfg.material_excess:
        # what the current model leaves is not material on any channel: the base model's gap would be ``none``
        # there, and an effect added to close it would be named for what the logs do not show
        return None
    cur_tr = predict_logs(library.family(current), cur_fit.theta, train, b.ts, cfg)
    loc_cur = localize(cur_tr + list(cur_fit.test_predictions), library.regimes, **b.loc_kw)
    if not loc_cur.significant:
        return None
    cur_energies = flagged_energies(loc_cur, list(cur_fit.test_predictions), library.regimes)
    is_shape = getattr(library, "param_is_shape", lambda name: False)
    cfg_h = horizon_config(library, cfg, current, cur_fit)
    smooth_of = getattr(library, "effect_is_smooth", lambda effect: False)
    passed: list[tuple[tuple[bool, int, float], CandidateFit, str]] = []
    caps: dict[str, float] = {}
    gaps: dict[str, float] = {}

    def fittable(eid: str) -> bool:
        """Whether some fit of ``eid`` beside the current model could pass the complement share (:func:`_share_caps`)."""
        if cfg.complement_share <= 0:
            return True
        if eid not in caps:
            caps.update(_share_caps(cfg_h, b, library, current, cur_fit, alone, [eid], test,
                                    lambda e, above: _side_fit(train, test, library, cfg, b, e, above, v.own_side),
                                    gaps))
        return caps.get(eid, math.inf) >= cfg.complement_share

    first, then = _screened(train, library, cfg_h or cfg, b, current, cur_fit, remaining, ranked, fittable)
    for eid, starts in first + then:
        if passed and all(eid != e for e, _ in first):
            break  # the second round only where none of the first passes
        if not fittable(eid):
            continue  # no fit of it could pass the complement share (:func:`_share_caps`): not fitted
        fam = library.family(current + (eid,))
        for start in starts:
            # one fit from each start in turn, until one passes: on a nonsmooth joint cost each start has its basin
            # (and the fit of a model with a nonsmooth effect ends with the simplex, as a single one's does)
            fit = fit_with_structures(fam, train, test, cfg, train_sigma=b.ts, test_sigma=b.vs, starts=[start],
                                      effects=current + (eid,), smooth=all(smooth_of(e) for e in current + (eid,)))
            if _passes(train, test, library, cfg, b, current, cur_fit, eid, fit, cfg_h, loc_cur, cur_energies, v,
                       alone):
                new = [n for n in fam.param_names if n.split(".", 1)[0] == eid]
                bound = [n for n in parameters_at_bound(fam, fit.theta, is_shape, cfg.bound_tol) if n in new]
                passed.append(((bool(bound), len(new), fit.bic), fit, eid))
                break
    if not passed:
        return None
    best_gap = min(f.test_gap for _, f, _ in passed)
    tol = cfg.confound_tol * max(best_gap - b.floor, 0.0) + 1e-3 * max(cur_fit.test_gap - b.floor, 0.0)
    group = sorted((p for p in passed if p[1].test_gap - best_gap <= tol), key=lambda p: p[0])
    _, fit, eid = group[0]
    for _, _, other in group[1:]:
        v.confounded.append((eid, other))
        v.separating[f"{eid}|{other}"] = library.separating_experiment(eid, other)
    return fit, eid


def _passes(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
            b: Baseline, current: tuple[str, ...], cur_fit: CandidateFit, eid: str, fit: CandidateFit,
            cfg_h: GapConfig | None, loc_cur: Localization, cur_energies: list[tuple[str, float]], v: VerdictState,
            alone: dict[str, CandidateFit] | None) -> bool:
    """Whether the model with ``eid`` added (fitted as ``fit``) passes :func:`_best_addition`'s tests: it improves
    what the localisation flagged; against the current fit, then against the current model refitted from the
    addition's values (:func:`_nested_reference`), it lowers the held-out gap and BIC and closes
    ``cfg.add_closure`` of the remaining gap (:func:`_addition_closure`); and it complements the current model
    (:func:`_complement_share`; a substitute is noted in ``v.substitutes``)."""
    fam = library.family(current + (eid,))
    if not improvements(loc_cur, cur_energies, fit.test_predictions, library.regimes, cfg):
        return False
    for nested in (False, True):
        # judged against the current fit, then against the current model refitted from the addition's values
        ref = _nested_reference(train, test, library, cfg, b, current, cur_fit, fit) if nested else cur_fit
        if not (fit.test_gap < ref.test_gap and fit.bic < ref.bic
                and _addition_closure(cfg_h, b, library.family(current), ref, fam, fit, test) >= cfg.add_closure):
            return False
    if cfg.complement_share > 0 and alone is not None and eid in alone:
        share = _complement_share(cfg_h, b, library, current, cur_fit, fam, fit, alone[eid], eid, test)
        if share >= cfg.complement_share and not alone[eid].polished:
            # a least-squares single fit closes less alone than its full fit, so its share is the larger: the
            # share of the full fit decides (a share below the threshold is below it with the full fit too)
            share = _complement_share(cfg_h, b, library, current, cur_fit, fam, fit,
                                      single_fit(train, test, library, cfg, b, eid), eid, test)
        own = (_own_side_single(train, test, library, cfg, b, eid, fit, alone[eid], v.own_side)
               if share < cfg.complement_share else None)
        if own is not None:
            # fitted beside the current model on the other side of its neutral value from its single fit: what it
            # closes alone there is its own part (the single fit mimicked the current effect)
            share = _complement_share(cfg_h, b, library, current, cur_fit, fam, fit, own, eid, test)
        if share < cfg.complement_share:
            if all(e != eid for e, _ in v.substitutes):  # once per effect, whichever of its starts
                v.substitutes.append((eid, float(share)))
            return False
    return True


def horizon_config(library: CandidateLibrary, cfg: GapConfig, current: tuple[str, ...],
                   cur_fit: CandidateFit) -> GapConfig | None:
    """``cfg`` with segments no longer than the current model's predictability horizon on the held-out logs
    (:func:`smpc.gap.horizon.horizon_length`, as a chaotic single effect is judged) where it has a nonsmooth effect
    (the library's ``effect_is_smooth``) and is chaotic there
    (:func:`smpc.gap.horizon.predictability_horizons`: a displacement of ``cfg.horizon_eps`` of its state scale
    reaches the noise floor within a segment); ``None`` where it is not (or ``cfg.horizon_halvings`` is 0).

    Beside a chaotic model an addition is screened (:func:`screen_additions`) and its closure judged
    (:func:`_addition_closure`) over these segments: beyond the horizon the residual is the chaos's, which no
    added effect removes, and it hides what an addition does. Measured on the extended set's friction + 8.5 ms
    delay log at 500 Hz: the friction fit is chaotic on the held-out logs (horizon 62 ms). Over 0.5 s segments
    every delay start beside it raises the screen's training cost (12.5e6 -> 19.4e6 at 8 ms), so the delay is
    never tried, and the fitted pair closes 4-13 % of the 360 floor units friction leaves; over 62 ms the 8 ms
    start lowers the screen's cost 5.5-fold and the pair closes 98 % of the 115 floor units left there.
    """
    smooth_of = getattr(library, "effect_is_smooth", lambda effect: False)
    if cfg.horizon_halvings <= 0 or all(smooth_of(e) for e in current):
        # as for a single effect, only a model with a nonsmooth effect is judged at its horizon: a smooth one's
        # sensitivity to its initial state is its slow or marginally stable modes', not chaos
        return None
    fam = library.family(current)
    preds = list(cur_fit.test_predictions)
    hs = [predictability_horizons(fam, cur_fit.theta, p, eps=cfg.horizon_eps)[0] for p in preds]
    Lh = horizon_length(np.concatenate(hs), min(p.length for p in preds), max_halvings=cfg.horizon_halvings)
    return None if Lh is None else dataclasses.replace(cfg, segment_s=round(Lh * preds[0].data.Ts, 12))


def _addition_closure(cfg_h: GapConfig | None, b: Baseline, fam_cur: ModelFamily, ref: CandidateFit,
                      fam: ModelFamily, fit: CandidateFit, test: Sequence[GapData]) -> float:
    """How much of the current model's (``ref``'s) remaining held-out gap, down to the noise floor, the model with
    an addition (``fam`` fitted as ``fit``) closes: over the standard segments, or, where the current model is
    chaotic, over ``cfg_h``'s segments of its predictability horizon (:func:`horizon_config`; both models at
    their standard fits)."""
    if cfg_h is None:
        return closure_to_floor(ref.test_gap, fit.test_gap, b.floor)
    cur = predict_logs(fam_cur, ref.theta, test, b.vs, cfg_h)
    return closure_to_floor(pooled_gap(cur), pooled_gap(predict_logs(fam, fit.theta, test, b.vs, cfg_h)),
                            noise_floor_gap(cur))


def _complement_share(cfg_h: GapConfig | None, b: Baseline, library: CandidateLibrary, current: tuple[str, ...],
                      ref: CandidateFit, fam: ModelFamily, fit: CandidateFit, single: CandidateFit, eid: str,
                      test: Sequence[GapData]) -> float:
    """What an addition lowers the held-out gap by beside the current model (``ref`` -> ``fit``), as a share of
    what it lowers the base model's gap by alone (``single``, its single-effect fit); ``inf`` where alone it lowers
    nothing. Over the standard segments, or over ``cfg_h``'s (the current model's predictability horizon,
    :func:`horizon_config`) where the current model is chaotic.

    Two causes of one gap each close their own part of it: an addition beside the right first effect adds about
    what it closes alone. An effect that alone closes much of the gap but adds little beside the current model
    explains what the current model already explains, in its own way: a substitute for it (the two are collinear),
    not a second cause, and its small gain is the first effect's form mismatch taken up. Measured: on the blind
    finite-element arm's friction log (Stribeck law with an exponential decay) a cable spring alone closes 84 % of
    the gap and beside friction adds 0.058 % (share 0.0007); on its motor-side backlash a torsional mode alone 87 %,
    beside the backlash 5.9 % (0.068); beside the second mode of its all-modes arm a torsional mode alone 99.8 %,
    added 0.097 % (0.001); on the extended set's AR(0.9) friction and 500 Hz motor-side backlash logs 0.004 and
    0.003. The named pairs of the extended set add 0.5-1.5 of what they close alone (friction + delay 0.51, gauge
    offset + backlash 0.8, second mode + delay 1.5, delay + gauge nonlinearity 0.49).
    """
    if cfg_h is None:
        add, by_itself = ref.test_gap - fit.test_gap, b.gap_before - single.test_gap
    else:
        base = library.family(())

        def gap(f: ModelFamily, th: NDArray[np.float64]) -> float:
            return pooled_gap(predict_logs(f, th, test, b.vs, cfg_h))

        add = gap(library.family(current), ref.theta) - gap(fam, fit.theta)
        by_itself = gap(base, np.asarray(base.initial, float)) - gap(library.family((eid,)), single.theta)
    return float(add / by_itself) if by_itself > 0 else math.inf


def _side_of(library: CandidateLibrary, eid: str, params: dict[str, float]) -> bool | None:
    """Which side of its neutral value (the library's ``neutral_value``) a one-parameter effect's value in a fit's
    ``params`` lies on (True: above); ``None`` where it has no neutral value inside its bounds or sits on it."""
    neutral = getattr(library, "neutral_value", lambda effect: None)(eid)
    own = [v for k, v in params.items() if k.split(".", 1)[0] == eid]
    if neutral is None or len(own) != 1 or own[0] == neutral:
        return None
    return bool(own[0] > neutral)


def _side_fit(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
              b: Baseline, eid: str, above: bool, memo: dict[tuple[str, bool], CandidateFit]) -> CandidateFit:
    """The single one-parameter effect ``eid`` fitted on one side of its neutral value (``above``), memoised."""
    if (eid, above) not in memo:
        fam = library.family((eid,))
        neutral = getattr(library, "neutral_value", lambda effect: None)(eid)
        if neutral is None:
            raise ValidationError("eid", f"expected an effect with a neutral value inside its bounds (the library's "
                                         f"neutral_value), got {eid!r}")
        lo, hi = np.array(fam.lower, dtype=float), np.array(fam.upper, dtype=float)
        if above:
            lo[-1] = neutral
        else:
            hi[-1] = neutral
        side = BoundedFamily(fam, lo, hi)
        smooth = bool(getattr(library, "effect_is_smooth", lambda effect: False)(eid))
        memo[(eid, above)] = fit_with_structures(side, train, test, cfg, train_sigma=b.ts, test_sigma=b.vs,
                                                 starts=side.starts(b.hints), effects=(eid,), smooth=smooth,
                                                 base_cost=b.bic_base)
    return memo[(eid, above)]


def _own_side_single(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                     b: Baseline, eid: str, fit: CandidateFit, single: CandidateFit,
                     memo: dict[tuple[str, bool], CandidateFit]) -> CandidateFit | None:
    """The single fit of a one-parameter addition (the library's ``neutral_value``) on the side of its neutral value
    where the joint fit ``fit`` put it, where its single fit ``single`` lies on the other side; else ``None``.

    A substitute alone mimics the current effect and, beside it, takes up a little of that effect's form mismatch
    in the same direction. An addition fitted beside the current model on the other side of neutral from its single
    fit is not that: its single fit measures the mimicry, not its own part, and the complement share is judged
    against what it closes alone on its own side. Measured on the extended set's torque_gain + friction log (gain
    1.12): beside friction the gain fits to 1.146 and closes 98.6 % of the 975 floor units friction leaves; alone
    it fits to 0.42 (it mimics friction) and closes 69 % of the base gap, share 0.063; alone on its own side it stays
    at 1 and closes nothing (share ``inf``). The wrong torque gains beside friction of that set's single-friction logs
    stay on the single fit's side (0.97 under AR(0.9) noise, 0.93-0.96 elsewhere) or close nothing of what friction
    leaves (1.07 at 100 Hz, closure -1.19; 1.30 at 500 Hz, -1.0)."""
    joint_side = _side_of(library, eid, fit.params)
    single_side = _side_of(library, eid, single.params)
    if joint_side is None or single_side is None or joint_side == single_side:
        return None
    return _side_fit(train, test, library, cfg, b, eid, joint_side, memo)


def _share_caps(cfg_h: GapConfig | None, b: Baseline, library: CandidateLibrary, current: tuple[str, ...],
                cur_fit: CandidateFit, alone: dict[str, CandidateFit] | None, eids: Sequence[str],
                test: Sequence[GapData], side_fit: Callable[[str, bool], CandidateFit] | None = None,
                memo: dict[str, float] | None = None) -> dict[str, float]:
    """``{effect: the largest complement share any fit of the current model with it added can have}``: the current
    model's whole held-out gap (``cur_fit``'s; at ``cfg_h``'s segments where it is chaotic) as what the addition
    lowers it by (a held-out gap is not negative), over what the effect's single fit in ``alone`` lowers the base
    model's gap by (:func:`_complement_share`'s terms; ``inf`` where alone it lowers nothing). The least-squares
    single fit of a far nonsmooth effect closes no more than its full fit, so the cap bounds the share judged with
    either, and an addition whose cap is below ``cfg.complement_share`` cannot pass :func:`_passes` whatever its
    fit: it is not fitted. Measured on the speed benchmark's friction log (``bench_gap_diagnosis``, friction m1, where
    friction is chaotic and judged at its horizon): the caps of the torsional mode, torque gain and delay screened
    beside friction are 0.0031, 0.0034 and 0.148; their pair fits and the nested refits they led to took 47 s of the
    53 s of forward selection there, for shares of 0.0025 and 0.0032 (the delay failed an earlier test). A
    one-parameter effect with a neutral value (:func:`_own_side_single`) may be judged against its single fit on the
    other side of it (``side_fit(effect, above)``): its cap is the larger of the two sides'. ``memo``: the current and
    the base model's gaps at the horizon, kept between calls of one selection step. Where ``alone`` lacks an effect:
    no cap."""
    if alone is None:
        return {}
    eids = [e for e in eids if e in alone]
    singles: dict[str, list[CandidateFit]] = {}
    for e in eids:
        side = _side_of(library, e, alone[e].params)
        singles[e] = [alone[e]] + ([] if side is None or side_fit is None else [side_fit(e, not side)])
    if cfg_h is None:
        cur, base = cur_fit.test_gap, b.gap_before
        single = {e: [f.test_gap for f in fs] for e, fs in singles.items()}
    else:
        def gap(f: ModelFamily, th: NDArray[np.float64]) -> float:
            return pooled_gap(predict_logs(f, th, test, b.vs, cfg_h))

        memo = {} if memo is None else memo
        if "current" not in memo:
            fam0 = library.family(())
            memo["current"] = gap(library.family(current), cur_fit.theta)
            memo["base"] = gap(fam0, np.asarray(fam0.initial, float))
        cur, base = memo["current"], memo["base"]
        single = {e: [gap(library.family((e,)), f.theta) for f in fs] for e, fs in singles.items()}
    return {e: max((cur / (base - g) if base - g > 0 else math.inf) for g in gs) for e, gs in single.items()}


def _nested_reference(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                      b: Baseline, current: tuple[str, ...], cur_fit: CandidateFit, fit: CandidateFit) -> CandidateFit:
    """The current model refitted from ``fit``'s values of its parameters (``fit``: the model with an addition),
    where that lowers its BIC below ``cur_fit``'s; else ``cur_fit``.

    An addition is credited with what the larger model gains over the nested one, both at their optima (the
    likelihood-ratio comparison). The joint fit refits the current effects too, and on a nonsmooth cost (stick-slip
    friction) with several local optima it may move them into a better one, which the current model alone reaches
    from there as well: that gain is not the addition's. Measured on the extended set's single friction log at
    500 Hz (m1): judged at the horizon, a backlash beside friction passed every other test (held-out 427 -> 266
    floor units, BIC 1.63e6 -> 3.0e5) because the joint fit moved the Stribeck velocity off its bound 0 to 0.027;
    friction alone refitted from there reaches 31 floor units, BIC 1.5e5.
    """
    fam = library.family(current)
    k = len(cur_fit.theta)
    th = np.asarray(fit.theta[:k], dtype=float)
    smooth_of = getattr(library, "effect_is_smooth", lambda effect: False)
    refit = fit_with_structures(fam, train, test, cfg, train_sigma=b.ts, test_sigma=b.vs, starts=[th], effects=current,
                                smooth=all(smooth_of(e) for e in current))
    return refit if refit.bic < cur_fit.bic else cur_fit


def closure_shares(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                   b: Baseline, steps: Sequence[SelectionStep],
                   fitted: dict[tuple[str, ...], CandidateFit]) -> list[SelectionStep]:
    """Each selected effect's share of the closure of the gap down to the noise floor, two ways.

    ``increment``: what its step added (the step's closure minus the previous step's; the increments sum to the
    final model's closure, and depend on the order). ``given_others``: leave-one-out from the final model, the
    closure the final model has beyond the model of the other selected effects (refitted, from the final fit's
    values, where the selection did not fit it already: never for two effects, whose models without one effect
    are the single fit of the other and the first step). One effect: both are its closure.
    """
    floor, gap_before = b.floor, b.gap_before
    final = steps[-1]
    out = []
    prev = 0.0
    for s in steps:
        others = tuple(e for e in final.effects if e != s.effect)
        if not others:
            given = final.closure
        else:
            fit = next((f for k, f in fitted.items() if sorted(k) == sorted(others)), None)
            if fit is None:
                fam = library.family(others)
                th = np.array([final.params[n] for n in fam.param_names], dtype=float)
                fit = fit_with_structures(fam, train, test, cfg, train_sigma=b.ts, test_sigma=b.vs, starts=[th],
                                          effects=others)
            given = final.closure - closure_to_floor(gap_before, fit.test_gap, floor)
        out.append(dataclasses.replace(s, increment=s.closure - prev, given_others=float(given)))
        prev = s.closure
    return out


def complete_partial(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                     b: Baseline, fits: dict[str, CandidateFit], ranked: list[RankedEffect], v: VerdictState) -> None:
    """The best accepted single effect closes less than ``min_closure`` alone or cannot act on a flagged channel
    (``v.partial``; the verdict is ``unexplained``): forward selection from it. The selected model is the verdict
    (its first effect, with every effect in ``v.steps``) when it has several effects, closes ``min_closure`` of
    the gap down to the floor, passes the final model's smooth-effect check and reaches every material channel
    (an effect of the model can act on it, or the model closes ``min_closure`` of its excess); otherwise the
    single-effect ``unexplained`` stands, its reason saying what the selection reached."""
    first = v.partial
    if first is None or cfg.max_effects < 2:
        return
    trial = VerdictState(verdict=first.effect, reason=v.reason, confounded=list(v.confounded),
                         separating=dict(v.separating), final_preds=list(v.final_preds))
    forward_selection(train, test, library, cfg, b, fits, ranked, trial)
    channels_of = getattr(library, "effect_channels", lambda effect: None)
    effects = tuple(s.effect for s in trial.steps)
    reach: set[str] | None = set()
    for e in effects:
        ch = channels_of(e)
        reach = None if ch is None or reach is None else reach | set(ch)
    closed = material_closure(b.material, trial.final_preds) if trial.steps else {}
    unreached = [ch for ch, c in closed.items() if reach is not None and ch not in reach and c < cfg.min_closure]
    # the channels that the candidates closing more than ``first`` cannot act on: the model must close their excess
    # (by add_closure), not only be able to act on them (measured on the rig benchmark's withheld second mode: a
    # gauge-only torsional mode closes 100.0 % of the pooled gap but not the hub angle's excess, and a torque gain
    # beside it, which can act on the hub angle, left that excess as it was: closure -0.05 on theta)
    needed = sorted({ch for r in ranked if r.accepted and r.gap_after < first.gap_after for ch in r.cannot_reach})
    unclosed = [ch for ch in needed if closed.get(ch, 0.0) < cfg.add_closure]
    if (trial.verdict == "unexplained" or len(trial.steps) < 2 or trial.steps[-1].closure < cfg.min_closure or unreached
            or unclosed):
        got = (f"base + {' + '.join(effects)} closes {100 * trial.steps[-1].closure:.1f} %"
               + (f" and cannot act on {', '.join(unreached)}" if unreached else "")
               + (f" but leaves the excess on {', '.join(unclosed)}, where the candidates that close more cannot "
                  "act" if unclosed else "")) if trial.steps else trial.reason
        v.reason += f"; forward selection from it does not complete it ({got})"
        return
    v.verdict, v.steps, v.final_preds, v.loc_after = trial.verdict, trial.steps, trial.final_preds, trial.loc_after
    v.confounded, v.separating, v.form_mismatch = trial.confounded, trial.separating, trial.form_mismatch
    alone = "; ".join(f"{r.effect} alone {100 * r.closure:.1f} %" for r in ranked if r.effect in effects)
    v.reason = (f"several effects: base + {' + '.join(effects)} (forward selection) closes "
                f"{100 * trial.steps[-1].closure:.1f} % of the gap down to the noise floor ({alone}), each addition "
                "lowering the held-out gap and BIC and improving what the localisation flagged"
                + ("" if not trial.form_mismatch else f"; {trial.reason}"))
    v.partial = None
