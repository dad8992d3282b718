"""The rig UDP protocol, version 2: sessions with a server-chosen id, optional HMAC-SHA256 tags.

Fixed little-endian binary packets. Every version-2 packet starts with the header (28 bytes),
struct format ``"<4sHBBQIq"``:

=========  ======  =====================================================================
field      type    meaning
=========  ======  =====================================================================
magic      4s      ``b"SMPC"``
version    H       :data:`VERSION` (2)
type       B       :data:`HELLO`, :data:`MEAS`, :data:`CMD`, :data:`BYE`, :data:`WELCOME`, :data:`REFUSE`
flags      B       bit 0 (:data:`FLAG_TAGGED`): a 16-byte tag follows the payload
session    Q       the session id the server chose at ``HELLO`` (random, 64-bit; 0 in ``HELLO``
                   and ``REFUSE``)
seq        I       sender's sequence number (strictly increasing per direction and session)
t_send_ns  q       sender's ``CLOCK_MONOTONIC`` time [ns] (``time.monotonic_ns()``)
=========  ======  =====================================================================

Payloads (struct formats after the header; sizes without / with the tag):

- ``HELLO`` (client -> server) ``"<ddQ"``: ``theta0`` [rad] initial hub angle (at rest, finite, within
  the rig's travel), ``duration`` [s] (finite, >= 0; 0: until ``BYE``), ``nonce`` (the client's
  random 64-bit value, echoed by the answer) [52 / 68 bytes].
- ``WELCOME`` (server -> client) ``"<Qdd"``: ``nonce`` of the ``HELLO`` it accepts, ``Ts`` [s] the
  rig period, ``u_max`` [N m] the drive's limit commands are clamped to; the header carries the new
  session id [52 / 68 bytes].
- ``REFUSE`` (server -> client) ``"<QI"``: ``nonce`` of the refused ``HELLO``, ``reason``
  (:data:`REASONS`: busy, version, theta0, duration, auth) [40 / 56 bytes].
- ``MEAS`` (server -> client, once per rig period) ``"<IdddI"``: ``ack`` (seq of the last command
  applied), ``t_rig`` [s] rig time of the sample, ``theta`` [rad], ``w_tip`` [m], ``flags`` (bit 0:
  the rig's command watchdog fired and it applies zero torque) [60 / 76 bytes].
- ``CMD`` (client -> server) ``"<dII"``: ``u`` [N m] commanded torque (finite; clamped to
  ``u_max`` by the server), ``meas_seq`` (seq of the measurement it answers), ``flags`` (the
  controller's safety flags, :mod:`rt.safety`) [44 / 60 bytes].
- ``BYE`` (client -> server): no payload [28 / 44 bytes]; ends the session.

The tag is ``HMAC-SHA256(key, header + payload)`` truncated to its first 16 bytes, verified with
:func:`hmac.compare_digest`; the key is a shared secret read from a file (:func:`load_key`).

Version 1 (header ``"<4sHHIq"``, 20 bytes: magic, version 1, type, seq, t_send_ns; payloads
``HELLO "<dd"`` 36, ``MEAS "<IdddI"`` 52, ``CMD "<dII"`` 36, ``BYE`` 20 bytes, no session, no tag)
is still decoded (:func:`parse` reports ``version = 1``); a version-2 server refuses it with
reason ``version``. The bundle's ``rig_udp.c`` implements the same layout in C.
"""

from __future__ import annotations

import hmac
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from smpc.errors import ValidationError

__all__ = ["MAGIC", "VERSION", "HELLO", "MEAS", "CMD", "BYE", "WELCOME", "REFUSE", "HEADER", "HEADER_V1", "SIZES",
           "SIZES_V1", "TAG_SIZE", "FLAG_TAGGED", "FLAG_WATCHDOG", "REASONS", "REFUSE_BUSY", "REFUSE_VERSION",
           "REFUSE_THETA0", "REFUSE_DURATION", "REFUSE_AUTH", "Packet", "Hello", "Meas", "Cmd", "Bye", "Welcome",
           "Refuse", "Parsed", "encode", "encode_v1", "decode", "parse", "tag", "load_key", "new_id", "MIN_KEY"]

