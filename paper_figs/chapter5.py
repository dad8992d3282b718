"""Figures 5.1-5.25 (our reproduction), the ``chapter5.md`` table and ``chapter5.json``.

``smpc figs chapter5 [--out DIR] [--json FILE]`` calls :func:`make_chapter5`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from experiments.chapter5 import COMPARISONS, Chapter5Config, Chapter5Results, run_chapter5
from experiments.versions import versions
from paper_figs.style import LABEL, new_figure, save, style
from smpc.simulation import SimulationResult

__all__ = ["make_chapter5", "write_table", "facts"]


def _panels(ax: Any, res: SimulationResult, key: str, *, theta: bool = True) -> None:
    t = res.t_fine
    sig = res.signals_fine
    ax[0, 0].plot(t, np.degrees(sig["theta_fork"]), **style(key))
    ax[1, 0].step(res.t, res.u[:, 0], where="post", **style(key))
    ax[2, 0].plot(t, sig["tau_applied"], **style(key))
    ax[3, 0].plot(t, sig["w_flex"] * 1e3, **style(key))


def _decorate(fig: Any, ax: Any, cfg: Chapter5Config, title: str, tau_max: float | None, w_max_mm: float | None) -> None:
    t_end = cfg.duration_s
    ax[0, 0].axhline(cfg.theta_ref_deg, **style("reference"))
    for row, lim in ((1, tau_max), (3, w_max_mm)):
        if lim is not None:
            ax[row, 0].axhline(lim, **style("constraint"))
            ax[row, 0].axhline(-lim, **style("constraint", label="_nolegend_"))
    for row, lab in enumerate(("theta", "u", "tau", "w")):
        ax[row, 0].set_ylabel(LABEL[lab])
    lo, hi = ax[1, 0].get_ylim()
    if max(abs(lo), abs(hi)) > 1.2:  # a saturating LQR asks for up to 12 N m: keep the constraint readable
        ax[1, 0].set_ylim(max(lo, -1.0), min(hi, 1.0))
        ax[1, 0].set_ylabel(LABEL["u"] + "\n(axis clipped at 1)")
    ax[3, 0].set_xlabel(LABEL["t"])
    ax[3, 0].set_xlim(0, t_end)
    ax[0, 0].legend(loc="lower right", fontsize=7)
    ax[0, 0].set_title(title)


def _deflection_bound_mm(res_metrics: dict[str, Any]) -> float | None:
    return res_metrics.get("deflection_bound_mm")


def make_figures(results: Chapter5Results, out: Path) -> list[Path]:
    """Write one PNG per PD run, per comparison and for the sampling-time study."""
    cfg = results.config
    m = results.metrics
    paths: list[Path] = []
    for name in ("slow", "fast"):
        key = f"pd_{name}"
        if key not in results.runs:
            continue
        fig, ax = new_figure(4)
        _panels(ax, results.runs[key], "pd")
        _decorate(fig, ax, cfg, f"PD {name} (Figures 5.{'1-5.3' if name == 'slow' else '4-5.6'})", None, None)
        p = out / f"pd_{name}.png"
        save(fig, p)
        paths.append(p)
    fig_numbers = {1: "5.7", 2: "5.8-5.10", 3: "5.16-5.19", 4: "5.20-5.22", 5: "5.23-5.25"}
    for c in cfg.comparisons:
        comp = COMPARISONS[c]
        fig, ax = new_figure(4)
        mpc_style = "mpc_unconstrained" if c == 1 else "mpc"
        _panels(ax, results.runs[f"c{c}_mpc"], mpc_style)
        _panels(ax, results.runs[f"c{c}_lqr"], "lqr")
        _decorate(fig, ax, cfg, f"Comparison {c} (Figures {fig_numbers[c]})", comp.tau_max,
                  _deflection_bound_mm(m["comparisons"][str(c)]["mpc"]))
        p = out / f"comparison{c}.png"
        save(fig, p)
        paths.append(p)
    if cfg.sampling_times:
        fig, ax = new_figure(4)
        for Ts in cfg.sampling_times:
            _panels(ax, results.runs[f"ts_{Ts:g}"], f"Ts={Ts:g}")
        bound = m["sampling_study"][f"{cfg.sampling_times[0]:g}"]["deflection_bound_mm"]
        _decorate(fig, ax, cfg, "Sampling-time study, constrained MPC, friction off (Figures 5.11-5.14)",
                  COMPARISONS[2].tau_max, bound)
        p = out / "sampling_study.png"
        save(fig, p)
        paths.append(p)
        # Figure 5.15: zoom on the deflection around its first extreme, samples marked
        fig, ax = new_figure(1, height=3.2)
        res0 = results.runs[f"ts_{cfg.sampling_times[0]:g}"]
        tpk = float(res0.t_fine[int(np.argmax(np.abs(res0.signals_fine["w_flex"])))])
        for Ts in cfg.sampling_times:
            res = results.runs[f"ts_{Ts:g}"]
            key = f"Ts={Ts:g}"
            ax[0, 0].plot(res.t_fine, res.signals_fine["w_flex"] * 1e3, **style(key))
            idx = res.sample_indices_in_fine()
            ax[0, 0].plot(res.t_fine[idx], res.signals_fine["w_flex"][idx] * 1e3, "o", ms=3,
                          color=style(key)["color"], label="_nolegend_")
        ax[0, 0].axhline(bound, **style("constraint"))
        ax[0, 0].axhline(-bound, **style("constraint", label="_nolegend_"))
        ax[0, 0].set_xlim(max(0.0, tpk - 0.15), tpk + 0.35)
        ax[0, 0].set_ylim(-1.35 * bound, 1.35 * bound)
        ax[0, 0].set_ylabel(LABEL["w"])
        ax[0, 0].set_xlabel(LABEL["t"])
        ax[0, 0].set_title("Deflection zoom (Figure 5.15): dots are the sampling instants")
        ax[0, 0].legend(loc="upper right", fontsize=7)
        p = out / "sampling_study_zoom.png"
        save(fig, p)
        paths.append(p)
    return paths


def _fmt_s(v: Any) -> str:
    """A time in seconds, or 'not settled'."""
    t = _fmt(v)
    return t if t == "not settled" else f"{t} s"


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "not settled"
    return format(v, spec)


def facts(m: dict[str, Any]) -> list[tuple[str, bool, str]]:
    """The thesis's statements, each checked on our numbers: (statement, holds, evidence)."""
    out: list[tuple[str, bool, str]] = []
    comps = m["comparisons"]
    d = m.get("comparison1_max_abs_diff")
    if d is not None:
        out.append(("Comparison 1: unconstrained MPC (S = P) and LQR trajectories coincide (max difference < 1e-8)",
                    d < 1e-8, f"max |difference| over states and commands = {d:.2e}"))
    for c in ("2", "4"):
        if c in comps:
            L, M = comps[c]["lqr"], comps[c]["mpc"]
            ok = M["peak_abs_deflection_mm"] < L["peak_abs_deflection_mm"] and M["settling_time_s"] <= L["settling_time_s"]
            out.append((f"Comparison {c}: constrained MPC has a smaller peak deflection than LQR without a longer rest-to-rest time",
                        ok, f"peak |w| {M['peak_abs_deflection_mm']:.1f} vs {L['peak_abs_deflection_mm']:.1f} mm; settling "
                            f"{_fmt_s(M['settling_time_s'])} vs {_fmt_s(L['settling_time_s'])}"))
    for c in ("3", "5"):
        if c in comps:
            L, M = comps[c]["lqr"], comps[c]["mpc"]
            worse = (L["settling_time_s"] > 1.5 * M["settling_time_s"]) or (L["residual_deflection_mm"] > 2 * M["residual_deflection_mm"]) \
                or (abs(L["final_error_deg"]) > 2 * abs(M["final_error_deg"]) and abs(L["final_error_deg"]) > 1.0) \
                or (L["overshoot_deg"] > 2 * M["overshoot_deg"] and L["overshoot_deg"] > 5.0)
            out.append((f"Comparison {c}: the saturated LQR is markedly worse than MPC (1.5x longer settling, or 2x the "
                        "overshoot, residual oscillation or offset)",
                        worse, f"settling {_fmt_s(L['settling_time_s'])} vs {_fmt_s(M['settling_time_s'])}; overshoot "
                               f"{L['overshoot_deg']:.1f} vs {M['overshoot_deg']:.1f} deg; final error "
                                f"{L['final_error_deg']:.2f} vs {M['final_error_deg']:.2f} deg; residual |w| "
                                f"{L['residual_deflection_mm']:.2f} vs {M['residual_deflection_mm']:.2f} mm"))
    st = m.get("sampling_study") or {}
    if st:
        keys = sorted(st, key=lambda k: -float(k))
        at_samples = all(st[k]["violation_fraction_samples"] == 0.0 for k in keys)
        inter = [st[k]["violation_fraction_intersample"] for k in keys]
        shrinking = all(inter[i] >= inter[i + 1] for i in range(len(inter) - 1)) and inter[0] > 0
        out.append(("Sampling-time study: the deflection bound holds at the sampling instants",
                    at_samples, ", ".join(f"Ts={k}: {st[k]['violation_fraction_samples']:.3f}" for k in keys)))
        out.append(("Sampling-time study: it is violated between samples, less as Ts shrinks",
                    shrinking, ", ".join(f"Ts={k}: {st[k]['violation_fraction_intersample']:.3f}" for k in keys)))
    return out


