"""The tasks of a Monte Carlo study (run in workers too): runs of the plain loop, padded groups of a batch
policy, the process-pool and Dask task functions, and the store arrays of a failed run."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.montecarlo.batch import batch_policy_of, batched_policy_loop
from smpc.montecarlo.config import Study
from smpc.montecarlo.loop import FAILED_CODE, ClosedLoop, RunRecord, cached_closed_loop, run_seed, simulate_run
from smpc.montecarlo.noise import draw_run_inputs

if TYPE_CHECKING:
    from smpc.montecarlo.resolved import ResolvedStudy

__all__ = ["batch_group", "chunked", "dask_task", "failed_arrays", "filter_gain", "fixed_groups", "loop_sizes",
           "padded_inputs", "pool_batch_task", "pool_task", "run_indices", "worker_init"]


def run_indices(resolved: ResolvedStudy, name: str, indices: Sequence[int],
                 loop: ClosedLoop | None = None) -> list[dict[str, NDArray[Any]]]:
    """Simulate the given runs of one controller with the plain loop; returns their store arrays."""
    study = resolved.study
    if loop is None:
        loop = cached_closed_loop(study, name, resolved.plant_target, resolved.target(name))
    n, _, p, q = loop_sizes(loop, study)
    out = []
    for i in indices:
        seed = run_seed(study.seed, i)
        inputs = draw_run_inputs(study, i, seed, n, q, p)
        out.append(simulate_run(loop, inputs, seed).arrays())
    return out


def fixed_groups(indices: Sequence[int], chunk: int) -> list[tuple[int, list[int]]]:
    """Run indices by fixed group ``i // chunk`` (JAX and batch runners: a run's row never depends on the others)."""
    out: dict[int, list[int]] = {}
    for i in indices:
        out.setdefault(i // chunk, []).append(i)
    return sorted(out.items())


def padded_inputs(study: Study, group: int, indices: Sequence[int], chunk: int, n: int, q: int,
                   p: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``X0, W, V`` of a group padded to ``chunk`` rows (zero state and noise); run ``i`` at row ``i - group chunk``."""
    K = study.steps
    X0, W, V = np.zeros((chunk, n)), np.zeros((chunk, K, q)), np.zeros((chunk, K, p))
    for i in indices:
        r = draw_run_inputs(study, i, run_seed(study.seed, i), n, q, p)
        j = i - group * chunk
        X0[j], W[j], V[j] = r.x0, r.w, r.v
    return X0, W, V


def filter_gain(loop: ClosedLoop) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """Steady-state gain and first prior of the loop's Kalman filter (``None, None`` without one)."""
    if loop.feedback != "estimate":
        return None, None
    loop.estimator.reset()
    return np.asarray(loop.estimator.L), np.array(loop.estimator.x_hat)


def batch_group(resolved: ResolvedStudy, name: str, group: int, indices: Sequence[int], chunk: int,
                 loop: ClosedLoop | None = None) -> list[dict[str, NDArray[Any]]]:
    """Runs ``indices`` (all in group ``group``) of a batch-policy controller, simulated together.

    The group is padded to ``chunk`` rows (zero state, zero noise) so that each run's row sits at
    the same place whatever else is computed with it: resumed studies are bit-identical.
    """
    study = resolved.study
    if loop is None:
        loop = cached_closed_loop(study, name, resolved.plant_target, resolved.target(name))
    policy = batch_policy_of(loop.controller)
    assert policy is not None
    s = loop.model.system
    n, m, p, q = loop_sizes(loop, study)
    X0, W, V = padded_inputs(study, group, indices, chunk, n, q, p)
    L, xprior0 = filter_gain(loop)
    loop.controller.reset()
    out = batched_policy_loop(np.asarray(s.A), np.asarray(s.B), np.asarray(s.C), np.asarray(s.F), policy, X0, W, V,
                              feedback=loop.feedback, L=L, xprior0=xprior0)
    C = np.asarray(s.C)
    recs = []
    for i in indices:
        j = i - group * chunk
        rec = RunRecord(i, out["x"][j], out["u"][j], out["x_hat"][j], out["y"][j], out["x"][j] @ C.T,
                        out["status"][j], out["exit_code"][j], out["solve_time_s"].copy(), False, "")
        recs.append(rec.arrays())
    return recs


def loop_sizes(loop: ClosedLoop, study: Study) -> tuple[int, int, int, int]:
    """``(n plant states, m inputs, p outputs, q disturbances)`` of a closed loop."""
    s = loop.model.system
    n = len(loop.model.plant.state()) if loop.model.plant is not None else s.n_states
    return n, s.n_inputs, s.n_outputs, s.n_disturbances


def worker_init(resolved: ResolvedStudy) -> None:
    """Process-pool initializer: build (compile) every controller of the study once in this worker."""
    for name, target in resolved.controller_targets:
        cached_closed_loop(resolved.study, name, resolved.plant_target, target)


def pool_task(resolved: ResolvedStudy, name: str, indices: list[int]) -> list[dict[str, NDArray[Any]]]:
    """A process-pool task: runs ``indices`` of controller ``name`` (the worker's cached closed loop)."""
    return run_indices(resolved, name, indices)


def pool_batch_task(resolved: ResolvedStudy, name: str, group: int, indices: list[int],
                     chunk: int) -> list[dict[str, NDArray[Any]]]:
    """A process-pool task of the batch runner: one padded group (:func:`batch_group`)."""
    return batch_group(resolved, name, group, indices, chunk)


def dask_task(resolved: ResolvedStudy, name: str, indices: list[int]) -> list[dict[str, NDArray[Any]]]:
    """A Dask task: runs ``indices`` of controller ``name`` (the worker process's cached closed loop)."""
    return run_indices(resolved, name, indices)


def failed_arrays(index: int, K: int, n: int, m: int, p: int, n_in: int, error: str) -> dict[str, NDArray[Any]]:
    """The store arrays of run ``index`` that failed with ``error`` (NaN signals, exit code FAILED)."""
    rec = RunRecord(index, np.full((K + 1, n), np.nan), np.full((K, m), np.nan), np.full((K, n_in), np.nan),
                    np.full((K, p), np.nan), np.full((K + 1, p), np.nan), np.full(K, FAILED_CODE, dtype=np.int8),
                    np.full(K, -1, dtype=np.int8), np.full(K, np.nan), True, error)
    return rec.arrays()


def chunked(todo: list[int], size: int) -> list[list[int]]:
    """``todo`` in consecutive chunks of ``size`` runs."""
    return [todo[i:i + size] for i in range(0, len(todo), size)]
