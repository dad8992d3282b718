"""Fault injection on the UDP rig link: a loopback proxy between :class:`rt.rig.UDPRig` and the rig server.

:class:`UDPFaultProxy` listens on ``127.0.0.1`` (an ephemeral port), forwards the client's packets
(``HELLO``, ``CMD``, ``BYE``) to the rig server unchanged, and the server's ``MEAS`` packets back
to the client according to a :class:`FaultPlan`, decided per measurement sequence number (the other
server packets, ``WELCOME`` and ``REFUSE``, pass unchanged):

- ``drop``: the packet is not forwarded (a lost sample);
- ``delay``: forwarded ``delay_s`` seconds later (a late sample);
- ``nan``: forwarded with ``theta = NaN`` (a broken sensor reading; on an authenticated link the proxy
  needs the key, ``key_file``, to tag the altered packet: without it the client drops it as forged);
- ``pass``: forwarded at once.

The decision for a sequence number is deterministic: the explicit sets (``nan_seqs``,
``drop_seqs``, ``delay_seqs``, in that order) first, then ``drop_fraction`` / ``delay_fraction``
drawn from ``numpy.random.default_rng([seed, seq])``, so a test can compute the plan in advance
(:meth:`FaultPlan.decide`). Only loopback is accepted, the proxy runs in one daemon thread with a
bounded select loop, and it stops by itself after ``max_duration`` seconds (or :meth:`stop`).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rt import protocol as pr
from smpc.errors import ValidationError

__all__ = ["ACTIONS", "FaultPlan", "UDPFaultProxy"]

ACTIONS = ("pass", "drop", "delay", "nan")
_LOOPBACK = ("127.0.0.1", "localhost")


def _fraction(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
        raise ValidationError(name, f"expected a fraction in [0, 1], got {v!r}")
    return float(v)


@dataclass(frozen=True)
class FaultPlan:
    """What happens to each ``MEAS`` packet (module docstring).

    Parameters
    ----------
    drop_fraction, delay_fraction : float
        Probability that a packet not in an explicit set is dropped / delayed
        (``drop_fraction + delay_fraction <= 1``).
    delay_s : float
        Delay of a delayed packet [s].
    seed : int
        Seed of the per-sequence draws.
    drop_seqs, delay_seqs, nan_seqs : frozenset of int
        Sequence numbers always dropped / delayed / given a NaN ``theta``.
    """

    drop_fraction: float = 0.0
    delay_fraction: float = 0.0
    delay_s: float = 0.008
    seed: int = 0
    drop_seqs: frozenset[int] = field(default_factory=frozenset)
    delay_seqs: frozenset[int] = field(default_factory=frozenset)
    nan_seqs: frozenset[int] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        d = _fraction("drop_fraction", self.drop_fraction)
        e = _fraction("delay_fraction", self.delay_fraction)
        if d + e > 1.0:
            raise ValidationError("delay_fraction", f"drop_fraction + delay_fraction must be <= 1, got {d + e}")
        if isinstance(self.delay_s, bool) or not isinstance(self.delay_s, (int, float)) or not (
                math.isfinite(self.delay_s) and 0 < self.delay_s <= 5.0):
            raise ValidationError("delay_s", f"expected a delay in (0, 5] s, got {self.delay_s!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValidationError("seed", f"expected a nonnegative integer, got {self.seed!r}")
        for name in ("drop_seqs", "delay_seqs", "nan_seqs"):
            v = getattr(self, name)
            if not isinstance(v, frozenset) or not all(isinstance(s, int) and s >= 0 for s in v):
                raise ValidationError(name, f"expected a frozenset of sequence numbers, got {v!r}")

    def decide(self, seq: int) -> str:
        """The action (one of :data:`ACTIONS`) for the ``MEAS`` packet with sequence number ``seq``."""
        if seq in self.nan_seqs:
            return "nan"
        if seq in self.drop_seqs:
            return "drop"
        if seq in self.delay_seqs:
            return "delay"
        if self.drop_fraction == 0.0 and self.delay_fraction == 0.0:
            return "pass"
        r = float(np.random.default_rng([self.seed, seq]).random())
        if r < self.drop_fraction:
            return "drop"
        if r < self.drop_fraction + self.delay_fraction:
            return "delay"
        return "pass"


class UDPFaultProxy:
    """A loopback UDP proxy applying a :class:`FaultPlan` to the rig server's measurements.

    Parameters
    ----------
    upstream_port : int
        The rig server's port on ``127.0.0.1``.
    plan : FaultPlan
    max_duration : float
        The proxy stops by itself after this many seconds [s].
    upstream_host : str
        ``"127.0.0.1"`` or ``"localhost"`` (nothing else is accepted).
    key_file : str, optional
        The link's shared key (:func:`rt.protocol.load_key`), to read and re-tag measurements.
    capture : int
        Keep the first ``capture`` client packets (bytes, in :attr:`captured`): what an eavesdropper on the
        link would record (tests replay them).

    Attributes
    ----------
    port : int
        Where the client (:class:`rt.rig.UDPRig`) connects (after :meth:`start`).
    actions : dict[int, str]
        The action taken per ``MEAS`` sequence number.
    counts : dict[str, int]
        ``pass``, ``drop``, ``delay``, ``nan`` (MEAS packets) and ``to_server`` (client packets).
    captured : list of bytes
        The first ``capture`` client packets, as sent.
    """

    def __init__(self, upstream_port: int, plan: FaultPlan, *, max_duration: float = 60.0,
                 upstream_host: str = "127.0.0.1", key_file: str | None = None, capture: int = 0) -> None:
        if isinstance(upstream_port, bool) or not isinstance(upstream_port, int) or not 0 < upstream_port < 65536:
            raise ValidationError("upstream_port", f"expected 1..65535, got {upstream_port!r}")
        if upstream_host not in _LOOPBACK:
            raise ValidationError("upstream_host", f"the fault proxy is loopback only, got {upstream_host!r}")
        if not isinstance(plan, FaultPlan):
            raise ValidationError("plan", f"expected a FaultPlan, got {type(plan).__name__}")
        if isinstance(max_duration, bool) or not isinstance(max_duration, (int, float)) or not (
                math.isfinite(max_duration) and 0 < max_duration <= 600):
            raise ValidationError("max_duration", f"expected (0, 600] s, got {max_duration!r}")
        if isinstance(capture, bool) or not isinstance(capture, int) or not 0 <= capture <= 100_000:
            raise ValidationError("capture", f"expected 0..100000 packets, got {capture!r}")
        self.plan = plan
        self.capture = capture
        self.captured: list[bytes] = []
        self._key = pr.load_key(key_file) if key_file is not None else None
        self.max_duration = float(max_duration)
        self._upstream = ("127.0.0.1", upstream_port)
        self.port = 0
        self.actions: dict[int, str] = {}
        self.counts = {a: 0 for a in ACTIONS} | {"to_server": 0}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._client_sock: socket.socket | None = None
        self._server_sock: socket.socket | None = None

    def start(self) -> int:
        """Bind, start the forwarding thread and return the client-facing port."""
        cs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cs.bind(("127.0.0.1", 0))
        ss = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ss.connect(self._upstream)
        cs.setblocking(False)
        ss.setblocking(False)
        self._client_sock, self._server_sock = cs, ss
        self.port = cs.getsockname()[1]
        self._thread = threading.Thread(target=self._serve, name="udp-fault-proxy", daemon=True)
        self._thread.start()
        return self.port

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and close the sockets (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> "UDPFaultProxy":
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    def _to_client(self, data: bytes, client: Any) -> None:
        assert self._client_sock is not None
        try:
            self._client_sock.sendto(data, client)
        except OSError:
            pass  # the client is gone: it notices through missing measurements

    def _meas(self, data: bytes, client: Any, delayed: list[tuple[float, int, bytes]]) -> None:
        p = pr.decode(data, self._key)
        if not isinstance(p, pr.Meas):
            self._to_client(data, client)
            return
        act = self.plan.decide(int(p.seq))
        self.actions[int(p.seq)] = act
        self.counts[act] += 1
        if act == "drop":
            return
        if act == "nan":
            data = pr.encode(dataclasses.replace(p, theta=math.nan), self._key)
        if act == "delay":
            heapq.heappush(delayed, (time.monotonic() + self.plan.delay_s, int(p.seq), data))
            return
        self._to_client(data, client)

    def _serve(self) -> None:
        cs, ss = self._client_sock, self._server_sock
        assert cs is not None and ss is not None
        client: Any = None
        delayed: list[tuple[float, int, bytes]] = []
        t_end = time.monotonic() + self.max_duration
        try:
            while not self._stop.is_set() and time.monotonic() < t_end:
                now = time.monotonic()
                while delayed and delayed[0][0] <= now:
                    _, _, data = heapq.heappop(delayed)
                    if client is not None:
                        self._to_client(data, client)
                wait = 0.05 if not delayed else max(0.0, min(0.05, delayed[0][0] - now))
                ready, _, _ = select.select([cs, ss], [], [], wait)
                if cs in ready:
                    for _ in range(64):  # bounded drain
                        try:
                            data, addr = cs.recvfrom(256)
                        except (BlockingIOError, InterruptedError):
                            break
                        client = addr
                        self.counts["to_server"] += 1
                        if len(self.captured) < self.capture:
                            self.captured.append(data)
                        try:
                            ss.send(data)
                        except OSError:
                            pass  # the server is gone
                if ss in ready:
                    for _ in range(64):
                        try:
                            data = ss.recv(256)
                        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                            break
                        if client is not None:
                            self._meas(data, client, delayed)
        finally:
            cs.close()
            ss.close()
