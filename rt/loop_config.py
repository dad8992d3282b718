"""The settings and the result of :func:`rt.loop.run_loop`: :class:`LoopConfig` (validated), :class:`LoopResult`
(per-step arrays, counters, :meth:`LoopResult.summary`), the codes of what acted and the primary workers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rt.safety import SAFE_NONFINITE, SafetyConfig, describe_flags
from smpc.errors import ValidationError

ACTED_PRIMARY, ACTED_FALLBACK, ACTED_SAFE = 0, 1, 2
ACTED_NAMES = {ACTED_PRIMARY: "primary", ACTED_FALLBACK: "fallback", ACTED_SAFE: "safe"}
#: where the primary runs (module docstring, "Primary workers")
PRIMARY_WORKERS = ("thread", "process")


def positive_seconds(name: str, v: Any, *, allow_inf: bool = False) -> float:
    """``v`` as a positive duration [s] (finite unless ``allow_inf``); errors name ``name``."""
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
        Ts = positive_seconds("Ts", self.Ts)
        positive_seconds("duration", self.duration)
        b = positive_seconds("budget", self.budget)
        if b >= Ts:
            raise ValidationError("budget", f"expected less than Ts = {Ts} s (the command is written within the period), got {b}")
        if self.read_timeout is not None:
            r = positive_seconds("read_timeout", self.read_timeout)
            if r >= b:
                raise ValidationError("read_timeout", f"expected less than the budget {b} s, got {r}")
        positive_seconds("flush_every", self.flush_every)
        if self.switch_interval is not None:
            positive_seconds("switch_interval", self.switch_interval)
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
