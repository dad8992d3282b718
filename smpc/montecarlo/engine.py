"""Running a study: resolution, the four runners, streaming to the store, assembly of results and summary.

Runners (``runner=``)
---------------------
``serial``
    The plain per-run loop (:func:`smpc.montecarlo.loop.simulate_run`) in this process: the reference.
``jax``
    :mod:`smpc.montecarlo.jax_runner`, for fixed-computation controllers (a saturated linear law,
    e.g. LQR, with a steady-state Kalman filter or the true state) on a linear plant. Runs are
    simulated in batches of ``chunk_size`` runs (default: :func:`_jax_chunk`, 256 to 2048, fixed when
    the study is created; run ``i`` is always in batch ``i // chunk_size``, padded, so that resumed or
    extended studies are bit-identical), pipelined (a batch computes while the next one's inputs
    are drawn), and each batch's runs are stored as it ends.
``batch``
    :mod:`smpc.montecarlo.batch`, for memoryless controllers that answer many states in one call
    (``controller.batch_policy()``, e.g. the compiled offline-tightened QP SMPC) on a linear plant:
    runs in groups of ``chunk_size`` (run ``i`` is in group ``i // chunk_size``, padded, as for ``jax``;
    default: :func:`_batch_chunk`, at most 256, fixed when the study is created), one policy call per
    time step of a group; with ``workers > 1`` the groups are spread over a process pool (one compiled
    controller per worker). A study's group sizes are recorded in study.json (``chunk_sizes``) and
    reused when it is resumed or extended, whatever ``workers`` is then.
``process``
    A :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` context and ``workers``
    processes; each worker builds (compiles) every controller of the study once, in its
    initializer, and runs chunks of run indices; the parent stores each chunk's runs as it returns.
    Without ``chunk_size`` the chunks follow the runs' cost (:class:`_AdaptiveRuns`: one run first,
    then about :data:`TASK_TARGET_S` seconds of runs per chunk), so a kill loses little work; the
    ``dask`` runner sizes its tasks the same way.
``dask``
    The same tasks on a Dask distributed cluster (``scheduler`` = its address, e.g.
    ``tcp://10.0.0.5:8786``, or a ``distributed.Client``); needs the optional ``dask`` and
    ``distributed`` packages on the client and on every worker, and the project importable on the
    workers (same version). Each worker process builds a controller once (a per-process cache keyed
    by the study's fingerprint); results come back to this process and go to the same store.
``auto`` (default)
    ``jax`` for batchable controllers, ``batch`` for controllers with a batch policy, otherwise ``dask`` when a scheduler is given, ``process`` when
    ``workers > 1``, else ``serial``.

Whatever the runner, run ``i`` uses the random inputs drawn from child ``i`` of
``SeedSequence(seed)``; ``serial``, ``process`` and ``dask`` execute the same numpy code and give
bit-identical results files, ``jax`` agrees with them to rounding (about 1e-15 relative).

Resumption: runs already in the store are skipped; the results file is assembled from the
stored runs in index order, so an interrupted and resumed study (same runner) writes the same
bytes as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import platform
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.metrics import settling_times
from smpc.montecarlo.batch import batch_policy_of, batched_policy_loop
from smpc.montecarlo.builtins import linear_feedback_of
from smpc.montecarlo.config import Study
from smpc.montecarlo.loop import (FAILED_CODE, STATUS_NAMES, ClosedLoop, RunRecord, build_closed_loop, build_plant,
                                  cached_closed_loop, run_seed, simulate_run)
from smpc.montecarlo.noise import check_noise_size, draw_run_inputs
from smpc.montecarlo.registry import PlantModel, resolve_controller, resolve_plant
from smpc.montecarlo.stats import (ViolationEstimate, bootstrap_mean, distribution_summary, estimate_violation,
                                   exit_code_histogram)
from smpc.montecarlo.store import StudyStore, write_json, write_npz
from smpc.workers import single_thread_workers

__all__ = ["RUNNERS", "ResolvedStudy", "StudyOutcome", "resolve_study", "run_study", "assemble", "default_versions"]

RUNNERS = ("auto", "serial", "jax", "batch", "process", "dask")
JAX_CHUNK = 256  #: smallest default runs per JAX batch (see :func:`_jax_chunk`)
JAX_CHUNK_MAX = 2048  #: largest default runs per JAX batch
BATCH_CHUNK = 256  #: largest default group of the ``batch`` runner (see :func:`_batch_chunk`)
#: group sizes of studies whose study.json predates the recorded ``chunk_sizes``
_LEGACY_CHUNKS = {"jax": 256, "batch": 64}


def _jax_chunk(runs: int) -> int:
    """Default JAX batch size of a new study: XLA's time per step falls with the batch (on 2 cores,
    arm LQR + Kalman: 3.8e6 steps/s at 256 runs, 6.8e6 at 2048), and four batches or more let the
    engine draw one batch's inputs while the previous one runs. 256 up to 1024 runs, then
    ``runs / 4`` up to 2048. Fixed when the study is created (study.json ``chunk_sizes``)."""
    return int(min(JAX_CHUNK_MAX, max(JAX_CHUNK, math.ceil(runs / 4))))


def _batch_chunk(runs: int, workers: int) -> int:
    """Default group size of the batch runner for a new study: large groups amortise the per-step
    Python work over more runs (64 -> 256 runs: about 1.5x the steps per second of a worker), but
    every worker should get two groups or more. Fixed when the study is created (study.json
    ``chunk_sizes``), so that resuming with other workers keeps the grouping."""
    return int(min(BATCH_CHUNK, max(32, math.ceil(runs / (2 * max(1, workers))))))
_NA = list(SolverStatus).index(SolverStatus.NOT_APPLICABLE)


def default_versions() -> dict[str, str]:
    """Interpreter and numerical-stack versions (callers may pass their own, e.g. ``experiments.versions``)."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in ("smpc-arm", "numpy", "scipy", "jax", "tqdm", "dask", "distributed"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@dataclass(frozen=True)
