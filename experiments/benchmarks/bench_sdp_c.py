"""Algorithm 1 on the C structured solver against the Python structured solver and Clarabel (run on demand).

    python -m experiments.benchmarks.bench_sdp_c [--steps 300] [--seeds 0] [--repeat 5] [--no-clarabel]
                                                 [--baseline SDP_BENCH] [--rounds 8]

The chapter 6 manoeuvre (:class:`experiments.chapter6.Chapter6Config`) with seeded noise, driven by the
Python structured controller (``StochasticMPC(solver="structured")``, the default). At every state, in an
order that rotates per step, three controllers take an Algorithm 1 step, each with its own stability
memory and warm starts: the Python structured one, the Clarabel one (``solver="CLARABEL"``) and the C
one through ctypes (:class:`rt.sdp_binding.CStructuredSDP`; the clock brackets the ctypes call alone).
Then the C timing harness (``rt/templates/sdp_bench.c``, compiled with the bundle's flags) steps the
same states natively ``--repeat`` times (the memory and warm starts reset before each pass), timing
each ``smpc_sdp_ctrl_step`` call by the wall clock and by the thread's CPU clock (on a loaded machine the
wall clock also counts the preemptions: the CPU clock is what the step computes).

``--baseline`` names another build's harness of the same problem (``sdp_bench`` of a bundle generated
at an earlier commit, e.g. before a change to the C sources): it and this build's harness step the same
states ``--rounds`` times in alternation (two passes each, the first dropped), and the ratio of the
medians of their thread CPU times per pass is printed, with whether their outputs (exit codes,
counts, u to the last bit) are identical.

Printed: median / p99 / max per Algorithm 1 step for every path, the ratios of the medians against
the C path measured in the same run, and the exit codes of C against each Python path (identical
share, the differing steps with both logs).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from experiments.chapter6 import Chapter6Config, chapter6_constraints
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters
from rt.binding import CFLAGS, BuildError, c_compiler
from rt.codegen import TEMPLATE_DIR
from rt.sdp_binding import CStructuredSDP
from rt.sdp_codegen import LEVELS, SDP_SOURCES, compile_sdp_shared, generate_sdp_bundle
from smpc.stochastic import SMPCConfig, StochasticMPC

CODE_LEVELS = {i: lv.name for i, lv in enumerate(LEVELS)}


def _controller(cfg: Chapter6Config, sysd, solver: str) -> StochasticMPC:  # noqa: ANN001
    return StochasticMPC(sysd, [[cfg.W]], np.diag(cfg.Qdiag), [[cfg.R]], chapter6_constraints(cfg),
                         SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf, solver=solver))


def _stats(ts_s: list[float] | np.ndarray) -> str:
    a = np.asarray(ts_s) * 1e3
    return f"median {np.median(a):8.3f}  p99 {np.percentile(a, 99):8.3f}  max {np.max(a):8.3f} ms  (n = {a.size})"


def build_native(bundle: Path) -> Path:
    """The timing harness ``sdp_bench`` of the bundle (same flags as the library)."""
    exe = bundle / "sdp_bench"
    src = bundle / "sdp_bench.c"
    src.write_text((TEMPLATE_DIR / "sdp_bench.c").read_text())
    cmd = [c_compiler(), *CFLAGS, "-o", str(exe), str(src), *[str(bundle / s) for s in SDP_SOURCES], "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or proc.stderr.strip():
        raise BuildError(f"compilation of sdp_bench failed:\n{proc.stderr}")
    return exe


def run_native(exe: Path, states: np.ndarray, repeat: int, work: Path) -> np.ndarray:
    """Rows ``(pass, step, exit, solves, unknown, iterations, wall_ns, cpu_ns, u...)`` of the harness."""
    f = work / "states.txt"
    f.write_text("\n".join(" ".join(repr(float(v)) for v in x) for x in states) + "\n")
    out = subprocess.run([str(exe), str(f), str(repeat)], capture_output=True, text=True, check=True).stdout
    return np.array([[float(v) for v in line.split()] for line in out.splitlines()])


def compare_native(exe: Path, baseline: Path, states: np.ndarray, rounds: int, work: Path) -> None:
    """This build's harness against ``baseline`` on the same states, interleaved (module notes)."""
    cpu: dict[str, list[float]] = {"this": [], "baseline": []}
    same = True
    for r in range(rounds):
        order = [("this", exe), ("baseline", baseline)]
        outs = {}
        for name, path in (order if r % 2 == 0 else order[::-1]):
            rows = run_native(path, states, 2, work)
            cpu[name].append(float(rows[rows[:, 0] == 1][:, 7].sum()))
            outs[name] = np.delete(rows, [6, 7], axis=1)
        same = same and bool(np.array_equal(outs["this"], outs["baseline"]))
    m, b = np.median(cpu["this"]), np.median(cpu["baseline"])
    print(f"\n  native harness vs baseline ({baseline}), {rounds} interleaved rounds: thread CPU per pass "
          f"{m / 1e6:.2f} ms vs {b / 1e6:.2f} ms (medians), ratio {m / b:.3f}; outputs identical: {same}")


