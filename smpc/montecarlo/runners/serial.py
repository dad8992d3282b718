"""The ``serial`` runner: the plain per-run loop (:func:`smpc.montecarlo.loop.simulate_run`) in this
process, the reference every other runner is compared with."""

from __future__ import annotations

from smpc.montecarlo.runners.base import AnyLoopRunner, RunContext
from smpc.montecarlo.tasks import run_indices

__all__ = ["SerialRunner"]


class SerialRunner(AnyLoopRunner):
    """Every run in turn, stored as it ends (a :class:`~smpc.montecarlo.runners.base.Runner`)."""

    name = "serial"
    pooled = False

    def run(self, ctx: RunContext, todo: dict[str, list[int]]) -> None:
        for name, idx in todo.items():
            loop = ctx.loops[name]
            for i in idx:
                (arr,) = run_indices(ctx.resolved, name, [i], loop)
                ctx.store.write_run(name, i, arr)
                ctx.bar.update(1)
