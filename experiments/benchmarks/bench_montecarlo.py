"""Closed-loop steps per second of the Monte Carlo runners, with ratios against the plain loop of the same run.

Cases (the arm of the shipped studies: one mode, Ts = 0.02 s, torque noise W = 4e-4, 250 steps):

(a) LQR (Q = diag(50,1,1,1), R = 100, |tau| <= 0.214) + steady-state Kalman filter: the plain
    numpy loop (:func:`smpc.montecarlo.simulate_run`, the reference runner) against the JAX batched
    runner (vmap over runs, scan over time, jit once; float64). JAX is timed twice: the batched
    simulation alone (inputs already drawn, one batch of ``--jax-runs``) and end to end as the
    engine's JAX runner computes (batches of ``jax_chunk(runs)``, every run's inputs drawn from its
    seed while the previous batch computes; without the store's file writes). Target >= 2e6 steps/s.
(n) nominal MPC (N = 20, DAQP) as a solver-based reference: plain loop against the process pool
    (``workers`` processes, spawn, one compiled controller per worker; start-up included).
(b) the offline-tightened QP SMPC (chapter 6 weights, probabilities and noise): the plain loop
    with the Python controller and DAQP (baseline), the plain loop with the compiled C ladder
    (``smpc_qp_c``, one ctypes call per step), and the engine's ``batch`` runner (one C call per time
    step for a group of runs) with 1 and ``--workers`` workers, end to end (the C ladder releases the
    GIL, so the workers are threads of one process, each with its own copy of the library). Target
    >= 1e5 steps/s.
(c) the SDP SMPC via Algorithm 1: the plain loop against the process pool, timed on ``workers`` and
    ``3 workers`` runs to separate its start-up from its time per run. Target: 100 runs x 250 steps in
    < 15 min (projected: start-up + 100 runs; ``smpc mc run chapter6 --runs 100 --workers 2`` is the
    real thing).
    Parameters come from the ``chapter6`` study unless ``--qp-params`` / ``--sdp-params`` (JSON) are
    given; a case whose controller kind is not registered is skipped with a message.

``--cores N`` pins the process to the first N CPUs (before JAX starts) so the figures are for N
cores. Each timing is repeated ``--repeats`` times; the best and the median are printed (the
machine may be shared).

Run on demand::

    python -m experiments.benchmarks.bench_montecarlo [--cores 2] [--repeats 3] [--jax-runs 8192]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable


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


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cores", type=int, default=2, help="pin to this many CPUs (default: %(default)s; 0: no pinning)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=250, help="steps per run (default: %(default)s, 5 s at 0.02 s)")
    ap.add_argument("--plain-runs", type=int, default=40, help="runs timed in the plain loop")
    ap.add_argument("--jax-runs", type=int, default=8192, help="runs per JAX batch")
    ap.add_argument("--mpc-runs", type=int, default=8, help="runs of the nominal MPC case (0: skip)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--qp-kind", default="smpc_qp", help="controller kind of the offline-tightened QP SMPC (Python)")
    ap.add_argument("--qp-c-kind", default="smpc_qp_c", help="the same controller through the compiled C ladder")
    ap.add_argument("--qp-runs", type=int, default=2048, help="runs of the batch-runner timings of (b)")
    ap.add_argument("--sdp-kind", default="smpc_sdp", help="controller kind of the SDP SMPC (Algorithm 1)")
    ap.add_argument("--qp-params", default=None, help="JSON parameters of --qp-kind (default: from the chapter6 study)")
    ap.add_argument("--sdp-params", default=None, help="JSON parameters of --sdp-kind (default: from the chapter6 study)")
    ap.add_argument("--sdp-runs", type=int, default=2, help="runs timed for (c)")
    ap.add_argument("--json", default=None, metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--cases", default="a,n,b,c", help="comma-separated subset of a,n,b,c (default: all)")
    return ap


@dataclass(frozen=True)
class _Bench:
    """What the cases share: the options, the chapter 6 study (None when not shipped) and the arm's sizes."""

    args: argparse.Namespace
    ch6: Any
    n: int
    q: int
    p: int

    def study_for(self, kind: str, params: dict[str, Any], runs: int) -> Any:
        """The chapter 6 study (else arm_nominal) with the one controller ``kind`` and ``runs`` runs."""
        from experiments.studies import get_study
        from smpc.montecarlo import study_from_dict

        d = (self.ch6 or get_study("arm_nominal")).to_dict()
        d["controllers"] = [{"name": "smpc", "kind": kind, "params": params}]
        d["runs"] = runs
        d.pop("duration")
        d["steps"] = self.args.steps
        return study_from_dict(d)

    def plain_rate(self, st: Any, runs: int) -> float:
        """Steps/s of the plain loop over ``runs`` runs of ``st`` (one timing)."""
        from smpc.montecarlo.engine import build_closed_loop, build_plant, resolve_study
        from smpc.montecarlo.loop import run_seed, simulate_run
        from smpc.montecarlo.noise import draw_run_inputs

        r2 = resolve_study(st)
        lp = build_closed_loop(st, "smpc", build_plant(st, r2.plant_target), r2.target("smpc"))

        def run_plain() -> int:
            for i in range(runs):
                seed = run_seed(st.seed, i)
                simulate_run(lp, draw_run_inputs(st, i, seed, self.n, self.q, self.p), seed)
            return runs * self.args.steps

        return _repeat(run_plain, 1)[0]

    def engine_rate(self, st: Any, runs: int, **kw: Any) -> float:
        """Steps/s of ``run_study`` end to end (store in a temporary directory)."""
        from smpc.montecarlo import run_study

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_study(st, Path(tmp) / "s", progress=False, **kw)
            return runs * self.args.steps / (time.perf_counter() - t0)


