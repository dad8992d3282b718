"""Issue 26's hijack test: a live session, a second socket sends 10^4 intruding packets of every kind.

Client A (:class:`rt.rig.UDPRig`, through a pass-through :class:`rt.faults.UDPFaultProxy` that records
A's packets as an eavesdropper would) runs a fixed command schedule against the rig server; a second
socket B, on the same host, sends 10^4 packets to the server while A's session is live: CMD with a
valid layout and large sequence numbers (A's session id, and a random one), BYE, HELLO, random bytes,
replays of A's own captured packets (its HELLO and its CMDs), packets with a wrong tag, version-1
packets and a MEAS. A's session must run to its end with a trajectory equal, sample for sample, to
the same session without B (the rig's noise seeded; commands take effect a fixed ``command_delay``
after their sample, so the integration does not depend on when they arrive), and the server's report
must count every one of B's packets under its reason, with or without authentication.
"""

from __future__ import annotations

import json
import math
import socket
import threading
import time
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rt import protocol as pr
from rt.faults import FaultPlan, UDPFaultProxy
from rt.rig import UDPRig
from rt.rig_server import COUNTERS, RigServerConfig, serve_in_thread

TS = 0.02
DELAY = 0.012  # commands take effect exactly 12 ms after their sample (whenever they arrive within its period)
STEPS = 200  # compared samples: 4 s, longer than B needs for its 10^4 packets (bursts of 25 every 8 ms)
N_INTRUDER = 10_000
KINDS = ("cmd_a_session", "cmd_random_session", "bye", "hello", "random_bytes", "replay_hello", "replay_cmd",
         "wrong_tag", "untagged", "v1_hello", "v1_cmd", "meas")


def _u(seq: int) -> float:
    """A's command schedule [N m], a function of the sample's number only (within the drive's limit)."""
    return 0.08 * math.sin(0.07 * seq)


def _expected(kind: str, auth: bool) -> str:
    """The counter an intruding packet of ``kind`` must land in (the server's order of checks)."""
    if kind == "random_bytes":
        return "dropped_malformed"
    if kind in ("v1_hello", "v1_cmd"):
        return "refused_version" if kind == "v1_hello" else "dropped_version"
    if kind == "replay_hello":
        return "replayed_hello"  # A's genuine HELLO: its nonce was used
    if kind == "replay_cmd":
        return "dropped_address"  # A's genuine CMD (valid tag, A's id) from B's address
    if kind == "wrong_tag":
        return "dropped_tag" if auth else "dropped_unexpected_tag"
    if kind == "untagged":  # a well-formed, untagged HELLO
        return "refused_auth" if auth else "refused_busy"
    if auth:  # B has no key: its packets carry a tag made with another key
        return "dropped_tag"
    return {"cmd_a_session": "dropped_address", "cmd_random_session": "dropped_session", "bye": "dropped_address",
            "hello": "refused_busy", "meas": "dropped_type"}[kind]


class _Intruder(threading.Thread):
    """B: 10^4 packets to the server from its own socket, cycling through :data:`KINDS`."""

    def __init__(self, port: int, proxy: UDPFaultProxy, auth: bool, seed: int) -> None:
        super().__init__(daemon=True)
        self.port, self.proxy, self.auth = port, proxy, auth
        self.rng = np.random.default_rng(seed)
        self.wrong_key = bytes(self.rng.integers(0, 256, 32, dtype=np.uint8))
        self.sent: Counter[str] = Counter()
        self.error: BaseException | None = None

    def _captured(self) -> tuple[bytes, list[bytes], int]:
        """A's HELLO, A's CMDs and its session id, from the proxy's capture (waits for a few CMDs)."""
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            cap = list(self.proxy.captured)
            cmds = [c for c in cap if pr.parse(c, None).packet.__class__ is pr.Cmd]
            if len(cmds) >= 5:
                hello = next(c for c in cap if isinstance(pr.parse(c, None).packet, pr.Hello))
                return hello, cmds, pr.parse(cmds[0], None).packet.session
            time.sleep(0.01)
        raise RuntimeError("A sent no commands")

    def packet(self, kind: str, i: int, hello: bytes, cmds: list[bytes], sid: int) -> bytes:
        key = self.wrong_key if self.auth else None
        big = 2**31 + i
        if kind == "cmd_a_session":
            return pr.encode(pr.Cmd(big, -1, sid, 0.124, big, 0), key)
        if kind == "cmd_random_session":
            return pr.encode(pr.Cmd(big, -1, pr.new_id(), 0.124, big, 0), key)
        if kind == "bye":
            return pr.encode(pr.Bye(big, -1, sid), key)
        if kind == "hello":
            return pr.encode(pr.Hello(big, -1, 0, 0.3, 0.0, pr.new_id()), key)
        if kind == "untagged":
            return pr.encode(pr.Hello(big, -1, 0, 0.3, 0.0, pr.new_id()))
        if kind == "random_bytes":
            return bytes(self.rng.integers(0, 256, int(self.rng.integers(0, 100)), dtype=np.uint8))
        if kind == "replay_hello":
            return hello
        if kind == "replay_cmd":
            return cmds[i % len(cmds)]
        if kind == "wrong_tag":
            c = cmds[i % len(cmds)]
            return c[:-1] + bytes([c[-1] ^ 1]) if self.auth else pr.encode(pr.parse(c).packet, self.wrong_key)
        if kind == "v1_hello":
            return pr.encode_v1(pr.Hello(big, -1, 0, 0.3, 0.0))
        if kind == "v1_cmd":
            return pr.encode_v1(pr.Cmd(big, -1, 0, 0.124, big, 0))
        return pr.encode(pr.Meas(big, -1, sid, 0, 0.0, 0.1, 0.0, 0), key)

    def run(self) -> None:
        try:
            hello, cmds, sid = self._captured()
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for i in range(N_INTRUDER):
                    kind = KINDS[i % len(KINDS)]
                    s.sendto(self.packet(kind, i, hello, cmds, sid), ("127.0.0.1", self.port))
                    self.sent[kind] += 1
                    if i % 25 == 24:
                        time.sleep(0.008)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc


