"""The LPs of :mod:`smpc.sets` through highspy directly against scipy's ``linprog(method="highs")``.

Both call HiGHS; ours (``smpc.sets.lp.lp_max``) passes the model to one reused ``highspy.Highs``
object, the baseline goes through scipy's wrapper (option validation, sparse conversion,
result packing) at every call. Measured in the same run, on the chapter 6 setting (the
offline-tightened QP SMPC of the shipped ``chapter6`` study: its terminal set, thesis (6.17),
is a maximal positively invariant set with redundancy removal, a few hundred small LPs):

* every LP that one controller build solves, recorded and replayed with each backend
  (interleaved, best of ``--repeats``), with the largest difference of the optimal values;
* the whole controller build (:class:`smpc.tightened.TightenedSMPC`) with each backend.

Run on demand::

    python -m experiments.benchmarks.bench_sets [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from scipy.optimize import linprog

import smpc.sets.lp as sets  # every LP of smpc.sets goes through sets.lp_max


def _lp_max_linprog(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> "sets.LPOutcome":
    """The previous implementation: scipy's linprog wrapper of HiGHS, same options."""
    n = c.shape[0]
    if H.shape[0] == 0:
        if np.allclose(c, 0.0):
            return sets.LPOutcome(sets.LPStatus.OPTIMAL, 0.0, np.zeros(n))
        return sets.LPOutcome(sets.LPStatus.UNBOUNDED, math.inf, None)
    res = linprog(-c, A_ub=H, b_ub=h, bounds=[(None, None)] * n, method="highs", options=sets.HIGHS_OPTIONS)
    if res.status == 0:
        return sets.LPOutcome(sets.LPStatus.OPTIMAL, float(-res.fun), np.asarray(res.x, dtype=float))
    if res.status == 2:
        return sets.LPOutcome(sets.LPStatus.INFEASIBLE, math.nan, None)
    if res.status == 3:
        return sets.LPOutcome(sets.LPStatus.UNBOUNDED, math.inf, None)
    raise sets.LPError(f"linprog (HiGHS) failed: status {res.status}: {res.message}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    from experiments.chapter6 import smpc_qp_controller
    from experiments.studies import get_study
    from smpc.montecarlo.engine import build_plant, resolve_study

    study = get_study("chapter6")
    params = next(c.param_dict() for c in study.controllers if c.kind in ("smpc_sdp", "smpc_sdp_c"))  # the compiled kind since issue 15
    qp = {k: params[k] for k in ("Q", "R", "W", "N", "p_xf") if k in params}
    system = build_plant(study, resolve_study(study).plant_target).system
    ours = sets.lp_max

    recorded: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def recording(c: np.ndarray, H: np.ndarray, h: np.ndarray) -> "sets.LPOutcome":
        recorded.append((np.array(c), np.array(H), np.array(h)))
        return ours(c, H, h)

    sets.lp_max = recording
    try:
        smpc_qp_controller(qp, system, study)
    finally:
        sets.lp_max = ours
    print(f"one controller build solves {len(recorded)} LPs "
          f"(rows {min(H.shape[0] for _, H, _ in recorded)}-{max(H.shape[0] for _, H, _ in recorded)}, "
          f"{recorded[0][1].shape[1]} variables)")
    # replay, interleaved
    best = {"highspy": math.inf, "linprog": math.inf}
    fns = {"highspy": ours, "linprog": _lp_max_linprog}
    dmax = 0.0
    for _ in range(args.repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            outs = [fn(c, H, h) for c, H, h in recorded]
            best[name] = min(best[name], time.perf_counter() - t0)
            if name == "highspy":
                mine = outs
            else:
                for a, b in zip(mine, outs):
                    if a.status != b.status:
                        raise SystemExit(f"status differs: {a.status} vs {b.status}")
                    if a.status == "optimal":
                        dmax = max(dmax, abs(a.value - b.value) / max(1.0, abs(b.value)))
    per = {k: v / len(recorded) * 1e3 for k, v in best.items()}
    print(f"LP replay, best of {args.repeats}: highspy {per['highspy']:.3f} ms/LP, linprog {per['linprog']:.3f} ms/LP, "
          f"ratio {per['linprog'] / per['highspy']:.1f}x; largest relative difference of the optima {dmax:.1e}")
    # whole build
    times: dict[str, list[float]] = {"highspy": [], "linprog": []}
    for _ in range(args.repeats):
        for name, fn in fns.items():
            sets.lp_max = fn
            try:
                t0 = time.perf_counter()
                smpc_qp_controller(qp, system, study)
                times[name].append(time.perf_counter() - t0)
            finally:
                sets.lp_max = ours
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"TightenedSMPC build (chapter 6), median of {args.repeats}: highspy {med['highspy']:.3f} s, "
          f"linprog {med['linprog']:.3f} s, ratio {med['linprog'] / med['highspy']:.1f}x")


if __name__ == "__main__":
    main()
