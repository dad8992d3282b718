"""The Python real-time loop: a slow primary controller (the SDP SMPC) guarded by a fast fallback.

Period ``k`` has the absolute start ``t_k = t_0 + k Ts`` (``time.monotonic_ns``; ``t_0`` is the
arrival of the first measurement minus ``phase_lead``) and the **deadline** ``t_k + Ts``:

1. sleep until ``t_k``; **read** the newest measurement, waiting at most until ``t_k + read_timeout``;
2. the :class:`rt.safety.SafetySupervisor` judges it (non-finite / stale / rig lost);
3. **estimate** (Kalman filter; a bad sample is not used: the estimate is propagated open loop);
4. the **primary** controller (any :class:`smpc.controllers.Controller`, e.g.
   :class:`smpc.stochastic.StochasticMPC`) is handed the estimate in its worker (a thread of
   this process, or a child process, see below); meanwhile the **fallback** (the compiled QP
   through :class:`rt.binding.CController` or :class:`smpc.tightened.TightenedSMPC` in Python)
   answers in the loop's own thread;
5. the primary's answer is used when it arrives by ``t_k + budget`` with a usable status and a
   finite command; otherwise (late, busy with an earlier sample, exception, unusable status,
   dead worker) the fallback acts;
6. the supervisor **clamps** (``|u| <= tau_max``, finite) or imposes the latched safe state (zero
   torque); the command is **written**, then logged.

A primary that is still busy with an earlier sample is not interrupted; its late answer is
discarded, and by default the primary is ``reset()`` before its next sample, because its internal
memory (the SDP's stability memory) assumed its own command was applied.

Primary workers
---------------
``primary_worker="thread"`` (default): ``primary`` is a Controller object and ``step`` runs in a
daemon thread of this process. While the loop runs, ``sys.setswitchinterval(switch_interval)``
(1 ms) bounds how long a *Python-level* primary can keep the loop's thread waiting; but a primary
whose C extensions hold the GIL (the cvxpy / SDP solve of :class:`smpc.stochastic.StochasticMPC`
holds it for up to ~200 ms) stalls the loop's thread as long as they do and those steps miss
their deadline. Use the thread worker for primaries that are pure Python or release the GIL.

``primary_worker="process"``: ``primary`` is a **picklable factory** (a zero-argument callable
returning the Controller, e.g. :class:`experiments.rt_primaries.Chapter6SDP`; SDP problems are not
picklable, so the controller is built in the child). A child process (``multiprocessing``
context ``mp_context``, ``"spawn"`` by default, or ``"forkserver"``) builds it, runs ``nice``
``primary_nice`` (the loop's process keeps the CPU first) and answers over a ``Pipe``: the loop
sends ``(k, x, reset)``, the child answers ``(k, u, usable, status, exit code, compute time)``
or the exception's text. :func:`run_loop` waits for the child's "ready" (at most
``primary_start_timeout``, construction and warm-up are not part of the run) before it starts
the rig; a factory that raises is reported as :class:`PrimaryWorkerError` with the child's
traceback. The rules are those of the thread worker: at most one sample in flight, an answer
after ``t_k + budget`` is discarded (and the primary reset before its next sample); a child that
dies is counted (``primary_died``) and the fallback answers from then on. The child is stopped
at the end of the loop and on any error (``stop``, then SIGTERM, then SIGKILL). The loop's
thread never waits on the child's GIL, so a slow SDP costs the loop nothing but the wait up to
the budget.

Outputs
-------
- ``log_path``: the rig log CSV (:mod:`plants.flexible_arm.logs` format ``t,u,theta,w_tip``;
  ``t = k Ts``; ``u`` the command written; ``theta, w_tip`` the last finite measurement),
  written row by row and flushed (complete lines, one ``write`` call) at least every
  ``flush_every`` seconds, so a killed process loses at most that much;
- ``<stem>_timing.csv`` next to it, flushed with it: per step ``k, t_wake_s, wake_late_us,
  compute_us, slack_us, miss, fresh, acted, exit_code, primary_exit, primary_us, safety, meas_seq``;
- the JSON sidecar ``<stem>.json`` (``Ts``, ``units``, the configuration, ``status: "running"``)
  written at the start and rewritten at the end with the counters of :class:`LoopResult`.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import pickle
import signal
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt.rig import Measurement, Rig
from rt.safety import SAFE_LATCHED, SAFE_NONFINITE, SafetyConfig, SafetySupervisor, describe_flags
from smpc.errors import SMPCError, ValidationError
from smpc.guard import PASS_THROUGH, describe_exception

__all__ = ["ACTED_PRIMARY", "ACTED_FALLBACK", "ACTED_SAFE", "ACTED_NAMES", "FallbackAnswer", "Fallback", "CFallback",
           "PyFallback", "as_fallback", "LoopEstimator", "make_estimator", "LoopConfig", "LoopResult", "run_loop",
           "PRIMARY_WORKERS", "PrimaryWorkerError", "RemoteStatus", "RemoteStep"]

ACTED_PRIMARY, ACTED_FALLBACK, ACTED_SAFE = 0, 1, 2
ACTED_NAMES = {ACTED_PRIMARY: "primary", ACTED_FALLBACK: "fallback", ACTED_SAFE: "safe"}
#: exit codes of the offline-tightened QP that are usable answers (7: saturated LQR, 8: safe state)
_QP_USABLE_CODES = (0, 1, 3, 4)
#: where the primary runs (module docstring, "Primary workers")
PRIMARY_WORKERS = ("thread", "process")


class PrimaryWorkerError(SMPCError):
    """The primary's child process could not be started, or its factory failed there (the message
    holds the child's traceback)."""