def closed_loop(steps: int, seed: int, repeat: int, clarabel: bool, work: Path, baseline: Path | None = None,
                rounds: int = 8) -> None:
    cfg = Chapter6Config()
    sysd = ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)
    py = _controller(cfg, sysd, "structured")
    ref = _controller(cfg, sysd, "CLARABEL") if clarabel else None
    t0 = time.perf_counter()
    bundle = generate_sdp_bundle(py.problem.primary, work / f"bundle{seed}", py)
    cc = CStructuredSDP(compile_sdp_shared(bundle))
    exe = build_native(bundle)
    print(f"bundle generated and compiled in {time.perf_counter() - t0:.1f} s ({bundle})")
    x0 = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    for c in (py, ref):  # compile (numba, cvxpy) outside the timing
        if c is not None:
            c.step(x0)
            c.reset()
    cc.step(x0)
    cc.reset()
    cc.reset_warm()
    rng = np.random.default_rng(seed)
    x = x0.copy()
    t = {"python": [], "clarabel": [], "ctypes": [], "c_inside": []}
    codes: dict[str, list[int]] = {"python": [], "clarabel": [], "c": []}
    logs: dict[str, list] = {"python": [], "clarabel": [], "c": []}
    states = []
    du = {"python": 0.0, "clarabel": 0.0}
    for k in range(steps):
        states.append(x.copy())
        order = [("python", py), ("clarabel", ref), ("c", cc)]
        order = order[k % 3:] + order[:k % 3]
        outs = {}
        for name, c in order:
            if c is None:
                continue
            if name == "c":
                b, dt = cc.step_timed(x)
                t["ctypes"].append(dt)
                t["c_inside"].append(b.solve_s)
                outs["c"] = b
                codes["c"].append(b.exit_code)
                logs["c"].append([(CODE_LEVELS.get(lv, lv), round(p, 3), s) for lv, s, p in b.log])
            else:
                s0 = time.perf_counter()
                a = c.step(x)
                t[name].append(time.perf_counter() - s0)
                outs[name] = a
                codes[name].append(a.exit_code)
                logs[name].append(a.info["log"])
        for name in ("python", "clarabel"):
            if name in outs and outs[name].exit_code == outs["c"].exit_code:
                du[name] = max(du[name], float(np.max(np.abs(outs[name].u - outs["c"].u))))
        u = outs["python"].u
        x = sysd.A @ x + sysd.B[:, 0] * u[0] + sysd.F[:, 0] * rng.normal(0, math.sqrt(cfg.W))
    nat = run_native(exe, np.array(states), repeat, work)
    keep = nat[nat[:, 0] >= (1 if repeat > 1 else 0)]  # the first pass warms the caches
    print(f"\nchapter 6 closed loop, {steps} steps (seed {seed}); per Algorithm 1 step:")
    print(f"  C native, thread CPU  {_stats(keep[:, 7] / 1e9)}   ({repeat} passes, first dropped)")
    print(f"  C native, wall        {_stats(keep[:, 6] / 1e9)}")
    print(f"  C inside ctypes call  {_stats(t['c_inside'])}   (CLOCK_MONOTONIC inside smpc_sdp_ctrl_step)")
    print(f"  C through ctypes      {_stats(t['ctypes'])}")
    print(f"  Python structured     {_stats(t['python'])}")
    if ref is not None:
        print(f"  Python Clarabel       {_stats(t['clarabel'])}")
    mc = float(np.median(t["ctypes"]))
    ratios = f"Python structured {np.median(t['python']) / mc:.0f}x"
    if ref is not None:
        ratios += f", Clarabel {np.median(t['clarabel']) / mc:.0f}x"
    print(f"  medians over C through ctypes (same run): {ratios}")
    native_codes = nat[nat[:, 0] == 0][:, 2].astype(int)
    print(f"  native harness exit codes equal the ctypes run's: {bool(np.array_equal(native_codes, codes['c']))}")
    print(f"  exit codes of C: {dict(zip(*np.unique(codes['c'], return_counts=True)))}")
    for name in ("python", "clarabel"):
        if not codes[name]:
            continue
        diff = [k for k in range(steps) if codes[name][k] != codes["c"][k]]
        print(f"  C vs {name}: identical exit code on {steps - len(diff)}/{steps} steps "
              f"({100 * (steps - len(diff)) / steps:.1f} %), max |du| where equal {du[name]:.2e} N m")
        for k in diff:
            print(f"    step {k}: {name} {codes[name][k]} {logs[name][k]}\n            C {codes['c'][k]} {logs['c'][k]}")
    if baseline is not None:
        compare_native(exe, baseline, np.array(states), rounds, work)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-clarabel", action="store_true")
    ap.add_argument("--baseline", type=Path, default=None, help="another build's sdp_bench of the same problem")
    ap.add_argument("--rounds", type=int, default=8, help="interleaved rounds against --baseline")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory(prefix="bench_sdp_c_") as tmp:
        for seed in args.seeds:
            closed_loop(args.steps, seed, args.repeat, not args.no_clarabel, Path(tmp), args.baseline, args.rounds)


if __name__ == "__main__":
    main()
