"""The runners of :func:`smpc.montecarlo.engine.run_study` (``runner=``; the engine's docstring says
what each does and how ``auto`` chooses), one module each behind one interface
(:class:`~smpc.montecarlo.runners.base.Runner`), registered in :data:`RUNNER_TABLE`, which the engine
looks up. Adding a runner: a module with a ``Runner`` class, and its entry here."""

from __future__ import annotations

from smpc.montecarlo.runners.base import RunContext, Runner
from smpc.montecarlo.runners.batch import BatchRunner
from smpc.montecarlo.runners.dask import DaskRunner
from smpc.montecarlo.runners.jax import JaxRunner
from smpc.montecarlo.runners.pool import TASK_MAX_RUNS, TASK_TARGET_S
from smpc.montecarlo.runners.process import ProcessRunner
from smpc.montecarlo.runners.serial import SerialRunner

__all__ = ["RUNNER_TABLE", "TASK_MAX_RUNS", "TASK_TARGET_S", "RunContext", "Runner"]

#: runner name -> runner; the order is the order of execution of the pooled runners
RUNNER_TABLE: dict[str, Runner] = {r.name: r for r in (SerialRunner(), JaxRunner(), BatchRunner(), ProcessRunner(),
                                                        DaskRunner())}
