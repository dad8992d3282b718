"""Environment for worker processes: one compute thread each.

A pool of ``P`` processes on ``P`` cores whose numpy (OpenBLAS / MKL / OpenMP) or JAX (XLA) thread
pools each start a thread per core oversubscribes the machine. Measured in the gap benchmark on 2
cores: ``numpy.linalg.eigvalsh`` several times slower in a worker that had imported JAX, and a case
took 200-800 s with the default thread pools, 30-110 s with one thread per worker (together with
the JAX scan of the nonlinear segments; other jobs ran on the machine in both measurements). Spawned workers read these variables
when they import numpy / jax, i.e. when the pool starts them.

Interruption. A pool's ``with`` block waits for its running tasks when it is left by an exception
(a Ctrl-C during a gap benchmark waited for cases of 30-100 s), and SIGTERM's default action ends
the parent at once and leaves its workers running their cases (measured: two orphans computing on
for minutes). :func:`interruptible_pool` terminates the workers when its block raises;
:func:`sigterm_raises` turns SIGTERM into ``KeyboardInterrupt`` so that it does.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Iterator

__all__ = ["SINGLE_THREAD_ENV", "single_thread_workers", "interruptible_pool", "sigterm_raises"]

#: set for the workers unless the user set them already
SINGLE_THREAD_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                     "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"}


@contextlib.contextmanager
def single_thread_workers() -> Iterator[None]:
    """Within the block, processes started by ``spawn`` / ``forkserver`` get one compute thread each.

    Variables the user has set are left alone; the previous environment is restored on exit. Keep
    the pool's submissions inside the block: a process pool starts its workers at the first submits.
    """
    added = {k: v for k, v in SINGLE_THREAD_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextlib.contextmanager
def interruptible_pool(ex: ProcessPoolExecutor) -> Iterator[ProcessPoolExecutor]:
    """Within the block, any exception (``KeyboardInterrupt`` included) cancels the pool's pending tasks and
    terminates its workers before it propagates, so no worker runs on; what the caller stored stays."""
    try:
        yield ex
    except BaseException:
        stop = getattr(ex, "terminate_workers", None)  # Python >= 3.14: cancels, shuts down and terminates
        if stop is not None:
            stop()
            raise
        procs = list(ex._processes.values()) if isinstance(getattr(ex, "_processes", None), dict) else []
        ex.shutdown(wait=False, cancel_futures=True)  # CPython < 3.14 keeps its workers in ``_processes``
        for p in procs:
            if p.is_alive():
                p.terminate()
        raise


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """Within the block, SIGTERM raises ``KeyboardInterrupt`` in the main thread (elsewhere: no change)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
