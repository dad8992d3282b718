"""Known answers of issue 24 on logs of the independent arm (which shares no code with the diagnosis): a log with
friction and a delay names both; a backlash seen from the motor side (and from the arm side) is named with its gap
within 30 %; a single-effect log still gives one effect."""

from __future__ import annotations

import pytest

from experiments.gap_independent import INDEPENDENT_MAGNITUDES, independent_logs
from experiments.gap_independent_extended import BACKLASH_SIDES
from plants.flexible_arm.gap_library import ArmCandidateLibrary
from smpc.gap import GapConfig, diagnose
from smpc.gap.data import GapData


@pytest.mark.slow
def test_a_log_with_friction_and_a_delay_names_both() -> None:
    # reason (issue 24, several effects at once): Stribeck friction (m0) and an 8.5 ms delay in one log. Friction
    # alone closes 98 % and leaves hundreds of floor units; the delay alone closes 6 %, below a cable spring and a
    # torque gain that absorb part of the friction gap (measured on the whole library: 80 % and 79 %), so a screen
    # by the single-effect ranking (here its best one, screen_top=1) never tried it and the verdict was friction
    # alone. Both must be named, nothing else, the delay fitted within 15 % (the two-part hold of the sample is
    # exact; the rest is the friction model's form) and together they close >= 90 % (the verdict rule's own level);
    # each one's share of the closure is reported and positive
    M = INDEPENDENT_MAGNITUDES
    train, test, _ = independent_logs("friction+time_delay", {"friction": M["friction"][0],
                                                              "time_delay": M["time_delay"][1]}, 8200)
    lib = ArmCandidateLibrary(None, "linear", ("friction", "time_delay", "cable_spring", "torque_gain"))
    d = diagnose(train, test, lib, GapConfig(screen_top=1))
    assert set(d.accepted) == {"friction", "time_delay"}, d.reason
    assert d.steps[-1].closure >= 0.9
    assert d.answer is not None and d.answer.effects == d.accepted
    assert d.answer.parameters["time_delay.delay"]["value"] == pytest.approx(0.0085, rel=0.15)
    assert all(d.answer.shares[e]["given_others"] > 0 for e in d.accepted)
    assert d.as_dict()["accepted"] == list(d.accepted)


@pytest.mark.slow
@pytest.mark.parametrize("side", ["motor_soft", "arm"])
def test_a_backlash_is_named_with_its_gap_from_either_side(side: str) -> None:
    # reason (issue 24, sensor placement): the play of 1.0 deg (whole gap) read from the motor shaft behind a
    # reflected inertia of 52 % of J0 and a soft, damped contact (8 N m/rad, damping ratio 0.5: the hidden cases'
    # class), or from the arm's hub. The candidate fits which side its angle sensor reads; the verdict is backlash,
    # the side the truth's, the whole gap (2 half_gap) within 30 % of the truth's (the bound; the
    # contact law is progressive in the generator, linear in the candidate)
    truth = BACKLASH_SIDES[side]
    train, test, _ = independent_logs("backlash", truth, 8301 if side == "motor_soft" else 8300)
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", ("backlash", "torque_gain")), GapConfig(screen_top=1))
    assert d.verdict == "backlash", d.reason
    assert d.answer is not None
    st = d.answer.structure["backlash"]
    assert st["sensor_side"] == truth["sensor"]
    assert st["gap_rad"] == pytest.approx(2 * truth["half_gap"], rel=0.3)


def test_a_log_with_one_effect_still_gives_one() -> None:
    # reason: screening every remaining effect at each step must not add a second effect to a single-effect log:
    # an 8.5 ms delay alone is named alone (the gain and the second mode are offered beside it)
    train, test, _ = independent_logs("time_delay", INDEPENDENT_MAGNITUDES["time_delay"][1], 8202)
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", ("time_delay", "torque_gain", "second_mode")))
    assert d.accepted == ("time_delay",), d.reason
    assert d.answer is not None and d.answer.effects == ("time_delay",)


