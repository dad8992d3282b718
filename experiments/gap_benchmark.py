"""The withheld-effect benchmark of the gap diagnosis (``smpc gap benchmark``).

Logs are generated with the virtual rig (16-bit ADC, voltage noise on both
sensors) where one effect is present in the rig and withheld from the model;
the diagnosis (:func:`smpc.gap.diagnose`) must name it. Training and test
experiments always differ in shape:

* ``steps_chirp`` (training): LQR + Kalman filter, two hub-angle steps, a chirp
  dither (0.5 -> 40 Hz) added to the command;
* ``free_decay`` (training): open-loop bang-bang pulses, then zero torque (free
  decays of the flexural mode);
* ``multisine`` (test): LQR holding a hub angle, a random-phase multisine
  (0.3 -> 35 Hz) added to the command.

Cases: every effect id at two magnitudes and three seeds; no-effect logs; and
logs whose effect is removed from the candidate library (the right verdict is
``unexplained``). The benchmark prints the confusion matrix, the top-1
accuracy over the effect cases, the verdicts on the no-effect and the
library-withheld cases and the median held-out shrink of correct verdicts.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import math
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from experiments.gap_cases import BenchmarkCase
from plants.flexible_arm.effects import EFFECT_TYPES, make_effect
from plants.flexible_arm.gap_library import ArmCandidateLibrary
from plants.flexible_arm.gap_log_data import gap_data_from_log
from plants.flexible_arm.logs import RigLog, log_from_simulation
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import resolve_parameters
from plants.flexible_arm.rig import VirtualRig
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.gap import GapConfig, diagnose
from smpc.kalman import KalmanFilter
from smpc.lqr import LQRController
from smpc.simulation import simulate
from smpc.workers import interruptible_pool, sigterm_raises, single_thread_workers

__all__ = ["ExperimentConfig", "BenchmarkCase", "MAGNITUDES", "make_experiment", "benchmark_cases", "run_case",
           "run_benchmark", "format_benchmark", "EXPERIMENT_SHAPES", "select_cases",
           "verdict_is_right"]

EXPERIMENT_SHAPES = ("steps_chirp", "free_decay", "multisine")

#: Two magnitudes per effect (the rig's default first, unless the default is too weak to matter).
MAGNITUDES: Mapping[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "friction": ({"tau_s": 0.065, "tau_c": 0.0055}, {"tau_s": 0.03, "tau_c": 0.015}),
    "backlash": ({"half_gap": math.radians(0.3)}, {"half_gap": math.radians(0.8)}),
    "time_delay": ({"delay": 0.003}, {"delay": 0.008}),
    "torque_gain": ({"gain": 0.9}, {"gain": 1.15}),
    "sensor_offset": ({"theta": math.radians(0.5), "w_tip": 0.5e-3}, {"theta": 0.0, "w_tip": -1.5e-3}),
    "sensor_scale": ({"theta": 1.0, "w_tip": 0.93}, {"theta": 1.05, "w_tip": 1.0}),
    "second_mode": ({}, {"xi": 0.01}),
    "torsional_mode": ({}, {"frequency_hz": 45.0, "zeta": 0.01, "gain": 2e-3}),
    "stiffness_softening": ({"epsilon": 0.2}, {"epsilon": 0.5}),
    "payload_mismatch": ({"delta_mass": 0.013}, {"delta_mass": 0.04}),
    "cable_spring": ({"stiffness": 0.01}, {"stiffness": 0.03}),
    "sensor_nonlinearity": ({}, {"w_quadratic": 0.1, "w_cubic": 0.0}),
}

#: Seeds of the validation run (``smpc gap benchmark --validation``): disjoint from the default ones, to check
#: decision thresholds that were set after looking at the default run.
VALIDATION = {"seeds": (4, 5, 6), "none_start": 600}

#: Effects removed from the candidate library for the ``unexplained`` cases.
WITHHELD_FROM_LIBRARY = ("torsional_mode", "backlash", "cable_spring", "second_mode")


@dataclass(frozen=True)
class ExperimentConfig:
    """Settings shared by every generated log.

    Attributes
    ----------
    Ts : float
        Sample time of the logs and the controllers [s].
    duration_s : float
        Length of each log [s].
    theta_noise_V, w_noise_V : float
        Voltage noise on the potentiometer and the strain gauge [V] (plus the 16-bit ADC).
    lqr_Q, lqr_R : tuple, float
        LQR weights of the closed-loop experiments (one-mode model).
    params : str
        Parameter set of the rig before effects.
    """

    Ts: float = 0.002
    duration_s: float = 5.0
    theta_noise_V: float = 2e-3
    w_noise_V: float = 2e-3
    lqr_Q: tuple[float, float, float, float] = (100.0, 1.0, 1.0, 1.0)
    lqr_R: float = 1000.0
    params: str = "default"


class _Scheduled:
    """A controller: an inner state-feedback law (or none) plus a time-scheduled reference and dither."""

    def __init__(self, Ts: float, law: LQRController | None, ref: Callable[[float], float],
                 dither: Callable[[float], float]) -> None:
        self.Ts = Ts
        self.n_inputs = 1
        self._law, self._ref, self._dither = law, ref, dither
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        t = self._k * self.Ts
        self._k += 1
        u = 0.0
        if self._law is not None:
            u = float(self._law.step(x, np.array([self._ref(t), 0.0, 0.0, 0.0])).u[0])
        return StepResult(np.array([u + self._dither(t)]), SolverStatus.NOT_APPLICABLE)


def make_experiment(shape: str, effects: Sequence[Any], seed: int, cfg: ExperimentConfig = ExperimentConfig()) -> RigLog:
    """Simulate one experiment on the rig with ``effects``.

    Parameters
    ----------
    shape : {"steps_chirp", "free_decay", "multisine"}
    effects : sequence of Effect
    seed : int
        Seeds the reference/dither draws and the sensor noise.
    cfg : ExperimentConfig

    Returns
    -------
    RigLog
        Interchange log (sidecar: shape, seed, effects).
    """
    if shape not in EXPERIMENT_SHAPES:
        raise ValidationError("shape", f"expected one of {EXPERIMENT_SHAPES}, got {shape!r}")
    rng = np.random.default_rng(seed)
    Ts, T = cfg.Ts, cfg.duration_s
    params = resolve_parameters(cfg.params)
    model = ArmModel(params, 1)
    sysd = model.discrete(Ts)
    rig = VirtualRig(params, list(effects), theta_noise_std=cfg.theta_noise_V, w_noise_std=cfg.w_noise_V)
    est: KalmanFilter | None = None
    if shape == "free_decay":
        amp = float(rng.uniform(0.03, 0.06))
        T1 = float(rng.uniform(0.12, 0.25))
        t2 = float(rng.uniform(2.2, 2.8))
        sgn = 1.0 if rng.random() < 0.5 else -1.0

        def pulse(t: float) -> float:
            for t0, s in ((0.1, sgn), (t2, -sgn)):
                if t0 <= t < t0 + T1:
                    return s * amp
                if t0 + T1 <= t < t0 + 2 * T1:
                    return -s * amp
            return 0.0

        ctrl = _Scheduled(Ts, None, lambda t: 0.0, pulse)
        feedback = "measurement"
    else:
        law = LQRController(sysd, np.diag(cfg.lqr_Q), [[cfg.lqr_R]])
        est = KalmanFilter(sysd, 100.0 * np.eye(4), np.eye(2))
        feedback = "estimate"
        if shape == "steps_chirp":
            r1 = math.radians(float(rng.uniform(12, 28))) * (1 if rng.random() < 0.5 else -1)
            r2 = r1 - math.copysign(math.radians(float(rng.uniform(12, 28))), r1)
            t_s = float(rng.uniform(2.3, 2.8))
            a_d = float(rng.uniform(0.01, 0.02))
            f0, f1 = 0.5, 40.0

            def ref(t: float) -> float:
                return 0.0 if t < 0.2 else (r1 if t < t_s else r2)

            def dither(t: float) -> float:
                return a_d * math.sin(2 * math.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / T))
        else:
            r0 = math.radians(float(rng.uniform(-30, 30)))
            freqs = np.geomspace(0.3, 35.0, 10)
            phases = rng.uniform(0, 2 * math.pi, freqs.size)
            amps = 0.01 * (1.0 + 0.5 * rng.random(freqs.size))

            def ref(t: float) -> float:
                return r0

            def dither(t: float) -> float:
                return float(np.sum(amps * np.sin(2 * math.pi * freqs * t + phases)))

        ctrl = _Scheduled(Ts, law, ref, dither)
    res = simulate(rig, ctrl, duration=T, estimator=est, feedback=feedback, fine_steps=1, seed=seed)
    return log_from_simulation(res, ref_index=None, metadata={
        "shape": shape, "seed": seed, "effects": [e.describe() for e in effects], "rig": rig.describe()})


def benchmark_cases(seeds: Sequence[int] = (1, 2, 3), magnitudes: Sequence[int] = (0, 1),
                    n_none: int = 6, withheld: Sequence[str] = WITHHELD_FROM_LIBRARY,
                    effects: Sequence[str] | None = None, none_start: int = 500) -> list[BenchmarkCase]:
    """The case list: effects x magnitudes x seeds, ``n_none`` no-effect cases (seeds ``none_start + i``),
    library-withheld cases. :data:`VALIDATION` gives a second, disjoint set of seeds."""
    ids = tuple(EFFECT_TYPES)
    chosen = ids if effects is None else tuple(effects)
    cases: list[BenchmarkCase] = []
    for eid in chosen:
        for mi in magnitudes:
            for s in seeds:
                cases.append(BenchmarkCase(f"{eid}/m{mi}/s{s}", eid, dict(MAGNITUDES[eid][mi]), 1000 * (mi + 1) + s,
                                           ids, eid, "effect"))
    for s in range(n_none):
        cases.append(BenchmarkCase(f"none/s{s + 1}", None, {}, none_start + s, ids, "none", "none"))
    for eid in withheld:
        for s in seeds:
            cases.append(BenchmarkCase(f"withheld:{eid}/m1/s{s}", eid, dict(MAGNITUDES[eid][1]), 3000 + s,
                                       tuple(i for i in ids if i != eid), "unexplained", "withheld"))
    return cases


def verdict_is_right(case: BenchmarkCase, verdict: str, accepted: Sequence[str]) -> bool:
    """Whether a diagnosis answered ``case`` rightly: the verdict is the expected one (a partial verdict,
    form_mismatch, is right when its effect is); for a pair both effects are accepted and nothing else."""
    if case.kind == "pair":
        truth = set(case.expected.split("+"))
        return set(accepted) == truth and verdict in truth
    return verdict == case.expected


def run_case(case: BenchmarkCase, cfg: ExperimentConfig = ExperimentConfig(), gap_cfg: GapConfig = GapConfig()) -> dict[str, Any]:
    """Generate the case's logs, diagnose them and return the verdict and figures (JSON-ready)."""
    t0 = time.perf_counter()
    if case.generator == "independent":
        from experiments.gap_independent import independent_logs

        train, test, _ = independent_logs(case.effect, case.params, case.seed)
    else:
        effs = [make_effect(case.effect, **case.params)] if case.effect else []
        train = [gap_data_from_log(make_experiment("steps_chirp", effs, case.seed, cfg), "steps_chirp"),
                 gap_data_from_log(make_experiment("free_decay", effs, case.seed + 100, cfg), "free_decay")]
        test = [gap_data_from_log(make_experiment("multisine", effs, case.seed + 200, cfg), "multisine")]
    t1 = time.perf_counter()
    lib = ArmCandidateLibrary(cfg.params, "linear", case.library)
    d = diagnose(train, test, lib, gap_cfg)
    t2 = time.perf_counter()
    top = d.ranking[0] if d.ranking else None
    truth = tuple(case.effect.split("+")) if case.effect else ()
    right = verdict_is_right(case, d.verdict, d.accepted)
    shrink = None
    fitted = next((r.params for r in d.ranking if r.effect == case.effect), None)
    if right and case.kind == "effect":
        entry = next((r for r in d.ranking if r.effect == case.effect), None)
        shrink = entry.shrink if entry is not None else None
    elif case.kind == "pair":
        step = next((s for s in d.steps if set(s.effects) == set(truth)), None)
        shrink = step.shrink if (right and step is not None) else None
        fitted = step.params if step is not None else None
    return {"case": case.name, "kind": case.kind, "expected": case.expected, "verdict": d.verdict,
            "correct": right, "accepted": list(d.accepted), "gap_before": d.gap_before, "gap_floor": d.gap_floor,
            "top": top.effect if top else None, "top_shrink": top.shrink if top else None, "shrink": shrink,
            "closure": next((r.closure for r in d.ranking if r.effect == d.verdict), None),
            "top_channel_closure": top.channel_closure if top else None,
            "top_cannot_reach": list(top.cannot_reach) if top else None, "reason": d.reason,
            "significant": d.significant, "confounded": [list(c) for c in d.confounded],
            "true_params": case.params, "configuration": _configuration(case, cfg),
            "fitted": fitted,
            "seconds_generate": t1 - t0, "seconds_diagnose": t2 - t1, "generator": case.generator,
            "material": d.material, "form_mismatch": d.form_mismatch, "remaining_excess": d.remaining_excess,
            "remarks": list(d.remarks), "answer": d.answer.as_dict() if d.answer is not None else None,
            "horizon": d.horizon, "noise_source": (d.noise or {}).get("source"),
            "noise_lines": [(x["channel"], x["hz"]) for x in (d.noise or {}).get("lines", [])],
            "detectable": d.detectable, "seconds_stages": dict(d.stage_seconds)}


