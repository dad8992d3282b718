"""The Python real-time loop (rt/loop.py), its rigs (rt/rig.py) and the safety supervisor (rt/safety.py).

Timing tolerance. On the shared 2-core test VM (another study running, hypervisor steal) a bare
``time.sleep`` loop at 20 ms wakes more than 10 ms late on ~15-20 % of its periods (measured when
this was written: 37 of 199); an idle machine gives 0. A loop that waited for the slow primary
(sleeping 50 ms) would miss *every* deadline, so ``misses <= MISS_FRACTION * steps`` still
separates a correct loop from a blocking one. What is asserted exactly: a command was written in
every step, the acting controller, the counters and the safety flags.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plants.flexible_arm.logs import read_log
from rt.binding import CController, compile_shared
from rt.build import BuildConfig, build_bundle, make_controller
from rt.loop import ACTED_FALLBACK, ACTED_PRIMARY, ACTED_SAFE, LoopConfig, make_estimator, run_loop
from rt.rig import InProcessRig, Measurement, UDPRig
from rt.rig_server import serve_in_thread
from rt.safety import (SAFE_CLAMPED, SAFE_LATCHED, SAFE_NONFINITE, SAFE_REPEATED_FAIL, SAFE_RIG_LOST, SAFE_STALE,
                       SafetyConfig, SafetySupervisor)
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from tests.rt.machine import attempts_until, judge_disturbed

TS, BUDGET = 0.02, 0.012
MISS_FRACTION = 0.3  # see the module docstring
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def arm() -> dict[str, Any]:
    """The chapter 6 TightenedSMPC (Python), its compiled twin and the loop's estimator."""
    import tempfile

    ctrl, _ = make_controller(BuildConfig())
    tmp = Path(tempfile.mkdtemp(prefix="loop_bundle_"))
    build_bundle(BuildConfig(), tmp, compile=False)
    cc = CController(compile_shared(tmp))
    return {"tight": ctrl, "c": cc, "system": ctrl.system}


def _timely(r) -> bool:
    return r.deadline_misses <= MISS_FRACTION * r.steps


def _est(arm: dict[str, Any]):
    return make_estimator(arm["system"], 4e-4)


class SlowPrimary:
    """A stub primary that sleeps ``delay`` s, then answers like the tightened SMPC (or raises)."""

    n_inputs = 1
    Ts = TS

    def __init__(self, inner: Any, delay: float = 0.0, raise_every: int = 0) -> None:
        self.inner, self.delay, self.raise_every = inner, delay, raise_every
        self.calls = 0
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def step(self, x: np.ndarray, ref: Any = None) -> StepResult:
        self.calls += 1
        if self.raise_every and self.calls % self.raise_every == 0:
            raise RuntimeError("injected primary failure")
        if self.delay:
            time.sleep(self.delay)
        r = self.inner.step(x)
        return StepResult(np.array(r.u) * 0.5, SolverStatus.OPTIMAL, self.delay, 0)


class FaultRig:
    """Wraps a rig; ``fault(k, m)`` may replace the k-th measurement read (None: nothing arrived)."""

    def __init__(self, rig: Any, fault: Any) -> None:
        self.rig, self.fault, self.k = rig, fault, -1
        self.writes: list[float] = []

    def start(self) -> None:
        self.rig.start()

    def read(self, deadline_ns: int) -> Measurement | None:
        self.k += 1
        return self.fault(self.k, self.rig.read(deadline_ns))

    def write(self, u: float, meas_seq: int = 0, flags: int = 0) -> None:
        self.writes.append(u)
        self.rig.write(u, meas_seq, flags)

    def close(self) -> None:
        self.rig.close()


