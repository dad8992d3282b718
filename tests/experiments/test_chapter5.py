"""Chapter 5 reproduction on a reduced configuration (the full run is `smpc figs chapter5`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments.chapter5 import Chapter5Config
from paper_figs.chapter5 import make_chapter5

METRIC_KEYS = {"settling_time_s", "overshoot_deg", "peak_abs_deflection_mm", "peak_abs_torque_nm",
               "violation_fraction_samples", "violation_fraction_intersample"}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ch5")
    cfg = Chapter5Config(duration_s=2.5, comparisons=(1, 2), sampling_times=(0.03, 0.015), pd=False,
                         sensitivities=("kalman_applied_input",))
    doc = make_chapter5(out, out / "results.json", cfg, progress=False)
    return out, doc


def test_files_and_json_interface(small_run: tuple[Path, dict]) -> None:
    out, doc = small_run
    for f in ("chapter5.md", "comparison1.png", "comparison2.png", "sampling_study.png", "sampling_study_zoom.png", "results.json"):
        assert (out / f).stat().st_size > 0, f
    on_disk = json.loads((out / "results.json").read_text())
    assert set(on_disk["comparisons"]) == {"1", "2"}
    for c in ("1", "2"):
        for ctrl in ("lqr", "mpc"):
            assert METRIC_KEYS <= set(on_disk["comparisons"][c][ctrl])
    assert set(on_disk["sampling_study"]) == {"0.03", "0.015"}
    assert on_disk["config"]["duration_s"] == 2.5 and "numpy" in on_disk["versions"]


def test_comparison1_mpc_equals_lqr(small_run: tuple[Path, dict]) -> None:
    """Unconstrained MPC with S = P is the LQR (5.3)-(5.5): trajectories identical to 1e-8."""
    assert small_run[1]["comparison1_max_abs_diff"] < 1e-8


def test_comparison2_mpc_limits_deflection(small_run: tuple[Path, dict]) -> None:
    """The constrained MPC keeps |w(L)| well below the LQR's swing; its commands respect |tau| <= 0.214."""
    c2 = small_run[1]["comparisons"]["2"]
    assert c2["mpc"]["peak_abs_deflection_mm"] < 0.5 * c2["lqr"]["peak_abs_deflection_mm"]
    assert c2["mpc"]["peak_abs_torque_nm"] <= 0.214 + 1e-6


def test_sampling_study_intersample_violations(small_run: tuple[Path, dict]) -> None:
    """Friction off, exact model: the bound holds at the samples and is violated between them,
    less at the shorter sample time (Figure 5.15)."""
    st = small_run[1]["sampling_study"]
    assert st["0.03"]["violation_fraction_samples"] == 0.0 and st["0.015"]["violation_fraction_samples"] == 0.0
    assert st["0.03"]["violation_fraction_intersample"] > st["0.015"]["violation_fraction_intersample"] > 0.0


def test_markdown_states_the_facts(small_run: tuple[Path, dict]) -> None:
    md = (small_run[0] / "chapter5.md").read_text()
    assert "## The thesis's statements, checked on these numbers" in md
    assert "Comparison 1: unconstrained MPC" in md and "Sampling-time study" in md
    assert "## Where our numbers differ" in md
