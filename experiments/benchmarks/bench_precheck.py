"""The relaxation-certificate precheck (``SMPCConfig.precheck``) with the structured SDP solver (run on demand).

    python -m experiments.benchmarks.bench_precheck [--seeds 3]

Along the chapter 6 closed loop (the flagship's configuration, seeded torque noise), the stochastic MPC
with and without the precheck, interleaved per seed in one process. Printed per seed: the CPU time of the
250-step run (``time.process_time``: the solvers are single-threaded and the machine is shared, so
CPU time is the steadier measure; both runs see the same load), the exit-code counts, and the largest
difference of the applied inputs (0 when the precheck changes nothing but the time). Measured
2026-12-18 (load ~10 on 2 cores): ratio with / without 1.48, 1.97, 1.21; identical codes and inputs;
hence ``precheck="auto"`` is off for ``solver="structured"``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
import warnings

import numpy as np

from experiments.chapter6 import Chapter6Config, build_controllers, discrete_model, run_controller
from smpc.stochastic import StochasticMPC


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    cfg = Chapter6Config()
    sysd = discrete_model(cfg)
    base = build_controllers(cfg)["smpc"]
    ctrl = {pc: StochasticMPC(base.system, base.W, base.Q, base.R, base.constraints,
                              dataclasses.replace(base.config, precheck=pc)) for pc in (True, False)}
    x0 = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    ratios = []
    for seed in range(args.seeds):
        w = np.random.default_rng(seed).normal(0.0, math.sqrt(cfg.W), cfg.steps)
        out = {}
        for pc in (True, False):
            t0 = time.process_time()
            r = run_controller(ctrl[pc], sysd, x0, w)
            out[pc] = (time.process_time() - t0, np.bincount(r["exit"], minlength=8).tolist(), r["u"])
        (ta, ca, ua), (tb, cb, ub) = out[True], out[False]
        ratios.append(ta / tb)
        print(f"seed {seed}: with precheck {ta:.2f} s CPU, codes {ca} | without {tb:.2f} s, codes {cb} | "
              f"ratio {ta / tb:.2f}, max |du| {float(np.max(np.abs(ua - ub))):.1e} N m")
    print(f"median ratio with / without: {float(np.median(ratios)):.2f}")


if __name__ == "__main__":
    main()
