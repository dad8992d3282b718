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

import math
import os
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from rt.fallback import CFallback, Fallback, FallbackAnswer, PyFallback, as_fallback
from rt.loop_config import (
    ACTED_FALLBACK,
    ACTED_NAMES,
    ACTED_PRIMARY,
    ACTED_SAFE,
    PRIMARY_WORKERS,
    LoopConfig,
    LoopResult,
    positive_seconds,
)
from rt.loop_estimator import LoopEstimator, make_estimator
from rt.loop_log import TIMING_HEADER, FlushedLines, atomic_json
from rt.primary_workers import PrimaryWorker, PrimaryWorkerError, ProcessWorker, RemoteStatus, RemoteStep
from rt.rig import Measurement, Rig
from rt.safety import SAFE_LATCHED, SafetyConfig, SafetySupervisor
from rt.threads import child_environment, single_blas_thread
from smpc.errors import ValidationError

__all__ = ["ACTED_PRIMARY", "ACTED_FALLBACK", "ACTED_SAFE", "ACTED_NAMES", "FallbackAnswer", "Fallback", "CFallback",
           "PyFallback", "as_fallback", "LoopEstimator", "make_estimator", "LoopConfig", "LoopResult", "run_loop",
           "PRIMARY_WORKERS", "PrimaryWorkerError", "RemoteStatus", "RemoteStep"]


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
             mp_context: str = "spawn", single_blas: bool = True) -> LoopResult:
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
    single_blas : bool
        One BLAS/OpenMP thread in this process while the loop runs and in the primary's child
        (:mod:`rt.threads`: OpenBLAS's spinning worker threads otherwise take a core from the loop).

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
    positive_seconds("primary_start_timeout", primary_start_timeout)
    if isinstance(primary_nice, bool) or not isinstance(primary_nice, int) or not 0 <= primary_nice <= 19:
        raise ValidationError("primary_nice", f"expected an integer 0..19, got {primary_nice!r}")
    fb = as_fallback(fallback)
    m_in = fb.n_inputs
    if primary is not None and not in_process and int(getattr(primary, "n_inputs", m_in)) != m_in:
        raise ValidationError("primary", f"has {primary.n_inputs} inputs, the fallback {m_in}")
    worker: PrimaryWorker | ProcessWorker | None = None
    primary_name = None if primary is None else type(primary).__name__
    if primary is not None and in_process:
        with child_environment(single_blas):
            worker = ProcessWorker(primary, cfg.reset_primary_after_discard, start_timeout=primary_start_timeout,
                                    nice=primary_nice, context=mp_context)
        primary_name = str(worker.name)
        if int(worker.n_inputs) not in (-1, m_in):
            worker.stop(0.0)
            raise ValidationError("primary", f"has {worker.n_inputs} inputs, the fallback {m_in}")
    try:
        with single_blas_thread(single_blas):
            return _run(rig, primary, worker, fb, cfg, estimator, log_path, rt_priority, primary_join_timeout,
                        {"single_blas": bool(single_blas), **(metadata or {})}, stop, on_step, primary_name)
    finally:
        if worker is not None and worker.alive() and in_process:
            worker.stop(0.0)  # on an error before the loop's own clean-up


def _release(rig: Rig | None, last_seq: int, sup: SafetySupervisor, worker: Any, primary_join_timeout: float,
             old_switch: float, old_sched: tuple[int, int] | None, logs: tuple[FlushedLines, ...]) -> None:
    """End of a run, whatever ended it: zero torque to a started ``rig`` (then closed), the primary's worker
    stopped, the switch interval and scheduling policy restored, the logs flushed and closed (in this order;
    an error of the rig ends the clean-up there, as it always did)."""
    if rig is not None:
        try:
            rig.write(0.0, last_seq, SAFE_LATCHED if sup.latched else 0)  # leave the arm unpowered
        finally:
            rig.close()
    if worker is not None:
        worker.stop(primary_join_timeout)
    sys.setswitchinterval(old_switch)
    if old_sched is not None:
        _restore_sched(old_sched)
    for lines in logs:
        lines.close()


def _open_sidecar(log_path: str | Path, cfg: LoopConfig, fb: Fallback, primary: Any, primary_name: str | None,
                  metadata: dict[str, Any] | None) -> tuple[Path, Path, Path, dict[str, Any]]:
    """The output paths (rig log, timing CSV, JSON sidecar) and the sidecar, written with ``status: "running"``."""
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    timing_path = log_path.with_name(log_path.stem + "_timing.csv")
    sidecar = log_path.with_suffix(".json")
    md: dict[str, Any] = {"Ts": cfg.Ts, "units": {"t": "s", "u": "N m", "theta": "rad", "w_tip": "m"},
                          "controller": {"primary": primary_name, "fallback": fb.name,
                                         "primary_worker": "none" if primary is None else cfg.primary_worker},
                          "loop": {k: v for k, v in asdict(cfg).items() if k != "safety"},
                          "safety": asdict(cfg.safety), "timing_csv": timing_path.name, "status": "running",
                          **(metadata or {})}
    atomic_json(sidecar, md)
    return log_path, timing_path, sidecar, md


def _command(worker: Any, fb: Fallback, sup: SafetySupervisor, rec: _StepRecords, k: int,
             x: NDArray[np.float64] | None, flags: int, budget_end_ns: int,
             m_in: int) -> tuple[NDArray[np.float64], int, int, int, int, float]:
    """The command of sample ``k`` from the estimate ``x`` (recorded; None: none yet): :func:`_act` unless the
    supervisor has latched or there is no estimate (then zero torque). Returns ``_act``'s tuple, with the
    safety ``flags`` of the sample added to."""
    acted, code, pcode, ptime = ACTED_SAFE, -1, -1, math.nan
    if x is not None:
        rec.xhat[k] = x
        flags |= sup.check_estimate(x)
    if x is not None and not sup.latched:
        u_out, f2, acted, code, pcode, ptime = _act(worker, fb, sup, rec.counts, k, x, budget_end_ns, m_in)
        flags |= f2
    else:
        u_out = np.zeros(m_in)  # no estimate yet, or latched: the safe output
        if sup.latched:
            flags |= SAFE_LATCHED
    return u_out, flags, acted, code, pcode, ptime


def _act(worker: Any, fb: Fallback, sup: SafetySupervisor, cnt: dict[str, int], k: int, x: NDArray[np.float64],
         budget_end_ns: int, m_in: int) -> tuple[NDArray[np.float64], int, int, int, int, float]:
    """Steps 4-6 of the module docstring for sample ``k`` (estimate ``x``, supervisor not latched).

    The primary is handed ``x`` (when its worker is free), the fallback answers meanwhile, the
    primary's answer is waited for until ``budget_end_ns`` (``t_k + budget``); the supervisor clamps
    the command. Counts busy / late / failed / unusable primaries and failed fallbacks in ``cnt``.
    Returns ``(u_out, safety flags, acted, exit code, primary exit code, primary time [s])``.
    """
    u_cmd: NDArray[np.float64] | None = None
    usable = False
    acted, code, pcode, ptime = ACTED_SAFE, -1, -1, math.nan
    submitted = worker.submit(k, x) if worker is not None else False
    if worker is not None and not submitted:
        cnt["primary_busy"] += 1
    try:
        fa: FallbackAnswer | None = fb.solve(x)
    except Exception:  # noqa: BLE001 - counted, the safe output answers
        fa = None
        cnt["fallback_errors"] += 1
    ans = worker.wait(k, budget_end_ns) if submitted else None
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
    u_out, flags = sup.output(u_cmd, usable, m_in)
    if sup.latched:
        acted, u_out = ACTED_SAFE, np.zeros(m_in)
    return u_out, flags, acted, code, pcode, ptime


class _StepRecords:
    """The loop's per-step records (``K`` steps; times in s relative to ``t_0``) and its counters."""

    def __init__(self, K: int, n: int, p: int) -> None:
        self.f = {name: np.full(K, np.nan) for name in ("t_wake", "t_write", "wake_late", "compute", "slack",
                                                         "primary_time", "u")}
        self.i = {name: np.full(K, -1, dtype=np.int64) for name in ("acted", "exit_code", "primary_exit", "safety",
                                                                    "meas_seq")}
        self.miss = np.zeros(K, dtype=bool)
        self.fresh = np.zeros(K, dtype=bool)
        self.y = np.full((K, p), np.nan)
        self.xhat = np.full((K, n), np.nan)
        self.counts = {"primary_late": 0, "primary_busy": 0, "primary_errors": 0, "primary_unusable": 0,
                       "fallback_errors": 0}

    def record(self, k: int, t0: int, tk: int, t_wake: int, t_write: int, deadline: int, ptime: float, u: float,
               acted: int, code: int, pcode: int, flags: int, seq: int, fresh: bool) -> None:
        """Step ``k``: the clock readings [ns] (``tk`` its start, ``deadline = tk + Ts``) and what acted."""
        f, i = self.f, self.i
        f["t_wake"][k] = (t_wake - t0) / 1e9
        f["t_write"][k] = (t_write - t0) / 1e9
        f["wake_late"][k] = (t_wake - tk) / 1e9
        f["compute"][k] = (t_write - t_wake) / 1e9
        f["slack"][k] = (deadline - t_write) / 1e9
        f["primary_time"][k] = ptime
        f["u"][k] = u
        i["acted"][k], i["exit_code"][k], i["primary_exit"][k] = acted, code, pcode
        i["safety"][k], i["meas_seq"][k] = flags, seq
        self.miss[k] = t_write > deadline
        self.fresh[k] = fresh

    def result(self, done: int, Ts: float, **rest: Any) -> LoopResult:
        """The :class:`LoopResult` of the first ``done`` steps (``rest``: its fields not recorded per step)."""
        f, i, c = self.f, self.i, self.counts
        cut = slice(0, done)
        acted_a = i["acted"][cut]
        return LoopResult(
            t=np.arange(done, dtype=np.float64) * Ts, t_wake=f["t_wake"][cut], t_write=f["t_write"][cut],
            wake_late=f["wake_late"][cut], compute=f["compute"][cut], slack=f["slack"][cut],
            primary_time=f["primary_time"][cut], acted=acted_a, exit_code=i["exit_code"][cut],
            primary_exit=i["primary_exit"][cut], safety=i["safety"][cut], miss=self.miss[cut], fresh=self.fresh[cut],
            meas_seq=i["meas_seq"][cut], u=f["u"][cut], y=self.y[cut], xhat=self.xhat[cut], steps=done,
            deadline_misses=int(self.miss[cut].sum()), primary_steps=int(np.sum(acted_a == ACTED_PRIMARY)),
            fallback_steps=int(np.sum(acted_a == ACTED_FALLBACK)), safe_steps=int(np.sum(acted_a == ACTED_SAFE)),
            primary_late=c["primary_late"], primary_busy=c["primary_busy"], primary_errors=c["primary_errors"],
            primary_unusable=c["primary_unusable"], fallback_errors=c["fallback_errors"], **rest)


def _run(rig: Rig, primary: Any, worker: Any, fb: Fallback, cfg: LoopConfig, estimator: LoopEstimator,
         log_path: str | Path, rt_priority: int | None, primary_join_timeout: float, metadata: dict[str, Any] | None,
         stop: threading.Event | None, on_step: Callable[[int], None] | None, primary_name: str | None) -> LoopResult:
    """The body of :func:`run_loop` (arguments validated, the process worker started)."""
    m_in = fb.n_inputs
    log_path, timing_path, sidecar, md = _open_sidecar(log_path, cfg, fb, primary, primary_name, metadata)
    log = FlushedLines(log_path, "t,u,theta,w_tip")
    tlog = FlushedLines(timing_path, TIMING_HEADER)
    K = cfg.steps
    n = estimator.n_states
    p = int(estimator.C.shape[0])
    Ts_ns = int(round(cfg.Ts * 1e9))
    budget_ns, rto_ns = int(round(cfg.budget * 1e9)), int(round(cfg.read_timeout_s * 1e9))
    flush_ns = int(round(cfg.flush_every * 1e9))
    rec = _StepRecords(K, n, p)

    sup = SafetySupervisor(cfg.safety)
    estimator.reset()
    if primary is not None and worker is None:
        worker = PrimaryWorker(primary, cfg.reset_primary_after_discard)
        primary.reset()
    old_sched = _set_fifo(rt_priority) if rt_priority is not None else None
    md["rt_priority"] = rt_priority if old_sched is not None else False
    atomic_json(sidecar, md)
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
                rec.y[k] = y
            age = 0.0 if m is None else (t_wake - m.t_ns) / 1e9
            verdict = sup.check_measurement(y, fresh, age)
            flags = verdict.flags
            if verdict.good and y is not None:
                y_log = y
            x = estimator.step(y if verdict.good else None, u_prev)
            u_out, flags, acted, code, pcode, ptime = _command(worker, fb, sup, rec, k, x, flags, tk + budget_ns, m_in)
            rig.write(float(u_out[0]), last_seq, flags)
            t_write = time.monotonic_ns()
            u_prev = u_out
            deadline = tk + Ts_ns
            rec.record(k, t0, tk, t_wake, t_write, deadline, ptime, float(u_out[0]), acted, code, pcode, flags,
                       last_seq, fresh)
            done = k + 1
            log.add(f"{k * cfg.Ts:.17g},{float(u_out[0]):.17g},{float(y_log[0]):.17g},{float(y_log[1]):.17g}")
            tlog.add(f"{k},{(t_wake - t0) / 1e9:.9f},{(t_wake - tk) / 1e3:.3f},{(t_write - t_wake) / 1e3:.3f},"
                     f"{(deadline - t_write) / 1e3:.3f},{int(rec.miss[k])},{int(fresh)},{acted},{code},{pcode},"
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
        _release(rig if started else None, last_seq, sup, worker, primary_join_timeout, old_switch, old_sched,
                 (log, tlog))

    result = rec.result(
        done, cfg.Ts, primary_solve_times=np.array(worker.solve_times if worker is not None else [], dtype=float),
        latched=sup.latched, latch_reason=sup.latch_reason, stop_reason=stop_reason, log_path=log_path,
        timing_path=timing_path, primary_worker="none" if primary is None else cfg.primary_worker,
        primary_died=bool(worker is not None and worker.dead))
    md.update({"status": "complete" if stop_reason == "duration" else stop_reason, "summary": result.summary(),
               "primary_running_at_end": worker is not None and worker.alive()})
    atomic_json(sidecar, md)
    return result
