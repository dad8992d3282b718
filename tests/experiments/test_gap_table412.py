"""Table 4.12 analysis: the numbers against hand computation, and the tests' power on a constructed table."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from experiments.gap_table412 import TABLE_4_12, analyse_table_4_12, write_table_4_12


def test_table_4_12_gap_is_significant_and_no_static_distortion_fits() -> None:
    r = analyse_table_4_12()
    # reason: z = (model - measured) / SD by hand for the 20 deg row: (18.84 - 10.49) / 0.2545
    assert r["z"][0] == pytest.approx((18.84 - 10.49) / 0.2545, rel=1e-12)
    assert r["gap_significant"] and min(r["z"]) > 10
    # reason: weighted LS of measured = c model has the closed form sum(w x y) / sum(w x^2)
    w = [1 / s ** 2 for s in TABLE_4_12["measured_sd_deg"]]
    x, y = TABLE_4_12["model_deg"], TABLE_4_12["measured_mean_deg"]
    c = sum(wi * xi * yi for wi, xi, yi in zip(w, x, y)) / sum(wi * xi * xi for wi, xi in zip(w, x))
    assert r["scale"]["c"] == pytest.approx(c, rel=1e-12)
    assert r["scale"]["p_value"] < 1e-10 and r["offset"]["p_value"] < 1e-10
    assert r["ratio_measured_model"][2] > r["ratio_measured_model"][0] and r["ratio_measured_model"][2] > r["ratio_measured_model"][4]


def test_a_pure_scale_error_is_accepted_by_the_scale_test() -> None:
    # reason: the test must be able to pass: a table whose measurements are exactly 0.8 x model fits c = 0.8 with
    # chi2 = 0 (p = 1), while the offset model still fails
    t = dict(TABLE_4_12)
    t["measured_mean_deg"] = tuple(0.8 * m for m in TABLE_4_12["model_deg"])
    r = analyse_table_4_12(t)
    assert r["scale"]["c"] == pytest.approx(0.8, rel=1e-12) and r["scale"]["chi2"] == pytest.approx(0.0, abs=1e-18)
    assert r["scale"]["p_value"] == pytest.approx(1.0)
    assert r["offset"]["p_value"] < 1e-6


def test_written_page(tmp_path: Path) -> None:
    md = write_table_4_12(tmp_path)
    text = md.read_text()
    assert "What it cannot" in text and (tmp_path / "table412.json").is_file()
    assert not math.isnan(float(text.split("| 20 | 18.84 | 10.49 |")[1].split("|")[2]))
