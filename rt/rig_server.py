"""``smpc rt rig-server``: the virtual rig (:class:`plants.flexible_arm.rig.VirtualRig`) served over UDP in real time.

One client session at a time (protocol version 2, :mod:`rt.protocol`):

1. a valid ``HELLO`` (``theta0`` finite and within the rig's travel, ``duration`` finite and >= 0,
   authentic where the server has a key) starts a session: the server draws a random 64-bit session
   id, answers ``WELCOME`` and resets the rig to rest at ``theta0``; a refused ``HELLO`` is answered
   ``REFUSE`` with its reason;
2. every period ``Ts`` (absolute deadlines ``t_k = t_0 + k Ts`` on ``time.monotonic``) the server
   sends ``MEAS`` (seq ``k + 1``) with the measured ``theta``, ``w_tip``, then integrates the
   interval ``[t_k, t_k + Ts]``: the previous command until the new one takes effect (when it
   arrives, or exactly ``command_delay`` after the sample where that is set), the new one after it; the
   disturbance torque ``w ~ N(0, W)`` is held over the period (seeded);
3. ``CMD`` and ``BYE`` count only from the session's address with its id (and a valid tag), with a
   sequence number above every one the client used in the session; a command's ``u`` must be finite
   and is clamped to the drive's limit ``tau_max``; everything else is ignored and counted by reason;
4. a command watchdog: when no command arrived for ``watchdog`` periods the rig applies zero
   torque (the drive's enable would drop) and sets bit 0 of ``MEAS.flags``;
5. a ``HELLO`` from the session's own address restarts the session; from another address it is
   refused (``busy``) unless the session's client has been silent for ``watchdog`` periods;
6. ``BYE``, the session's ``duration``, the server's ``duration`` or the stop event ends it.

The counters (``refused_*``, ``dropped_*``, ``replayed_*``, ``clamped_*``: :data:`COUNTERS`), per session,
between sessions and in total, are in the report :func:`serve` returns and writes to ``report_path``
when it stops.
"""

from __future__ import annotations

import collections
import contextlib
import math
import socket
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from rt import protocol as pr
from rt.threads import single_blas_thread
from smpc.errors import ValidationError

__all__ = ["serve_in_thread", "RigServerConfig", "serve", "COUNTERS", "rig_travel"]

#: every counter of the report, by reason (module docstring)
COUNTERS = ("refused_busy", "refused_version", "refused_theta0", "refused_duration", "refused_auth",
            "dropped_malformed", "dropped_version", "dropped_untagged", "dropped_unexpected_tag", "dropped_tag",
            "dropped_no_session", "dropped_session", "dropped_address", "dropped_type", "dropped_nonfinite_u",
            "replayed_hello", "replayed_cmd", "replayed_bye", "clamped_u")
_REFUSAL = {"refused_busy": pr.REFUSE_BUSY, "refused_version": pr.REFUSE_VERSION, "refused_theta0": pr.REFUSE_THETA0,
            "refused_duration": pr.REFUSE_DURATION, "refused_auth": pr.REFUSE_AUTH}
_NONCES = 4096  # HELLO nonces remembered (a replayed HELLO is dropped)
_LOG_EACH = 5  # verbose: the first refusals of each reason are printed, the rest only counted


