"""The ``smpc`` command line: help texts, ``arm info`` as table and JSON, error reporting."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from smpc_cli import main


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "smpc_cli", *args], capture_output=True, text=True)


def test_help_lists_subcommands() -> None:
    r = run("--help")
    assert r.returncode == 0 and "arm" in r.stdout
    r = run("arm", "--help")
    assert r.returncode == 0 and "info" in r.stdout
    r = run("arm", "info", "--help")
    assert r.returncode == 0 and "--params" in r.stdout and "--modes" in r.stdout and "--json" in r.stdout


def test_arm_info_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["arm", "info", "--json", "--modes", "3"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["params"]["name"] == "default"
    assert info["J"] == pytest.approx(0.026845, rel=1e-4)
    assert info["J_with_offsets"] == pytest.approx(0.0493, rel=5e-3)
    assert [m["omega_rad_s"] for m in info["modes"]] == pytest.approx([45.65, 114.47, 266.47], rel=5e-3)
    assert info["modes"][0]["phi_p_prime_0"] == pytest.approx(35.84, rel=5e-3)
    assert info["modes"][0]["phi_c_L"] == pytest.approx(-14.33, rel=5e-3)
    assert abs(info["clamped_hub"]["frequency_hz"] - 1.2) <= 0.1
    assert info["versions"]["numpy"] != "not installed"


def test_arm_info_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["arm", "info", "--params", "table_4_11", "--modes", "1"]) == 0
    out = capsys.readouterr().out
    assert "Parameter set: table_4_11" in out and "Clamped hub" in out and "30.54" in out


def test_arm_info_bad_file_names_the_field(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text('base = "default"\nMp = -1\n')
    r = run("arm", "info", "--params", str(f))
    assert r.returncode == 2
    assert "Mp: must be >= 0" in r.stderr and "Traceback" not in r.stderr
    r = run("arm", "info", "--params", "no_such_set")
    assert r.returncode == 2 and "unknown parameter set" in r.stderr


def test_experiments_imports_neither_paper_figs_nor_the_cli_package() -> None:
    # reason: paper_figs draws the studies of experiments, so an import the other way (even a lazy one inside a
    # function) is a cycle; the parser composing both lives in smpc_cli, above them (issue 18, "the house")
    import ast

    root = Path(__file__).resolve().parents[2] / "experiments"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            offenders += [f"{path.name}:{node.lineno} {n}" for n in names
                          if n.split(".")[0] in {"paper_figs", "smpc_cli"}]
    assert len(list(root.rglob("*.py"))) >= 20 and offenders == []
