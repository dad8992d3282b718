"""The ``dask`` runner: the process runner's tasks on a Dask distributed cluster (``scheduler`` = its
address, e.g. ``tcp://10.0.0.5:8786``, or a ``distributed.Client``); needs the optional ``dask`` and
``distributed`` packages on the client and on every worker, and the project importable on the workers
(same version). Each worker process builds a controller once (a per-process cache keyed by the study's
fingerprint); results come back to this process and go to the same store. Tasks are sized as the
process runner's (fixed ``chunk_size`` chunks, else :class:`~smpc.montecarlo.runners.pool.AdaptiveRuns`)."""

from __future__ import annotations

from typing import Any

from smpc.errors import ValidationError
from smpc.montecarlo.runners.base import AnyLoopRunner, RunContext
from smpc.montecarlo.runners.pool import AdaptiveRuns, TaskSource, task_results
from smpc.montecarlo.tasks import chunked, dask_task

__all__ = ["DaskRunner"]


class DaskRunner(AnyLoopRunner):
    """Runs in tasks on a Dask cluster (module notes; a :class:`~smpc.montecarlo.runners.base.Runner`)."""

    name = "dask"
    pooled = True

    def run(self, ctx: RunContext, todo: dict[str, list[int]]) -> None:
        _run_dask(ctx, todo)


def _run_dask(ctx: RunContext, todo: dict[str, list[int]]) -> None:
    resolved, loops, store, bar = ctx.resolved, ctx.loops, ctx.store, ctx.bar
    scheduler, chunk = ctx.scheduler, ctx.chunk_size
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
            source: TaskSource = AdaptiveRuns(resolved, todo)
        else:
            source = TaskSource([((dask_task, resolved, name, c), name, c) for name, idx in todo.items()
                                  for c in chunked(idx, chunk)])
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
            results = task_results(fut, name, c, source, loops, study)
            store.write_runs(name, results)
            bar.update(len(results))
            nxt = submit()
            if nxt is not None:
                ac.add(nxt)
    finally:
        if own:
            client.close()
