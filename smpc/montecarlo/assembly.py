"""Assembly of a finished study: every stored run read in index order into ``results.npz`` and
``timings.npz``, and the summary (violation estimates per step and overall, metrics, exit codes, faults)."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from smpc.metrics import settling_times
from smpc.montecarlo.config import Study
from smpc.montecarlo.loop import STATUS_NAMES, ClosedLoop, run_seed
from smpc.montecarlo.registry import PlantModel
from smpc.montecarlo.stats import bootstrap_mean, distribution_summary, estimate_violation, exit_code_histogram
from smpc.montecarlo.store import StudyStore, write_npz

if TYPE_CHECKING:
    from smpc.montecarlo.resolved import ResolvedStudy


def _signal(c: Any, x: NDArray[np.float64], u: NDArray[np.float64], yt: NDArray[np.float64]) -> NDArray[np.float64]:
    """(R, K) values of a constraint's signal at the steps k = 0..K-1."""
    if c.signal == "state":
        return x[:, 1:, c.index]
    if c.signal == "input":
        return u[:, :, c.index]
    return yt[:, 1:, c.index]


def _settling(study: Study, x: NDArray[np.float64], valid: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(R,) settling times [s] of the valid runs' settling signal (:func:`smpc.metrics.settling_times`)."""
    ms = study.metrics
    idx = ms.settling_index
    target = 0.0 if study.reference is None else float(study.reference[idx])
    t = study.Ts * np.arange(study.steps + 1)
    out = np.full(x.shape[0], np.nan)
    if np.any(valid):
        out[valid] = settling_times(t, x[valid, :, idx], target, band=ms.settling_band)
    return out


def _fault_counts(stack: dict[str, NDArray[Any]], failed: NDArray[np.bool_]) -> dict[str, int]:
    """Per controller: runs finished / failed, and the solver errors and retries of all steps."""
    R = int(failed.size)
    errs = stack.get("solver_errors")
    retr = stack.get("retries")
    return {"runs_finished": int(R - failed.sum()), "runs_failed": int(failed.sum()),
            "solver_errors": 0 if errs is None else int(errs.sum()),
            "steps_with_solver_errors": 0 if errs is None else int(np.sum(errs > 0)),
            "retries": 0 if retr is None else int(retr.sum())}


def _header_arrays(resolved: ResolvedStudy, model: PlantModel, *, versions: dict[str, str],
                   backends: dict[str, str]) -> dict[str, Any]:
    """The members of ``results.npz`` that describe the study: configuration, versions, seeds, names, ``t``."""
    study = resolved.study
    R, K = study.runs, study.steps
    seeds = [run_seed(study.seed, i) for i in range(R)]
    return {
        "config_json": np.array(json.dumps({"study": study.to_dict(), "plant_target": resolved.plant_target,
                                            "controller_targets": dict(resolved.controller_targets),
                                            "plant_info": model.info, "backends": backends},
                                           sort_keys=True, default=str)),
        "versions_json": np.array(json.dumps(versions, sort_keys=True)),
        "seed": np.array(study.seed, dtype=np.uint64) if study.seed >= 2**63 else np.array(study.seed, dtype=np.int64),
        "seed_spawn_key": np.arange(R, dtype=np.int64),
        "seed_state": np.stack([s.generate_state(4) for s in seeds]) if R else np.zeros((0, 4), np.uint32),
        "controllers": np.array([c.name for c in study.controllers]),
        "constraints": np.array([c.name for c in study.constraints], dtype=str),
        "status_names": np.array(STATUS_NAMES),
        "t": study.Ts * np.arange(K + 1),
    }


def _violation_arrays(study: Study, name: str, x: NDArray[np.float64], u: NDArray[np.float64],
                      yt: NDArray[np.float64], valid: NDArray[np.bool_],
                      confidence: float) -> tuple[dict[str, NDArray[Any]], NDArray[np.float64],
                                                  list[dict[str, Any]], list[dict[str, Any]]]:
    """One controller's constraint violations: the ``results.npz`` arrays (``violated`` (R, C, K), per-step
    counts and Clopper-Pearson intervals, overall counts), ``peak`` (R, C) max |signal|, the overall
    estimates and the per-step estimates (constraint by constraint, steps in order)."""
    R, K, C = x.shape[0], study.steps, len(study.constraints)
    nv = int(valid.sum())
    violated = np.zeros((R, C, K), dtype=bool)
    peak = np.full((R, C), np.nan)
    for j, c in enumerate(study.constraints):
        sig = _signal(c, x, u, yt)
        with np.errstate(invalid="ignore"):
            violated[:, j, :] = ((sig < c.lower - c.tol) | (sig > c.upper + c.tol)) & valid[:, None]
            peak[valid, j] = np.max(np.abs(sig[valid]), axis=1) if nv else np.nan
    kstep = violated.sum(axis=0)  # (C, K)
    ph = np.full((C, K), np.nan)
    lo = np.full((C, K), np.nan)
    hi = np.full((C, K), np.nan)
    ov = violated.any(axis=2).sum(axis=0)  # (C,)
    ovci = np.full((C, 2), np.nan)
    overall: list[dict[str, Any]] = []
    per_step: list[dict[str, Any]] = []
    for j, c in enumerate(study.constraints):
        e = estimate_violation(name, c.name, c.p, int(ov[j]), nv, confidence=confidence)
        overall.append(e.to_dict())
        ovci[j] = (e.ci_low, e.ci_high)
        for s in range(K):
            es = estimate_violation(name, c.name, c.p, int(kstep[j, s]), nv, step=s, confidence=confidence)
            ph[j, s], lo[j, s], hi[j, s] = es.p_hat, es.ci_low, es.ci_high
            d = es.to_dict()
            d["t_s"] = (s + 1) * study.Ts if c.signal != "input" else s * study.Ts
            per_step.append(d)
    arrays = {"violated": violated, "violation_k": kstep, "violation_n": np.full(K, nv, dtype=np.int64),
              "violation_p_hat": ph, "violation_ci_low": lo, "violation_ci_high": hi, "overall_k": ov,
              "overall_ci": ovci}
    return arrays, peak, overall, per_step


def _run_costs(study: Study, model: PlantModel, x: NDArray[np.float64], u: NDArray[np.float64],
               failed: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(R,) quadratic cost ``sum_k e' Q e + u' R u`` of each run (``e = x - reference``; NaN when failed or
    without ``metrics.cost_Q`` / ``cost_R``)."""
    R, K = x.shape[0], study.steps
    Q = None if study.metrics.cost_Q is None else np.array(study.metrics.cost_Q)
    Rw = None if study.metrics.cost_R is None else np.array(study.metrics.cost_R)
    ref = np.zeros(model.system.n_states) if study.reference is None else np.array(study.reference)
    cost = np.full(R, np.nan)
    if Q is not None or Rw is not None:
        e = x[:, :K, :] - ref[None, None, : x.shape[2]] if x.shape[2] == ref.size else x[:, :K, :]
        cost = np.zeros(R)
        if Q is not None:
            cost = cost + np.einsum("rki,i,rki->r", e, Q, e)
        if Rw is not None:
            cost = cost + np.einsum("rki,i,rki->r", u, Rw, u)
        cost[failed] = np.nan
    return cost


def _metric_summary(study: Study, ci: int, cost: NDArray[np.float64], ts: NDArray[np.float64],
                    peak: NDArray[np.float64], valid: NDArray[np.bool_], confidence: float) -> dict[str, Any]:
    """Bootstrap means of the cost, settling time and peaks of controller number ``ci`` (seeded per controller)."""
    nv = int(valid.sum())
    bseed = study.seed + 7919 * (ci + 1)
    return {
        "cost": vars(bootstrap_mean(cost, seed=bseed, confidence=confidence)),
        "settling_time_s": {**vars(bootstrap_mean(ts[np.isfinite(ts)], seed=bseed + 1, confidence=confidence)),
                            "settled_fraction": float(np.mean(np.isfinite(ts[valid]))) if nv else math.nan},
        "peak": {c.name: vars(bootstrap_mean(peak[:, j], seed=bseed + 2 + j, confidence=confidence))
                 for j, c in enumerate(study.constraints)},
    }


def _flagged(violation: list[dict[str, Any]], per_step: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The (controller, constraint) pairs above the design probability at some step: the chance constraints
    (6.2) bound the probability at each time step, so they are flagged per step."""
    flagged = []
    for v in violation:
        steps = [e["step"] for e in per_step
                 if e["above_design"] and e["controller"] == v["controller"] and e["constraint"] == v["constraint"]]
        if steps:
            flagged.append({"controller": v["controller"], "constraint": v["constraint"], "p_design": v["p_design"],
                            "steps_above_design": len(steps), "first_step": steps[0]})
    return flagged


def assemble(resolved: ResolvedStudy, store: StudyStore, loops: dict[str, ClosedLoop], model: PlantModel, *,
             versions: dict[str, str], backends: dict[str, str], confidence: float = 0.95) -> dict[str, Any]:
    """Read every stored run (index order), write ``results.npz`` and ``timings.npz``; return the summary.

    ``results.npz`` members (``c`` = controller name): ``config_json``, ``versions_json``, ``seed``,
    ``seed_spawn_key`` (R,), ``seed_state`` (R, 4) uint32 (``child.generate_state(4)``, a fingerprint of
    each run's seed), ``controllers``, ``constraints``, ``status_names``, ``t`` (K+1,) [s]; per
    controller ``c/x`` (R, K+1, n), ``c/u`` (R, K, m), ``c/x_hat``, ``c/y`` (R, K, p), ``c/y_true``
    (R, K+1, p), ``c/status`` (R, K) int8, ``c/exit_code`` (R, K) int8 (-1: none), ``c/failed`` (R,),
    ``c/error`` (R,), ``c/violated`` (R, C, K) bool, ``c/violation_k`` (C, K) and ``c/violation_n`` (K,)
    counts, ``c/violation_p_hat``, ``c/violation_ci_low``, ``c/violation_ci_high`` (C, K),
    ``c/overall_k`` (C,), ``c/overall_ci`` (C, 2), ``c/cost`` (R,), ``c/settling_time_s`` (R,),
    ``c/peak`` (R, C) max |signal|.
    """
    study = resolved.study
    R, K = study.runs, study.steps
    arrays = _header_arrays(resolved, model, versions=versions, backends=backends)
    timings: dict[str, Any] = {}
    violation: list[dict[str, Any]] = []
    per_step: list[dict[str, Any]] = []
    exit_counts: dict[str, Any] = {}
    status_counts: dict[str, Any] = {}
    failed_runs: dict[str, Any] = {}
    faults: dict[str, Any] = {}
    metrics: dict[str, Any] = {}
    solve: dict[str, Any] = {}
    for ci, ctrl in enumerate(study.controllers):
        name = ctrl.name
        stack = store.read_stacked(name, R)
        errors = np.array([str(e) for e in stack["error"]])
        x, u, yt = stack["x"], stack["u"], stack["y_true"]
        failed = stack["failed"].astype(bool)
        valid = ~failed
        for k in ("x", "u", "x_hat", "y", "y_true", "status", "exit_code", "failed"):
            arrays[f"{name}/{k}"] = stack[k]
        arrays[f"{name}/error"] = errors
        timings[f"{name}/solve_time_s"] = stack["solve_time_s"]
        viol, peak, overall, steps = _violation_arrays(study, name, x, u, yt, valid, confidence)
        violation += overall
        per_step += steps
        cost = _run_costs(study, model, x, u, failed)
        ts = _settling(study, x, valid)
        viol.update({"cost": cost, "settling_time_s": ts, "peak": peak})
        arrays.update({f"{name}/{k}": v for k, v in viol.items()})
        metrics[name] = _metric_summary(study, ci, cost, ts, peak, valid, confidence)
        exit_counts[name] = exit_code_histogram(stack["exit_code"], valid)
        st = stack["status"][valid]
        status_counts[name] = {STATUS_NAMES[i]: int(np.sum(st == i)) for i in range(len(STATUS_NAMES)) if np.any(st == i)}
        failed_runs[name] = [{"run": int(i), "error": str(errors[i])} for i in np.flatnonzero(failed)]
        faults[name] = _fault_counts(stack, failed)
        solve[name] = distribution_summary(stack["solve_time_s"][valid])
    # stored, not deflated: trajectories of floats shrink by about 10 % for 30x the time (2048 runs of
    # the arm: 57 MB in 0.14 s stored, 51 MB in 4.1 s deflated)
    write_npz(store.results_path, arrays, compress=False)
    write_npz(store.timings_path, timings, compress=False)
    flagged = _flagged(violation, per_step)
    return {
        "study": study.name,
        "runs": R,
        "seed": study.seed,
        "steps": K,
        "Ts": study.Ts,
        "confidence": confidence,
        "controllers": [c.name for c in study.controllers],
        "constraints": [{"name": c.name, "signal": c.signal, "index": c.index, "lower": c.lower, "upper": c.upper,
                         "p": c.p, "tol": c.tol} for c in study.constraints],
        "violation": violation,
        "violation_per_step": per_step,
        "flagged": flagged,
        "exit_code_counts": exit_counts,
        "status_counts": status_counts,
        "failed_runs": failed_runs,
        "solver_faults": faults,
        "metrics": metrics,
        "solve_time_s": solve,
        "backends": backends,
        "config": study.to_dict(),
        "plant_target": resolved.plant_target,
        "controller_targets": dict(resolved.controller_targets),
        "versions": versions,
        "files": {"results": "results.npz", "timings": "timings.npz", "study": "study.json"},
    }
