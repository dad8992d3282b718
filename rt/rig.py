"""The rig seen by the real-time loop: read a timestamped, numbered measurement, write a torque, close.

Two implementations of :class:`Rig`:

- :class:`InProcessRig`: the :class:`plants.flexible_arm.rig.VirtualRig` paced by the wall clock.
  Every :meth:`~InProcessRig.read` and :meth:`~InProcessRig.write` first advances the simulation
  by the wall time elapsed since the previous call (``time.monotonic_ns``) under the command that
  was acting, so computation time acts on the plant as it would on the rig. The disturbance
  torque ``w ~ N(0, W)`` is held over each period ``Ts`` of rig time (seeded).
- :class:`UDPRig`: the client of ``smpc rt rig-server`` (:mod:`rt.rig_server`) with the packets and
  session rules of :mod:`rt.protocol` (version 2, optionally authenticated).

Times are ``time.monotonic_ns()`` [ns] throughout (the protocol's clock).
"""

from __future__ import annotations

import math
import select
import socket
import time
from dataclasses import dataclass
from typing import Any, Iterator, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from rt import protocol as pr
from smpc.errors import SMPCError, ValidationError

__all__ = ["Measurement", "Rig", "RigError", "InProcessRig", "UDPRig"]


class RigError(SMPCError):
    """The rig could not be started (no answer to ``HELLO``, or a ``REFUSE`` with its reason) or was used after
    :meth:`Rig.close`."""


@dataclass(frozen=True)
class Measurement:
    """One sample from the rig.

    Attributes
    ----------
    seq : int
        The rig's sequence number (increasing; the loop uses a sample only once).
    t_ns : int
        ``time.monotonic_ns()`` when the sample was taken (in-process) or received (UDP).
    t_rig : float
        The rig's own time of the sample [s].
    y : (2,) array
        ``[theta (rad), w_tip (m)]`` as measured (may be non-finite: the supervisor checks).
    flags : int
        Rig flags (:data:`rt.protocol.FLAG_WATCHDOG`: the rig's command watchdog fired).
    """

    seq: int
    t_ns: int
    t_rig: float
    y: NDArray[np.float64]
    flags: int = 0


@runtime_checkable
class Rig(Protocol):
    """What the loop needs from a rig."""

    def start(self) -> None:
        """Begin a session (reset the arm to rest); blocks until the rig answers or raises :class:`RigError`."""
        ...

    def read(self, deadline_ns: int) -> Measurement | None:
        """The newest sample not returned before, waiting at most until ``deadline_ns``; ``None`` if none came."""
        ...

    def write(self, u: float, meas_seq: int = 0, flags: int = 0) -> None:
        """Command the torque ``u`` [N m], answering sample ``meas_seq``, with the loop's safety ``flags``."""
        ...

    def close(self) -> None:
        """End the session (idempotent)."""
        ...


