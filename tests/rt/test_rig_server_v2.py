"""The rig server's session rules and boundary checks (protocol version 2, issue 26), packet by packet.

A raw client socket speaks :mod:`rt.protocol` to :func:`rt.rig_server.serve_in_thread`; each case checks the
answer (``WELCOME`` / ``REFUSE`` with its reason) and the report's counters. Also: :class:`rt.rig.UDPRig`
reports refusals as errors with the reason and drops forged measurements, and ``smpc rt rig-server --json``
writes its report on SIGTERM.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plants.flexible_arm.params import resolve_parameters
from rt import protocol as pr
from rt.rig import RigError, UDPRig
from rt.rig_server import COUNTERS, RigServerConfig, rig_travel, serve_in_thread
from smpc.errors import ValidationError
from tests.rt.fake_rig import FakeServer

ROOT = Path(__file__).resolve().parents[2]
TS = 0.02


class Raw:
    """A client socket that sends hand-made packets and reads the server's answers."""

    def __init__(self, port: int, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect(("127.0.0.1", port))
        self.key = key
        self.seq = 0

    def send(self, p: pr.Packet | bytes) -> bytes:
        b = p if isinstance(p, bytes) else pr.encode(p, self.key)
        self.sock.send(b)
        return b

    def next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def hello(self, theta0: float = 0.2, duration: float = 0.0, nonce: int | None = None) -> bytes:
        return self.send(pr.Hello(self.next_seq(), -1, 0, theta0, duration, pr.new_id() if nonce is None else nonce))

    def wait(self, cls: type, timeout: float = 2.0) -> Any:
        """The next packet of type ``cls`` that parses as valid (others skipped)."""
        self.sock.settimeout(timeout)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            try:
                r = pr.parse(self.sock.recv(512), self.key)
            except socket.timeout:
                break
            if isinstance(r.packet, cls) and (r.ok or isinstance(r.packet, pr.Refuse)):
                return r.packet
        raise AssertionError(f"no {cls.__name__} within {timeout} s")

    def close(self) -> None:
        self.sock.close()


def _run(cfg: RigServerConfig, tmp: Path, body: Any) -> dict[str, Any]:
    path = tmp / "report.json"
    with serve_in_thread(cfg, report_path=str(path)) as (port, _stop):
        body(port)
        time.sleep(0.1)
    return json.loads(path.read_text())


def _nonzero(counters: dict[str, Any]) -> dict[str, int]:
    return {c: counters[c] for c in COUNTERS if counters[c]}


def test_travel_is_what_the_potentiometer_reads() -> None:
    """The default travel is the hub potentiometer's calibration (2.3.1) at the ADC's +-10 V."""
    lo, hi = rig_travel()
    # theta[deg] = 68.1027 V - 109.0188 at V = -10 and +10
    assert lo == pytest.approx(math.radians(-68.1027 * 10 - 109.0188), rel=1e-12)
    assert hi == pytest.approx(math.radians(68.1027 * 10 - 109.0188), rel=1e-12)


def test_hello_validated_at_the_boundary(tmp_path: Path) -> None:
    """Non-finite or out-of-travel theta0, non-finite or negative duration: REFUSE with the reason, counted."""
    cases = [(math.nan, 0.0, pr.REFUSE_THETA0), (math.inf, 0.0, pr.REFUSE_THETA0), (-math.inf, 0.0, pr.REFUSE_THETA0),
             (2.5, 0.0, pr.REFUSE_THETA0), (0.0, math.nan, pr.REFUSE_DURATION), (0.0, math.inf, pr.REFUSE_DURATION),
             (0.0, -1.0, pr.REFUSE_DURATION)]
    answers = []

    def body(port: int) -> None:
        c = Raw(port)
        for theta0, duration, _ in cases:
            nonce = pr.new_id()
            c.hello(theta0, duration, nonce)
            r = c.wait(pr.Refuse)
            answers.append((r.nonce == nonce, r.reason))
        # a valid HELLO is still accepted afterwards (the refusals started nothing)
        c.hello(0.1, 0.05)  # 0.05 s: over before the server stops
        assert c.wait(pr.Welcome).session != 0
        c.close()

    cfg = RigServerConfig(port=0, Ts=TS, travel=(-2.0, 2.0), max_sessions=1)
    rep = _run(cfg, tmp_path, body)
    assert answers == [(True, code) for *_, code in cases]
    assert _nonzero(rep["total"]) == {"refused_theta0": 4, "refused_duration": 3}
    assert _nonzero(rep["outside_sessions"]) == {"refused_theta0": 4, "refused_duration": 3}
    assert rep["total"]["sessions"] == 1 and rep["sessions"][0]["ended"] == "duration"
    # the Python client reports the reason as an error, at once (2.5 rad is outside the travel given here)
    with serve_in_thread(cfg) as (port, _stop):
        t0 = time.monotonic()
        with pytest.raises(RigError, match="refused the session: theta0"):
            UDPRig(port=port, theta0=2.5, connect_timeout=5.0).start()
        assert time.monotonic() - t0 < 1.0  # no retry loop hid the refusal for the 5 s timeout


def _meas_then(c: Raw, sid: int, after: int = 0) -> pr.Meas:
    while True:
        m = c.wait(pr.Meas)
        if m.session == sid and m.seq > after:
            return m


def test_commands_checked_clamped_and_replays_dropped(tmp_path: Path) -> None:
    """CMD u NaN/inf ignored and counted, |u| > tau_max clamped and counted, replayed / reordered CMD and BYE
    and a replayed HELLO dropped and counted; the clamped command acts exactly as u = tau_max would."""
    logs: list[list[float]] = []

    def session(port: int, u_big: float, bad: bool) -> None:
        c = Raw(port)
        c.hello(-0.3)
        sid = c.wait(pr.Welcome).session
        m = _meas_then(c, sid)
        thetas = [m.theta]
        for k in range(30):
            if bad and k == 3:
                c.send(pr.Cmd(c.next_seq(), -1, sid, math.nan, m.seq, 0))
                c.send(pr.Cmd(c.next_seq(), -1, sid, math.inf, m.seq, 0))
                c.send(pr.Cmd(c.next_seq(), -1, sid, -math.inf, m.seq, 0))
            sent = c.send(pr.Cmd(c.next_seq(), -1, sid, u_big if k < 15 else -u_big, m.seq, 0))
            if bad and k == 5:
                c.send(sent)  # the same packet again
                c.send(pr.Cmd(c.seq - 1, -1, sid, 0.0, m.seq, 0))  # an older sequence number (reordered)
                c.send(pr.Bye(c.seq - 2, -1, sid))  # a BYE with an old sequence number
            m = _meas_then(c, sid, m.seq)
            thetas.append(m.theta)
        logs.append(thetas)
        c.send(pr.Bye(c.next_seq(), -1, sid))
        c.close()

    u_max = resolve_parameters("default").tau_max  # the drive's limit of the served plant
    cfg = RigServerConfig(port=0, Ts=TS, seed=5, W=0.0, command_delay=0.012, max_sessions=2)
    rep = _run(cfg, tmp_path, lambda port: (session(port, 5.0, True), session(port, u_max, False)))
    assert rep["u_max"] == u_max
    bad, ref = rep["sessions"]
    assert _nonzero(bad) == {"dropped_nonfinite_u": 3, "clamped_u": 30, "replayed_cmd": 2, "replayed_bye": 1}, bad
    assert _nonzero(ref) == {}, ref
    # clamping at the boundary: +-5 N m acted as +-tau_max (same seed, no noise, fixed command delay)
    # (judged when every command took effect at the fixed delay; a loaded machine can make one late)
    if all(s["late_commands"] == 0 for s in (bad, ref)):
        assert logs[0] == logs[1]
    else:
        warnings.warn("clamping: a command was late for the fixed delay, trajectories not compared", stacklevel=1)
    assert bad["ended"] == "bye" and ref["ended"] == "bye"


def test_session_rules_busy_restart_takeover_version(tmp_path: Path) -> None:
    """Another address: BUSY while the client is active, accepted once it has been silent past the watchdog;
    the session's own address restarts it; a replayed HELLO and version-1 packets are refused or dropped."""
    events: dict[str, Any] = {}

    def body(port: int) -> None:
        a, b = Raw(port), Raw(port)
        a_hello = a.hello(0.1)
        sid = a.wait(pr.Welcome).session
        m = _meas_then(a, sid)
        a.send(pr.Cmd(a.next_seq(), -1, sid, 0.0, m.seq, 0))
        b.hello(0.2)
        events["busy"] = b.wait(pr.Refuse).reason
        a.send(a_hello)  # A's own HELLO again: its nonce was used
        b.send(pr.encode_v1(pr.Hello(1, -1, 0, 0.2, 0.0)))
        events["v1"] = b.wait(pr.Refuse).reason
        b.send(pr.encode_v1(pr.Cmd(2, -1, 0, 0.1, 1, 0)))
        a.hello(0.1)  # A restarts its own session: a new id
        sid2 = a.wait(pr.Welcome).session
        events["restart_new_id"] = sid2 != sid
        a.send(pr.Cmd(a.next_seq(), -1, sid, 0.0, 1, 0))  # the old session's id is dead
        time.sleep(8 * TS)  # A falls silent for more than the watchdog (5 periods)
        b.hello(0.2)
        events["takeover"] = b.wait(pr.Welcome).session not in (0, sid, sid2)
        a.close()
        b.close()

    rep = _run(RigServerConfig(port=0, Ts=TS, max_sessions=3), tmp_path, body)
    assert events == {"busy": pr.REFUSE_BUSY, "v1": pr.REFUSE_VERSION, "restart_new_id": True, "takeover": True}
    first, second, third = rep["sessions"]
    assert (first["ended"], second["ended"], third["ended"]) == ("restarted", "taken_over", "stopped")
    assert _nonzero(first) == {"refused_busy": 1, "replayed_hello": 1, "refused_version": 1, "dropped_version": 1}
    assert _nonzero(second) == {"dropped_session": 1}
    assert first["session_id"] != second["session_id"] != third["session_id"]


def test_authentication(tmp_path: Path) -> None:
    """With a key: untagged HELLO refused (auth), wrong-key packets dropped; a keyless server refuses tagged HELLOs;
    the client's key mismatch is an error naming the reason; a key file too short is a ValidationError."""
    key = tmp_path / "rig.key"
    key.write_bytes(b"s3cret-key-for-the-rig-0123456789\n")
    other = tmp_path / "other.key"
    other.write_bytes(os.urandom(32))
    short = tmp_path / "short.key"
    short.write_bytes(b"short\n")
    with pytest.raises(ValidationError, match="key_file"):
        pr.load_key(short)
    with pytest.raises(ValidationError, match="key_file") as exc:
        UDPRig(port=5600, key_file=str(tmp_path / "missing.key"))
    assert "s3cret" not in str(exc.value)

    def body(port: int) -> None:
        with pytest.raises(RigError, match="refused the session: auth"):
            UDPRig(port=port, connect_timeout=2.0).start()  # no key: the server says why
        with pytest.raises(RigError, match="did not answer"):
            UDPRig(port=port, connect_timeout=0.5, key_file=str(other)).start()  # wrong key: silence
        rig = UDPRig(port=port, key_file=str(key), duration=0.2)
        rig.start()
        m = rig.read(time.monotonic_ns() + 10**9)
        assert m is not None and rig.session_id != 0
        rig.write(0.01, m.seq)
        rig.close()

    rep = _run(RigServerConfig(port=0, Ts=TS, key_file=str(key), max_sessions=1), tmp_path, body)
    out = rep["outside_sessions"]
    assert out["refused_auth"] >= 1 and out["dropped_tag"] >= 1, out
    assert rep["authenticated"] is True and rep["sessions"][0]["commands"] == 1
    assert "s3cret" not in json.dumps(rep)  # the key file's path is recorded, never the key
    with serve_in_thread(RigServerConfig(port=0, Ts=TS, max_sessions=1)) as (port, _stop):
        with pytest.raises(RigError, match="refused the session: auth"):
            UDPRig(port=port, key_file=str(key), connect_timeout=2.0).start()


@pytest.mark.parametrize("auth", [False, True], ids=["open", "hmac"])
def test_client_checks_every_measurement(tmp_path: Path, auth: bool) -> None:
    """UDPRig takes only measurements of its session, with a valid tag, with increasing sequence numbers."""
    keyf = tmp_path / "k"
    keyf.write_bytes(bytes(range(16, 48)))
    key = pr.load_key(keyf) if auth else None
    srv = FakeServer(key)
    sid = 0x1234_5678_9ABC_DEF0
    th = threading.Thread(target=srv.welcome, args=(sid,), daemon=True)
    th.start()
    rig = UDPRig(port=srv.port, key_file=str(keyf) if auth else None, connect_timeout=2.0)
    rig.start()
    th.join()
    assert rig.session_id == sid and rig.u_max == 0.2
    srv.meas(2, sid + 1, 9.0)  # another session's id
    srv.meas(1, sid, 9.0)  # replay of seq 1
    if auth:
        srv.meas(3, sid, 9.0, key=b"x" * 32)  # forged tag
    srv.meas(4, sid, 0.7)
    time.sleep(0.05)
    got = []
    while (m := rig.read(time.monotonic_ns() + 10**8)) is not None:
        got.append(float(m.y[0]))
    assert got in ([0.7], [0.5, 0.7]), got  # the pending first sample may be overtaken by seq 4
    want = {"session": 1, "replayed": 1, "tag": 1 if auth else 0}
    assert {k: rig.dropped[k] for k in want} == want
    rig.close()
    srv.close()


def test_cli_report_on_sigterm(tmp_path: Path) -> None:
    """``smpc rt rig-server --key-file K --json FILE`` stopped by SIGTERM writes its report; no key in any output."""
    key = tmp_path / "rig.key"
    key.write_bytes(b"cli-key-0123456789abcdef-cli-key")
    report = tmp_path / "rep.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "smpc_cli", "rt", "rig-server", "--port", "0", "--key-file",
                             str(key), "--json", str(report)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, cwd=ROOT)
    try:
        line = proc.stdout.readline()  # "rig server on 127.0.0.1:PORT, ..."
        port = int(line.split(":")[1].split(",")[0])
        rig = UDPRig(port=port, key_file=str(key), connect_timeout=10.0)
        rig.start()
        for _ in range(5):
            m = rig.read(time.monotonic_ns() + 10**9)
            rig.write(1.0, m.seq)  # above tau_max: clamped
        rig.close()
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    rep = json.loads(report.read_text())
    assert rep["metadata"]["command"] == "smpc rt rig-server" and "numpy" in rep["metadata"]["versions"]
    assert rep["total"]["sessions"] == 1 and rep["sessions"][0]["clamped_u"] == 5 and rep["authenticated"]
    assert set(COUNTERS) <= set(rep["total"]) and all(
        k.split("_")[0] in ("refused", "dropped", "replayed", "clamped") for k in COUNTERS)
    for text in (line + out + err, report.read_text()):
        assert "cli-key" not in text
    assert np.isfinite(rep["u_max"])
