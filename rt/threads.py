"""One BLAS thread for the real-time processes (the rig server, the loop and the primary's child).

numpy's OpenBLAS keeps worker threads that spin-wait for work after each call: in the rig server they kept
a whole core busy (98 % of one of this machine's two cores, for ~0.07 ms of integration per 20 ms
period; 3 % with one thread), and the loop's and the primary's processes spin the same way. The
matrices of these processes are 4x4 to 200x200, where one thread is also the fastest.
:func:`single_blas_thread` limits every BLAS/OpenMP pool of the process (``threadpoolctl``) for a
block; :func:`child_environment` is the environment that a spawned child must start with (its pools
are created at its numpy import, before any code of ours runs).
"""

from __future__ import annotations

import contextlib
import os
from typing import Iterator

from threadpoolctl import threadpool_limits

__all__ = ["BLAS_ENV", "child_environment", "single_blas_thread"]

#: The variables OpenBLAS, MKL, BLIS and OpenMP read at start.
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS", "OMP_NUM_THREADS")


@contextlib.contextmanager
def single_blas_thread(enabled: bool = True) -> Iterator[None]:
    """Limit the process's BLAS and OpenMP pools to one thread inside the block (restored after it)."""
    if not enabled:
        yield
        return
    with threadpool_limits(limits=1):
        yield


@contextlib.contextmanager
def child_environment(enabled: bool = True) -> Iterator[None]:
    """``os.environ`` with :data:`BLAS_ENV` set to 1 for the block (a child started inside it inherits them);
    the previous values are restored after it."""
    if not enabled:
        yield
        return
    old = {k: os.environ.get(k) for k in BLAS_ENV}
    os.environ.update({k: "1" for k in BLAS_ENV})
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