class ResolvedStudy:
    """A study with its factories resolved to import paths (what travels to workers).

    Attributes
    ----------
    study : Study
    plant_target : str
    controller_targets : tuple of (name, target)
    """

    study: Study
    plant_target: str
    controller_targets: tuple[tuple[str, str], ...]

    def target(self, name: str) -> str:
        return dict(self.controller_targets)[name]


@dataclass(frozen=True)
class StudyOutcome:
    """What :func:`run_study` did.

    Attributes
    ----------
    out_dir : Path
    results_path, summary_path, timings_path : Path
    summary : dict
        The content of ``summary.json``.
    computed : dict
        Controller -> runs computed by this call (the others were resumed from the store).
    runners : dict
        Controller -> runner used.
    """

    out_dir: Path
    results_path: Path
    summary_path: Path
    timings_path: Path
    summary: dict[str, Any]
    computed: dict[str, int]
    runners: dict[str, str]


def resolve_study(study: Study) -> ResolvedStudy:
    """Resolve the plant and controller kinds to import paths (raises naming the field)."""
    plant_t = resolve_plant(study.plant.kind)
    ctrls = tuple((c.name, resolve_controller(c.kind, f"controllers[{i}].kind")) for i, c in enumerate(study.controllers))
    return ResolvedStudy(study, plant_t, ctrls)


def _validate(study: Study, model: PlantModel) -> tuple[int, int, int, int]:
    """Check the study's sizes against the plant; returns (n plant states, m, p, q)."""
    sysd = model.system
    n = len(model.plant.state()) if model.plant is not None else sysd.n_states
    m, p, q = sysd.n_inputs, sysd.n_outputs, sysd.n_disturbances
    init = study.initial_state
    size = len(init.mean) if init.mean is not None else len(init.low)  # type: ignore[arg-type]
    if size not in (n, sysd.n_states):
        key = "mean" if init.mean is not None else "low"
        raise ValidationError(f"initial_state.{key}", f"expected {n} values (the plant's states), got {size}")
    check_noise_size("process_noise", study.process_noise, q, study.steps, study.base_dir)
    check_noise_size("measurement_noise", study.measurement_noise, p, study.steps, study.base_dir)
    if study.reference is not None and len(study.reference) != sysd.n_states:
        raise ValidationError("reference", f"expected {sysd.n_states} values (a target state), got {len(study.reference)}")
    sizes = {"state": n, "input": m, "output": p}
    for i, c in enumerate(study.constraints):
        if not c.index < sizes[c.signal]:
            raise ValidationError(f"constraints[{i}].index", f"{c.signal} has {sizes[c.signal]} components, got index {c.index}")
    ms = study.metrics
    if ms.cost_Q is not None and len(ms.cost_Q) != n:
        raise ValidationError("metrics.cost_Q", f"expected {n} values, got {len(ms.cost_Q)}")
    if ms.cost_R is not None and len(ms.cost_R) != m:
        raise ValidationError("metrics.cost_R", f"expected {m} values, got {len(ms.cost_R)}")
    if not ms.settling_index < n:
        raise ValidationError("metrics.settling_index", f"expected 0..{n - 1}, got {ms.settling_index}")
    return n, m, p, q


def _batchable(loop: ClosedLoop) -> bool:
    return (loop.model.plant is None and linear_feedback_of(loop.controller) is not None
            and (loop.feedback == "true_state" or (loop.feedback == "estimate" and loop.estimator is not None)))


def _policy_batchable(loop: ClosedLoop) -> bool:
    return (loop.model.plant is None and batch_policy_of(loop.controller) is not None
            and (loop.reference is None or not np.any(loop.reference))
            and (loop.feedback in ("true_state", "measurement")
                 or (loop.feedback == "estimate" and loop.estimator is not None)))


# --------------------------------------------------------------------------- tasks (run in workers too)
def _run_indices(resolved: ResolvedStudy, name: str, indices: Sequence[int],
                 loop: ClosedLoop | None = None) -> list[dict[str, NDArray[Any]]]:
    """Simulate the given runs of one controller with the plain loop; returns their store arrays."""
    study = resolved.study
    if loop is None:
        loop = cached_closed_loop(study, name, resolved.plant_target, resolved.target(name))
    n, _, p, q = _sizes(loop, study)
    out = []
    for i in indices:
        seed = run_seed(study.seed, i)
        inputs = draw_run_inputs(study, i, seed, n, q, p)
        out.append(simulate_run(loop, inputs, seed).arrays())
    return out


