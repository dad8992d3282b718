"""Which forms of the terminal and first-stage chance constraints make chapter 6 mean what the thesis says?

The thesis reformulates the terminal constraint (6.4) like the state constraints, by (6.15) per facet,
and uses (6.15) everywhere in P2/P3; its Figure 6.5 shows exit code 0 as well as relaxations, and no
code 6. This module runs the flagship study's stochastic MPC under each option (the same noise
realisations: the same seed) and records the exit-code histograms, so that the flagship's default is
chosen on evidence, by fidelity to the thesis: codes 0 and >= 1 both present, code 6 never.

Variants (:data:`VARIANTS`): ``facet`` + ``linearised`` (the thesis), ``union`` kept as it is
(``terminal_fallback="none"``: the project's former default, P3 infeasible from every state),
``mean`` (Remark 1), and ``facet`` + ``exact`` first stage. Runs are stored per configuration under
``OUT/runs/`` (resumable, as ``smpc study chapter6``); the evidence JSON carries each variant's
configuration, the seed and the versions. ``EVIDENCE_PATH`` is the shipped measurement that
``chapter6.md`` quotes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from experiments.chapter6 import Chapter6Config, exact_ci, run_chapter6
from experiments.versions import versions

__all__ = ["EVIDENCE_PATH", "VARIANTS", "cmd", "evidence_markdown", "exit_histograms", "run_options"]

CHI2_MAX = Chapter6Config().chi2_max
EVIDENCE_PATH = Path(__file__).resolve().parent / "studies" / "chapter6_options_evidence.json"

#: name -> the fields of :class:`Chapter6Config` that differ from the flagship's defaults
VARIANTS: dict[str, dict[str, Any]] = {
    "facet_linearised": {"terminal_form": "facet", "first_stage": "linearised"},
    "union_kept_linearised": {"terminal_form": "union", "terminal_fallback": "none", "first_stage": "linearised"},
    "mean_linearised": {"terminal_form": "mean", "first_stage": "linearised"},
    "facet_exact": {"terminal_form": "facet", "first_stage": "exact"},
}


def exit_histograms(runs: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    """Exit-code counts of the SMPC over all steps of the finished runs, with the shares' 95 % intervals."""
    done = [r for r in runs if not bool(r.get("smpc_failed", False))]
    codes = np.concatenate([r["smpc_exit"] for r in done]) if done else np.zeros(0, dtype=int)
    counts = {**{str(k): int(np.sum(codes == k)) for k in range(7)}, "failed": int(np.sum(codes == 7))}
    n = int(codes.size)
    k0 = counts["0"]
    k6 = counts["6"]
    u0 = np.concatenate([r["smpc_u"][:1] for r in done]) if done else np.zeros(0)
    over = [max(0.0, math.degrees(float(np.max(r["smpc_x"][:, 0])))) for r in done]
    over_nom = [max(0.0, math.degrees(float(np.max(r["nominal_x"][:, 0])))) for r in done if "nominal_x" in r]
    less = sum(a < b for a, b in zip(over, over_nom))
    chi2 = np.concatenate([np.abs(r["smpc_x"][1:, 1]) for r in done]) if done else np.zeros(0)
    return {"runs": len(done), "runs_failed": len(runs) - len(done), "steps": n, "counts": counts,
            "code0_share_ci95": list(exact_ci(k0, n)), "code6_share_ci95": list(exact_ci(k6, n)),
            "faithful": bool(k0 > 0 and n - k0 > 0 and k6 == 0),
            "mean_first_input": float(np.mean(u0)) if u0.size else math.nan,
            "mean_overshoot_deg": float(np.mean(over)) if over else math.nan,
            "nominal_mean_overshoot_deg": float(np.mean(over_nom)) if over_nom else math.nan,
            "runs_overshoot_less_than_nominal": int(less),
            "overshoot_less_share_ci95": list(exact_ci(less, len(over_nom))) if over_nom else [math.nan, math.nan],
            "chi2_violation_fraction": float(np.mean(chi2 > CHI2_MAX)) if chi2.size else math.nan,
            "mean_solve_ms": float(1e3 * np.mean(np.concatenate([r["smpc_solve_s"] for r in done]))) if done else math.nan}


def run_options(runs: int, seed: int, out: Path, *, base: Chapter6Config = Chapter6Config(),
                variants: dict[str, dict[str, Any]] | None = None, workers: int | None = None,
                progress: bool = True) -> dict[str, Any]:
    """Run (or resume) every variant and return the evidence document."""
    doc: dict[str, Any] = {"runs": runs, "seed": seed, "versions": versions(), "variants": {}}
    for name, fields in (variants or VARIANTS).items():
        cfg = dataclasses.replace(base, **fields)
        data = run_chapter6(cfg, runs, seed, out, workers=workers, progress=progress)
        doc["variants"][name] = {"config": dataclasses.asdict(cfg), **exit_histograms(data)}
    return doc