def _case_a(args: argparse.Namespace, study: Any, res: Any, loop: Any, model: Any) -> dict[str, Any]:
    """(a) LQR + Kalman: the plain numpy loop against the JAX batched simulation and the engine's JAX runner."""
    import numpy as np

    from smpc.montecarlo.builtins import linear_feedback_of
    from smpc.montecarlo.runners.jax import jax_batches, jax_chunk
    from smpc.montecarlo.tasks import padded_inputs
    from smpc.montecarlo.jax_runner import batched_linear_loop
    from smpc.montecarlo.loop import run_seed, simulate_run
    from smpc.montecarlo.noise import draw_run_inputs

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

    chunk = jax_chunk(R)
    # compile for the engine's batch size outside the clock, as the first call above
    batched_linear_loop(*mats, law, *padded_inputs(study, 0, [0], chunk, n, q, p), ref=loop.reference, L=L,
                        xprior0=xp)

    def jax_e2e() -> int:
        # the engine's JAX runner (its pipelined batches of jax_chunk(R) runs, each batch's inputs drawn
        # from the runs' seeds while the previous batch computes) without its store
        for _ in jax_batches(res, loop, list(range(R)), chunk):
            pass
        return R * args.steps

    jb, jm, _ = _repeat(jax_only, args.repeats)
    eb, em, _ = _repeat(jax_e2e, args.repeats)
    print(f"(a) JAX batched (sim only): best {jb:11.4g} steps/s, median {jm:11.4g}  ({R} runs; first call incl. "
          f"compile {compile_s:.2f} s)  ratio {jb / pb:8.1f}x  target 2e6: {'met' if jb >= 2e6 else 'NOT met'}")
    print(f"(a) JAX end to end        : best {eb:11.4g} steps/s, median {em:11.4g}  (drawing inputs from seeds, "
          f"batches of {chunk}, pipelined as in the engine; no store)  ratio {eb / pb:8.1f}x  "
          f"target 2e6: {'met' if eb >= 2e6 else 'NOT met'}")
    return {"plain_best": pb, "plain_median": pm, "jax_best": jb, "jax_median": jm, "jax_e2e_best": eb,
            "jax_e2e_median": em, "jax_e2e_chunk": chunk, "jax_compile_s": compile_s, "ratio_jax_plain": jb / pb,
            "ratio_jax_e2e_plain": eb / pb, "jax_runs": R, "plain_runs": args.plain_runs}