def _kalman_sentence(m: dict[str, Any]) -> str:
    """The commanded-vs-applied torque story, with this run's numbers."""
    comps = m["comparisons"]
    asked = ", ".join(f"C{c} {comps[c]['lqr']['peak_abs_torque_nm']:.2f}" for c in sorted(comps))
    txt = ("The thesis does not say; we reproduce with the commanded torque (what a filter wired to the regulator's "
           f"output receives). The LQR commands far more than the drive's 0.2145 N m at the start (peak N m: {asked}); "
           "during that time the filter predicts an arm much faster than the real one, its velocity estimate runs "
           "ahead, and the LQR brakes too early: final errors [deg] "
           + ", ".join(f"C{c} {comps[c]['lqr']['final_error_deg']:.2f}" for c in sorted(comps))
           + ". MPC never commands more than 0.214 N m, so its filter stays right.")
    ap = m.get("sensitivity", {}).get("kalman_applied_input")
    if ap:
        txt += (" With a filter that predicts with the applied torque (sensitivity table) the LQR settles in "
                + ", ".join(f"C{c} {_fmt_s(ap[c]['lqr']['settling_time_s'])}" for c in sorted(ap))
                + " (MPC: " + ", ".join(f"C{c} {_fmt_s(ap[c]['mpc']['settling_time_s'])}" for c in sorted(ap))
                + "); against it remain the peak deflection (" + ", ".join(
                    f"C{c} {ap[c]['lqr']['peak_abs_deflection_mm']:.0f} vs {ap[c]['mpc']['peak_abs_deflection_mm']:.0f} mm"
                    for c in sorted(ap)) + ") and the overshoot (" + ", ".join(
                    f"C{c} {ap[c]['lqr']['overshoot_deg']:.1f} vs {ap[c]['mpc']['overshoot_deg']:.1f} deg" for c in sorted(ap))
                + "). So part of the LQR's poor showing in the thesis is the estimator, not the control law; the facts "
                  "that fail with this filter are listed above.")
    return txt