class InProcessRig:
    """The virtual rig in this process, paced by the wall clock.

    Parameters
    ----------
    params : str
        Arm parameter set of the true plant.
    effects : tuple of str
        Effect ids (:func:`plants.flexible_arm.effects.make_effect` defaults).
    Ts : float
        Period over which the disturbance torque is held [s].
    W : float
        Disturbance torque variance [(N m)^2].
    seed : int
        Noise seed (restarted by :meth:`start`).
    theta0 : float
        Initial hub angle at rest [rad].
    rig : VirtualRig, optional
        A ready plant instead of ``params`` / ``effects``.
    ticks : int
        Simulation grid: ``Ts / ticks`` [s] (the plant lags the wall clock by less than one tick).
    """

    def __init__(self, params: str = "default", effects: tuple[str, ...] = (), *, Ts: float = 0.02, W: float = 4e-4,
                 seed: int = 0, theta0: float = 0.0, rig: Any = None, ticks: int = 200) -> None:
        if not (isinstance(Ts, (int, float)) and math.isfinite(Ts) and Ts > 0):
            raise ValidationError("Ts", f"expected a positive period [s], got {Ts!r}")
        if not (isinstance(W, (int, float)) and math.isfinite(W) and W >= 0):
            raise ValidationError("W", f"expected a variance >= 0, got {W!r}")
        if not (isinstance(theta0, (int, float)) and math.isfinite(theta0)):
            raise ValidationError("theta0", f"expected a finite angle [rad], got {theta0!r}")
        if isinstance(ticks, bool) or not isinstance(ticks, int) or ticks < 1:
            raise ValidationError("ticks", f"expected a positive integer, got {ticks!r}")
        self.ticks = ticks
        self._tick_s = float(Ts) / ticks
        self._tick_ns = max(1, int(round(self._tick_s * 1e9)))
        if rig is None:
            from plants.flexible_arm.effects import make_effect
            from plants.flexible_arm.rig import VirtualRig

            rig = VirtualRig(params, [make_effect(e) for e in effects])
        self.plant = rig
        self.Ts, self.W, self.seed, self.theta0 = float(Ts), float(W), int(seed), float(theta0)
        self._started = False
        self._closed = False
        self.commands = 0

    def start(self) -> None:
        # warm the plant's discretisation cache for the power-of-two step sizes (start is not timed)
        for j in range(max(1, self.ticks.bit_length())):
            self.plant.advance(np.zeros(1), np.zeros(1), (1 << j) * self._tick_s)
        self._rng = np.random.default_rng(self.seed)
        self.plant.reset(np.array([self.theta0, 0.0, 0.0, 0.0]), self._rng)
        self._t0 = time.monotonic_ns()
        self._t_sim_ns = self._t0  # wall time of the last catch-up
        self._ticks = 0  # simulated time in ticks
        self._u = 0.0
        self._period = -1
        self._w = 0.0
        self._seq = 0
        self._started, self._closed = True, False

    def _check(self) -> None:
        if not self._started or self._closed:
            raise RigError("the rig is not started (call start()) or already closed")

    def _catch_up(self) -> None:
        """Advance the plant to the current wall time, on a grid of ``Ts / ticks`` (the disturbance
        changes every ``Ts`` of rig time). Each advance is split into power-of-two numbers of ticks so
        the plant's exact-discretisation cache holds a handful of step sizes."""
        now = time.monotonic_ns()
        target = (now - self._t0) // self._tick_ns
        sw = math.sqrt(self.W)
        while self._ticks < target:
            k = self._ticks // self.ticks
            if k != self._period:
                self._period = k
                self._w = float(self._rng.normal(0.0, sw)) if sw > 0 else 0.0
            seg = min(target, (k + 1) * self.ticks) - self._ticks
            while seg > 0:
                p = 1 << (seg.bit_length() - 1)
                self.plant.advance(np.array([self._u]), np.array([self._w]), p * self._tick_s)
                self._ticks += p
                seg -= p
        self._t_sim_ns = now

    def read(self, deadline_ns: int) -> Measurement | None:
        self._check()
        self._catch_up()
        self._seq += 1
        return Measurement(self._seq, self._t_sim_ns, self.plant.time, np.array(self.plant.measure()), 0)

    def write(self, u: float, meas_seq: int = 0, flags: int = 0) -> None:
        self._check()
        self._catch_up()
        if math.isfinite(u):  # the rig server ignores non-finite commands too
            self._u = float(u)
        self.commands += 1

    def close(self) -> None:
        self._closed = True