def _case_n(args: argparse.Namespace) -> dict[str, Any]:
    """(n) nominal MPC: the plain loop against the process pool, both through the engine."""
    from experiments.studies import get_study
    from smpc.montecarlo import run_study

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
    return {"plain": steps / ts, "pool": steps / tp, "workers": args.workers, "runs": args.mpc_runs}


def _case_b(b: _Bench, qp_params: dict[str, Any]) -> dict[str, Any]:
    """(b) the offline-tightened QP SMPC: Python + DAQP, the compiled C ladder per step, the batch runner."""
    import numpy as np

    from smpc.montecarlo.batch import batched_policy_loop
    from smpc.montecarlo.engine import build_closed_loop, build_plant, resolve_study
    from smpc.montecarlo.loop import run_seed
    from smpc.montecarlo.noise import draw_run_inputs

    args = b.args
    rb = args.qp_runs
    base = b.plain_rate(b.study_for(args.qp_kind, {**qp_params, "backend": "daqp"}, 20), 20)
    st_c = b.study_for(args.qp_c_kind, qp_params, rb)
    b.engine_rate(b.study_for(args.qp_c_kind, qp_params, 2), 2, runner="serial")  # compile the bundle once (cached)
    c_plain = b.plain_rate(b.study_for(args.qp_c_kind, qp_params, 20), 20)
    # the batched loop alone (inputs drawn, controller built): what the runner does per group
    r3 = resolve_study(st_c)
    m3 = build_plant(st_c, r3.plant_target)
    l3 = build_closed_loop(st_c, "smpc", m3, r3.target("smpc"))
    ins3 = [draw_run_inputs(st_c, i, run_seed(st_c.seed, i), b.n, b.q, b.p) for i in range(256)]
    X3, W3, V3 = (np.stack([getattr(r, k) for r in ins3]) for k in ("x0", "w", "v"))
    s3 = m3.system

    def loop_only() -> int:
        batched_policy_loop(s3.A, s3.B, s3.C, s3.F, l3.controller, X3, W3, V3, feedback=l3.feedback)
        return 256 * args.steps

    lb, lm, _ = _repeat(loop_only, args.repeats)
    b_one = b.engine_rate(st_c, rb, runner="batch", workers=1)
    b_pool = b.engine_rate(st_c, rb, runner="batch", workers=args.workers)
    print(f"(b) offline-tightened QP SMPC, plain Python loop + DAQP : {base:11.4g} steps/s (baseline)")
    print(f"(b) plain loop, compiled C ladder per step (ctypes)     : {c_plain:11.4g} steps/s  ratio {c_plain / base:6.1f}x")
    print(f"(b) batched loop alone (256 runs, warm-started C ladder), 1 process: best {lb:11.4g}, median "
          f"{lm:11.4g} steps/s  ratio {lb / base:6.1f}x")
    print(f"(b) batch runner (one C call per step of a group), engine end to end, 1 process, {rb} runs: "
          f"{b_one:11.4g} steps/s  ratio {b_one / base:6.1f}x")
    print(f"(b) batch runner, {args.workers} workers (threads, one library copy each; engine end to end, incl. "
          f"start-up and store): "
          f"{b_pool:11.4g} steps/s  ratio {b_pool / base:6.1f}x  target 1e5: {'met' if b_pool >= 1e5 else 'NOT met'}")
    return {"plain_daqp": base, "plain_compiled": c_plain, "loop_only_best": lb, "loop_only_median": lm,
            "batch_1": b_one, "batch_pool": b_pool,
            "workers": args.workers, "runs": rb, "ratio_batch_pool_plain": b_pool / base}