def _groups(indices: Sequence[int], chunk: int) -> list[tuple[int, list[int]]]:
    """Run indices by fixed group ``i // chunk`` (JAX and batch runners: a run's row never depends on the others)."""
    out: dict[int, list[int]] = {}
    for i in indices:
        out.setdefault(i // chunk, []).append(i)
    return sorted(out.items())


def _padded_inputs(study: Study, group: int, indices: Sequence[int], chunk: int, n: int, q: int,
                   p: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``X0, W, V`` of a group padded to ``chunk`` rows (zero state and noise); run ``i`` at row ``i - group chunk``."""
    K = study.steps
    X0, W, V = np.zeros((chunk, n)), np.zeros((chunk, K, q)), np.zeros((chunk, K, p))
    for i in indices:
        r = draw_run_inputs(study, i, run_seed(study.seed, i), n, q, p)
        j = i - group * chunk
        X0[j], W[j], V[j] = r.x0, r.w, r.v
    return X0, W, V


def _filter_gain(loop: ClosedLoop) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
    """Steady-state gain and first prior of the loop's Kalman filter (``None, None`` without one)."""
    if loop.feedback != "estimate":
        return None, None
    loop.estimator.reset()
    return np.asarray(loop.estimator.L), np.array(loop.estimator.x_hat)


def _batch_group(resolved: ResolvedStudy, name: str, group: int, indices: Sequence[int], chunk: int,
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
    n, m, p, q = _sizes(loop, study)
    X0, W, V = _padded_inputs(study, group, indices, chunk, n, q, p)
    L, xprior0 = _filter_gain(loop)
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


def _sizes(loop: ClosedLoop, study: Study) -> tuple[int, int, int, int]:
    s = loop.model.system
    n = len(loop.model.plant.state()) if loop.model.plant is not None else s.n_states
    return n, s.n_inputs, s.n_outputs, s.n_disturbances


def _worker_init(resolved: ResolvedStudy) -> None:
    """Process-pool initializer: build (compile) every controller of the study once in this worker."""
    for name, target in resolved.controller_targets:
        cached_closed_loop(resolved.study, name, resolved.plant_target, target)


def _pool_task(resolved: ResolvedStudy, name: str, indices: list[int]) -> list[dict[str, NDArray[Any]]]:
    return _run_indices(resolved, name, indices)


def _pool_batch_task(resolved: ResolvedStudy, name: str, group: int, indices: list[int],
                     chunk: int) -> list[dict[str, NDArray[Any]]]:
    return _batch_group(resolved, name, group, indices, chunk)


def _dask_task(resolved: ResolvedStudy, name: str, indices: list[int]) -> list[dict[str, NDArray[Any]]]:
    return _run_indices(resolved, name, indices)


def _failed_arrays(index: int, K: int, n: int, m: int, p: int, n_in: int, error: str) -> dict[str, NDArray[Any]]:
    rec = RunRecord(index, np.full((K + 1, n), np.nan), np.full((K, m), np.nan), np.full((K, n_in), np.nan),
                    np.full((K, p), np.nan), np.full((K + 1, p), np.nan), np.full(K, FAILED_CODE, dtype=np.int8),
                    np.full(K, -1, dtype=np.int8), np.full(K, np.nan), True, error)
    return rec.arrays()


def _chunks(todo: list[int], size: int) -> list[list[int]]:
    return [todo[i:i + size] for i in range(0, len(todo), size)]


# --------------------------------------------------------------------------- runners
def _serial(resolved: ResolvedStudy, loop: ClosedLoop, todo: list[int], store: StudyStore, bar: Any) -> None:
    for i in todo:
        (arr,) = _run_indices(resolved, loop.name, [i], loop)
        store.write_run(loop.name, i, arr)
        bar.update(1)


def _jax_batches(resolved: ResolvedStudy, loop: ClosedLoop, todo: list[int],
                 chunk: int) -> Iterator[tuple[int, list[int], dict[str, NDArray[np.float64]], float]]:
    """The JAX runner's batches of ``todo``, pipelined: ``(group, run indices, arrays, seconds per step)``.

    Batch ``g`` is dispatched (JAX returns at once and computes on its own threads); while it runs,
    the caller handles batch ``g - 1`` (the engine stores it) and batch ``g + 1``'s inputs are drawn.
    XLA's results depend (at rounding level) on the batch size, not on the other rows' values: run
    ``i`` is always computed in batch ``i // chunk``, at row ``i % chunk``, of a batch padded to
    ``chunk`` rows, so a resumed or extended study reproduces an uninterrupted one bit for bit.
    """
    from smpc.montecarlo.jax_runner import collect_linear_loop, dispatch_linear_loop

    study = resolved.study
    s = loop.model.system
    n, _, p, q = _sizes(loop, study)
    law = linear_feedback_of(loop.controller)
    assert law is not None
    L, xprior0 = _filter_gain(loop)
    A, B, C, F = (np.asarray(M) for M in (s.A, s.B, s.C, s.F))

    def collect(g: int, idx: list[int], pending: Any, t0: float) -> tuple[int, list[int], dict[str, Any], float]:
        out = collect_linear_loop(pending)
        return g, idx, out, (time.perf_counter() - t0) / (len(idx) * study.steps)

    prev: tuple[int, list[int], Any, float] | None = None
    for g, idx in _groups(todo, chunk):
        X0, W, V = _padded_inputs(study, g, idx, chunk, n, q, p)
        t0 = time.perf_counter()
        pending = dispatch_linear_loop(A, B, C, F, law, X0, W, V, ref=loop.reference, L=L, xprior0=xprior0)
        if prev is not None:
            yield collect(*prev)
        prev = (g, list(idx), pending, t0)
    if prev is not None:
        yield collect(*prev)


def _jax(resolved: ResolvedStudy, loop: ClosedLoop, todo: list[int], store: StudyStore, bar: Any, chunk: int) -> None:
    K = resolved.study.steps
    C = np.asarray(loop.model.system.C)
    for g, idx, out, per_step in _jax_batches(resolved, loop, todo, chunk):
        YT = out["x"] @ C.T
        recs = []
        for i in idx:
            j = i - g * chunk
            recs.append(RunRecord(i, out["x"][j], out["u"][j], out["x_hat"][j], out["y"][j], YT[j],
                                  np.full(K, _NA, dtype=np.int8), np.full(K, -1, dtype=np.int8), np.full(K, per_step),
                                  False, "").arrays())
        store.write_runs(loop.name, recs)
        bar.update(len(idx))


def _batch(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], todo: dict[str, list[int]], store: StudyStore,
           bar: Any, workers: int, chunk: int, context: str) -> None:
    tasks = []
    for name, idx in todo.items():
        tasks += [(name, g, gi) for g, gi in _groups(idx, chunk)]
    if workers <= 1 or len(tasks) <= 1:
        for name, g, gi in tasks:
            store.write_runs(name, _batch_group(resolved, name, g, gi, chunk, loops[name]))
            bar.update(len(gi))
        return
    if all(getattr(batch_policy_of(loops[name].controller), "releases_gil", False) for name in todo if todo[name]):
        _batch_threads(resolved, loops, tasks, store, bar, workers, chunk)
        return
    _pool_run(resolved, loops, store, bar, workers, context,
              _TaskSource([((_pool_batch_task, resolved, name, g, gi, chunk), name, gi) for name, g, gi in tasks]))


def _batch_threads(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], tasks: list[tuple[str, int, list[int]]],
                   store: StudyStore, bar: Any, workers: int, chunk: int) -> None:
    """The groups of batch policies whose solve runs outside the GIL (the compiled C ladder, called
    through ctypes) on ``workers`` threads of this process: no worker start-up (imports, controller
    build: about 2 s per process) and no pickling of the results. Each thread has its own closed loop,
    i.e. its own copy of the compiled library (the C code keeps static state): the first thread uses
    the study's, the others build theirs when they start. The groups are the same as in every other
    runner, so the results are bit-identical. The main thread stores the runs as groups finish; on
    Ctrl-C the threads stop after their current group (the stored groups are kept).
    """
    import queue
    import threading

    study = resolved.study
    names = sorted({name for name, _, _ in tasks})
    own: list[dict[str, ClosedLoop] | None] = [{name: loops[name] for name in names}] + [None] * (workers - 1)
    pending: queue.Queue[tuple[str, int, list[int]]] = queue.Queue()
    for t in tasks:
        pending.put(t)
    done: queue.Queue[tuple[str, list[int], Any]] = queue.Queue()
    stop = threading.Event()

    def work(mine: dict[str, ClosedLoop] | None) -> None:
        if mine is None:  # built here, while the first thread computes (the bundle is compiled already)
            try:
                mine = {name: build_closed_loop(study, name, build_plant(study, resolved.plant_target),
                                                resolved.target(name)) for name in names}
            except BaseException:  # noqa: BLE001 - leave the groups to the other threads
                return
        while not stop.is_set():
            try:
                task = pending.get_nowait()
            except queue.Empty:
                return
            name, g, gi = task
            try:
                done.put((name, gi, _batch_group(resolved, name, g, gi, chunk, mine[name])))
            except BaseException as exc:  # noqa: BLE001 - handed to the main thread
                done.put((name, gi, exc))

    threads = [threading.Thread(target=work, args=(mine,), name=f"smpc-batch-{k}", daemon=True)
               for k, mine in enumerate(own)]
    for t in threads:
        t.start()
    try:
        for _ in range(len(tasks)):
            name, gi, res = done.get()
            if isinstance(res, BaseException):
                n, m, p, _ = _sizes(loops[name], study)
                res = [_failed_arrays(i, study.steps, n, m, p, _input_width(loops[name], n), f"{type(res).__name__}: {res}")
                       for i in gi]
            store.write_runs(name, res)
            bar.update(len(res))
    finally:
        stop.set()
        for t in threads:
            t.join()


class _TaskSource:
    """Tasks for :func:`_pool_run`: ``next()`` gives ``(call, name, indices)`` or None when none is left;
    ``observe(name, runs, seconds)`` hears how long a finished task took in its worker."""

    def __init__(self, tasks: list[tuple[tuple[Any, ...], str, list[int]]]) -> None:
        self._tasks = list(tasks)

    def next(self) -> tuple[tuple[Any, ...], str, list[int]] | None:
        return self._tasks.pop(0) if self._tasks else None

    def observe(self, name: str, runs: int, seconds: float) -> None:
        pass


#: aim of the adaptive chunks of the process runner: seconds of work per task
TASK_TARGET_S = 5.0
#: largest adaptive chunk (runs per task)
TASK_MAX_RUNS = 32


class _AdaptiveRuns(_TaskSource):
    """Per-run tasks whose size follows the runs' cost (the process runner without ``chunk_size``).

    The first task of each controller holds one run; afterwards a task holds about
    :data:`TASK_TARGET_S` seconds of runs (mean per-run time so far, 1 to :data:`TASK_MAX_RUNS`).
    Cheap runs (a fixed law: milliseconds) travel in chunks that amortise the task overhead; costly
    ones (an SDP per step: a minute per run) one by one, so an interrupted study loses at most the
    runs in flight. Controllers take turns. Which runs share a task does not change any run's result.
    """

    def __init__(self, resolved: ResolvedStudy, todo: dict[str, list[int]]) -> None:
        self._resolved = resolved
        self._left = {name: list(idx) for name, idx in todo.items() if idx}
        self._secs = {name: 0.0 for name in self._left}
        self._runs = {name: 0 for name in self._left}
        self._probed: set[str] = set()
        self._turn = -1

    def next(self) -> tuple[tuple[Any, ...], str, list[int]] | None:
        names = list(self._left)
        if not names:
            return None
        # round robin over the controllers, so that a mixed study's controllers progress together
        self._turn = (self._turn + 1) % len(names)
        for name in names[self._turn:] + names[:self._turn]:
            left = self._left[name]
            if not left:
                continue
            if name not in self._probed:
                self._probed.add(name)
                size = 1
            else:
                secs, runs = self._secs[name], self._runs[name]
                if runs == 0:
                    continue  # wait for the probe of this controller unless another has work
                size = int(min(TASK_MAX_RUNS, max(1, round(TASK_TARGET_S / max(secs / runs, 1e-6)))))
            idx, self._left[name] = left[:size], left[size:]
            return (_timed_pool_task, self._resolved, name, idx), name, idx
        for name, left in self._left.items():  # only controllers waiting for their probe remain: one run
            if left:
                idx, self._left[name] = left[:1], left[1:]
                return (_timed_pool_task, self._resolved, name, idx), name, idx
        return None

    def observe(self, name: str, runs: int, seconds: float) -> None:
        self._secs[name] += seconds
        self._runs[name] += runs


def _timed_pool_task(resolved: ResolvedStudy, name: str, indices: list[int]) -> tuple[list[dict[str, NDArray[Any]]], float]:
    t0 = time.perf_counter()
    out = _run_indices(resolved, name, indices)
    return out, time.perf_counter() - t0


def _task_results(fut: Any, name: str, idx: list[int], source: _TaskSource, loops: dict[str, ClosedLoop],
                  study: Study) -> list[dict[str, NDArray[Any]]]:
    """The store arrays of a finished task (its timing reported to ``source``); a task that raised records
    its runs as failed. A dead process pool's error (``BrokenProcessPool``) propagates."""
    try:
        results = fut.result()
    except BrokenProcessPool:
        raise
    except Exception as exc:  # the task itself failed (e.g. a factory error): record its runs
        n, m, p, _ = _sizes(loops[name], study)
        return [_failed_arrays(i, study.steps, n, m, p, _input_width(loops[name], n), f"{type(exc).__name__}: {exc}")
                for i in idx]
    if isinstance(results, tuple):
        results, secs = results
        source.observe(name, len(idx), secs)
    return results


def _pool_run(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], store: StudyStore, bar: Any, workers: int,
              context: str, source: _TaskSource) -> None:
    """Run the tasks of ``source`` (``(fn, *args)`` calls returning the store arrays of their runs, or
    ``(arrays, seconds)``) in a process pool, ``2 * workers`` in flight, and store the runs as each task
    finishes; a task that raises records its runs as failed, a dead worker stops the study (rerun to
    resume)."""
    study = resolved.study
    ctx = multiprocessing.get_context(context)
    with single_thread_workers(), ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                                      initargs=(resolved,)) as ex:
        futs: dict[Any, tuple[str, list[int]]] = {}

        def fill() -> None:
            while len(futs) < 2 * workers:
                task = source.next()
                if task is None:
                    return
                call, name, idx = task
                futs[ex.submit(*call)] = (name, idx)

        fill()
        try:
            while futs:
                done, _ = wait(list(futs), return_when=FIRST_COMPLETED)
                for fut in done:
                    name, idx = futs.pop(fut)
                    try:
                        results = _task_results(fut, name, idx, source, loops, study)
                    except BrokenProcessPool as exc:
                        raise RuntimeError(f"a worker process died ({exc}); rerun to resume the remaining runs") from exc
                    store.write_runs(name, results)
                    bar.update(len(results))
                fill()
        except BaseException:
            ex.shutdown(wait=False, cancel_futures=True)
            raise


