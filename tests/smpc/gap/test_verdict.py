"""The verdict rules of issue 17 on a toy family (generic: no plant): materiality, the whiteness test's
reference distribution for multiple-shooting residuals, the physical tests of a partial answer."""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import pytest

from smpc.gap import GapConfig, diagnose
from smpc.gap.data import GapData
from smpc.gap.family import RegimeSpec
from smpc.gap.localize import ljung_box, ljung_box_reference
from smpc.gap.prediction import predict
from smpc.gap.verdict import form_mismatch_tests, parameters_at_bound
from tests.smpc.gap.test_prediction import TS, ToyFamily


class ToyLibrary:
    """The toy double integrator, with one candidate: an input gain."""

    effect_ids = ("gain",)
    regimes = RegimeSpec(position_channel=0, deflection_channel=None)

    def family(self, effects: Sequence[str]) -> Any:
        return ToyFamily(bool(effects))

    def separating_experiment(self, a: str, b: str) -> str:
        return ""

    def hints(self, peaks: dict) -> dict:
        return {}


def _coloured_log(seed: int, K: int = 2000, coloured: float = 0.3, phi: float = 0.9) -> GapData:
    """Exact-model data (gain 1) with white noise of sd 1e-3 plus an AR(1) part of sd ``coloured`` x 1e-3."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(K)
    fam = ToyFamily(False)
    x = np.zeros(2)
    y = np.empty(K)
    for k in range(K):
        y[k] = x[0]
        x = fam.Ad @ x + fam.Bd * u[k]
    c = np.zeros(K)
    e = rng.standard_normal(K)
    for k in range(1, K):
        c[k] = phi * c[k - 1] + np.sqrt(1 - phi ** 2) * e[k]
    y = y + 1e-3 * (rng.standard_normal(K) + coloured * c)
    return GapData(f"log{seed}", np.arange(K) * TS, u[:, None], y[:, None], ("y",))


def test_a_residual_at_the_floor_with_coloured_noise_is_none() -> None:
    # reason (issue 17, class 1): the exact model leaves only noise whose AR(1) part (9 % of its variance) the
    # model-free floor sees only near Nyquist, so under the white floor the gap sits about 0.09 above it (< 0.15
    # material) while the band tests detect the colouring (low bands at 1.7-2.3 x the floor); the verdict must be
    # none, with the flagged tests and their sizes as remarks
    d = diagnose([_coloured_log(1)], [_coloured_log(2)], ToyLibrary(), GapConfig(segment_s=1.0, noise_model="white"))
    assert d.significant  # a test fired ...
    assert d.gap_before - d.gap_floor == pytest.approx(0.09, abs=0.06)  # ... on a residual at the floor
    assert not d.material and d.verdict == "none"
    assert d.remarks and all("p_adj" in r and "size" in r for r in d.remarks)
    assert any(r.startswith("band 1-2 Hz") for r in d.remarks)
    # issue 24: 0.09 is beyond the white gap's scatter over 2 x 2000 samples (2.58 sqrt(2 / 4000) = 0.058), so the
    # default diagnosis models the colour from the residual windows (an AR model) and the verdict stays none
    a = diagnose([_coloured_log(1)], [_coloured_log(2)], ToyLibrary(), GapConfig(segment_s=1.0))
    assert a.verdict == "none" and not a.material
    assert a.noise["source"] == "residual_windows" and a.noise["channels"]["y"]["order"] >= 1


def test_no_candidate_is_fitted_without_a_gap_unless_asked() -> None:
    # reason: at the floor the verdict is none whatever a candidate would do, so by default none is fitted
    # (the fits are most of a diagnosis's time) and the reason says so; rank_without_gap fits and ranks them,
    # with the same verdict (the gain fitted on exact-model data stays within 1 % of 1)
    d = diagnose([_coloured_log(1)], [_coloured_log(2)], ToyLibrary(), GapConfig(segment_s=1.0))
    assert d.verdict == "none" and d.ranking == () and "no candidate fitted" in d.reason
    r = diagnose([_coloured_log(1)], [_coloured_log(2)], ToyLibrary(), GapConfig(segment_s=1.0, rank_without_gap=True))
    assert r.verdict == "none" and [x.effect for x in r.ranking] == ["gain"]
    assert r.ranking[0].params["gain"] == pytest.approx(1.0, abs=0.01)
    assert r.gap_before == d.gap_before and "no candidate fitted" not in r.reason


def test_a_material_gap_is_still_diagnosed() -> None:
    # reason: materiality must not hide a real gap: a 50 % input-gain error on the same logs is named
    def scaled(seed: int) -> GapData:
        d = _coloured_log(seed, coloured=0.0)
        fam = ToyFamily(True)
        y = fam.simulate_segments(np.array([1.5]), d, np.array([0]), d.K, np.zeros((1, 2)))[0]
        rng = np.random.default_rng(seed + 7)
        return GapData(d.name, d.t, d.u, y + 1e-3 * rng.standard_normal(y.shape), ("y",))

    d = diagnose([scaled(3)], [scaled(4)], ToyLibrary(), GapConfig(segment_s=1.0))
    assert d.material and d.verdict == "gain"
    assert d.answer is not None and d.answer.parameters["gain"]["value"] == pytest.approx(1.5, rel=0.01)
    lo, hi = d.answer.parameters["gain"]["interval95"]
    assert lo < 1.5 < hi and hi - lo < 0.02  # the linearised interval covers the truth and is tight


def test_whiteness_reference_of_multiple_shooting_residuals() -> None:
    # reason (issue 17): residuals of a multiple-shooting fit have each segment's state projected out, so they are
    # not iid even when the model is exact; on exact-model data the chi2(h) reference rejects far more than its
    # level, the projected-white-noise reference close to it. 150 logs (binomial sd of a 5 % rate: 1.8 %)
    rej_chi2 = rej_ref = 0
    n = 150
    for s in range(n):
        d = _coloured_log(100 + s, K=400, coloured=0.0)
        p = predict(ToyFamily(False), np.zeros(0), d, np.array([1e-3]), segment_samples=20)
        Q, p_chi2 = ljung_box(p.residual[:, 0], 20)
        p_ref, _, _ = ljung_box_reference(p, 0, Q, 20, draws=200)
        rej_chi2 += p_chi2 < 0.05
        rej_ref += p_ref < 0.05
    assert rej_chi2 / n > 0.15  # measured 0.3-0.5: 2 states per 20 samples
    assert rej_ref / n == pytest.approx(0.05, abs=0.045)


def test_form_mismatch_tests_known_answers() -> None:
    # reason: each physical test decides on its own: closure on every held-out experiment, the flagged structure
    # closed where it was flagged, no physical parameter at a bound
    items = [("band 4-8 Hz w_tip", 11.0), ("regime deflection:large", 6.0), ("channel theta", 1.05)]
    kw = dict(min_closure=0.9, item_closure=0.8, material_excess=0.15)
    ok, why = form_mismatch_tests({"a": 0.97, "b": 0.95}, items, {"band 4-8 Hz w_tip": 1.5,
                                                               "regime deflection:large": 1.4}, [], **kw)
    assert ok and why == ""  # the immaterial theta item (0.05 over the floor) is not required to close
    ok, why = form_mismatch_tests({"a": 0.97, "b": 0.6}, items, {}, [], **kw)
    assert not ok and "b: 60.0 %" in why
    ok, why = form_mismatch_tests({"a": 0.97}, items, {"band 4-8 Hz w_tip": 1.5, "regime deflection:large": 4.0}, [],
                                  **kw)
    assert not ok and "regime deflection:large" in why and "40.0 %" in why  # (6 - 4) / (6 - 1)
    ok, why = form_mismatch_tests({"a": 0.97}, items, {"band 4-8 Hz w_tip": 1.0, "regime deflection:large": 1.0},
                                  ["payload_mismatch.delta_mass"], **kw)
    assert not ok and "payload_mismatch.delta_mass" in why


def test_parameters_at_bound_skip_neutral_values_and_shapes() -> None:
    # reason: a parameter resting at its neutral bound (no viscous part, the motor's own inertia) is not strained;
    # a shape exponent at its bound says nothing physical; a physical parameter at its far bound is reported
    class Fam:
        param_names = ("e.eps", "e.shape", "e.viscous")
        lower = np.array([0.0, 0.5, 0.0])
        upper = np.array([0.9, 2.0, 0.02])
        initial = np.array([0.2, 1.0, 0.0])

    at = parameters_at_bound(Fam(), np.array([0.9, 2.0, 0.0]), lambda n: n.endswith("shape"))
    assert at == ["e.eps"]


def test_confounded_choice_prefers_parameters_inside_their_ranges() -> None:
    # reason (issue 17): among confounded candidates a wrong effect that stretches a parameter to its physical
    # bound (the independent benchmark's cable spring at its damping bound imitating friction) is named after one
    # inside its ranges, even with more parameters; without bounds in play the fewest parameters win, then BIC
    from smpc.gap.attribution import RankedEffect, confounded_choice

    def row(effect: str, n: int, bic: float, at_bound: tuple[str, ...] = ()) -> RankedEffect:
        return RankedEffect(effect, 10.0, 0.9, 0.9, {f"{effect}.p{i}": 0.0 for i in range(n)}, bic, -1.0, True,
                            ("overall",), True, 0.0, at_bound=at_bound)

    cable = row("cable_spring", 2, 100.0, ("cable_spring.damping",))
    friction = row("friction", 4, 101.0)
    assert confounded_choice([cable, friction]).effect == "friction"
    assert confounded_choice([row("cable_spring", 2, 100.0), friction]).effect == "cable_spring"
    assert confounded_choice([row("a", 2, 90.0), row("b", 2, 80.0)]).effect == "b"


def _power(visible: dict[str, bool]) -> dict[str, Any]:
    """A power dict (as :func:`smpc.gap.answer.library_power` writes it) with the given visibility per effect:
    visible effects leave 1 floor unit, hidden ones 0.05 (against a detectable 0.2 on both log sets)."""
    return {"train_detectable": {"y": 0.2},
            "effects": {e: {"train": {"y": 1.0 if ok else 0.05}, "held_out": {"y": 1.0 if ok else 0.05},
                            "visible": ok, "params": {}} for e, ok in visible.items()}}


@pytest.mark.parametrize("n_hidden, share, verdict", [(0, 0.75, "none"), (1, 0.75, "none"), (3, 0.75, "none"),
                                                       (4, 0.75, "inconclusive"), (5, 0.75, "inconclusive"),
                                                       (1, 1.0, "inconclusive"), (0, 1.0, "none")])
def test_power_share_decides_between_none_and_inconclusive(n_hidden: int, share: float, verdict: str) -> None:
    # reason (issue 24, power): of twelve effects at least share x 12 must be visible for a none (9 of 12 at 0.75);
    # the hidden ones are named either way, as not ruled out or as what the logs could not show
    from smpc.gap.answer import power_verdict
    from smpc.gap.selection import VerdictState

    names = [f"e{i:02d}" for i in range(12)]
    power = _power({e: i >= n_hidden for i, e in enumerate(names)})
    v = VerdictState()
    power_verdict(power, {"y": 0.2}, v, share)
    assert v.verdict == verdict, v.reason
    assert power["not_ruled_out"] == names[:n_hidden]
    assert all(e in v.reason for e in names[:n_hidden])
    if n_hidden and verdict == "inconclusive":
        assert "0.05 floor units on the training logs against a detectable 0.2" in v.reason
    elif n_hidden:
        assert v.reason.endswith(f"not ruled out: {', '.join(names[:n_hidden])} (e00 would leave 0.05 floor units on "
                                 "the training logs against a detectable 0.2 and 0.05 on the held-out logs against 0.2)")


def test_power_share_is_validated() -> None:
    # reason: a share outside (0, 1] has no meaning; the error names the field
    from smpc.errors import ValidationError

    with pytest.raises(ValidationError, match="power_share"):
        GapConfig(power_share=0.0)
    with pytest.raises(ValidationError, match="power_share"):
        GapConfig(power_share=1.5)
