"""The gap diagnosis's nonlinear segment recurrences: numba against JAX and the numpy reference (issue 17).

    python -m experiments.benchmarks.bench_gap_kernels [--repeat 200] [--segments 12] [--length 100]

What the multiple-shooting fit calls thousands of times per candidate: one batch of ``--segments`` segments of
``--length`` samples on the rig's steps-and-chirp log, through :meth:`ArmGapFamily.simulate_segments`, for

* ``friction`` (stick/slip with a Stribeck curve, the ``stepped_segments`` recurrence, 5 sub-steps/sample):
  numba (:mod:`plants.flexible_arm.gap_kernels`, the default), the ``jax.lax.scan`` it replaced, numpy
  (the reference, ``stepped=True``);
* ``backlash`` two-body (a reflected inertia of 2e-4 kg m^2 behind 0.4 deg, a 90 Hz contact; 4 fork
  sub-steps of 8 shaft micro-steps each per 2 ms sample): numba (sub-steps that stay in the gap or in
  contact by the region's affine map, the default), ``numba_micro`` (every sub-step micro-stepped, the
  kernel before that change) and numpy (the reference, micro-stepped).

The backends are interleaved call by call in one process (the machine drifts), after one warm-up call each
(the numba and JAX compilations); printed: median and p90 per call, the ratio of each to numba, and the
largest difference of the outputs against numpy (relative to their range).
"""

from __future__ import annotations

import argparse
import functools
import math
import statistics
import time
from typing import Any, Callable

import numpy as np


def _cases(segments: int, length: int) -> dict[str, tuple[Any, ...]]:
    from experiments.gap_benchmark import ExperimentConfig, make_experiment
    from plants.flexible_arm.effects import make_effect
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from plants.flexible_arm.gap_log_data import gap_data_from_log

    d = gap_data_from_log(make_experiment("steps_chirp", [make_effect("friction", tau_s=0.03, tau_c=0.015)], 3,
                                          ExperimentConfig()), "sc")
    lib = ArmCandidateLibrary()
    rng = np.random.default_rng(0)
    starts = np.sort(rng.choice(d.K - length, size=segments, replace=False)).astype(np.int64)
    out = {}
    for name, eff, th in (("friction", ("friction",), [0.015, 0.03, 0.004, 0.05, 0.0, 0.0]),  # rigid stick (the JAX scan's)
                          ("backlash", ("backlash",), [math.radians(0.4), math.log10(2e-4), 90.0, 0.3])):
        fam = lib.family(eff)
        th = np.array(th)
        x0 = rng.normal(size=(segments, fam.n_states(th))) * fam.state_scale(th)
        out[name] = (fam, th, d, starts, length, x0)
    return out


def _backends(name: str) -> dict[str, Callable[[Any, ...], Any]]:
    import plants.flexible_arm.gap_family as ge
    from plants.flexible_arm.gap_backlash import two_body_segments

    def numba(fam: Any, th: Any, d: Any, s: Any, L: int, x0: Any) -> Any:
        return fam.simulate_segments(th, d, s, L, x0, return_state=True)

    def numpy(fam: Any, th: Any, d: Any, s: Any, L: int, x0: Any) -> Any:
        return fam.simulate_segments(th, d, s, L, x0, return_state=True, stepped=True)

    def jax(fam: Any, th: Any, d: Any, s: Any, L: int, x0: Any) -> Any:
        ge.HAVE_NUMBA = False  # the JAX scan is the path taken without numba
        try:
            return fam.simulate_segments(th, d, s, L, x0, return_state=True)
        finally:
            ge.HAVE_NUMBA = True

    def numba_micro(fam: Any, th: Any, d: Any, s: Any, L: int, x0: Any) -> Any:
        ge.two_body_segments = functools.partial(two_body_segments, jump=False)
        try:
            return fam.simulate_segments(th, d, s, L, x0, return_state=True)
        finally:
            ge.two_body_segments = two_body_segments

    if name == "friction":
        return {"numba": numba, "jax": jax, "numpy": numpy}
    return {"numba": numba, "numba_micro": numba_micro, "numpy": numpy}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200, help="calls per backend (default: %(default)s)")
    ap.add_argument("--segments", type=int, default=12, help="segments per batch (default: %(default)s)")
    ap.add_argument("--length", type=int, default=100, help="samples per segment (default: %(default)s)")
    a = ap.parse_args(argv)
    for name, args in _cases(a.segments, a.length).items():
        be = _backends(name)
        ref = be["numpy"](*args)
        scale = float(np.ptp(ref[0])) or 1.0
        diffs = {k: float(np.max(np.abs(f(*args)[0] - ref[0]))) / scale for k, f in be.items()}  # warm-up too
        times: dict[str, list[float]] = {k: [] for k in be}
        for _ in range(a.repeat):
            for k, f in be.items():
                t = time.perf_counter()
                f(*args)
                times[k].append(time.perf_counter() - t)
        base = statistics.median(times["numba"])
        print(f"{name}: {a.segments} segments x {a.length} samples, {a.repeat} calls per backend, interleaved")
        for k, ts in times.items():
            med = statistics.median(ts)
            p90 = sorted(ts)[int(0.9 * len(ts))]
            print(f"  {k:11s} median {1e3 * med:8.3f} ms  p90 {1e3 * p90:8.3f} ms  x{med / base:6.1f} numba  "
                  f"max |y - numpy| / range {diffs[k]:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
