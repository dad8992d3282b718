"""The compiled offline-tightened QP as a study controller, and the Monte Carlo ``batch`` runner."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import experiments.studies  # noqa: F401  (registers the controller kinds smpc_qp, smpc_qp_c)
from experiments.chapter6 import smpc_qp_c_controller, smpc_qp_controller
from smpc.controllers import SolverStatus
from smpc.montecarlo import run_study
from tests.smpc.montecarlo.helpers import ARM_CONSTRAINTS, arm_study

PARAMS = {"Q": [50.0, 1.0, 1.0, 1.0], "R": [100.0], "W": [4e-4], "N": 20, "p_xf": 0.6}
TRAJ = ("x", "u", "x_hat", "y", "y_true")


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory):
    import os

    os.environ.setdefault("SMPC_CACHE_DIR", str(tmp_path_factory.mktemp("bundles")))
    study = arm_study(controllers=[{"name": "qp", "kind": "smpc_qp_c", "params": PARAMS}])
    from smpc.montecarlo.engine import build_plant, resolve_study

    model = build_plant(study, resolve_study(study).plant_target)
    return smpc_qp_controller(PARAMS, model.system, study), smpc_qp_c_controller(PARAMS, model.system, study)


def _states(n: int) -> np.ndarray:
    rng = np.random.default_rng(4)
    X = rng.normal(size=(n, 4)) * [0.8, 1e-3, 0.5, 0.03]
    X[: n // 4, 0] -= 1.3  # far from the origin: saturation and relaxed levels
    return X


def test_compiled_step_equals_python_daqp(pair) -> None:
    # reason: the exported QP is the Python controller's QP; the C dual active-set solver and DAQP solve it
    # to their tolerances, so the first moves agree within 1e-7 N m and the ladder picks the same level
    py, c = pair
    codes = set()
    for x in _states(300):
        a, b = py.step(x), c.step(x)
        assert b.exit_code == a.exit_code
        assert abs(float(b.u[0]) - float(a.u[0])) <= 1e-7
        assert b.status == (SolverStatus.OPTIMAL if a.exit_code <= 4 else SolverStatus.INFEASIBLE)
        codes.add(a.exit_code)
    assert len(codes) >= 2  # more than one ladder level is exercised


def test_batch_call_equals_per_state_calls(pair) -> None:
    # reason: smpc_solve_state_batch loops over smpc_solve_state in C: bit-identical answers
    _, c = pair
    X = _states(200)
    X[7] = np.nan  # non-finite state: the safe answer (exit 8, zero torque, status ERROR)
    ans = c.solve_batch(X)
    for i, x in enumerate(X):
        r = c._c.solve_state(x)
        assert ans.u[i, 0] == r.u[0] and ans.exit_code[i] == r.exit_code
    assert ans.exit_code[7] == 8 and ans.u[7, 0] == 0.0
    assert ans.status[7] == list(SolverStatus).index(SolverStatus.ERROR)


@pytest.mark.parametrize("estimator", ["kalman", "true_state"])
def test_batch_runner_equals_plain_loop(tmp_path: Path, pair, estimator: str) -> None:
    # reason: the batch runner vectorises the plain loop's recursion over runs (rows independent); with the same
    # seeds the trajectories agree to rounding (1e-10), exit codes exactly; runs 0..6 in groups of 4 (padded)
    study = arm_study(runs=7, steps=80, estimator=estimator,
                      controllers=[{"name": "qp", "kind": "smpc_qp_c", "params": PARAMS}])
    a = run_study(study, tmp_path / "serial", runner="serial", progress=False)
    b = run_study(study, tmp_path / "batch", runner="batch", chunk_size=4, progress=False)
    assert a.runners == {"qp": "serial"} and b.runners == {"qp": "batch"}
    with np.load(a.results_path) as za, np.load(b.results_path) as zb:
        for k in TRAJ:
            assert np.max(np.abs(za[f"qp/{k}"] - zb[f"qp/{k}"])) <= 1e-10, k
        assert np.array_equal(za["qp/exit_code"], zb["qp/exit_code"])
        assert np.array_equal(za["qp/status"], zb["qp/status"])
        assert np.ptp(za["qp/x"][:, :, 0]) > 1.0  # the manoeuvre really happens
    assert a.summary["exit_code_counts"] == b.summary["exit_code_counts"]


def test_batch_runner_resumes_bit_identically_with_a_pool(tmp_path: Path, pair) -> None:
    # reason: run i always sits in group i // chunk at the same row: a study resumed after losing runs, on two
    # worker threads (one library copy each), writes the same results file as the uninterrupted single-worker one
    study = arm_study(runs=6, steps=50, controllers=[{"name": "qp", "kind": "smpc_qp_c", "params": PARAMS}])
    full = run_study(study, tmp_path / "full", runner="batch", chunk_size=2, progress=False)
    part = run_study(study, tmp_path / "part", runner="batch", chunk_size=2, progress=False)
    runs = tmp_path / "part" / "runs" / "qp"
    for first in (0, 4):  # as if killed before groups {0, 1} and {4, 5} were stored (one pack per group)
        (runs / f"pack_{first:07d}_2.npz").unlink()
    again = run_study(study, tmp_path / "part", runner="batch", chunk_size=2, workers=2, progress=False)
    assert again.computed == {"qp": 4}
    assert full.results_path.read_bytes() == again.results_path.read_bytes()
    assert part.results_path.read_bytes() == full.results_path.read_bytes()


def test_batch_runner_refuses_a_controller_without_batch_policy(tmp_path: Path) -> None:
    from smpc.errors import ValidationError

    study = arm_study(runs=2, steps=10, controllers=[{"name": "qp", "kind": "smpc_qp", "params": PARAMS}])
    with pytest.raises(ValidationError, match="runner"):
        run_study(study, tmp_path / "x", runner="batch", progress=False)
    assert ARM_CONSTRAINTS  # the shared constraint set of the helpers is the one used here


def test_threaded_batch_runner_records_a_failing_group_and_completes(tmp_path: Path, pair, monkeypatch) -> None:
    # reason: a group that raises on a worker thread is recorded as failed runs with the error (as a failing task
    # of the process pool is), the other groups are stored, and the study completes with its summary
    import smpc.montecarlo.runners.batch as eng  # the batch runner's threads call its batch_group

    study = arm_study(runs=6, steps=30, controllers=[{"name": "qp", "kind": "smpc_qp_c", "params": PARAMS}])
    real = eng.batch_group
    threads = set()

    def flaky(resolved, name, group, indices, chunk, loop=None):  # noqa: ANN001, ANN202
        import threading

        threads.add(threading.current_thread().name)
        if group == 1:
            raise RuntimeError("injected solver crash")
        return real(resolved, name, group, indices, chunk, loop)

    monkeypatch.setattr(eng, "batch_group", flaky)
    res = run_study(study, tmp_path / "s", runner="batch", chunk_size=2, workers=2, progress=False)
    assert {t for t in threads if t.startswith("smpc-batch-")} == threads and len(threads) >= 1
    failed = res.summary["failed_runs"]["qp"]
    assert sorted(f["run"] for f in failed) == [2, 3]
    assert all("injected solver crash" in f["error"] for f in failed)
    monkeypatch.setattr(eng, "batch_group", real)
    ok = run_study(study, tmp_path / "ok", runner="batch", chunk_size=2, progress=False)
    with np.load(res.results_path) as za, np.load(ok.results_path) as zb:
        for k in TRAJ:  # the groups that ran are the uninterrupted study's
            np.testing.assert_array_equal(za[f"qp/{k}"][[0, 1, 4, 5]], zb[f"qp/{k}"][[0, 1, 4, 5]])
