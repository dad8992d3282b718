"""The process worker of rt/loop.py: the primary built and run in a child process.

Timing. The claim tested is that a slow primary, even one holding the GIL for ~200 ms (the cvxpy
SDP), no longer delays the loop: zero deadline misses. What can still delay the loop on this
shared 2-core VM is the machine itself: another engineer's CPU-bound jobs and hypervisor steal
(``/proc/stat`` showed 45 % steal while this was written, and the loop's process then woke from
its waits up to 25 ms late). Three measures separate the causes:

- the loop runs under SCHED_FIFO (``rt_priority``, as it would on the rig; refused silently
  without the privilege), which removes the in-guest competition;
- a run is repeated up to ``ATTEMPTS`` times; zero misses in one run proves the loop itself
  does not wait for the primary (the thread worker with the SDP measured 3/50 and 34/100);
- the hypervisor's steal time over each run is read from ``/proc/stat``. When every attempt had
  misses *and* every attempt was disturbed (steal >= ``STEAL_DISTURBED`` of the CPU time), the
  machine, not the loop, is the cause; then only ``misses <= MISS_FRACTION * steps`` is asserted
  (still failing a loop that blocks on its primary) and a warning says so. An undisturbed attempt
  with misses fails the test.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from plants.flexible_arm.logs import read_log
from rt.binding import CController, compile_shared
from rt.build import BuildConfig, build_bundle, make_controller
from rt.loop import ACTED_PRIMARY, LoopResult, PrimaryWorkerError, make_estimator, run_loop
from experiments.rt_primaries import Chapter6SDP, Slowed, Tightened
from rt.rig import InProcessRig
from smpc.errors import ValidationError
from tests.rt.machine import STEAL_DISTURBED, attempts_until, cpu_ticks, judge_disturbed, steal_share
from tests.rt.primary_stubs import DyingPrimary, FailingFactory, PanickingPrimary, ZeroPrimary

TS, BUDGET = 0.02, 0.012
ATTEMPTS = 3  # see the module docstring
RT_PRIORITY = 50
MISS_FRACTION = 0.3


@pytest.fixture(scope="module")
def arm(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    ctrl, _ = make_controller(BuildConfig())
    out = tmp_path_factory.mktemp("pw_bundle")
    build_bundle(BuildConfig(), out, compile=False)
    return {"tight": ctrl, "c": CController(compile_shared(out)), "system": ctrl.system}


def _run(arm: dict[str, Any], factory: Callable[[], Any], path: Path, duration: float = 2.0) -> LoopResult:
    return run_loop(InProcessRig(theta0=-math.pi / 2), factory, arm["c"], Ts=TS, duration=duration, budget=BUDGET,
                    log_path=path, estimator=make_estimator(arm["system"], 4e-4), primary_worker="process",
                    rt_priority=RT_PRIORITY)


def _zero_miss_run(arm: dict[str, Any], factory: Callable[[], Any], tmp: Path) -> LoopResult:
    """Up to ATTEMPTS runs until one has zero misses; the rule of the module docstring otherwise."""
    tried: list[dict[str, Any]] = []
    for i in range(ATTEMPTS):
        before = cpu_ticks()
        r = _run(arm, factory, tmp / f"run{i}.csv")
        steal = steal_share(before, cpu_ticks())
        tried.append({"misses": r.deadline_misses, "steal": round(steal, 3), "rt_priority": json.loads(
            r.log_path.with_suffix(".json").read_text())["rt_priority"], "min_slack_us": r.summary()["min_slack_us"]})
        if r.deadline_misses == 0:
            return r
    assert all(t["steal"] >= STEAL_DISTURBED for t in tried), f"misses on an undisturbed machine: {tried}"
    assert r.deadline_misses <= MISS_FRACTION * r.steps, tried
    warnings.warn(f"zero misses not judged: every attempt ran under hypervisor steal >= {STEAL_DISTURBED}: {tried}",
                  stacklevel=2)
    return r


@pytest.mark.slow
def test_real_sdp_primary_in_a_process_zero_misses(arm, tmp_path: Path) -> None:
    """The chapter 6 StochasticMPC on Clarabel (0.1-0.7 s per step, the slow primary this test needs; the
    structured default often fits the budget) in the child: 2 s at Ts = 20 ms, zero misses."""
    r = _zero_miss_run(arm, Chapter6SDP(solver="CLARABEL"), tmp_path)
    assert r.steps == 100 and r.stop_reason == "duration" and r.primary_worker == "process"
    assert r.primary_steps == 0 and r.fallback_steps == 100, r.summary()  # no SDP solve fits 12 ms
    assert r.safe_steps == 0 and not r.latched and not r.primary_died
    # the SDP did run (in the child), slowly: every solve far beyond the budget
    # every SDP solve is longer than the budget (0.10-0.35 s measured against 12 ms): the fallback had to act
    assert r.primary_solve_times.size >= 1 and float(np.min(r.primary_solve_times)) > BUDGET, r.summary()
    assert r.primary_late >= 2 and r.primary_busy >= 50  # one sample per solve, the others found it busy
    if r.deadline_misses == 0:
        assert float(np.min(r.slack)) > 0.0  # every command before its deadline
    log = read_log(r.log_path)
    assert len(log) == 100 and np.max(np.abs(log.u)) <= 0.124 + 1e-12
    md = json.loads(r.log_path.with_suffix(".json").read_text())
    assert md["controller"] == {"primary": "StochasticMPC", "fallback": "c_qp", "primary_worker": "process"}
    assert md["primary_running_at_end"] is False and md["status"] == "complete"
    assert not multiprocessing.active_children()  # the child was stopped with the loop


def test_slow_primary_in_a_process_fallback_every_step(arm, tmp_path: Path) -> None:
    """A primary sleeping 50 ms (> budget 12 ms) in the child: the C QP acts in all 100 steps, zero misses."""
    r = _zero_miss_run(arm, Slowed(ZeroPrimary(), 0.05), tmp_path)
    assert r.steps == 100 and r.fallback_steps == 100 and r.primary_steps == 0, r.summary()
    assert r.primary_late + r.primary_busy == 100  # every sample: late, or the child still busy
    # ~one solve per 50 ms: each took the injected 50 ms at least (the sleep happens in the child)
    assert r.primary_solve_times.size >= 10 and float(np.min(r.primary_solve_times)) >= 0.05, r.summary()
    assert set(np.unique(r.exit_code).tolist()) <= {3, 4}  # the C QP's exit codes (the arm's ladder levels)
    assert len(read_log(r.log_path)) == 100
    assert not multiprocessing.active_children()


def test_fast_primary_in_a_process_answers_with_its_exit_code(arm, tmp_path: Path) -> None:
    """The tightened QP (~1 ms) as the primary in the child: it acts in most steps, with its own exit
    codes, and its command is the QP's answer at the loop's estimate (same problem as the fallback)."""
    r, steals = attempts_until(lambda i: _run(arm, Tightened(), tmp_path / f"run{i}.csv", duration=1.5),
                               lambda r: r.primary_steps >= 0.5 * r.steps, ATTEMPTS)
    acted = r.acted == ACTED_PRIMARY
    # a niced child on the loaded VM is sometimes later than 12 ms: at least half the steps. Under
    # hypervisor steal (fresh-clone CI, steal 0.15-0.31: 22 of 75) only in every attempt disturbed,
    # and then still a tenth (a child that never answered in time would give 0)
    judge_disturbed(r.primary_steps >= 0.5 * r.steps, r.primary_steps >= 0.1 * r.steps, steals, "half the steps",
                    r.summary())
    assert set(np.unique(r.primary_exit[acted]).tolist()) <= {0, 1, 3, 4}
    for k in np.flatnonzero(acted)[:20]:
        ref = arm["tight"].step(r.xhat[k])  # the same controller in this process
        assert r.u[k] == pytest.approx(float(np.clip(ref.u[0], -0.124, 0.124)), abs=1e-9)
        assert r.primary_exit[k] == ref.exit_code


def test_primary_process_dies_mid_run(arm, tmp_path: Path) -> None:
    """The child exits (os._exit) at its 5th step: counted as died, the fallback answers to the end."""
    r = _run(arm, DyingPrimary(5), tmp_path / "run.csv", duration=1.0)
    assert r.primary_died and r.stop_reason == "duration" and r.steps == 50
    assert 1 <= r.primary_steps <= 4  # it answered its first steps (zero torque), then died
    assert r.fallback_steps == 50 - r.primary_steps and r.safe_steps == 0 and not r.latched
    assert json.loads(r.log_path.with_suffix(".json").read_text())["summary"]["primary_died"] is True
    assert not multiprocessing.active_children()


def test_a_panicking_primary_keeps_its_process_and_the_fallback_acts(arm, tmp_path: Path) -> None:
    """A BaseException (as a Rust solver's panic) at every step from the 5th on: each is a primary error,
    the child process lives on (not counted as died), the fallback answers those steps to the end."""
    r = _run(arm, PanickingPrimary(5), tmp_path / "run.csv", duration=1.0)
    assert not r.primary_died and r.stop_reason == "duration" and r.steps == 50
    # every later sample failed, or found the child late or busy (the machine is shared): the errors dominate
    assert 1 <= r.primary_steps <= 4 and r.primary_errors >= 10
    assert r.primary_errors + r.primary_late + r.primary_busy >= 50 - r.primary_steps - 2
    assert r.fallback_steps == 50 - r.primary_steps and r.safe_steps == 0 and not r.latched
    assert not multiprocessing.active_children()


def test_process_worker_refuses_bad_factories(arm, tmp_path: Path) -> None:
    """A factory that raises in the child: PrimaryWorkerError with its traceback; a lambda (not
    picklable) or a Controller object: ValidationError naming ``primary``; no child left over."""
    with pytest.raises(PrimaryWorkerError, match="injected construction failure"):
        _run(arm, FailingFactory(), tmp_path / "a.csv", duration=0.2)
    with pytest.raises(ValidationError) as info:
        _run(arm, lambda: arm["tight"], tmp_path / "b.csv", duration=0.2)
    assert info.value.field == "primary" and "picklable" in str(info.value)
    with pytest.raises(ValidationError) as info:
        _run(arm, arm["tight"], tmp_path / "c.csv", duration=0.2)
    assert info.value.field == "primary" and "factory" in str(info.value)
    with pytest.raises(ValidationError) as info:
        run_loop(InProcessRig(), None, arm["c"], Ts=TS, duration=0.2, budget=BUDGET, log_path=tmp_path / "d.csv",
                 estimator=make_estimator(arm["system"], 4e-4), primary_worker="fork")
    assert info.value.field == "primary_worker"
    assert not multiprocessing.active_children()
    assert not (tmp_path / "a.csv").exists()  # refused before any log was opened
