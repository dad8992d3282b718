"""The runners of :func:`smpc.montecarlo.engine.run_study` (``serial``, ``jax``, ``batch``, ``process``,
``dask``; see the engine's docstring): each streams its runs to the store as they finish."""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any, Iterator

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.montecarlo.batch import batch_policy_of
from smpc.montecarlo.builtins import linear_feedback_of
from smpc.montecarlo.config import Study
from smpc.montecarlo.loop import ClosedLoop, RunRecord, build_closed_loop, build_plant
from smpc.montecarlo.store import StudyStore
from smpc.montecarlo.tasks import (_batch_group, _chunks, _dask_task, _failed_arrays, _filter_gain, _groups,
                                   _padded_inputs, _pool_batch_task, _pool_task, _run_indices, _sizes, _worker_init)
from smpc.workers import interruptible_pool, single_thread_workers

if TYPE_CHECKING:  # the engine imports this module
    from smpc.montecarlo.engine import ResolvedStudy


_NA = list(SolverStatus).index(SolverStatus.NOT_APPLICABLE)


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
                                                      initargs=(resolved,)) as pool, interruptible_pool(pool) as ex:
        futs: dict[Any, tuple[str, list[int]]] = {}

        def fill() -> None:
            while len(futs) < 2 * workers:
                task = source.next()
                if task is None:
                    return
                call, name, idx = task
                futs[ex.submit(*call)] = (name, idx)

        fill()
        while futs:  # an interrupt stops the workers at once (interruptible_pool); stored runs stay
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
