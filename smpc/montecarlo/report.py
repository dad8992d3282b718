"""``smpc mc report DIR``: plots and a markdown summary of a finished study.

Writes into the study directory:

* ``violation_<controller>.png``: per constraint, the empirical violation probability per time
  step with its Clopper-Pearson band and the design level p (dashed);
* ``exit_codes.png``: exit-code histogram per controller (Figure 6.5 style, codes 0-6), when any
  controller reports exit codes;
* ``cost_hist.png``, ``peaks_hist.png``, ``settling_hist.png``: histograms of the per-run metrics;
* ``solve_time_hist.png``: controller step times (from ``timings.npz``);
* ``report.md``: the overall violation table next to p (flagged rows: the interval lies above
  p), exit codes, failed runs, metric means with bootstrap intervals, solve times.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from smpc.errors import ValidationError

__all__ = ["make_report"]


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _hist(ax: Any, v: np.ndarray, bins: int, label: str) -> None:
    """``ax.hist`` that survives a (numerically) zero data range."""
    try:
        ax.hist(v, bins=bins, alpha=0.5, label=label)
    except ValueError:
        ax.hist(v, bins=1, alpha=0.5, label=label)


def _save(fig: Any, d: Path, name: str, figures: list[str]) -> None:
    """Write ``fig`` to ``d / name`` (110 dpi), close it and list it in ``figures``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(d / name, dpi=110)
    plt.close(fig)
    figures.append(name)


def _violation_figures(d: Path, summary: dict[str, Any], res: dict[str, np.ndarray], figures: list[str]) -> None:
    """``violation_<controller>.png``: per constraint, p_hat per step, its Clopper-Pearson band and the design p."""
    import matplotlib.pyplot as plt

    cons = summary["constraints"]
    K = int(summary["steps"])
    Ts = float(summary["Ts"])
    for c in summary["controllers"]:
        nc = max(1, len(cons))
        fig, axes = plt.subplots(nc, 1, figsize=(7, 1.9 * nc + 0.6), sharex=True, squeeze=False)
        for j, con in enumerate(cons):
            ax = axes[j, 0]
            t = Ts * (np.arange(K) + (0 if con["signal"] == "input" else 1))
            ph = res[f"{c}/violation_p_hat"][j]
            ax.fill_between(t, res[f"{c}/violation_ci_low"][j], res[f"{c}/violation_ci_high"][j], step="mid",
                            alpha=0.3, color="C0", label=f"{int(summary['confidence'] * 100)} % Clopper-Pearson")
            ax.step(t, ph, where="mid", color="C0", lw=1.0, label="empirical")
            ax.axhline(con["p"], color="C3", ls="--", lw=1.0, label=f"design p = {con['p']}")
            ax.set_ylim(-0.02, 1.02)
            ax.set_ylabel(f"P({con['name']} viol.)")
            if j == 0:
                ax.legend(loc="upper right", fontsize=7)
        axes[-1, 0].set_xlabel("t [s]")
        fig.suptitle(f"{summary['study']}: {c}, {summary['runs']} runs")
        _save(fig, d, f"violation_{c}.png", figures)


def _exit_code_figure(d: Path, summary: dict[str, Any], figures: list[str]) -> None:
    """``exit_codes.png`` (Figure 6.5 style, codes 0-6 and failed), when any controller reports exit codes."""
    import matplotlib.pyplot as plt

    ec = summary.get("exit_code_counts", {})
    with_codes = [c for c in summary["controllers"] if ec.get(c)]
    if not with_codes:
        return
    fig, ax = plt.subplots(figsize=(6, 3))
    width = 0.8 / len(with_codes)
    for i, c in enumerate(with_codes):
        counts = [ec[c][str(k)] for k in range(7)] + [ec[c].get("failed", 0)]
        ax.bar(np.arange(8) + i * width, counts, width, label=c)
    ax.set_xticks(np.arange(8) + 0.4 - width / 2, [str(k) for k in range(7)] + ["failed"])
    ax.set_xlabel("exit code (Table 6.1)")
    ax.set_ylabel("steps")
    ax.legend(fontsize=8)
    _save(fig, d, "exit_codes.png", figures)


def _metric_histogram(d: Path, ctrls: list[str], res: dict[str, np.ndarray], fname: str, key: str, xlabel: str,
                      figures: list[str]) -> None:
    """``fname``: histogram per controller of the per-run metric ``key`` (finite values; none: no figure)."""
    import matplotlib.pyplot as plt

    vals = {c: res[f"{c}/{key}"] for c in ctrls}
    vals = {c: v[np.isfinite(v)] for c, v in vals.items()}
    if not any(v.size for v in vals.values()):
        return
    fig, ax = plt.subplots(figsize=(6, 3))
    for c, v in vals.items():
        if v.size:
            _hist(ax, v, 30, c)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("runs")
    ax.legend(fontsize=8)
    _save(fig, d, fname, figures)