MAGIC = b"SMPC"
VERSION = 2
HELLO, MEAS, CMD, BYE, WELCOME, REFUSE = 1, 2, 3, 4, 5, 6
FLAG_WATCHDOG = 1
FLAG_TAGGED = 1
TAG_SIZE = 16
MIN_KEY = 16
MAX_KEY = 1024
REFUSE_BUSY, REFUSE_VERSION, REFUSE_THETA0, REFUSE_DURATION, REFUSE_AUTH = 1, 2, 3, 4, 5
#: reason code -> (name, meaning) of a ``REFUSE``
REASONS = {
    REFUSE_BUSY: ("busy", "another client's session is live"),
    REFUSE_VERSION: ("version", f"protocol version 1: this rig speaks version {VERSION}"),
    REFUSE_THETA0: ("theta0", "theta0 not finite or outside the rig's travel"),
    REFUSE_DURATION: ("duration", "duration not finite or negative"),
    REFUSE_AUTH: ("auth", "authentication mismatch: one side has a key (--key-file), the other none"),
}
HEADER = struct.Struct("<4sHBBQIq")
HEADER_V1 = struct.Struct("<4sHHIq")
_PAYLOAD = {HELLO: struct.Struct("<ddQ"), MEAS: struct.Struct("<IdddI"), CMD: struct.Struct("<dII"),
            BYE: struct.Struct("<"), WELCOME: struct.Struct("<Qdd"), REFUSE: struct.Struct("<QI")}
_PAYLOAD_V1 = {HELLO: struct.Struct("<dd"), MEAS: struct.Struct("<IdddI"), CMD: struct.Struct("<dII"),
               BYE: struct.Struct("<")}
SIZES = {k: HEADER.size + v.size for k, v in _PAYLOAD.items()}
SIZES_V1 = {k: HEADER_V1.size + v.size for k, v in _PAYLOAD_V1.items()}
assert SIZES == {HELLO: 52, MEAS: 60, CMD: 44, BYE: 28, WELCOME: 52, REFUSE: 40}
assert SIZES_V1 == {HELLO: 36, MEAS: 52, CMD: 36, BYE: 20}
_U32, _U64 = 0xFFFFFFFF, 0xFFFFFFFFFFFFFFFF


@dataclass(frozen=True)
class Packet:
    """Common header fields (``session`` 0 where the packet has none: ``HELLO``, ``REFUSE``, version 1)."""

    seq: int
    t_send_ns: int
    session: int = 0


@dataclass(frozen=True)
class Hello(Packet):
    theta0: float = 0.0
    duration: float = 0.0
    nonce: int = 0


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


@dataclass(frozen=True)
class Welcome(Packet):
    nonce: int = 0
    Ts: float = 0.0
    u_max: float = 0.0


@dataclass(frozen=True)
class Refuse(Packet):
    nonce: int = 0
    reason: int = 0

    def describe(self) -> str:
        """``"name: meaning"`` of the reason code."""
        name, text = REASONS.get(self.reason, (f"code {self.reason}", "unknown reason"))
        return f"{name}: {text}"


_TYPES = {Hello: HELLO, Meas: MEAS, Cmd: CMD, Bye: BYE, Welcome: WELCOME, Refuse: REFUSE}
_CLASSES = {v: k for k, v in _TYPES.items()}


@dataclass(frozen=True)
class Parsed:
    """What :func:`parse` made of a datagram.

    Attributes
    ----------
    packet : Packet or None
        The decoded fields (also of a version-1 packet and of one whose tag is wrong); ``None`` when the
        bytes are not a packet of either version (magic, type or size).
    version : int
        1 or 2 (0 when not a packet).
    reason : str
        ``""``: a valid version-2 packet, authenticated where a key is given; else why not:
        ``"malformed"``, ``"version"`` (version 1), ``"untagged"`` (a key is set, the packet has no tag),
        ``"unexpected_tag"`` (tagged, but no key is set), ``"tag"`` (the tag does not verify).
    """

    packet: Packet | None
    version: int
    reason: str

    @property
    def ok(self) -> bool:
        return self.reason == ""


def tag(key: bytes, data: bytes) -> bytes:
    """The 16-byte tag: ``HMAC-SHA256(key, data)[:16]``."""
    return hmac.digest(key, data, "sha256")[:TAG_SIZE]


def _fields(p: Packet) -> tuple:
    if isinstance(p, Hello):
        return (p.theta0, p.duration, p.nonce & _U64)
    if isinstance(p, Meas):
        return (p.ack & _U32, p.t_rig, p.theta, p.w_tip, p.flags & _U32)
    if isinstance(p, Cmd):
        return (p.u, p.meas_seq & _U32, p.flags & _U32)
    if isinstance(p, Welcome):
        return (p.nonce & _U64, p.Ts, p.u_max)
    if isinstance(p, Refuse):
        return (p.nonce & _U64, p.reason & _U32)
    return ()


