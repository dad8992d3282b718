"""Benchmark: the compiled QP ladder (C, via ctypes and natively) against the Python TightenedSMPC (PIQP, DAQP).

    PYTHONPATH=. python experiments/benchmarks/bench_rt.py [--states 500] [--json FILE]

Same random arm states for every solver; prints median/p99 time per step [us], the largest
|u_C - u_solver| and the C iteration counts. Native C timing from ``smpc_rt --bench`` (no ctypes).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from rt.binding import CController
from rt.build import BuildConfig, build_bundle
from smpc.qp.backends import available_backends
from smpc.tightened import TightenedConfig, TightenedSMPC


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--states", type=int, default=500)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        res = build_bundle(BuildConfig(), Path(d))
        cc = CController(res.library)
        base = res.controller
        rng = np.random.default_rng(0)
        X = rng.normal(size=(a.states, 4)) * [0.8, 1e-3, 0.5, 0.03]
        out: dict[str, dict[str, float]] = {}
        t_c, u_c, its = [], [], []
        for x in X:
            t0 = time.perf_counter()
            r = cc.solve_state(x)
            t_c.append(time.perf_counter() - t0)
            u_c.append(r.u[0])
            its.append(r.iterations)
        u_c = np.array(u_c)
        out["ours_ctypes"] = {"median_us": 1e6 * float(np.median(t_c)), "p99_us": 1e6 * float(np.percentile(t_c, 99)),
                              "max_abs_err": 0.0, "median_iterations": float(np.median(its)), "max_iterations": float(max(its))}
        for backend in ("piqp", "daqp"):
            if backend not in available_backends():
                continue
            ctrl = base if backend == "piqp" else TightenedSMPC(base.system, base.W, base.Q, base.R, base.constraints,
                                                                TightenedConfig(backend=backend))
            t, u = [], []
            for x in X:
                t0 = time.perf_counter()
                r = ctrl.step(x)
                t.append(time.perf_counter() - t0)
                u.append(r.u[0])
            out[backend] = {"median_us": 1e6 * float(np.median(t)), "p99_us": 1e6 * float(np.percentile(t, 99)),
                            "max_abs_err": float(np.max(np.abs(np.array(u) - u_c)))}
        native = subprocess.run([str(res.executable), "--bench", "20000"], capture_output=True, text=True)
        out["ours_native"] = json.loads(native.stdout)
    print(json.dumps(out, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
