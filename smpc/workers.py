"""Environment for worker processes: one compute thread each.

A pool of ``P`` processes on ``P`` cores whose numpy (OpenBLAS / MKL / OpenMP) or JAX (XLA) thread
pools each start a thread per core oversubscribes the machine. Measured in the gap benchmark on 2
cores: ``numpy.linalg.eigvalsh`` several times slower in a worker that had imported JAX, and a case
took 200-800 s with the default thread pools, 30-110 s with one thread per worker (together with
the JAX scan of the nonlinear segments; other jobs ran on the machine in both measurements). Spawned workers read these variables
when they import numpy / jax, i.e. when the pool starts them.
"""

from __future__ import annotations

import contextlib
import os
from typing import Iterator

__all__ = ["SINGLE_THREAD_ENV", "single_thread_workers"]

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