def _configuration(case: BenchmarkCase, cfg: ExperimentConfig) -> dict[str, Any]:
    """How the case's logs were made: rate [Hz], excitation, noise, effects (and a backlash's sensor side and gap)."""
    if case.generator == "independent":
        from experiments.gap_independent_extended import case_configuration

        return case_configuration(case.effect, case.params)
    return {"rate_hz": 1.0 / cfg.Ts, "excitation": list(EXPERIMENT_SHAPES), "noise": {"theta_V": cfg.theta_noise_V,
            "w_tip_V": cfg.w_noise_V}, "effects": [case.effect] if case.effect else []}


def select_cases(cases: Sequence[BenchmarkCase], pattern: str | None) -> list[BenchmarkCase]:
    """The cases whose name matches the glob ``pattern`` (all for ``None``; patterns separated by commas are joined)."""
    if pattern is None:
        return list(cases)
    pats = [p.strip() for p in pattern.split(",") if p.strip()]
    out = [c for c in cases if any(fnmatch.fnmatchcase(c.name, p) for p in pats)]
    if not out:
        raise ValidationError("--cases", f"no case matches {pattern!r} (names look like {cases[0].name!r})" if cases
                              else "there are no cases to select from")
    return out


#: bumped when the diagnosis's decision logic changes (stored cases of an older version are recomputed)
DIAGNOSIS_VERSION = 18  # 18: noise models (residual windows, mains lines, per-channel floors, whitened tests), power and inconclusive; 17: a chaotic nonsmooth best candidate refitted and judged on segments of its predictability horizon; the two-body kernel's region maps; 16: nonsmooth candidates polished by Nelder-Mead from the end of least squares (no scalar searches); 15: backlash starts from the physical ranges only, Nelder-Mead polish of nonsmooth candidates, numba segment recurrences; 14: Stribeck velocity fitted, Levenberg-Marquardt segment-state candidates, confounded candidates at a bound ranked last, the independent generator at 80 RK4 sub-steps; 13: the input-only backlash stops the shaft without an impulse (the rig's plastic stop), as before 10; 12: backlash contact-frequency starts over 30-250 Hz; 11: payload rotary inertia fitted; 10: materiality, form_mismatch, flexible effect forms, the noise floor's higher orders; 5: values at a sensor's range end are censored (GapData.valid); 6: channel coverage;
#                        7: a model of smooth effects must reach margin x the noise floor;
#                        8: localisation energies (windows, regimes) count only the values that count;
#                        9: 5 Gauss-Newton steps of the nonlinear segment-state fits (was 2)