@dataclass(frozen=True)
class RigServerConfig:
    """Rig server settings.

    Parameters
    ----------
    host, port : str, int
        Bind address (``port = 0``: any free port, reported through ``on_ready``).
    params : str
        Arm parameter set of the true plant.
    effects : tuple of str
        Effect ids (:func:`plants.flexible_arm.effects.make_effect` defaults).
    Ts : float
        Rig period [s].
    W : float
        Disturbance torque variance [(N m)^2].
    seed : int
        Noise seed (each session restarts it).
    duration : float
        Stop a session after this many seconds (0: until ``BYE`` or the client's duration).
    watchdog : int
        Periods without a command before zero torque (and before another client may take over).
    max_sessions : int
        Stop serving after this many sessions (0: forever).
    single_blas : bool
        One BLAS/OpenMP thread while serving (:mod:`rt.threads`; OpenBLAS's spinning workers took 98 % of a
        core otherwise).
    key_file : str, optional
        File holding the shared key (:func:`rt.protocol.load_key`): every packet must then carry a valid tag.
    command_delay : float, optional
        A command answering the current sample takes effect this long after the sample [s], also when it
        arrived later within the period (the plant is integrated lazily; ``commands_after_delay`` counts them):
        a rig whose sessions are reproducible whatever the client's timing, for tests and replays (a command
        arriving after its period still acts when it arrives: ``late_commands``). ``None``: on arrival.
    travel : (float, float), optional
        Range of ``HELLO.theta0`` [rad] (default :func:`rig_travel`, what the hub potentiometer can read).
    """

    host: str = "127.0.0.1"
    port: int = 5600
    params: str = "default"
    effects: tuple[str, ...] = ()
    Ts: float = 0.02
    W: float = 4e-4
    seed: int = 0
    duration: float = 0.0
    watchdog: int = 5
    max_sessions: int = 0
    single_blas: bool = True
    key_file: str | None = None
    command_delay: float | None = None
    travel: tuple[float, float] | None = field(default=None)

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port < 65536:
            raise ValidationError("port", f"expected 0..65535, got {self.port!r}")
        if not (isinstance(self.Ts, (int, float)) and math.isfinite(self.Ts) and self.Ts > 0):
            raise ValidationError("Ts", f"expected a positive period [s], got {self.Ts!r}")
        if not (isinstance(self.W, (int, float)) and math.isfinite(self.W) and self.W >= 0):
            raise ValidationError("W", f"expected a variance >= 0, got {self.W!r}")
        if not (isinstance(self.duration, (int, float)) and self.duration >= 0):
            raise ValidationError("duration", f"expected >= 0 s, got {self.duration!r}")
        if not isinstance(self.watchdog, int) or self.watchdog < 1:
            raise ValidationError("watchdog", f"expected a positive number of periods, got {self.watchdog!r}")
        d = self.command_delay
        if d is not None and not (isinstance(d, (int, float)) and math.isfinite(d) and 0 <= d < self.Ts):
            raise ValidationError("command_delay", f"expected None or a delay in [0, Ts) s, got {d!r}")
        t = self.travel
        if t is not None and not (isinstance(t, (tuple, list)) and len(t) == 2 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in t)
                                  and t[0] < t[1]):
            raise ValidationError("travel", f"expected (low, high) finite angles [rad] with low < high, got {t!r}")


def _make_rig(cfg: RigServerConfig) -> Any:
    from plants.flexible_arm.effects import make_effect
    from plants.flexible_arm.rig import VirtualRig

    try:
        effects = [make_effect(e) for e in cfg.effects]
    except ValidationError as exc:
        raise ValidationError("effects", str(exc)) from exc
    return VirtualRig(cfg.params, effects)


def rig_travel() -> tuple[float, float]:
    """The hub angles [rad] the rig's potentiometer can read: its calibration at the ADC's ends (2.3.1)."""
    from plants.flexible_arm.sensors import potentiometer

    s = potentiometer()
    lo, hi = sorted(float(v) for v in s.calibration.volts_to_si(np.array([s.adc.v_min, s.adc.v_max])))
    return lo, hi


_STATS = ("periods", "commands", "late_commands", "watchdog_periods", "commands_after_delay")


def _counters() -> dict[str, int]:
    return {c: 0 for c in COUNTERS}


@dataclass
class _Session:
    """The live session's state (mutable: the server updates it every period)."""

    id: int
    client: Any
    hello: pr.Hello
    last_seq: int  # highest client sequence number used in the session
    counters: dict[str, int] = field(default_factory=_counters)
    k: int = 0
    heard_k: int = 0  # period of the client's last accepted packet
    u: float = 0.0  # the command acting [N m]
    last_cmd: int = 0  # seq of the last command applied
    last_cmd_k: int = 0  # period it arrived in
    stats: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_STATS, 0))
    ended: str = "stopped"

    def report(self) -> dict[str, Any]:
        return {"session_id": f"{self.id:#018x}", "client": f"{self.client[0]}:{self.client[1]}",
                "theta0": self.hello.theta0, "duration": self.hello.duration, "ended": self.ended,
                **self.stats, **self.counters}


