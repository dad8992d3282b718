"""Several effects at once on a toy family (generic: no plant): a log with two effects names both, each with its
share of the closure; a log with one effect names one; two additions the data cannot tell apart are confounded,
and the answer says which experiment separates them."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import pytest
import scipy.linalg

from smpc.gap import GapConfig, diagnose
from smpc.gap.data import GapData
from smpc.gap.family import RegimeSpec

TS = 0.01
#: per effect: (lower, upper, neutral start, grid)
_SPECS = {"gain": (0.1, 5.0, 1.0, (0.7, 1.5)), "drag": (0.0, 10.0, 0.0, (1.0, 4.0)),
          "bias": (-1.0, 1.0, 0.0, (-0.1, -0.03, 0.03, 0.1)), "push": (-1.0, 1.0, 0.0, (-0.1, -0.03, 0.03, 0.1))}


class EffectsFamily:
    """A mass on a line, ``x = [position, velocity]``, ``v' = g u + b - c v``, ``y = position``: effects ``gain``
    (``g``, base 1), ``drag`` (``c``, base 0) and ``bias`` (a constant force ``b``, base 0); ``push`` is the bias
    again under another name (the held-out data cannot tell the two apart)."""

    def __init__(self, effects: Sequence[str]) -> None:
        self.effects = tuple(effects)
        self.param_names = self.effects
        self.lower = np.array([_SPECS[e][0] for e in effects], dtype=float)
        self.upper = np.array([_SPECS[e][1] for e in effects], dtype=float)
        self.initial = np.array([_SPECS[e][2] for e in effects], dtype=float)
        self.diff_step = np.full(len(effects), 1e-4)

    def n_states(self, theta: Any) -> int:
        return 2

    def state_scale(self, theta: Any) -> np.ndarray:
        return np.ones(2)

    def is_linear(self, theta: Any) -> bool:
        return True

    def starts(self, hint: dict) -> list[np.ndarray]:
        out = [self.initial.copy()]
        for i, e in enumerate(self.effects):
            for g in _SPECS[e][3]:
                th = self.initial.copy()
                th[i] = g
                out.append(th)
        return out

    def values(self, theta: Any) -> tuple[float, float, float]:
        v = dict(zip(self.effects, np.asarray(theta, dtype=float)))
        return v.get("gain", 1.0), v.get("drag", 0.0), v.get("bias", 0.0) + v.get("push", 0.0)

    def simulate_segments(self, theta: Any, data: GapData, starts: np.ndarray, length: int, x0: np.ndarray, *,
                          linearize: bool = False, return_state: bool = False) -> Any:
        g, c, b = self.values(theta)
        M = scipy.linalg.expm(np.array([[0.0, 1.0, 0.0], [0.0, -c, 1.0], [0.0, 0.0, 0.0]]) * TS)
        Ad, Bd = M[:2, :2], M[:2, 2]
        X = np.array(x0, dtype=float)
        Y = np.empty((starts.size, length, 1))
        for i in range(length):
            Y[:, i, 0] = X[:, 0]
            X = X @ Ad.T + np.outer(g * data.u[starts + i, 0] + b, Bd)
        return (Y, X) if return_state else Y


class EffectsLibrary:
    regimes = RegimeSpec(position_channel=0, deflection_channel=None)

    def __init__(self, effect_ids: Sequence[str] = ("gain", "drag", "bias")) -> None:
        self.effect_ids = tuple(effect_ids)

    def family(self, effects: Sequence[str]) -> EffectsFamily:
        return EffectsFamily(effects)

    def separating_experiment(self, a: str, b: str) -> str:
        return f"a coast-down at two speeds ({a} or {b})"

    def hints(self, peaks: dict) -> dict:
        return {}

    def effect_is_smooth(self, effect: str) -> bool:
        return True


def _log(seed: int, theta: dict[str, float], K: int = 3000) -> GapData:
    """A log of the toy with the effects ``theta`` (white noise of 1e-3), driven by a filtered random input."""
    rng = np.random.default_rng(seed)
    u = np.convolve(rng.standard_normal(K), np.ones(5) / 5, mode="same")
    fam = EffectsFamily(tuple(theta))
    y = fam.simulate_segments(np.array(list(theta.values())), GapData("x", np.arange(K) * TS, u, np.zeros(K), ("y",)),
                              np.array([0]), K, np.zeros((1, 2)))[0]
    return GapData(f"toy{seed}", np.arange(K) * TS, u, y + 1e-3 * rng.standard_normal(y.shape), ("y",))


CFG = GapConfig(segment_s=1.0, power=False)


def test_a_log_with_two_effects_names_both_with_their_shares() -> None:
    # reason (issue 24, several effects at once): with an input gain of 1.4 and a drag of 2 /s together, neither
    # alone closes the gap down to the floor by min_closure (the single-effect rules call the best "unexplained"),
    # and forward selection from it names both; each step must close what it claims: the increments sum to the
    # final closure (to rounding), each effect's leave-one-out share is positive, and the fitted values are the
    # truth's within 2 % (noise 1e-3 on a response of order 1)
    truth = {"gain": 1.4, "drag": 2.0}
    d = diagnose([_log(1, truth)], [_log(2, truth)], EffectsLibrary(), CFG)
    single = {r.effect: r.closure for r in d.ranking}
    assert max(single["gain"], single["drag"]) < CFG.min_closure  # one effect alone is not enough ...
    assert set(d.accepted) == {"gain", "drag"}, d.reason  # ... both are named
    assert d.verdict == d.accepted[0] and d.steps[-1].closure >= CFG.min_closure
    assert sum(s.increment for s in d.steps) == pytest.approx(d.steps[-1].closure, abs=1e-12)
    assert all(s.given_others > 0.05 for s in d.steps)
    assert d.answer is not None and d.answer.effects == d.accepted
    assert set(d.answer.shares) == {"gain", "drag"}
    assert d.answer.parameters["gain"]["value"] == pytest.approx(1.4, rel=0.02)
    assert d.answer.parameters["drag"]["value"] == pytest.approx(2.0, rel=0.02)
    js = d.as_dict()
    assert js["accepted"] == list(d.accepted) and js["steps"][1]["closure_given_others"] == d.steps[1].given_others


def test_a_log_with_one_effect_names_one() -> None:
    # reason: the screen of every remaining effect at each step must not add a second effect where the first
    # reaches the floor: a gain of 1.4 alone is named alone
    d = diagnose([_log(3, {"gain": 1.4})], [_log(4, {"gain": 1.4})], EffectsLibrary(), CFG)
    assert d.accepted == ("gain",), d.reason
    assert d.answer is not None and d.answer.shares["gain"]["given_others"] == pytest.approx(d.steps[0].closure)


def test_additions_the_data_cannot_tell_apart_are_confounded() -> None:
    # reason: "push" is the toy's bias under another name, so beside the gain (the larger effect, the selection's
    # first step) either closes the rest equally (to rounding); the second step adds one of them and the answer
    # names the other with the separating experiment
    truth = {"gain": 2.0, "bias": 0.025}
    lib = EffectsLibrary(("gain", "drag", "bias", "push"))
    d = diagnose([_log(1, truth)], [_log(2, truth)], lib, CFG)
    assert len(d.accepted) == 2 and d.accepted[0] == "gain", d.reason
    assert d.accepted[1] in ("bias", "push")
    assert any(set(c) == {"bias", "push"} for c in d.confounded)
    assert d.answer is not None and d.answer.confounded
    assert "coast-down" in d.answer.confounded[0]["separating_experiment"] and "confounded" in d.answer.left


def test_complement_share_is_what_an_addition_adds_over_what_it_closes_alone() -> None:
    # reason (issue 24, never a wrong effect): the share is (current gap - gap with the addition) / (base gap - gap
    # of the addition alone), over the standard segments: the blind FE arm's cable spring beside friction (held-out
    # gaps 11839 -> 11.0 by friction; the spring alone to 1895, beside friction 11.0 -> 4.17: 0.0007, measured
    # there) is a substitute; an addition that closes nothing alone cannot be one (inf)
    import math
    from types import SimpleNamespace

    from smpc.gap.several import _complement_share

    b = SimpleNamespace(gap_before=11839.0)
    share = _complement_share(None, b, None, ("friction",), SimpleNamespace(test_gap=11.0), None,  # type: ignore[arg-type]
                              SimpleNamespace(test_gap=4.17), SimpleNamespace(test_gap=1895.0), "cable_spring", [])
    assert share == pytest.approx((11.0 - 4.17) / (11839.0 - 1895.0), rel=1e-12)
    assert share < GapConfig().complement_share
    none_alone = _complement_share(None, b, None, ("friction",), SimpleNamespace(test_gap=11.0), None,  # type: ignore[arg-type]
                                   SimpleNamespace(test_gap=4.0), SimpleNamespace(test_gap=11839.0), "x", [])
    assert math.isinf(none_alone)


def test_the_reason_of_a_single_verdict_completed_by_selection_names_every_effect() -> None:
    # reason: a gain of 1.5 alone closes 94 % (the single-effect verdict, its reason naming the gain) and forward
    # selection adds a bias of 0.02 (the log's other effect); the reason must name both and the final model's
    # closure, and quote each effect's leave-one-out share as the steps hold it (to the printed 0.1 %)
    d = diagnose([_log(5, {"gain": 1.5, "bias": 0.02})], [_log(6, {"gain": 1.5, "bias": 0.02})], EffectsLibrary(), CFG)
    assert d.accepted == ("gain", "bias"), d.reason
    assert next(r.closure for r in d.ranking if r.effect == "gain") >= CFG.min_closure  # a single verdict first
    assert "forward selection adds bias: base + gain + bias closes" in d.reason
    for s in d.steps:
        assert f"{s.effect} {100 * (s.given_others or 0.0):.1f} %" in d.reason


def test_a_single_effect_the_held_screen_misses_is_tried_from_its_own_starts() -> None:
    # reason (issue 24, two effects named): beside a drag fitted alone (which took up part of a 1.4 input gain) every
    # grid start of the gain raises the training cost with the drag held, so the held screen (screen_additions)
    # offers only the bias; the screen_singles slot adds the gain, the best single effect the screen lacks, from
    # its own grid starts by cost (the current model itself, gain 1, left out: a fit from it is the current
    # model's refit), in a second round (tried where the bias fails); with screen_singles 0 and a full screen_top it
    # is not tried (the rule before)
    import dataclasses

    from smpc.gap.baseline import compute_baseline
    from smpc.gap.fitting import fit_candidate, predict_logs
    from smpc.gap.several import _screened, screen_additions

    truth = {"gain": 1.4, "drag": 2.0, "bias": 0.05}
    lib = EffectsLibrary()
    cfg = dataclasses.replace(CFG, screen_top=1, screen_singles=1, addition_starts=2)
    tr, te = [_log(1, truth)], [_log(2, truth)]
    ranked = diagnose(tr, te, lib, cfg).ranking
    b = compute_baseline(tr, te, lib, cfg, None, {})
    fam = lib.family(("drag",))
    cur = fit_candidate(fam, b.train, b.test, cfg, train_sigma=b.ts, test_sigma=b.vs, starts=fam.starts({}),
                        effects=("drag",))
    assert [e for _, e, _ in screen_additions(b.train, lib, cfg, b, ("drag",), cur, ["gain", "bias"])] == ["bias"]
    first, then = _screened(b.train, lib, cfg, b, ("drag",), cur, ["gain", "bias"], ranked)
    assert [e for e, _ in first] == ["bias"] and [e for e, _ in then] == ["gain"]  # gain: where bias fails
    got = dict(first + then)
    pair = lib.family(("drag", "gain"))
    costs = [sum(p.sse for p in predict_logs(pair, s, b.train, b.ts, cfg)) for s in got["gain"]]
    assert sorted(float(s[1]) for s in got["gain"]) == [0.7, 1.5] and costs == sorted(costs)
    assert all(s[0] == pytest.approx(cur.theta[0], abs=1e-12) for s in got["gain"])  # the drag at its fitted value
    old = dataclasses.replace(cfg, screen_singles=0)
    first, then = _screened(b.train, lib, old, b, ("drag",), cur, ["gain", "bias"], ranked)
    assert [e for e, _ in first] == ["bias"] and not then


@pytest.mark.parametrize(("field", "value"), [("screen_singles", -1), ("addition_starts", 0)])
def test_the_selection_search_options_are_checked(field: str, value: int) -> None:
    # reason: bad input names the field (a negative second round, an addition fitted from no start)
    import dataclasses

    from smpc.errors import ValidationError

    with pytest.raises(ValidationError, match=field):
        dataclasses.replace(CFG, **{field: value})


def test_the_share_cap_bounds_every_additions_complement_share() -> None:
    # reason (issue 24, time): an addition whose cap (the current model's whole held-out gap over what the effect
    # closes alone) is below complement_share is not fitted, which is only sound if no fit of it can have a larger
    # share: beside the gain fitted alone on a gain + bias log, the drag's and the bias's pair fits have shares at
    # most their caps (to rounding), and a cap is the closed form cur / (gap_before - alone), inf where the effect
    # closes nothing alone
    from smpc.gap.baseline import compute_baseline
    from smpc.gap.fitting import fit_candidate
    from smpc.gap.several import _complement_share, _share_caps

    truth = {"gain": 1.5, "bias": 0.02}
    lib = EffectsLibrary()
    b = compute_baseline([_log(5, truth)], [_log(6, truth)], lib, CFG, None, {})

    def fit(effects: tuple[str, ...]) -> Any:
        fam = lib.family(effects)
        return fit_candidate(fam, b.train, b.test, CFG, train_sigma=b.ts, test_sigma=b.vs, starts=fam.starts({}),
                             effects=effects)

    cur = fit(("gain",))
    alone = {e: fit((e,)) for e in ("drag", "bias")}
    caps = _share_caps(None, b, lib, ("gain",), cur, alone, ["drag", "bias"], b.test)
    import math

    assert b.gap_before - alone["bias"].test_gap > 0 and math.isinf(caps["drag"])  # a drag alone closes nothing here
    assert caps["bias"] == pytest.approx(cur.test_gap / (b.gap_before - alone["bias"].test_gap), rel=1e-12)
    for e in ("drag", "bias"):
        pair = fit(("gain", e))
        share = _complement_share(None, b, lib, ("gain",), cur, lib.family(("gain", e)), pair, alone[e], e, b.test)
        assert 0 <= share <= caps[e] * (1 + 1e-12)
    assert _share_caps(None, b, lib, ("gain",), cur, None, ["drag"], b.test) == {}  # no single fits: no cap


def test_no_addition_is_fitted_beside_a_model_that_leaves_no_material_excess(monkeypatch: pytest.MonkeyPatch) -> None:
    # reason (issue 24, time): forward selection fits an addition only where the current model leaves a material
    # held-out excess (material_excess, as the base model's gap is judged). On the gain + bias log the gain alone
    # leaves an excess the bias then closes (named by default); with material_excess between that excess and the
    # base model's (so the gap itself is still material) no pair is fitted and the gain is named alone
    import dataclasses
    import math

    import smpc.gap.several as several
    from smpc.gap.baseline import compute_baseline, held_out_excess
    from smpc.gap.fitting import fit_candidate

    calls: list[tuple[str, ...]] = []
    real = several.fit_with_structures

    def counted(*a: Any, **k: Any) -> Any:
        calls.append(k["effects"])
        return real(*a, **k)

    monkeypatch.setattr(several, "fit_with_structures", counted)
    truth = {"gain": 1.5, "bias": 0.02}
    tr, te, lib = [_log(5, truth)], [_log(6, truth)], EffectsLibrary()
    d = diagnose(tr, te, lib, CFG)
    assert d.accepted == ("gain", "bias") and [c for c in calls if len(c) > 1], d.reason
    b = compute_baseline(tr, te, lib, CFG, None, {})
    fam = lib.family(("gain",))
    cur = fit_candidate(fam, b.train, b.test, CFG, train_sigma=b.ts, test_sigma=b.vs, starts=fam.starts({}),
                        effects=("gain",))
    left, base = max(held_out_excess(list(cur.test_predictions), b.floor).values()), max(b.excess.values())
    assert CFG.material_excess < left < base
    calls.clear()
    d1 = diagnose(tr, te, lib, dataclasses.replace(CFG, material_excess=math.sqrt(left * base)))
    assert d1.accepted == ("gain",) and not [c for c in calls if len(c) > 1], d1.reason


class NeutralLibrary(EffectsLibrary):
    """The toy library declaring the gain's neutral value (1: the base model's input gain)."""

    def neutral_value(self, effect: str) -> float | None:
        return {"gain": 1.0}.get(effect)


def test_an_addition_fitted_across_its_neutral_value_from_its_single_fit_is_no_substitute() -> None:
    # reason (issue 24, pairs: the extended set's torque gain 1.12 beside friction): with a drag of 3 /s and an
    # input gain of 1.2, the gain alone fits to 0.45 (less input mimics the drag) and closes 52 % of the base gap,
    # while beside the drag it fits to 1.19 and adds 0.045 of that (measured): judged against that single fit the
    # gain is a substitute. Judged against its single fit on its own side of neutral (gain >= 1, which closes
    # nothing alone) it is a second cause: both named, the gain within 2 % of the truth (noise 1e-3). A gain of 0.8
    # beside the drag stays on its single fit's side, where the share cannot tell it from mimicry: a substitute still
    # (the rule's limit, measured)
    tr, te = [_log(1, {"gain": 1.2, "drag": 3.0})], [_log(2, {"gain": 1.2, "drag": 3.0})]
    without = diagnose(tr, te, EffectsLibrary(), CFG)
    assert without.accepted == ("drag",), without.reason
    assert next(r.params["gain"] for r in without.ranking if r.effect == "gain") < 0.5
    assert any(x.startswith("substitute gain") for x in without.remarks)
    d = diagnose(tr, te, NeutralLibrary(), CFG)
    assert d.accepted == ("drag", "gain"), d.reason
    assert d.steps[-1].params["gain"] == pytest.approx(1.2, rel=0.02)
    assert not any(x.startswith("substitute") for x in d.remarks)
    low = diagnose([_log(1, {"gain": 0.8, "drag": 3.0})], [_log(2, {"gain": 0.8, "drag": 3.0})], NeutralLibrary(), CFG)
    assert low.accepted == ("drag",) and any(x.startswith("substitute gain") for x in low.remarks), low.reason


def test_a_bounded_family_clips_its_starts_and_keeps_the_simulator() -> None:
    # reason: the one-sided single fit runs on the family with one bound moved to the neutral value; its starts must
    # lie inside the new bounds (a start outside would be fitted outside the side) without duplicates, and it must
    # simulate exactly as the family it wraps; bounds outside the family's are an error naming them
    from smpc.gap.family import BoundedFamily

    fam = EffectsFamily(("gain",))
    side = BoundedFamily(fam, np.array([1.0]), fam.upper)
    assert [float(s[0]) for s in side.starts({})] == [1.0, 1.5] and float(side.initial[0]) == 1.0
    data = _log(7, {"gain": 1.3}, K=200)
    x0 = np.zeros((1, 2))
    assert np.array_equal(side.simulate_segments(np.array([1.3]), data, np.array([0]), 50, x0),
                          fam.simulate_segments(np.array([1.3]), data, np.array([0]), 50, x0))
    with pytest.raises(ValueError, match="lower, upper"):
        BoundedFamily(fam, np.array([0.0]), fam.upper)