def encode(p: Packet, key: bytes | None = None) -> bytes:
    """Version-2 bytes of a packet, tagged when ``key`` is given (``t_send_ns < 0``: the current monotonic time)."""
    kind = _TYPES.get(type(p))
    if kind is None:
        raise ValidationError("packet", f"expected Hello, Meas, Cmd, Bye, Welcome or Refuse, got {type(p).__name__}")
    t = p.t_send_ns if p.t_send_ns >= 0 else time.monotonic_ns()
    head = HEADER.pack(MAGIC, VERSION, kind, FLAG_TAGGED if key else 0, p.session & _U64, p.seq & _U32, t)
    body = head + _PAYLOAD[kind].pack(*_fields(p))
    return body + tag(key, body) if key else body


def encode_v1(p: Packet) -> bytes:
    """Version-1 bytes of a ``Hello``, ``Meas``, ``Cmd`` or ``Bye`` (old clients; tests of the refusal)."""
    kind = _TYPES.get(type(p))
    if kind not in _PAYLOAD_V1:
        raise ValidationError("packet", f"version 1 has Hello, Meas, Cmd and Bye, got {type(p).__name__}")
    t = p.t_send_ns if p.t_send_ns >= 0 else time.monotonic_ns()
    vals = _fields(p)[:2] if isinstance(p, Hello) else _fields(p)
    return HEADER_V1.pack(MAGIC, 1, kind, p.seq & _U32, t) + _PAYLOAD_V1[kind].pack(*vals)


_MALFORMED = Parsed(None, 0, "malformed")


def _parse_v1(data: bytes) -> Parsed:
    _, _, kind, seq, t = HEADER_V1.unpack_from(data)
    if kind not in _PAYLOAD_V1 or len(data) != SIZES_V1[kind]:
        return _MALFORMED
    vals = _PAYLOAD_V1[kind].unpack_from(data, HEADER_V1.size)
    return Parsed(_CLASSES[kind](seq, t, 0, *vals), 1, "version")


def parse(data: bytes, key: bytes | None = None) -> Parsed:
    """Decode and check a datagram (:class:`Parsed`); with ``key``, the tag is verified in constant time."""
    if len(data) < HEADER_V1.size or data[:4] != MAGIC:
        return _MALFORMED
    ver = int.from_bytes(data[4:6], "little")
    if ver == 1:
        return _parse_v1(data)
    if ver != VERSION or len(data) < HEADER.size:
        return _MALFORMED
    _, _, kind, flags, session, seq, t = HEADER.unpack_from(data)
    tagged = bool(flags & FLAG_TAGGED)
    if kind not in _PAYLOAD or flags & ~FLAG_TAGGED or len(data) != SIZES[kind] + (TAG_SIZE if tagged else 0):
        return _MALFORMED
    p = _CLASSES[kind](seq, t, session, *_PAYLOAD[kind].unpack_from(data, HEADER.size))
    if key is None:
        return Parsed(p, 2, "unexpected_tag" if tagged else "")
    if not tagged:
        return Parsed(p, 2, "untagged")
    n = SIZES[kind]
    return Parsed(p, 2, "" if hmac.compare_digest(tag(key, data[:n]), data[n:]) else "tag")


def decode(data: bytes, key: bytes | None = None) -> Packet | None:
    """The packet in ``data`` if it is a valid (and, with ``key``, authentic) version-2 packet, else ``None``."""
    r = parse(data, key)
    return r.packet if r.ok else None


def load_key(path: str | os.PathLike[str]) -> bytes:
    """The shared key in the file ``path``: its bytes, trailing whitespace (a final newline) removed.

    The key is read only from a file (never a command line), is never printed, and must hold
    :data:`MIN_KEY` (16) to 1024 bytes, e.g. ``head -c 32 /dev/urandom > rig.key; chmod 600 rig.key``.

    Raises
    ------
    ValidationError
        ``key_file``: unreadable, too short or too long (the message never contains the key).
    """
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise ValidationError("key_file", f"cannot read the key file {os.fspath(path)!r}: {exc.strerror}") from None
    key = raw.rstrip(b" \t\r\n")
    if not MIN_KEY <= len(key) <= MAX_KEY:
        raise ValidationError("key_file", f"expected {MIN_KEY} to {MAX_KEY} bytes of key in {os.fspath(path)!r}, "
                                          f"got {len(key)}")
    return key


def new_id() -> int:
    """A random nonzero 64-bit value (session ids, nonces) from the OS's CSPRNG."""
    while True:
        v = int.from_bytes(os.urandom(8), "little")
        if v:
            return v

