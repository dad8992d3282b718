"""Safety supervisor of the real-time loop: pure logic, no clock, no I/O (unit-testable).

The same rules as the compiled controller (``rt/templates/smpc_ctrl.h``), with the same flag
values, so a log or a ``CMD`` packet's ``flags`` mean the same thing from either loop:

=========================  =====  ==============================================================
flag                       value  meaning
=========================  =====  ==============================================================
:data:`SAFE_NONFINITE`     1      the measurement had a NaN / inf (it is not used)
:data:`SAFE_STALE`         2      no new measurement in time (missing, repeated, or too old)
:data:`SAFE_REPEATED_FAIL` 4      ``max_fail`` consecutive steps without a usable controller answer
:data:`SAFE_LATCHED`       8      the safe state is latched: the output is zero torque
:data:`SAFE_CLAMPED`       16     the output was clamped to ``[-tau_max, tau_max]`` (or was non-finite)
:data:`SAFE_RIG_LOST`      32     the rig has not answered for ``give_up`` consecutive steps (Python loop only;
                                  the C loop exits with status 3 in that case)
=========================  =====  ==============================================================

Rules
-----
1. A measurement that is non-finite or not fresh is *bad*: it is not used, the estimate is
   propagated open loop and the controllers act on it.
2. ``max_bad`` consecutive bad measurements latch the safe state.
3. A non-finite state estimate latches the safe state.
4. A step whose output is not a usable controller answer (both controllers failed, or the
   fallback answered with its saturated-LQR law, exit code 7) is a *failure*; ``max_fail``
   consecutive failures latch the safe state (``SAFE_REPEATED_FAIL``).
5. The safe state is **zero torque, latched until** :meth:`SafetySupervisor.reset` (a human
   restarts the experiment; the rig's drive also drops its enable on its own watchdog).
6. Every output is finite and inside ``[-tau_max, tau_max]``.
7. ``give_up`` consecutive steps without any new measurement: the rig is lost
   (``SAFE_RIG_LOST``); the loop writes the safe output and ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError

__all__ = ["SAFE_NONFINITE", "SAFE_STALE", "SAFE_REPEATED_FAIL", "SAFE_LATCHED", "SAFE_CLAMPED", "SAFE_RIG_LOST",
           "FLAG_NAMES", "describe_flags", "SafetyConfig", "MeasurementVerdict", "SafetySupervisor"]

SAFE_NONFINITE = 1
SAFE_STALE = 2
SAFE_REPEATED_FAIL = 4
SAFE_LATCHED = 8
SAFE_CLAMPED = 16
SAFE_RIG_LOST = 32
FLAG_NAMES = {SAFE_NONFINITE: "nonfinite", SAFE_STALE: "stale", SAFE_REPEATED_FAIL: "repeated_fail",
              SAFE_LATCHED: "latched", SAFE_CLAMPED: "clamped", SAFE_RIG_LOST: "rig_lost"}


def describe_flags(flags: int) -> list[str]:
    """Names of the flags set in ``flags`` (increasing bit order)."""
    return [name for bit, name in FLAG_NAMES.items() if flags & bit]


def _count(name: str, v: object) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValidationError(name, f"expected a positive integer, got {v!r}")
    return v


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the supervisor.

    Parameters
    ----------
    tau_max : float
        Output clamp [N m] (the drive's limit: 0.124 for the chapter 6 arm).
    max_bad : int
        Consecutive bad (non-finite / stale) measurements before the safe state latches.
    max_fail : int
        Consecutive failed steps (rule 4) before the safe state latches.
    give_up : int
        Consecutive steps without a new measurement after which the rig is declared lost.
    max_age : float
        A measurement older than this when it is used is stale [s] (``inf``: no age check).
    """

    tau_max: float = 0.124
    max_bad: int = 3
    max_fail: int = 25
    give_up: int = 10
    max_age: float = math.inf

    def __post_init__(self) -> None:
        if isinstance(self.tau_max, bool) or not isinstance(self.tau_max, (int, float)) or not (
                math.isfinite(self.tau_max) and self.tau_max > 0):
            raise ValidationError("tau_max", f"expected a positive finite torque [N m], got {self.tau_max!r}")
        _count("max_bad", self.max_bad)
        _count("max_fail", self.max_fail)
        _count("give_up", self.give_up)
        if isinstance(self.max_age, bool) or not isinstance(self.max_age, (int, float)) or not self.max_age > 0:
            raise ValidationError("max_age", f"expected a positive age [s] (inf: none), got {self.max_age!r}")