def _input_width(loop: ClosedLoop, n: int) -> int:
    s = loop.model.system
    if loop.feedback == "true_state":
        return n
    if loop.feedback == "estimate" and loop.estimator is not None:
        return s.n_states
    return s.n_outputs


def _process(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], todo: dict[str, list[int]], store: StudyStore,
             bar: Any, workers: int, chunk: int | None, context: str) -> None:
    if not any(todo.values()):
        return
    if chunk is None:
        source: _TaskSource = _AdaptiveRuns(resolved, todo)
    else:
        source = _TaskSource([((_pool_task, resolved, name, c), name, c) for name, idx in todo.items()
                              for c in _chunks(idx, chunk)])
    _pool_run(resolved, loops, store, bar, workers, context, source)


def _dask(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], todo: dict[str, list[int]], store: StudyStore,
          bar: Any, scheduler: Any, chunk: int | None) -> None:
    try:
        import distributed
    except ImportError as exc:
        raise ValidationError("scheduler", "the Dask runner needs the optional packages 'dask' and 'distributed' "
                                           "(pip install dask distributed)") from exc
    own = not isinstance(scheduler, distributed.Client)
    client = distributed.Client(scheduler) if own else scheduler
    study = resolved.study
    try:
        n_workers = max(1, len(client.scheduler_info().get("workers", {})))
        if chunk is None:  # chunks that follow the runs' cost, as in the process runner
            source: _TaskSource = _AdaptiveRuns(resolved, todo)
        else:
            source = _TaskSource([((_dask_task, resolved, name, c), name, c) for name, idx in todo.items()
                                  for c in _chunks(idx, chunk)])
        futs: dict[Any, tuple[str, list[int]]] = {}

        def submit() -> Any:
            task = source.next()
            if task is None:
                return None
            (fn, *args), name, idx = task
            f = client.submit(fn, *args, pure=False)
            futs[f] = (name, idx)
            return f

        first = [f for f in (submit() for _ in range(2 * n_workers)) if f is not None]
        ac = distributed.as_completed(first)
        for fut in ac:
            name, c = futs.pop(fut)
            results = _task_results(fut, name, c, source, loops, study)
            store.write_runs(name, results)
            bar.update(len(results))
            nxt = submit()
            if nxt is not None:
                ac.add(nxt)
    finally:
        if own:
            client.close()


