"""``smpc gap diagnose`` end to end on tiny logs (through a parser built with ``register``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from experiments.gap_benchmark import ExperimentConfig, make_experiment
from smpc_cli.gap import register
from plants.flexible_arm.effects import make_effect
from plants.flexible_arm.logs import RigLog, write_log
from smpc.errors import ValidationError


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="smpc")
    sub = ap.add_subparsers(dest="command")
    register(sub)
    return ap


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """1.5 s logs of a rig whose drive gives 10 % less torque (torque_gain 0.9)."""
    d = tmp_path_factory.mktemp("gaplogs")
    cfg = ExperimentConfig(duration_s=1.5)
    eff = [make_effect("torque_gain", gain=0.9)]
    out = {}
    for shape, seed in (("steps_chirp", 1), ("free_decay", 2), ("multisine", 3)):
        out[shape] = write_log(d / f"{shape}.csv", make_experiment(shape, eff, seed, cfg))
    return out


def test_diagnose_names_torque_gain_and_writes_json_and_report(logs: dict[str, Path], tmp_path: Path) -> None:
    # reason: the logs' only unmodelled effect is a 0.9 torque gain; with two candidates the verdict must be
    # torque_gain, its fit within 5 % of 0.9, and the held-out gap must shrink by >= 60 % (the target).
    out = tmp_path / "gap.json"
    rep = tmp_path / "report"
    args = _parser().parse_args(["gap", "diagnose", str(logs["steps_chirp"]), str(logs["free_decay"]),
                                 "--test", str(logs["multisine"]), "--base", "linear",
                                 "--candidates", "torque_gain,sensor_offset", "--json", str(out), "--report", str(rep)])
    assert args.func(args) == 0
    doc = json.loads(out.read_text())
    for key in ("metric", "gap_before", "verdict", "ranking", "accepted", "localization"):
        assert key in doc
    assert set(doc["localization"]) >= {"channels", "bands", "windows", "regimes"}
    assert doc["verdict"] == "torque_gain"
    assert doc["accepted"][0] == "torque_gain"
    top = doc["ranking"][0]
    assert top["effect"] == "torque_gain"
    assert top["params"]["torque_gain.gain"] == pytest.approx(0.9, rel=0.05)
    assert top["shrink"] == pytest.approx(1 - top["gap_after"] / doc["gap_before"], abs=1e-12)
    assert top["shrink"] >= 0.6
    assert (rep / "report.md").is_file() and (rep / "ranking.png").is_file()
    # issue 24: the noise model and its source, the detectable excess per channel, seconds per stage
    assert doc["noise"]["source"] in ("difference", "residual_windows") and set(doc["noise"]["channels"]) == {"theta", "w_tip"}
    assert set(doc["detectable"]) == {"theta", "w_tip"} and all(x >= 0.15 for x in doc["detectable"].values())
    assert doc["seconds"]["total"] >= doc["seconds"]["candidates"] > 0
    assert (rep / "noise.png").is_file()


def _rest_log(path: Path, seed: int) -> Path:
    """2 s at rest on the rig's sensors: the voltage noise (2 mV on each, as ExperimentConfig) through the sensors'
    scales (68.1 deg/V, 7.5 mm/V) and the 16-bit converter's steps (20 V / 2^16)."""
    rng = np.random.default_rng(seed)
    K = 1000
    lsb = 20.0 / 2 ** 16
    v = np.round(2e-3 * rng.standard_normal((K, 2)) / lsb) * lsb
    return write_log(path, RigLog(np.arange(K) * 0.002, np.zeros(K), np.radians(68.1027 * v[:, 0]),
                                  7.506e-3 * v[:, 1]))


def test_noise_log_is_the_source_and_the_verdict_holds(logs: dict[str, Path], tmp_path: Path) -> None:
    # reason (issue 24): a log at rest given with --noise-log is the noise model's source (the JSON says so) and
    # the torque-gain verdict stands; the rest log is white, so its fitted orders are 0 and its sds within 10 % of
    # the sensors' (2 mV: 0.00238 rad, 15.0 um; 1000 samples: the sd's sd is 2 %)
    out = tmp_path / "gap.json"
    rest = _rest_log(tmp_path / "rest.csv", 9)
    args = _parser().parse_args(["gap", "diagnose", str(logs["steps_chirp"]), str(logs["free_decay"]),
                                 "--test", str(logs["multisine"]), "--candidates", "torque_gain,sensor_offset",
                                 "--noise-log", str(rest), "--json", str(out)])
    assert args.func(args) == 0
    doc = json.loads(out.read_text())
    assert doc["verdict"] == "torque_gain"
    assert doc["noise"]["source"] == "noise_log" and "rest" in doc["noise"]["detail"]
    ch = doc["noise"]["channels"]
    assert ch["theta"]["order"] == 0 and ch["theta"]["std"] == pytest.approx(np.radians(68.1027 * 2e-3), rel=0.1)
    assert ch["w_tip"]["order"] == 0 and ch["w_tip"]["std"] == pytest.approx(7.506e-3 * 2e-3, rel=0.1)
    bad = _parser().parse_args(["gap", "diagnose", str(logs["steps_chirp"]), "--test", str(logs["multisine"]),
                                "--noise-log", str(logs["steps_chirp"])])
    with pytest.raises(ValidationError, match="^--noise-log"):
        bad.func(bad)


