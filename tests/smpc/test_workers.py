"""single_thread_workers: spawned workers see one-thread settings; the parent's environment is restored."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import pytest

from smpc.workers import SINGLE_THREAD_ENV, single_thread_workers


def _env(name: str) -> str | None:
    return os.environ.get(name)


def test_spawned_worker_sees_single_thread_env_and_parent_is_restored(monkeypatch: pytest.MonkeyPatch) -> None:
    for k in SINGLE_THREAD_ENV:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # a user setting is left alone
    with single_thread_workers():
        with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as ex:
            seen = {k: ex.submit(_env, k).result() for k in SINGLE_THREAD_ENV}
    assert seen["OPENBLAS_NUM_THREADS"] == "1" and seen["MKL_NUM_THREADS"] == "1"
    assert seen["OMP_NUM_THREADS"] == "3"
    assert "intra_op_parallelism_threads=1" in seen["XLA_FLAGS"]
    assert os.environ.get("OMP_NUM_THREADS") == "3"
    assert all(k not in os.environ for k in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "XLA_FLAGS"))
