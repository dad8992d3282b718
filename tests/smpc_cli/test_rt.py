"""``smpc rt bench`` and ``smpc rt run`` through the argparse register function (:mod:`smpc_cli.rt`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from plants.flexible_arm.logs import read_log
from rt.build import BuildConfig, build_bundle


def _parser() -> argparse.ArgumentParser:
    from smpc_cli.rt import register

    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command"))
    return p


def test_cli_bench_50_states(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """50 states, 1 repeat: the JSON has the required keys; ours, daqp and piqp agree with the certified
    reference to 1e-7 and with each other's exit codes; osqp (first order, polished, eps 1e-7) to 1e-5."""
    out = tmp_path / "bench.json"
    args = _parser().parse_args(["rt", "bench", "--states", "50", "--repeats", "1", "--native-solves", "2000",
                                 "--closed-loop-runs", "2", "--closed-loop-steps", "60", "--json", str(out), "--quiet"])
    assert args.func(args) == 0
    res = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == res
    for name in ("ours", "daqp", "piqp", "osqp"):
        assert {"median_us", "p99_us", "max_abs_err"} <= set(res[name]), name
    assert res["reference"]["certified"] + res["reference"]["piqp_fallbacks"] == 50
    for name in ("ours", "daqp", "piqp"):
        r = res[name]
        assert 0 < r["median_us"] <= r["p99_us"], (name, r)
        assert 0 < r["interleaved"]["median_us"] <= r["interleaved"]["p99_us"], (name, r)
        assert r["max_abs_err"] <= 1e-7 and r["exit_code_mismatches"] == 0, (name, r)
    if res["osqp"]["median_us"] is None:  # the optional qp extra is not installed
        assert "not installed" in res["osqp"]["skipped"]
    else:
        assert res["osqp"]["max_abs_err"] <= 1e-5, res["osqp"]
    nat = res["ours"]["native"]
    assert nat["solves"] == 2000 and nat["states"] == 50 and 0 < nat["median_us"] <= nat["p99_us"]
    # each state's fastest of its 40 solves: no slower than the median over all solves
    assert 0 < nat["state_median_us"] <= nat["state_p99_us"] and nat["state_median_us"] <= nat["median_us"]
    assert set(res["ours"]["exit_codes"]) <= {"3", "4"}  # the arm's ladder: levels 0 and 1 never feasible
    # closed loop: the same certified-reference agreement along the manoeuvre, warm and cold alike
    cl = res["closed_loop"]
    assert cl["config"]["states"] == 120
    for name in ("ours", "ours_cold", "daqp", "piqp"):
        r = cl[name]
        assert 0 < r["median_us"] <= r["p99_us"], (name, r)
        assert r["max_abs_err"] <= 1e-7 and r["exit_code_mismatches"] == 0, (name, r)
    # the first sample of each run is a cold start, later ones are warm: fewer iterations in total
    assert cl["ours"]["mean_iterations"] < cl["ours_cold"]["mean_iterations"], cl
    assert cl["ours"]["native"]["warm_seq"] == 60 and cl["ours"]["native"]["states"] == 120


def test_cli_run_inprocess_python_and_compiled_fallback(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """0.5 s in-process runs: Python fallback, then the compiled one from a --bundle; summaries and logs."""
    p = _parser()
    log = tmp_path / "py" / "run.csv"
    args = p.parse_args(["rt", "run", "--fallback", "python", "--duration", "0.5", "--log", str(log),
                         "--json", str(tmp_path / "py.json")])
    assert args.func(args) == 0
    s = json.loads(capsys.readouterr().out)
    assert s == json.loads((tmp_path / "py.json").read_text())
    assert s["steps"] == 25 and s["fallback_steps"] == 25 and s["primary_steps"] == 0 and s["safe_steps"] == 0
    assert s["primary_worker"] == "none" and s["stop_reason"] == "duration" and s["budget"] == pytest.approx(0.012)
    assert {"median", "p99", "max"} <= set(s["wake_late_us"]) and s["log"] == str(log)
    rl = read_log(log)
    assert len(rl) == 25 and np.max(np.abs(rl.u)) <= 0.124 + 1e-12
    bundle = tmp_path / "bundle"
    build_bundle(BuildConfig(), bundle, compile=False)
    args = p.parse_args(["rt", "run", "--fallback", "c", "--bundle", str(bundle), "--duration", "0.4"])
    assert args.func(args) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["steps"] == 20 and s["fallback_steps"] == 20 and s["log"] is None
    # refusals name the field, in the one error style of smpc (exit status 2): a bundle with the Python
    # fallback, a Ts the bundle was not built for
    from smpc_cli import main

    assert main(["rt", "run", "--fallback", "python", "--bundle", str(bundle), "--duration", "0.1"]) == 2
    assert capsys.readouterr().err.startswith("smpc: error: bundle: ")
    assert main(["rt", "run", "--bundle", str(bundle), "--Ts", "0.01", "--duration", "0.1"]) == 2
    assert capsys.readouterr().err.startswith("smpc: error: Ts: ")


@pytest.mark.slow
def test_cli_run_with_the_sdp_primary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--primary sdp: the chapter 6 SDP SMPC (structured solver) in the process worker for 1 s. Whether a
    sample is answered by the primary or the fallback depends on the machine's load (timings are the
    benchmarks' business: experiments/benchmarks/hil_loopback.py); what must hold on any machine is the
    accounting: every step acted by exactly one of primary / fallback, none by the safe mode, the child
    alive, every sample handed to the primary either answered, late or skipped because it was busy."""
    args = _parser().parse_args(["rt", "run", "--primary", "sdp", "--fallback", "python", "--duration", "1.0"])
    assert args.func(args) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["primary_worker"] == "process" and s["steps"] == 50 and not s["primary_died"]
    assert s["primary_steps"] + s["fallback_steps"] == 50 and s["safe_steps"] == 0
    assert s["primary_steps"] + s["primary_late"] + s["primary_busy"] >= 1  # the primary was asked
    assert s["primary_steps"] <= s["primary_solves"]  # an answer that acted is a finished solve