def test_held_out_log_must_differ_from_training(logs: dict[str, Path]) -> None:
    # reason: never evaluate on the training experiment; the error names the option
    args = _parser().parse_args(["gap", "diagnose", str(logs["steps_chirp"]), "--test", str(logs["steps_chirp"])])
    with pytest.raises(ValidationError, match="^--test"):
        args.func(args)


def test_benchmark_command_is_registered() -> None:
    # reason: the group has both commands with their options
    args = _parser().parse_args(["gap", "benchmark", "--quick", "--workers", "1"])
    assert args.quick is True and args.workers == 1 and callable(args.func)


def test_benchmark_store_resumes_without_recomputing(tmp_path: Path) -> None:
    # reason: finished cases are stored atomically and never recomputed under the same configuration; a case
    # file from another configuration (different digest) is recomputed
    from experiments.gap_benchmark import BenchmarkCase, run_benchmark
    from smpc.gap import GapConfig

    cfg = ExperimentConfig(duration_s=1.0)
    gcfg = GapConfig(screen_top=1, max_nfev=5)
    lib = ("sensor_offset", "torque_gain")
    cases = [BenchmarkCase("sensor_offset/m1/s1", "sensor_offset", {"theta": 0.0, "w_tip": -1.5e-3}, 2001, lib,
                           "sensor_offset", "effect"),
             BenchmarkCase("none/s1", None, {}, 500, lib, "none", "none")]
    first = run_benchmark(cases, cfg, gcfg, store=tmp_path)
    assert first["resumed"] == 0
    assert sorted(p.name for p in tmp_path.glob("*.json")) == ["none__s1.json", "sensor_offset__m1__s1.json"]
    second = run_benchmark(cases, cfg, gcfg, store=tmp_path)
    assert second["resumed"] == 2
    assert [r["verdict"] for r in second["cases"]] == [r["verdict"] for r in first["cases"]]
    assert second["cases"][0]["gap_before"] == first["cases"][0]["gap_before"]
    # another configuration: nothing reused
    third = run_benchmark(cases[1:], ExperimentConfig(duration_s=1.0, w_noise_V=3e-3), gcfg, store=tmp_path)
    assert third["resumed"] == 0


def test_benchmark_set_and_case_selection_options() -> None:
    # reason (issue 24): --set extended belongs to the independent generator and takes no --quick / --effects (its
    # cases are picked with --cases); the default set stays the default, and forward selection's --screen-top 1;
    # the errors name the option
    args = _parser().parse_args(["gap", "benchmark", "--generator", "independent", "--set", "extended",
                                 "--cases", "ind:pair:*"])
    assert args.set == "extended" and args.cases == "ind:pair:*"
    assert _parser().parse_args(["gap", "benchmark"]).set == "default"
    assert _parser().parse_args(["gap", "benchmark"]).screen_top == 1  # the saved figures' setting
    assert _parser().parse_args(["gap", "benchmark", "--screen-top", "3"]).screen_top == 3
    assert _parser().parse_args(["gap", "benchmark", "--draws", "2,3"]).draws == "2,3"
    for argv, flag in ((["--screen-top", "0"], "^--screen-top"), (["--set", "extended"], "^--set"), (["--generator", "independent", "--set", "extended", "--quick"],
                                                          "^--quick"),
                       (["--generator", "independent", "--cases", "no-such-case*"], "^--cases"),
                       (["--generator", "independent", "--draws", "2"], "^--draws"),
                       (["--generator", "independent", "--set", "extended", "--draws", "2,x"], "^--draws"),
                       (["--generator", "independent", "--set", "extended", "--draws", "0"], "^--draws")):
        args = _parser().parse_args(["gap", "benchmark", *argv])
        with pytest.raises(ValidationError, match=flag):
            args.func(args)
