"""The independent arm (the second generator of the gap benchmark): its own physics, checked against
the thesis's numbers and closed forms, and that it shares no code with the library it tests."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from experiments.independent_arm.beam import arm_constants, pinned_modes
from experiments.independent_arm.experiments import PDConfig, SensorConfig, _Sensors, make_independent_log, write_independent_log
from experiments.independent_arm.physics import Truth, arm_modes, simulate_truth
from plants.flexible_arm.logs import read_log

PKG = Path(__file__).resolve().parents[2] / "experiments" / "independent_arm"


def test_modes_reproduce_the_thesis_numbers() -> None:
    # reason: REFERENCE.md section 1 (Section 4.4): w = 45.65, 114.47 rad/s, |phi'_p(0)| = 35.84, 17.81,
    # |phi_c(L)| = 14.33, 6.88 with opposite signs; the characteristic equation here is the package's own
    m = pinned_modes(arm_constants(), 2)
    assert m.omega == pytest.approx([45.65, 114.47], rel=1e-3)
    assert m.slope0 == pytest.approx([35.84, 17.81], rel=1e-3)
    assert m.tip == pytest.approx([-14.33, -6.88], rel=1e-3)
    assert m.J == pytest.approx(0.026845, rel=1e-4)  # (3.20)


def test_no_code_shared_with_the_library() -> None:
    # reason (issue 17): the generator may use the interchange format's writer and nothing else of the project
    allowed = {"plants.flexible_arm.logs"}
    for f in PKG.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module] if isinstance(node, ast.ImportFrom) and node.module else [])
            for mod in mods:
                if mod.split(".")[0] in ("plants", "smpc", "rt", "paper_figs") or (
                        mod.startswith("experiments") and not mod.startswith("experiments.independent_arm")):
                    assert mod in allowed, f"{f.name} imports {mod}"


def test_integrator_matches_the_closed_form_under_a_constant_torque() -> None:
    # reason: independent check of the RK4 loop: under a held torque the rigid mode is tau t^2 / (2 J) and the
    # flexural mode the damped step response (s tau / w^2)(1 - e^{-z w t}(cos w_d t + z / sqrt(1 - z^2) sin w_d t))
    tau, Ts, K = 0.01, 0.005, 200
    tr = Truth()
    _, th, w = simulate_truth(tr, Ts, K, lambda k, a, b: tau, lambda a, b: (a, b), substeps=10)
    m, xi = arm_modes(tr)
    t = np.arange(K) * Ts
    om, z = m.omega[0], xi[0]
    wd = om * math.sqrt(1 - z * z)
    d = m.slope0[0] * tau / om ** 2 * (1 - np.exp(-z * om * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)))
    assert np.max(np.abs(th - (tau * t ** 2 / (2 * m.J) + m.slope0[0] * d))) <= 1e-7 * np.max(np.abs(th))
    assert np.max(np.abs(w - m.tip[0] * d)) <= 1e-7 * np.max(np.abs(w))


def test_sensor_noise_is_quantised_and_slightly_coloured() -> None:
    # reason: the converter puts every reading on its 16-bit grid, and the noise's AR(1) part (0.6 mV, pole 0.7,
    # beside 2 mV white) gives a lag-1 autocorrelation of 0.6^2 0.7 / (2^2 + 0.6^2) = 0.058 (sd of the estimate
    # at 20000 samples: 0.007)
    cfg = SensorConfig()
    s = _Sensors(cfg, np.random.default_rng(3))
    y = np.array([s(0.3, 0.004) for _ in range(20000)])
    v = (np.degrees(y[:, 0]) - cfg.pot_offset_deg) / cfg.pot_deg_per_V + cfg.v_range
    lsb = 2 * cfg.v_range / 2 ** cfg.bits
    assert np.max(np.abs(v / lsb - np.round(v / lsb))) < 1e-6
    for c in (0, 1):
        x = y[:, c] - y[:, c].mean()
        rho1 = float(x[1:] @ x[:-1] / (x @ x))
        assert rho1 == pytest.approx(0.058, abs=0.025), c


def test_gauge_nonlinearity_bends_the_amplifier_voltage() -> None:
    # reason: the independent gauge chain's laws, written out here in millimetres: a soft saturation
    # v_c tanh(v / v_c) (at 6.66 V = 50 mm, a 20 mm deflection reads 19.00 mm, -5.0 %), the same about a
    # 2 V bias at unit gain at rest (+20 mm reads 17.10 mm, -20 mm reads -21.36 mm) and a one-sided
    # sensitivity v (1 + 0.06 tanh(v / 2.66 V)) (+20 mm reads +20.91 mm, -20 mm reads -19.09 mm); the
    # hub angle is untouched. Noise off, so only the converter's half step (0.0011 mm) separates them
    from experiments.independent_arm.physics import GaugeNonlinearity

    quiet = SensorConfig(white_V=0.0, coloured_V=0.0)
    biased = GaugeNonlinearity("biased", v_c=6.66, v_b=2.0)
    for gauge, w_mm, read_mm in ((GaugeNonlinearity("compression", v_c=6.66), 20.0, 18.9971),
                                 (biased, 20.0, 17.1020), (biased, -20.0, -21.3644), (biased, 0.01, 0.01),
                                 (GaugeNonlinearity("asymmetric", kappa=0.06, v_k=2.66), 20.0, 20.9148),
                                 (GaugeNonlinearity("asymmetric", kappa=0.06, v_k=2.66), -20.0, -19.0852)):
        th, w = _Sensors(quiet, np.random.default_rng(0), gauge)(0.3, 1e-3 * w_mm)
        assert 1e3 * w == pytest.approx(read_mm, abs=0.0012), (gauge.law, w_mm)
        assert th == pytest.approx(_Sensors(quiet, np.random.default_rng(0))(0.3, 1e-3 * w_mm)[0], abs=0.0)
    with pytest.raises(ValueError, match="^law"):
        GaugeNonlinearity("cubic").volts(1.0)


def test_logs_travel_through_the_interchange_format(tmp_path: Path) -> None:
    # reason: the benchmark reads the generator's files as a user's would: 200 Hz, the closed-loop PD columns,
    # the sidecar naming the generator; the CSV is lossless
    log = make_independent_log("pd_hold_a", Truth(), 5, PDConfig(duration_s=1.0))
    back = read_log(write_independent_log(tmp_path / "a.csv", log))
    assert back.Ts == pytest.approx(0.005) and back.t.size == 200
    assert np.array_equal(back.theta, log.theta) and np.array_equal(back.u, log.u)
    assert back.metadata["generator"] == "independent" and back.metadata["shape"] == "pd_hold_a"


@pytest.mark.slow
def test_softening_of_another_law_is_named_and_reaches_the_floor() -> None:
    # reason (issue 17, class 3): the independent arm softens its first mode by an exponential law,
    # 1 - a (1 - exp(-(w/w_s)^2)) (a = 0.4, w_s = 12 mm), not the candidate family's
    # 1 - eps q / (1 + q^knee)^(1/knee), q = (w/w_ref)^(2 shape). With the rig's own law (knee 1) the candidate
    # closed 99.9 % and stopped at 1.27 x the floor (form_mismatch, 0.29 floor units left); with the fitted knee it
    # must reach the margin line (1.25 x the floor: measured 0.03 floor units left) and follow the truth's stiffness
    # loss within 10 % at 5, 10 and 15 mm (inside the logs' deflections). (The library here is the softening and
    # the torque gain, which it must beat.)
    import numpy as np

    from experiments.gap_independent import INDEPENDENT_MAGNITUDES, independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import GapConfig, diagnose

    truth = INDEPENDENT_MAGNITUDES["stiffness_softening"][1]
    assert truth == {"law": "exponential", "a": 0.4, "w_s": 0.012}
    train, test, _ = independent_logs("stiffness_softening", truth, 8001)
    assert max(float(np.nanmax(np.abs(d.y[:, 1]))) for d in train + test) > 0.015
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", ("stiffness_softening", "torque_gain")),
                 GapConfig(screen_top=1))
    assert d.verdict == "stiffness_softening"
    assert not d.form_mismatch and d.answer is not None
    assert d.remaining_excess < (1.25 - 1.0) * d.gap_floor
    p = {k.split(".")[1]: v["value"] for k, v in d.answer.parameters.items()}
    for w in (0.005, 0.010, 0.015):
        q = (w / p["w_ref"]) ** (2 * p["shape"])
        loss = p["epsilon"] * q / (1 + q ** p["knee"]) ** (1 / p["knee"])
        assert loss == pytest.approx(0.4 * (1 - np.exp(-(w / 0.012) ** 2)), rel=0.1)


def test_a_gauge_amplifier_of_another_law_is_named_with_form_mismatch() -> None:
    # reason (issue 17, class 3: the verdict's form_mismatch path, end to end): the independent arm's gauge
    # amplifier saturates about its bias (extended set, open loop at 500 Hz), the candidate is a polynomial per
    # sensor. It closes nearly all of the gap (measured 99.8 %) but cannot reach 1.25 x the floor (1.48 x), and
    # its closure holds on each held-out experiment with no parameter at a bound: the verdict is the effect with
    # form_mismatch and the remaining excess (measured 0.49 floor units), not "unexplained"
    from experiments.gap_independent import independent_logs
    from experiments.gap_independent_extended import extended_cases
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import GapConfig, diagnose

    case = next(c for c in extended_cases() if c.name == "ind:sensor_nonlinearity/m1/500hz-openloop-multisine/s1")
    train, test, _ = independent_logs(case.effect, case.params, case.seed)
    lib = ArmCandidateLibrary(None, "linear", ("sensor_nonlinearity", "sensor_scale", "torque_gain"))
    d = diagnose(train, test, lib, GapConfig(screen_top=1))
    assert d.verdict == "sensor_nonlinearity"
    assert d.form_mismatch and d.answer is not None and d.answer.form_mismatch
    # left above the margin line ((1.25 - 1) x floor units of excess), far below the gap
    assert (1.25 - 1.0) * d.gap_floor < d.remaining_excess < 2.0
    assert min(d.answer.closure_per_experiment.values()) >= 0.9


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=(
    "needle search, measured: the rattling play's cost is a needle around the truth (+-0.03 dex of inertia or "
    "+-10 % of contact frequency cost 2-3 x the truth's; at the true parameters the candidate closes 100.5 %); "
    "with starts from the physical ranges only (the grid used to hold this log's true gap and inertia) the fit "
    "ended at 73 % with scalar searches before Nelder-Mead and at 93.1 % (backlash, 0.37 deg, 1.28e-4 kg m^2) "
    "with Nelder-Mead alone on this machine; not strict, the end of a needle search may move with the BLAS: after "
    "the two-body kernel's region maps (rounding only) the same fit ends at 77.9 % (0.32 deg, 1.27e-4 kg m^2), and "
    "judged at its horizon (250 ms) at 89.1 % with a 2-4 Hz band kept; the strict test of a play behind a large "
    "inertia is test_a_chaotic_play_is_judged_at_its_predictability_horizon"))
def test_backlash_behind_a_large_reflected_inertia_is_named() -> None:
    # reason (issue 17, class 2): the independent arm's play sits behind a reflected inertia of 1.5e-4 kg m^2
    # (26 % of J0, a hundred times the motor's J_hub, which the old candidate fixed) and meets a compliant,
    # damped contact (30 N m/rad, damping ratio 0.3: 71 Hz on the shaft); here the contact is linear (its
    # progressive term pushed out to d_0 = 1e9 rad), so the question is the inertia alone (the benchmark's
    # progressive contact is a form question, measured by the benchmark). The two-body candidate must name
    # backlash with friction, the other effect acting at torque reversals, in the library, close >= 90 %
    # of the gap (the verdict rule's own level), and put the inertia within a factor 2 and the gap within 25 %
    # of the truth (the cost is rough on small scales: the fit is a multi-start one).
    from experiments.gap_independent import independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import GapConfig, diagnose

    true = {"half_gap": math.radians(0.3), "J_m": 1.5e-4, "k_c": 30.0, "zeta_c": 0.3, "d_0": 1e9}
    train, test, _ = independent_logs("backlash", true, 8101)
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", ("backlash", "friction")), GapConfig(screen_top=1))
    assert d.verdict == "backlash", d.reason
    row = next(r for r in d.ranking if r.effect == "backlash")
    assert row.closure >= 0.9
    assert 0.5 * true["J_m"] <= 10.0 ** row.params["backlash.log10_motor_inertia"] <= 2.0 * true["J_m"]
    assert row.params["backlash.half_gap"] == pytest.approx(true["half_gap"], rel=0.25)


@pytest.mark.slow
def test_a_chaotic_play_is_judged_at_its_predictability_horizon(tmp_path: Path) -> None:
    # reason (issue 17, backlash m1): the 0.8 deg play behind 3e-4 kg m^2 with a progressive contact rattles
    # chaotically; over 0.5 s segments even the generator's own model (its law, its parameters) leaves 4 of
    # 16 training segments at 400-1700 floor units, and the fitted two-body candidate closes 59 % of the
    # held-out gap (measured). The fitted model is chaotic (a 1e-3 displacement of its state reaches the floor
    # within 2 of 12 held-out segments), so it is refitted and judged, with the base, over its horizon:
    # measured 96.3 % over 125 ms with every held-out experiment >= 94.7 %, the half gap 4 % and the inertia
    # 0.06 dex from the truth. Bounds: the verdict rule's own 90 %, the gap within 25 % and the inertia
    # within a factor 2 (as for the linear-contact play above).
    from experiments.gap_independent import INDEPENDENT_MAGNITUDES, independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import diagnose

    true = INDEPENDENT_MAGNITUDES["backlash"][1]
    train, test, _ = independent_logs("backlash", true, 8003)
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", ("backlash",)))
    row = next(r for r in d.ranking if r.effect == "backlash")
    assert row.closure < 0.9  # over the standard segments it fails: what the horizon is for
    assert d.verdict == "backlash", d.reason
    hz = d.horizon
    assert hz is not None and hz["segment_s"] < 0.5 and hz["unpredictable_segments"] >= 1
    assert hz["closure_to_floor"] >= 0.9
    assert min(hz["closure_per_experiment"].values()) >= 0.8
    assert hz["params"]["backlash.half_gap"] == pytest.approx(true["half_gap"], rel=0.25)
    assert 0.5 * true["J_m"] <= 10.0 ** hz["params"]["backlash.log10_motor_inertia"] <= 2.0 * true["J_m"]
    assert d.answer is not None and d.answer.parameters["backlash.half_gap"]["value"] == hz["params"]["backlash.half_gap"]
    from smpc.gap.report import write_report

    md = write_report(d, tmp_path).read_text(encoding="utf-8")
    assert "over segments of 125 ms, the fitted model's predictability horizon" in md


@pytest.mark.slow
def test_a_predictable_nonsmooth_candidate_is_not_judged_at_a_horizon() -> None:
    # reason: the horizon is the model's own property, not a second chance: on a cogging log (outside the
    # library) the best candidate, stick/slip friction, closes 36-47 % (measured over s1-s3) and keeps a
    # displacement of 1e-3 of its state scale below 0.11 of the floor on every held-out segment; it is judged
    # on the standard segments and the verdict stays "unexplained"
    from experiments.gap_independent import OUTSIDE_LIBRARY, independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import diagnose

    train, test, _ = independent_logs("cogging", OUTSIDE_LIBRARY["cogging"], 9801)
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", ("friction",)))
    assert d.verdict == "unexplained", d.reason
    assert d.horizon is None


@pytest.mark.slow
def test_a_gauge_amplifier_saturating_about_its_bias_is_a_sensor_nonlinearity() -> None:
    # reason (issue 17, "sensor nonlinearity beside scale"): the independent arm's gauge amplifier saturates
    # softly about a 2 V bias (law "biased", not the candidate's polynomial); the gauge-only candidate must be
    # the verdict against the scale and the softening it competes with, closing >= 90 % (measured 99.6 %),
    # with the law's small-signal quadratic -tanh(0.3) = -0.29 at 50 mm recovered within 5 % (measured -0.288).
    # Its fit also closes the hub-angle excess that the base's segment states spread from the gauge (>= 90 %),
    # so that channel counts as reached.
    from experiments.gap_independent import INDEPENDENT_MAGNITUDES, independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import diagnose

    train, test, _ = independent_logs("sensor_nonlinearity", INDEPENDENT_MAGNITUDES["sensor_nonlinearity"][1], 8001)
    d = diagnose(train, test, ArmCandidateLibrary(None, "linear", ("sensor_nonlinearity", "sensor_scale",
                                                                    "stiffness_softening")))
    assert d.verdict == "sensor_nonlinearity", d.reason
    row = next(r for r in d.ranking if r.effect == "sensor_nonlinearity")
    assert row.closure >= 0.9 and not row.cannot_reach
    assert row.params["sensor_nonlinearity.w_quadratic"] == pytest.approx(-0.29, rel=0.05)
    assert all(v >= 0.9 for v in row.channel_closure.values()), row.channel_closure


@pytest.mark.slow
def test_a_potentiometer_nonlinearity_of_physical_size_leaves_no_gap() -> None:
    # reason (issue 17, "sensor nonlinearity beside scale"): a bow-shaped integral nonlinearity of the hub
    # potentiometer, A cos(pi theta / T) over its electrical travel T = 1362 deg, added to the independent
    # arm's no-effect logs. At 2 % of the travel (beyond a wire-wound pot's 0.5-1 %) it moves the readings by
    # up to 0.18 deg over the logs' 50 deg excursions, and the diagnosis stays at the floor: the verdict is
    # "none" (measured: training gap 0.988, held out 0.999, as without it). The same shape at 100 % of the travel (9 deg,
    # unphysical) lifts the training gap to 1.106 (measured), so the check can see a distortion, and a
    # nonlinearity candidate would have nothing to find on these experiments.
    import dataclasses

    from experiments.gap_independent import independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import diagnose

    train, test, _ = independent_logs(None, {}, 9500)
    T = math.radians(1362.0)

    def bowed(d, frac: float):  # noqa: ANN001, ANN202
        y = d.y.copy()
        y[:, 0] += frac * T * (np.cos(math.pi * y[:, 0] / T) - 1.0)
        return dataclasses.replace(d, y=y)

    lib = ArmCandidateLibrary(None, "linear", ("sensor_scale",))
    small = diagnose([bowed(d, 0.02) for d in train], [bowed(d, 0.02) for d in test], lib)
    assert small.verdict == "none", small.reason
    assert small.gap_before - small.gap_floor < 0.15  # below the materiality level
    large = diagnose([bowed(d, 1.0) for d in train], [bowed(d, 1.0) for d in test], lib)
    assert large.train_gap_before > 1.05


@pytest.mark.slow
def test_lugre_friction_is_named_friction_with_its_bristle_stiffness() -> None:
    # reason (issue 17, LuGre-like friction): the independent arm's LuGre friction holds the hub at rest on its
    # bristles (sigma0 = 20 N m/rad); a friction candidate without pre-sliding closed 94.9 % on this log and lost
    # to a cable spring (96.9 %), which imitates the bristles at rest, so the verdict was "unexplained". With the
    # fitted pre-sliding displacement the candidate closes 99.8 % (measured) and each held-out experiment
    # >= 99.7 %; the bristle stiffness it implies, tau_s / presliding, is 18.3 N m/rad (within 25 % of sigma0),
    # the Coulomb level 0.019 N m (Fc = 0.02, within 20 %; the narrow Stribeck peak, vs = 0.02 rad/s, is not
    # resolved by these logs). Bounds: the verdict rule's own 90 % for the closures.
    from experiments.gap_independent import INDEPENDENT_FORMS, independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import GapConfig, diagnose

    true = INDEPENDENT_FORMS["friction"]["lugre"]
    train, test, _ = independent_logs("friction", true, 8102)
    lib = ArmCandidateLibrary(None, "linear", ("friction", "cable_spring"))
    d = diagnose(train, test, lib, GapConfig(screen_top=1))
    assert d.verdict == "friction", d.reason
    row = next(r for r in d.ranking if r.effect == "friction")
    assert row.closure >= 0.9
    assert d.answer is not None and min(d.answer.closure_per_experiment.values()) >= 0.9
    fam = lib.family(("friction",))
    fr = next(e for e in fam.effect_objects(np.array([row.params[n] for n in fam.param_names])) if e.id == "friction")
    assert fr.presliding > 0
    assert fr.bristle_stiffness == pytest.approx(true["sigma0"], rel=0.25)
    assert fr.tau_c == pytest.approx(true["Fc"], rel=0.2)


def _independent_diagnosis(params: dict, seed: int, durations: dict | None = None):  # noqa: ANN202
    from experiments.gap_independent import independent_logs
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from smpc.gap import GapConfig, diagnose

    train, test, _ = independent_logs(None, params, seed, durations=durations)
    return diagnose(train, test, ArmCandidateLibrary(None, "linear"), GapConfig(screen_top=1))


@pytest.mark.slow
@pytest.mark.parametrize("phi", [0.3, 0.6, 0.9])
def test_no_effect_logs_with_first_order_coloured_hub_noise_are_none(phi: float) -> None:
    # reason (issue 24, class 1): the hub angle's noise nine tenths AR(1) at phi (6 mV beside 2 mV white, as behind
    # a filtered potentiometer amplifier), no effect: the model-free white floor reads the colour as a gap (at 0.9
    # the hub angle's excess is 3 floor units), the residual-window model of the hub angle explains it (its
    # lag-one correlation near the truth's, 0.9 phi: the white part dilutes it) and the verdict is none
    from experiments.gap_independent import NOISE_FORMS

    d = _independent_diagnosis({"sensors": dict(NOISE_FORMS[f"ar{int(round(10 * phi))}"])}, 9601)
    assert d.verdict == "none", d.reason
    th = d.noise["channels"]["theta"]
    assert d.noise["source"] in ("residual_windows", "difference")
    if d.noise["source"] == "residual_windows" and th["order"]:
        from smpc.gap.noise import ar_autocorrelation

        assert ar_autocorrelation(th["ar"], 2)[1] == pytest.approx(0.9 * phi, abs=0.15)
    assert d.detectable is not None and set(d.detectable) == {"theta", "w_tip"}


@pytest.mark.slow
def test_second_order_lowpass_hub_noise_is_none() -> None:
    # reason (issue 24): a second-order low-pass (two poles at 0.8) is no AR(1); the residual-window model's order
    # follows the data, and the no-effect verdict is none
    from experiments.gap_independent import NOISE_FORMS

    d = _independent_diagnosis({"sensors": dict(NOISE_FORMS["lowpass2"])}, 9601)
    assert d.verdict == "none", d.reason


@pytest.mark.slow
def test_mains_pickup_on_a_no_effect_log_is_never_an_effect() -> None:
    # reason (issue 24): 1.5 mV of 50 Hz hum on both channels of a no-effect log; the closed loop feeds it into the
    # torque, and a lightly damped torsional mode at 50 Hz then reproduces the gauge's hum (measured before the hum
    # was removed: torsional_mode, "348 % closure"). The right verdict is none (or unexplained), never an effect;
    # the hum is found and reported at 50 Hz (within the 0.01 Hz search grid of a bin) with the sensors' amplitudes
    # (1.5 mV x 68.1 deg/V = 1.78 mrad, x 7.506 mm/V = 11.3 um; within 15 %)
    from experiments.gap_independent import NOISE_FORMS

    d = _independent_diagnosis({"sensors": dict(NOISE_FORMS["mains"])}, 9601)
    assert d.verdict in ("none", "unexplained"), d.reason
    lines = {x["channel"]: x for x in d.noise.get("lines", [])}
    assert set(lines) == {"theta", "w_tip"}
    assert lines["theta"]["hz"] == pytest.approx(50.0, abs=0.05)
    assert all(a == pytest.approx(math.radians(68.1027 * 1.5e-3), rel=0.15) for a in lines["theta"]["amplitude"].values())
    assert all(a == pytest.approx(7.506e-3 * 1.5e-3, rel=0.15) for a in lines["w_tip"]["amplitude"].values())


@pytest.mark.slow
def test_a_tenth_of_a_second_training_log_is_inconclusive() -> None:
    # reason (issue 24, power): 0.1 s training logs (20 samples at 200 Hz, shorter than one 0.5 s shooting segment)
    # beside the usual held-out logs: no gap shows, but the training logs could not show (nor fit) several of the
    # library's effects at their smallest physical size, so the verdict is inconclusive and says which
    from experiments.gap_independent import TRAIN_SHAPES

    d = _independent_diagnosis({}, 9601, durations={s: 0.1 for s in TRAIN_SHAPES})
    assert d.verdict == "inconclusive", d.reason
    hidden = [e for e, r in d.power["effects"].items() if not r["visible"]]
    assert hidden and all(e in d.reason for e in hidden)
    assert d.power["train_detectable"]["theta"] > d.detectable["theta"]  # 40 values against 1200


def test_coloured_sensor_noise_has_its_spectrum() -> None:
    # reason: the generator's coloured part is AR(1) at phi, or two cascaded poles at phi (impulse response
    # (k + 1) phi^k, lag-one correlation 2 phi / (1 + phi^2)), both at the configured level; the sensors are read
    # at a constant position so that only the noise (quantised) is left. 40000 samples: the lag-one correlation's sd
    # is below 0.01, the sd's 1 %, so 0.03 and 5 % are 3 and 5 sd
    rng = np.random.default_rng(4)
    for order, phi, rho1 in ((1, 0.9, 0.9), (2, 0.8, 2 * 0.8 / (1 + 0.64))):
        s = _Sensors(SensorConfig(white_V=0.0, coloured_V=5e-3, phi=phi, order=order, coloured_gauge_V=5e-3), rng)
        v = np.array([s(0.0, 0.0)[1] for _ in range(40000)]) / 7.506e-3  # gauge volts
        v = v - v.mean()
        assert float(v[1:] @ v[:-1] / (v @ v)) == pytest.approx(rho1, abs=0.03)
        assert float(np.std(v)) == pytest.approx(5e-3, rel=0.05)
    # the hum alone (20 mV: the converter's 0.3 mV step then moves its rms by under 1 %)
    m = _Sensors(SensorConfig(white_V=0.0, coloured_V=0.0, mains_V=20e-3, mains_hz=50.0), rng, None, 0.005)
    v = np.array([m(0.0, 0.0)[1] for _ in range(400)]) / 7.506e-3
    assert float(np.sqrt(np.mean(v ** 2))) == pytest.approx(20e-3 / math.sqrt(2), rel=0.02)  # a sine's rms
