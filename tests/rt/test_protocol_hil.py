"""Rig protocol layout and a short hardware-in-the-loop run on loopback (rig server + compiled controller)."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from plants.flexible_arm.logs import read_log
from rt import protocol as pr
from rt.build import BuildConfig, build_bundle
from rt.rig_server import serve_in_thread
from tests.rt.machine import attempts_until, judge_disturbed


def test_packet_layout_round_trip() -> None:
    """Sizes fixed by the documented struct formats (both versions); decode(encode(p)) == p; malformed -> None."""
    assert pr.SIZES == {pr.HELLO: 52, pr.MEAS: 60, pr.CMD: 44, pr.BYE: 28, pr.WELCOME: 52, pr.REFUSE: 40}
    assert pr.SIZES_V1 == {pr.HELLO: 36, pr.MEAS: 52, pr.CMD: 36, pr.BYE: 20}
    packets = (pr.Hello(1, 5, 0, -1.5, 20.0, 77), pr.Meas(7, 9, 3, 6, 0.14, -1.2, 3e-3, 1), pr.Cmd(8, 10, 3, 0.1, 7, 16),
               pr.Bye(9, 11, 3), pr.Welcome(0, 12, 3, 77, 0.02, 0.124), pr.Refuse(0, 13, 0, 77, pr.REFUSE_BUSY))
    for p in packets:
        b = pr.encode(p)
        assert len(b) == pr.SIZES[pr._TYPES[type(p)]]
        assert pr.decode(b) == p
    b = pr.encode(pr.Cmd(1, 2, 5, 0.5, 3, 0))
    assert b[:4] == b"SMPC" and pr.HEADER.unpack_from(b)[:6] == (b"SMPC", 2, pr.CMD, 0, 5, 1)
    assert pr.decode(b[:-1]) is None and pr.decode(b"ZZZZ" + b[4:]) is None
    # version 1 decodes (with its own sizes) but is never taken for a version-2 packet
    for p in packets[:4]:
        v1 = pr.encode_v1(p)
        assert len(v1) == pr.SIZES_V1[pr._TYPES[type(p)]] and pr.decode(v1) is None
        r = pr.parse(v1)
        assert r.version == 1 and r.reason == "version" and type(r.packet) is type(p) and r.packet.seq == p.seq


@pytest.mark.slow
def test_hil_loopback_compiled_controller(tmp_path: Path) -> None:
    """3 s of the -90 deg manoeuvre at Ts = 20 ms: (almost) no missed deadline, complete log, the arm moves toward 0."""
    res = build_bundle(BuildConfig(), tmp_path / "bundle")
    steps = 150

    def attempt(i: int) -> dict:
        with serve_in_thread() as (port, _stop):
            proc = subprocess.run([str(res.executable), "--port", str(port), "--steps", str(steps), "--theta0",
                                   str(-math.pi / 2), "--log", str(tmp_path / "run.csv"), "--timing",
                                   str(tmp_path / "t.csv")], capture_output=True, text=True, timeout=30)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout.strip().splitlines()[-1])

    # The command is sent within its 20 ms period. A miss needs the process to be descheduled for
    # more than 10 ms (read timeout Ts/2 + ~20 us compute), which happens on a shared, overloaded
    # test machine (load 4.7 on 2 cores when this was written: 1-4 misses in 150); an idle machine
    # gives 0. 10 % still catches a loop that blocks or computes too long (it would miss every step).
    # Fresh-clone CI under hypervisor steal 0.15-0.31 measured 20 misses (wakes up to 174 ms late):
    # up to 3 attempts; if none meets 10 %, every one must have been disturbed, and 30 % still holds.
    summary, steals = attempts_until(attempt, lambda s: s["misses"] <= 0.10 * steps)
    judge_disturbed(summary["misses"] <= 0.10 * steps, summary["misses"] <= 0.30 * steps, steals, "10 % misses", summary)
    timing = np.genfromtxt(tmp_path / "t.csv", delimiter=",", names=True)
    assert timing.size == steps and int(timing["miss"].sum()) == summary["misses"]
    assert summary["max_compute_us"] < 5000, summary
    log = read_log(tmp_path / "run.csv")
    assert len(log) == steps and log.Ts == pytest.approx(0.02, abs=1e-9)
    assert np.max(np.abs(log.u)) <= 0.124 + 1e-12
    assert abs(log.theta[-1]) < 0.5 * math.pi / 2  # more than halfway to 0 after 3 s
