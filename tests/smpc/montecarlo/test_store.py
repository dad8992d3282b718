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


def test_packs_read_back_exactly_and_mix_with_run_files(tmp_path) -> None:
    """write_runs stores several runs in one pack; read_runs returns each run's arrays exactly as a
    run file would (values, dtypes, shapes, strings), in the order asked, packs and run files mixed."""
    from smpc.montecarlo.store import StudyStore

    rng = np.random.default_rng(3)

    def run(i: int, err: str = "") -> dict[str, np.ndarray]:
        return {"x": rng.normal(size=(6, 2)), "status": rng.integers(0, 5, 5).astype(np.int8),
                "failed": np.array(bool(err)), "error": np.array(err), "index": np.array(i)}

    st = StudyStore(tmp_path)
    packed = [run(i, "SolverError: boom" if i == 5 else "") for i in (4, 5, 7)]
    single = run(2)
    st.write_runs("c", packed)
    st.write_runs("c", [single])  # one run: a plain run file
    assert st.finished("c") == {2, 4, 5, 7}
    assert len(list((tmp_path / "runs" / "c").glob("pack_*.npz"))) == 1
    got = st.read_runs("c", [7, 2, 4, 5])
    for want, have in zip([packed[2], single, packed[0], packed[1]], got):
        assert set(have) == set(want)
        for k in want:
            assert have[k].shape == want[k].shape and have[k].dtype.kind == want[k].dtype.kind, k
            if want[k].dtype.kind == "U":
                assert str(have[k]) == str(want[k])
            else:
                np.testing.assert_array_equal(have[k], want[k])
    with pytest.raises(FileNotFoundError, match="run 3"):
        st.read_runs("c", [3])


def test_read_stacked_equals_stacking_the_runs(tmp_path) -> None:
    """read_stacked (the assembly's reader: each file opened once) gives what np.stack of read_runs
    gives, field by field, byte for byte and with the same dtypes: packs and run files mixed, a run
    stored both ways (the run file wins, as in read_runs), runs in two packs (the later pack wins), runs
    beyond the requested range ignored."""
    from smpc.montecarlo.store import StudyStore

    rng = np.random.default_rng(5)

    def run(i: int, err: str = "") -> dict[str, np.ndarray]:
        return {"x": rng.normal(size=(6, 2)), "status": rng.integers(0, 5, 5).astype(np.int8),
                "failed": np.array(bool(err)), "error": np.array(err), "index": np.array(i)}

    st = StudyStore(tmp_path)
    st.write_runs("c", [run(i, "SolverError: a long message" if i == 1 else "") for i in (0, 1, 2)])
    st.write_runs("c", [run(i) for i in (3, 4, 5, 6)])
    st.write_runs("c", [run(4, "RuntimeError: again")])  # run 4 also as a run file: that one wins
    st.write_runs("c", [run(i) for i in (5, 6)])  # runs 5, 6 in a second, later pack: that one wins
    st.write_runs("c", [run(7)])
    got = st.read_stacked("c", 7)  # run 7 stored but not asked for
    want_runs = st.read_runs("c", range(7))
    assert set(got) == set(want_runs[0])
    for k in got:
        want = np.stack([r[k] for r in want_runs])
        assert got[k].dtype == want.dtype and got[k].shape == want.shape, k
        assert got[k].tobytes() == want.tobytes(), k
    assert [str(e) for e in got["error"]] == ["", "SolverError: a long message", "", "", "RuntimeError: again", "", ""]
    with pytest.raises(FileNotFoundError, match="run 8"):
        st.read_stacked("c", 9)


def test_batch_runner_packs_extend_to_the_uninterrupted_results(tmp_path) -> None:
    """Half a study by the batch runner (packs; run 2 alone in its half-filled group), then extended to
    all runs (run 3 joins group 1 in a second pack): byte-identical results to one uninterrupted run."""
    pytest.importorskip("experiments.compiled_qp")
    import experiments.studies  # noqa: F401  (registers the kinds)
    from smpc.montecarlo import study_from_dict

    ctrl = [{"name": "qp", "kind": "smpc_qp_c", "params": {"N": 10}}]
    d = arm_study(runs=6, steps=30, controllers=ctrl).to_dict()
    half = study_from_dict({**d, "runs": 3})
    full = study_from_dict(d)
    run_study(half, tmp_path / "mixed", runner="batch", chunk_size=2, progress=False)
    assert list((tmp_path / "mixed" / "runs" / "qp").glob("pack_*.npz"))
    mixed = run_study(full, tmp_path / "mixed", runner="batch", chunk_size=2, progress=False)
    assert mixed.computed == {"qp": 3}
    alone = run_study(full, tmp_path / "alone", runner="batch", chunk_size=2, progress=False)
    assert mixed.results_path.read_bytes() == alone.results_path.read_bytes()
