"""Fault injection on the UDP link (rt/faults.py): dropped, delayed and NaN measurements between
UDPRig and the rig server, on loopback. The rig-server-killed case is
tests/rt/test_loop.py::test_udp_rig_server_stopped_mid_run.

Timing tolerance: as in tests/rt/test_loop.py (``MISS_FRACTION = 0.3``), steps of the shared,
overloaded VM (another engineer's jobs, 25-45 % hypervisor steal when this was written) miss
their deadline or see a sample later than the 5 ms read timeout with no fault injected (measured:
16 of 100 steps woke 20-46 ms late with the fallback alone, the rig server and the proxy being
threads of the same process); a loop that blocked on a missing sample would miss every step of
the outage and after it. The miss bound is asserted on an undisturbed run (hypervisor steal below
``tests.rt.machine.STEAL_DISTURBED``); on a disturbed one (measured: every step 20-150 ms late at
40 % steal) a warning reports the misses instead. The assertions on the faults are exact where the protocol makes
them exact (a fresh sample needs a forwarded packet; every non-fresh step is flagged stale; the
latch and its reason) and bounded where the machine's jitter enters.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plants.flexible_arm.logs import read_log
from rt.binding import CController, compile_shared
from rt.build import BuildConfig, build_bundle, make_controller
from rt.faults import FaultPlan, UDPFaultProxy
from rt.loop import ACTED_FALLBACK, ACTED_SAFE, LoopResult, make_estimator, run_loop
from rt.rig import UDPRig
from rt.rig_server import serve_in_thread
from rt.safety import SAFE_LATCHED, SAFE_NONFINITE, SAFE_RIG_LOST, SAFE_STALE, SafetyConfig
from smpc.errors import ValidationError
from tests.rt.machine import STEAL_DISTURBED, cpu_ticks, steal_share

TS, BUDGET = 0.02, 0.012
STEPS = 100
MISS_FRACTION = 0.3  # see the module docstring


@pytest.fixture(scope="module")
def arm(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    ctrl, _ = make_controller(BuildConfig())
    out = tmp_path_factory.mktemp("faults_bundle")
    build_bundle(BuildConfig(), out, compile=False)
    return {"c": CController(compile_shared(out)), "system": ctrl.system}


def _run_through_proxy(arm: dict[str, Any], plan: FaultPlan, log: Path, safety: SafetyConfig) -> tuple[LoopResult, UDPFaultProxy]:
    with serve_in_thread() as (port, _stop):
        proxy = UDPFaultProxy(port, plan, max_duration=30.0)
        try:
            proxy.start()
            before = cpu_ticks()
            r = run_loop(UDPRig(port=proxy.port, theta0=-math.pi / 2), None, arm["c"], Ts=TS, duration=STEPS * TS,
                         budget=BUDGET, log_path=log, estimator=make_estimator(arm["system"], 4e-4), safety=safety)
            steal = steal_share(before, cpu_ticks())
        finally:
            proxy.stop()
    if steal < STEAL_DISTURBED:
        assert r.deadline_misses <= MISS_FRACTION * STEPS, (steal, r.summary())
    elif r.deadline_misses > MISS_FRACTION * STEPS:
        warnings.warn(f"{r.deadline_misses} misses not judged: hypervisor steal {steal:.2f} during the run",
                      stacklevel=2)
    return r, proxy


def _timing_flags(r: LoopResult) -> np.ndarray:
    t = np.genfromtxt(r.timing_path, delimiter=",", names=True)
    assert t.size == r.steps  # the timing log is complete, one row per step
    return t["safety"].astype(int)


def _first_latched(r: LoopResult) -> int:
    return int(np.flatnonzero(r.safety & SAFE_LATCHED)[0])


def test_dropped_and_delayed_packets_then_an_outage(arm, tmp_path: Path) -> None:
    """10 % dropped and 10 % delayed (9 ms > the 5 ms read timeout) samples: stale steps counted,
    control goes on; then 10 lost samples in a row (> max_bad = 5): latched safe state (stale)."""
    outage = frozenset(range(60, 70))
    # seed 2: the first seed of 0.. whose draws satisfy the preconditions below
    plan = FaultPlan(drop_fraction=0.1, delay_fraction=0.1, delay_s=0.009, seed=2, drop_seqs=outage)
    acts = [plan.decide(s) for s in range(2, 60)]
    faulty = [a != "pass" for a in acts]
    # the plan before the outage: some of each fault, never more than 2 in a row (below max_bad),
    # none right before or after the outage (so it is 10 missing samples, below give_up)
    assert acts.count("drop") >= 4 and acts.count("delay") >= 4
    assert max(sum(faulty[i:i + 3]) for i in range(len(faulty) - 2)) <= 2
    assert all(plan.decide(s) == "pass" for s in (58, 59, 70, 71))
    safety = SafetyConfig(max_bad=5, give_up=20)
    r, proxy = _run_through_proxy(arm, plan, tmp_path / "run.csv", safety)
    assert r.steps == STEPS and r.stop_reason == "duration", r.summary()  # 10 missing < give_up: not lost
    assert proxy.counts["drop"] >= 10 + 4 and proxy.counts["delay"] >= 4, proxy.counts
    # a fresh step needs a forwarded packet: fresh <= forwarded packets up to the last seq used
    last = int(r.meas_seq.max())
    forwarded = sum(1 for s, a in proxy.actions.items() if s <= last and a != "drop")
    assert int(np.sum(r.fresh)) <= forwarded
    # the outage and every dropped sample before it give a stale step each (isolated drops: the next sample is
    # another period's); a delayed sample is stale only when it misses its period's read window, which depends on
    # the loop's phase against the server's clock (measured on a quiet machine: 17 stale steps for 10 + 5 drops
    # + 7 delays), so delays are not counted here
    assert r.summary()["stale_steps"] == int(np.sum(~r.fresh)) >= 10 + acts.count("drop")
    assert np.all(r.safety[~r.fresh] & SAFE_STALE)  # every missing / late sample is flagged
    # before the outage the compiled QP controlled the arm, nothing latched
    k_latch = _first_latched(r)
    assert 59 + 4 - 2 <= k_latch <= 59 + 10, (k_latch, r.summary())  # 5th bad sample, within the outage
    assert np.all(r.acted[:58] == ACTED_FALLBACK) and np.max(np.abs(r.u[:58])) > 1e-3
    assert r.latched and r.latch_reason == SAFE_STALE and not np.any(r.safety & SAFE_RIG_LOST)
    assert np.all(r.acted[k_latch:] == ACTED_SAFE) and np.all(r.u[k_latch:] == 0.0)  # zero torque to the end
    # the log says so: the timing CSV's flags, the sidecar's summary; the rig log is complete
    flags = _timing_flags(r)
    assert np.all(flags[k_latch:] & SAFE_LATCHED) and not np.any(flags[:k_latch] & SAFE_LATCHED)
    md = json.loads((tmp_path / "run.json").read_text())
    assert md["summary"]["latched"] is True and md["summary"]["latch_reason"] == ["stale"]
    log = read_log(tmp_path / "run.csv")
    assert len(log) == STEPS and np.allclose(log.t, np.arange(STEPS) * TS, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(log.u)) and np.all(np.isfinite(log.theta))


def test_nan_measurements_over_udp_reach_the_safe_state(arm, tmp_path: Path) -> None:
    """The proxy sets theta = NaN in 8 consecutive MEAS packets (seq 40-47): flagged non-finite,
    latched after max_bad = 3 bad samples, zero torque to the end; the rig log stays finite and complete.

    8 rather than 3: on the loaded VM a late step reads two queued samples and uses the newer
    (measured: 2 of 5 NaN samples read in one run), so 8 leave at least 3 read."""
    plan = FaultPlan(nan_seqs=frozenset(range(40, 48)))
    r, proxy = _run_through_proxy(arm, plan, tmp_path / "run.csv", SafetyConfig())
    assert proxy.counts["nan"] == 8 and r.steps == STEPS and r.stop_reason == "duration"
    assert r.summary()["nonfinite_steps"] >= 3  # at least max_bad of them were read (the newest sample wins)
    assert np.all(np.isnan(r.y[r.safety & SAFE_NONFINITE != 0][:, 0]))  # exactly the NaN samples were flagged
    k_latch = _first_latched(r)
    assert 39 + 2 - 2 <= k_latch <= 39 + 8, (k_latch, r.summary())  # the 3rd bad sample, within the burst
    assert r.latched and r.latch_reason & (SAFE_NONFINITE | SAFE_STALE)  # NaN (or a late sample in the burst)
    assert np.any(r.safety[:k_latch + 1] & SAFE_NONFINITE)  # the NaN samples led to it
    assert np.all(r.acted[k_latch:] == ACTED_SAFE) and np.all(r.u[k_latch:] == 0.0)
    assert np.all(r.acted[:38] == ACTED_FALLBACK)
    flags = _timing_flags(r)
    assert np.all(flags[k_latch:] & SAFE_LATCHED)
    md = json.loads((tmp_path / "run.json").read_text())
    assert md["summary"]["latched"] is True and md["summary"]["nonfinite_steps"] >= 3
    log = read_log(tmp_path / "run.csv")  # NaN samples logged as the last finite measurement
    assert len(log) == STEPS and np.all(np.isfinite(log.theta))


def test_fault_plan_is_deterministic_and_validated() -> None:
    """decide() depends only on (seed, seq); explicit sets win; fractions near their rates; bad fields named."""
    p = FaultPlan(drop_fraction=0.2, delay_fraction=0.1, seed=3, nan_seqs=frozenset({5}), drop_seqs=frozenset({5, 6}))
    a = [p.decide(s) for s in range(1, 2001)]
    assert a == [p.decide(s) for s in range(1, 2001)] and a[4] == "nan" and a[5] == "drop"
    # binomial(2000, 0.2): sd 18, so +-4 sd = +-72; (0.1: sd 13.4, +-54)
    assert abs(a.count("drop") - 400) <= 72 and abs(a.count("delay") - 200) <= 54
    for kw, name in (({"drop_fraction": 1.5}, "drop_fraction"), ({"drop_fraction": 0.7, "delay_fraction": 0.5},
                                                                 "delay_fraction"), ({"delay_s": 0.0}, "delay_s")):
        with pytest.raises(ValidationError) as info:
            FaultPlan(**kw)
        assert info.value.field == name
    with pytest.raises(ValidationError) as info:
        UDPFaultProxy(5600, FaultPlan(), upstream_host="10.0.0.1")
    assert info.value.field == "upstream_host"
