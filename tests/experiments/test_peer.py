"""smpc study peer: noise laws, the violation estimator against a closed form, plans that must coincide, resumption."""

import dataclasses
import json
import math

import numpy as np
import pytest
import scipy.stats

from experiments.peer_report import violation_counts
from experiments.peer_study import PeerConfig, run_noise, run_study, simulate_run, standard_noise
from experiments.peer_controllers import PeerStep, build_controllers, saturated_lqr
from plants.ampyc_linear import NOTEBOOK, segway_constraints, segway_system
from smpc.errors import ValidationError
from smpc.montecarlo.stats import clopper_pearson
from smpc.propagation import constant_gain, propagate


@pytest.mark.parametrize("law", ["gaussian", "uniform", "two_point"])
def test_standardised_laws_have_mean_zero_and_unit_variance(law):
    n = 200_000
    e = standard_noise(law, (n,), np.random.default_rng(3), q=0.1)
    # the sample mean's standard error is 1/sqrt(n) = 0.0022: 5 of them
    assert abs(e.mean()) < 5 / math.sqrt(n)
    # variance within 5 standard errors (sd of e^2 <= 3 for these laws: kurtosis of the two-point law is 7.1)
    assert abs(e.var() - 1.0) < 5 * 3 / math.sqrt(n)


def test_two_point_law_is_cantellis_extremal_law():
    e = standard_noise("two_point", (100_000,), np.random.default_rng(4), q=0.1)
    assert set(np.round(np.unique(e), 12)) == {round(3.0, 12), round(-1 / 3, 12)}  # sqrt(0.9/0.1) = 3, -sqrt(0.1/0.9)
    k = int((e > 0).sum())
    lo, hi = clopper_pearson(k, e.size, 0.999)
    assert lo <= 0.1 <= hi  # P(e = 3) = q = 0.1 = the Cantelli bound 1/(1 + 3^2)


def test_run_noise_is_seeded_per_run_and_has_covariance_W():
    cfg = PeerConfig(runs=2, laws=("uniform",))
    a, b = run_noise(cfg, "uniform", 0), run_noise(cfg, "uniform", 0)
    assert np.array_equal(a, b) and not np.array_equal(a, run_noise(cfg, "uniform", 1))
    w = np.concatenate([run_noise(cfg, "uniform", r) for r in range(400)])  # 16000 draws
    # Cov(w) = 5e-4 I: each variance within 10 % (standard error of a uniform variance: 0.9 % here)
    assert np.allclose(np.cov(w.T), NOTEBOOK.W, rtol=0, atol=0.1 * 5e-4)


class _LinearLaw:
    """u = K x, unsaturated: the closed loop stays Gaussian with the moments of (6.6)-(6.7)."""

    def __init__(self, K):
        self.K = K

    def reset(self, x0):
        return None

    def step(self, x, k):
        return PeerStep(self.K @ x, 0.0, False, False)


def test_violation_estimator_matches_the_gaussian_closed_form():
    plant = dataclasses.replace(NOTEBOOK, position_bound_deg=1.5)
    K = saturated_lqr(plant).K
    cfg = PeerConfig(runs=1500, laws=("gaussian",), plant=plant)
    runs = [simulate_run({"lqr": _LinearLaw(K)}, plant, run_noise(cfg, "gaussian", r)) for r in range(cfg.runs)]
    x = np.stack([r["lqr_x"] for r in runs])
    u = np.stack([r["lqr_u"] for r in runs])
    cons = segway_constraints(plant)
    counts, joint = violation_counts(x, u, cons)
    sysd = segway_system(plant)
    prop = propagate(sysd.A, sysd.B, sysd.F, plant.W, plant.x0, np.zeros((plant.steps, 1)),
                     constant_gain(K, plant.steps))
    b = math.radians(1.5)
    AK = sysd.A + sysd.B @ K
    for k in (15, 20, 30, 40):
        # x(k) ~ N(AK^k x0, X(k)) with X(k) of (6.7) (the gain acts on x - xbar; the mean is AK^k x0):
        # P(x1(k) > b) = 1 - Phi((b - mean)/sd) must lie in the 99.9 % Clopper-Pearson interval
        mean = (np.linalg.matrix_power(AK, k) @ plant.x0)[0]
        p_exact = scipy.stats.norm.sf((b - mean) / math.sqrt(prop.X[k, 0, 0]))
        lo, hi = clopper_pearson(int(counts[0, k - 1]), cfg.runs, 0.999)
        assert lo <= p_exact <= hi, (k, p_exact, lo, hi)
    assert 0.02 < scipy.stats.norm.sf(b / math.sqrt(prop.X[40, 0, 0])) < 0.5  # a non-trivial probability
    assert np.all(joint >= counts[:4].max(axis=0))  # "some state constraint" is at least each one


