"""The independent arm's log generation, compiled inner integration against the pure-Python reference (issue 17).

    python -m experiments.benchmarks.bench_independent_arm [--effects none,friction,backlash,second_mode]
                                                           [--repeat 1] [--fresh-compile]

One log of each shape the independent gap benchmark uses (``pd_steps_up``, ``pd_steps_large``, ``pd_hold_a``,
``pd_hold_b`` at their lengths and ``SUBSTEPS`` of :mod:`experiments.gap_independent`), for each effect of
``--effects`` (its first magnitude; the benchmark's seeds), generated through
:func:`experiments.independent_arm.experiments.make_independent_log` (schedule, PD law, sensors and the
integration: what a benchmark case pays per log) with the simulator's two paths, interleaved in one process:

* ``python``: :func:`experiments.independent_arm.physics._simulate_python` (the reference, the fallback
  without numba, and what every log cost before the kernel);
* ``compiled``: :func:`experiments.independent_arm.physics._simulate_compiled` (:mod:`._kernel`).

Both paths use the remembered arm modes, so the ratio is the integration's; the one-off costs are printed
apart: the kernel's first call (a compilation with ``--fresh-compile``, which points numba's cache at an
empty folder; otherwise normally a load from the on-disk cache) and one root scan of the modes (paid once per
distinct arm in a process). Printed per log: the seconds of each path, their ratio and the largest
difference of the logs (the compiled log must equal the reference's).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--effects", default="none,friction,backlash,second_mode",
                    help="comma-separated effect ids of experiments.gap_independent ('none': no effect)")
    ap.add_argument("--repeat", type=int, default=1, help="interleaved repetitions per log (median printed)")
    ap.add_argument("--fresh-compile", action="store_true", help="compile the kernel afresh (empty numba cache)")
    return ap


def _first_call_s() -> float:
    """Seconds of the kernel's first call (compilation or cache load) on a one-sample run."""
    from experiments.independent_arm import physics

    t0 = time.perf_counter()
    physics._simulate_compiled(physics.Truth(), 0.005, 1, lambda k, a, b: 0.0, lambda a, b: (a, b), 1)
    return time.perf_counter() - t0


def _modes_scan_s() -> float:
    """Seconds of one root scan of the arm's modes (what the memo saves per repeated arm)."""
    from experiments.independent_arm.beam import arm_constants, pinned_modes

    t0 = time.perf_counter()
    pinned_modes(arm_constants(), 1)
    return time.perf_counter() - t0


def _one_log(sim, shape: str, effect: str, seed: int) -> tuple[float, tuple]:  # noqa: ANN001
    """Seconds and (u, theta, w) of one log generated with the simulator ``sim``."""
    from experiments import gap_independent as gi
    from experiments.independent_arm import experiments as ie

    params = {} if effect == "none" else gi.INDEPENDENT_MAGNITUDES[effect][0]
    truth = gi.independent_truth(None if effect == "none" else effect, params)
    pd = ie.PDConfig(duration_s=gi.DURATIONS_S[shape], substeps=gi.SUBSTEPS)
    orig = ie.simulate_truth
    ie.simulate_truth = sim
    try:
        t0 = time.perf_counter()
        log = ie.make_independent_log(shape, truth, seed, pd)
        dt = time.perf_counter() - t0
    finally:
        ie.simulate_truth = orig
    return dt, (log.u, log.theta, log.w_tip)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.fresh_compile:
        os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="bench_indep_numba_")
    import numpy as np

    from experiments import gap_independent as gi
    from experiments.independent_arm import physics

    if not physics.HAVE_NUMBA:
        print("numba is not installed: nothing to compare")
        return 1
    print(f"kernel first call: {_first_call_s():.2f} s ({'compiled afresh' if args.fresh_compile else 'compile or cache load'})")
    print(f"modes root scan: {_modes_scan_s():.3f} s per distinct arm (remembered afterwards)")
    shapes = gi.TRAIN_SHAPES + gi.TEST_SHAPES
    tot = {"python": 0.0, "compiled": 0.0}
    print(f"{'effect':<12} {'shape':<15} {'python s':>9} {'compiled s':>11} {'ratio':>7} {'max |diff|':>11}")
    for effect in args.effects.split(","):
        for i, shape in enumerate(shapes):
            seed = 7001 + 100 * i
            times: dict[str, list[float]] = {"python": [], "compiled": []}
            for _ in range(args.repeat):
                for name, sim in (("python", physics._simulate_python), ("compiled", physics._simulate_compiled)):
                    dt, out = _one_log(sim, shape, effect, seed)
                    times[name].append(dt)
                    if name == "python":
                        ref = out
                    else:
                        diff = max(float(np.max(np.abs(a - b))) for a, b in zip(out, ref))
            tp, tc = statistics.median(times["python"]), statistics.median(times["compiled"])
            tot["python"] += tp
            tot["compiled"] += tc
            print(f"{effect:<12} {shape:<15} {tp:9.3f} {tc:11.4f} {tp / tc:7.1f} {diff:11.1e}")
    print(f"total: python {tot['python']:.2f} s, compiled {tot['compiled']:.3f} s, ratio {tot['python'] / tot['compiled']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