@pytest.mark.slow
def test_a_withheld_second_mode_is_not_two_wrong_effects() -> None:
    # reason (issue 24, never a wrong effect): the rig benchmark's log with the second flexural mode withheld from
    # the library (m1, seed 1). A gauge-only torsional mode closes 100.0 % of the pooled gap but cannot act on the
    # hub angle, where the second mode left its excess; forward selection from a torque gain (which can act there)
    # added the torsional mode and, with the reach rule alone, named torque_gain + torsional_mode although the pair
    # leaves the hub angle's excess as it was (closure -0.05, measured). The model must close that channel's excess,
    # so the verdict stays unexplained with nothing accepted
    from experiments.gap_benchmark import ExperimentConfig, benchmark_cases, make_effect, make_experiment, select_cases
    from plants.flexible_arm.gap_log_data import gap_data_from_log

    case = select_cases(benchmark_cases(), "withheld:second_mode/m1/s1")[0]
    cfg = ExperimentConfig()
    effs = [make_effect(case.effect, **case.params)]
    train = [gap_data_from_log(make_experiment("steps_chirp", effs, case.seed, cfg), "steps_chirp"),
             gap_data_from_log(make_experiment("free_decay", effs, case.seed + 100, cfg), "free_decay")]
    test = [gap_data_from_log(make_experiment("multisine", effs, case.seed + 200, cfg), "multisine")]
    d = diagnose(train, test, ArmCandidateLibrary(cfg.params, "linear", case.library), GapConfig(screen_top=1))
    assert d.verdict == "unexplained" and d.accepted == (), d.reason


def _extended_case_logs(name: str) -> tuple[list[GapData], list[GapData]]:
    from experiments.gap_independent_extended import extended_cases

    case = next(c for c in extended_cases() if c.name == name)
    train, test, _ = independent_logs(case.effect, case.params, case.seed)
    return list(train), list(test)


@pytest.mark.extended
def test_a_delay_beside_chaotic_friction_is_judged_at_the_horizon() -> None:
    # reason (issue 24, several effects at once): the extended set's friction (m0) + 8.5 ms delay log at 500 Hz
    # with a multisine dither. The friction fit is chaotic on the held-out logs (horizon 62 ms, measured), so over
    # 0.5 s segments every delay start beside it raised the screen's cost and the fitted pair closed 4-13 % of the
    # 360 floor units friction left: the verdict was friction alone. Screened and judged over the current model's
    # horizon (smpc.gap.several.horizon_config) both are named and nothing else (the backlash and torsional mode
    # offered beside them are the screen's next candidates on this log), the delay within 15 % of the truth
    train, test = _extended_case_logs("ind:pair:friction+time_delay/m0+m1/500hz-multisine/s2")
    lib = ArmCandidateLibrary(None, "linear", ("friction", "time_delay", "backlash", "torsional_mode"))
    d = diagnose(train, test, lib)
    assert set(d.accepted) == {"friction", "time_delay"}, d.reason
    assert d.answer is not None
    assert d.answer.parameters["time_delay.delay"]["value"] == pytest.approx(0.0085, rel=0.15)


@pytest.mark.extended
def test_chaotic_friction_alone_gets_no_second_effect() -> None:
    # reason (never a wrong effect): the extended set's friction-only log at 500 Hz (m1). Its friction fit is
    # chaotic too and leaves 427 floor units (its Stribeck velocity stopped at the bound 0). Judged at the horizon,
    # a backlash beside it passed every test of an addition (measured from the standard screen's start: held-out
    # 427 -> 266, BIC 1.63e6 -> 3.0e5), because the joint fit moved the Stribeck velocity to 0.027. Friction alone
    # refitted from the pair's values reaches 31 floor units (BIC 1.5e5, measured), so against it (the
    # likelihood-ratio comparison at both optima) the backlash adds nothing: friction alone
    train, test = _extended_case_logs("ind:friction/m1/500hz-multisine/s1")
    lib = ArmCandidateLibrary(None, "linear", ("friction", "backlash", "stiffness_softening", "time_delay"))
    d = diagnose(train, test, lib)
    assert d.verdict == "friction" and d.accepted == ("friction",), d.reason