class _Server:
    """The serving loop and its counters (one thread)."""

    def __init__(self, cfg: RigServerConfig, rig: Any, sock: socket.socket, key: bytes | None,
                 stop: threading.Event, verbose: bool) -> None:
        self.cfg, self.rig, self.sock, self.key, self.stop, self.verbose = cfg, rig, sock, key, stop, verbose
        self.travel = cfg.travel or rig_travel()
        self.u_max = float(rig.params.tau_max)
        self.total, self.outside = _counters(), _counters()
        self.sessions: list[_Session] = []
        self.session: _Session | None = None
        self.nonces: collections.deque[int] = collections.deque(maxlen=_NONCES)
        self.nonce_set: set[int] = set()

    # -- counting and replies ------------------------------------------------------------------
    def count(self, name: str, addr: Any = None) -> None:
        self.total[name] += 1
        (self.session.counters if self.session is not None else self.outside)[name] += 1
        if self.verbose and self.total[name] <= _LOG_EACH and addr is not None:
            more = " (further ones only counted)" if self.total[name] == _LOG_EACH else ""
            print(f"rig server: {name} from {addr[0]}:{addr[1]}{more}", flush=True)

    def send(self, p: pr.Packet, addr: Any, key: bytes | None) -> None:
        try:
            self.sock.sendto(pr.encode(p, key), addr)
        except OSError:
            pass  # the client is gone: a session notices through its missing commands

    def refuse(self, name: str, nonce: int, addr: Any, key: bytes | None) -> None:
        self.count(name, addr)
        self.send(pr.Refuse(0, -1, 0, nonce, _REFUSAL[name]), addr, key)

    # -- one datagram ----------------------------------------------------------------------------
    def handle(self, data: bytes, addr: Any) -> tuple[Any, ...] | None:
        """Check one datagram; returns ``("start", hello, addr)``, ``("cmd", cmd, u)``, ``("bye",)`` or None."""
        r = pr.parse(data, self.key)
        p = r.packet
        if p is None:
            self.count("dropped_malformed", addr)
            return None
        hello = isinstance(p, pr.Hello)
        if r.reason == "version":
            if hello:
                self.refuse("refused_version", 0, addr, self.key)
            else:
                self.count("dropped_version", addr)
            return None
        if r.reason in ("untagged", "unexpected_tag"):
            if hello:  # one side has a key, the other none: say so (untagged when we have no key)
                self.refuse("refused_auth", p.nonce, addr, self.key)  # type: ignore[attr-defined]
            else:
                self.count(f"dropped_{r.reason}", addr)
            return None
        if r.reason == "tag":
            self.count("dropped_tag", addr)
            return None
        if hello:
            return self.hello(p, addr)  # type: ignore[arg-type]
        if not isinstance(p, (pr.Cmd, pr.Bye)):
            self.count("dropped_type", addr)
            return None
        return self.client_packet(p, addr)

    def client_packet(self, p: pr.Cmd | pr.Bye, addr: Any) -> tuple[Any, ...] | None:
        s = self.session
        if s is None:
            self.count("dropped_no_session", addr)
            return None
        if p.session != s.id:
            self.count("dropped_session", addr)
            return None
        if addr != s.client:
            self.count("dropped_address", addr)
            return None
        if p.seq <= s.last_seq:
            self.count("replayed_bye" if isinstance(p, pr.Bye) else "replayed_cmd", addr)
            return None
        s.last_seq, s.heard_k = p.seq, s.k
        if isinstance(p, pr.Bye):
            return ("bye",)
        if not math.isfinite(p.u):
            self.count("dropped_nonfinite_u", addr)
            return None
        u = min(max(p.u, -self.u_max), self.u_max)
        if u != p.u:
            self.count("clamped_u", addr)
        return ("cmd", p, u)

    def hello(self, p: pr.Hello, addr: Any) -> tuple[Any, ...] | None:
        if p.nonce in self.nonce_set:
            self.count("replayed_hello", addr)
            return None
        if not (math.isfinite(p.theta0) and self.travel[0] <= p.theta0 <= self.travel[1]):
            self.refuse("refused_theta0", p.nonce, addr, self.key)
            return None
        if not (math.isfinite(p.duration) and p.duration >= 0):
            self.refuse("refused_duration", p.nonce, addr, self.key)
            return None
        s = self.session
        if s is not None:
            if addr == s.client and p.seq <= s.last_seq:
                self.count("replayed_hello", addr)
                return None
            if addr != s.client and s.k - s.heard_k < self.cfg.watchdog:
                self.refuse("refused_busy", p.nonce, addr, self.key)
                return None
            s.ended = "restarted" if addr == s.client else "taken_over"
        if len(self.nonces) == self.nonces.maxlen:
            self.nonce_set.discard(self.nonces[0])
        self.nonces.append(p.nonce)
        self.nonce_set.add(p.nonce)
        return ("start", p, addr)

    def recv(self, timeout: float) -> tuple[bytes, Any] | None:
        self.sock.settimeout(max(timeout, 1e-6))
        try:
            return self.sock.recvfrom(512)
        except socket.timeout:
            return None
        except ConnectionRefusedError:  # ICMP from a client that went away
            return None

    # -- the loops ----------------------------------------------------------------------------
    def serve(self) -> None:
        """Wait for a HELLO and run its session, until ``stop`` or ``max_sessions``."""
        pending: tuple[Any, ...] | None = None
        while not self.stop.is_set():
            if self.cfg.max_sessions and len(self.sessions) >= self.cfg.max_sessions:
                break
            if pending is None:
                got = self.recv(0.1)
                if got is not None:
                    act = self.handle(*got)
                    pending = act if act is not None and act[0] == "start" else None
                continue
            pending = self.run_session(pending[1], pending[2])

    def run_session(self, hello: pr.Hello, client: Any) -> tuple[Any, ...] | None:
        """One session; returns the ``("start", hello, addr)`` that ended it, if a HELLO did."""
        cfg, rig = self.cfg, self.rig
        s = _Session(pr.new_id(), client, hello, hello.seq)
        self.session = s
        self.sessions.append(s)
        rng = np.random.default_rng(cfg.seed)
        rig.reset(np.array([hello.theta0, 0.0, 0.0, 0.0]), rng)
        self.send(pr.Welcome(0, -1, s.id, hello.nonce, float(cfg.Ts), self.u_max), client, self.key)
        Ts, sw = float(cfg.Ts), math.sqrt(cfg.W)
        limits = [d for d in (hello.duration, cfg.duration) if d > 0]
        periods = int(round(min(limits) / Ts)) + 1 if limits else None
        t0 = time.monotonic()
        try:
            while not self.stop.is_set() and (periods is None or s.k < periods):
                w = float(rng.normal(0.0, sw)) if sw > 0 else 0.0
                act = self.period(s, t0 + s.k * Ts, w)
                if act is not None:
                    if act[0] == "bye":
                        s.ended = "bye"
                        return None
                    return act
                s.k += 1
            s.ended = "duration" if not self.stop.is_set() else "stopped"
            return None
        finally:
            self.session = None

    def period(self, s: _Session, tk: float, w: float) -> tuple[Any, ...] | None:
        """Period ``s.k``: wait for ``tk``, send the sample, integrate under the commands that arrive."""
        cfg, rig, Ts = self.cfg, self.rig, float(self.cfg.Ts)
        now = time.monotonic()
        if tk > now:
            time.sleep(tk - now)
        watchdog = s.k - s.last_cmd_k >= cfg.watchdog
        if watchdog:
            s.u = 0.0
            s.stats["watchdog_periods"] += 1
        y = rig.measure()
        meas_seq = s.k + 1
        self.send(pr.Meas(meas_seq, -1, s.id, s.last_cmd, s.k * Ts, float(y[0]), float(y[1]),
                          pr.FLAG_WATCHDOG if watchdog else 0), s.client, self.key)
        done, end = 0.0, tk + Ts
        while True:
            remaining = end - time.monotonic() - 2e-4
            if remaining <= 0:
                break
            got = self.recv(remaining)
            if got is None:
                continue
            act = self.handle(*got)
            if act is None:
                continue
            if act[0] != "cmd":
                rig.advance(np.array([s.u]), np.array([w]), max(0.0, min(time.monotonic() - tk, Ts) - done))
                return act
            cmd, u = act[1], act[2]
            at = min(max(time.monotonic() - tk, done), Ts)
            if cfg.command_delay is not None and cmd.meas_seq == meas_seq:
                # the plant is integrated lazily: nothing has read it past `done`, so the command can take
                # effect at the fixed instant even when it arrived after it (counted)
                s.stats["commands_after_delay"] += at > cfg.command_delay
                at = max(done, cfg.command_delay)
            rig.advance(np.array([s.u]), np.array([w]), at - done)
            done = at
            s.u, s.last_cmd, s.last_cmd_k = u, cmd.seq, s.k
            s.stats["commands"] += 1
            s.stats["late_commands"] += cmd.meas_seq < meas_seq
        rig.advance(np.array([s.u]), np.array([w]), Ts - done)
        s.stats["periods"] += 1
        return None

    def report(self, port: int) -> dict[str, Any]:
        sums = {k: sum(s.stats[k] for s in self.sessions) for k in _STATS}
        return {"protocol_version": pr.VERSION, "authenticated": self.key is not None, "port": port,
                "config": asdict(self.cfg), "travel": list(self.travel), "u_max": self.u_max,
                "total": {"sessions": len(self.sessions), **sums, **self.total},
                "outside_sessions": dict(self.outside), "sessions": [s.report() for s in self.sessions]}