def test_tolerance_ignores_solver_accuracy_only():
    cons = segway_constraints()
    x = np.zeros((1, 2, 2))
    u = np.array([[[-5.00006]]])  # OSQP's answer on |u| <= 5 (seen in the study)
    assert violation_counts(x, u, cons, 1e-4)[0][5, 0] == 0
    assert violation_counts(x, u, cons, 0.0)[0][5, 0] == 1


def test_plans_that_must_coincide_without_noise():
    pytest.importorskip("ampyc")
    plant = dataclasses.replace(NOTEBOOK, noise_variance=0.0)
    w = np.zeros((plant.steps, 2))
    names = ("smpc_sdp", "smpc_qp", "ampyc_ct")
    out = simulate_run(build_controllers(names, plant, 0.1, plant.steps, ct_w=(1e-6, 1e-6)), plant, w)
    # W = 0: P4's covariances vanish, so the SDP SMPC is the QP's mean problem (measured 2.4e-9)
    assert np.abs(out["smpc_sdp_u"] - out["smpc_qp_u"]).max() < 1e-6
    # and ampyc's constraint tightening (LQR terminal cost, maximal invariant terminal set) is the same MPC;
    # OSQP's accuracy (eps 1e-5) and ampyc's W = 1e-6 box bound the difference (measured 1.8e-5)
    assert np.abs(out["smpc_qp_u"] - out["ampyc_ct_u"]).max() < 1e-4
    assert out["smpc_qp_u"][0, 0] == pytest.approx(-3.60666, abs=1e-5)  # the unconstrained-by-input first move
    # ampyc's PRS pair: with w = 0 the indirect-feedback error stays 0 and its terminal cost vanishes (z(N) = 0),
    # so it plans what recovery initialisation plans (measured 2.5e-5, OSQP)
    tiny = dataclasses.replace(NOTEBOOK, noise_variance=1e-10)
    out = simulate_run(build_controllers(("ampyc_prs_ri", "ampyc_prs_if"), tiny, 0.1, tiny.steps), tiny, w)
    assert np.abs(out["ampyc_prs_ri_u"] - out["ampyc_prs_if_u"]).max() < 1e-4
    assert not out["ampyc_prs_ri_fallback"].any() and not out["ampyc_prs_if_relaxed"].any()


def test_study_resumes_and_writes_its_outputs(tmp_path):
    pytest.importorskip("ampyc")
    from smpc_cli import main

    args = ["study", "peer", "--runs", "2", "--laws", "gaussian,two_point", "--controllers", "smpc_qp,ampyc_prs_ri",
            "--out", str(tmp_path), "--quiet"]
    assert main(args) == 0
    doc = json.loads((tmp_path / "peer.json").read_text())
    assert doc["simulated_now"] == 4 and doc["versions"]["ampyc"] == "0.0.3"
    r = doc["laws"]["two_point"]["controllers"]["smpc_qp"]
    assert set(r) >= {"violation", "joint_state", "holds_p", "cost", "step_time_ms", "fallback_steps", "relaxed_steps"}
    assert (tmp_path / "peer.png").stat().st_size > 10_000 and "### noise: gaussian" in (tmp_path / "peer.md").read_text()
    first = np.load(tmp_path / "runs" / "gaussian" / "run_00001.npz")["smpc_qp_u"]
    (tmp_path / "runs" / "gaussian" / "run_00001.npz").unlink()
    cfg = PeerConfig(runs=2, laws=("gaussian", "two_point"), controllers=("smpc_qp", "ampyc_prs_ri"))
    assert run_study(cfg, tmp_path, progress=False) == 1  # only the removed run is simulated again
    again = np.load(tmp_path / "runs" / "gaussian" / "run_00001.npz")["smpc_qp_u"]
    assert np.array_equal(first, again)  # same seed, same noise, same (deterministic) QP answers


def test_bad_configuration_names_the_field():
    with pytest.raises(ValidationError, match="^laws"):
        PeerConfig(laws=("cauchy",))
    with pytest.raises(ValidationError, match="^controllers"):
        build_controllers(("mystery",), NOTEBOOK, 0.1, 40)
    with pytest.raises(ValidationError, match="^probability"):
        PeerConfig(probability=1.0)


def test_velocity_scenario_binds_one_step_ahead():
    from experiments.peer_study import SCENARIOS

    plant = SCENARIOS["velocity_bound"]
    ctrl = build_controllers(("smpc_qp",), plant, 0.1, plant.steps)["smpc_qp"]
    out = simulate_run({"smpc_qp": ctrl}, plant, np.zeros((plant.steps, 2)))
    # Cantelli one step ahead: X(1) = W, back-off sqrt(5e-4) sqrt(0.9/0.1) = 3 sigma = 3.843 deg/s below 20 deg/s;
    # without noise the QP's velocity sits on it at x(2..4) (measured; x(5) = 16.12 is below it)
    v = np.rad2deg(out["smpc_qp_x"][2:5, 1])
    assert np.allclose(v, 20.0 - 3 * np.rad2deg(math.sqrt(5e-4)), rtol=0, atol=1e-6)
