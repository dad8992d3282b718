"""Time one MPC step per QP backend on the thesis's Comparison 2, with ratios against PIQP.

Comparison 2 (Table 5.2): arm model with one flexural mode, Ts = 0.03 s, Q = diag(100, 1, 1, 1),
R = 1000, N = Nc = 40, S = P (DARE), |tau| <= 0.214 N m, |chi2| <= 0.002, 180 deg target.
Each backend gets its own :class:`smpc.mpc.LinearMPC`, set up once (a warm-up step is not
timed); then every backend steps through the same random states, interleaved state by state
so that drifts in machine speed hit all backends alike, ``--repeats`` times; a state's time is
the fastest of its repeats. Reported: the wall time of ``LinearMPC.step`` (linear term, bounds,
solver update and solve, plan), the QP call alone, iterations and statuses, and the ratio of
each backend's median to PIQP's median from this same run.

Run on demand::

    python -m experiments.benchmarks.bench_qp_backends [--states 500] [--repeats 3] [--seed 20261213]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from importlib import metadata

import numpy as np

from plants.flexible_arm.model import arm_model
from smpc.mpc import LinearMPC
from smpc.qp.backends import available_backends
from smpc.qp.condensed import box_constraints

REF = np.array([np.pi, 0.0, 0.0, 0.0])


def random_states(rng: np.random.Generator, count: int) -> np.ndarray:
    """alpha in [0, 2 pi], |delta1| <= 0.004, |alpha'| <= 2 rad/s, |delta1'| <= 0.3 (about 20 % infeasible)."""
    return np.column_stack([rng.uniform(0, 2 * np.pi, count), rng.uniform(-0.004, 0.004, count),
                            rng.uniform(-2, 2, count), rng.uniform(-0.3, 0.3, count)])


def comparison2(solver: str) -> LinearMPC:
    sysd = arm_model().discrete(0.03)
    G, g = box_constraints([-np.inf, -0.002, -np.inf, -np.inf], [np.inf, 0.002, np.inf, np.inf])
    return LinearMPC(sysd, np.diag([100.0, 1, 1, 1]), 1000.0, 40, S="lqr", u_min=-0.214, u_max=0.214,
                     state_constraints=(G, g), solver=solver)


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "?"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=500, help="number of random states (default 500)")
    ap.add_argument("--repeats", type=int, default=3, help="passes over the states; the fastest counts (default 3)")
    ap.add_argument("--seed", type=int, default=20261213)
    args = ap.parse_args(argv)

    names = list(available_backends())
    states = random_states(np.random.default_rng(args.seed), args.states)
    ctrls = {n: comparison2(n) for n in names}
    for c in ctrls.values():
        c.step(states[0], REF)              # setup, not timed
    step_t = {n: np.full(args.states, np.inf) for n in names}
    qp_t = {n: np.full(args.states, np.inf) for n in names}
    iters = {n: np.zeros(args.states) for n in names}
    status: dict[str, Counter] = {n: Counter() for n in names}
    first_u = {n: np.full(args.states, np.nan) for n in names}
    for rep in range(args.repeats):
        for i, x in enumerate(states):
            for n in names:
                t0 = time.perf_counter()
                r = ctrls[n].step(x, REF)
                dt = time.perf_counter() - t0
                step_t[n][i] = min(step_t[n][i], dt)
                qp_t[n][i] = min(qp_t[n][i], r.info["qp_time_s"])
                if rep == 0:
                    iters[n][i] = r.info["iterations"]
                    status[n][r.status.name] += 1
                    first_u[n][i] = r.u[0]

    print(f"Comparison 2 QP: {ctrls[names[0]].qp.n_variables} variables, {ctrls[names[0]].qp.n_constraints} rows "
          f"+ input bounds; {args.states} random states, best of {args.repeats}, seed {args.seed}")
    print("versions: " + ", ".join(f"{p} {_version(p)}" for p in ["numpy", "piqp", "clarabel", "osqp", "daqp"]))
    print()
    base = float(np.median(step_t["piqp"])) if "piqp" in names else float("nan")
    base_qp = float(np.median(qp_t["piqp"])) if "piqp" in names else float("nan")
    hdr = (f"{'backend':9s} {'step med':>9s} {'mean':>8s} {'p95':>8s} {'max':>8s} {'QP med':>8s}"
           f" {'ratio step':>10s} {'ratio QP':>9s} {'iters':>6s}  {'max |du| vs piqp':>16s}  statuses")
    print(hdr)
    print("-" * len(hdr))
    for n in names:
        s, q = step_t[n] * 1e6, qp_t[n] * 1e6
        ok = np.isfinite(first_u[n]) & np.isfinite(first_u.get("piqp", first_u[n]))
        du = float(np.max(np.abs(first_u[n][ok] - first_u["piqp"][ok]))) if ("piqp" in names and ok.any()) else float("nan")
        print(f"{n:9s} {np.median(s):7.0f}us {s.mean():6.0f}us {np.percentile(s, 95):6.0f}us {s.max():6.0f}us "
              f"{np.median(q):6.0f}us {np.median(step_t[n]) / base:10.2f} {np.median(qp_t[n]) / base_qp:9.2f} "
              f"{iters[n].mean():6.1f}  {du:16.2e}  {dict(status[n])}")
    print()
    print("ratio = backend median / PIQP median in this run (> 1: slower than PIQP).")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
