"""Runs, JSON, table and figure of ``smpc study output-feedback`` (:mod:`experiments.output_feedback_study`).

JSON (``DIR/output_feedback.json`` or ``--json FILE``): ``design_p``, ``config``, ``versions``, ``seeds``,
``runs``, ``wall_time_s``, ``correction`` and ``controllers``: one entry per controller
(:data:`experiments.output_feedback_study.CONTROLLERS`) with ``holds_p`` (no Bonferroni-corrected
Clopper-Pearson interval wholly above ``p``), ``worst_violation`` (``p_hat``, ``ci_low``, ``ci_high``,
``constraint``, ``step``), ``per_constraint`` (per constraint its worst step, interval, ``above_p``,
``steps_above_p`` and ``per_step_counts``), ``cost`` (``mean``, ``ci_low``, ``ci_high``: the run cost
``sum x'Qx + u'Ru`` of the true state, normal 95 % interval), ``cost_ratio_to_perfect_state``,
``solve_time_ms`` (``median``, ``p99`` of the controller's step), ``exit_code_counts`` (Algorithm 1's codes;
-1: a controller without codes), ``interval_level`` and ``family_size``. ``config.plant`` holds the scenario's
parameters; for an arm scenario (:data:`experiments.output_feedback_arm.ARM_SCENARIOS`) also ``steps``,
``design_V`` (the diagonal of the design's measurement covariance, noise plus ``q^2/12``) and
``delay_in_design_model`` (false: the rig's delay is not modelled by the design).
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.output_feedback_arm import ARM_SCENARIOS
from experiments.output_feedback_study import (
    OFStudyConfig,
    build_controllers,
    design_filter,
    run_noise,
    simulate_run,
    summarise,
)
from experiments.peer_study import LAWS

__all__ = ["make_study", "format_markdown"]

_LABELS = {"perfect_state_smpc": "SMPC, true state (reference)",
           "certainty_equivalent_smpc": "SMPC on the estimate (certainty equivalence)",
           "output_feedback_smpc": "output-feedback SMPC (Xhat + P_e)",
           "nominal_mpc_certainty_equivalent": "nominal MPC on the estimate",
           "tightened_qp_certainty_equivalent": "offline-tightened QP on the estimate (X(i) alone)",
           "tightened_qp_output_feedback": "offline-tightened QP, output feedback (X(i) + P_e)"}


def _simulate(config: OFStudyConfig, progress: bool) -> list[dict[str, Any]]:
    from tqdm import tqdm

    controllers = build_controllers(config)
    if config.is_arm:
        return _simulate_arm(config, controllers, progress)
    kf = design_filter(config)
    make = functools.partial(design_filter, config)
    runs = []
    for r in tqdm(range(config.runs), desc="output-feedback runs", unit="run", disable=not progress, file=sys.stderr):
        runs.append(simulate_run(controllers, config, run_noise(config, r, kf.gains.P_prior), make))
    return runs


def _simulate_arm(config: OFStudyConfig, controllers: dict[str, Any], progress: bool) -> list[dict[str, Any]]:
    from tqdm import tqdm

    from experiments.output_feedback_arm import arm_filter, arm_rig, arm_run_noise, simulate_arm_run

    sc = config.arm
    rig, filt = arm_rig(sc), arm_filter(sc)
    runs = []
    for r in tqdm(range(config.runs), desc="output-feedback runs (arm)", unit="run", disable=not progress,
                  file=sys.stderr):
        runs.append(simulate_arm_run(controllers, sc, arm_run_noise(sc, config.law, config.q, config.seed, r), rig,
                                    filt))
    return runs


def _arm_head(doc: dict[str, Any]) -> str:
    cfg = doc["config"]
    pl = cfg["plant"]
    law = cfg["law"] + ("" if cfg["law"] != "two_point" else f", q = {cfg['two_point_q'] or cfg['probability']}")
    return (f"Design p = {doc['design_p']} per constraint and step; {doc['runs']} runs, {law} process noise and filter "
            f"initial error, scenario {cfg['scenario']}: the arm on the virtual rig from {pl['theta0_deg']} deg at rest, "
            f"{pl['steps']} steps of {pl['Ts']} s, N = {pl['N']}; |chi3| <= {pl['velocity_bound']} rad/s, "
            f"|chi2| <= {pl['chi2_max']}, |chi4| <= {pl['chi4_max']}, |tau| <= {pl['tau_max']} N m; hub noise "
            f"{pl['hub_noise_std']} rad, gauge noise {pl['gauge_noise_std']} m (Gaussian, in volts), "
            f"{'16-bit ADC' if pl['quantize'] else 'no ADC'}, input delay {1e3 * pl['delay_s']:g} ms (not in the "
            f"design model); design V = diag({pl['design_V'][0]:.3g}, {pl['design_V'][1]:.3g}); seed {cfg['seed']}. "
            f"Intervals: Clopper-Pearson, Bonferroni over the constraint-step pairs (family-wise {cfg['alpha']}); "
            f"**>p**: the interval lies above p.")


def format_markdown(doc: dict[str, Any]) -> str:
    """The study's table: one row per controller."""
    cfg = doc["config"]
    pl = cfg["plant"]
    head = _arm_head(doc) if cfg["scenario"] in ARM_SCENARIOS else (f"Design p = {doc['design_p']} per constraint and step; {doc['runs']} runs, {cfg['law']} noise "
            f"(w, v and the filter's initial error{'' if cfg['law'] != 'two_point' else ', q = ' + str(cfg['two_point_q'] or cfg['probability'])}), scenario {cfg['scenario']}: x0 = {tuple(pl['x0_deg'])} deg, deg/s, "
            f"|x1| <= {pl['position_bound_deg']} deg, |x2| <= {pl['velocity_bound_deg']} deg/s, |u| <= {pl['input_bound']}, "
            f"{pl['steps']} steps, N = {pl['horizon']}; position measured with std {cfg['measurement_std_deg']} deg; "
            f"seed {cfg['seed']}. Intervals: Clopper-Pearson, Bonferroni over the constraint-step pairs "
            f"(family-wise {cfg['alpha']}); **>p**: the interval lies above p.")
    lines = [head, "", "| controller | worst violation [CI] (constraint, step) | holds p | cost mean [95 % CI] | "
             "cost / perfect state | step ms median / p99 | exit codes |", "|---|---|---|---|---|---|---|"]
    for c, r in doc["controllers"].items():
        w = r["worst_violation"]
        flag = " **>p**" if w["ci_low"] > doc["design_p"] else ""
        codes = ", ".join(f"{k}: {v}" for k, v in sorted(r["exit_code_counts"].items(), key=lambda kv: int(kv[0])))
        ratio = r["cost_ratio_to_perfect_state"]
        lines.append(f"| {_LABELS.get(c, c)} | {w['p_hat']:.3f} [{w['ci_low']:.3f}, {w['ci_high']:.3f}]{flag} "
                     f"({w['constraint']}, {w['step']}) | {'yes' if r['holds_p'] else '**no**'} | "
                     f"{r['cost']['mean']:.2f} [{r['cost']['ci_low']:.2f}, {r['cost']['ci_high']:.2f}] | "
                     f"{'-' if ratio is None else f'{ratio:.3f}'} | {r['solve_time_ms']['median']:.2f} / "
                     f"{r['solve_time_ms']['p99']:.2f} | {codes} |")
    return "\n".join(lines)