# --------------------------------------------------------------------------- the study
def run_study(study: Study, out: str | Path, *, runner: str = "auto", workers: int | None = None,
              scheduler: Any = None, chunk_size: int | None = None, progress: bool = True,
              versions: dict[str, str] | Callable[[], dict[str, str]] | None = None, confidence: float = 0.95,
              mp_context: str = "spawn") -> StudyOutcome:
    """Run (or resume) a study into the directory ``out`` and write its results and summary.

    Parameters
    ----------
    study : Study
    out : path
        The study's directory (:class:`smpc.montecarlo.store.StudyStore`); finished runs found
        there are not recomputed.
    runner : {"auto", "serial", "jax", "batch", "process", "dask"}
        See the module docstring.
    workers : int, optional
        Processes of the ``process`` runner (default: ``os.cpu_count()`` when asked for, else 1).
    scheduler : str or distributed.Client, optional
        Dask scheduler address (implies ``runner="dask"`` under ``auto``).
    chunk_size : int, optional
        Runs per task (pool, Dask) or per batch (JAX, default 256; batch runner, default 64).
    progress : bool
        tqdm progress bar with ETA (runs).
    versions : dict or callable, optional
        Versions recorded in the results (default :func:`default_versions`).
    confidence : float
        Level of the Clopper-Pearson intervals.
    mp_context : {"spawn", "forkserver"}
        Start method of the process pool.

    Returns
    -------
    StudyOutcome

    Raises
    ------
    ValidationError
        A wrong study field, an unavailable runner (field ``runner``), a directory that holds
        another study (field ``out``).
    """
    if runner not in RUNNERS:
        raise ValidationError("runner", f"expected one of {', '.join(RUNNERS)}, got {runner!r}")
    if mp_context not in ("spawn", "forkserver"):
        raise ValidationError("mp_context", f"expected 'spawn' or 'forkserver', got {mp_context!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValidationError("workers", f"expected an integer >= 1, got {workers!r}")
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1):
        raise ValidationError("chunk_size", f"expected an integer >= 1, got {chunk_size!r}")
    if runner == "dask" and scheduler is None:
        raise ValidationError("scheduler", "the dask runner needs a scheduler address (--scheduler)")
    resolved = resolve_study(study)
    model = build_plant(study, resolved.plant_target)
    n, m, p, q = _validate(study, model)
    loops = {name: build_closed_loop(study, name, model, t) for name, t in resolved.controller_targets}
    vers = versions() if callable(versions) else (versions or default_versions())

    chosen: dict[str, str] = {}
    for name, loop in loops.items():
        if runner == "jax" and not _batchable(loop):
            raise ValidationError("runner", f"controller {name!r} is not a fixed linear law on a linear plant "
                                            "with a steady-state filter or the true state: it cannot run batched in JAX")
        if runner == "batch" and not _policy_batchable(loop):
            raise ValidationError("runner", f"controller {name!r} has no batch policy on a linear plant "
                                            "(controller.batch_policy(), zero reference): it cannot use the batch runner")
        if runner in ("jax", "auto") and _batchable(loop):
            chosen[name] = "jax"
        elif runner in ("batch", "auto") and _policy_batchable(loop):
            chosen[name] = "batch"
        elif runner == "auto":
            chosen[name] = "dask" if scheduler is not None else ("process" if (workers or 1) > 1 else "serial")
        else:
            chosen[name] = runner

    store = StudyStore(out)
    backends = {name: ("jax" if r == "jax" else "numpy") for name, r in chosen.items()}
    # group sizes: given, else those the study was created with (a resumed or extended study keeps its
    # grouping, hence its results bit for bit), else the defaults for a new study
    old = store.previous_meta()
    if old is None:
        chunks = {"jax": _jax_chunk(study.runs), "batch": _batch_chunk(study.runs, workers or 1)}
    else:
        chunks = dict(old.get("chunk_sizes", _LEGACY_CHUNKS))
    if chunk_size is not None:
        chunks = {"jax": chunk_size, "batch": chunk_size}
    meta = {"identity": study.identity(), "fingerprint": study.fingerprint(), "study": study.to_dict(),
            "runs": study.runs, "seed": study.seed, "plant_target": resolved.plant_target,
            "controller_targets": dict(resolved.controller_targets), "runners": chosen, "versions": vers,
            "chunk_sizes": chunks}
    store.open(meta)
    todo = {name: sorted(set(range(study.runs)) - store.finished(name)) for name in loops}
    total = sum(len(v) for v in todo.values())
    bar = tqdm(total=total, desc=f"mc {study.name}", unit="run", disable=not progress, dynamic_ncols=True)
    try:
        pool_todo: dict[str, list[int]] = {}
        dask_todo: dict[str, list[int]] = {}
        batch_todo: dict[str, list[int]] = {}
        for name, loop in loops.items():
            if not todo[name]:
                continue
            r = chosen[name]
            if r == "serial":
                _serial(resolved, loop, todo[name], store, bar)
            elif r == "jax":
                _jax(resolved, loop, todo[name], store, bar, int(chunks["jax"]))
            elif r == "batch":
                batch_todo[name] = todo[name]
            elif r == "process":
                pool_todo[name] = todo[name]
            else:
                dask_todo[name] = todo[name]
        if batch_todo:
            _batch(resolved, loops, batch_todo, store, bar, workers or 1, int(chunks["batch"]), mp_context)
        if pool_todo:
            _process(resolved, loops, pool_todo, store, bar, workers or (os.cpu_count() or 1), chunk_size, mp_context)
        if dask_todo:
            _dask(resolved, loops, dask_todo, store, bar, scheduler, chunk_size)
    finally:
        bar.close()
    summary = assemble(resolved, store, loops, model, versions=vers, backends=backends, confidence=confidence)
    summary["runners"] = chosen
    write_json(store.summary_path, summary)
    return StudyOutcome(store.root, store.results_path, store.summary_path, store.timings_path, summary,
                        {k: len(v) for k, v in todo.items()}, chosen)


