"""Runners: JAX batched == plain loop to 1e-10; process pool and Dask give the serial results file byte for byte."""

from __future__ import annotations

import numpy as np
import pytest

from smpc.montecarlo import run_study
from tests.smpc.montecarlo.helpers import arm_study

TRAJ = ("x", "u", "x_hat", "y", "y_true")


def _load(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("estimator", ["kalman", "true_state"])
def test_jax_batched_equals_plain_loop(tmp_path, estimator: str) -> None:
    # same seeds -> same random inputs; the two implementations of LQR (+ steady-state Kalman) on the arm
    # must agree to 1e-10 (float64 in both; differences are summation-order rounding, ~1e-16)
    study = arm_study(runs=12, steps=120, estimator=estimator)
    a = run_study(study, tmp_path / "loop", runner="serial", progress=False)
    b = run_study(study, tmp_path / "jax", runner="jax", progress=False)
    assert a.runners == {"lqr": "serial"} and b.runners == {"lqr": "jax"}
    ra, rb = _load(a.results_path), _load(b.results_path)
    for k in TRAJ:
        assert ra[f"lqr/{k}"].shape == rb[f"lqr/{k}"].shape
        assert np.max(np.abs(ra[f"lqr/{k}"] - rb[f"lqr/{k}"])) <= 1e-10, k
    # the trajectories are not trivial: the hub really moves 90 degrees and the torque saturates
    assert np.ptp(ra["lqr/x"][:, :, 0]) > 1.5 and np.max(np.abs(ra["lqr/u"])) == pytest.approx(0.214)
    assert np.array_equal(ra["lqr/violated"], rb["lqr/violated"])


def test_pipelined_jax_batches_equal_one_batch_and_the_plain_loop(tmp_path) -> None:
    # 7 runs in batches of 3 (the last one padded): the engine dispatches batch g and draws batch g + 1's
    # inputs while g computes; every run must still get its own inputs and rows (plain loop to 1e-10),
    # and the new-study default batch size follows jax_chunk (recorded in study.json)
    import json

    from smpc.montecarlo.engine import JAX_CHUNK, JAX_CHUNK_MAX
    from smpc.montecarlo.runners.jax import jax_chunk

    study = arm_study(runs=7, steps=60, estimator="kalman")
    a = run_study(study, tmp_path / "loop", runner="serial", progress=False)
    b = run_study(study, tmp_path / "jax3", runner="jax", chunk_size=3, progress=False)
    ra, rb = _load(a.results_path), _load(b.results_path)
    for k in TRAJ:
        assert np.max(np.abs(ra[f"lqr/{k}"] - rb[f"lqr/{k}"])) <= 1e-10, k
    assert len({float(v) for v in rb["lqr/x"][:, -1, 0]}) == 7  # seven different runs, none repeated
    meta = json.loads((tmp_path / "jax3" / "study.json").read_text())
    assert meta["chunk_sizes"]["jax"] == 3
    assert [jax_chunk(r) for r in (7, 1024, 1025, 4000, 10**6)] == [JAX_CHUNK, 256, 257, 1000, JAX_CHUNK_MAX]


def test_process_pool_is_bit_identical_to_serial_and_records_failures(tmp_path) -> None:
    # a controller that is not a fixed law (runs in the plain loop) and fails in run 2
    ctrl = [{"name": "fail", "kind": "tests.smpc.montecarlo.helpers:failing_lqr",
             "params": {"Q": [50, 1, 1, 1], "R": [100], "u_min": -0.214, "u_max": 0.214, "fail_run": 2}}]
    study = arm_study(runs=6, steps=40, controllers=ctrl)
    s = run_study(study, tmp_path / "serial", runner="serial", progress=False)
    p = run_study(study, tmp_path / "pool", runner="process", workers=2, chunk_size=2, progress=False)
    assert s.results_path.read_bytes() == p.results_path.read_bytes()
    (f,) = p.summary["failed_runs"]["fail"]
    assert f["run"] == 2 and "RuntimeError: injected solver failure" in f["error"]
    assert all(v["n"] == 5 for v in p.summary["violation"])  # the failed run is excluded from n


def test_dask_local_cluster_matches_serial(tmp_path) -> None:
    distributed = pytest.importorskip("distributed", reason="optional dependency 'distributed' not installed")
    study = arm_study(runs=4, steps=30, controllers=[
        {"name": "w", "kind": "tests.smpc.montecarlo.helpers:failing_lqr",
         "params": {"Q": [50, 1, 1, 1], "R": [100], "fail_run": 99}}])
    s = run_study(study, tmp_path / "serial", runner="serial", progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        d = run_study(study, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert d.runners == {"w": "dask"}
    assert s.results_path.read_bytes() == d.results_path.read_bytes()


def test_adaptive_process_chunks_follow_the_run_cost() -> None:
    """The process runner's default tasks: one run first, then TASK_TARGET_S worth of runs (cheap runs
    in chunks of TASK_MAX_RUNS, minute-long runs one by one); every run handed out once, in order."""
    from smpc.montecarlo.runners import TASK_MAX_RUNS, TASK_TARGET_S
    from smpc.montecarlo.runners.pool import AdaptiveRuns

    src = AdaptiveRuns(None, {"cheap": list(range(100)), "costly": list(range(10))})  # type: ignore[arg-type]
    sizes: dict[str, list[int]] = {"cheap": [], "costly": []}
    seen: dict[str, list[int]] = {"cheap": [], "costly": []}
    per_run = {"cheap": 0.01, "costly": 60.0}
    order: list[str] = []
    while (task := src.next()) is not None:
        _, name, idx = task
        order.append(name)
        sizes[name].append(len(idx))
        seen[name] += idx
        src.observe(name, len(idx), per_run[name] * len(idx))
    assert seen == {"cheap": list(range(100)), "costly": list(range(10))}
    assert sizes["costly"] == [1] * 10
    # controllers take turns: the costly one is not left until the cheap one is done
    assert len(seen["costly"]) == 10 and order.index("costly") < 3 and order[:6].count("costly") >= 2
    assert sizes["cheap"][0] == 1 and max(sizes["cheap"]) == min(TASK_MAX_RUNS, round(TASK_TARGET_S / 0.01))


def test_a_panicking_controller_fails_its_run_only(tmp_path) -> None:
    """A BaseException (as pyo3's PanicException, which ``except Exception`` misses) in run 1 is
    recorded as that run's failure, with the step and the full traceback; the other runs finish, the
    summary counts the failed run, the intervals are on the finished runs, the report lists it."""
    from smpc.montecarlo.report import make_report
    from smpc.montecarlo.store import StudyStore

    ctrl = [{"name": "fail", "kind": "tests.smpc.montecarlo.helpers:failing_lqr",
             "params": {"Q": [50, 1, 1, 1], "R": [100], "u_min": -0.214, "u_max": 0.214, "fail_run": 1, "panic": True}}]
    study = arm_study(runs=4, steps=30, controllers=ctrl)
    out = run_study(study, tmp_path / "s", runner="serial", progress=False)
    (f,) = out.summary["failed_runs"]["fail"]
    assert f["run"] == 1 and "FakePanic: injected panic" in f["error"] and "(step 5;" in f["error"]
    assert out.summary["solver_faults"]["fail"] == {"runs_finished": 3, "runs_failed": 1, "solver_errors": 0,
                                                     "steps_with_solver_errors": 0, "retries": 0}
    assert all(v["n"] == 3 for v in out.summary["violation"])
    run1 = StudyStore(tmp_path / "s").read_run("fail", 1)
    assert "FakePanic" in str(run1["traceback"]) and "helpers.py" in str(run1["traceback"])
    text = make_report(tmp_path / "s").read_text()
    assert "FakePanic" in text and "runs failed" in text


def test_runners_are_looked_up_in_the_table(tmp_path, monkeypatch) -> None:
    # every entry satisfies the Runner interface under its own name; a runner added to the table (one
    # class, one entry) is what run_study(runner=NAME) calls, with the runs it must store: here a serial
    # runner that records its calls gives the serial results file byte for byte; one that accepts no
    # controller is refused with its requirement, naming the field
    from smpc.errors import ValidationError
    from smpc.montecarlo.runners import RUNNER_TABLE, Runner
    from smpc.montecarlo.runners.serial import SerialRunner

    assert list(RUNNER_TABLE) == ["serial", "jax", "batch", "process", "dask"]
    assert all(isinstance(r, Runner) and r.name == k for k, r in RUNNER_TABLE.items())
    calls = []

    class Recording(SerialRunner):
        name = "recording"

        def run(self, ctx, todo) -> None:  # noqa: ANN001
            calls.append({k: list(v) for k, v in todo.items()})
            super().run(ctx, todo)

    class Picky(SerialRunner):
        name = "picky"
        requirement = "is not wanted here"

        def accepts(self, loop) -> bool:  # noqa: ANN001
            return False

    monkeypatch.setitem(RUNNER_TABLE, "recording", Recording())
    monkeypatch.setitem(RUNNER_TABLE, "picky", Picky())
    study = arm_study(runs=3, steps=30)
    s = run_study(study, tmp_path / "serial", runner="serial", progress=False)
    r = run_study(study, tmp_path / "rec", runner="recording", progress=False)
    assert calls == [{"lqr": [0, 1, 2]}] and r.runners == {"lqr": "recording"}
    assert s.results_path.read_bytes() == r.results_path.read_bytes()
    with pytest.raises(ValidationError, match="runner: controller 'lqr' is not wanted here"):
        run_study(study, tmp_path / "picky", runner="picky", progress=False)
