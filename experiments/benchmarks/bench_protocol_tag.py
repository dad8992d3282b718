"""Per-packet cost of the rig protocol's HMAC-SHA256 tag (issue 26): tagged against untagged, same run.

    python -m experiments.benchmarks.bench_protocol_tag [--packets 20000] [--repeats 7] [--json FILE]

Python (:mod:`rt.protocol`): ``encode`` + ``parse`` of the two packets of every rig period (the server's
``MEAS``, the client's ``CMD``), without a key and with a 32-byte key; C (the bundle's ``rig_udp.c``,
``rig_encode`` + ``rig_decode`` with OpenSSL's HMAC, compiled here with -O2; skipped with the reason
when there is no C compiler or libcrypto): the same. Each figure is the median over ``--repeats``
passes of ``--packets`` round trips [us per packet], the ratio tagged / untagged comes from the same
run, and the tag's share of a 20 ms period is ``2 (tagged - untagged) / 20 ms`` per side. The figures
are for the machine it runs on: quote its load (recorded).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

_C_BENCH = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "rig_udp.h"
/* argv: packets repeats; prints per repeat: untagged_us tagged_us (per packet: encode + decode) */
static double pass(int n, const unsigned char *key, size_t kn)
{
    unsigned char buf[RIG_MAX_PACKET];
    rig_packet_t p, q;
    memset(&p, 0, sizeof(p));
    volatile double sink = 0.0;
    int64_t t0 = rig_now_ns();
    for (int i = 0; i < n; ++i) {
        p.type = (i & 1) ? RIG_CMD : RIG_MEAS;
        p.session = 0x1234567890abcdefULL;
        p.seq = (uint32_t)i;
        p.t_send_ns = t0;
        p.theta = p.u = 1e-3 * i;
        size_t m = rig_encode(&p, key, kn, buf);
        if (m == 0 || rig_decode(buf, m, key, kn, &q) != RIG_OK) { fprintf(stderr, "round trip failed\n"); exit(1); }
        sink += q.theta;
    }
    (void)sink;
    return (rig_now_ns() - t0) / 1e3 / n;
}
int main(int argc, char **argv)
{
    int n = atoi(argv[1]), r = atoi(argv[2]);
    unsigned char key[32];
    for (int i = 0; i < 32; ++i) key[i] = (unsigned char)(7 * i + 1);
    pass(n / 10 + 1, key, 32); /* warm up */
    for (int k = 0; k < r; ++k) {
        double a = pass(n, NULL, 0), b = pass(n, key, 32);
        printf("%.6f %.6f\n", a, b);
    }
    return 0;
}
"""


def _python(packets: int, repeats: int) -> dict[str, float]:
    from rt import protocol as pr

    key = bytes(range(1, 33))

    def one_pass(k: bytes | None) -> float:
        t0 = time.perf_counter_ns()
        for i in range(packets):
            p = pr.Cmd(i, 5, 0x1234567890ABCDEF, 1e-3 * i, i, 0) if i & 1 else \
                pr.Meas(i, 5, 0x1234567890ABCDEF, i, 0.02 * i, 1e-3 * i, 0.0, 0)
            r = pr.parse(pr.encode(p, k), k)
            if not r.ok:
                raise RuntimeError(f"round trip failed: {r}")
        return (time.perf_counter_ns() - t0) / 1e3 / packets

    one_pass(None), one_pass(key)  # warm up
    plain, tagged = [], []
    for _ in range(repeats):  # interleaved, so drift hits both alike
        plain.append(one_pass(None))
        tagged.append(one_pass(key))
    return _summary(plain, tagged)


def _summary(plain: list[float], tagged: list[float]) -> dict[str, float]:
    a, b = statistics.median(plain), statistics.median(tagged)
    return {"untagged_us": a, "tagged_us": b, "tag_us": b - a, "ratio": b / a,
            "period_share_20ms": 2 * (b - a) / 20_000.0}


def _c(packets: int, repeats: int) -> dict[str, float] | str:
    from rt.build import openssl_flags

    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        return "skipped: no C compiler"
    auth = openssl_flags(cc)
    if not auth:
        return "skipped: OpenSSL's libcrypto not found (the C client has no authentication)"
    templates = Path(__file__).resolve().parents[2] / "rt" / "templates"
    with tempfile.TemporaryDirectory() as tmp:
        src, exe = Path(tmp) / "bench.c", Path(tmp) / "bench"
        src.write_text(_C_BENCH)
        subprocess.run([cc, "-O2", "-std=c11", "-D_POSIX_C_SOURCE=200809L", auth[0], f"-I{templates}", "-o", str(exe),
                        str(src), str(templates / "rig_udp.c"), auth[1]], check=True)
        out = subprocess.run([str(exe), str(packets), str(repeats)], check=True, capture_output=True, text=True).stdout
    rows = [tuple(map(float, line.split())) for line in out.splitlines()]
    return _summary([r[0] for r in rows], [r[1] for r in rows])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)
    from experiments.versions import versions

    out = {"packets": args.packets, "repeats": args.repeats, "load_avg_1min": os.getloadavg()[0],
           "python": _python(args.packets, args.repeats), "c": _c(args.packets, args.repeats),
           "versions": versions()}
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
