"""``smpc rt rig-server``: the virtual rig (:class:`plants.flexible_arm.rig.VirtualRig`) served over UDP in real time.

One client session at a time (protocol in :mod:`rt.protocol`):

1. a ``HELLO`` resets the rig to rest at ``theta0`` and records the client's address;
2. every period ``Ts`` (absolute deadlines ``t_k = t_0 + k Ts`` on ``time.monotonic``) the server
   sends ``MEAS`` (seq ``k + 1``) with the measured ``theta``, ``w_tip``, then integrates the
   interval ``[t_k, t_k + Ts]``: the previous command until the new one arrives, the new one
   after it (the computation and network delay act on the plant as they would on the rig);
   the disturbance torque ``w ~ N(0, W)`` is held over the period (seeded);
3. a command watchdog: when no command arrived for ``watchdog`` periods the rig applies zero
   torque (the drive's enable would drop) and sets bit 0 of ``MEAS.flags``;
4. ``BYE``, the session's ``duration``, the server's ``duration`` or the stop event ends it.

Only loopback or a lab network: there is no authentication.
"""

from __future__ import annotations

import contextlib

import math
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from rt import protocol as pr
from rt.threads import single_blas_thread
from smpc.errors import ValidationError

__all__ = ["serve_in_thread", "RigServerConfig", "serve"]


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
        Periods without a command before zero torque.
    max_sessions : int
        Stop serving after this many sessions (0: forever).
    single_blas : bool
        One BLAS/OpenMP thread while serving (:mod:`rt.threads`; OpenBLAS's spinning workers took 98 % of a
        core otherwise).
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

    def __post_init__(self) -> None:
        if not isinstance(self.port, int) or not 0 <= self.port < 65536:
            raise ValidationError("port", f"expected 0..65535, got {self.port!r}")
        for name in ("Ts",):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(name, f"expected a positive period [s], got {v!r}")
        if not (isinstance(self.W, (int, float)) and math.isfinite(self.W) and self.W >= 0):
            raise ValidationError("W", f"expected a variance >= 0, got {self.W!r}")
        if not (isinstance(self.duration, (int, float)) and self.duration >= 0):
            raise ValidationError("duration", f"expected >= 0 s, got {self.duration!r}")
        if not isinstance(self.watchdog, int) or self.watchdog < 1:
            raise ValidationError("watchdog", f"expected a positive number of periods, got {self.watchdog!r}")


def _make_rig(cfg: RigServerConfig) -> Any:
    from plants.flexible_arm.effects import make_effect
    from plants.flexible_arm.rig import VirtualRig

    try:
        effects = [make_effect(e) for e in cfg.effects]
    except ValidationError as exc:
        raise ValidationError("effects", str(exc)) from exc
    return VirtualRig(cfg.params, effects)


def serve(cfg: RigServerConfig, *, stop: threading.Event | None = None, on_ready: Callable[[int], None] | None = None,
          verbose: bool = False) -> dict[str, Any]:
    """Serve until ``stop`` is set, ``max_sessions`` sessions ended, or Ctrl-C.

    Returns
    -------
    dict
        ``sessions``, ``periods``, ``commands``, ``watchdog_periods``, ``late_commands`` (arrived after
        their period ended), ``port``.
    """
    rig = _make_rig(cfg)
    stop = stop or threading.Event()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((cfg.host, cfg.port))
    port = sock.getsockname()[1]
    if on_ready:
        on_ready(port)
    if verbose:
        print(f"rig server on {cfg.host}:{port}, Ts = {cfg.Ts} s", flush=True)
    stats = {"sessions": 0, "periods": 0, "commands": 0, "watchdog_periods": 0, "late_commands": 0, "port": port}
    try:
        with single_blas_thread(cfg.single_blas):
            _serve_sessions(cfg, rig, sock, stop, stats)
    finally:
        sock.close()
    return stats


