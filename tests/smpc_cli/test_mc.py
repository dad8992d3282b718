"""``smpc mc``: parsed through a parser built with argparse + smpc_cli.mc.register."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from smpc_cli.mc import register
from smpc.errors import ValidationError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="smpc")
    sub = p.add_subparsers(dest="command")
    sub.required = True
    register(sub)
    return p


def _run(*argv: str) -> int:
    args = _parser().parse_args(list(argv))
    return int(args.func(args))


def test_mc_run_writes_summary_and_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s"
    assert _run("mc", "run", "arm_nominal", "--runs", "6", "--seed", "3", "--out", str(out),
                "--set", "duration=0.6", "--quiet", "--report") == 0
    text = capsys.readouterr().out
    assert "chi2" in text and "exit codes mpc" in text
    s = json.loads((out / "summary.json").read_text())
    assert s["runs"] == 6 and s["seed"] == 3 and s["steps"] == 30  # 0.6 s / 0.02 s
    assert set(s["exit_code_counts"]) == {"lqr", "mpc"}
    assert s["exit_code_counts"]["lqr"] is None  # controllers without exit codes report none
    keys = {"controller", "constraint", "p_design", "p_hat", "ci_low", "ci_high", "n"}
    assert len(s["violation"]) == 2 * 4 and all(keys <= set(v) for v in s["violation"])
    assert len(s["violation_per_step"]) == 2 * 4 * 30 and all(keys | {"step"} <= set(v) for v in s["violation_per_step"])
    assert all(v["p_design"] == 0.6 and v["n"] == 6 for v in s["violation"])
    assert all(0.0 <= v["ci_low"] <= v["p_hat"] <= v["ci_high"] <= 1.0 for v in s["violation"])
    for f in ("results.npz", "report.md", "violation_lqr.png", "violation_mpc.png", "peaks_hist.png"):
        assert (out / f).is_file(), f
    # the same command again resumes: nothing is recomputed
    assert _run("mc", "run", "arm_nominal", "--runs", "6", "--seed", "3", "--out", str(out),
                "--set", "duration=0.6", "--quiet") == 0
    assert "computed now: 0" in capsys.readouterr().out
    assert _run("mc", "report", str(out)) == 0 and "report.md" in capsys.readouterr().out


def test_mc_errors_name_the_field(tmp_path: Path) -> None:
    with pytest.raises(ValidationError) as e:
        _run("mc", "run", "arm_lqr", "--out", str(tmp_path), "--set", "process_noise.varance=[1e-3]")
    assert e.value.field == "process_noise.varance"
    with pytest.raises(ValidationError) as e:
        _run("mc", "run", "no_such_study", "--out", str(tmp_path))
    assert e.value.field == "study"
    with pytest.raises(ValidationError) as e:
        _run("mc", "report", str(tmp_path / "empty"))
    assert e.value.field == "DIR"


def test_mc_help_and_list(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["mc", "run", "--help"])
    h = capsys.readouterr().out
    assert all(o in h for o in ("--runs", "--seed", "--out", "--scheduler", "--runner", "--workers"))
    assert _run("mc", "list") == 0
    assert "arm_lqr" in capsys.readouterr().out


def test_mc_run_runner_choices_are_the_runner_table(monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    # the choices are read from the table (one place): a runner registered there is listed in the help, in the
    # table's order after "auto", and accepted; a name not in it is refused with the list
    from smpc.montecarlo.engine import runner_names
    from smpc.montecarlo.runners import RUNNER_TABLE

    assert runner_names()[:6] == ("auto", "serial", "jax", "batch", "process", "dask")
    monkeypatch.setitem(RUNNER_TABLE, "extra", RUNNER_TABLE["serial"])
    with pytest.raises(SystemExit):
        _parser().parse_args(["mc", "run", "--help"])
    assert "{" + ",".join(runner_names()) + "}" in capsys.readouterr().out.replace("\n", "").replace(" ", "")
    assert _parser().parse_args(["mc", "run", "s", "--runner", "extra"]).runner == "extra"
    monkeypatch.delitem(RUNNER_TABLE, "extra")
    with pytest.raises(SystemExit):
        _parser().parse_args(["mc", "run", "s", "--runner", "extra"])
    assert "invalid choice: 'extra'" in capsys.readouterr().err
