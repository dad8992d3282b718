"""Hardware-in-the-loop on loopback: ``smpc rt rig-server`` (in a thread) and the built C controller ``smpc_rt``.

    python -m experiments.benchmarks.hil_loopback [--seconds 20] [--json FILE]

Runs the chapter 6 manoeuvre (-90 deg -> 0) at Ts = 20 ms for ``--seconds`` through the UDP
protocol on 127.0.0.1, then reports the deadline misses, the wake-up jitter (median, p99, max
lateness of each period's start against its absolute deadline), the compute time, whether the log is
complete, and the final hub angle and tip deflection (does the arm settle). Run on demand: the
figures are for the machine it runs on (quote its load).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args(argv)

    import numpy as np

    from plants.flexible_arm.logs import read_log
    from rt.build import BuildConfig, build_bundle
    from rt.rig_server import serve_in_thread

    steps = int(round(args.seconds / 0.02))
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        res = build_bundle(BuildConfig(), t / "bundle")
        with serve_in_thread() as (port, _stop):
            proc = subprocess.run([str(res.executable), "--port", str(port), "--steps", str(steps), "--theta0",
                                   str(-math.pi / 2), "--log", str(t / "run.csv"), "--timing", str(t / "timing.csv")],
                                  capture_output=True, text=True, timeout=args.seconds + 30)
        if proc.returncode != 0:
            raise SystemExit(f"smpc_rt failed: {proc.stderr}")
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        timing = np.genfromtxt(t / "timing.csv", delimiter=",", names=True)
        log = read_log(t / "run.csv")
        cols = timing.dtype.names
        late_col = next((c for c in cols if "late" in c), None)
        comp_col = next((c for c in cols if "compute" in c), None)
        out = {"seconds": args.seconds, "steps": steps, "load_avg_1min": os.getloadavg()[0], "smpc_rt": summary,
               "log_rows": len(log), "log_complete": len(log) == steps,
               "theta_end_rad": float(log.theta[-1]), "w_tip_end_m": float(log.w_tip[-1]),
               "max_abs_u": float(np.max(np.abs(log.u))), "timing_columns": list(cols)}
        if late_col:
            lat = np.asarray(timing[late_col], dtype=float)
            out["wake_late_us"] = {"median": float(np.median(lat)), "p99": float(np.percentile(lat, 99)),
                                   "max": float(np.max(lat))}
        if comp_col:
            cu = np.asarray(timing[comp_col], dtype=float)
            out["compute_us"] = {"median": float(np.median(cu)), "p99": float(np.percentile(cu, 99)), "max": float(np.max(cu))}
        last = slice(-int(1.0 / 0.02), None)
        # settling on the noisy rig (torque noise W = 4e-4 N^2 m^2): the spread of the last second
        out["last_1s"] = {"max_abs_theta_deg": float(np.degrees(np.max(np.abs(log.theta[last])))),
                          "rms_w_tip_mm": float(1e3 * np.sqrt(np.mean(log.w_tip[last] ** 2)))}
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
