"""Figures 6.1-6.5 (our reproduction), ``chapter6.md`` and the JSON summary of the flagship study.

``smpc study chapter6 [--runs R] [--seed S] [--out DIR] [--json FILE]`` calls :func:`make_chapter6`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from experiments.chapter6 import CONTROLLERS, Chapter6Config, run_chapter6, summarize
from paper_figs.style import LABEL, new_figure, save, style
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters

__all__ = ["make_chapter6"]

_STYLE = {"smpc": dict(style("mpc"), label="stochastic MPC"), "nominal": dict(style("lqr"), label="nominal MPC")}


def _figures(cfg: Chapter6Config, runs: list[dict[str, np.ndarray]], summary: dict[str, Any], out: Path, gain: float) -> list[str]:
    r = runs[0]
    t = cfg.Ts * np.arange(cfg.steps + 1)
    tu = cfg.Ts * np.arange(cfg.steps)
    names = []
    # 6.1 hub angle
    fig, ax = new_figure(1, height=3.0)
    for c in CONTROLLERS:
        th = np.degrees(r[f"{c}_x"][:, 0] + 0.0)
        ax[0, 0].plot(t, th, **_STYLE[c])
    ax[0, 0].axhline(math.degrees(cfg.chi1_max), **style("constraint"))
    ax[0, 0].set_ylabel(r"$\chi_1$ (rigid angle) [deg]")
    ax[0, 0].set_xlabel(LABEL["t"])
    ax[0, 0].set_title("Figure 6.1: hub angle (run 0)")
    ax[0, 0].legend(fontsize=7)
    save(fig, out / "fig6_1_hub_angle.png")
    names.append("fig6_1_hub_angle.png")
    # 6.2 ideal torque with the noise, 6.3 applied torque
    fig, ax = new_figure(2, height=2.6)
    for c in CONTROLLERS:
        ax[0, 0].step(tu, r[f"{c}_u"], where="post", **_STYLE[c])
        ax[1, 0].step(tu, r[f"{c}_u"] + r["w"], where="post", **_STYLE[c])
    ax[0, 0].step(tu, r["w"], where="post", color="tab:green", linewidth=0.8, label="torque disturbance")
    for a in ax[:, 0]:
        a.axhline(cfg.tau_max, **style("constraint"))
        a.axhline(-cfg.tau_max, **style("constraint", label="_nolegend_"))
    ax[0, 0].set_ylabel(LABEL["u"])
    ax[1, 0].set_ylabel("Applied torque [N m]")
    ax[1, 0].set_xlabel(LABEL["t"])
    ax[0, 0].set_title("Figures 6.2-6.3: ideal torque with the noise; applied torque (ideal + noise)")
    ax[0, 0].legend(fontsize=7)
    save(fig, out / "fig6_2_3_torque.png")
    names.append("fig6_2_3_torque.png")
    # 6.4 deflection
    fig, ax = new_figure(1, height=3.0)
    for c in CONTROLLERS:
        ax[0, 0].plot(t, gain * r[f"{c}_x"][:, 1] * 1e3, **_STYLE[c])
    b = abs(gain) * cfg.chi2_max * 1e3
    ax[0, 0].axhline(b, **style("constraint"))
    ax[0, 0].axhline(-b, **style("constraint", label="_nolegend_"))
    ax[0, 0].set_ylabel(LABEL["w"])
    ax[0, 0].set_xlabel(LABEL["t"])
    ax[0, 0].set_title("Figure 6.4: tip deflection (run 0)")
    ax[0, 0].legend(fontsize=7)
    save(fig, out / "fig6_4_deflection.png")
    names.append("fig6_4_deflection.png")
    # 6.5 exit codes over all steps of all runs
    fig, ax = new_figure(1, height=3.0)
    codes = np.arange(8)  # 0-6 of Table 6.1, then "failed" (no level solved: the saturated LQ law)
    w = 0.4
    for j, c in enumerate(CONTROLLERS):
        ec = summary["exit_code_counts"][c]
        counts = [ec[str(k)] for k in range(7)] + [ec.get("failed", 0)]
        ax[0, 0].bar(codes + (j - 0.5) * w, counts, width=w, color=_STYLE[c]["color"], label=_STYLE[c]["label"])
    ax[0, 0].set_xticks(codes, [str(k) for k in range(7)] + ["failed"])
    ax[0, 0].set_xlabel("Exit code")
    ax[0, 0].set_ylabel("# instances")
    ax[0, 0].set_title(f"Figure 6.5: exit codes, {summary['runs']} run(s) x {cfg.steps} steps")
    ax[0, 0].legend(fontsize=7)
    save(fig, out / "fig6_5_exit_codes.png")
    names.append("fig6_5_exit_codes.png")
    return names


def _markdown(cfg: Chapter6Config, summary: dict[str, Any], figs: list[str], elapsed: float) -> str:
    lines = ["# Chapter 6: stochastic vs nominal MPC on the arm", "",
             f"{summary['runs']} noise realisation(s) (seed {summary['seed']}), {cfg.steps} steps of {cfg.Ts} s, "
             f"-90 deg -> 0, W = {cfg.W}, N = {cfg.N}, eps = {cfg.eps}, mu = {cfg.mu}, p = {cfg.p}, p_xf = {cfg.p_xf}. "
             f"Wall time {elapsed:.0f} s.", "",
             "| controller | max overshoot [deg] | mean overshoot [deg] | max abs w(L) [mm] | steps with abs chi2 > bound | runs with a violation | solve median / p95 / max [ms] | SDPs per step |",
             "|---|---|---|---|---|---|---|---|"]
    for c in CONTROLLERS:
        m = summary["controllers"][c]
        st = m["solve_time_ms"]
        lines.append(f"| {c} | {m['max_overshoot_deg']:.2f} | {m['mean_overshoot_deg']:.2f} | {m['max_abs_deflection_mm']:.1f} | "
                     f"{m['deflection_violation_fraction']:.3f} (CI {m['deflection_violation_ci95'][0]:.3f}-{m['deflection_violation_ci95'][1]:.3f}) | "
                     f"{m['runs_with_deflection_violation']} / {summary['runs']} | {st['median']:.1f} / {st['p95']:.1f} / {st['max']:.1f} | "
                     f"{m['mean_solves_per_step']:.2f} |")
    keys = [str(k) for k in range(7)] + ["failed"]
    lines += ["", "Exit codes (all steps of all runs; `failed`: no level gave a plan, the saturated LQ law acted):", "",
              "| controller | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for c in CONTROLLERS:
        lines.append(f"| {c} | " + " | ".join(str(summary["exit_code_counts"][c].get(k, 0)) for k in keys) + " |")
    lines += ["", "The nominal MPC reports 0 (all constraints) or 4 (its state constraints dropped because its QP was infeasible).", ""]
    lines += _fault_lines(summary)
    lines += ["## The thesis's findings, judged over the realisations", ""]
    for f, v in summary["thesis_findings"].items():
        lines.append(f"- **{'holds' if v['holds'] else 'does NOT hold'}**: {f}. {v['evidence']}.")
    lines += ["", "## Choices the thesis leaves open (what the findings may depend on)", "",
              "- Initial state -90 deg at rest, regulation to 0 (suggested by the figures, not stated).",
              f"- Terminal set: the maximal positively invariant set of A + B K_LQ under the mean bounds, with (6.4) "
              f"written `{cfg.terminal_form}` (`facet`: each facet by (6.15) at p_xf, as the thesis reformulates it; "
              f"`union`: a union bound over the facets at p_xf / rows; `mean`: xbar(N) in Xf, Remark 1) at p_xf = {cfg.p_xf}; "
              f"form in force: {', '.join(summary.get('terminal_form_used', [])) or 'n/a'} (a form that can hold from no "
              f"state, an LP emptiness test, is replaced by `{cfg.terminal_fallback}`).",
              f"- Chance constraints whose covariance is data (the states at i = 1, the input at i = 0): "
              f"`{cfg.first_stage}` ({'(6.15), as the thesis P2/P3 everywhere: u(0) <= (1 - eps/2) umax' if cfg.first_stage == 'linearised' else '(6.14), exact: u(0) <= umax'}); "
              "at p = 1 the exact mean constraint (Remark 1).",
              f"- Relaxation search `{cfg.relaxation_search}` (bisection and the thesis's sequential loop give the same exit "
              "code and probabilities; tested on the closed loop).",
              "- Nominal MPC: the same bounds as hard constraints without back-off; when infeasible, its state constraints "
              "are dropped for that step.",
              *_stability_lines(summary),
              *_option_evidence_lines(),
              "", "Figures: " + ", ".join(f"`{f}`" for f in figs), ""]
    return "\n".join(lines)


def _fault_lines(summary: dict[str, Any]) -> list[str]:
    out = []
    for c in CONTROLLERS:
        m = summary["controllers"][c]
        out.append(f"- {c}: {m.get('solver_errors', 0)} solver errors at {m.get('steps_with_solver_errors', 0)} steps, "
                   f"{m.get('retries', 0)} retries along the fallback chain, {m.get('failed_runs', 0)} failed run(s).")
    if summary.get("runs_requested", summary["runs"]) != summary["runs"]:
        out.append(f"- Statistics on the {summary['runs']} of {summary['runs_requested']} runs that both controllers finished.")
    return out + [""]


def _stability_lines(summary: dict[str, Any]) -> list[str]:
    st = summary.get("stability")
    if not st:
        return []
    lo, hi = st["active_fraction_ci95"]
    return [f"- ISS constraint (6.33): active (slack below 1e-5 of the bound) at {st['active_steps']} of {st['steps']} SMPC "
            f"steps (95 % CI {lo:.2%}-{hi:.2%}); median slack {st['slack'].get('median', float('nan')):.4g}. The ISS "
            "constants (6.40), (6.41) computed with |A^k|^2 (see `smpc.stability`) are so large for this arm "
            "(C1' ~ 9e6) that the bound reduces to V <= lambda_max(P) |x|^2 in practice: the stability claim rests on a "
            "constraint that does not shape the closed loop here, so the thesis's stability result is not exercised "
            "by this example (it holds vacuously)."]


def _option_evidence_lines() -> list[str]:
    """The measured exit-code histograms of the terminal and first-stage options (shipped evidence file)."""
    from experiments.chapter6_options import EVIDENCE_PATH, evidence_markdown

    if not EVIDENCE_PATH.exists():
        return []
    return ["", *evidence_markdown(json.loads(EVIDENCE_PATH.read_text(encoding="utf-8")))]


def make_chapter6(out: Path, json_path: Path | None = None, *, runs: int = 2, seed: int = 0, cfg: Chapter6Config = Chapter6Config(),
                  workers: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Run (or resume) the study, write the figures, ``chapter6.md`` and the JSON; return the JSON content."""
    import time

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    data = run_chapter6(cfg, runs, seed, out, workers=workers, progress=progress)
    gain = float(ArmModel(get_parameters(cfg.params), 1).tip_gains[0])
    summary = summarize(cfg, data, seed, gain)
    elapsed = time.perf_counter() - t0
    summary["elapsed_s"] = elapsed
    figs = _figures(cfg, data, summary, out, gain)
    (out / "chapter6.md").write_text(_markdown(cfg, summary, figs, elapsed), encoding="utf-8")
    jp = json_path or (out / "chapter6.json")
    tmp = jp.with_suffix(jp.suffix + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2), encoding="utf-8")
    tmp.replace(jp)
    return summary
