"""experiments.chapter6_options: the exit-code evidence behind the flagship's terminal / first-stage default."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from experiments.chapter6 import Chapter6Config
from experiments.chapter6_options import VARIANTS, evidence_markdown, exit_histograms, run_options


def _run(codes: list[int], peak_deg: float, nominal_peak_deg: float, failed: bool = False) -> dict[str, np.ndarray]:
    K = len(codes)
    x = np.zeros((K + 1, 4))
    x[3, 0] = math.radians(peak_deg)
    xn = np.zeros((K + 1, 4))
    xn[4, 0] = math.radians(nominal_peak_deg)
    x[2, 1] = 0.003  # one step beyond |chi2| <= 0.0021
    return {"smpc_exit": np.array(codes), "smpc_u": np.full((K, 1), 0.1), "smpc_x": x, "nominal_x": xn,
            "smpc_solve_s": np.full(K, 0.002), "smpc_failed": np.array(failed)}


def test_histograms_count_codes_overshoot_and_the_faithfulness_rule() -> None:
    """Hand-made runs with known answers: counts per code, a failed run left out and counted, the
    overshoot comparison with the nominal MPC run by run, and the rule 'codes 0 and >= 1, never 6'."""
    runs = [_run([0, 0, 1, 3], 2.0, 5.0), _run([1, 1, 0, 4], 8.0, 5.0), _run([6, 6, 6, 6], 1.0, 1.0, failed=True)]
    h = exit_histograms(runs)
    assert h["runs"] == 2 and h["runs_failed"] == 1 and h["steps"] == 8
    assert h["counts"] == {"0": 3, "1": 3, "2": 0, "3": 1, "4": 1, "5": 0, "6": 0, "failed": 0}
    assert h["faithful"] is True
    assert h["mean_overshoot_deg"] == pytest.approx(5.0, abs=1e-9)  # (2 + 8) / 2
    assert h["nominal_mean_overshoot_deg"] == pytest.approx(5.0, abs=1e-9)
    assert h["runs_overshoot_less_than_nominal"] == 1  # 2 < 5 but not 8 < 5
    lo, hi = h["overshoot_less_share_ci95"]
    assert 0.0 < lo < 0.5 < hi < 1.0  # Clopper-Pearson for 1 of 2
    assert h["chi2_violation_fraction"] == pytest.approx(2 / 8, abs=1e-12)  # one step of 4 per run
    assert not exit_histograms([_run([1, 1, 2, 3], 0.0, 1.0)])["faithful"]  # no code 0
    assert not exit_histograms([_run([0, 1, 6, 3], 0.0, 1.0)])["faithful"]  # a code 6


def test_run_options_on_a_short_manoeuvre_resumes_and_tabulates(tmp_path: Path) -> None:
    """Two variants, 2 realisations of 0.3 s: the document carries each configuration, the counts add up
    to the steps, a second call reads the stored runs (the same document) and the table has a row per
    variant."""
    base = dataclasses.replace(Chapter6Config(), duration_s=0.3)
    variants = {k: VARIANTS[k] for k in ("facet_linearised", "mean_linearised")}
    doc = run_options(2, 5, tmp_path, base=base, variants=variants, workers=1, progress=False)
    again = run_options(2, 5, tmp_path, base=base, variants=variants, workers=1, progress=False)
    for name, v in doc["variants"].items():
        assert v["config"]["terminal_form"] == variants[name]["terminal_form"]
        assert v["runs"] == 2 and v["steps"] == 2 * base.steps
        assert sum(v["counts"].values()) == v["steps"]
        assert again["variants"][name]["counts"] == v["counts"]
    table = [line for line in evidence_markdown(doc) if line.startswith("| ") and "_linearised" in line]
    assert len(table) == 2
