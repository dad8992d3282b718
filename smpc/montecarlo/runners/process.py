"""The ``process`` runner: a :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` or ``forkserver``)
with ``workers`` processes (default ``os.cpu_count()``); each worker builds (compiles) every controller of
the study once, in its initializer, and runs chunks of run indices; the parent stores each chunk's runs
as it returns. Without ``chunk_size`` the chunks follow the runs' cost
(:class:`~smpc.montecarlo.runners.pool.AdaptiveRuns`: one run first, then about
:data:`~smpc.montecarlo.runners.pool.TASK_TARGET_S` seconds of runs per chunk), so a kill loses little work."""

from __future__ import annotations

import os

from smpc.montecarlo.runners.base import AnyLoopRunner, RunContext
from smpc.montecarlo.runners.pool import AdaptiveRuns, TaskSource, pool_run
from smpc.montecarlo.tasks import chunked, pool_task

__all__ = ["ProcessRunner"]


class ProcessRunner(AnyLoopRunner):
    """Runs in chunks on a process pool (module notes; a :class:`~smpc.montecarlo.runners.base.Runner`)."""

    name = "process"
    pooled = True

    def run(self, ctx: RunContext, todo: dict[str, list[int]]) -> None:
        if not any(todo.values()):
            return
        if ctx.chunk_size is None:
            source: TaskSource = AdaptiveRuns(ctx.resolved, todo)
        else:
            source = TaskSource([((pool_task, ctx.resolved, name, c), name, c) for name, idx in todo.items()
                                 for c in chunked(idx, ctx.chunk_size)])
        pool_run(ctx.resolved, ctx.loops, ctx.store, ctx.bar, ctx.workers or (os.cpu_count() or 1), ctx.mp_context,
                 source)
