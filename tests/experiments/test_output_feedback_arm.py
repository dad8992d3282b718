"""smpc study output-feedback on the arm: the virtual rig's sensor chain, the design's V, seeded runs, the JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from experiments.output_feedback_arm import (
    ARM_SCENARIOS,
    ArmRigScenario,
    arm_filter,
    arm_measurement_cov,
    arm_model,
    arm_rig,
    arm_run_noise,
    simulate_arm_run,
)
from experiments.output_feedback_study import OFStudyConfig, build_controllers
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError

#: one ADC step of the rig in SI units, from the calibrations (REFERENCE.md section 1) and 20 V / 2^16
HUB_STEP = 68.1027 * 20.0 / 2**16 * math.pi / 180.0   # rad
GAUGE_STEP = 7.506 * 20.0 / 2**16 * 1e-3              # m


class _LinearOnEstimate:
    """u = K xhat: a controller whose loop can be written out."""

    Ts = 0.02

    def __init__(self, K):
        self.K = np.asarray(K, dtype=float)

    def reset(self):
        return None

    def step(self, x, ref=None):
        return StepResult(self.K @ x, SolverStatus.OPTIMAL, 0.0, None, None, {})


K_TEST = 0.5 * np.array([[-0.642, 0.537, -0.206, -0.0373]])  # half chapter 6's K_LQ: within the drive's limit from -20 deg


def test_design_V_is_the_noise_plus_one_adc_steps_uniform_variance():
    sc = ARM_SCENARIOS["arm_rig"]
    V = arm_measurement_cov(sc)
    # reason: the closed form sigma^2 + q^2/12 from the calibration constants (independent of the Sensor class)
    np.testing.assert_allclose(np.diag(V), [1.7e-3**2 + HUB_STEP**2 / 12, 0.5e-3**2 + GAUGE_STEP**2 / 12], rtol=1e-12)
    np.testing.assert_allclose(np.diag(arm_measurement_cov(sc.replace(quantize=False))), [1.7e-3**2, 0.5e-3**2],
                               rtol=1e-12)


def test_the_rig_quantises_and_its_quantisation_error_has_variance_q2_over_12():
    sc = ARM_SCENARIOS["arm_rig"].replace(hub_noise_std=0.0, gauge_noise_std=0.0)
    rig = arm_rig(sc)
    rng = np.random.default_rng(5)
    err = []
    for th in rng.uniform(-0.5, 0.5, 4000):  # true hub angles [rad] spread over many ADC steps
        rig.reset(np.array([th, 0.0, 0.0, 0.0]), rng)
        y = rig.measure()
        volts = (math.degrees(y[0]) + 109.0188) / 68.1027  # the potentiometer's calibration inverted
        # reason: a quantised reading is an ADC code: (V + 10) / lsb is an integer up to round-off
        assert abs((volts + 10.0) / (20.0 / 2**16) - round((volts + 10.0) / (20.0 / 2**16))) < 1e-6
        err.append(y[0] - rig.outputs()[0])
    err = np.asarray(err)
    assert np.max(np.abs(err)) <= 0.5 * HUB_STEP * (1 + 1e-9)
    # reason: uniform on [-q/2, q/2]: variance q^2/12, relative standard error sqrt(0.8/4000) = 1.4 %, 5 of them
    assert abs(err.var() / (HUB_STEP**2 / 12) - 1) < 0.07
    # with the noise on, the readings stay on the grid and are not the true outputs
    rig = arm_rig(ARM_SCENARIOS["arm_rig"])
    rig.reset(np.array([-0.3, 0.0, 0.0, 0.0]), np.random.default_rng(1))
    y = rig.measure()
    codes = (math.degrees(y[0]) + 109.0188) / 68.1027 / (20.0 / 2**16)
    assert abs(codes - round(codes)) < 1e-6 and abs(y[0] + 0.3) > 0


def test_rig_without_delay_follows_the_design_model_and_the_delay_changes_the_loop():
    sc = ARM_SCENARIOS["arm_rig_no_delay"]
    noise = arm_run_noise(sc, "gaussian", 0.2, 0, 0)
    out = simulate_arm_run({"certainty_equivalent_smpc": _LinearOnEstimate(K_TEST)}, sc, noise)
    sysd = arm_model(sc)
    x, u = out["certainty_equivalent_smpc_x"], out["certainty_equivalent_smpc_u"]
    assert np.max(np.abs(u)) < 0.9 * 0.214461  # the drive's limit tau_max never reached: the rig is linear here
    pred = x[:-1] @ sysd.A.T + (u[:, 0] + noise["w"])[:, None] * sysd.B[:, 0]
    # reason: rig (its own ZOH of the continuous model) and design model (ArmModel.discrete): round-off apart
    np.testing.assert_allclose(x[1:], pred, rtol=0, atol=1e-9)
    delayed = simulate_arm_run({"certainty_equivalent_smpc": _LinearOnEstimate(K_TEST)}, ARM_SCENARIOS["arm_rig"],
                               noise)
    assert np.max(np.abs(delayed["certainty_equivalent_smpc_x"][1:] - x[1:])) > 1e-6  # 3 ms delay: another loop


def test_runs_are_reproducible_with_the_seed_and_differ_between_runs():
    sc = ARM_SCENARIOS["arm_rig"].replace(duration_s=0.4)
    ctrl = {"certainty_equivalent_smpc": _LinearOnEstimate(K_TEST)}
    a = simulate_arm_run(ctrl, sc, arm_run_noise(sc, "two_point", 0.2, 7, 3))
    b = simulate_arm_run(ctrl, sc, arm_run_noise(sc, "two_point", 0.2, 7, 3))
    c = simulate_arm_run(ctrl, sc, arm_run_noise(sc, "two_point", 0.2, 7, 4))
    assert all(np.array_equal(a[k], b[k]) for k in a if not k.endswith("_t"))
    assert not np.array_equal(a["certainty_equivalent_smpc_y"], c["certainty_equivalent_smpc_y"])


def test_run_noise_has_the_designs_covariances():
    sc = ARM_SCENARIOS["arm_rig"]
    P = arm_filter(sc).gains.P_prior
    draws = [arm_run_noise(sc, "uniform", 0.2, 0, r) for r in range(2000)]
    w = np.concatenate([d["w"] for d in draws])  # 150000 draws
    e0 = np.stack([d["e0"] for d in draws])
    # reason: sample variances of the uniform law (kurtosis 1.8): relative s.e. sqrt(0.8/n), 0.23 % on w, 2 % on e0
    assert abs(w.var() / sc.W - 1) < 0.012
    np.testing.assert_allclose(np.diag(np.cov(e0.T)) / np.diag(P), 1.0, atol=0.1)


def test_every_controller_is_built_for_the_arm_and_steps():
    cfg = OFStudyConfig(scenario="arm_rig", runs=1, probability=0.2)
    ctrls = build_controllers(cfg)
    assert set(ctrls) == set(cfg.controllers)
    assert np.allclose(ctrls["output_feedback_smpc"].V, arm_measurement_cov(cfg.arm))
    x0 = cfg.arm.x0
    for c in ctrls.values():
        c.reset()
        assert np.all(np.isfinite(np.asarray(c.step(x0).u)))


def test_bad_scenario_fields_are_named():
    with pytest.raises(ValidationError) as err:
        ArmRigScenario(delay_s=0.05)
    assert err.value.field == "delay_s"
    with pytest.raises(ValidationError) as err:
        ArmRigScenario(velocity_bound=0.0)
    assert err.value.field == "velocity_bound"
    with pytest.raises(ValidationError) as err:
        OFStudyConfig(scenario="arm_rig").plant  # noqa: B018 - the segway's parameters of an arm scenario
    assert err.value.field == "scenario"


def test_cli_arm_scenario_writes_the_interface_json(tmp_path):
    from smpc_cli import main

    out = tmp_path / "of"
    args = ["study", "output-feedback", "--runs", "2", "--seed", "3", "--scenario", "arm_rig", "--out", str(out),
            "--quiet"]
    assert main(args + ["--json", str(tmp_path / "a.json")]) == 0
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["design_p"] == 0.2 and doc["runs"] == 2 and doc["config"]["scenario"] == "arm_rig"
    assert doc["config"]["plant"]["delay_in_design_model"] is False and doc["config"]["plant"]["quantize"] is True
    names = list(doc["controllers"])
    assert len(names) == 6
    assert any("output_feedback" in c for c in names) and any("certainty_equivalent" in c for c in names)
    steps = doc["config"]["plant"]["steps"]
    for entry in doc["controllers"].values():
        assert {"holds_p", "worst_violation", "per_constraint", "cost", "solve_time_ms", "exit_code_counts"} <= set(entry)
        assert set(entry["worst_violation"]) == {"p_hat", "ci_low", "ci_high", "constraint", "step"}
        assert set(entry["solve_time_ms"]) == {"median", "p99"}
        assert sum(entry["exit_code_counts"].values()) == 2 * steps
        assert len(entry["per_constraint"]) == 10  # chi1, chi2, chi4, tau and chi3, two sides each
    assert main(args + ["--json", str(tmp_path / "b.json")]) == 0  # the same seed: the same study
    again = json.loads((tmp_path / "b.json").read_text())
    for c, entry in doc["controllers"].items():
        assert entry["per_constraint"] == again["controllers"][c]["per_constraint"]
        assert entry["cost"] == again["controllers"][c]["cost"]
        assert entry["exit_code_counts"] == again["controllers"][c]["exit_code_counts"]