def _case_c(b: _Bench, sp: dict[str, Any]) -> dict[str, Any]:
    """(c) the SDP SMPC via Algorithm 1: the plain loop against the process pool (start-up separated)."""
    args = b.args
    rc = args.sdp_runs
    c1 = b.plain_rate(b.study_for(args.sdp_kind, sp, rc), rc)
    # the pool twice (w and 3w runs): its start-up (spawn, imports, one cvxpy compilation per worker
    # and level) and its time per run, so that the 100-run projection counts the start-up once
    w = max(1, args.workers)
    r1, r2 = w, 3 * w
    t1 = r1 * args.steps / b.engine_rate(b.study_for(args.sdp_kind, sp, r1), r1, runner="process", workers=w)
    t2 = r2 * args.steps / b.engine_rate(b.study_for(args.sdp_kind, sp, r2), r2, runner="process", workers=w)
    per_run = max(1e-9, (t2 - t1) / (r2 - r1))
    start = max(0.0, t1 - r1 * per_run)
    cp_ = args.steps / per_run
    proj = start + 100 * per_run
    print(f"(c) SDP SMPC (Algorithm 1): plain loop {c1:11.4g} steps/s; process pool x{w} {cp_:11.4g} steps/s "
          f"once started (start-up {start:.1f} s; {r1} and {r2} runs: {t1:.1f} s, {t2:.1f} s)  ratio {cp_ / c1:5.2f}x")
    print(f"    100 runs x {args.steps} steps: about {proj / 60:.1f} min (start-up + 100 runs; target < 15 min: "
          f"{'met' if proj < 900 else 'NOT met'})")
    return {"plain": c1, "engine": cp_, "startup_s": start, "projected_100_runs_s": proj, "workers": w,
            "runs": rc, "pool_runs": [r1, r2], "pool_s": [t1, t2]}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    cases = {c.strip() for c in args.cases.split(",")}
    where = _pin(args.cores or None)

    import experiments.studies  # noqa: F401  (registers the arm's plant kinds)
    from experiments.studies import get_study, study_names
    from experiments.versions import versions
    from smpc.montecarlo import controller_kinds
    from smpc.montecarlo.engine import build_closed_loop, build_plant, resolve_study

    out: dict[str, Any] = {"where": where, "versions": versions(), "steps_per_run": args.steps}
    print(f"bench_montecarlo: {where}; {args.steps} steps per run; best / median of {args.repeats}")
    study = replace(get_study("arm_lqr"), steps=args.steps)
    res = resolve_study(study)
    model = build_plant(study, res.plant_target)
    loop = build_closed_loop(study, "lqr", model, res.target("lqr"))
    s = model.system
    if "a" in cases:
        out["a"] = _case_a(args, study, res, loop, model)
    if args.mpc_runs and "n" in cases:
        out["mpc"] = _case_n(args)
    kinds = controller_kinds()
    ch6 = get_study("chapter6") if "chapter6" in study_names() else None
    bench = _Bench(args, ch6, s.n_states, s.n_disturbances, s.n_outputs)
    sdp_params = next((c.param_dict() for c in (ch6.controllers if ch6 else ()) if c.kind == "smpc_sdp"), None)
    # (b): the offline-tightened QP SMPC with the chapter 6 weights, probabilities and noise
    qp_params = json.loads(args.qp_params) if args.qp_params else (
        {k: sdp_params[k] for k in ("Q", "R", "W", "N", "p_xf") if k in sdp_params} if sdp_params else None)
    if "b" not in cases:
        pass
    elif args.qp_kind not in kinds or args.qp_c_kind not in kinds or qp_params is None:
        print(f"(b) offline-tightened QP SMPC: SKIPPED (kinds {args.qp_kind!r}/{args.qp_c_kind!r} registered: "
              f"{args.qp_kind in kinds}/{args.qp_c_kind in kinds}; parameters: {qp_params is not None})")
        out["b"] = {"skipped": "kind or parameters missing"}
    else:
        out["b"] = _case_b(bench, qp_params)
    # (c): the SDP SMPC via Algorithm 1
    sp = json.loads(args.sdp_params) if args.sdp_params else sdp_params
    if "c" not in cases:
        pass
    elif args.sdp_kind not in kinds or sp is None:
        print(f"(c) SDP SMPC (Algorithm 1): SKIPPED (kind {args.sdp_kind!r} registered: {args.sdp_kind in kinds}; "
              f"parameters: {sp is not None})")
        out["c"] = {"skipped": "kind or parameters missing"}
    else:
        out["c"] = _case_c(bench, sp)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
