"""The process pool shared by the ``process`` and ``batch`` runners, and the task sources the pool and
the ``dask`` runner draw from: fixed chunks (:class:`TaskSource`) or chunks that follow the runs' cost
(:class:`AdaptiveRuns`)."""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any

from numpy.typing import NDArray

from smpc.montecarlo.config import Study
from smpc.montecarlo.loop import ClosedLoop
from smpc.montecarlo.store import StudyStore
from smpc.montecarlo.tasks import failed_arrays, loop_sizes, run_indices, worker_init
from smpc.workers import interruptible_pool, single_thread_workers

if TYPE_CHECKING:
    from smpc.montecarlo.resolved import ResolvedStudy

__all__ = ["TASK_MAX_RUNS", "TASK_TARGET_S", "AdaptiveRuns", "TaskSource", "input_width", "pool_run", "task_results",
           "timed_pool_task"]


class TaskSource:
    """Tasks for :func:`pool_run`: ``next()`` gives ``(call, name, indices)`` or None when none is left;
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


class AdaptiveRuns(TaskSource):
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
            return (timed_pool_task, self._resolved, name, idx), name, idx
        for name, left in self._left.items():  # only controllers waiting for their probe remain: one run
            if left:
                idx, self._left[name] = left[:1], left[1:]
                return (timed_pool_task, self._resolved, name, idx), name, idx
        return None

    def observe(self, name: str, runs: int, seconds: float) -> None:
        self._secs[name] += seconds
        self._runs[name] += runs


def timed_pool_task(resolved: ResolvedStudy, name: str,
                    indices: list[int]) -> tuple[list[dict[str, NDArray[Any]]], float]:
    """A task of :class:`AdaptiveRuns`: the runs' store arrays and the seconds they took in the worker."""
    t0 = time.perf_counter()
    out = run_indices(resolved, name, indices)
    return out, time.perf_counter() - t0


def task_results(fut: Any, name: str, idx: list[int], source: TaskSource, loops: dict[str, ClosedLoop],
                  study: Study) -> list[dict[str, NDArray[Any]]]:
    """The store arrays of a finished task (its timing reported to ``source``); a task that raised records
    its runs as failed. A dead process pool's error (``BrokenProcessPool``) propagates."""
    try:
        results = fut.result()
    except BrokenProcessPool:
        raise
    except Exception as exc:  # noqa: BLE001 - the task itself failed (e.g. a factory error): record its runs
        n, m, p, _ = loop_sizes(loops[name], study)
        return [failed_arrays(i, study.steps, n, m, p, input_width(loops[name], n), f"{type(exc).__name__}: {exc}")
                for i in idx]
    if isinstance(results, tuple):
        results, secs = results
        source.observe(name, len(idx), secs)
    return results


def pool_run(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], store: StudyStore, bar: Any, workers: int,
              context: str, source: TaskSource) -> None:
    """Run the tasks of ``source`` (``(fn, *args)`` calls returning the store arrays of their runs, or
    ``(arrays, seconds)``) in a process pool, ``2 * workers`` in flight, and store the runs as each task
    finishes; a task that raises records its runs as failed, a dead worker stops the study (rerun to
    resume)."""
    study = resolved.study
    ctx = multiprocessing.get_context(context)
    with single_thread_workers(), ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=worker_init,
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
                    results = task_results(fut, name, idx, source, loops, study)
                except BrokenProcessPool as exc:
                    raise RuntimeError(f"a worker process died ({exc}); rerun to resume the remaining runs") from exc
                store.write_runs(name, results)
                bar.update(len(results))
            fill()


def input_width(loop: ClosedLoop, n: int) -> int:
    """Width of the controller's input signal of ``loop`` (``x_hat`` of a run): the state, the estimate or the
    measurement."""
    s = loop.model.system
    if loop.feedback == "true_state":
        return n
    if loop.feedback == "estimate" and loop.estimator is not None:
        return s.n_states
    return s.n_outputs