# ------------------------------------------------------------------------------------------- safety (pure)
def test_safety_supervisor_rules() -> None:
    """NaN and stale samples latch after max_bad; latched = zero torque until reset; clamp; repeated failures."""
    s = SafetySupervisor(SafetyConfig(tau_max=0.1, max_bad=3, max_fail=4, give_up=5))
    v = s.check_measurement([0.1, 0.0], True)
    assert v.good and v.flags == 0 and v.run_controllers
    u, f = s.output([0.5], True)
    assert u[0] == pytest.approx(0.1, abs=0) and f == SAFE_CLAMPED  # clamped to tau_max exactly
    u, f = s.output([math.nan], True)
    assert u[0] == 0.0 and f & SAFE_CLAMPED  # a non-finite command never reaches the rig
    for i in range(2):
        v = s.check_measurement([math.nan, 0.0], True)
        assert not v.good and v.flags == SAFE_NONFINITE and v.run_controllers  # 2 bad < max_bad: not latched yet
    v = s.check_measurement(None, False)  # third bad sample (stale)
    assert v.flags == SAFE_STALE | SAFE_LATCHED and not v.run_controllers
    v = s.check_measurement([0.0, 0.0], True)  # a good sample does not unlatch
    assert v.good and v.flags == SAFE_LATCHED
    u, f = s.output([0.05], True)
    assert u[0] == 0.0 and f & SAFE_LATCHED  # the safe output is zero torque
    s.reset()
    assert s.output([0.05], True)[0][0] == pytest.approx(0.05, abs=0)
    for i in range(4):  # max_fail consecutive failures latch
        u, f = s.output([0.01], False)
    assert s.latched and f & SAFE_REPEATED_FAIL and u[0] == 0.0
    s.reset()
    for i in range(5):
        v = s.check_measurement(None, False)
    assert v.rig_lost and v.flags & SAFE_RIG_LOST  # give_up = 5 missing samples
    v = s.check_measurement([0.0, 0.0], True, age_s=0.5)
    s2 = SafetySupervisor(SafetyConfig(max_age=0.01))
    assert s2.check_measurement([0.0, 0.0], True, age_s=0.02).flags == SAFE_STALE  # 20 ms old > max_age 10 ms
    with pytest.raises(ValidationError, match="max_bad"):
        SafetyConfig(max_bad=0)
    with pytest.raises(ValidationError, match="budget"):
        LoopConfig(Ts=0.02, budget=0.03)


# ------------------------------------------------------------------------------------------- the loop
def test_slow_primary_every_step_answered_by_the_compiled_fallback(arm, tmp_path: Path) -> None:
    """Primary sleeps 50 ms > budget 12 ms: the C QP acts in every step, a command is written every step."""
    def attempt(i: int):
        prim = SlowPrimary(arm["tight"], delay=0.05)
        rig = FaultRig(InProcessRig(theta0=-math.pi / 2), lambda k, m: m)
        return prim, rig, run_loop(rig, prim, arm["c"], Ts=TS, duration=2.0, budget=BUDGET,
                                   log_path=tmp_path / "run.csv", estimator=_est(arm))

    (prim, rig, r), steals = attempts_until(attempt, lambda a: _timely(a[2]))
    # under hypervisor steal in every attempt (fresh-clone CI measured 0.15-0.31) only that the loop met some
    # deadlines (a blocking loop misses every one)
    judge_disturbed(_timely(r), r.deadline_misses <= 0.8 * r.steps, steals, "the miss bound", r.summary())
    assert r.steps == 100 and r.stop_reason == "duration"
    assert r.primary_steps == 0 and r.fallback_steps == 100  # 50 ms never fits 12 ms
    assert r.primary_late + r.primary_busy == 100  # every step: the primary was late or still busy
    assert len(rig.writes) == r.steps + 1  # one command per step, plus the final zero
    assert float(np.median(r.compute)) < BUDGET + 0.004, r.summary()  # the loop waits at most ~the budget
    assert prim.resets >= 5  # discarded late answers reset the primary (~1 reset per 50 ms solve)
    log = read_log(tmp_path / "run.csv")
    assert len(log) == 100 and log.Ts == pytest.approx(TS, abs=1e-9)
    assert np.max(np.abs(log.u)) <= 0.124 + 1e-12  # tau_max
    md = json.loads((tmp_path / "run.json").read_text())
    assert md["status"] == "complete" and md["summary"]["fallback_share"] == pytest.approx(1.0, abs=0)


def test_fast_primary_acts(arm, tmp_path: Path) -> None:
    """A ~1 ms primary (the Python tightened QP) answers within the budget in (almost) every step."""
    r, steals = attempts_until(
        lambda i: run_loop(InProcessRig(theta0=-math.pi / 2), SlowPrimary(arm["tight"]), arm["c"], Ts=TS,
                           duration=1.5, budget=BUDGET, log_path=tmp_path / "run.csv", estimator=_est(arm)),
        lambda r: _timely(r) and r.primary_steps >= 0.7 * r.steps)
    # only a descheduled worker thread (module docstring) makes it late: at least 70 % primary; under
    # hypervisor steal in every attempt a tenth (a primary that never fits gives 0) and some deadlines met
    judge_disturbed(_timely(r) and r.primary_steps >= 0.7 * r.steps,
                    r.deadline_misses <= 0.8 * r.steps and r.primary_steps >= 0.1 * r.steps, steals,
                    "the miss bound and 70 % primary", r.summary())
    assert r.primary_steps + r.fallback_steps == r.steps and r.safe_steps == 0
    acted = r.acted == ACTED_PRIMARY
    np.testing.assert_allclose(r.primary_exit[acted], 0, atol=0)  # the stub reports exit code 0


