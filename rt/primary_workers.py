"""Where the primary of :func:`rt.loop.run_loop` runs (:mod:`rt.loop`, "Primary workers"): a thread of the
loop's process (:class:`PrimaryWorker`) or a child process built from a picklable factory
(:class:`ProcessWorker`, :func:`_primary_child`), with at most one sample in flight."""

from __future__ import annotations

import math
import multiprocessing
import os
import pickle
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from smpc.errors import SMPCError, ValidationError
from smpc.guard import PASS_THROUGH, describe_exception


class PrimaryWorkerError(SMPCError):
    """The primary's child process could not be started, or its factory failed there (the message
    holds the child's traceback)."""


class PrimaryWorker:
    """One daemon thread running ``primary.step(x)``; at most one sample in flight."""

    def __init__(self, primary: Any, reset_after_discard: bool) -> None:
        self.primary = primary
        self.reset_after_discard = reset_after_discard
        self._cv = threading.Condition()
        self._job: tuple[int, NDArray[np.float64]] | None = None
        self._busy = False
        self._result: tuple[int, Any, BaseException | None, float] | None = None
        self._consumed = True
        self._stop = False
        self.solve_times: list[float] = []  # every completed primary step (used or discarded) [s]
        self._thread = threading.Thread(target=self._run, name="smpc-primary", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                job = self._job
                assert job is not None, "the wait above ends on a job or on stop"
                k, x = job
                self._job = None
                reset = self.reset_after_discard and not self._consumed
            exc: BaseException | None = None
            res: Any = None
            t0 = time.perf_counter()
            try:
                if reset:
                    self.primary.reset()
                res = self.primary.step(x)
            except BaseException as e:  # noqa: BLE001 - any failure of the primary is the fallback's cue
                exc = e
            dt = time.perf_counter() - t0
            with self._cv:
                self.solve_times.append(dt)
                self._result = (k, res, exc, dt)
                self._consumed = False
                self._busy = False
                self._cv.notify_all()

    def submit(self, k: int, x: NDArray[np.float64]) -> bool:
        """Hand sample ``k`` to the primary; False when it is still busy with an earlier one."""
        with self._cv:
            if self._busy:
                return False
            self._busy = True
            self._result = None
            self._job = (k, x.copy())
            self._cv.notify_all()
            return True

    def wait(self, k: int, deadline_ns: int) -> tuple[Any, BaseException | None, float] | None:
        """The answer to sample ``k`` if it arrives by ``deadline_ns`` (marked consumed), else None."""
        with self._cv:
            while True:
                r = self._result
                if r is not None and r[0] == k:
                    self._consumed = True
                    return r[1], r[2], r[3]
                left = (deadline_ns - time.monotonic_ns()) / 1e9
                if left <= 0:
                    return None
                self._cv.wait(left)

    def stop(self, timeout: float = 0.0) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        if timeout > 0:
            self._thread.join(timeout)

    def alive(self) -> bool:
        """The worker thread is still running (a primary step not finished)."""
        return self._thread.is_alive()

    dead = False


@dataclass(frozen=True)
class RemoteStatus:
    """The primary's solver status as it crosses the pipe (``name`` of the ``SolverStatus``)."""

    name: str
    usable: bool


@dataclass(frozen=True)
class RemoteStep:
    """A primary ``StepResult`` reduced to what the loop uses (picklable, numpy only).

    Attributes
    ----------
    u : (m,) array
        Command [N m].
    status : RemoteStatus
    exit_code : int or None
        Algorithm 1 exit code (None when the controller has none).
    solve_time : float
        The controller's own solve time [s].
    """

    u: NDArray[np.float64]
    status: RemoteStatus
    exit_code: int | None
    solve_time: float


class RemotePrimaryError(SMPCError):
    """An exception raised by the primary in its child process (its type and text)."""


def _reduce_step(res: Any) -> RemoteStep:
    st = getattr(res, "status", None)
    name = str(getattr(st, "value", getattr(st, "name", st)))
    code = getattr(res, "exit_code", None)
    return RemoteStep(np.array(np.asarray(res.u, dtype=float).reshape(-1)),
                      RemoteStatus(name, bool(getattr(st, "usable", False))), None if code is None else int(code),
                      float(getattr(res, "solve_time", math.nan)))


def _primary_child(conn: Any, factory: Callable[[], Any], nice: int) -> None:
    """Body of the primary's child process: build, say ready, answer samples until "stop" or EOF."""
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's; it stops the child
    except (ValueError, OSError):
        pass
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    try:
        ctrl = factory()
        if not (hasattr(ctrl, "step") and hasattr(ctrl, "reset")):
            raise TypeError(f"the factory returned {type(ctrl).__name__}, not a Controller (step, reset)")
        n_in = int(getattr(ctrl, "n_inputs", -1))
        ctrl.reset()
    except BaseException:  # noqa: BLE001 - reported to the parent, which raises
        try:
            conn.send(("error", traceback.format_exc()))
        finally:
            conn.close()
        return
    conn.send(("ready", n_in, type(ctrl).__name__))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if not isinstance(msg, tuple) or not msg or msg[0] != "step":
            conn.close()
            return
        _, k, x, reset = msg
        payload: RemoteStep | None = None
        err: str | None = None
        t0 = time.perf_counter()
        try:
            if reset:
                ctrl.reset()
            payload = _reduce_step(ctrl.step(x))
        except PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - any failure of the primary (a solver panic too) is the fallback's cue
            err = describe_exception(exc)
        dt = time.perf_counter() - t0
        try:
            conn.send(("result", k, payload, err, dt))
        except (BrokenPipeError, OSError):
            return


class ProcessWorker:
    """The primary in a child process (module docstring); the interface of :class:`PrimaryWorker`."""

    def __init__(self, factory: Callable[[], Any], reset_after_discard: bool, *, start_timeout: float,
                 nice: int, context: str) -> None:
        if not callable(factory) or (hasattr(factory, "step") and hasattr(factory, "reset")):
            raise ValidationError("primary", "with primary_worker='process' expected a picklable factory (a callable "
                                             f"returning the controller, e.g. experiments.rt_primaries.Chapter6SDP), got "
                                             f"{type(factory).__name__}")
        try:
            pickle.dumps(factory)
        except Exception as exc:  # any pickling failure
            raise ValidationError("primary", f"the factory is not picklable ({exc}); use a module-level "
                                             "function or a dataclass such as experiments.rt_primaries.Chapter6SDP") from exc
        if context not in ("spawn", "forkserver"):
            raise ValidationError("mp_context", f"expected 'spawn' or 'forkserver', got {context!r}")
        self.reset_after_discard = reset_after_discard
        # the method spelled as a literal: get_context of a plain str is typed BaseContext, which has no Process
        ctx = multiprocessing.get_context("spawn") if context == "spawn" else multiprocessing.get_context("forkserver")
        self._conn, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=_primary_child, args=(child, factory, int(nice)), name="smpc-primary",
                                 daemon=True)
        self._proc.start()
        child.close()
        self._busy = False
        self._consumed = True
        self._result: tuple[int, Any, BaseException | None, float] | None = None
        self.dead = False
        self.solve_times: list[float] = []
        try:
            if not self._conn.poll(start_timeout):
                raise PrimaryWorkerError(f"the primary's process did not report ready within {start_timeout} s "
                                         "(primary_start_timeout)")
            try:
                msg = self._conn.recv()
            except (EOFError, OSError) as exc:
                self._proc.join(2.0)
                raise PrimaryWorkerError(f"the primary's process died while starting (exit code "
                                         f"{self._proc.exitcode}; a script using the 'spawn' context needs "
                                         "the `if __name__ == '__main__':` guard)") from exc
            if msg[0] == "error":
                raise PrimaryWorkerError(f"the primary's factory failed in the child process:\n{msg[1]}")
            _, self.n_inputs, self.name = msg
        except BaseException:
            self.stop(0.0)
            raise

    def _recv(self, timeout: float) -> None:
        """Take one message (waiting at most ``timeout`` s for it)."""
        try:
            if not self._conn.poll(max(0.0, timeout)):
                return
            msg = self._conn.recv()
        except (EOFError, OSError):
            self.dead, self._busy = True, False
            return
        if msg[0] == "result":
            _, k, payload, err, dt = msg
            self.solve_times.append(float(dt))
            self._result = (int(k), payload, None if err is None else RemotePrimaryError(err), float(dt))
            self._consumed = False
            self._busy = False

    def submit(self, k: int, x: NDArray[np.float64]) -> bool:
        """Hand sample ``k`` to the child; False when it is busy with an earlier one or dead."""
        while not self.dead and self._busy and self._conn.poll(0):
            self._recv(0.0)
        if self.dead or self._busy:
            return False
        reset = self.reset_after_discard and not self._consumed
        self._result = None
        try:
            self._conn.send(("step", int(k), np.array(x, dtype=float), bool(reset)))
        except (BrokenPipeError, OSError):
            self.dead = True
            return False
        self._busy = True
        self._consumed = True  # a new job: nothing pending
        return True

    def wait(self, k: int, deadline_ns: int) -> tuple[Any, BaseException | None, float] | None:
        """The answer to sample ``k`` if it arrives by ``deadline_ns`` (marked consumed), else None."""
        while True:
            r = self._result
            if r is not None and r[0] == k:
                self._consumed = True
                self._result = None
                return r[1], r[2], r[3]
            left = (deadline_ns - time.monotonic_ns()) / 1e9
            if left <= 0 or self.dead:
                if r is None and self._busy:
                    self._consumed = False  # its answer will come late: reset before the next sample
                return None
            self._recv(left)

    def stop(self, timeout: float = 0.0) -> None:
        """Ask the child to stop; SIGTERM after ``min(timeout, 1)`` s, SIGKILL after another second."""
        try:
            self._conn.send(("stop",))
        except (BrokenPipeError, OSError):
            pass
        self._proc.join(min(max(timeout, 0.05), 1.0))
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(1.0)
        self._conn.close()

    def alive(self) -> bool:
        """The child process is still running."""
        return self._proc.is_alive()