def _digest(cfg: ExperimentConfig, gap_cfg: GapConfig) -> str:
    """Hash of everything a case's result depends on besides the case itself."""
    blob = json.dumps({"version": DIAGNOSIS_VERSION, "experiment": asdict(cfg), "gap": asdict(gap_cfg),
                       "magnitudes": {k: list(v) for k, v in MAGNITUDES.items()}}, sort_keys=True, default=float)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _case_file(store: Path, case: BenchmarkCase) -> Path:
    return store / (case.name.replace("/", "__").replace(":", "_") + ".json")


def _load_finished(store: Path | None, case: BenchmarkCase, digest: str) -> dict[str, Any] | None:
    if store is None:
        return None
    f = _case_file(store, case)
    if not f.exists():
        return None
    try:
        rec = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    same_case = rec.get("case") == json.loads(json.dumps(asdict(case), default=float))
    return rec["result"] if rec.get("digest") == digest and same_case else None


def _save_finished(store: Path, case: BenchmarkCase, digest: str, result: dict[str, Any]) -> None:
    """Write one finished case atomically (a kill leaves either the whole file or none)."""
    store.mkdir(parents=True, exist_ok=True)
    f = _case_file(store, case)
    fd, tmp = tempfile.mkstemp(dir=store, prefix=".tmp_", suffix=".json")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump({"digest": digest, "case": asdict(case), "result": result}, fh, default=float)
    os.replace(tmp, f)