def test_primary_exception_falls_back_and_is_counted(arm, tmp_path: Path) -> None:
    """Every 2nd primary call raises: those samples are answered by the fallback and counted as primary errors."""
    prim = SlowPrimary(arm["tight"], raise_every=2)
    r = run_loop(InProcessRig(theta0=-math.pi / 2), prim, arm["tight"], Ts=TS, duration=1.0, budget=BUDGET,
                 log_path=tmp_path / "run.csv", estimator=_est(arm))
    assert r.primary_errors >= 0.3 * r.steps, r.summary()  # ~half of the submitted samples raise
    assert r.fallback_steps >= r.primary_errors  # each raising sample was answered by the fallback
    assert r.safe_steps == 0 and not r.latched  # exceptions of the primary are not safety failures
    assert len(read_log(tmp_path / "run.csv")) == r.steps


def test_nan_measurement_latches_the_safe_state(arm, tmp_path: Path) -> None:
    """Three NaN samples from step 20: latched at step 22, zero torque to the end, the log stays finite."""
    def fault(k: int, m: Measurement | None) -> Measurement | None:
        if m is not None and 20 <= k < 23:
            return Measurement(m.seq, m.t_ns, m.t_rig, np.array([math.nan, m.y[1]]), m.flags)
        return m

    rig = FaultRig(InProcessRig(theta0=-math.pi / 2), fault)
    r = run_loop(rig, None, arm["c"], Ts=TS, duration=1.2, budget=BUDGET, log_path=tmp_path / "run.csv",
                 estimator=_est(arm))
    assert r.steps == 60 and r.latched and r.latch_reason == SAFE_NONFINITE
    assert np.all(r.safety[20:23] & SAFE_NONFINITE)
    assert np.all(r.acted[22:] == ACTED_SAFE) and np.all(r.safety[22:] & SAFE_LATCHED)  # latched until reset
    assert np.max(np.abs(r.u[22:])) == pytest.approx(0.0, abs=0)  # the safe output is exactly zero torque
    assert np.all(r.acted[:20] == ACTED_FALLBACK) and np.max(np.abs(r.u[:20])) > 1e-3  # it was controlling before
    log = read_log(tmp_path / "run.csv")  # NaN samples are logged as the last finite measurement
    assert len(log) == 60


def test_stale_measurement_latches(arm, tmp_path: Path) -> None:
    """A rig repeating its last sample (same seq) for 4 steps: stale, latched after 3, the loop runs on."""
    last: list[Measurement] = []

    def fault(k: int, m: Measurement | None) -> Measurement | None:
        if 10 <= k < 14 and last:
            return last[0]
        if m is not None:
            last[:] = [m]
        return m

    r = run_loop(FaultRig(InProcessRig(theta0=-math.pi / 2), fault), None, arm["tight"], Ts=TS, duration=0.8,
                 budget=BUDGET, log_path=tmp_path / "run.csv", estimator=_est(arm))
    assert r.steps == 40 and r.stop_reason == "duration"  # 4 missing < give_up = 10: not lost
    assert np.all(r.safety[10:14] & SAFE_STALE) and not np.any(r.fresh[10:14])
    assert r.latched and np.all(r.u[12:] == 0.0) and np.all(r.acted[12:] == ACTED_SAFE)  # 3rd stale sample latches