@pytest.mark.slow
def test_a_duffing_softening_beside_a_torque_gain_names_both() -> None:
    # reason (issue 24, several effects; the softening law family): the extended set's pair log, where the
    # independent arm softens its first mode by the polynomial (Duffing) law 1 - a (w / w_s)^2 floored at 0.3
    # (a = 0.3, w_s = 20 mm) beside a torque gain of 0.88. The rig's saturating law (knee 1) cannot follow it:
    # its depth went to the bound 0.9, 1.49 floor units were left and the verdict was unexplained (measured with
    # this library too). With the fitted knee both must be named and nothing else, closing >= 90 %; the gain
    # within 2 % (it scales every torque; measured 0.8800) and the fitted law's stiffness loss within 5 % of the
    # truth's at 5-20 mm, the logs' deflections (at most 21.7 mm; measured within 0.5 %)
    from experiments.gap_independent_extended import extended_cases

    name = "ind:pair:stiffness_softening+torque_gain/m0+m0/200hz-chirp/s1"
    case = next(c for c in extended_cases() if c.name == name)
    train, test, _ = independent_logs(case.effect, case.params, case.seed)
    lib = ArmCandidateLibrary(None, "linear", ("stiffness_softening", "torque_gain", "payload_mismatch",
                                               "second_mode"))
    d = diagnose(train, test, lib, GapConfig(screen_top=1))
    assert set(d.accepted) == {"stiffness_softening", "torque_gain"}, d.reason
    assert d.steps[-1].closure >= 0.9
    assert d.answer is not None
    p = {k.split(".")[1]: v["value"] for k, v in d.answer.parameters.items()}
    assert p["gain"] == pytest.approx(0.88, rel=0.02)
    for w in (0.005, 0.010, 0.015, 0.020):
        q = (w / p["w_ref"]) ** (2 * p["shape"])
        loss = p["epsilon"] * q / (1 + q ** p["knee"]) ** (1 / p["knee"])
        assert loss == pytest.approx(0.3 * (w / 0.02) ** 2, rel=0.05)


class _NoNeutralLibrary(ArmCandidateLibrary):
    """The arm's library without its neutral values (the complement share as before the own-side rule)."""

    def neutral_value(self, effect: str) -> float | None:
        return None


@pytest.mark.extended
def test_a_torque_gain_beside_friction_is_named_across_its_neutral_value() -> None:
    # reason (issue 24, pairs): the extended set's torque gain 1.12 + friction log. Alone the gain fits below 1
    # (less torque mimics friction) and closes much of the base gap, while beside friction it fits above 1: judged
    # against that single fit it is a substitute (share 0.063 with the whole library, measured), judged against its
    # single fit on its own side of neutral (gain >= 1: closes nothing alone) a second cause. Both must be named
    # and nothing else, the gain within 5 % (it trades against friction's levels; measured 1.146, 2.3 % off); the
    # same logs and library without neutral values name friction alone (the gain's share cap, 0.064 with the whole
    # library, is below complement_share: it is not even fitted, measured)
    train, test = _extended_case_logs("ind:pair:torque_gain+friction/m1+m0/200hz-chirp/s1")
    effects = ("friction", "torque_gain", "cable_spring", "sensor_scale")
    cfg = GapConfig(screen_top=1)
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", effects), cfg)
    assert set(d.accepted) == {"friction", "torque_gain"} and d.verdict == "friction", d.reason
    assert d.answer is not None
    assert d.answer.parameters["torque_gain.gain"]["value"] == pytest.approx(1.12, rel=0.05)
    old = diagnose(train, test, _NoNeutralLibrary(None, "linear", effects), cfg)
    assert old.accepted == ("friction",), old.reason
