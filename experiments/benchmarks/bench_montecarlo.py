"""Closed-loop steps per second of the Monte Carlo runners, with ratios against the plain loop of the same run.

Cases (the arm of the shipped studies: one mode, Ts = 0.02 s, torque noise W = 4e-4, 250 steps):

(a) LQR (Q = diag(50,1,1,1), R = 100, |tau| <= 0.214) + steady-state Kalman filter: the plain
    numpy loop (:func:`smpc.montecarlo.simulate_run`, the reference runner) against the JAX batched
    runner (vmap over runs, scan over time, jit once; float64). JAX is timed twice: the batched
    simulation alone (inputs already drawn) and end to end (drawing every run's inputs from its
    seed, as the engine does). Target >= 2e6 steps/s.
(n) nominal MPC (N = 20, DAQP) as a solver-based reference: plain loop against the process pool
    (``workers`` processes, spawn, one compiled controller per worker; start-up included).
(b) the offline-tightened QP SMPC and (c) the SDP SMPC via Algorithm 1: run when a controller
    kind ``--qp-kind`` / ``--sdp-kind`` is registered with :mod:`smpc.montecarlo.registry` (its
    parameters from the ``chapter6`` study when that exists, else ``--qp-params``/``--sdp-params``
    JSON); skipped with a message otherwise. Targets: (b) >= 1e5 steps/s, (c) 100 runs x 250 steps
    in < 15 min.

``--cores N`` pins the process to the first N CPUs (before JAX starts) so the figures are for N
cores. Each timing is repeated ``--repeats`` times; the best and the median are printed (the
machine may be shared).

Run on demand::

    python experiments/benchmarks/bench_montecarlo.py [--cores 2] [--repeats 3] [--jax-runs 8192]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

try:
    import smpc  # noqa: F401
except ImportError:  # run from a checkout without installing the package
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


def _pin(cores: int | None) -> str:
    if cores is None or not hasattr(os, "sched_setaffinity"):
        return f"{os.cpu_count()} CPUs visible, not pinned"
    avail = sorted(os.sched_getaffinity(0))
    use = set(avail[:cores])
    os.sched_setaffinity(0, use)
    return f"pinned to CPUs {sorted(use)} of {len(avail)}"


def _repeat(fn: Callable[[], int], repeats: int) -> tuple[float, float, int]:
    """(best, median) steps/s over ``repeats`` calls; ``fn`` returns the steps it simulated."""
    rates = []
    steps = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        steps = fn()
        rates.append(steps / (time.perf_counter() - t0))
    return max(rates), statistics.median(rates), steps


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cores", type=int, default=2, help="pin to this many CPUs (default: %(default)s; 0: no pinning)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=250, help="steps per run (default: %(default)s, 5 s at 0.02 s)")
    ap.add_argument("--plain-runs", type=int, default=40, help="runs timed in the plain loop")
    ap.add_argument("--jax-runs", type=int, default=8192, help="runs per JAX batch")
    ap.add_argument("--mpc-runs", type=int, default=8, help="runs of the nominal MPC case (0: skip)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--qp-kind", default="smpc_qp", help="controller kind of the offline-tightened QP SMPC")
    ap.add_argument("--sdp-kind", default="smpc_sdp", help="controller kind of the SDP SMPC (Algorithm 1)")
    ap.add_argument("--qp-params", default=None, help="JSON parameters of --qp-kind (default: from the chapter6 study)")
    ap.add_argument("--sdp-params", default=None, help="JSON parameters of --sdp-kind (default: from the chapter6 study)")
    ap.add_argument("--sdp-runs", type=int, default=2, help="runs timed for (c)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args(argv)
    where = _pin(args.cores or None)

    import numpy as np

    import experiments.studies  # noqa: F401  (registers the arm's plant kinds)
    from experiments.studies import get_study, study_names
    from experiments.versions import versions
    from smpc.montecarlo import controller_kinds, run_study
    from smpc.montecarlo.builtins import linear_feedback_of
    from smpc.montecarlo.engine import build_closed_loop, build_plant, resolve_study
    from smpc.montecarlo.jax_runner import batched_linear_loop
    from smpc.montecarlo.loop import run_seed, simulate_run
    from smpc.montecarlo.noise import draw_run_inputs

    import tempfile

    out: dict[str, Any] = {"where": where, "versions": versions(), "steps_per_run": args.steps}
    print(f"bench_montecarlo: {where}; {args.steps} steps per run; best / median of {args.repeats}")

    # ---------------------------------------------------------------- (a) LQR + Kalman
    study = get_study("arm_lqr")
    from dataclasses import replace

    study = replace(study, steps=args.steps)
    res = resolve_study(study)
    model = build_plant(study, res.plant_target)
    loop = build_closed_loop(study, "lqr", model, res.target("lqr"))
    s = model.system
    n, q, p = s.n_states, s.n_disturbances, s.n_outputs

    def plain() -> int:
        for i in range(args.plain_runs):
            seed = run_seed(study.seed, i)
            simulate_run(loop, draw_run_inputs(study, i, seed, n, q, p), seed)
        return args.plain_runs * args.steps

    pb, pm, _ = _repeat(plain, args.repeats)
    print(f"(a) plain numpy loop      : best {pb:11.4g} steps/s, median {pm:11.4g}  ({args.plain_runs} runs)")
    R = args.jax_runs
    ins = [draw_run_inputs(study, i, run_seed(study.seed, i), n, q, p) for i in range(R)]
    X0, W, V = (np.stack([getattr(r, k) for r in ins]) for k in ("x0", "w", "v"))
    law = linear_feedback_of(loop.controller)
    loop.estimator.reset()
    L, xp = np.asarray(loop.estimator.L), loop.estimator.x_hat
    mats = [np.asarray(M) for M in (s.A, s.B, s.C, s.F)]
    t0 = time.perf_counter()
    batched_linear_loop(*mats, law, X0, W, V, ref=loop.reference, L=L, xprior0=xp)
    compile_s = time.perf_counter() - t0

    def jax_only() -> int:
        batched_linear_loop(*mats, law, X0, W, V, ref=loop.reference, L=L, xprior0=xp)
        return R * args.steps

    def jax_e2e() -> int:
        rs = [draw_run_inputs(study, i, run_seed(study.seed, i), n, q, p) for i in range(R)]
        batched_linear_loop(*mats, law, *(np.stack([getattr(r, k) for r in rs]) for k in ("x0", "w", "v")),
                            ref=loop.reference, L=L, xprior0=xp)
        return R * args.steps

    jb, jm, _ = _repeat(jax_only, args.repeats)
    eb, em, _ = _repeat(jax_e2e, args.repeats)
    print(f"(a) JAX batched (sim only): best {jb:11.4g} steps/s, median {jm:11.4g}  ({R} runs; first call incl. "
          f"compile {compile_s:.2f} s)  ratio {jb / pb:8.1f}x  target 2e6: {'met' if jb >= 2e6 else 'NOT met'}")
    print(f"(a) JAX end to end        : best {eb:11.4g} steps/s, median {em:11.4g}  (drawing inputs from seeds)  "
          f"ratio {eb / pb:8.1f}x")
    out["a"] = {"plain_best": pb, "plain_median": pm, "jax_best": jb, "jax_median": jm, "jax_e2e_best": eb,
                "jax_e2e_median": em, "jax_compile_s": compile_s, "ratio_jax_plain": jb / pb,
                "ratio_jax_e2e_plain": eb / pb, "jax_runs": R, "plain_runs": args.plain_runs}

    # ---------------------------------------------------------------- (n) nominal MPC
    if args.mpc_runs:
        ms = replace(get_study("arm_mpc").with_runs(args.mpc_runs), steps=args.steps)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_study(ms, Path(tmp) / "serial", runner="serial", progress=False)
            ts = time.perf_counter() - t0
            t0 = time.perf_counter()
            run_study(ms, Path(tmp) / "pool", runner="process", workers=args.workers, progress=False)
            tp = time.perf_counter() - t0
        steps = args.mpc_runs * args.steps
        print(f"(n) nominal MPC plain loop: {steps / ts:11.4g} steps/s (incl. engine I/O); process pool x{args.workers}: "
              f"{steps / tp:11.4g} steps/s (incl. worker start-up)  ratio {ts / tp:5.2f}x")
        out["mpc"] = {"plain": steps / ts, "pool": steps / tp, "workers": args.workers, "runs": args.mpc_runs}

    # ---------------------------------------------------------------- (b), (c) hooks
    kinds = controller_kinds()
    ch6 = get_study("chapter6") if "chapter6" in study_names() else None
    for tag, kind, pjson, runs in (("b", args.qp_kind, args.qp_params, 20), ("c", args.sdp_kind, args.sdp_params, args.sdp_runs)):
        label = {"b": "offline-tightened QP SMPC", "c": "SDP SMPC (Algorithm 1)"}[tag]
        if kind not in kinds:
            print(f"({tag}) {label}: SKIPPED, controller kind {kind!r} is not registered "
                  f"(registered: {', '.join(sorted(kinds))})")
            out[tag] = {"skipped": f"kind {kind!r} not registered"}
            continue
        base = ch6 or get_study("arm_nominal")
        if pjson is not None:
            params = json.loads(pjson)
        else:
            found = [c for c in (ch6.controllers if ch6 else ()) if c.kind == kind]
            if not found:
                print(f"({tag}) {label}: SKIPPED, no parameters (no chapter6 study with kind {kind!r}; give --{'qp' if tag == 'b' else 'sdp'}-params)")
                out[tag] = {"skipped": "no parameters"}
                continue
            params = found[0].param_dict()
        d = base.to_dict()
        d["controllers"] = [{"name": "smpc", "kind": kind, "params": params}]
        d["runs"] = runs
        d.pop("duration")
        d["steps"] = args.steps
        from smpc.montecarlo import study_from_dict

        st = study_from_dict(d)
        r2 = resolve_study(st)
        m2 = build_plant(st, r2.plant_target)
        lp = build_closed_loop(st, "smpc", m2, r2.target("smpc"))

        def run_plain() -> int:
            for i in range(runs):
                seed = run_seed(st.seed, i)
                simulate_run(lp, draw_run_inputs(st, i, seed, n, q, p), seed)
            return runs * args.steps

        b1, m1, _ = _repeat(run_plain, 1)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_study(st, Path(tmp) / "pool", runner="auto", workers=args.workers, progress=False)
            tp = time.perf_counter() - t0
        rate = runs * args.steps / tp
        print(f"({tag}) {label}: plain loop {b1:11.4g} steps/s; engine (auto runner, {args.workers} workers) "
              f"{rate:11.4g} steps/s  ratio {rate / b1:5.2f}x")
        if tag == "c":
            print(f"    100 runs x 250 steps would take about {25000 / rate / 60:.1f} min (target < 15 min)")
        out[tag] = {"plain": b1, "engine": rate}
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
