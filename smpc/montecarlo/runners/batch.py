"""The ``batch`` runner: :mod:`smpc.montecarlo.batch` for memoryless controllers that answer many states in
one call (``controller.batch_policy()``, e.g. the compiled offline-tightened QP SMPC) on a linear plant.

Runs go in groups of the study's fixed group size (run ``i`` in group ``i // chunk``, padded, as for
``jax``; default :func:`batch_chunk`, recorded in study.json and kept when the study is resumed or
extended, whatever ``workers`` is then), one policy call per time step of a group. With ``workers > 1``
the groups are spread over threads of this process when every policy releases the GIL
(:func:`batch_threads`), else over a process pool (one compiled controller per worker).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from smpc.montecarlo.batch import batch_policy_of
from smpc.montecarlo.loop import ClosedLoop, build_closed_loop, build_plant
from smpc.montecarlo.runners.base import RunContext
from smpc.montecarlo.runners.pool import TaskSource, input_width, pool_run
from smpc.montecarlo.store import StudyStore
from smpc.montecarlo.tasks import batch_group, failed_arrays, fixed_groups, loop_sizes, pool_batch_task

if TYPE_CHECKING:
    from smpc.montecarlo.resolved import ResolvedStudy

__all__ = ["BATCH_CHUNK", "BatchRunner", "batch_chunk", "batch_threads"]

BATCH_CHUNK = 256  #: largest default group of the ``batch`` runner (see :func:`batch_chunk`)


def batch_chunk(runs: int, workers: int) -> int:
    """Default group size of the batch runner for a new study: large groups amortise the per-step
    Python work over more runs (64 -> 256 runs: about 1.5x the steps per second of a worker), but
    every worker should get two groups or more. Fixed when the study is created (study.json
    ``chunk_sizes``), so that resuming with other workers keeps the grouping."""
    return int(min(BATCH_CHUNK, max(32, math.ceil(runs / (2 * max(1, workers))))))


class BatchRunner:
    """Padded groups through one batch-policy call per step (module notes; a
    :class:`~smpc.montecarlo.runners.base.Runner`)."""

    name = "batch"
    pooled = True
    requirement = ("has no batch policy on a linear plant (controller.batch_policy(), zero reference): "
                   "it cannot use the batch runner")

    def accepts(self, loop: ClosedLoop) -> bool:
        return (loop.model.plant is None and batch_policy_of(loop.controller) is not None
                and (loop.reference is None or not np.any(loop.reference))
                and (loop.feedback in ("true_state", "measurement")
                     or (loop.feedback == "estimate" and loop.estimator is not None)))

    def default_chunk(self, runs: int, workers: int) -> int | None:
        return batch_chunk(runs, workers)

    def run(self, ctx: RunContext, todo: dict[str, list[int]]) -> None:
        resolved, loops, store, bar = ctx.resolved, ctx.loops, ctx.store, ctx.bar
        workers, chunk = ctx.workers or 1, int(ctx.chunks[self.name])
        tasks = []
        for name, idx in todo.items():
            tasks += [(name, g, gi) for g, gi in fixed_groups(idx, chunk)]
        if workers <= 1 or len(tasks) <= 1:
            for name, g, gi in tasks:
                store.write_runs(name, batch_group(resolved, name, g, gi, chunk, loops[name]))
                bar.update(len(gi))
            return
        if all(getattr(batch_policy_of(loops[name].controller), "releases_gil", False) for name in todo if todo[name]):
            batch_threads(resolved, loops, tasks, store, bar, workers, chunk)
            return
        pool_run(resolved, loops, store, bar, workers, ctx.mp_context,
                 TaskSource([((pool_batch_task, resolved, name, g, gi, chunk), name, gi) for name, g, gi in tasks]))


def batch_threads(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], tasks: list[tuple[str, int, list[int]]],
                   store: StudyStore, bar: Any, workers: int, chunk: int) -> None:
    """The groups of batch policies whose solve runs outside the GIL (the compiled C ladder, called
    through ctypes) on ``workers`` threads of this process: no worker start-up (imports, controller
    build: about 2 s per process) and no pickling of the results. Each thread has its own closed loop,
    i.e. its own controller (the compiled QP ladder's library keeps static state, one private copy
    each): the first thread uses the study's, the others build theirs when they start. The groups are
    the same as in every other runner, so the results are bit-identical. The main thread stores the runs
    as groups finish; on Ctrl-C the threads stop after their current group (the stored groups are kept).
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
                done.put((name, gi, batch_group(resolved, name, g, gi, chunk, mine[name])))
            except BaseException as exc:  # noqa: BLE001 - handed to the main thread
                done.put((name, gi, exc))

    threads = [threading.Thread(target=work, args=(mine,), name=f"smpc-batch-{k}", daemon=True)
               for k, mine in enumerate(own)]
    for thread in threads:
        thread.start()
    try:
        for _ in range(len(tasks)):
            name, gi, res = done.get()
            if isinstance(res, BaseException):
                n, m, p, _ = loop_sizes(loops[name], study)
                err = f"{type(res).__name__}: {res}"
                res = [failed_arrays(i, study.steps, n, m, p, input_width(loops[name], n), err) for i in gi]
            store.write_runs(name, res)
            bar.update(len(res))
    finally:
        stop.set()
        for thread in threads:
            thread.join()
