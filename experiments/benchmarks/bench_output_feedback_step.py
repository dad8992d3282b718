"""The output-feedback SMPC's Algorithm 1 step on the arm against the state-feedback one, in one process.

    python -m experiments.benchmarks.bench_output_feedback_step [--runs 2] [--seed 11] [--repeats 3]

Both controllers are the flagship's (:func:`experiments.chapter6.build_controllers`: its SMPC configuration,
Python structured solver, the guided relaxation search); the output-feedback one
(:class:`smpc.OutputFeedbackSMPC`) is designed for the rig's measurements (hub 1.7 mrad, tip 0.5 mm:
:data:`experiments.rt_primary_sdp_c.RIG_MEASUREMENT_STD`) with the configuration's ``SMPCConfig``. Two closed loops
of the chapter 6 manoeuvre on the linear model along run ``r``'s torque noise ``SeedSequence(S).spawn(R)[r]``,
stepped alternately: the state-feedback SMPC on the true state; the output-feedback SMPC on the estimate of its
steady-state Kalman filter from ``y = C x + v`` (``v`` seeded per run; the filter's update is not timed).
Per repeat: median, p95 and p99 of the step's wall time and thread CPU time (``time.thread_time``), SDPs per
step, the exit codes, the ratio output-feedback / state-feedback of the medians, and the load average.
One untimed step per controller first (the numba kernels' compilation).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np

from experiments.benchmarks.bench_chapter6_step import step_bench_args
from experiments.chapter6 import Chapter6Config, build_controllers, discrete_model
from experiments.rt_primary_sdp_c import RIG_MEASUREMENT_STD

NAMES = ("state_feedback", "output_feedback")


def _controllers(cfg: Chapter6Config) -> tuple[dict[str, Any], Any]:
    from smpc.kalman import KalmanFilter
    from smpc.output_feedback import OutputFeedbackSMPC

    sf = build_controllers(cfg)["smpc"]
    V = np.diag(np.square(RIG_MEASUREMENT_STD))
    filt = KalmanFilter(sf.system, sf.W, V, process_noise="disturbance")
    ofb = OutputFeedbackSMPC(sf.system, sf.W, V, sf.Q, sf.R, sf.constraints, sf.config, observer=filt)
    return {"state_feedback": sf, "output_feedback": ofb}, filt


def _loops(cfg: Chapter6Config, ctrls: dict[str, Any], filt: Any, w: np.ndarray,
           v: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    sysd = discrete_model(cfg)
    K = w.size
    x0 = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    x = {s: x0.copy() for s in NAMES}
    rec = {s: {"wall": np.empty(K), "cpu": np.empty(K), "code": np.empty(K, dtype=np.int64),
               "solves": np.empty(K, dtype=np.int64)} for s in NAMES}
    for c in ctrls.values():
        c.reset()
    filt.reset(x0)
    u_prev = np.zeros(1)
    for k in range(K):
        xin = {"state_feedback": x["state_feedback"],
               "output_feedback": filt.estimate(sysd.C @ x["output_feedback"] + v[k], u_prev)}
        for s in NAMES:
            t0, c0 = time.perf_counter(), time.thread_time()
            res = ctrls[s].step(xin[s])
            rec[s]["wall"][k], rec[s]["cpu"][k] = time.perf_counter() - t0, time.thread_time() - c0
            rec[s]["code"][k], rec[s]["solves"][k] = int(res.exit_code), int(res.info["solves"])
            u = np.asarray(res.u, dtype=float).reshape(-1)
            if s == "output_feedback":
                u_prev = u
            x[s] = sysd.A @ x[s] + sysd.B[:, 0] * float(u[0]) + sysd.F[:, 0] * w[k]
    return rec


def main(argv: list[str] | None = None) -> None:
    args = step_bench_args(__doc__ or "", argv)
    cfg = Chapter6Config()
    ctrls, filt = _controllers(cfg)
    x0 = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    for c in ctrls.values():  # untimed: the kernels' compilation
        c.step(x0)
    draws = []
    for sq in np.random.SeedSequence(args.seed).spawn(args.runs):
        rng = np.random.default_rng(sq)
        draws.append((rng.normal(0.0, math.sqrt(cfg.W), cfg.steps), rng.standard_normal((cfg.steps, 2)) * RIG_MEASUREMENT_STD))
    for rep in range(args.repeats):
        load0 = os.getloadavg()[0]
        recs = [_loops(cfg, ctrls, filt, w, v) for w, v in draws]
        load1 = os.getloadavg()[0]
        print(f"repeat {rep + 1}: {args.runs} runs x {cfg.steps} steps, load average {load0:.2f} -> {load1:.2f}")
        med = {}
        for s in NAMES:
            wall = 1e3 * np.concatenate([r[s]["wall"] for r in recs])
            cpu = 1e3 * np.concatenate([r[s]["cpu"] for r in recs])
            codes = np.concatenate([r[s]["code"] for r in recs])
            solves = np.concatenate([r[s]["solves"] for r in recs])
            med[s] = (np.median(wall), np.median(cpu))
            hist = dict(zip(*(a.tolist() for a in np.unique(codes, return_counts=True))))
            print(f"  {s:15s}: wall median {np.median(wall):5.2f} p95 {np.percentile(wall, 95):5.2f} p99 "
                  f"{np.percentile(wall, 99):6.2f} ms | thread CPU median {np.median(cpu):5.2f} p95 "
                  f"{np.percentile(cpu, 95):5.2f} p99 {np.percentile(cpu, 99):6.2f} ms | SDPs/step {solves.mean():.2f} | "
                  f"exit codes {hist}")
        print(f"  output / state feedback, medians: wall {med['output_feedback'][0] / med['state_feedback'][0]:.3f}, "
              f"thread CPU {med['output_feedback'][1] / med['state_feedback'][1]:.3f}")


if __name__ == "__main__":
    main()
