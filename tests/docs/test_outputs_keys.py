"""The JSON reference (docs/reference/outputs.md) lists exactly the keys the code writes, where cheap to check."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

import smpc

ROOT = Path(__file__).resolve().parents[2]


def _documented(section: str) -> set[str]:
    text = (ROOT / "docs" / "reference" / "outputs.md").read_text(encoding="utf-8")
    body = text.split(f"## {section}", 1)[1].split("\n## ", 1)[0]
    line = body.split("Top-level keys:", 1)[1].split("\n\n", 1)[0]
    return set(re.findall(r"`(\w+)`", line))


def test_mc_summary_keys_are_the_documented_ones(tmp_path: Path) -> None:
    # reason: summary.json's top-level keys are an interface; a tiny study (3 runs x 5 steps of an LQR on a
    # double integrator) writes them all, and the reference page must list exactly those
    study = smpc.study_from_dict({
        "name": "keys", "runs": 3, "seed": 1, "Ts": 0.1, "steps": 5,
        "plant": {"kind": "lti", "A": [[1.0, 0.1], [0.0, 1.0]], "B": [[0.005], [0.1]], "F": [[0.005], [0.1]]},
        "initial_state": {"kind": "fixed", "mean": [1.0, 0.0]},
        "process_noise": {"kind": "gaussian", "variance": [1e-3]},
        "estimator": {"kind": "true_state"},
        "constraints": [{"name": "v", "signal": "state", "index": 1, "lower": -1.0, "upper": 1.0, "p": 0.2}],
        "controllers": [{"name": "lqr", "kind": "lqr", "params": {"Q": [1, 1], "R": [1]}}],
    })
    summary = smpc.run_study(study, tmp_path / "study", runner="serial", progress=False).summary
    assert set(summary) == _documented("`smpc mc run` / `smpc mc report`: `DIR/summary.json`")


def test_arm_info_keys_are_the_documented_ones(capsys: pytest.CaptureFixture[str]) -> None:
    # reason: `smpc arm info --json` is cheap; its top-level and per-mode keys must be the documented ones
    from smpc_cli import build_parser

    args = build_parser().parse_args(["arm", "info", "--json"])
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) == _documented("`smpc arm info --json`")
    assert set(doc["modes"][0]) == {"index", "lambda", "omega_rad_s", "frequency_hz", "phi_p_prime_0", "phi_c_L"}
    assert set(doc["params"]) == {"name", "values", "units", "provenance"}