def _figure(doc: dict[str, Any], path: Path) -> None:
    """Per step, each controller's violation estimate of its worst constraint (corrected interval) against p."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from smpc import clopper_pearson

    p, n = doc["design_p"], doc["runs"]
    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    ctrls = list(doc["controllers"].items())
    for i, (c, r) in enumerate(ctrls):
        name = r["worst_violation"]["constraint"]
        k = np.asarray(r["per_constraint"][name]["per_step_counts"])
        state = name.split()[0] != "u"
        steps = np.arange(k.size) + (1 if state else 0)
        ci = np.array([clopper_pearson(int(v), n, r["interval_level"]) for v in k])
        dx = (i - (len(ctrls) - 1) / 2) * 0.15
        ax.errorbar(steps + dx, k / n, yerr=[k / n - ci[:, 0], ci[:, 1] - k / n], fmt="o", ms=3, lw=1, capsize=1.5,
                    label=f"{_LABELS.get(c, c)}: {name}")
    ax.axhline(p, color="k", ls="--", lw=1, label=f"design p = {p}")
    ax.set_xlabel("step k")
    ax.set_ylabel("P(violation) at step k\n(estimate, Bonferroni CP interval)")
    ax.set_title(f"{doc['config']['scenario']}, {doc['config']['law']} noise, {n} runs")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return None if math.isnan(o) else float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def make_study(config: OFStudyConfig, out: Path, json_path: Path | None = None, *, progress: bool = True) -> dict[str, Any]:
    """Simulate every run, summarise; writes ``output_feedback.md``, ``.png`` and the JSON (module notes)."""
    from experiments.versions import versions

    out = Path(out)
    t0 = time.perf_counter()
    runs = _simulate(config, progress)
    doc: dict[str, Any] = {
        "design_p": config.probability, "config": config.to_dict(), "versions": versions(),
        "seeds": {"root": config.seed, "run_seed": "SeedSequence(root, spawn_key=(law index, run))",
                  "law_index": LAWS.index(config.law)},
        "runs": config.runs, "wall_time_s": time.perf_counter() - t0,
        "correction": {"method": "bonferroni", "family": "constraint-step pairs of one controller",
                       "family_wise_alpha": config.alpha},
        "controllers": summarise(config, runs),
    }
    _figure(doc, out / "output_feedback.png")
    doc["figure"] = str(out / "output_feedback.png")
    (out / "output_feedback.md").write_text(format_markdown(doc) + "\n")
    jp = Path(json_path) if json_path is not None else out / "output_feedback.json"
    jp.parent.mkdir(parents=True, exist_ok=True)
    jp.write_text(json.dumps(doc, indent=1, default=_json_default))
    return doc