def test_udp_rig_server_stopped_mid_run(tmp_path: Path, arm) -> None:
    """The rig server stops after 1 s of a 4 s run: 10 missing samples -> rig lost, safe output, clean end."""
    with serve_in_thread() as (port, stop):
        rig = UDPRig(port=port, theta0=-math.pi / 2)
        t0 = time.monotonic()
        r = run_loop(rig, SlowPrimary(arm["tight"], delay=0.05), arm["c"], Ts=TS, duration=4.0, budget=BUDGET,
                     log_path=tmp_path / "run.csv", estimator=_est(arm),
                     on_step=lambda k: stop.set() if k == 50 else None)
    elapsed = time.monotonic() - t0
    assert r.stop_reason == "rig_lost" and r.latched
    assert 55 <= r.steps <= 75, r.summary()  # ~51 served steps + give_up = 10 (a few queued samples drain first)
    assert elapsed < 3.0  # ended well before the 4 s duration
    assert np.all(r.safety[-1] & SAFE_RIG_LOST) and r.u[-1] == 0.0
    assert r.fallback_steps >= 0.5 * r.steps  # while it ran, the compiled QP answered for the slow primary
    # the UDP rig delivered most samples in time while served (a sample later than the 5 ms read
    # timeout counts as stale: server and loop are both descheduled now and then on this VM)
    assert int(np.sum(r.fresh[:50])) >= 35
    log = read_log(tmp_path / "run.csv")
    assert len(log) == r.steps and abs(log.theta[0] + math.pi / 2) < 1e-3  # starts at -90 deg (ADC resolution)
    assert json.loads((tmp_path / "run.json").read_text())["status"] == "rig_lost"


def test_log_of_a_killed_loop_is_readable(tmp_path: Path) -> None:
    """SIGKILL a 30 s loop after >= 2.5 s: the partial CSV reads back, every flushed row valid (>= 2 s of rows)."""
    log = tmp_path / "run.csv"
    script = textwrap.dedent(f"""
        import math
        from rt.build import BuildConfig, make_controller
        from rt.loop import make_estimator, run_loop
        from rt.rig import InProcessRig
        ctrl, _ = make_controller(BuildConfig())
        run_loop(InProcessRig(theta0=-math.pi / 2), None, ctrl, Ts=0.02, duration=30.0, budget=0.012,
                 log_path={str(log)!r}, estimator=make_estimator(ctrl.system, 4e-4))
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        t_end = time.monotonic() + 40
        timing = tmp_path / "run_timing.csv"
        while time.monotonic() < t_end:  # wait for > 2.5 s of flushed rows
            if timing.is_file() and timing.read_text().count("\n") > 126:
                break
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            time.sleep(0.1)
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    rl = read_log(log)
    assert len(rl) >= 100 and rl.Ts == pytest.approx(0.02, abs=1e-9)  # >= 2 s kept: at most the last second lost
    assert rl.metadata["status"] == "running"  # the start sidecar is there and valid
    np.testing.assert_allclose(rl.t, np.arange(len(rl)) * 0.02, rtol=0, atol=1e-12)  # no torn or missing row


@pytest.mark.slow
def test_real_sdp_primary_is_caught_by_the_fallback(tmp_path: Path) -> None:
    """StochasticMPC on Clarabel (P4 via Algorithm 1, 60-700 ms per step here: the slow primary this test
    needs; the structured default often fits the budget) as primary, TightenedSMPC fallback, 1.5 s."""
    from experiments.chapter6 import Chapter6Config, build_controllers

    sdp = build_controllers(Chapter6Config(solver="CLARABEL"))["smpc"]
    sdp.step(np.array([-math.pi / 2, 0.0, 0.0, 0.0]))  # first solve outside the loop (cvxpy's one-off cost)
    tight, _ = make_controller(BuildConfig())
    r = run_loop(InProcessRig(theta0=-math.pi / 2), sdp, tight, Ts=TS, duration=1.5, budget=BUDGET,
                 log_path=tmp_path / "run.csv", estimator=make_estimator(tight.system, 4e-4))
    assert r.steps == 75 and r.primary_steps == 0, r.summary()  # no SDP step fits 12 ms
    assert r.fallback_steps == 75 and r.safe_steps == 0 and not r.latched
    assert r.primary_solve_times.size >= 2 and np.min(r.primary_solve_times) > 2 * BUDGET  # the SDP did run, slowly
    assert r.primary_late >= 2 and r.primary_busy >= 50  # one sample per SDP solve, the rest found it busy
    # The thread worker's limit, not hidden: the SDP's compiled parts (cvxpy canonicalisation, the
    # solver) hold the GIL for up to ~200 ms at a time, so the loop's own thread is stalled and
    # misses deadlines (measured: 3/50 and 34/100 on this loaded VM, 47/75 in a fresh-clone CI run of the
    # whole suite, 0.63 of the steps). The process worker removes that (tests/rt/test_process_worker.py);
    # here only "the loop survives and keeps answering" is asserted: some samples are met on time.
    assert r.deadline_misses <= 0.8 * r.steps, r.summary()
    assert len(read_log(tmp_path / "run.csv")) == 75
