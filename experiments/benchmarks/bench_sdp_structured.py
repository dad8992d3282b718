"""The structured P4 solver against Clarabel, in one process (run on demand).

    python -m experiments.benchmarks.bench_sdp_structured [--steps 250] [--problems 500] [--states 4] [--seed 0]

Part 1, chapter 6 closed loop: the Clarabel controller (the reference, ``solver="CLARABEL"``)
runs the manoeuvre with seeded noise; at every state both controllers take an Algorithm 1 step
(each with its own stability memory), interleaved. Printed: median / p99 per SDP and per
Algorithm 1 step for both and their ratio, the structured solver's fallback count, the exit codes
per step (identical fraction, the differing steps with both solvers' figures), the first-input
difference where both are feasible.

Part 2, random problems: ``--problems`` random P4s (n = 2..6, m = 1..2, N = 5..30, stable and
unstable A, with and without terminal set and stability constraint) at ``--states`` random
states each, levels P3, P3', P3''. The structured solver alone (no fallback) against Clarabel:
verdicts (feasible / infeasible / unknown), relative objective error, first-input error over the
input bound, worst scaled residual of the structured plan, and the count of levels Clarabel
solves that the structured solver called infeasible (must be 0); accuracy against Clarabel at tight
tolerances (1e-11), timing against Clarabel at its defaults (the controller's setting), per solve.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

from experiments.chapter6 import Chapter6Config, chapter6_constraints
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters
from smpc.controllers import SolverStatus
from smpc.lqr import dlqr
from smpc.sdp.p4 import Level, P4Data, P4Problem
from smpc.sdp.structured import StructuredStatus, structured_solution
from smpc.stochastic import SMPCConfig, StochasticMPC


def _timed(ctrl: StochasticMPC, log: list[tuple[float, str]]) -> None:
    """Record the wall time and answering solver of every SDP of ``ctrl``."""
    inner = ctrl.problem.solve

    def solve(*a, **k):  # noqa: ANN002, ANN003, ANN202
        t0 = time.perf_counter()
        sol = inner(*a, **k)
        log.append((time.perf_counter() - t0, str(sol.info.get("solver", "?")) + ("+fb" if sol.info.get("fallback") else "")))
        return sol

    ctrl.problem.solve = solve


def _pct(ts: list[float]) -> tuple[float, float]:
    a = np.asarray(ts) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def closed_loop(steps: int, seed: int) -> None:
    cfg = Chapter6Config()
    sysd = ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)
    mk = lambda solver: StochasticMPC(sysd, [[cfg.W]], np.diag(cfg.Qdiag), [[cfg.R]], chapter6_constraints(cfg),  # noqa: E731
                                      SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf, solver=solver))
    ref, fast = mk("CLARABEL"), mk("structured")
    logs: dict[str, list[tuple[float, str]]] = {"clarabel": [], "structured": []}
    _timed(ref, logs["clarabel"])
    _timed(fast, logs["structured"])
    x0 = np.array([math.radians(cfg.theta0_deg), 0, 0, 0.0])
    fast.step(x0)  # compile (numba, cvxpy for a fallback) outside the timing
    ref.step(x0)
    ref.reset(), fast.reset()
    for v in logs.values():
        v.clear()
    rng = np.random.default_rng(seed)
    x = x0.copy()
    step_t: dict[str, list[float]] = {"clarabel": [], "structured": []}
    codes, diffs, du = [], [], []
    for k in range(steps):
        outs = {}
        for name, c in (("clarabel", ref), ("structured", fast)) if k % 2 == 0 else (("structured", fast), ("clarabel", ref)):
            t0 = time.perf_counter()
            outs[name] = c.step(x)
            step_t[name].append(time.perf_counter() - t0)
        a, b = outs["clarabel"], outs["structured"]
        codes.append((a.exit_code, b.exit_code))
        if a.exit_code != b.exit_code:
            diffs.append((k, a.exit_code, b.exit_code, a.info["log"], b.info["log"]))
        if np.all(np.isfinite(a.u)) and np.all(np.isfinite(b.u)):
            du.append(float(np.max(np.abs(a.u - b.u))))
        u = a.u if np.all(np.isfinite(a.u)) else np.zeros(1)
        x = sysd.A @ x + sysd.B[:, 0] * u[0] + sysd.F[:, 0] * rng.normal(0, math.sqrt(cfg.W))
    print(f"chapter 6 closed loop, {steps} steps (seed {seed}); per SDP and per Algorithm 1 step [ms]")
    for name in ("clarabel", "structured"):
        sd = [t for t, _ in logs[name]]
        m1, p1 = _pct(sd)
        m2, p2 = _pct(step_t[name])
        print(f"  {name:10s} SDP median {m1:8.2f} p99 {p1:8.2f} ({len(sd)} SDPs) | step median {m2:8.2f} p99 {p2:8.2f}")
    ca = np.median([t for t, _ in logs["clarabel"]]) / np.median([t for t, _ in logs["structured"]])
    cs = np.median(step_t["clarabel"]) / np.median(step_t["structured"])
    answered = [s for _, s in logs["structured"]]
    print(f"  ratio Clarabel / structured: per SDP (medians) {ca:.1f}x, per step (medians) {cs:.1f}x")
    print(f"  structured answers: {answered.count('structured')} structured, {answered.count('clarabel+fb')} Clarabel fallback")
    same = sum(a == b for a, b in codes)
    print(f"  exit codes identical on {same}/{steps} steps ({100 * same / steps:.1f} %); "
          f"max |u_clarabel - u_structured| {max(du, default=0):.2e} N m (bound 0.124)")
    for k, ea, eb, la, lb in diffs:
        print(f"    step {k}: clarabel {ea} {la}  structured {eb} {lb}")


def random_problem(rng: np.random.Generator) -> tuple[P4Data, float]:
    """A random P4 (see the module notes) and its input bound."""
    n, m, N = int(rng.integers(2, 7)), int(rng.integers(1, 3)), int(rng.integers(5, 31))
    A = rng.normal(0, 1, (n, n))
    rho = rng.uniform(0.5, 1.15)  # stable and unstable
    A *= rho / max(1e-9, float(np.max(np.abs(np.linalg.eigvals(A)))))
    B = rng.normal(0, 1, (n, m))
    F = rng.normal(0, 1, (n, n))
    W = 10 ** rng.uniform(-5, -2) * np.eye(n)
    Q = np.diag(rng.uniform(0.1, 10, n))
    R = np.diag(rng.uniform(0.1, 10, m))
    lq = dlqr(A, B, Q, R)
    Bx = np.vstack([np.eye(n), -np.eye(n)])
    xmax = rng.uniform(0.5, 3.0, 2 * n)
    Cu = np.vstack([np.eye(m), -np.eye(m)])
    umax = rng.uniform(0.3, 2.0, 2 * m)
    term = rng.random() < 0.5
    kw = dict(Hf=Bx, hf=0.5 * xmax) if term else {}
    data = P4Data(A, B, F, W, Q, R, lq.P, N, Bx, xmax, Cu, umax, stability=bool(rng.random() < 0.5), **kw)
    return data, float(np.min(umax))


def random_accuracy(problems: int, states: int, seed: int, report_every: int = 50) -> None:
    rng = np.random.default_rng(seed)
    done = 0
    stats: dict[str, list[float]] = {"obj": [], "u0": [], "res": []}
    verdicts: dict[tuple[str, str], int] = {}
    bad_infeasible = 0
    t_ref, t_str = [], []
    tight = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "tol_ktratio": 1e-9}
    for _ in range(problems):
        data, ub = random_problem(rng)
        ref, acc, fast = P4Problem(data), P4Problem(data, solver_options=tight), P4Problem(data, solver="structured")
        for _ in range(states):
            x = rng.uniform(-1, 1, data.n) * 0.7 * data.xmax[: data.n]
            p = rng.uniform(0.4, 0.95)
            px, pu = np.full(2 * data.n, p), np.full(2 * data.m, p)
            bound = rng.uniform(0.5, 20.0) * float(x @ data.S @ x) if data.stability else math.inf
            for level in (Level.P3, Level.P3p, Level.P3pp):
                ref.solve(level, x, px, pu, bound)  # compiles the level (not timed)
                t0 = time.perf_counter()
                a = ref.solve(level, x, px, pu, bound)
                t_ref.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                xs = np.linalg.solve(fast.scaled.Tx, x)
                res = fast.structured.solve(level, xs, px, pu, fast.scaled.stability_rhs(xs, bound))
                t_str.append(time.perf_counter() - t0)
                va = "feasible" if a.status is SolverStatus.OPTIMAL else ("infeasible" if a.status is SolverStatus.INFEASIBLE else "other")
                verdicts[(va, res.status)] = verdicts.get((va, res.status), 0) + 1
                if res.status is StructuredStatus.INFEASIBLE and a.feasible:
                    bad_infeasible += 1
                if res.status is StructuredStatus.OPTIMAL:
                    t = acc.solve(level, x, px, pu, bound)
                    if t.status is not SolverStatus.OPTIMAL:
                        continue
                    b = structured_solution(fast.scaled, res, 0.0)
                    stats["obj"].append(abs(b.objective - t.objective) / max(1e-12, abs(t.objective)))
                    stats["u0"].append(float(np.max(np.abs(b.ubar[0] - t.ubar[0]))) / ub)
                    stats["res"].append(res.max_residual)
        done += 1
        if done % report_every == 0 or done == problems:
            _report(done, states, seed, verdicts, bad_infeasible, stats, t_ref, t_str)


def _report(problems: int, states: int, seed: int, verdicts: dict[tuple[str, str], int], bad_infeasible: int,
            stats: dict[str, list[float]], t_ref: list[float], t_str: list[float]) -> None:
    """Print the random-problem summary so far (flushed: a long run reports as it goes)."""
    print(f"random problems: {problems} x {states} states x 3 levels = {sum(verdicts.values())} level solves (seed {seed})")
    for (va, vb), c in sorted(verdicts.items()):
        print(f"  clarabel {va:10s} structured {vb:10s} {c:6d}")
    print(f"  feasible levels the structured solver called infeasible: {bad_infeasible}")
    for k, name in (("obj", "objective rel. error"), ("u0", "first input error / input bound"), ("res", "scaled max residual")):
        v = np.asarray(stats[k])
        if v.size:
            print(f"  {name:34s} median {np.median(v):.1e}  p99 {np.percentile(v, 99):.1e}  max {np.max(v):.1e}  "
                  f"(> 1e-6: {int(np.sum(v > 1e-6))})")
    print(f"  per solve: Clarabel median {np.median(t_ref) * 1e3:.2f} ms, structured {np.median(t_str) * 1e3:.2f} ms, "
          f"ratio {np.median(t_ref) / np.median(t_str):.1f}x", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--problems", type=int, default=500)
    ap.add_argument("--states", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if args.steps:
        closed_loop(args.steps, args.seed)
    if args.problems:
        random_accuracy(args.problems, args.states, args.seed)


if __name__ == "__main__":
    main()