# --------------------------------------------------------------------------- assembly
def _signal(c: Any, x: NDArray[np.float64], u: NDArray[np.float64], yt: NDArray[np.float64]) -> NDArray[np.float64]:
    """(R, K) values of a constraint's signal at the steps k = 0..K-1."""
    if c.signal == "state":
        return x[:, 1:, c.index]
    if c.signal == "input":
        return u[:, :, c.index]
    return yt[:, 1:, c.index]


def _settling(study: Study, x: NDArray[np.float64], valid: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(R,) settling times [s] of the valid runs' settling signal (:func:`smpc.metrics.settling_times`)."""
    ms = study.metrics
    idx = ms.settling_index
    target = 0.0 if study.reference is None else float(study.reference[idx])
    t = study.Ts * np.arange(study.steps + 1)
    out = np.full(x.shape[0], np.nan)
    if np.any(valid):
        out[valid] = settling_times(t, x[valid, :, idx], target, band=ms.settling_band)
    return out


def _fault_counts(stack: dict[str, NDArray[Any]], failed: NDArray[np.bool_]) -> dict[str, int]:
    """Per controller: runs finished / failed, and the solver errors and retries of all steps."""
    R = int(failed.size)
    errs = stack.get("solver_errors")
    retr = stack.get("retries")
    return {"runs_finished": int(R - failed.sum()), "runs_failed": int(failed.sum()),
            "solver_errors": 0 if errs is None else int(errs.sum()),
            "steps_with_solver_errors": 0 if errs is None else int(np.sum(errs > 0)),
            "retries": 0 if retr is None else int(retr.sum())}


def assemble(resolved: ResolvedStudy, store: StudyStore, loops: dict[str, ClosedLoop], model: PlantModel, *,
             versions: dict[str, str], backends: dict[str, str], confidence: float = 0.95) -> dict[str, Any]:
    """Read every stored run (index order), write ``results.npz`` and ``timings.npz``; return the summary.

    ``results.npz`` members (``c`` = controller name): ``config_json``, ``versions_json``, ``seed``,
    ``seed_spawn_key`` (R,), ``seed_state`` (R, 4) uint32 (``child.generate_state(4)``, a fingerprint of
    each run's seed), ``controllers``, ``constraints``, ``status_names``, ``t`` (K+1,) [s]; per
    controller ``c/x`` (R, K+1, n), ``c/u`` (R, K, m), ``c/x_hat``, ``c/y`` (R, K, p), ``c/y_true``
    (R, K+1, p), ``c/status`` (R, K) int8, ``c/exit_code`` (R, K) int8 (-1: none), ``c/failed`` (R,),
    ``c/error`` (R,), ``c/violated`` (R, C, K) bool, ``c/violation_k`` (C, K) and ``c/violation_n`` (K,)
    counts, ``c/violation_p_hat``, ``c/violation_ci_low``, ``c/violation_ci_high`` (C, K),
    ``c/overall_k`` (C,), ``c/overall_ci`` (C, 2), ``c/cost`` (R,), ``c/settling_time_s`` (R,),
    ``c/peak`` (R, C) max |signal|.
    """
    study = resolved.study
    R, K = study.runs, study.steps
    seeds = [run_seed(study.seed, i) for i in range(R)]
    cnames = [c.name for c in study.constraints]
    arrays: dict[str, Any] = {
        "config_json": np.array(json.dumps({"study": study.to_dict(), "plant_target": resolved.plant_target,
                                            "controller_targets": dict(resolved.controller_targets),
                                            "plant_info": model.info, "backends": backends},
                                           sort_keys=True, default=str)),
        "versions_json": np.array(json.dumps(versions, sort_keys=True)),
        "seed": np.array(study.seed, dtype=np.uint64) if study.seed >= 2**63 else np.array(study.seed, dtype=np.int64),
        "seed_spawn_key": np.arange(R, dtype=np.int64),
        "seed_state": np.stack([s.generate_state(4) for s in seeds]) if R else np.zeros((0, 4), np.uint32),
        "controllers": np.array([c.name for c in study.controllers]),
        "constraints": np.array(cnames, dtype=str),
        "status_names": np.array(STATUS_NAMES),
        "t": study.Ts * np.arange(K + 1),
    }
    timings: dict[str, Any] = {}
    violation: list[dict[str, Any]] = []
    per_step: list[dict[str, Any]] = []
    exit_counts: dict[str, Any] = {}
    status_counts: dict[str, Any] = {}
    failed_runs: dict[str, Any] = {}
    faults: dict[str, Any] = {}
    metrics: dict[str, Any] = {}
    solve: dict[str, Any] = {}
    Q = None if study.metrics.cost_Q is None else np.array(study.metrics.cost_Q)
    Rw = None if study.metrics.cost_R is None else np.array(study.metrics.cost_R)
    ref = np.zeros(model.system.n_states) if study.reference is None else np.array(study.reference)
    for ci, ctrl in enumerate(study.controllers):
        name = ctrl.name
        stack = store.read_stacked(name, R)
        errors = np.array([str(e) for e in stack["error"]])
        x, u, yt = stack["x"], stack["u"], stack["y_true"]
        failed = stack["failed"].astype(bool)
        valid = ~failed
        for k in ("x", "u", "x_hat", "y", "y_true", "status", "exit_code", "failed"):
            arrays[f"{name}/{k}"] = stack[k]
        arrays[f"{name}/error"] = errors
        timings[f"{name}/solve_time_s"] = stack["solve_time_s"]
        nv = int(valid.sum())
        C = len(study.constraints)
        violated = np.zeros((R, C, K), dtype=bool)
        peak = np.full((R, C), np.nan)
        for j, c in enumerate(study.constraints):
            sig = _signal(c, x, u, yt)
            with np.errstate(invalid="ignore"):
                violated[:, j, :] = ((sig < c.lower - c.tol) | (sig > c.upper + c.tol)) & valid[:, None]
                peak[valid, j] = np.max(np.abs(sig[valid]), axis=1) if nv else np.nan
        arrays[f"{name}/violated"] = violated
        kstep = violated.sum(axis=0)  # (C, K)
        arrays[f"{name}/violation_k"] = kstep
        arrays[f"{name}/violation_n"] = np.full(K, nv, dtype=np.int64)
        ph = np.full((C, K), np.nan)
        lo = np.full((C, K), np.nan)
        hi = np.full((C, K), np.nan)
        ov = violated.any(axis=2).sum(axis=0)  # (C,)
        ovci = np.full((C, 2), np.nan)
        for j, c in enumerate(study.constraints):
            e = estimate_violation(name, c.name, c.p, int(ov[j]), nv, confidence=confidence)
            violation.append(e.to_dict())
            ovci[j] = (e.ci_low, e.ci_high)
            for s in range(K):
                es = estimate_violation(name, c.name, c.p, int(kstep[j, s]), nv, step=s, confidence=confidence)
                ph[j, s], lo[j, s], hi[j, s] = es.p_hat, es.ci_low, es.ci_high
                d = es.to_dict()
                d["t_s"] = (s + 1) * study.Ts if c.signal != "input" else s * study.Ts
                per_step.append(d)
        arrays[f"{name}/violation_p_hat"] = ph
        arrays[f"{name}/violation_ci_low"] = lo
        arrays[f"{name}/violation_ci_high"] = hi
        arrays[f"{name}/overall_k"] = ov
        arrays[f"{name}/overall_ci"] = ovci
        # per-run metrics
        cost = np.full(R, np.nan)
        if Q is not None or Rw is not None:
            e = x[:, :K, :] - ref[None, None, : x.shape[2]] if x.shape[2] == ref.size else x[:, :K, :]
            cost = np.zeros(R)
            if Q is not None:
                cost = cost + np.einsum("rki,i,rki->r", e, Q, e)
            if Rw is not None:
                cost = cost + np.einsum("rki,i,rki->r", u, Rw, u)
            cost[failed] = np.nan
        ts = _settling(study, x, valid)
        arrays[f"{name}/cost"] = cost
        arrays[f"{name}/settling_time_s"] = ts
        arrays[f"{name}/peak"] = peak
        bseed = study.seed + 7919 * (ci + 1)
        metrics[name] = {
            "cost": vars(bootstrap_mean(cost, seed=bseed, confidence=confidence)),
            "settling_time_s": {**vars(bootstrap_mean(ts[np.isfinite(ts)], seed=bseed + 1, confidence=confidence)),
                                "settled_fraction": float(np.mean(np.isfinite(ts[valid]))) if nv else math.nan},
            "peak": {c.name: vars(bootstrap_mean(peak[:, j], seed=bseed + 2 + j, confidence=confidence))
                     for j, c in enumerate(study.constraints)},
        }
        exit_counts[name] = exit_code_histogram(stack["exit_code"], valid)
        st = stack["status"][valid]
        status_counts[name] = {STATUS_NAMES[i]: int(np.sum(st == i)) for i in range(len(STATUS_NAMES)) if np.any(st == i)}
        failed_runs[name] = [{"run": int(i), "error": str(errors[i])} for i in np.flatnonzero(failed)]
        faults[name] = _fault_counts(stack, failed)
        solve[name] = distribution_summary(stack["solve_time_s"][valid])
    # stored, not deflated: trajectories of floats shrink by about 10 % for 30x the time (2048 runs of
    # the arm: 57 MB in 0.14 s stored, 51 MB in 4.1 s deflated)
    write_npz(store.results_path, arrays, compress=False)
    write_npz(store.timings_path, timings, compress=False)
    # the chance constraints (6.2) bound the probability at each time step: flag per step
    flagged = []
    for v in violation:
        steps = [e["step"] for e in per_step
                 if e["above_design"] and e["controller"] == v["controller"] and e["constraint"] == v["constraint"]]
        if steps:
            flagged.append({"controller": v["controller"], "constraint": v["constraint"], "p_design": v["p_design"],
                            "steps_above_design": len(steps), "first_step": steps[0]})
    return {
        "study": study.name,
        "runs": R,
        "seed": study.seed,
        "steps": K,
        "Ts": study.Ts,
        "confidence": confidence,
        "controllers": [c.name for c in study.controllers],
        "constraints": [{"name": c.name, "signal": c.signal, "index": c.index, "lower": c.lower, "upper": c.upper,
                         "p": c.p, "tol": c.tol} for c in study.constraints],
        "violation": violation,
        "violation_per_step": per_step,
        "flagged": flagged,
        "exit_code_counts": exit_counts,
        "status_counts": status_counts,
        "failed_runs": failed_runs,
        "solver_faults": faults,
        "metrics": metrics,
        "solve_time_s": solve,
        "backends": backends,
        "config": study.to_dict(),
        "plant_target": resolved.plant_target,
        "controller_targets": dict(resolved.controller_targets),
        "versions": versions,
        "files": {"results": "results.npz", "timings": "timings.npz", "study": "study.json"},
    }