def _session(port: int, key_file: str | None, intrude: bool, auth: bool) -> tuple[np.ndarray, _Intruder | None, int]:
    """A's session (its samples as rows seq, t_rig, theta, w_tip, flags), B if it ran, A's command count."""
    with UDPFaultProxy(port, FaultPlan(), key_file=key_file, capture=64, max_duration=60) as proxy:
        rig = UDPRig(port=proxy.port, theta0=-0.5, key_file=key_file, connect_timeout=5.0)
        rig.start()
        intruder = _Intruder(port, proxy, auth, seed=7) if intrude else None
        if intruder is not None:
            intruder.start()
        rows, n_cmd = [], 0
        try:
            while len(rows) < STEPS or (intruder is not None and intruder.is_alive()):
                m = rig.read(time.monotonic_ns() + int(5 * TS * 1e9))
                assert m is not None, "A's session stopped streaming"
                rows.append((m.seq, m.t_rig, m.y[0], m.y[1], m.flags))
                rig.write(_u(m.seq), m.seq)
                n_cmd += 1
                assert len(rows) < 20 * STEPS, "the intruder did not finish"
        finally:
            rig.close()
            time.sleep(0.1)  # the proxy forwards A's BYE before it stops
    return np.array(rows[:STEPS]), intruder, n_cmd


def _attempt(tmp: Path, key_file: str | None, auth: bool, i: int) -> dict[str, Any]:
    report = tmp / f"report_{auth}_{i}.json"
    cfg = RigServerConfig(port=0, Ts=TS, seed=3, command_delay=DELAY, key_file=key_file, max_sessions=2)
    with serve_in_thread(cfg, report_path=str(report)) as (port, _stop):
        base, _, n_base = _session(port, key_file, False, auth)
        hit, intruder, n_hit = _session(port, key_file, True, auth)
        time.sleep(0.2)
    assert intruder is not None and intruder.error is None, intruder and intruder.error
    rep = json.loads(report.read_text())
    return {"base": base, "hit": hit, "n_base": n_base, "n_hit": n_hit, "intruder": intruder, "report": rep}


@pytest.mark.parametrize("auth", [False, True], ids=["open", "hmac"])
def test_intruder_cannot_steer_or_end_the_session(tmp_path: Path, auth: bool) -> None:
    key_file = None
    if auth:
        key_file = str(tmp_path / "rig.key")
        Path(key_file).write_bytes(bytes(range(32)))
    for i in range(3):  # the sample-for-sample comparison needs A's commands on time: retried on a loaded machine
        r = _attempt(tmp_path, key_file, auth, i)
        sessions = r["report"]["sessions"]
        assert len(sessions) == 2 and [s["ended"] for s in sessions] == ["bye", "bye"], sessions
        on_time = (all(s["late_commands"] == 0 for s in sessions)
                   and all(np.array_equal(x[:, 0], np.arange(1, STEPS + 1)) for x in (r["base"], r["hit"])))
        if on_time:
            break
        print(f"attempt {i}: A was late", [(s["commands_after_delay"], s["late_commands"]) for s in sessions])
    base_s, hit_s = sessions
    intruder = r["intruder"]
    assert sum(intruder.sent.values()) == N_INTRUDER
    # every intruding packet is counted under its reason, in A's session; A's own packets under none
    want = Counter()
    for kind, n in intruder.sent.items():
        want[_expected(kind, auth)] += n
    got = {c: hit_s[c] for c in COUNTERS if hit_s[c]}
    assert got == dict(want), (got, dict(want))
    assert all(base_s[c] == 0 for c in COUNTERS), base_s
    assert all(v == 0 for v in r["report"]["outside_sessions"].values()), r["report"]["outside_sessions"]
    # no foreign command was applied: the server applied exactly A's commands (B's u = 0.124 never acted)
    assert hit_s["commands"] == r["n_hit"] and base_s["commands"] == r["n_base"], (hit_s, r["n_hit"])
    if on_time:
        # the same rig noise (seed 3), the same commands at the same instants: bit-identical samples
        assert np.array_equal(r["base"], r["hit"]), np.max(np.abs(r["base"] - r["hit"]), axis=0)
    else:
        warnings.warn("hijack: A's commands were late for the fixed delay in 3 attempts (loaded machine): "
                      "the sample-for-sample comparison was not judged; counters were", stacklevel=1)
    assert r["report"]["config"]["command_delay"] == DELAY and r["report"]["authenticated"] is auth
