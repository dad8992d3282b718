"""Benchmark of the stochastic MPC step on the chapter 6 example (run on demand).

    python -m experiments.benchmarks.bench_sdp [--steps 30]

Measures, on the states of one closed-loop run (seeded noise), in the same process:

* one SDP (level P3', p = 0.6) with the problem compiled once and only its parameters
  updated (our controller), against a baseline that rebuilds and recompiles the cvxpy
  problem at every step (what a straightforward cvxpy implementation does);
* the formulations: ``joint`` (n x n covariance LMIs on Cov([x; u])), ``equality`` (the covariance
  recursion as an equality on Cov([x; u]), no n x n LMIs), ``reduced`` (2n x 2n LMIs) and the
  thesis's Gamma/Phi LMIs;
* the whole Algorithm 1 chain per step, with the bisection and the sequential relaxation search;
* Clarabel driven directly (``interface="direct"``, ours) against cvxpy's ``Problem.solve`` on the
  same compiled problem, each with and without Clarabel's equilibration, interleaved state by state.

Prints median, p95, p99 [ms] and the ratios, and how far the step is from Ts = 20 ms.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from dataclasses import replace

import numpy as np

from experiments.chapter6 import Chapter6Config, build_controllers, chapter6_constraints
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters
from smpc.sdp.p4 import Level, P4Problem
from smpc.stochastic import SMPCConfig, StochasticMPC


def _stats(ts: list[float]) -> tuple[float, float, float]:
    a = np.array(ts) * 1e3
    return float(np.median(a)), float(np.percentile(a, 95)), float(np.percentile(a, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=30)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    cfg = Chapter6Config()
    sysd = ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)
    ctrl = build_controllers(cfg)["smpc"]
    rng = np.random.default_rng(7)
    x = np.array([math.radians(cfg.theta0_deg), 0, 0, 0.0])
    states = []
    for _ in range(args.steps):
        states.append(x.copy())
        r = ctrl.step(x)
        x = sysd.A @ x + sysd.B[:, 0] * r.u[0] + sysd.F[:, 0] * rng.normal(0, math.sqrt(cfg.W))
    px, pu = ctrl.sx.probabilities, ctrl.su.probabilities
    data = ctrl.problem.data
    # compiled once
    prob = P4Problem(data)
    prob.solve(Level.P3p, states[0], px, pu, 1e9)
    t_dpp = []
    for s in states:
        t0 = time.perf_counter()
        prob.solve(Level.P3p, s, px, pu, ctrl.iss.lmax_P * float(s @ s))
        t_dpp.append(time.perf_counter() - t0)
    # the same problem through cvxpy's Problem.solve each step (interface="cvxpy"), and both without
    # Clarabel's equilibration (the chapter6 Monte Carlo study's setting); interleaved state by state
    variants = {"direct": prob, "cvxpy": P4Problem(data, interface="cvxpy"),
                "direct_noeq": P4Problem(data, solver_options={"equilibrate_enable": False}),
                "cvxpy_noeq": P4Problem(data, interface="cvxpy", solver_options={"equilibrate_enable": False}),
                "reduced_noeq": P4Problem(replace(data, formulation="reduced"), solver_options={"equilibrate_enable": False}),
                "equality": P4Problem(replace(data, formulation="equality")),
                "equality_noeq": P4Problem(replace(data, formulation="equality"), solver_options={"equilibrate_enable": False})}
    t_var: dict[str, list[float]] = {k: [] for k in variants}
    it_var: dict[str, list[int]] = {k: [] for k in variants}
    for v in variants.values():
        v.solve(Level.P3p, states[0], px, pu, 1e9)
    for s in states:
        for k, v in variants.items():
            t0 = time.perf_counter()
            v.solve(Level.P3p, s, px, pu, ctrl.iss.lmax_P * float(s @ s))
            t_var[k].append(time.perf_counter() - t0)
            it_var[k].append(v.last_iterations or 0)
    # baseline: rebuild every step
    t_re = []
    for s in states[: max(5, args.steps // 3)]:
        t0 = time.perf_counter()
        P4Problem(data).solve(Level.P3p, s, px, pu, ctrl.iss.lmax_P * float(s @ s))
        t_re.append(time.perf_counter() - t0)
    # thesis formulation
    th = P4Problem(replace(data, formulation="thesis"))
    th.solve(Level.P3p, states[0], px, pu, 1e9)
    t_th = []
    for s in states[: max(5, args.steps // 3)]:
        t0 = time.perf_counter()
        th.solve(Level.P3p, s, px, pu, ctrl.iss.lmax_P * float(s @ s))
        t_th.append(time.perf_counter() - t0)
    # whole Algorithm 1 chain, bisection vs sequential
    chains = {}
    for search in ("bisection", "sequential"):
        c = StochasticMPC(sysd, [[cfg.W]], np.diag(cfg.Qdiag), [[cfg.R]], chapter6_constraints(cfg),
                          SMPCConfig(relaxation_search=search, solver="CLARABEL"))
        ts, solves = [], []
        for s in states:
            t0 = time.perf_counter()
            r = c.step(s)
            ts.append(time.perf_counter() - t0)
            solves.append(r.info["solves"])
        chains[search] = (ts, float(np.mean(solves)))
    print(f"chapter 6 example, {len(states)} states of a closed-loop run, Clarabel")
    print(f"{'case':45s} {'median':>9s} {'p95':>9s} {'p99':>9s}   [ms]")
    rows = [("SDP, compiled once (DPP, ours)", t_dpp), ("SDP, rebuilt every step (baseline)", t_re),
            ("SDP, thesis Gamma/Phi formulation", t_th),
            (f"Algorithm 1 chain, bisection ({chains['bisection'][1]:.2f} SDPs/step)", chains["bisection"][0]),
            (f"Algorithm 1 chain, sequential ({chains['sequential'][1]:.2f} SDPs/step)", chains["sequential"][0])]
    rows += [(f"SDP, {k} ({np.mean(it_var[k]):.1f} iterations)", t_var[k]) for k in variants]
    for name, ts in rows:
        m, p95, p99 = _stats(ts)
        print(f"{name:45s} {m:9.1f} {p95:9.1f} {p99:9.1f}")
    mean = {k: float(np.mean(v)) for k, v in t_var.items()}
    print(f"mean per solve: cvxpy Problem.solve / direct Clarabel {mean['cvxpy'] / mean['direct']:.2f}x; "
          f"without equilibration: cvxpy / direct {mean['cvxpy_noeq'] / mean['direct_noeq']:.2f}x, "
          f"direct with / without {mean['direct'] / mean['direct_noeq']:.2f}x; "
          f"reduced / joint formulation (no equilibration) {mean['reduced_noeq'] / mean['direct_noeq']:.2f}x")
    med = {k: float(np.median(v)) for k, v in t_var.items()}
    print(f"equality / joint formulation, median per solve: {med['equality'] / med['direct']:.2f}x (equilibration on), "
          f"{med['equality_noeq'] / med['direct_noeq']:.2f}x (off)")
    md, mr, mt = np.median(t_dpp), np.median(t_re), np.median(t_th)
    mc = np.median(chains["bisection"][0])
    print(f"ratio rebuilt / compiled-once: {mr / md:.2f}x; thesis / joint formulation: {mt / md:.2f}x")
    print(f"Algorithm 1 step median {mc * 1e3:.0f} ms = {mc / cfg.Ts:.1f} x the 20 ms sample time")


if __name__ == "__main__":
    main()
