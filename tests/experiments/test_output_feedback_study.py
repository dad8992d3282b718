"""smpc study output-feedback: seeded draws of the design's covariances, the loop's filter, the summary, the CLI's JSON."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from experiments.output_feedback_study import (
    OFStudyConfig,
    design_filter,
    run_noise,
    simulate_run,
    summarise_controller,
)
from smpc import clopper_pearson
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError


@pytest.mark.parametrize("law", ["gaussian", "two_point"])
def test_run_noise_is_seeded_per_run_with_the_designs_covariances(law):
    cfg = OFStudyConfig(law=law, runs=2, probability=0.1)  # two-point at q = 0.1: the heaviest tail used
    P = design_filter(cfg).gains.P_prior
    a, b = run_noise(cfg, 0, P), run_noise(cfg, 0, P)
    assert all(np.array_equal(a[k], b[k]) for k in a) and not np.array_equal(a["w"], run_noise(cfg, 1, P)["w"])
    draws = [run_noise(cfg, r, P) for r in range(3000)]
    w = np.concatenate([d["w"] for d in draws])  # 45000 draws
    v = np.concatenate([d["v"] for d in draws]).ravel()
    e0 = np.stack([d["e0"] for d in draws])  # 3000 draws
    # reason: sample variances; relative standard error sqrt((kurtosis - 1)/n) <= sqrt(6/3000) = 4.5 % for the
    # two-point law at q = 0.1 (kurtosis 7.1), so 5 of them on e0 (3000 draws) and 1.2 % x 5 on w, v (45000)
    np.testing.assert_allclose(np.cov(w.T), cfg.plant.W, rtol=0, atol=0.06 * cfg.plant.W[0, 0])
    assert abs(v.var() / cfg.V[0, 0] - 1) < 0.06
    np.testing.assert_allclose(np.cov(e0.T), P, rtol=0, atol=0.23 * np.max(np.abs(P)))


class _LinearOnEstimate:
    """u = K xhat, no constraints: the loop then is linear, and the filter recursion can be written out."""

    def __init__(self, K):
        self.K = np.asarray(K)

    def reset(self):
        return None

    def step(self, x, ref=None):
        return StepResult(self.K @ x, SolverStatus.OPTIMAL, 0.0, None, None, {})


def test_loop_runs_the_current_form_filter_on_the_true_plant():
    cfg = OFStudyConfig(runs=1, controllers=("certainty_equivalent_smpc",))
    kf = design_filter(cfg)
    noise = run_noise(cfg, 0, kf.gains.P_prior)
    K = np.array([[-2.0, -1.0]])
    out = simulate_run({"certainty_equivalent_smpc": _LinearOnEstimate(K)}, cfg, noise, functools.partial(design_filter, cfg))
    A, B, C, L = kf.system.A, kf.system.B, kf.system.C, kf.gains.L
    x, prior = cfg.plant.x0.copy(), cfg.plant.x0 - noise["e0"]
    for k in range(cfg.plant.steps):  # written out: correct, control on the estimate, plant, predict
        xh = prior + L @ (C @ x + noise["v"][k] - C @ prior)
        u = K @ xh
        # reason: the same operations in another order of evaluation: round-off only
        np.testing.assert_allclose(out["certainty_equivalent_smpc_xhat"][k], xh, rtol=1e-12, atol=1e-14)
        x = A @ x + B @ u + noise["w"][k]
        prior = A @ xh + B @ u
    np.testing.assert_allclose(out["certainty_equivalent_smpc_x"][-1], x, rtol=1e-12, atol=1e-14)


def test_summary_counts_bonferroni_intervals_and_holds_p():
    cfg = OFStudyConfig(runs=200, probability=0.1)
    T, n = cfg.plant.steps, 200
    x = np.zeros((n, T + 1, 2))
    u = np.zeros((n, T, 1))
    bound = math.radians(cfg.plant.velocity_bound_deg)
    x[:40, 3, 1] = 1.01 * bound  # 40 of 200 runs violate "velocity upper" at step 3: p_hat 0.2
    x[:10, 5, 0] = -1.01 * math.radians(cfg.plant.position_bound_deg)  # 10 violate "position lower" at step 5
    s = summarise_controller(cfg, x, u, np.full(n * T, 1e-3), np.zeros(n * T, dtype=np.int64))
    w = s["worst_violation"]
    assert (w["constraint"], w["step"], w["p_hat"]) == ("velocity upper", 3, 0.2)
    m = 6 * T  # six constraints, T steps each
    assert s["family_size"] == m and s["interval_level"] == pytest.approx(1 - 0.05 / m)
    assert (w["ci_low"], w["ci_high"]) == clopper_pearson(40, n, 1 - 0.05 / m)
    assert s["per_constraint"]["position lower"]["p_hat"] == 0.05 and s["per_constraint"]["position lower"]["step"] == 5
    # 40/200 against p = 0.1: the corrected lower bound clopper_pearson(40, 200, 1 - 0.05/90)[0] = 0.117 > 0.1
    assert w["ci_low"] > 0.1 and not s["holds_p"]
    assert s["exit_code_counts"] == {"0": n * T} and s["solve_time_ms"]["median"] == pytest.approx(1.0)


def test_two_point_kick_probability_defaults_to_p():
    cfg = OFStudyConfig(law="two_point", probability=0.2)
    P = design_filter(cfg).gains.P_prior
    e = np.concatenate([run_noise(cfg, r, P)["v"].ravel() for r in range(400)]) / math.sqrt(cfg.V[0, 0])
    # reason: the standardised law takes two values, the kick sqrt((1 - q)/q) = 2 with probability q = p = 0.2
    assert set(np.round(np.unique(e), 9)) == {2.0, -0.5}
    lo, hi = clopper_pearson(int((e > 0).sum()), e.size, 0.999)
    assert lo <= 0.2 <= hi
    assert OFStudyConfig(law="two_point", probability=0.2, two_point_q=0.18).q == 0.18


def test_bad_configuration_names_the_field():
    for kwargs, field in ((dict(scenario="nope"), "scenario"), (dict(law="cauchy"), "law"),
                          (dict(two_point_q=0.0), "two_point_q"),
                          (dict(controllers=("mine",)), "controllers"), (dict(probability=1.5), "probability")):
        with pytest.raises(ValidationError) as err:
            OFStudyConfig(**kwargs)
        assert err.value.field == field


def test_cli_writes_the_interface_json(tmp_path):
    from smpc_cli import main

    out = tmp_path / "of"
    assert main(["study", "output-feedback", "--runs", "2", "--seed", "3", "--scenario", "velocity_bound",
                 "--out", str(out), "--json", str(tmp_path / "of.json"), "--quiet"]) == 0
    doc = json.loads((tmp_path / "of.json").read_text())
    assert doc["design_p"] == 0.2 and doc["runs"] == 2
    names = list(doc["controllers"])
    assert any("output_feedback" in c for c in names) and any("certainty_equivalent" in c for c in names)
    for entry in doc["controllers"].values():
        assert {"holds_p", "worst_violation", "per_constraint", "cost", "solve_time_ms", "exit_code_counts"} <= set(entry)
        assert set(entry["worst_violation"]) == {"p_hat", "ci_low", "ci_high", "constraint", "step"}
        assert set(entry["solve_time_ms"]) == {"median", "p99"}
        assert sum(entry["exit_code_counts"].values()) == 2 * doc["config"]["plant"]["steps"]
    assert (out / "output_feedback.md").is_file() and (out / "output_feedback.png").is_file()