@dataclass(frozen=True)
class MeasurementVerdict:
    """What the supervisor decided about one measurement.

    Attributes
    ----------
    good : bool
        The measurement may be used by the estimator.
    flags : int
        ``SAFE_NONFINITE`` / ``SAFE_STALE`` / ``SAFE_LATCHED`` / ``SAFE_RIG_LOST`` as they apply.
    run_controllers : bool
        False when the output is the safe state anyway (latched).
    rig_lost : bool
        Rule 7: the loop should end after writing the safe output.
    """

    good: bool
    flags: int
    run_controllers: bool
    rig_lost: bool


class SafetySupervisor:
    """The rules of the module docstring as a small state machine.

    Call per step: :meth:`check_measurement`, then (when the estimate is known)
    :meth:`check_estimate`, then :meth:`output` with the controllers' answer.
    """

    def __init__(self, config: SafetyConfig = SafetyConfig()) -> None:
        if not isinstance(config, SafetyConfig):
            raise ValidationError("config", f"expected a SafetyConfig, got {type(config).__name__}")
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Clear the counters and the latch (an operator's restart)."""
        self.bad_count = 0
        self.fail_count = 0
        self.missing_count = 0
        self.latched = False
        self.latch_reason = 0
        self.rig_lost = False

    def _latch(self, reason: int) -> None:
        if not self.latched:
            self.latched = True
            self.latch_reason = reason

    def check_measurement(self, y: ArrayLike | None, fresh: bool, age_s: float = 0.0) -> MeasurementVerdict:
        """Rules 1, 2 and 7 for one sample.

        Parameters
        ----------
        y : array or None
            The measurement (``None`` when none arrived).
        fresh : bool
            It is a new sample (a higher sequence number than the last one used).
        age_s : float
            Time since it was received [s], checked against ``max_age``.
        """
        flags = 0
        arrived = y is not None and fresh
        if not arrived:
            flags |= SAFE_STALE
        elif not age_s <= self.config.max_age:
            flags |= SAFE_STALE
        else:
            v = np.asarray(y, dtype=float).reshape(-1)
            if v.size == 0 or not np.all(np.isfinite(v)):
                flags |= SAFE_NONFINITE
        good = flags == 0
        self.missing_count = 0 if arrived else self.missing_count + 1
        if good:
            self.bad_count = 0
        else:
            self.bad_count += 1
            if self.bad_count >= self.config.max_bad:
                self._latch(flags)
        if self.missing_count >= self.config.give_up:
            self.rig_lost = True
            self._latch(SAFE_STALE)
        if self.rig_lost:
            flags |= SAFE_RIG_LOST
        if self.latched:
            flags |= SAFE_LATCHED
        return MeasurementVerdict(good, flags, not self.latched, self.rig_lost)

    def check_estimate(self, x: ArrayLike) -> int:
        """Rule 3: returns ``SAFE_LATCHED`` when the estimate is non-finite (and latches), else 0."""
        if not np.all(np.isfinite(np.asarray(x, dtype=float))):
            self._latch(SAFE_NONFINITE)
        return SAFE_LATCHED if self.latched else 0

    def output(self, u: ArrayLike | None, usable: bool, n_inputs: int = 1) -> tuple[NDArray[np.float64], int]:
        """Rules 4-6: the command to write and the flags it adds.

        Parameters
        ----------
        u : array or None
            The acting controller's command (``None``: no controller answered).
        usable : bool
            The command is a usable controller answer (not the saturated-LQR law, not missing).
        n_inputs : int
            Length of the zero command when ``u`` is ``None``.

        Returns
        -------
        u, flags : (m,) array, int
            Finite, clamped command (zeros when latched) and ``SAFE_CLAMPED`` / ``SAFE_REPEATED_FAIL``
            / ``SAFE_LATCHED``.
        """
        flags = 0
        if not self.latched:
            if usable and u is not None:
                self.fail_count = 0
            else:
                self.fail_count += 1
                if self.fail_count >= self.config.max_fail:
                    self._latch(SAFE_REPEATED_FAIL)
        if self.fail_count >= self.config.max_fail:
            flags |= SAFE_REPEATED_FAIL
        if self.latched or u is None:
            v = np.zeros(n_inputs if u is None else np.asarray(u, dtype=float).reshape(-1).size)
            if self.latched:
                flags |= SAFE_LATCHED
            return v, flags
        v = np.array(np.asarray(u, dtype=float).reshape(-1))
        bad = ~np.isfinite(v)
        if np.any(bad):
            v[bad] = 0.0
            flags |= SAFE_CLAMPED
        tm = float(self.config.tau_max)
        if np.any(np.abs(v) > tm):
            flags |= SAFE_CLAMPED
            v = np.clip(v, -tm, tm)
        return v, flags