def _peaks_figure(d: Path, summary: dict[str, Any], res: dict[str, np.ndarray], figures: list[str]) -> None:
    """``peaks_hist.png``: per constraint, histograms of max |signal| per run with the bound (dashed)."""
    import matplotlib.pyplot as plt

    cons = summary["constraints"]
    if not cons:
        return
    fig, axes = plt.subplots(1, len(cons), figsize=(3 * len(cons), 2.8), squeeze=False)
    for j, con in enumerate(cons):
        ax = axes[0, j]
        for c in summary["controllers"]:
            v = res[f"{c}/peak"][:, j]
            v = v[np.isfinite(v)]
            if v.size:
                _hist(ax, v, 25, c)
        bound = max(abs(float(b)) for b in (con["lower"], con["upper"]) if isinstance(b, (int, float)) and math.isfinite(b))
        ax.axvline(bound, color="C3", ls="--", lw=1.0)
        ax.set_xlabel(f"max |{con['name']}|")
    axes[0, 0].set_ylabel("runs")
    axes[0, -1].legend(fontsize=7)
    _save(fig, d, "peaks_hist.png", figures)


def _solve_time_figure(d: Path, ctrls: list[str], timings: dict[str, np.ndarray], figures: list[str]) -> None:
    """``solve_time_hist.png``: controller step times [ms] (a batched controller's amortised time as a line)."""
    import matplotlib.pyplot as plt

    stored = {c: timings.get(f"{c}/solve_time_s") for c in ctrls}
    st = {c: v[np.isfinite(v)].ravel() * 1e3 for c, v in stored.items() if v is not None}
    if not any(v.size for v in st.values()):
        return
    fig, ax = plt.subplots(figsize=(6, 3))
    for c, v in st.items():
        if v.size and np.ptp(v) > 0:
            _hist(ax, v, 40, c)
        elif v.size:
            ax.axvline(float(v[0]), label=f"{c} (batched, amortised)")
    ax.set_xlabel("controller step time [ms]")
    ax.set_ylabel("steps")
    ax.legend(fontsize=8)
    _save(fig, d, "solve_time_hist.png", figures)


def _violation_lines(summary: dict[str, Any]) -> list[str]:
    """The overall violation table of ``report.md`` (flagged: the interval lies above p at some steps)."""
    ctrls = list(summary["controllers"])
    lines = ["## Violation probability (overall: violated at some step of the run)", "",
             "| controller | constraint | p (design) | p_hat | CI low | CI high | n | max over steps of p_hat | steps with CI above p |",
             "|---|---|---|---|---|---|---|---|---|"]
    ps = summary["violation_per_step"]
    for v in summary["violation"]:
        steps = [s for s in ps if s["controller"] == v["controller"] and s["constraint"] == v["constraint"]]
        pmax = max((s["p_hat"] for s in steps if s["p_hat"] is not None), default=None)
        above = sum(1 for s in steps if s["above_design"])
        flag = f" (interval above p at {above} steps)" if above else ""
        lines.append(f"| {v['controller']} | {v['constraint']} | {v['p_design']} | {_fmt(v['p_hat'])} | "
                     f"{_fmt(v['ci_low'])} | {_fmt(v['ci_high'])} | {v['n']} | {_fmt(pmax)} | "
                     f"{'**' if above else ''}{above} of {len(steps)}{'**' if above else ''}{flag} |")
    lines += ["", "The chance constraints (6.2) bound the probability *per time step*; the per-step "
              "estimates are plotted in " + ", ".join(f"`violation_{c}.png`" for c in ctrls) + ".", ""]
    return lines