def run_benchmark(cases: Sequence[BenchmarkCase], cfg: ExperimentConfig = ExperimentConfig(),
                  gap_cfg: GapConfig = GapConfig(), *, workers: int = 1,
                  progress: Callable[[dict[str, Any]], None] | None = None,
                  store: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Run every case (``workers`` processes) and summarise.

    Parameters
    ----------
    store : path, optional
        Directory where each finished case is written as it completes (one JSON file per case, written
        atomically, tagged with the configuration's digest). Cases already there under the same
        configuration are not recomputed, so an interrupted benchmark resumes where it stopped.

    Returns
    -------
    dict
        ``cases`` (one dict per case), ``confusion`` (expected -> verdict -> count), ``labels``,
        ``top1_accuracy`` (effect cases), ``none_correct`` / ``none_total``, ``withheld_unexplained`` /
        ``withheld_wrong_effect`` / ``withheld_total``, ``median_shrink_correct``, ``wrong_effect`` (answers whose
        verdict or accepted effects name an effect the logs do not hold), ``wrong_extra`` (of those, a right
        verdict with a wrong effect accepted beside it), ``seconds``, ``config``, ``resumed`` (cases taken from
        ``store``).
    """
    t0 = time.perf_counter()
    sdir = Path(store) if store is not None else None
    digest = _digest(cfg, gap_cfg)
    done: dict[int, dict[str, Any]] = {}
    for i, c in enumerate(cases):
        r = _load_finished(sdir, c, digest)
        if r is not None:
            done[i] = r
    resumed = len(done)
    todo = [i for i in range(len(cases)) if i not in done]

    def finish(i: int, r: dict[str, Any]) -> None:
        done[i] = r
        if sdir is not None:
            _save_finished(sdir, cases[i], digest, r)
        if progress:
            progress(r)

    if workers > 1 and len(todo) > 1:
        # see smpc.workers: BLAS / XLA threads per worker oversubscribe the cores; an interrupt (Ctrl-C, SIGTERM)
        # stops the workers at once, the finished cases are in the store
        with single_thread_workers(), sigterm_raises():
            with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool, \
                    interruptible_pool(pool) as ex:
                futs = {ex.submit(run_case, cases[i], cfg, gap_cfg): i for i in todo}
                for fut in as_completed(futs):
                    finish(futs[fut], fut.result())
    else:
        for i in todo:
            finish(i, run_case(cases[i], cfg, gap_cfg))
    results = [done[i] for i in range(len(cases))]
    labels = list(EFFECT_TYPES) + ["none", "inconclusive", "unexplained"]
    partial = sum(1 for r in results if r["kind"] == "effect" and r["correct"] and r.get("form_mismatch"))
    conf: dict[str, dict[str, int]] = {e: {v: 0 for v in labels} for e in labels}
    for r in results:  # pairs apart (their truth is no single label)
        if r["kind"] != "pair":
            conf[r["expected"]][r["verdict"]] += 1
    pairs = [r for r in results if r["kind"] == "pair"]
    eff = [r for r in results if r["kind"] == "effect"]
    non = [r for r in results if r["kind"] == "none"]
    wh = [r for r in results if r["kind"] == "withheld"]
    shr = [r["shrink"] for r in eff if r["correct"] and r["shrink"] is not None]
    pshr = [r["shrink"] for r in pairs if r["correct"] and r["shrink"] is not None]
    return {
        "cases": results, "labels": labels, "confusion": conf,
        "top1_accuracy": (sum(r["correct"] for r in eff) / len(eff)) if eff else None,
        "n_effect_cases": len(eff),
        "none_correct": sum(r["correct"] for r in non), "none_total": len(non),
        "withheld_unexplained": sum(r["verdict"] == "unexplained" for r in wh),
        "withheld_none": sum(r["verdict"] == "none" for r in wh),
        "withheld_wrong_effect": sum(r["verdict"] not in ("unexplained", "none", "inconclusive") for r in wh),
        "withheld_total": len(wh),
        "median_shrink_correct": float(np.median(shr)) if shr else None,
        # a verdict naming an effect other than the truth, over every case (issue 17: never)
        "wrong_effect": sum(_names_wrong_effect(r) for r in results),
        "wrong_extra": sum(_wrong_extra(r) for r in results),
        "pair_both_named": sum(r["correct"] for r in pairs), "pair_total": len(pairs),
        "pair_one_named": sum(not r["correct"] and bool(set(r["accepted"]) & set(r["expected"].split("+"))) for r in pairs),
        "median_shrink_pairs": float(np.median(pshr)) if pshr else None,
        "effect_unexplained": sum(r["verdict"] == "unexplained" for r in eff),
        "effect_none": sum(r["verdict"] == "none" for r in eff),
        "seconds": time.perf_counter() - t0, "resumed": resumed, "partial_correct": partial,
        "generators": sorted({c.generator for c in cases}),
        "seconds_cases": float(sum(r["seconds_generate"] + r["seconds_diagnose"] for r in results)),
        "config": {"experiment": asdict(cfg), "gap": asdict(gap_cfg), "magnitudes": {k: list(v) for k, v in MAGNITUDES.items()}},
    }


def _names_wrong_effect(r: Mapping[str, Any]) -> bool:
    """Whether a case's answer names an effect the logs do not hold (issue 17: never): its verdict, or any accepted
    effect (a single effect's log with a second effect accepted beside the right verdict names a wrong one too)."""
    truth = set(r["expected"].split("+")) if r["kind"] in ("pair", "effect") else set()
    return bool(set(r["accepted"]) - truth) or r["verdict"] not in truth | {"none", "inconclusive", "unexplained"}


def _wrong_extra(r: Mapping[str, Any]) -> bool:
    """A right verdict with an effect the logs do not hold accepted beside it."""
    return bool(r["correct"]) and _names_wrong_effect(r)


def format_benchmark(summary: Mapping[str, Any]) -> str:
    """The confusion matrix (rows: truth, columns: verdict) and the headline numbers as text."""
    labels = summary["labels"]
    short = {l: l[:6] for l in labels}
    rows_present = [l for l in labels if sum(summary["confusion"][l].values())]
    cols_present = [l for l in labels if any(summary["confusion"][r][l] for r in labels)]
    w = max(len(l) for l in labels) + 2
    lines = ["confusion matrix (rows: truth, columns: verdict)",
             " " * w + " ".join(f"{short[c]:>6}" for c in cols_present)] if rows_present else [
        "confusion matrix: no single-effect, no-effect or withheld cases"]
    for r in rows_present:
        lines.append(f"{r:<{w}}" + " ".join(f"{summary['confusion'][r][c]:>6d}" for c in cols_present))
    acc = summary["top1_accuracy"]
    ms = summary["median_shrink_correct"]
    lines += [
        (f"top-1 accuracy over effect cases: {acc * 100:.1f} % of {summary['n_effect_cases']} "
         f"({summary.get('partial_correct', 0)} of them partial: right effect, form_mismatch)") if acc is not None
        else "no effect cases",
        f"no-effect logs: {summary['none_correct']}/{summary['none_total']} 'none'",
        f"library-withheld logs: {summary['withheld_unexplained']}/{summary['withheld_total']} 'unexplained', "
        f"{summary['withheld_none']} 'none', {summary['withheld_wrong_effect']} wrong effect",
        f"median held-out shrink (correct verdicts): {ms * 100:.1f} %" if ms is not None else "median shrink: n/a",
        *([f"two-effect logs: {summary['pair_both_named']}/{summary['pair_total']} with both named and nothing else, "
           f"{summary['pair_one_named']} more with one of them"] if summary.get("pair_total") else []),
        f"effect logs called unexplained: {summary.get('effect_unexplained', 0)}, none: {summary.get('effect_none', 0)}; "
        f"answers naming a wrong effect (all cases, verdict or accepted): {summary.get('wrong_effect', 0)} "
        f"({summary.get('wrong_extra', 0)} of them a right verdict with a wrong effect accepted beside it)",
        f"runtime: {summary['seconds']:.1f} s",
    ]
    return "\n".join(lines)