def evidence_markdown(doc: dict[str, Any]) -> list[str]:
    """The evidence as markdown lines (a table of the histograms and the rule that picks the default)."""
    keys = [str(k) for k in range(7)] + ["failed"]
    lines = [f"### Terminal and first-stage options: SMPC exit codes over {doc['runs']} realisations (seed {doc['seed']})", "",
             "| variant | terminal | first stage | " + " | ".join(keys)
             + " | code 0 share (95 % CI) | faithful | mean overshoot [deg] (nominal) | runs overshooting less than nominal"
             " | steps abs chi2 > bound | mean step [ms] |",
             "|---|---|---|" + "---|" * len(keys) + "---|---|---|---|---|---|"]
    for name, v in doc["variants"].items():
        c = v["config"]
        lo, hi = v["code0_share_ci95"]
        term = c["terminal_form"] + (" (kept)" if c.get("terminal_fallback") == "none" else "")
        lines.append(f"| {name} | {term} | {c['first_stage']} | " + " | ".join(str(v["counts"][k]) for k in keys)
                     + f" | {v['counts']['0'] / max(1, v['steps']):.1%} ({lo:.1%}-{hi:.1%}) | {'yes' if v['faithful'] else 'no'} | "
                     f"{v.get('mean_overshoot_deg', math.nan):.2f} ({v.get('nominal_mean_overshoot_deg', math.nan):.2f}) | "
                     f"{v.get('runs_overshoot_less_than_nominal', '-')} of {v['runs']} | {v.get('chi2_violation_fraction', math.nan):.3f} | "
                     f"{v.get('mean_solve_ms', math.nan):.0f} |")
    lines += ["", "Faithful to the thesis (Figure 6.5): codes 0 and >= 1 both occur, code 6 never. The flagship uses the "
              "thesis's own forms where they are faithful (`facet` per (6.15), `linearised` first stage): the union "
              "bound kept as it is never lets P3 hold, and among the faithful terminal forms `facet` is the one the "
              "thesis writes. The first stage stays as the thesis's P2/P3 write it, since the reproduction is of the "
              "thesis's method: that a thesis finding depends on this detail is itself the result, stated below.", ""]
    return lines + _first_stage_lines(doc)


def _first_stage_lines(doc: dict[str, Any]) -> list[str]:
    """What the first-stage form does to the figures: the two facet variants side by side."""
    v = doc["variants"]
    if not {"facet_linearised", "facet_exact"} <= set(v) or "runs_overshoot_less_than_nominal" not in v["facet_linearised"]:
        return []
    lin, ex = v["facet_linearised"], v["facet_exact"]

    def said(h: dict[str, Any]) -> str:
        return (f"code 0 at {h['counts']['0'] / max(1, h['steps']):.1%} of the steps, mean overshoot "
                f"{h['mean_overshoot_deg']:.2f} deg (nominal {h['nominal_mean_overshoot_deg']:.2f}), less than the nominal "
                f"MPC's in {h['runs_overshoot_less_than_nominal']} of {h['runs']} runs, mean u(0) {h['mean_first_input']:.4f} N m")

    return ["What the first-stage form does to the figures: with `linearised` ((6.15) also where the covariance is data) "
            f"{said(lin)}; with `exact` ((6.14) there) {said(ex)}. At i = 1 the covariance is F W F', far from the "
            "tangent point of (6.15), so the linearised back-off of the deflection-rate bound is much larger than the "
            "exact one; that bound is active nearly always during the manoeuvre, and it limits how hard the SMPC may "
            "brake (Figure 6.1) and the input it applies (Figures 6.2, 6.3).", ""]


def cmd(args: argparse.Namespace) -> int:
    """``smpc study chapter6-options``: run the variants, write the evidence JSON, print its table."""
    if args.runs < 1:
        from smpc.errors import ValidationError

        raise ValidationError("--runs", f"must be >= 1, got {args.runs}")
    out = Path(args.out)
    doc = run_options(args.runs, args.seed, out, workers=args.workers, progress=not args.quiet)
    path = Path(args.json) if args.json else out / "evidence.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2), encoding="utf-8")
    tmp.replace(path)
    print("\n".join(evidence_markdown(doc)))
    print(f"wrote {path}")
    return 0
