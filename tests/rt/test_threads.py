"""rt.threads: one BLAS thread inside the block, the environment a spawned child starts with, both restored."""

from __future__ import annotations

import multiprocessing
import os

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from rt.threads import BLAS_ENV, child_environment, single_blas_thread


def _blas_threads() -> list[int]:
    return [int(d["num_threads"]) for d in threadpool_info() if d.get("user_api") == "blas"]


def _child_blas_threads(q) -> None:  # noqa: ANN001 - runs in the spawned child
    import numpy  # noqa: F401 - creates the child's BLAS pool from its environment
    q.put((_blas_threads(), os.environ.get("OPENBLAS_NUM_THREADS")))


def test_single_blas_thread_limits_the_pool_and_restores_it() -> None:
    """Inside the block every BLAS pool has one thread (numpy's OpenBLAS: the spinning workers that took a core
    in the rig server); after it the pools have their previous sizes again."""
    np.ones((4, 4)) @ np.ones((4, 4))
    with threadpool_limits(limits=2):  # a known pool size above one, whatever the environment set
        before = _blas_threads()
        # numpy's BLAS is visible to threadpoolctl and takes 2; a pool that another library loaded while
        # OPENBLAS_NUM_THREADS=1 was set (a child_environment block earlier in the session) cannot grow past 1
        assert before and max(before) == 2 and all(t in (1, 2) for t in before)
        with single_blas_thread():
            assert _blas_threads() == [1] * len(before)
        assert _blas_threads() == before
        with single_blas_thread(enabled=False):
            assert _blas_threads() == before


def test_a_child_spawned_inside_child_environment_starts_with_one_thread() -> None:
    """The variables are set for the block only (restored, including absent ones), and a child spawned inside
    it creates its BLAS pool with one thread."""
    old = {k: os.environ.get(k) for k in BLAS_ENV}
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    with child_environment():
        assert all(os.environ[k] == "1" for k in BLAS_ENV)
        p = ctx.Process(target=_child_blas_threads, args=(q,))
        p.start()
    threads, env = q.get(timeout=60)
    p.join(30)
    assert env == "1" and threads and all(t == 1 for t in threads)
    assert {k: os.environ.get(k) for k in BLAS_ENV} == old