def serve(cfg: RigServerConfig, *, stop: threading.Event | None = None, on_ready: Callable[[int], None] | None = None,
          verbose: bool = False, report_path: str | None = None,
          metadata: dict[str, Any] | None = None) -> dict[str, Any]:
    """Serve until ``stop`` is set, ``max_sessions`` sessions ended, or Ctrl-C.

    Parameters
    ----------
    report_path : str, optional
        Where the report is written (atomically) when the server stops, however it stops.
    metadata : dict, optional
        Recorded in the report (the CLI adds the command and the versions).

    Returns
    -------
    dict
        The report: ``total`` (``sessions``, ``periods``, ``commands``, ``watchdog_periods``, ``late_commands``
        (arrived after their period ended), ``commands_after_delay`` and every counter of :data:`COUNTERS`),
        ``sessions`` (the same per session, with its id, client and how it ended), ``outside_sessions``
        (the counters of packets that came between sessions), ``config``, ``port``, ``authenticated``.
    """
    key = pr.load_key(cfg.key_file) if cfg.key_file is not None else None
    rig = _make_rig(cfg)
    stop = stop or threading.Event()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with contextlib.suppress(OSError):  # room for a burst of foreign packets between two reads
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind((cfg.host, cfg.port))
    port = sock.getsockname()[1]
    server = _Server(cfg, rig, sock, key, stop, verbose)
    if on_ready:
        on_ready(port)
    if verbose:
        auth = "authenticated (HMAC-SHA256)" if key else "unauthenticated"
        print(f"rig server on {cfg.host}:{port}, Ts = {cfg.Ts} s, protocol {pr.VERSION}, {auth}", flush=True)
    try:
        with single_blas_thread(cfg.single_blas):
            server.serve()
    finally:
        sock.close()
        report = {**server.report(port), **({"metadata": metadata} if metadata else {})}
        if report_path is not None:
            from smpc.montecarlo.store import write_json

            write_json(report_path, report)
    return report


@contextlib.contextmanager
def serve_in_thread(cfg: RigServerConfig | None = None, *, timeout: float = 10.0,
                    report_path: str | None = None) -> Iterator[tuple[int, threading.Event]]:
    """Run :func:`serve` in a daemon thread for the block (tests, hardware-in-the-loop scripts).

    Yields ``(port, stop)``: the bound UDP port (``cfg.port = 0`` picks a free one) and the event that
    stops the server; on exit the server is stopped and joined (its report written to ``report_path``).

    Raises
    ------
    RuntimeError
        The server did not bind within ``timeout`` seconds.
    """
    cfg = cfg or RigServerConfig(port=0, max_sessions=1)
    ready, stop, port = threading.Event(), threading.Event(), [0]

    def on_ready(p: int) -> None:
        port[0] = p
        ready.set()

    th = threading.Thread(target=serve, args=(cfg,), kwargs={"stop": stop, "on_ready": on_ready,
                                                             "report_path": report_path}, daemon=True)
    th.start()
    try:
        if not ready.wait(timeout):
            raise RuntimeError(f"the rig server did not start within {timeout} s")
        yield port[0], stop
    finally:
        stop.set()
        th.join(5)
