"""A hand-played rig server for the clients' tests: answers HELLO with WELCOME, then sends made-up measurements."""

from __future__ import annotations

import socket
from typing import Any

from rt import protocol as pr


class FakeServer:
    """One UDP socket on 127.0.0.1 that plays the server's side of :mod:`rt.protocol` by hand.

    Parameters
    ----------
    key : bytes, optional
        The key its packets are tagged with (and HELLOs parsed with).
    Ts, u_max : float
        What its ``WELCOME`` announces [s], [N m].
    """

    def __init__(self, key: bytes | None, Ts: float = 0.02, u_max: float = 0.2) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.key, self.Ts, self.u_max = key, Ts, u_max
        self.addr: Any = None

    def welcome(self, sid: int, timeout: float = 2.0, quiet: float = 0.0) -> None:
        """Answer the first HELLO with WELCOME (session ``sid``) and measurement 1 (theta 0.5); with ``quiet`` > 0,
        answer every further HELLO the same way until none came for ``quiet`` seconds (a client resending)."""
        self.sock.settimeout(timeout)
        while True:
            try:
                data, addr = self.sock.recvfrom(512)
            except TimeoutError:
                if self.addr is None:
                    raise
                return
            h = pr.parse(data, self.key).packet
            if not isinstance(h, pr.Hello):
                continue
            self.addr = addr
            self.sock.sendto(pr.encode(pr.Welcome(0, -1, sid, h.nonce, self.Ts, self.u_max), self.key), addr)
            self.meas(1, sid, 0.5)
            if quiet <= 0:
                return
            self.sock.settimeout(quiet)

    def meas(self, seq: int, sid: int, theta: float, key: bytes | None = None) -> None:
        """Send measurement ``seq`` of session ``sid`` (tagged with ``key`` instead of the server's if given)."""
        p = pr.Meas(seq, -1, sid, 0, seq * self.Ts, theta, 0.0, 0)
        self.sock.sendto(pr.encode(p, key or self.key), self.addr)

    def close(self) -> None:
        self.sock.close()
