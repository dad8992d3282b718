"""Algorithm 1's step in the flagship study: the baseline against the guided search and kept certificates, in one process.

    python -m experiments.benchmarks.bench_chapter6_step [--runs 2] [--seed 11] [--repeats 3]

The workload of ``smpc study chapter6 --runs R --seed S``: the chapter 6 SMPC (:func:`experiments.chapter6.build_controllers`,
Python structured solver) along run ``r``'s noise ``SeedSequence(S).spawn(R)[r]`` from -90 deg. Three closed loops
(:data:`VARIANTS`), each with its own controller and state, stepped in turn (step k of each), so all see the same
load: the baseline (``relaxation_search="bisection"``, the structured solver without kept certificates: the study
before issue 25's timing work), the guided search alone (:func:`smpc.relaxation.algorithm1`) and the guided search
with kept Farkas certificates (``StructuredP4.keep_certificates``, the study's setting now).
Per repeat: median and p95 of the step's wall time and thread CPU time (``time.thread_time``: what the step cost this
thread, whatever the other processes do), the SDPs per step, the machine's load average (``os.getloadavg``), and
whether each loop agrees with the baseline: exit-code histogram, steps whose codes differ, largest input and
state differences.
One untimed step per controller before the first repeat (the numba kernels' compilation).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
from typing import Any

import numpy as np

from experiments.chapter6 import Chapter6Config, build_controllers, discrete_model

#: name: (relaxation search, keep certificates)
VARIANTS = {"baseline": ("bisection", False), "guided": ("guided", False), "guided+certs": ("guided", True)}
SEARCHES = tuple(VARIANTS)


def _loops(cfg: Chapter6Config, ctrls: dict[str, Any], w: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """Both closed loops over the noise ``w``, stepped alternately; per search the records of each step."""
    sysd = discrete_model(cfg)
    K = w.size
    x = {s: np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0]) for s in SEARCHES}
    rec = {s: {"wall": np.empty(K), "cpu": np.empty(K), "code": np.empty(K, dtype=np.int64),
               "solves": np.empty(K, dtype=np.int64), "u": np.empty(K), "x": np.empty((K + 1, 4))} for s in SEARCHES}
    for s in SEARCHES:
        ctrls[s].reset()
        rec[s]["x"][0] = x[s]
    for k in range(K):
        for s in SEARCHES:
            t0, c0 = time.perf_counter(), time.thread_time()
            res = ctrls[s].step(x[s])
            rec[s]["wall"][k], rec[s]["cpu"][k] = time.perf_counter() - t0, time.thread_time() - c0
            u = float(res.u[0])
            rec[s]["code"][k], rec[s]["solves"][k], rec[s]["u"][k] = int(res.exit_code), int(res.info["solves"]), u
            x[s] = sysd.A @ x[s] + sysd.B[:, 0] * u + sysd.F[:, 0] * w[k]
            rec[s]["x"][k + 1] = x[s]
    return rec


def _stack(recs: list[dict[str, dict[str, np.ndarray]]], s: str, key: str) -> np.ndarray:
    return np.concatenate([r[s][key] for r in recs])


def step_bench_args(doc: str, argv: list[str] | None) -> argparse.Namespace:
    """The options of an Algorithm 1 step benchmark (this one and ``bench_output_feedback_step``): ``--runs``,
    ``--seed`` (the flagship study's ``--runs 2 --seed 11`` by default) and ``--repeats``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--repeats", type=int, default=3)
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = step_bench_args(__doc__ or "", argv)
    base = Chapter6Config()
    ctrls = {}
    for name, (search, keep) in VARIANTS.items():
        ctrls[name] = build_controllers(dataclasses.replace(base, relaxation_search=search))["smpc"]
        ctrls[name].problem.primary.structured.keep_certificates = keep
    x0 = np.array([math.radians(base.theta0_deg), 0.0, 0.0, 0.0])
    for c in ctrls.values():  # untimed: the kernels' compilation
        c.step(x0)
    noise = [np.random.default_rng(sq).normal(0.0, math.sqrt(base.W), base.steps)
             for sq in np.random.SeedSequence(args.seed).spawn(args.runs)]
    for rep in range(args.repeats):
        load0 = os.getloadavg()[0]
        recs = [_loops(base, ctrls, w) for w in noise]
        load1 = os.getloadavg()[0]
        print(f"repeat {rep + 1}: {args.runs} runs x {base.steps} steps, load average {load0:.2f} -> {load1:.2f}")
        for s in SEARCHES:
            wall, cpu = 1e3 * _stack(recs, s, "wall"), 1e3 * _stack(recs, s, "cpu")
            solves = _stack(recs, s, "solves")
            print(f"  {s:12s}: wall median {np.median(wall):5.2f} p95 {np.percentile(wall, 95):5.2f} ms | thread CPU "
                  f"median {np.median(cpu):5.2f} p95 {np.percentile(cpu, 95):5.2f} ms | SDPs/step {solves.mean():.2f}")
        ca = _stack(recs, "baseline", "code")
        print(f"  exit codes baseline {dict(zip(*(v.tolist() for v in np.unique(ca, return_counts=True))))}")
        for s in SEARCHES[1:]:
            cb = _stack(recs, s, "code")
            du = np.max(np.abs(_stack(recs, "baseline", "u") - _stack(recs, s, "u")))
            dx = np.max(np.abs(_stack(recs, "baseline", "x") - _stack(recs, s, "x")))
            print(f"  {s} against the baseline: exit codes {dict(zip(*(v.tolist() for v in np.unique(cb, return_counts=True))))}, "
                  f"steps differing {int(np.sum(ca != cb))}; max |du| {du:.2e} N m, max |dx| {dx:.2e}")


if __name__ == "__main__":
    main()