def _outcome_lines(summary: dict[str, Any]) -> list[str]:
    """Exit codes, step statuses, failed runs and the solver-fault table of ``report.md``."""
    ctrls = list(summary["controllers"])
    ec = summary.get("exit_code_counts", {})
    lines = ["## Exit codes (Table 6.1), counted over all steps", ""]
    for c in ctrls:
        e = ec.get(c)
        lines.append(f"- {c}: " + ("none reported" if not e else ", ".join(f"{k}: {e[k]}" for k in sorted(e))))
    lines += ["", "## Step statuses", ""]
    for c in ctrls:
        lines.append(f"- {c}: " + ", ".join(f"{k}: {n}" for k, n in summary["status_counts"][c].items()))
    lines += ["", "## Failed runs and solver faults", ""]
    fr = summary.get("failed_runs", {})
    if not any(fr.get(c) for c in ctrls):
        lines.append("No run failed.")
    for c in ctrls:
        for f in fr.get(c, []):
            lines.append(f"- {c} run {f['run']}: {f['error']}")
    sf = summary.get("solver_faults", {})
    if sf:
        lines += ["", "The intervals above are computed on the finished runs only.", "",
                  "| controller | runs finished | runs failed | solver errors | steps with errors | retries |",
                  "|---|---|---|---|---|---|"]
        for c in ctrls:
            f = sf.get(c, {})
            lines.append(f"| {c} | {f.get('runs_finished', '')} | {f.get('runs_failed', '')} | {f.get('solver_errors', '')} | "
                         f"{f.get('steps_with_solver_errors', '')} | {f.get('retries', '')} |")
    return lines


def _metric_lines(summary: dict[str, Any]) -> list[str]:
    """The metric table (bootstrap intervals) and the solve-time table [ms] of ``report.md``."""
    ctrls = list(summary["controllers"])
    lines = ["", "## Metrics (mean, bootstrap 95 % interval)", "", "| controller | metric | mean | CI low | CI high | n |",
             "|---|---|---|---|---|---|"]
    for c in ctrls:
        m = summary["metrics"][c]
        rows = [("cost", m["cost"]), ("settling time [s]", m["settling_time_s"])]
        rows += [(f"peak abs {k}", v) for k, v in m["peak"].items()]
        for label, b in rows:
            lines.append(f"| {c} | {label} | {_fmt(b['mean'])} | {_fmt(b['ci_low'])} | {_fmt(b['ci_high'])} | {b['n']} |")
        if m["settling_time_s"].get("settled_fraction") is not None:
            lines.append(f"| {c} | settled fraction | {_fmt(m['settling_time_s']['settled_fraction'])} | | | |")
    lines += ["", "## Solve times per step [ms]", "", "| controller | mean | median | p95 | p99 | max |", "|---|---|---|---|---|---|"]
    for c in ctrls:
        s = summary["solve_time_s"].get(c, {})
        if s.get("n"):
            lines.append(f"| {c} | " + " | ".join(_fmt(1e3 * s[k]) for k in ("mean", "median", "p95", "p99", "max")) + " |")
    return lines


def make_report(out_dir: str | Path) -> Path:
    """Render the plots and ``report.md`` of the study in ``out_dir``; returns the markdown path.

    Raises
    ------
    ValidationError
        Field ``DIR``: no ``results.npz`` / ``summary.json`` (the study has not finished).
    """
    import matplotlib

    matplotlib.use("Agg")

    d = Path(out_dir)
    if not (d / "results.npz").is_file() or not (d / "summary.json").is_file():
        raise ValidationError("DIR", f"{d} has no results.npz/summary.json: run 'smpc mc run ... --out {d}' first")
    summary = json.loads((d / "summary.json").read_text(encoding="utf-8"))
    figures: list[str] = []
    with np.load(d / "results.npz", allow_pickle=False) as z:
        res = {k: z[k] for k in z.files}
    timings: dict[str, np.ndarray] = {}
    if (d / "timings.npz").is_file():
        with np.load(d / "timings.npz", allow_pickle=False) as z:
            timings = {k: z[k] for k in z.files}
    ctrls = list(summary["controllers"])
    K = int(summary["steps"])
    Ts = float(summary["Ts"])

    _violation_figures(d, summary, res, figures)
    _exit_code_figure(d, summary, figures)
    _metric_histogram(d, ctrls, res, "cost_hist.png", "cost", "cost  sum (x-r)'Q(x-r) + u'Ru", figures)
    _metric_histogram(d, ctrls, res, "settling_hist.png", "settling_time_s", "settling time [s]", figures)
    _peaks_figure(d, summary, res, figures)
    _solve_time_figure(d, ctrls, timings, figures)

    lines = [f"# Monte Carlo study `{summary['study']}`", "",
             f"{summary['runs']} runs x {K} steps (Ts = {Ts} s), seed {summary['seed']}; "
             f"controllers: {', '.join(ctrls)}; runners: "
             + ", ".join(f"{k}: {v}" for k, v in summary.get("runners", {}).items()) + ".", ""]
    lines += _violation_lines(summary) + _outcome_lines(summary) + _metric_lines(summary)
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    md = d / "report.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    return md
