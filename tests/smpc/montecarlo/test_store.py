"""Resumable store: SIGKILL in the middle then resume == uninterrupted (byte for byte); failures recorded;
deterministic NPZ; another study in the same directory refused; more runs extend a study."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.montecarlo import run_study, write_npz
from tests.smpc.montecarlo.helpers import arm_study

ROOT = Path(__file__).resolve().parents[3]

SLOW = [{"name": "slow", "kind": "tests.smpc.montecarlo.helpers:slow_lqr",
         "params": {"Q": [50, 1, 1, 1], "R": [100], "u_min": -0.214, "u_max": 0.214, "sleep_s": 0.05}}]


def test_resume_after_sigkill_is_bit_identical(tmp_path) -> None:
    runs = 40
    study = arm_study(runs=runs, steps=40, controllers=SLOW)
    (tmp_path / "study.json").write_text(json.dumps(study.to_dict()))
    killed = tmp_path / "killed"
    code = ("import json, sys; from smpc.montecarlo import study_from_dict, run_study; "
            f"s = study_from_dict(json.load(open({str(tmp_path / 'study.json')!r}))); "
            f"run_study(s, {str(killed)!r}, runner='serial', progress=False)")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT)
    run_dir = killed / "runs" / "slow"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if run_dir.is_dir() and len(list(run_dir.glob("run_*.npz"))) >= 5:
            break
        if proc.poll() is not None:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    stored = len(list(run_dir.glob("run_*.npz")))
    assert 5 <= stored < runs, f"the kill must land mid-study (stored {stored} of {runs})"
    assert not (killed / "results.npz").exists()
    resumed = run_study(study, killed, runner="serial", progress=False)
    assert resumed.computed == {"slow": runs - stored}  # finished runs are not recomputed
    fresh = run_study(study, tmp_path / "fresh", runner="serial", progress=False)
    assert resumed.results_path.read_bytes() == fresh.results_path.read_bytes()


def test_failing_run_is_recorded_and_study_completes(tmp_path) -> None:
    ctrl = [{"name": "f", "kind": "tests.smpc.montecarlo.helpers:failing_lqr",
             "params": {"Q": [50, 1, 1, 1], "R": [100], "fail_run": 1}}]
    out = run_study(arm_study(runs=4, steps=20, controllers=ctrl), tmp_path, progress=False)
    with np.load(out.results_path, allow_pickle=False) as z:
        failed, status, names, err = z["f/failed"], z["f/status"], list(z["status_names"]), z["f/error"]
        x = z["f/x"]
    assert failed.tolist() == [False, True, False, False]
    assert "injected solver failure" in str(err[1]) and "step 5" in str(err[1])
    # steps 0..4 completed, the rest is marked failed with NaN states
    assert [names[s] for s in status[1, :5]] == ["not_applicable"] * 5
    assert all(names[s] == "failed" for s in status[1, 5:]) and np.all(np.isnan(x[1, 6:]))
    assert out.summary["failed_runs"]["f"][0]["run"] == 1
    assert all(v["n"] == 3 for v in out.summary["violation"])


def test_npz_writer_is_deterministic_and_loadable(tmp_path) -> None:
    data = {"b/x": np.arange(6.0).reshape(2, 3), "a": np.array("text"), "c": np.array([True, False])}
    write_npz(tmp_path / "1.npz", data)
    time.sleep(1.1)  # zip timestamps have 2 s resolution; the writer fixes them
    write_npz(tmp_path / "2.npz", dict(reversed(list(data.items()))))
    assert (tmp_path / "1.npz").read_bytes() == (tmp_path / "2.npz").read_bytes()
    with np.load(tmp_path / "1.npz", allow_pickle=False) as z:
        assert np.array_equal(z["b/x"], data["b/x"]) and str(z["a"]) == "text"


def test_other_study_refused_and_more_runs_extend(tmp_path) -> None:
    s = arm_study(runs=3, steps=20)
    a = run_study(s, tmp_path, progress=False)
    with pytest.raises(ValidationError) as e:
        run_study(arm_study(runs=3, steps=21), tmp_path, progress=False)
    assert e.value.field == "out"
    b = run_study(s.with_runs(5), tmp_path, progress=False)
    assert b.computed == {"lqr": 2}  # only the two new runs
    with np.load(a.results_path) as z5, np.load(run_study(s.with_runs(5), tmp_path / "fresh", progress=False).results_path) as f5:
        assert np.array_equal(z5["lqr/x"], f5["lqr/x"])
