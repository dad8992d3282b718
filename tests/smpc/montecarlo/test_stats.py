"""Estimators: Clopper-Pearson against its beta-quantile closed form; coverage of the violation estimator
on open-loop noise with analytic tail probabilities; bootstrap intervals."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from smpc.montecarlo import bootstrap_mean, clopper_pearson, run_study, study_from_dict
from smpc.montecarlo.stats import exit_code_histogram


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (17, 250), (1, 1), (0, 1000), (999, 1000)])
@pytest.mark.parametrize("conf", [0.9, 0.95, 0.99])
def test_clopper_pearson_equals_scipys_root_search(k: int, n: int, conf: float) -> None:
    # the implementation takes the beta quantiles [Beta(a/2; k, n-k+1), Beta(1-a/2; k+1, n-k)]
    # (Clopper & Pearson 1934); the reference finds the same bounds by root search on the binomial
    # tails (scipy's binomtest exact interval), an independent computation
    lo, hi = clopper_pearson(k, n, conf)
    ref = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=conf, method="exact")
    assert lo == pytest.approx(ref.low, abs=1e-10)
    assert hi == pytest.approx(ref.high, abs=1e-10)


def _open_loop(noise: dict, constraint: dict, runs: int, steps: int, seed: int) -> dict:
    """x_{k+1} = w_k (A = 0, B = 0 with u = 0): every step is an independent draw, n = runs per step."""
    return study_from_dict({
        "name": "open_loop", "runs": runs, "seed": seed, "Ts": 1.0, "steps": steps,
        "plant": {"kind": "lti", "A": [[0.0]], "B": [[0.0]], "F": [[1.0]], "C": [[1.0]]},
        "initial_state": {"kind": "fixed", "mean": [0.0]},
        "process_noise": noise,
        "estimator": {"kind": "true_state"},
        "constraints": [dict(name="c", signal="state", index=0, p=0.5, **constraint)],
        "controllers": [{"name": "zero", "kind": "constant", "params": {"u": [0.0]}}],
    })


CASES = [
    # noise, constraint, analytic violation probability (reference)
    ({"kind": "gaussian", "std": [1.0]}, {"upper": 1.0}, 1.0 - scipy.stats.norm.cdf(1.0)),
    ({"kind": "gaussian", "std": [1.0]}, {"lower": -2.0, "upper": 2.0}, 2.0 * scipy.stats.norm.cdf(-2.0)),
    ({"kind": "uniform", "bound": [1.0]}, {"upper": 0.5}, 0.25),
    ({"kind": "truncated_gaussian", "std": [1.0], "bound": [1.5]}, {"upper": 1.0},
     (scipy.stats.norm.cdf(1.5) - scipy.stats.norm.cdf(1.0)) / (2 * scipy.stats.norm.cdf(1.5) - 1)),
]


@pytest.mark.parametrize("noise,constraint,p_true", CASES)
def test_violation_interval_covers_true_probability_at_nominal_rate(tmp_path, noise, constraint, p_true) -> None:
    # 400 independent small studies (the time steps; x_{k+1} = w_k is i.i.d.) of 40 runs each:
    # the fraction whose 95 % exact interval contains p_true must be >= 0.95 minus a one-sided 99 %
    # binomial tolerance 2.33 sqrt(0.95 * 0.05 / 400) = 0.025 (Clopper-Pearson is conservative).
    steps, runs = 400, 40
    out = run_study(_open_loop(noise, constraint, runs, steps, seed=7), tmp_path, progress=False)
    steps_est = out.summary["violation_per_step"]
    assert len(steps_est) == steps and all(e["n"] == runs for e in steps_est)
    covered = np.mean([e["ci_low"] <= p_true <= e["ci_high"] for e in steps_est])
    assert covered >= 0.95 - 2.33 * math.sqrt(0.95 * 0.05 / steps), covered
    # and the pooled estimate agrees with p_true to 4 binomial standard errors
    pooled = np.mean([e["p_hat"] for e in steps_est])
    assert abs(pooled - p_true) <= 4 * math.sqrt(p_true * (1 - p_true) / (steps * runs))
    # overall ("some step violated") = 1 - (1 - p)^K, essentially 1 here
    (ov,) = out.summary["violation"]
    assert ov["p_hat"] == pytest.approx(1 - (1 - p_true) ** steps, abs=1e-6)


def test_flag_only_when_interval_above_design() -> None:
    from smpc.montecarlo import estimate_violation

    above = estimate_violation("c", "x", 0.1, 30, 100)   # CI about [0.21, 0.40], all above 0.1
    inside = estimate_violation("c", "x", 0.3, 30, 100)  # 0.3 inside the interval
    assert above.above_design and above.ci_low > 0.1
    assert not inside.above_design and inside.ci_low <= 0.3 <= inside.ci_high


def test_bootstrap_interval_matches_normal_theory() -> None:
    # reference: for n = 400 N(2, 1) draws the 95 % interval of the mean has half-width ~ 1.96 / sqrt(400) = 0.098
    x = np.random.default_rng(3).normal(2.0, 1.0, 400)
    b = bootstrap_mean(x, seed=1)
    assert b.mean == pytest.approx(float(np.mean(x)), abs=1e-12)
    assert b.ci_low < b.mean < b.ci_high
    assert (b.ci_high - b.ci_low) / 2 == pytest.approx(1.96 * np.std(x, ddof=1) / 20.0, rel=0.15)
    assert bootstrap_mean(x, seed=1) == b  # seeded: reproducible


def test_exit_code_histogram_counts() -> None:
    codes = np.array([[0, 0, 2, -1, 7], [6, 1, 1, 3, 7]])
    h = exit_code_histogram(codes, np.array([True, False]))
    # the second run is excluded; code 7 (no level solved, fallback law) is its own outcome "failed"
    assert h == {"0": 2, "1": 0, "2": 1, "3": 0, "4": 0, "5": 0, "6": 0, "failed": 1}
    assert exit_code_histogram(np.full((2, 3), -1)) is None  # controllers without exit codes report none
