"""The channel-coverage rule of the gap verdict on a case with a known answer.

The rig has the second flexural mode, which the control model lacks; it shows on both sensors (hub angle
and strain gauge). A torsional mode is seen by the gauge only: tuned onto the second mode's frequency it
reproduces the gauge's residual, never the hub angle's. With the second mode withheld from the library
the right verdict is ``unexplained``; with it offered, ``second_mode``.
"""

from __future__ import annotations

import pytest

from experiments.gap_benchmark import MAGNITUDES, BenchmarkCase, ExperimentConfig, run_case
from smpc.gap import GapConfig

CFG = ExperimentConfig(duration_s=3.0)
GCFG = GapConfig(screen_top=1, max_nfev=10)


@pytest.mark.parametrize("library,expected", [(("torsional_mode",), "unexplained"),
                                              (("second_mode", "torsional_mode"), "second_mode")])
def test_gauge_only_effect_cannot_explain_a_hub_angle_residual(library: tuple[str, ...], expected: str) -> None:
    case = BenchmarkCase("withheld:second_mode", "second_mode", dict(MAGNITUDES["second_mode"][1]), 3001, library,
                         expected, "withheld")
    r = run_case(case, CFG, GCFG)
    assert r["verdict"] == expected, r
    if expected == "unexplained":
        # reason: the torsional mode closes (nearly) all of the pooled gap, which the gauge dominates, but
        # none of the hub angle's excess; only the coverage rule turns it down
        assert r["top"] == "torsional_mode"
        assert r["top_shrink"] > 0.9
        assert r["top_cannot_reach"] == ["theta"]
        assert r["top_channel_closure"]["theta"] < 0.1
        assert "cannot act on theta" in r["reason"]
    else:
        # reason: the right effect acts on both sensors and closes the hub angle's excess too
        assert r["top_cannot_reach"] == []
        assert r["top_channel_closure"]["theta"] > 0.5


@pytest.mark.parametrize("effect,library,expected", [("cable_spring", ("payload_mismatch",), "unexplained"),
                                                     ("payload_mismatch", ("payload_mismatch",), "payload_mismatch")])
def test_smooth_model_must_reach_the_noise_floor(effect: str, library: tuple[str, ...], expected: str) -> None:
    # reason: a payload change imitates a cable spring over most of the gap but, being smooth and fitted by
    # least squares, would reproduce a payload rig to the noise floor; what it leaves above margin x floor is
    # an effect the library lacks. With the true effect the fitted model ends at the floor.
    case = BenchmarkCase(f"{effect}", effect, dict(MAGNITUDES[effect][1]), 3005, library, expected, "withheld")
    r = run_case(case, CFG, GCFG)
    assert r["verdict"] == expected, r
    gap_after = r["gap_before"] * (1 - r["top_shrink"])
    if expected == "unexplained":
        assert r["top"] == "payload_mismatch" and r["top_shrink"] > 0.5
        assert gap_after > GCFG.margin * r["gap_floor"]
        assert "an effect the library lacks" in r["reason"]
    else:
        assert gap_after <= GCFG.margin * r["gap_floor"]
