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


_SCRIPT = """
import multiprocessing, sys, time
from concurrent.futures import ProcessPoolExecutor
from smpc.workers import interruptible_pool, sigterm_raises
if __name__ == "__main__":
    with sigterm_raises():
        try:
            with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool, \\
                    interruptible_pool(pool) as ex:
                futs = [ex.submit(time.sleep, 60) for _ in range(4)]
                while len(getattr(ex, "_processes", {}) or {}) < 2:
                    time.sleep(0.05)
                time.sleep(1.0)  # the workers have taken their first tasks
                print(" ".join(str(p) for p in ex._processes), flush=True)
                futs[0].result()
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(3)
"""


def test_sigterm_stops_the_pool_workers_at_once(tmp_path) -> None:  # noqa: ANN001
    # reason: SIGTERM's default action would end the parent alone and leave both workers sleeping their 60 s
    # tasks; under sigterm_raises + interruptible_pool the parent exits within seconds and no worker is left
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "pool.py"
    script.write_text(_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 3 and "interrupted" in out
    assert time.monotonic() - t0 < 10.0
    time.sleep(0.5)
    for pid in pids:  # each worker is gone (or a zombie about to be reaped, never running)
        try:
            state = open(f"/proc/{pid}/stat").read().split()[2]
        except FileNotFoundError:
            continue
        assert state == "Z", (pid, state)