# ---------------------------------------------------------------------------------------- fallback adapters
@dataclass(frozen=True)
class FallbackAnswer:
    """The fallback's command at one sample.

    Attributes
    ----------
    u : (m,) array
        Command [N m].
    usable : bool
        A solved QP level (False for the saturated-LQR law: a failure for the supervisor).
    exit_code : int
        0, 1, 3, 4 (QP level), 7 (saturated LQR), 8 (safe state, C only).
    """

    u: NDArray[np.float64]
    usable: bool
    exit_code: int


class Fallback(Protocol):
    """What the loop needs from a fallback: a fast, always-answering law of the state estimate."""

    name: str
    n_inputs: int

    def solve(self, x: NDArray[np.float64]) -> FallbackAnswer:
        ...


class CFallback:
    """The compiled QP ladder of a bundle at the loop's state estimate (``CController.solve_state``).

    The C library's own Kalman filter and latching are not used: the loop estimates and supervises.
    """

    name = "c_qp"

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.n_inputs = int(controller.nu)

    def solve(self, x: NDArray[np.float64]) -> FallbackAnswer:
        r = self.controller.solve_state(x)
        return FallbackAnswer(np.array(r.u), r.exit_code in _QP_USABLE_CODES, int(r.exit_code))


class PyFallback:
    """A Python controller as the fallback (:class:`smpc.tightened.TightenedSMPC`, or any Controller)."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.n_inputs = int(controller.n_inputs)
        self.name = type(controller).__name__

    def solve(self, x: NDArray[np.float64]) -> FallbackAnswer:
        r = self.controller.step(x)
        u = np.asarray(r.u, dtype=float).reshape(-1)
        usable = bool(r.status.usable) and not r.info.get("fallback", False) and bool(np.all(np.isfinite(u)))
        return FallbackAnswer(u, usable, -1 if r.exit_code is None else int(r.exit_code))


def as_fallback(obj: Any) -> Fallback:
    """Wrap a :class:`rt.binding.CController` (:class:`CFallback`) or a Controller (:class:`PyFallback`)."""
    if hasattr(obj, "solve") and hasattr(obj, "n_inputs") and hasattr(obj, "name"):
        return obj  # already a Fallback
    if hasattr(obj, "solve_state") and hasattr(obj, "nu"):
        return CFallback(obj)
    if hasattr(obj, "step") and hasattr(obj, "n_inputs"):
        return PyFallback(obj)
    raise ValidationError("fallback", f"expected a CController, a Controller or a Fallback, got {type(obj).__name__}")


# ---------------------------------------------------------------------------------------- estimator
class LoopEstimator:
    """A Kalman filter (:class:`smpc.kalman.KalmanFilter`) with the loop's bad-sample rule.

    The first good measurement initialises the prior with ``pinv(C) y`` (as the C controller does);
    a bad sample (``y is None``) propagates the estimate open loop, ``x = A x + B u_prev``.
    """

    def __init__(self, kalman: Any) -> None:
        s = getattr(kalman, "system", None)
        if s is None or not hasattr(kalman, "update") or not hasattr(kalman, "reset"):
            raise ValidationError("estimator", f"expected a KalmanFilter, got {type(kalman).__name__}")
        self.kf = kalman
        self.A, self.B, self.C = np.asarray(s.A), np.asarray(s.B), np.asarray(s.C)
        self.n_states = int(self.A.shape[0])
        self.reset()

    def reset(self) -> None:
        self.x: NDArray[np.float64] | None = None
        self._coasting = False

    def step(self, y: NDArray[np.float64] | None, u_prev: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """The estimate ``x(k|k)`` (``None`` until the first good measurement)."""
        if self.x is None:
            if y is None:
                return None
            self.kf.reset(x0=np.linalg.pinv(self.C) @ y)
            self.x = np.asarray(self.kf.update(y), dtype=float)
        elif y is None:
            self.x = self.A @ self.x + self.B @ u_prev
            self._coasting = True
        elif self._coasting:
            self.kf.reset(x0=self.A @ self.x + self.B @ u_prev)
            self.x = np.asarray(self.kf.update(y), dtype=float)
            self._coasting = False
        else:
            self.x = np.asarray(self.kf.estimate(y, u_prev), dtype=float)
        return self.x.copy()


def make_estimator(system: Any, W: ArrayLike, Rn: ArrayLike = (1e-6, 1e-6)) -> LoopEstimator:
    """Steady-state Kalman filter of ``system`` with ``Qn = F W F' + 1e-12 I`` (as ``smpc rt build``).

    Parameters
    ----------
    system : LTISystem
        Discrete model with ``F``.
    W : float or (q, q) array
        Disturbance covariance.
    Rn : sequence of float
        Measurement variances (one per output).
    """
    from smpc.kalman import KalmanFilter

    Wm = np.atleast_2d(np.asarray(W, dtype=float))
    Qn = system.F @ Wm @ system.F.T + 1e-12 * np.eye(system.n_states)
    Rv = np.asarray(Rn, dtype=float).reshape(-1)
    if Rv.size != system.n_outputs:
        raise ValidationError("Rn", f"expected {system.n_outputs} variances (one per output), got {Rv.size}")
    return LoopEstimator(KalmanFilter(system, Qn, np.diag(Rv)))


# ---------------------------------------------------------------------------------------- config and result
def _positive(name: str, v: Any, *, allow_inf: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or (not allow_inf and not math.isfinite(v)):
        raise ValidationError(name, f"expected a positive finite number [s], got {v!r}")
    return float(v)


@dataclass(frozen=True)
class LoopConfig:
    """Timing and safety of :func:`run_loop`.

    Parameters
    ----------
    Ts : float
        Period [s].
    duration : float
        Run length [s] (``round(duration / Ts)`` steps).
    budget : float
        The primary's answer must arrive by ``t_k + budget`` [s]; ``0 < budget < Ts``.
    read_timeout : float or None
        Wait for a measurement until ``t_k + read_timeout`` [s] (default ``Ts / 4``); ``< budget``.
    flush_every : float
        Flush the logs at least this often [s].
    switch_interval : float or None
        ``sys.setswitchinterval`` while running [s] (None: leave it).
    reset_primary_after_discard : bool
        ``primary.reset()`` before its next sample after a late answer was discarded.
    phase_lead : float
        ``t_0`` = arrival of the first measurement minus this [s].
    safety : SafetyConfig
    primary_worker : {"thread", "process"}
        Where the primary runs (module docstring); ``"process"`` takes a picklable factory.
    """

    Ts: float = 0.02
    duration: float = 5.0
    budget: float = 0.012
    read_timeout: float | None = None
    flush_every: float = 1.0
    switch_interval: float | None = 1e-3
    reset_primary_after_discard: bool = True
    phase_lead: float = 1e-3
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    primary_worker: str = "thread"

    def __post_init__(self) -> None:
        Ts = _positive("Ts", self.Ts)
        _positive("duration", self.duration)
        b = _positive("budget", self.budget)
        if b >= Ts:
            raise ValidationError("budget", f"expected less than Ts = {Ts} s (the command is written within the period), got {b}")
        if self.read_timeout is not None:
            r = _positive("read_timeout", self.read_timeout)
            if r >= b:
                raise ValidationError("read_timeout", f"expected less than the budget {b} s, got {r}")
        _positive("flush_every", self.flush_every)
        if self.switch_interval is not None:
            _positive("switch_interval", self.switch_interval)
        if isinstance(self.phase_lead, bool) or not isinstance(self.phase_lead, (int, float)) or not 0 <= self.phase_lead < Ts:
            raise ValidationError("phase_lead", f"expected 0 <= phase_lead < Ts, got {self.phase_lead!r}")
        if not isinstance(self.safety, SafetyConfig):
            raise ValidationError("safety", f"expected a SafetyConfig, got {type(self.safety).__name__}")
        if self.primary_worker not in PRIMARY_WORKERS:
            raise ValidationError("primary_worker", f"expected one of {list(PRIMARY_WORKERS)}, got {self.primary_worker!r}")

    @property
    def steps(self) -> int:
        return max(1, int(round(self.duration / self.Ts)))

    @property
    def read_timeout_s(self) -> float:
        return self.Ts / 4 if self.read_timeout is None else float(self.read_timeout)


@dataclass(frozen=True)
class LoopResult:
    """Per-step records (arrays of length ``steps``) and counters of one run.

    Attributes
    ----------
    t : (K,) array
        Nominal sample times ``k Ts`` [s] (the log's ``t``).
    t_wake, t_write : (K,) arrays
        Wake-up and command-written times relative to ``t_0`` [s].
    wake_late : (K,) array
        ``t_wake - k Ts`` [s] (the scheduling jitter).
    compute : (K,) array
        Wake-up to command written [s].
    slack : (K,) array
        Deadline minus the write time [s] (negative: missed).
    primary_time : (K,) array
        The primary's compute time when it answered within the step [s] (NaN otherwise).
    acted : (K,) int array
        :data:`ACTED_PRIMARY`, :data:`ACTED_FALLBACK` or :data:`ACTED_SAFE`.
    exit_code : (K,) int array
        Exit code of the acting controller (-1: none; the primary's Algorithm 1 codes 0-6,
        the fallback's 0, 1, 3, 4, 7).
    primary_exit : (K,) int array
        The primary's exit code when it answered within the step (-1 otherwise).
    safety : (K,) int array
        :mod:`rt.safety` flags of the written command.
    miss : (K,) bool array
        The command was written after the deadline.
    fresh : (K,) bool array
        A new measurement was used.
    meas_seq : (K,) int array
        Sequence number of the measurement answered (0: none yet).
    u : (K,) array
        Command written [N m].
    y : (K, p) array
        Measurement read (NaN when none arrived).
    xhat : (K, n) array
        State estimate (NaN before the first good measurement).
    steps, deadline_misses, primary_steps, fallback_steps, safe_steps : int
        Counts over the run.
    primary_late : int
        Samples the primary was given but did not answer by the budget.
    primary_busy : int
        Samples the primary could not be given (still busy with an earlier one).
    primary_errors, primary_unusable : int
        Primary answers that raised / had an unusable status or non-finite command.
    fallback_errors : int
        Fallback exceptions.
    primary_solve_times : (S,) array
        Compute time of every primary step that completed during the run, used or discarded [s].
    latched : bool
        The safe state was latched at the end; ``latch_reason`` its flags.
    stop_reason : str
        ``"duration"``, ``"rig_lost"``, ``"interrupted"`` or ``"stopped"``.
    log_path, timing_path : Path
    primary_worker : str
        ``"thread"`` or ``"process"`` (``"none"`` without a primary).
    primary_died : bool
        The primary's child process died during the run (process worker).
    """

    t: NDArray[np.float64]
    t_wake: NDArray[np.float64]
    t_write: NDArray[np.float64]
    wake_late: NDArray[np.float64]
    compute: NDArray[np.float64]
    slack: NDArray[np.float64]
    primary_time: NDArray[np.float64]
    acted: NDArray[np.int64]
    exit_code: NDArray[np.int64]
    primary_exit: NDArray[np.int64]
    safety: NDArray[np.int64]
    miss: NDArray[np.bool_]
    fresh: NDArray[np.bool_]
    meas_seq: NDArray[np.int64]
    u: NDArray[np.float64]
    y: NDArray[np.float64]
    xhat: NDArray[np.float64]
    steps: int
    deadline_misses: int
    primary_steps: int
    fallback_steps: int
    safe_steps: int
    primary_late: int
    primary_busy: int
    primary_errors: int
    primary_unusable: int
    fallback_errors: int
    primary_solve_times: NDArray[np.float64]
    latched: bool
    latch_reason: int
    stop_reason: str
    log_path: Path
    timing_path: Path
    primary_worker: str = "thread"
    primary_died: bool = False

    @property
    def fallback_share(self) -> float:
        """Fraction of steps the fallback acted."""
        return self.fallback_steps / self.steps if self.steps else 0.0

    def summary(self) -> dict[str, Any]:
        """Counters and timing statistics (JSON-ready; also in the sidecar)."""
        def q(a: NDArray[np.float64], p: float) -> float | None:
            a = a[np.isfinite(a)]
            return float(np.percentile(a, p)) if a.size else None

        return {"steps": self.steps, "deadline_misses": self.deadline_misses, "primary_steps": self.primary_steps,
                "fallback_steps": self.fallback_steps, "safe_steps": self.safe_steps,
                "fallback_share": self.fallback_share,
                "stale_steps": int(np.sum(~self.fresh)),
                "nonfinite_steps": int(np.sum((self.safety & SAFE_NONFINITE) != 0)),
                "primary_late": self.primary_late,
                "primary_busy": self.primary_busy, "primary_errors": self.primary_errors,
                "primary_unusable": self.primary_unusable, "fallback_errors": self.fallback_errors,
                "latched": self.latched, "latch_reason": describe_flags(self.latch_reason),
                "stop_reason": self.stop_reason, "primary_worker": self.primary_worker,
                "primary_died": self.primary_died,
                "wake_late_us": {"median": _us(q(self.wake_late, 50)), "p99": _us(q(self.wake_late, 99)),
                                 "max": _us(q(self.wake_late, 100))},
                "compute_us": {"median": _us(q(self.compute, 50)), "p99": _us(q(self.compute, 99)),
                               "max": _us(q(self.compute, 100))},
                "min_slack_us": _us(q(self.slack, 0)),
                "primary_time_ms": {"median": _ms(q(self.primary_time, 50)), "max": _ms(q(self.primary_time, 100))},
                "primary_solves": int(self.primary_solve_times.size),
                "primary_solve_ms": {"median": _ms(q(self.primary_solve_times, 50)),
                                     "max": _ms(q(self.primary_solve_times, 100))}}


def _us(v: float | None) -> float | None:
    return None if v is None else round(v * 1e6, 3)


def _ms(v: float | None) -> float | None:
    return None if v is None else round(v * 1e3, 4)


# ---------------------------------------------------------------------------------------- primary worker
class _PrimaryWorker:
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
                k, x = self._job  # type: ignore[misc]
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


# ---------------------------------------------------------------------------------------- process worker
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


class _ProcessWorker:
    """The primary in a child process (module docstring); the interface of :class:`_PrimaryWorker`."""

    def __init__(self, factory: Callable[[], Any], reset_after_discard: bool, *, start_timeout: float,
                 nice: int, context: str) -> None:
        if not callable(factory) or (hasattr(factory, "step") and hasattr(factory, "reset")):
            raise ValidationError("primary", "with primary_worker='process' expected a picklable factory (a callable "
                                             f"returning the controller, e.g. experiments.rt_primaries.Chapter6SDP), got "
                                             f"{type(factory).__name__}")
        try:
            pickle.dumps(factory)
        except Exception as exc:  # noqa: BLE001 - any pickling failure
            raise ValidationError("primary", f"the factory is not picklable ({exc}); use a module-level "
                                             "function or a dataclass such as experiments.rt_primaries.Chapter6SDP") from exc
        if context not in ("spawn", "forkserver"):
            raise ValidationError("mp_context", f"expected 'spawn' or 'forkserver', got {context!r}")
        self.reset_after_discard = reset_after_discard
        ctx = multiprocessing.get_context(context)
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


# ---------------------------------------------------------------------------------------- log writer
def _atomic_json(path: Path, obj: Any) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(obj, indent=2, default=str) + "\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class _Lines:
    """An append-only text file written in complete lines, one ``os.write`` per flush."""

    def __init__(self, path: Path, header: str) -> None:
        self.path = path
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._buf: list[str] = []
        self._write(header + "\n")

    def _write(self, text: str) -> None:
        data = text.encode()
        while data:
            n = os.write(self._fd, data)
            data = data[n:]

    def add(self, line: str) -> None:
        self._buf.append(line + "\n")

    def flush(self) -> None:
        if self._buf:
            text, self._buf = "".join(self._buf), []
            self._write(text)

    def close(self) -> None:
        if self._fd >= 0:
            self.flush()
            os.close(self._fd)
            self._fd = -1


_TIMING_HEADER = ("k,t_wake_s,wake_late_us,compute_us,slack_us,miss,fresh,acted,exit_code,primary_exit,primary_us,"
                  "safety,meas_seq")


# ---------------------------------------------------------------------------------------- the loop
def _sleep_until(t_ns: int) -> None:
    while True:
        left = t_ns - time.monotonic_ns()
        if left <= 0:
            return
        time.sleep(left / 1e9)


def _set_fifo(priority: int) -> tuple[int, int] | None:
    """SCHED_FIFO for the calling thread; the previous (policy, priority), or None when refused."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= 99:
        raise ValidationError("rt_priority", f"expected 1..99, got {priority!r}")
    if not hasattr(os, "sched_setscheduler"):
        return None
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError):
        return None
    return old


def _restore_sched(old: tuple[int, int]) -> None:
    try:
        os.sched_setscheduler(0, old[0], os.sched_param(old[1]))
    except (PermissionError, OSError):
        pass


def _primary_answer(res: Any, n_inputs: int) -> tuple[NDArray[np.float64] | None, int]:
    """(command, exit code) of a primary StepResult; command None when it is not usable."""
    code = -1 if getattr(res, "exit_code", None) is None else int(res.exit_code)
    try:
        u = np.asarray(res.u, dtype=float).reshape(-1)
        ok = bool(res.status.usable) and u.shape == (n_inputs,) and bool(np.all(np.isfinite(u)))
    except Exception:  # noqa: BLE001 - a malformed answer is unusable
        return None, code
    return (u if ok else None), code


def run_loop(rig: Rig, primary: Any, fallback: Any, *, Ts: float, duration: float, budget: float,
             log_path: str | Path, estimator: LoopEstimator, safety: SafetyConfig = SafetyConfig(),
             read_timeout: float | None = None, flush_every: float = 1.0, switch_interval: float | None = 1e-3,
             reset_primary_after_discard: bool = True, phase_lead: float = 1e-3,
             rt_priority: int | None = None, primary_join_timeout: float = 5.0, metadata: dict[str, Any] | None = None,
             stop: threading.Event | None = None, on_step: Callable[[int], None] | None = None,
             primary_worker: str = "thread", primary_start_timeout: float = 300.0, primary_nice: int = 10,
             mp_context: str = "spawn") -> LoopResult:
    """Run the real-time loop (module docstring) for ``duration`` seconds.

    Parameters
    ----------
    rig : Rig
        :class:`rt.rig.InProcessRig` or :class:`rt.rig.UDPRig` (``start()`` is called here,
        ``close()`` at the end).
    primary : Controller, factory or None
        The slow controller (``step(x) -> StepResult``, ``reset()``); with
        ``primary_worker="process"`` a picklable zero-argument callable that builds it in the child
        (:mod:`experiments.rt_primaries`); None: the fallback alone.
    fallback : CController, Controller or Fallback
        The fast law (:func:`as_fallback`).
    Ts, duration, budget, read_timeout, flush_every, switch_interval, reset_primary_after_discard, phase_lead, safety
        See :class:`LoopConfig`.
    log_path : path
        The rig-log CSV (the timing CSV and the sidecar go next to it).
    estimator : LoopEstimator
        From :func:`make_estimator` (or a :class:`LoopEstimator` around a Kalman filter).
    rt_priority : int, optional
        Run the loop's thread (only it: the primary's worker keeps the normal policy) under
        ``SCHED_FIFO`` with this priority (1-99) while it runs, when the OS allows it (root or
        ``CAP_SYS_NICE``); refused silently otherwise (``"rt_priority": false`` in the sidecar).
    primary_join_timeout : float
        At the end, wait this long [s] for a primary still computing a (discarded) answer, so the
        primary object is not in use when this function returns (``primary_running_at_end`` in
        the sidecar says when it still was).
    metadata : dict, optional
        Extra sidecar entries (``controller``, ``effects``, ``seed``...).
    stop : threading.Event, optional
        Set it to end the run after the current step (``stop_reason = "stopped"``).
    on_step : callable, optional
        ``on_step(k)`` after step ``k`` was written (monitoring, fault injection; keep it short).
    primary_worker : {"thread", "process"}
        Where the primary runs (module docstring, "Primary workers").
    primary_start_timeout : float
        Process worker: wait this long [s] for the child to build the primary (not part of the run).
    primary_nice : int
        Process worker: ``os.nice`` increment of the child (0: none).
    mp_context : {"spawn", "forkserver"}
        Process worker: the ``multiprocessing`` start method.

    Returns
    -------
    LoopResult

    Raises
    ------
    ValidationError
        A bad setting (named), a wrong controller type.
    rt.rig.RigError
        The rig did not start.
    PrimaryWorkerError
        The primary's child process did not start or its factory raised (process worker).
    """
    cfg = LoopConfig(Ts=Ts, duration=duration, budget=budget, read_timeout=read_timeout, flush_every=flush_every,
                     switch_interval=switch_interval, reset_primary_after_discard=reset_primary_after_discard,
                     phase_lead=phase_lead, safety=safety, primary_worker=primary_worker)
    if not isinstance(estimator, LoopEstimator):
        raise ValidationError("estimator", f"expected a LoopEstimator (make_estimator), got {type(estimator).__name__}")
    in_process = cfg.primary_worker == "process"
    if primary is not None and not in_process and not (hasattr(primary, "step") and hasattr(primary, "reset")):
        raise ValidationError("primary", f"expected a Controller (step, reset) or None, got {type(primary).__name__}")
    _positive("primary_start_timeout", primary_start_timeout)
    if isinstance(primary_nice, bool) or not isinstance(primary_nice, int) or not 0 <= primary_nice <= 19:
        raise ValidationError("primary_nice", f"expected an integer 0..19, got {primary_nice!r}")
    fb = as_fallback(fallback)
    m_in = fb.n_inputs
    if primary is not None and not in_process and int(getattr(primary, "n_inputs", m_in)) != m_in:
        raise ValidationError("primary", f"has {primary.n_inputs} inputs, the fallback {m_in}")
    worker: _PrimaryWorker | _ProcessWorker | None = None
    primary_name = None if primary is None else type(primary).__name__
    if primary is not None and in_process:
        worker = _ProcessWorker(primary, cfg.reset_primary_after_discard, start_timeout=primary_start_timeout,
                                nice=primary_nice, context=mp_context)
        primary_name = str(worker.name)
        if int(worker.n_inputs) not in (-1, m_in):
            worker.stop(0.0)
            raise ValidationError("primary", f"has {worker.n_inputs} inputs, the fallback {m_in}")
    try:
        return _run(rig, primary, worker, fb, cfg, estimator, log_path, rt_priority, primary_join_timeout,
                    metadata, stop, on_step, primary_name)
    finally:
        if worker is not None and worker.alive() and in_process:
            worker.stop(0.0)  # on an error before the loop's own clean-up


def _run(rig: Rig, primary: Any, worker: Any, fb: Fallback, cfg: LoopConfig, estimator: LoopEstimator,
         log_path: str | Path, rt_priority: int | None, primary_join_timeout: float, metadata: dict[str, Any] | None,
         stop: threading.Event | None, on_step: Callable[[int], None] | None, primary_name: str | None) -> LoopResult:
    """The body of :func:`run_loop` (arguments validated, the process worker started)."""
    m_in = fb.n_inputs
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    timing_path = log_path.with_name(log_path.stem + "_timing.csv")
    sidecar = log_path.with_suffix(".json")
    K = cfg.steps
    n = estimator.n_states
    p = int(estimator.C.shape[0])
    Ts_ns = int(round(cfg.Ts * 1e9))
    budget_ns, rto_ns = int(round(cfg.budget * 1e9)), int(round(cfg.read_timeout_s * 1e9))
    flush_ns = int(round(cfg.flush_every * 1e9))
    max_age = cfg.safety.max_age

    md: dict[str, Any] = {"Ts": cfg.Ts, "units": {"t": "s", "u": "N m", "theta": "rad", "w_tip": "m"},
                          "controller": {"primary": primary_name, "fallback": fb.name,
                                         "primary_worker": "none" if primary is None else cfg.primary_worker},
                          "loop": {k: v for k, v in asdict(cfg).items() if k != "safety"},
                          "safety": asdict(cfg.safety), "timing_csv": timing_path.name, "status": "running",
                          **(metadata or {})}
    _atomic_json(sidecar, md)
    log = _Lines(log_path, "t,u,theta,w_tip")
    tlog = _Lines(timing_path, _TIMING_HEADER)

    # per-step records
    rec_f = {name: np.full(K, np.nan) for name in ("t_wake", "t_write", "wake_late", "compute", "slack",
                                                    "primary_time", "u")}
    rec_i = {name: np.full(K, -1, dtype=np.int64) for name in ("acted", "exit_code", "primary_exit", "safety",
                                                               "meas_seq")}
    miss = np.zeros(K, dtype=bool)
    fresh_a = np.zeros(K, dtype=bool)
    Y = np.full((K, p), np.nan)
    XH = np.full((K, n), np.nan)
    cnt = {"primary_late": 0, "primary_busy": 0, "primary_errors": 0, "primary_unusable": 0, "fallback_errors": 0}

    sup = SafetySupervisor(cfg.safety)
    estimator.reset()
    if primary is not None and worker is None:
        worker = _PrimaryWorker(primary, cfg.reset_primary_after_discard)
        primary.reset()
    old_sched = _set_fifo(rt_priority) if rt_priority is not None else None
    md["rt_priority"] = rt_priority if old_sched is not None else False
    _atomic_json(sidecar, md)
    old_switch = sys.getswitchinterval()
    if cfg.switch_interval is not None:
        sys.setswitchinterval(cfg.switch_interval)
    stop_reason = "duration"
    done = 0
    u_prev = np.zeros(m_in)
    last_seq = 0
    y_log = np.zeros(p)  # last finite measurement (the log needs finite values)
    started = False
    try:
        rig.start()
        started = True
        m0 = rig.read(time.monotonic_ns() + 2 * Ts_ns)
        t0 = (m0.t_ns if m0 is not None else time.monotonic_ns()) - int(round(cfg.phase_lead * 1e9))
        last_flush = time.monotonic_ns()
        for k in range(K):
            if stop is not None and stop.is_set():
                stop_reason = "stopped"
                break
            tk = t0 + k * Ts_ns
            if k == 0:
                m: Measurement | None = m0
            else:
                _sleep_until(tk)
                m = rig.read(tk + rto_ns)
            t_wake = time.monotonic_ns()
            fresh = m is not None and m.seq > last_seq
            y = None if m is None else np.asarray(m.y, dtype=float).reshape(-1)
            if m is not None and fresh:
                last_seq = m.seq
                Y[k] = y
            age = 0.0 if m is None else (t_wake - m.t_ns) / 1e9
            verdict = sup.check_measurement(y, fresh, age)
            flags = verdict.flags
            if verdict.good and y is not None:
                y_log = y
            x = estimator.step(y if verdict.good else None, u_prev)
            u_cmd: NDArray[np.float64] | None = None
            usable = False
            acted, code, pcode, ptime = ACTED_SAFE, -1, -1, math.nan
            if x is not None:
                XH[k] = x
                flags |= sup.check_estimate(x)
            if x is not None and not sup.latched:
                submitted = worker.submit(k, x) if worker is not None else False
                if worker is not None and not submitted:
                    cnt["primary_busy"] += 1
                try:
                    fa: FallbackAnswer | None = fb.solve(x)
                except Exception:  # noqa: BLE001 - counted, the safe output answers
                    fa = None
                    cnt["fallback_errors"] += 1
                ans = worker.wait(k, tk + budget_ns) if submitted else None  # type: ignore[union-attr]
                if submitted and ans is None:
                    cnt["primary_late"] += 1
                if ans is not None:
                    res, exc, ptime = ans
                    if exc is not None:
                        cnt["primary_errors"] += 1
                    else:
                        u_p, pcode = _primary_answer(res, m_in)
                        if u_p is None:
                            cnt["primary_unusable"] += 1
                        else:
                            u_cmd, usable, acted, code = u_p, True, ACTED_PRIMARY, pcode
                if u_cmd is None and fa is not None:
                    u_cmd, usable, acted, code = fa.u, fa.usable, ACTED_FALLBACK, fa.exit_code
                u_out, f2 = sup.output(u_cmd, usable, m_in)
                flags |= f2
                if sup.latched:
                    acted, u_out = ACTED_SAFE, np.zeros(m_in)
            else:
                u_out = np.zeros(m_in)  # no estimate yet, or latched: the safe output
                if sup.latched:
                    flags |= SAFE_LATCHED
            rig.write(float(u_out[0]), last_seq, flags)
            t_write = time.monotonic_ns()
            u_prev = u_out
            deadline = tk + Ts_ns
            rec_f["t_wake"][k] = (t_wake - t0) / 1e9
            rec_f["t_write"][k] = (t_write - t0) / 1e9
            rec_f["wake_late"][k] = (t_wake - tk) / 1e9
            rec_f["compute"][k] = (t_write - t_wake) / 1e9
            rec_f["slack"][k] = (deadline - t_write) / 1e9
            rec_f["primary_time"][k] = ptime
            rec_f["u"][k] = float(u_out[0])
            rec_i["acted"][k], rec_i["exit_code"][k], rec_i["primary_exit"][k] = acted, code, pcode
            rec_i["safety"][k], rec_i["meas_seq"][k] = flags, last_seq
            miss[k] = t_write > deadline
            fresh_a[k] = fresh
            done = k + 1
            log.add(f"{k * cfg.Ts:.17g},{float(u_out[0]):.17g},{float(y_log[0]):.17g},{float(y_log[1]):.17g}")
            tlog.add(f"{k},{(t_wake - t0) / 1e9:.9f},{(t_wake - tk) / 1e3:.3f},{(t_write - t_wake) / 1e3:.3f},"
                     f"{(deadline - t_write) / 1e3:.3f},{int(miss[k])},{int(fresh)},{acted},{code},{pcode},"
                     f"{ptime * 1e6 if math.isfinite(ptime) else float('nan'):.3f},{flags},{last_seq}")
            if t_write - last_flush >= flush_ns or k == 1:
                log.flush()
                tlog.flush()
                last_flush = t_write
            if on_step is not None:
                on_step(k)
            if verdict.rig_lost:
                stop_reason = "rig_lost"
                break
    except KeyboardInterrupt:
        stop_reason = "interrupted"
    finally:
        if started:
            try:
                rig.write(0.0, last_seq, SAFE_LATCHED if sup.latched else 0)  # leave the arm unpowered
            finally:
                rig.close()
        if worker is not None:
            worker.stop(primary_join_timeout)
        sys.setswitchinterval(old_switch)
        if old_sched is not None:
            _restore_sched(old_sched)
        log.close()
        tlog.close()

    cut = slice(0, done)
    acted_a = rec_i["acted"][cut]
    result = LoopResult(
        t=np.arange(done) * cfg.Ts, t_wake=rec_f["t_wake"][cut], t_write=rec_f["t_write"][cut],
        wake_late=rec_f["wake_late"][cut], compute=rec_f["compute"][cut], slack=rec_f["slack"][cut],
        primary_time=rec_f["primary_time"][cut], acted=acted_a, exit_code=rec_i["exit_code"][cut],
        primary_exit=rec_i["primary_exit"][cut], safety=rec_i["safety"][cut], miss=miss[cut], fresh=fresh_a[cut],
        meas_seq=rec_i["meas_seq"][cut], u=rec_f["u"][cut], y=Y[cut], xhat=XH[cut], steps=done,
        deadline_misses=int(miss[cut].sum()), primary_steps=int(np.sum(acted_a == ACTED_PRIMARY)),
        fallback_steps=int(np.sum(acted_a == ACTED_FALLBACK)), safe_steps=int(np.sum(acted_a == ACTED_SAFE)),
        primary_solve_times=np.array(worker.solve_times if worker is not None else [], dtype=float),
        latched=sup.latched, latch_reason=sup.latch_reason, stop_reason=stop_reason, log_path=log_path,
        timing_path=timing_path, primary_worker="none" if primary is None else cfg.primary_worker,
        primary_died=bool(worker is not None and worker.dead), **cnt)
    md.update({"status": "complete" if stop_reason == "duration" else stop_reason, "summary": result.summary(),
               "primary_running_at_end": worker is not None and worker.alive()})
    _atomic_json(sidecar, md)
    return result