def _serve_sessions(cfg: RigServerConfig, rig: Any, sock: socket.socket, stop: threading.Event,
                    stats: dict[str, Any]) -> None:
    """Wait for a HELLO and run its session, until ``stop`` or ``max_sessions``."""
    pending: pr.Hello | None = None
    client: Any = None
    while not stop.is_set():
        if cfg.max_sessions and stats["sessions"] >= cfg.max_sessions:
            break
        if pending is None:
            sock.settimeout(0.1)
            try:
                data, addr = sock.recvfrom(256)
            except socket.timeout:
                continue
            p = pr.decode(data)
            if not isinstance(p, pr.Hello):
                continue
            pending, client = p, addr
        hello, pending = pending, None
        stats["sessions"] += 1
        pending, client = _session(cfg, rig, sock, client, hello, stop, stats)


def _session(cfg: RigServerConfig, rig: Any, sock: socket.socket, client: Any, hello: pr.Hello,
             stop: threading.Event, stats: dict[str, Any]) -> tuple[pr.Hello | None, Any]:
    """One session; returns a new HELLO (restart) if one arrived, else None."""
    rng = np.random.default_rng(cfg.seed)
    rig.reset(np.array([hello.theta0, 0.0, 0.0, 0.0]), rng)
    Ts, sw = float(cfg.Ts), math.sqrt(cfg.W)
    limits = [d for d in (hello.duration, cfg.duration) if d > 0]
    periods = int(round(min(limits) / Ts)) + 1 if limits else None
    u, last_cmd, last_cmd_k = 0.0, 0, 0
    t0 = time.monotonic()
    k = 0
    while not stop.is_set() and (periods is None or k < periods):
        tk = t0 + k * Ts
        now = time.monotonic()
        if tk > now:
            time.sleep(tk - now)
        watchdog = k - last_cmd_k >= cfg.watchdog
        if watchdog:
            u = 0.0
            stats["watchdog_periods"] += 1
        y = rig.measure()
        meas_seq = k + 1
        sock.sendto(pr.encode(pr.Meas(meas_seq, -1, last_cmd, k * Ts, float(y[0]), float(y[1]),
                                      pr.FLAG_WATCHDOG if watchdog else 0)), client)
        w = float(rng.normal(0.0, sw)) if sw > 0 else 0.0
        done = 0.0  # seconds of this period integrated
        end = tk + Ts
        answered = False
        while True:
            remaining = end - time.monotonic() - 2e-4
            if remaining <= 0 or answered:
                break
            sock.settimeout(remaining)
            try:
                data, addr = sock.recvfrom(256)
            except socket.timeout:
                break
            p = pr.decode(data)
            if isinstance(p, pr.Hello):
                return p, addr
            if isinstance(p, pr.Bye):
                return None, client
            if isinstance(p, pr.Cmd) and p.seq > last_cmd and math.isfinite(p.u):
                at = min(max(time.monotonic() - tk, done), Ts)
                rig.advance(np.array([u]), np.array([w]), at - done)
                done = at
                u, last_cmd, last_cmd_k = float(p.u), p.seq, k
                stats["commands"] += 1
                answered = p.meas_seq == meas_seq
                if p.meas_seq < meas_seq:
                    stats["late_commands"] += 1
        rig.advance(np.array([u]), np.array([w]), Ts - done)
        stats["periods"] += 1
        k += 1
    return None, client


@contextlib.contextmanager
def serve_in_thread(cfg: RigServerConfig | None = None, *, timeout: float = 10.0) -> Iterator[tuple[int, threading.Event]]:
    """Run :func:`serve` in a daemon thread for the block (tests, hardware-in-the-loop scripts).

    Yields ``(port, stop)``: the bound UDP port (``cfg.port = 0`` picks a free one) and the event that
    stops the server; on exit the server is stopped and joined.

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

    th = threading.Thread(target=serve, args=(cfg,), kwargs={"stop": stop, "on_ready": on_ready}, daemon=True)
    th.start()
    try:
        if not ready.wait(timeout):
            raise RuntimeError(f"the rig server did not start within {timeout} s")
        yield port[0], stop
    finally:
        stop.set()
        th.join(5)