class UDPRig:
    """Client of ``smpc rt rig-server`` over UDP (:mod:`rt.protocol`, version 2).

    :meth:`start` sends ``HELLO`` (a fresh random nonce each try, every 100 ms) until the server answers
    ``WELCOME`` with that nonce (the session id is then checked on every measurement) or ``REFUSE`` (raised
    at once as :class:`RigError` with the server's reason: no retry hides a refusal). Every received
    packet is checked (version, tag where a key is set, session id, sequence above the last one); the
    rest is dropped and counted in :attr:`dropped` by reason.

    Parameters
    ----------
    host, port : str, int
        The server's address.
    theta0 : float
        Initial hub angle sent in ``HELLO`` [rad].
    duration : float
        Session length sent in ``HELLO`` [s] (0: until ``BYE``).
    connect_timeout : float
        How long :meth:`start` waits for ``WELCOME`` and the first ``MEAS`` [s].
    key_file : str, optional
        The shared key's file (:func:`rt.protocol.load_key`): every packet is then tagged and verified.

    Attributes
    ----------
    session_id : int
        The server's id of the session (0 before :meth:`start`).
    u_max : float
        The drive's limit the server clamps commands to [N m] (from ``WELCOME``).
    dropped : dict[str, int]
        Packets ignored by reason: ``malformed``, ``version``, ``untagged``, ``unexpected_tag``, ``tag``,
        ``session`` (another session's id), ``replayed`` (sequence not above the last one), ``type``.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 5600, *, theta0: float = 0.0, duration: float = 0.0,
                 connect_timeout: float = 2.0, key_file: str | None = None) -> None:
        if not isinstance(port, int) or not 0 < port < 65536:
            raise ValidationError("port", f"expected 1..65535, got {port!r}")
        if not (isinstance(theta0, (int, float)) and math.isfinite(theta0)):
            raise ValidationError("theta0", f"expected a finite angle [rad], got {theta0!r}")
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration >= 0):
            raise ValidationError("duration", f"expected a finite duration >= 0 s, got {duration!r}")
        if not (isinstance(connect_timeout, (int, float)) and connect_timeout > 0):
            raise ValidationError("connect_timeout", f"expected > 0 s, got {connect_timeout!r}")
        self.host, self.port = host, port
        self.theta0, self.duration, self.connect_timeout = float(theta0), float(duration), float(connect_timeout)
        self._key = pr.load_key(key_file) if key_file is not None else None
        self.authenticated = self._key is not None
        self._sock: socket.socket | None = None
        self._seq = 0
        self._last = 0
        self._pending: Measurement | None = None
        self.session_id = 0
        self.u_max = math.nan
        self.received = 0
        self.dropped = dict.fromkeys(("malformed", "version", "untagged", "unexpected_tag", "tag", "session",
                                      "replayed", "type"), 0)

    @property
    def malformed(self) -> int:
        """Packets that were not valid measurements of this session (the sum of :attr:`dropped`)."""
        return sum(self.dropped.values())

    def _send(self, p: pr.Packet) -> None:
        assert self._sock is not None
        try:
            self._sock.send(pr.encode(p, self._key))
        except (ConnectionRefusedError, OSError):
            pass  # the server is gone: the loop notices through missing measurements

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def start(self) -> None:
        self.close()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.connect((self.host, self.port))
        sock.setblocking(False)
        self._sock = sock
        self._last = 0
        self._pending = None
        self.session_id = 0
        nonces: set[int] = set()
        t_end = time.monotonic_ns() + int(self.connect_timeout * 1e9)
        while time.monotonic_ns() < t_end:
            if self.session_id == 0:
                nonce = pr.new_id()
                nonces.add(nonce)
                self._send(pr.Hello(self._next_seq(), -1, 0, self.theta0, self.duration, nonce))
            t_try = min(t_end, time.monotonic_ns() + 100_000_000)
            if self.session_id == 0:
                self._handshake(nonces, t_try, nonce)
            if self.session_id != 0:
                m = self._receive(t_try)
                if m is not None:
                    self._pending = m
                    return
        self._sock.close()
        self._sock = None
        what = "no measurement after WELCOME" if self.session_id else "no WELCOME"
        if self._key is not None and not self.session_id:
            what += "; a server with another key stays silent: its check drops our packets as forged"
        raise RigError(f"the rig server at {self.host}:{self.port} did not answer within {self.connect_timeout} s "
                       f"({what}; dropped packets {self._dropped_text()})")

    def _dropped_text(self) -> str:
        return ", ".join(f"{k} {v}" for k, v in self.dropped.items() if v) or "none"

    def _handshake(self, nonces: set[int], deadline_ns: int, latest: int) -> None:
        """Wait for the WELCOME answering the ``latest`` HELLO (the server restarts the session on each newer one)
        or a REFUSE answering any of ``nonces`` (raised as :class:`RigError`)."""
        assert self._sock is not None
        while time.monotonic_ns() < deadline_ns and self.session_id == 0:
            select.select([self._sock], [], [], max(0.0, (deadline_ns - time.monotonic_ns()) / 1e9))
            for r in self._datagrams():
                p = r.packet
                if isinstance(p, pr.Refuse) and p.nonce in nonces and (r.ok or p.reason == pr.REFUSE_AUTH):
                    # an auth refusal cannot be authenticated by the side without the key
                    self._sock.close()
                    self._sock = None
                    raise RigError(f"the rig server at {self.host}:{self.port} refused the session: {p.describe()}")
                if r.ok and isinstance(p, pr.Welcome) and p.nonce == latest:
                    self.session_id, self.u_max = p.session, p.u_max
                    return
                self._drop(r)

    def _datagrams(self) -> Iterator[pr.Parsed]:
        """Every queued datagram, parsed (no wait)."""
        assert self._sock is not None
        while True:
            try:
                data = self._sock.recv(512)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP port unreachable: the server is not there
                return
            yield pr.parse(data, self._key)

    def _drop(self, r: pr.Parsed) -> None:
        if r.packet is None or not r.ok:
            self.dropped["malformed" if r.packet is None else r.reason] += 1
        elif isinstance(r.packet, pr.Meas) and r.packet.session != self.session_id:
            self.dropped["session"] += 1
        elif isinstance(r.packet, pr.Meas):
            self.dropped["replayed"] += 1
        else:
            self.dropped["type"] += 1

    def _drain(self) -> Measurement | None:
        """Newest queued MEAS of this session with a sequence number above the last one returned."""
        best: Measurement | None = None
        for r in self._datagrams():
            t = time.monotonic_ns()
            p = r.packet
            if not (r.ok and isinstance(p, pr.Meas) and p.session == self.session_id and p.seq > self._last):
                self._drop(r)
                continue
            self.received += 1
            if best is None or p.seq > best.seq:
                best = Measurement(p.seq, t, p.t_rig, np.array([p.theta, p.w_tip]), p.flags)
        return best

    def _receive(self, deadline_ns: int) -> Measurement | None:
        assert self._sock is not None
        while True:
            m = self._drain()
            if m is not None:
                self._last = m.seq
                return m
            wait = (deadline_ns - time.monotonic_ns()) / 1e9
            if wait <= 0:
                return None
            select.select([self._sock], [], [], wait)

    def read(self, deadline_ns: int) -> Measurement | None:
        if self._sock is None:
            raise RigError("the rig is not started (call start()) or already closed")
        if self._pending is not None:
            m, self._pending = self._pending, None
            newer = self._drain()
            if newer is not None:
                self._last = newer.seq
                return newer
            return m
        return self._receive(deadline_ns)

    def write(self, u: float, meas_seq: int = 0, flags: int = 0) -> None:
        if self._sock is None:
            raise RigError("the rig is not started (call start()) or already closed")
        self._send(pr.Cmd(self._next_seq(), -1, self.session_id, float(u), int(meas_seq), int(flags)))

    def close(self) -> None:
        if self._sock is not None:
            if self.session_id:
                self._send(pr.Bye(self._next_seq(), -1, self.session_id))
            self._sock.close()
            self._sock = None
