"""What a diagnosis tells its user beyond the verdict: the answer for a named effect (parameters with
intervals, closure per channel and per experiment, what is left) and the power of a ``none``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.gap.baseline import Baseline
from smpc.gap.config import GapConfig
from smpc.gap.data import GapData
from smpc.gap.family import CandidateLibrary
from smpc.gap.fitting import predict_logs
from smpc.gap.noise import NoiseModel
from smpc.gap.power import detectable_excess, effect_excess
from smpc.gap.prediction import Prediction, pooled_gap
from smpc.gap.selection import VerdictState
from smpc.gap.verdict import Answer, channel_gaps, experiment_closure, parameter_intervals, parameters_at_bound

__all__ = ['library_power', 'power_verdict', 'final_answer']


def library_power(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
           b: Baseline, detectable: dict[str, float]) -> dict[str, Any]:
    """The power of a ``none`` (:mod:`smpc.gap.power`): the training logs' detectable excess and, for each effect
    the library gives a smallest physical size (optional ``smallest_effect(effect) -> theta | None``), the
    excess it would leave on each log set and whether that reaches the detectable excess on some channel of both.
    The training logs count too: an effect they cannot show could not be fitted had the held-out gap been there."""
    det_tr = detectable_excess(b.base_tr, cfg.alpha, cfg.material_excess)
    out: dict[str, Any] = {"train_detectable": det_tr, "effects": {}}
    smallest = getattr(library, "smallest_effect", None)
    if smallest is None:
        return out
    cfg1 = dataclasses.replace(cfg, nonlinear_steps=1)  # an estimate of a size: one Gauss-Newton step is enough
    for eid in library.effect_ids:
        theta = smallest(eid)
        if theta is None:
            continue
        fam = library.family((eid,))
        ex_tr = effect_excess(b.base_tr, predict_logs(fam, np.asarray(theta, float), train, b.ts, cfg1))
        ex_te = effect_excess(b.base_te, predict_logs(fam, np.asarray(theta, float), test, b.vs, cfg1))
        seen = (any(ex_tr[c] >= det_tr[c] for c in det_tr) and any(ex_te[c] >= detectable[c] for c in detectable))
        out["effects"][eid] = {"train": ex_tr, "held_out": ex_te, "visible": bool(seen),
                               "params": dict(zip(fam.param_names, map(float, theta)))}
    return out


def power_verdict(power: dict[str, Any], detectable: dict[str, float], v: VerdictState, share: float) -> None:
    """Judge a ``none`` by its power (:mod:`smpc.gap.power`), in place on ``v`` and ``power``.

    ``none`` stays ``none`` (with what the logs could have shown) where the training and the held-out logs could
    each show at least the share ``share`` of the library's effects at their smallest physical size
    (``GapConfig.power_share``); the effects they could not show are named in the reason and listed in
    ``power["not_ruled_out"]``. Below that share the logs are too short or too weakly excited and the verdict is
    ``inconclusive``, naming those effects (the held-out logs cannot rule them out, or the training logs could
    not fit them)."""
    eff = power["effects"]
    det = ", ".join(f"{ch} {x:.3g}" for ch, x in detectable.items())
    hidden = sorted(e for e, r in eff.items() if not r["visible"])
    power["not_ruled_out"] = hidden
    if not eff:
        v.reason += f"; the held-out logs detect an excess of {det} floor units (detectable)"
        return
    worst = min(hidden, key=lambda e: min(max(eff[e]["train"].values()), max(eff[e]["held_out"].values())),
                default=None)
    size = "" if worst is None else (
        f"{worst} would leave {max(eff[worst]['train'].values()):.3g} floor units on the training logs against a "
        f"detectable {max(power['train_detectable'].values()):.3g} and {max(eff[worst]['held_out'].values()):.3g} "
        f"on the held-out logs against {max(detectable.values()):.3g}")
    if len(eff) - len(hidden) < share * len(eff):
        v.verdict = "inconclusive"
        v.reason = (f"no material gap, but these logs could not have shown {len(hidden)} of the library's {len(eff)} "
                    f"effects at their smallest physical size ({', '.join(hidden)}; {size}): log longer or more "
                    "strongly excited experiments")
        return
    v.reason += f"; the held-out logs detect an excess of {det} floor units (detectable), and the logs would have "
    if not hidden:
        v.reason += f"shown each of the library's {len(eff)} effects at its smallest physical size"
        return
    v.reason += (f"shown {len(eff) - len(hidden)} of the library's {len(eff)} effects at their smallest physical "
                 f"size; not ruled out: {', '.join(hidden)} ({size})")


def final_answer(library: CandidateLibrary, current: tuple[str, ...], train: Sequence[GapData],
            ts: Sequence[NoiseModel | NDArray[np.float64]], base_te: Sequence[Prediction], final: Sequence[Prediction],
            floor: float, form_mismatch: bool, params: dict[str, float], cfg: GapConfig, v: VerdictState | None = None
            ) -> Answer:
    """The user's answer for the final model ``current`` (see :class:`smpc.gap.verdict.Answer`); ``v``: the
    verdict's selection steps (each effect's share of the closure) and confounded candidates."""
    fam = library.family(current)
    theta = np.array([params[n] for n in fam.param_names], dtype=float)

    def resid(th: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([p.residual.ravel() for p in predict_logs(fam, th, train, ts, cfg)])

    iv = parameter_intervals(fam, theta, resid)
    is_shape = getattr(library, "param_is_shape", lambda name: False)
    bound = tuple(parameters_at_bound(fam, theta, is_shape, cfg.bound_tol))
    names = base_te[0].data.output_names
    gb, ga = channel_gaps(base_te), channel_gaps(final)
    per_ch = {ch: float((gb[c] - ga[c]) / (gb[c] - floor)) for c, ch in enumerate(names) if gb[c] - floor > 0}
    after = pooled_gap(final)
    left_ex = after - floor
    left = (f"held-out gap {after:.4g} against a noise floor of {floor:.3g}: {left_ex:.3g} floor units above it"
            + ("; the library's form of the effect cannot reach the floor (another law of the same physics, or a "
               "second, smaller effect)" if form_mismatch else ""))
    confirm_of = getattr(library, "confirming_experiment", lambda effect: "")
    shares = {s.effect: {"increment": float(s.increment), "given_others": float(s.given_others)}
              for s in (v.steps if v is not None else ()) if s.increment is not None and s.given_others is not None}
    sep = v.separating if v is not None else {}
    conf = tuple({"effects": [a, b], "separating_experiment": sep.get(f"{a}|{b}", "")}
                 for a, b in (v.confounded if v is not None else ()))
    if conf:
        left += "; confounded: " + "; ".join(f"{c['effects'][0]} or {c['effects'][1]} (to separate them: "
                                             f"{c['separating_experiment']})" for c in conf)
    structure_of = getattr(library, "structure", None)
    parameters = {k: {"value": float(params[k]), "interval95": [iv[k][0], iv[k][1]]} for k in fam.param_names}
    return Answer(current[0], form_mismatch, float(left_ex), parameters,
                  per_ch, experiment_closure(base_te, final), left, "; ".join(confirm_of(e) for e in current), bound,
                  tuple(current), shares, conf, structure_of(parameters) if structure_of is not None else {})
