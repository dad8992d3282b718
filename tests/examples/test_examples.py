"""The gallery in ``examples/``: each script runs at its small size, prints what it found and saves its figure.

Each example runs in a fresh interpreter (as a user runs it) with ``SMPC_EXAMPLE_SIZE=small`` and
``SMPC_EXAMPLE_OUT`` pointing at a temporary folder; the numbers it prints are checked against what
the example claims, each with its reason.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
SCRIPTS = sorted(p.name for p in EXAMPLES.glob("plot_*.py"))


def run_example(name: str, out: Path) -> str:
    env = {**os.environ, "SMPC_EXAMPLE_SIZE": "small", "SMPC_EXAMPLE_OUT": str(out), "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, str(EXAMPLES / name)], cwd=EXAMPLES, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_the_gallery_has_the_five_examples_each_short_with_a_title() -> None:
    # the list; each <= 60 lines and opening with the docstring sphinx-gallery turns into its page
    assert SCRIPTS == ["plot_compiled_qp_rig.py", "plot_exit_codes.py", "plot_gap_diagnosis.py",
                       "plot_own_system.py", "plot_violation_study.py"]
    for name in SCRIPTS:
        text = (EXAMPLES / name).read_text()
        assert len(text.splitlines()) <= 60, name
        doc = ast.get_docstring(ast.parse(text))
        assert doc and re.match(r"[^\n]+\n=+\n", doc), name


def test_own_system_uses_only_the_public_api(tmp_path: Path) -> None:
    # reason: the example promises "public API only": it may import nothing of smpc but the package itself
    tree = ast.parse((EXAMPLES / "plot_own_system.py").read_text())
    mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert {m for m in mods if m and m.split(".")[0] in ("smpc", "plants", "experiments", "rt")} == {"smpc"}
    text = run_example("plot_own_system.py", tmp_path)
    codes = [int(c) for c in re.search(r"exit codes of Algorithm 1: \[([\d, ]+)\]", text).group(1).split(",")]
    # reason: 30 samples at the small size, each with an exit code of Algorithm 1; the start at 1.5 m from the
    # origin is feasible for the full P4 (measured: all 30 exit 0), so at most a few relax
    assert sum(codes) == 30 and codes[0] >= 25
    vmax = float(re.search(r"largest velocity: ([\d.]+)", text).group(1))
    assert vmax < 0.6  # reason: the seeded run stays inside the velocity bound (measured 0.368)
    assert (tmp_path / "own_system.png").stat().st_size > 1000


def test_violation_study_separates_the_controllers(tmp_path: Path) -> None:
    text = run_example("plot_violation_study.py", tmp_path)
    got = {(c, k): float(v) for c, k, v in re.findall(r"\('(\w+)', '(\w+)'\): ([\d.]+)", text)}
    # reasons: over 40 runs the LQR (constraint ignored) leaves the velocity bound in most runs (measured 0.6),
    # the nominal MPC rides its hard bound and so leaves it about half the time (0.5), the tightened SMPC keeps
    # even the any-step probability below the per-step design p = 0.2 (0.025); the force is saturated (0)
    assert got[("lqr", "velocity")] > 0.4 and got[("nominal_mpc", "velocity")] > 0.3
    assert got[("smpc_qp", "velocity")] < 0.2
    assert all(got[(c, "force")] == 0.0 for c in ("lqr", "nominal_mpc", "smpc_qp"))
    assert (tmp_path / "violation_study.png").stat().st_size > 1000


def test_exit_codes_relax_more_under_the_aggressive_design(tmp_path: Path) -> None:
    text = run_example("plot_exit_codes.py", tmp_path)
    counts = [[int(c) for c in m.split(",")] for m in re.findall(r"exit code counts \[([\d, ]+)\]", text)]
    # reason: one run of 25 steps per design; the aggressive tuning with 4x the noise relaxes more steps
    # (measured 13 of 25 against 2 of 25), and exit code 6 (u(t) unconstrained) never occurs, as in the thesis
    assert [sum(c) for c in counts] == [25, 25]
    assert sum(counts[1][1:]) > sum(counts[0][1:]) + 5
    assert counts[0][6] == 0 and counts[1][6] == 0
    assert (tmp_path / "exit_codes.png").stat().st_size > 1000


def test_compiled_qp_drives_the_rig_server(tmp_path: Path) -> None:
    text = run_example("plot_compiled_qp_rig.py", tmp_path)
    steps = int(re.search(r"'steps': (\d+)", text).group(1))
    # reason: 1 s at Ts = 20 ms is 50 steps, every one answered by the compiled QP (no primary), none by the
    # safety supervisor
    assert steps == 50
    assert int(re.search(r"'fallback_steps': (\d+)", text).group(1)) == 50
    assert int(re.search(r"'safe_steps': (\d+)", text).group(1)) == 0
    assert (tmp_path / "compiled_qp_rig.png").stat().st_size > 1000


def test_gap_diagnosis_names_the_torque_gain(tmp_path: Path) -> None:
    text = run_example("plot_gap_diagnosis.py", tmp_path)
    # reason: the shipped logs' only unmodelled effect is a 0.9 torque gain; the fit must bring the held-out
    # gap down to about the noise floor (measured 3.79e3 -> 0.967, floor 0.992)
    assert re.search(r"^verdict: torque_gain ", text, re.M)
    before, after, floor = map(float, re.search(r"gap ([\d.e+]+) -> ([\d.e+]+) \(noise floor ([\d.e+]+)\)", text).groups())
    assert before > 100 * floor and after < 1.25 * floor
    assert (tmp_path / "gap_diagnosis.png").stat().st_size > 1000


def test_shipped_gap_logs_are_what_the_generator_writes(tmp_path: Path) -> None:
    # reason: the logs are data the example depends on; regenerating them (seeded) must give the same bytes
    sys.path.insert(0, str(EXAMPLES / "data"))
    try:
        from make_gap_logs import write_logs
    finally:
        sys.path.remove(str(EXAMPLES / "data"))
    for p in write_logs(tmp_path):
        assert p.read_bytes() == (EXAMPLES / "data" / p.name).read_bytes(), p.name
        sidecar = p.with_suffix(".json")
        assert sidecar.read_bytes() == (EXAMPLES / "data" / sidecar.name).read_bytes(), sidecar.name
