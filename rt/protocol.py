"""The rig UDP protocol: fixed little-endian binary packets with sequence numbers and timestamps.

Every packet starts with the header (20 bytes), struct format ``"<4sHHIq"``:

=========  ======  =========================================================
field      type    meaning
=========  ======  =========================================================
magic      4s      ``b"SMPC"``
version    H       :data:`VERSION` (1)
type       H       :data:`HELLO`, :data:`MEAS`, :data:`CMD` or :data:`BYE`
seq        I       sender's sequence number (increasing per sender)
t_send_ns  q       sender's ``CLOCK_MONOTONIC`` time [ns] (``time.monotonic_ns()``)
=========  ======  =========================================================

Payloads (struct formats after the header; total sizes in brackets):

- ``HELLO`` (client -> server) ``"<dd"``: ``theta0`` [rad] initial hub angle (at rest),
  ``duration`` [s] (0: until ``BYE``) [36 bytes]. Starts (or restarts) a session.
- ``MEAS`` (server -> client, once per rig period) ``"<IdddI"``: ``ack`` (seq of the last
  command applied), ``t_rig`` [s] rig time of the sample, ``theta`` [rad], ``w_tip`` [m],
  ``flags`` (bit 0: the rig's command watchdog fired and it applies zero torque) [52 bytes].
- ``CMD`` (client -> server) ``"<dII"``: ``u`` [N m] commanded torque (before the drive's
  saturation), ``meas_seq`` (seq of the measurement it answers), ``flags`` (the controller's
  safety flags, :mod:`rt.safety`) [36 bytes].
- ``BYE`` (either way): no payload [20 bytes]; ends the session.

The same layout is implemented in C by the bundle's ``rig_udp.c``.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass

from smpc.errors import ValidationError

__all__ = ["MAGIC", "VERSION", "HELLO", "MEAS", "CMD", "BYE", "HEADER", "SIZES", "Packet", "Hello", "Meas", "Cmd",
           "Bye", "encode", "decode", "FLAG_WATCHDOG"]

MAGIC = b"SMPC"
VERSION = 1
HELLO, MEAS, CMD, BYE = 1, 2, 3, 4
FLAG_WATCHDOG = 1
HEADER = struct.Struct("<4sHHIq")
_PAYLOAD = {HELLO: struct.Struct("<dd"), MEAS: struct.Struct("<IdddI"), CMD: struct.Struct("<dII"), BYE: struct.Struct("<")}
SIZES = {k: HEADER.size + v.size for k, v in _PAYLOAD.items()}
assert SIZES == {HELLO: 36, MEAS: 52, CMD: 36, BYE: 20}


@dataclass(frozen=True)
class Packet:
    """Common header fields."""

    seq: int
    t_send_ns: int


@dataclass(frozen=True)
class Hello(Packet):
    theta0: float = 0.0
    duration: float = 0.0


@dataclass(frozen=True)
class Meas(Packet):
    ack: int = 0
    t_rig: float = 0.0
    theta: float = 0.0
    w_tip: float = 0.0
    flags: int = 0


@dataclass(frozen=True)
class Cmd(Packet):
    u: float = 0.0
    meas_seq: int = 0
    flags: int = 0


@dataclass(frozen=True)
class Bye(Packet):
    pass


_TYPES = {Hello: HELLO, Meas: MEAS, Cmd: CMD, Bye: BYE}


def encode(p: Packet) -> bytes:
    """Bytes of a packet (``t_send_ns < 0`` is replaced by the current monotonic time)."""
    kind = _TYPES.get(type(p))
    if kind is None:
        raise ValidationError("packet", f"expected Hello, Meas, Cmd or Bye, got {type(p).__name__}")
    t = p.t_send_ns if p.t_send_ns >= 0 else time.monotonic_ns()
    head = HEADER.pack(MAGIC, VERSION, kind, p.seq & 0xFFFFFFFF, t)
    if isinstance(p, Hello):
        return head + _PAYLOAD[HELLO].pack(p.theta0, p.duration)
    if isinstance(p, Meas):
        return head + _PAYLOAD[MEAS].pack(p.ack & 0xFFFFFFFF, p.t_rig, p.theta, p.w_tip, p.flags & 0xFFFFFFFF)
    if isinstance(p, Cmd):
        return head + _PAYLOAD[CMD].pack(p.u, p.meas_seq & 0xFFFFFFFF, p.flags & 0xFFFFFFFF)
    return head


def decode(data: bytes) -> Packet | None:
    """The packet in ``data``, or ``None`` for anything malformed (wrong magic, version, type or size)."""
    if len(data) < HEADER.size:
        return None
    magic, ver, kind, seq, t = HEADER.unpack_from(data)
    if magic != MAGIC or ver != VERSION or kind not in _PAYLOAD or len(data) != SIZES[kind]:
        return None
    vals = _PAYLOAD[kind].unpack_from(data, HEADER.size)
    if kind == HELLO:
        return Hello(seq, t, *vals)
    if kind == MEAS:
        return Meas(seq, t, *vals)
    if kind == CMD:
        return Cmd(seq, t, *vals)
    return Bye(seq, t)