def _friction_sentence(m: dict[str, Any]) -> str:
    """Compare final errors with stiction and with Coulomb friction only (numbers from this run)."""
    co = m.get("sensitivity", {}).get("coulomb_only")
    if not co:
        return ""
    parts = []
    for c in sorted(co):
        for ctrl in ("lqr", "mpc"):
            a = m["comparisons"][c][ctrl]["final_error_deg"]
            b = co[c][ctrl]["final_error_deg"]
            parts.append(f"C{c} {ctrl.upper()} {a:.2f} -> {b:.2f}")
    return ("Final errors [deg] with stiction -> Coulomb only: " + "; ".join(parts) + ". Where they do not change, "
            "the hub is not held by stiction at the end of the run but still creeping towards the target, slowed by "
            "its state estimate (the Kalman filter's slowest error pole is "
            f"{m['kalman']['slowest_error_pole']:.3f} per sample, a {m['kalman']['time_constant_s']:.2f} s time constant, "
            "so an estimate spoiled while the command saturated takes seconds to recover).")


def write_table(results: Chapter5Results, path: Path) -> None:
    """Write ``chapter5.md``: the metrics table, the facts with our numbers, and the differences."""
    m = results.metrics
    cfg = results.config
    cols = [("settling_time_s", "settling [s]", ".3g"), ("overshoot_deg", "overshoot [deg]", ".2f"),
            ("final_error_deg", "final error [deg]", ".2f"), ("peak_abs_deflection_mm", "peak abs w(L) [mm]", ".1f"),
            ("residual_deflection_mm", "abs w(L) last 1 s [mm]", ".2f"), ("peak_abs_torque_nm", "peak abs u [N m]", ".3f"),
            ("violation_fraction_samples", "viol. samples", ".3f"), ("violation_fraction_intersample", "viol. inter-sample", ".3f")]
    head = "| case | controller | " + " | ".join(c[1] for c in cols) + " |"
    sep = "|" + "---|" * (len(cols) + 2)
    lines = ["# Chapter 5 reproduction", "",
             f"Generated by `smpc figs chapter5` in {results.elapsed_s:.0f} s. Plant: VirtualRig (default parameters, one "
             f"flexural mode, drive saturation 0.2145 N m, 16-bit sensors), hub friction (tau_s = 0.065, tau_c = 0.0055 N m) "
             f"{'on' if cfg.friction else 'off'} for PD and Comparisons 1-5, off for the sampling-time study. "
             f"Manoeuvre {cfg.theta0_deg:g} -> {cfg.theta_ref_deg:g} deg, {cfg.duration_s:g} s, Kalman filter Q = {cfg.kalman_Q:g} I4, "
             f"R = {cfg.kalman_R:g} I2, N = Nc = {cfg.N}, S = P. Settling: 2 % band (3.6 deg) on the hub angle; 'not settled' "
             "means outside the band at the end of the run. Violations: |chi2| above the comparison's bound (0.1 % tolerance), "
             "on the true state at the sampling instants and as a fraction of time on the fine grid "
             f"({cfg.fine_step_s * 1e3:g} ms); '-' where the comparison has no deflection constraint.", "",
             head, sep]
    def row(case: str, ctrl: str, M: dict[str, Any]) -> str:
        return f"| {case} | {ctrl} | " + " | ".join(_fmt(M.get(k), s) for k, _, s in cols) + " |"
    for name, M in m.get("pd", {}).items():
        lines.append(row("PD", name, M))
    for c, d in m["comparisons"].items():
        for ctrl in ("lqr", "mpc"):
            lines.append(row(f"Comparison {c}", ctrl.upper(), d[ctrl]))
    for Ts, M in m.get("sampling_study", {}).items():
        lines.append(row(f"Ts = {Ts} s", "MPC (Comp. 2)", M))
    from experiments.chapter5 import SENSITIVITIES

    for sens, comps in m.get("sensitivity", {}).items():
        lines += ["", f"### Sensitivity: {SENSITIVITIES[sens]}", "", "Everything else as above.", "", head, sep]
        for c, d in comps.items():
            for ctrl in ("lqr", "mpc"):
                lines.append(row(f"Comparison {c}", ctrl.upper(), d[ctrl]))
    lines += ["", "## The thesis's statements, checked on these numbers", ""]
    for stmt, ok, ev in facts(m):
        lines.append(f"- **{'holds' if ok else 'does NOT hold'}**: {stmt}. ({ev})")
    for sens, comps in m.get("sensitivity", {}).items():
        lines += ["", f"With {SENSITIVITIES[sens]}:", ""]
        for stmt, ok, ev in facts({"comparisons": comps}):
            lines.append(f"- **{'holds' if ok else 'does NOT hold'}**: {stmt}. ({ev})")
    lines += ["", "## Where our numbers differ from the thesis's figures, and why", "",
              "- **Which torque the Kalman filter sees decides how bad the LQR looks.** " + _kalman_sentence(m),
              "- **Friction.** Our rig integrates stiction exactly (zero-velocity events, the d -> 0 limit of Karnopp's "
              "dead zone); the thesis's Simulink Karnopp block, with d = 0.001 deg/s at a fixed step, can hardly ever "
              "detect zero velocity and behaves closer to Coulomb friction alone. " + _friction_sentence(m),
              "- **Constraint violations at the samples in Comparisons 2, 4 and 5** come from friction and estimation: the "
              "Kalman filter's model has no friction, so its predictions (and the MPC's) differ from the rig while the hub "
              "sticks or slips; the thesis reports the same ('the constraints are not always satisfied', 5.6). Without "
              "friction (sampling-time study) the bound holds at every sample.",
              "- **Peak deflection of the LQR** is the same (97.7 mm) in every comparison: each LQR saturates the drive during "
              "the first samples, so the first swing is the bang of 0.2145 N m whatever the weights.",
              "- **The PD runs** use Ts = 0.2 ms (the thesis ran them in continuous time; with the backward-difference "
              "derivative the fast PD is unstable above Ts ~ 0.9 ms). The slow PD stops 11 deg short under stiction; the "
              "fast PD reaches the target but leaves a 12 mm oscillation, the thesis's 'large persisting oscillations'.",
              "", "Figures: " + ", ".join(f"`{p}`" for p in ((["pd_slow.png", "pd_fast.png"] if cfg.pd else [])
                                                              + [f"comparison{c}.png" for c in cfg.comparisons]
                                                              + (["sampling_study.png", "sampling_study_zoom.png"]
                                                                 if cfg.sampling_times else []))),
              ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def _json_safe(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def make_chapter5(out: Path, json_path: Path | None = None, cfg: Chapter5Config = Chapter5Config(), *, progress: bool = True) -> dict[str, Any]:
    """Run chapter 5, write the figures, ``chapter5.md`` and the JSON; return the JSON content.

    In the JSON a ``settling_time_s`` of ``null`` means "not settled within the run"
    (the markdown says so); every number is finite.
    """
    from dataclasses import asdict

    out.mkdir(parents=True, exist_ok=True)
    results = run_chapter5(cfg, progress=progress)
    make_figures(results, out)
    write_table(results, out / "chapter5.md")
    doc = _json_safe({**results.metrics, "facts": [{"statement": s, "holds": ok, "evidence": e} for s, ok, e in facts(results.metrics)],
                      "config": asdict(cfg), "versions": versions(), "elapsed_s": results.elapsed_s})
    jp = json_path or (out / "chapter5.json")
    tmp = jp.with_suffix(jp.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2), encoding="utf-8")
    tmp.replace(jp)
    return doc
