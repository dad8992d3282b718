"""The tag and the packet layout in C (the bundle's ``rig_udp.c``) against Python (:mod:`rt.protocol`).

HMAC-SHA256 is checked on the RFC 4231 test vectors in both languages; then 10^4 random packets (every
type, random fields with NaN/inf among them, tagged with random keys or not, a third of them corrupted:
a flipped bit, a byte cut or added, version 1, random bytes) are decoded by both with the same key and
re-encoded: the verdicts (valid, malformed, version, untagged, unexpected tag, wrong tag) and the bytes
(tags included) must agree. The C side is a small harness (``rig_udp_harness.c``) compiled here with
OpenSSL's libcrypto; without a C compiler or libcrypto those tests are skipped with the reason.
"""

from __future__ import annotations

import hmac
import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rt import protocol as pr
from rt.build import openssl_flags
from tests.rt.fake_rig import FakeServer

ROOT = Path(__file__).resolve().parents[2]
TEMPLATES = ROOT / "rt" / "templates"

# RFC 4231 section 4: (key, data, HMAC-SHA-256); test case 5's output is given truncated to 128 bits
RFC4231 = [
    (b"\x0b" * 20, b"Hi There", "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"),
    (b"Jefe", b"what do ya want for nothing?", "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"),
    (b"\xaa" * 20, b"\xdd" * 50, "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe"),
    (bytes(range(1, 26)), b"\xcd" * 50, "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b"),
    (b"\x0c" * 20, b"Test With Truncation", "a3b6167473100ee06e0c796c2955552b"),
    (b"\xaa" * 131, b"Test Using Larger Than Block-Size Key - Hash Key First",
     "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"),
    (b"\xaa" * 131, b"This is a test using a larger than block-size key and a larger than block-size data. The key "
                    b"needs to be hashed before being used by the HMAC algorithm.",
     "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2"),
]
C_REASONS = {0: "", 1: "malformed", 2: "version", 3: "untagged", 4: "unexpected_tag", 5: "tag"}


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (gcc or cc) to build the rig_udp.c harness")
    auth = openssl_flags(cc)
    if not auth:
        pytest.skip("OpenSSL's libcrypto (openssl/hmac.h, -lcrypto) not found: the C client has no authentication")
    exe = tmp_path_factory.mktemp("rig_udp") / "harness"
    proc = subprocess.run([cc, "-O2", "-Wall", "-Wextra", "-Werror", "-std=c11", "-D_POSIX_C_SOURCE=200809L", auth[0],
                           f"-I{TEMPLATES}", "-o", str(exe), str(Path(__file__).with_name("rig_udp_harness.c")),
                           str(TEMPLATES / "rig_udp.c"), auth[1]], capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr.strip(), proc.stderr
    return exe


def _run(exe: Path, lines: list[str]) -> list[str]:
    proc = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout.splitlines()
    assert len(out) == len(lines)
    return out


def test_rfc4231_python() -> None:
    """Python's tag is HMAC-SHA256 (RFC 4231 vectors) truncated to its first 16 bytes."""
    for key, data, want in RFC4231:
        full = hmac.digest(key, data, "sha256").hex()
        assert full[:len(want)] == want
        assert pr.tag(key, data).hex() == want[:2 * pr.TAG_SIZE]


def test_rfc4231_c(harness: Path) -> None:
    """rig_udp.c's HMAC (OpenSSL) on the RFC 4231 vectors."""
    out = _run(harness, [f"hmac {k.hex()} {d.hex()}" for k, d, _ in RFC4231])
    for (_, _, want), got in zip(RFC4231, out):
        assert got[:len(want)] == want


def _value(rng: np.random.Generator) -> float:
    r = rng.random()
    if r < 0.05:
        return [math.nan, math.inf, -math.inf, -0.0][int(rng.integers(4))]
    return float(rng.normal() * 10.0 ** rng.uniform(-6, 6))


def _random_packet(rng: np.random.Generator) -> pr.Packet:
    def u32() -> int:
        return int(rng.integers(0, 2**32))

    def u64() -> int:
        return int(rng.integers(0, 2**63)) * 2 + int(rng.integers(2))

    head = (u32(), int(rng.integers(0, 2**63)), u64())
    kind = int(rng.integers(1, 7))
    if kind == pr.HELLO:
        return pr.Hello(*head, _value(rng), _value(rng), u64())
    if kind == pr.MEAS:
        return pr.Meas(*head, u32(), _value(rng), _value(rng), _value(rng), u32())
    if kind == pr.CMD:
        return pr.Cmd(*head, _value(rng), u32(), u32())
    if kind == pr.BYE:
        return pr.Bye(*head)
    if kind == pr.WELCOME:
        return pr.Welcome(*head, u64(), _value(rng), _value(rng))
    return pr.Refuse(*head, u64(), u32())


def _corrupt(rng: np.random.Generator, b: bytes, p: pr.Packet) -> bytes:
    r = int(rng.integers(5))
    if r == 0:  # one bit flipped anywhere (header, payload or tag)
        i = int(rng.integers(len(b)))
        return b[:i] + bytes([b[i] ^ (1 << int(rng.integers(8)))]) + b[i + 1:]
    if r == 1:
        return b[:-1]
    if r == 2:
        return b + b"\x00"
    if r == 3 and type(p) in (pr.Hello, pr.Meas, pr.Cmd, pr.Bye):
        return pr.encode_v1(p)
    return bytes(rng.integers(0, 256, int(rng.integers(0, 90)), dtype=np.uint8))


def test_c_and_python_agree_on_random_packets(harness: Path) -> None:
    """10^4 random packets: C and Python give the same verdict and re-encode the same bytes (tags included)."""
    rng = np.random.default_rng(26)
    keys = [bytes(rng.integers(0, 256, int(rng.integers(16, 80)), dtype=np.uint8)) for _ in range(6)]
    cases: list[tuple[bytes | None, bytes]] = []
    for _ in range(10_000):
        p = _random_packet(rng)
        enc_key = keys[int(rng.integers(len(keys)))] if rng.random() < 0.6 else None
        b = pr.encode(p, enc_key)
        r = rng.random()
        dec_key = enc_key if r < 0.6 else (None if r < 0.8 else keys[int(rng.integers(len(keys)))])
        if rng.random() < 1 / 3:
            b = _corrupt(rng, b, p)
        cases.append((dec_key, b))
    out = _run(harness, [f"pkt {k.hex() if k else '-'} {b.hex() or '-'}" for k, b in cases])
    verdicts: dict[str, int] = {}
    compared = 0
    for (key, b), line in zip(cases, out):
        code, c_bytes = line.split()
        r = pr.parse(b, key)
        assert C_REASONS[int(code)] == r.reason, (b.hex(), key, line, r)
        verdicts[r.reason or "ok"] = verdicts.get(r.reason or "ok", 0) + 1
        if r.version == 2 and r.packet is not None and r.packet.t_send_ns >= 0:
            assert c_bytes == pr.encode(r.packet, key).hex(), (b.hex(), line)
            compared += 1
        else:
            assert c_bytes == "-" or r.version == 2, line
    # every verdict occurs; at least the uncorrupted 2/3 were compared byte for byte (6667 expected, binomial
    # sd 47; bit flips that still decode add to them; seeded, so the count is fixed: 7225)
    assert set(verdicts) == {"ok", "malformed", "version", "untagged", "unexpected_tag", "tag"}, verdicts
    assert compared >= 6500, (compared, verdicts)


@pytest.mark.slow
def test_c_client_authenticated_session(tmp_path: Path) -> None:
    """smpc_rt --key-file against an authenticated rig server: a clean session; without the key: refused (exit 4)."""
    from rt.build import BuildConfig, build_bundle
    from rt.rig_server import RigServerConfig, serve_in_thread

    res = build_bundle(BuildConfig(), tmp_path / "bundle")
    if not res.authentication:
        pytest.skip("the bundle was built without OpenSSL: smpc_rt has no authentication")
    key = tmp_path / "rig.key"
    key.write_bytes(bytes(range(40, 72)) + b"\n")
    base = [str(res.executable), "--theta0", str(-math.pi / 2), "--log", str(tmp_path / "run.csv"), "--timing",
            str(tmp_path / "t.csv"), "--steps", "50"]
    cfg = RigServerConfig(port=0, max_sessions=1, key_file=str(key))
    with serve_in_thread(cfg, report_path=str(tmp_path / "rep.json")) as (port, _stop):
        proc = subprocess.run([*base, "--port", str(port), "--key-file", str(key)], capture_output=True, text=True,
                              timeout=30)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["authenticated"] == 1 and summary["dropped_packets"] == 0, summary
    s = json.loads((tmp_path / "rep.json").read_text())["sessions"][0]
    assert s["ended"] == "bye" and s["commands"] == 50, s  # every command of the 50 steps authenticated
    with serve_in_thread(cfg) as (port, _stop):
        proc = subprocess.run([*base, "--port", str(port)], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 4 and "refused the session: auth" in proc.stderr, (proc.returncode, proc.stderr)


@pytest.mark.parametrize("auth", [False, True], ids=["open", "hmac"])
def test_c_client_checks_every_measurement(harness: Path, tmp_path: Path, auth: bool) -> None:
    """rig_udp.c takes only measurements of its session, with a valid tag, with increasing sequence numbers,
    and counts the rest by reason (the same forged packets as UDPRig's test)."""
    keyf = tmp_path / "k"
    keyf.write_bytes(bytes(range(16, 48)) + b"\n")
    srv = FakeServer(pr.load_key(keyf) if auth else None)
    sid = 0x0FED_CBA9_8765_4321
    proc = subprocess.Popen([str(harness)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdin is not None and proc.stdout is not None
        proc.stdin.write(f"client {keyf if auth else '-'} {srv.port} 2\n")
        proc.stdin.close()
        srv.welcome(sid, quiet=0.15)  # answers each HELLO the client resends until it is quiet
        assert proc.stdout.readline().split() == ["start", "1", str(sid)]
        srv.meas(2, sid + 1, 9.0)  # another session's id
        srv.meas(1, sid, 9.0)  # replay of seq 1
        if auth:
            srv.meas(3, sid, 9.0, key=b"x" * 32)  # forged tag
        srv.meas(4, sid, 0.7)
        out = proc.stdout.read().split("\n")
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        srv.close()
    assert out[0].split() == ["meas", "1", "4", "0.69999999999999996"], out  # 0.7 printed with %.17g
    assert out[1].split() == ["meas", "0", "0", "0"], out  # nothing else valid came
    names = ["malformed", "version", "untagged", "unexpected_tag", "tag", "session", "replayed", "type"]
    dropped = dict(zip(names, map(int, out[2].split()[1:])))
    extra_welcomes = dropped.pop("type")  # WELCOMEs answering HELLOs resent before the first answer came
    assert dropped == {**dict.fromkeys(names[:-1], 0), "session": 1, "replayed": 1, "tag": int(auth)}, out
    assert extra_welcomes <= 20  # one HELLO per 100 ms within rig_start's 2 s at most
