"""The diagnosis as a short markdown page with the figures a person looks at first.

Figures (PNG, matplotlib's Agg backend): measured vs base vs final model on the
windows with the most residual energy, residual spectra with the flagged bands
shaded, the noise model's spectrum against the base residual's (``noise.png``),
residual energy per regime, and the ranking of the candidates.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from smpc.gap.attribution import GapDiagnosis

__all__ = ["write_report"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    """Lay out, write (110 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)


def _overlay(diag: GapDiagnosis, path: Path) -> None:
    plt = _plt()
    base, final = diag.base_predictions, diag.final_predictions
    wins = sorted(diag.localization.of_kind("window"), key=lambda f: -f.statistic)
    wins = [w for w in wins if any(p.data.name == w.log for p in base)][:2] or wins[:2]
    names = base[0].data.output_names
    fig, axes = plt.subplots(len(names), max(1, len(wins)), figsize=(5 * max(1, len(wins)), 2.6 * len(names)), squeeze=False)
    for j, w in enumerate(wins):
        pb = next((p for p in base if p.data.name == w.log), base[0])
        pf = next((p for p in final if p.data.name == pb.data.name), None)
        t = pb.t
        sel = (t >= w.details["t_start"]) & (t <= w.details["t_end"])
        for c, ch in enumerate(names):
            ax = axes[c, j]
            ax.plot(t[sel], pb.y_meas[sel, c], "k.", ms=2, label="measured")
            ax.plot(t[sel], pb.y_pred[sel, c], "b-", lw=1, label="base model")
            if pf is not None and pf is not pb:
                ax.plot(t[sel], pf.y_pred[sel, c], "r--", lw=1, label="with " + "+".join(diag.accepted))
            ax.set_title(f"{pb.data.name} {w.name}: {ch}", fontsize=8)
            ax.set_xlabel("t [s]")
            if c == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _spectra(diag: GapDiagnosis, path: Path) -> None:
    import scipy.signal

    plt = _plt()
    base = diag.base_predictions
    names = base[0].data.output_names
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 3), squeeze=False)
    for c, ch in enumerate(names):
        ax = axes[0, c]
        for p in base:
            f, P = scipy.signal.welch(p.residual[:, c], 1.0 / p.data.Ts, nperseg=min(512, p.residual.shape[0]))
            ax.loglog(f[1:], P[1:] / (2 * p.data.Ts), lw=1, label=p.data.name)  # unit white noise: 2 Ts
        for b in diag.localization.flagged("band"):
            if b.channel == ch:
                ax.axvspan(b.details["f_lo_hz"], b.details["f_hi_hz"], color="orange", alpha=0.3)
        ax.axhline(1.0, color="k", ls=":", lw=1)
        ax.set_title(f"residual spectrum {ch} (1 = noise floor; flagged bands shaded)", fontsize=8)
        ax.set_xlabel("f [Hz]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _noise(diag: GapDiagnosis, path: Path) -> None:
    """Per channel: the base model's residual spectrum on each held-out log (Welch) against the noise model's
    (:meth:`smpc.gap.noise.ChannelNoise.spectrum`), both in output units^2 / Hz."""
    import scipy.signal

    plt = _plt()
    base = diag.base_predictions
    names = base[0].data.output_names
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 3), squeeze=False)
    src = (diag.noise or {}).get("source", "")
    for c, ch in enumerate(names):
        ax = axes[0, c]
        for p in base:
            e = p.residual[:, c] * p.sigma[c]
            f, P = scipy.signal.welch(e, 1.0 / p.data.Ts, nperseg=min(p.length, e.size))
            ax.loglog(f[1:], P[1:], lw=1, label=f"residual {p.data.name}")
            if p.noise is not None:
                ax.loglog(f[1:], p.noise.channels[c].spectrum(f[1:], p.data.Ts), "k--", lw=1.2,
                          label=f"noise model ({src})" if p is base[0] else None)
        ax.set(title=f"{ch}: base residual vs noise model", xlabel="f [Hz]", ylabel="PSD [unit^2/Hz]")
        ax.title.set_fontsize(8)
        ax.legend(fontsize=6)
    _save(fig, path)


def _regimes(diag: GapDiagnosis, path: Path) -> None:
    plt = _plt()
    regs = [r for r in diag.localization.of_kind("regime") if np.isfinite(r.statistic)]
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.bar(range(len(regs)), [r.statistic for r in regs], color=["tab:red" if r.flagged else "tab:gray" for r in regs])
    ax.set_xticks(range(len(regs)), [r.name for r in regs], rotation=45, ha="right", fontsize=7)
    ax.axhline(1.0, color="k", ls=":")
    ax.set_yscale("log")
    ax.set_ylabel("residual energy / floor")
    ax.set_title("base model residual by regime (red: flagged)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ranking(diag: GapDiagnosis, path: Path) -> None:
    plt = _plt()
    rk = list(diag.ranking)
    fig, ax = plt.subplots(figsize=(7, 3))
    if not rk:  # no gap to explain: no candidate was fitted (GapConfig.rank_without_gap)
        ax.text(0.5, 0.5, "no gap to explain: no candidate fitted", ha="center", va="center", transform=ax.transAxes)
    ax.barh(range(len(rk)), [max(r.gap_after, 1e-3) for r in rk], color=["tab:green" if r.accepted else "tab:gray" for r in rk])
    ax.set_yticks(range(len(rk)), [r.effect for r in rk], fontsize=7)
    ax.invert_yaxis()
    ax.axvline(diag.gap_before, color="b", ls="--", label="base")
    ax.axvline(diag.gap_floor, color="k", ls=":", label="noise floor")
    ax.set_xscale("log")
    ax.set_xlabel("held-out gap")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(diag: GapDiagnosis, out_dir: str | Path) -> Path:
    """Write ``report.md`` and its figures into ``out_dir``; returns the markdown path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = {"overlay.png": _overlay, "spectra.png": _spectra, "noise.png": _noise, "regimes.png": _regimes,
            "ranking.png": _ranking}
    for name, fn in figs.items():
        fn(diag, out / name)
    L: list[str] = ["# Sim-to-real gap diagnosis", ""]
    L.append(f"**Verdict: `{diag.verdict}`**" + (f" (forward selection: {' + '.join(diag.accepted)})" if diag.accepted else ""))
    if diag.reason:
        L += ["", f"Why: {diag.reason}."]
    L += ["", f"Gap metric: {diag.metric}.", "",
          f"- held-out gap before: {diag.gap_before:.4g} (noise floor {diag.gap_floor:.3g})"]
    if diag.noise:
        chans = "; ".join(f"{ch}: sd {c['std']:.3g}" + (f", AR({c['order']}) {', '.join(f'{a:.3g}' for a in c['ar'])}"
                                                         if c["order"] else ", white")
                          for ch, c in diag.noise["channels"].items())
        L.append(f"- noise model: `{diag.noise['source']}` ({diag.noise.get('detail', '')}); {chans}")
    if diag.detectable:
        L.append("- smallest detectable held-out excess [floor units]: "
                 + ", ".join(f"{ch} {x:.3g}" for ch, x in diag.detectable.items()))
    if diag.power and diag.power.get("not_ruled_out"):
        L.append("- effects these logs could not show at their smallest physical size (not ruled out): "
                 + ", ".join(diag.power["not_ruled_out"]))
    for s in diag.steps:
        share = (f"; {s.effect}'s share: {100 * s.increment:.1f} % added by this step, {100 * s.given_others:.1f} % "
                 "beyond the other named effects" if s.increment is not None and s.given_others is not None
                 and len(diag.steps) > 1 else "")
        L.append(f"- after {' + '.join(s.effects)}: {s.gap_after:.4g} (shrink {100 * s.shrink:.1f} %, "
                 f"closes {100 * s.closure:.1f} % of the gap down to the noise floor{share})")
    if diag.horizon:
        h = diag.horizon
        pars = ", ".join(f"{k.split('.', 1)[1]}={v:.4g}" for k, v in h["params"].items())
        L.append(f"- over segments of {1e3 * h['segment_s']:.4g} ms, the fitted model's predictability horizon "
                 f"({h['unpredictable_segments']} of {h['segments']} held-out segments unpredictable over the standard "
                 f"length), base and refitted model: {h['gap_before']:.4g} -> {h['gap_after']:.4g} (noise floor "
                 f"{h['gap_floor']:.3g}), closes {100 * h['closure_to_floor']:.1f} % of the gap down to the noise floor; "
                 f"refitted {pars}")
    if diag.confounded:
        L += ["", "## Confounded candidates"]
        for a, b in diag.confounded:
            L.append(f"- `{a}` and `{b}` explain the held-out data equally well; to separate them: "
                     f"{diag.separating.get(f'{a}|{b}', '')}")
    L += ["", "## Where (base model)", "", "![overlay](overlay.png)", "", "![spectra](spectra.png)", "",
          "![noise](noise.png)", "",
          "![regimes](regimes.png)", "", "| kind | name | log | channel | statistic | p (adjusted) |", "|---|---|---|---|---|---|"]
    for f in diag.localization.flagged():
        L.append(f"| {f.kind} | {f.name} | {f.log} | {f.channel} | {f.statistic:.3g} | {f.p_adjusted:.2g} |")
    if not diag.localization.flagged():
        L.append("| (nothing flagged) | | | | | |")
    L += ["", f"Tests corrected together by {'Holm' if diag.localization.correction == 'holm' else 'Benjamini-Hochberg'} "
          f"at alpha = {diag.localization.alpha}.", "", "## Which (ranking, held-out)", "", "![ranking](ranking.png)", "",
          "| effect | gap after | shrink | closure | per flagged channel | dBIC | improves | accepted | parameters |",
          "|---|---|---|---|---|---|---|---|---|"]
    if not diag.ranking:
        L.append("| (no candidate fitted: no gap to explain) | | | | | | | | |")
    for r in diag.ranking:
        pars = ", ".join(f"{k.split('.', 1)[1]}={v:.4g}" for k, v in r.params.items())
        chans = ", ".join(f"{c} {100 * v:.0f} %" + (" (cannot act on it)" if c in r.cannot_reach else "")
                          for c, v in r.channel_closure.items())
        L.append(f"| {r.effect} | {r.gap_after:.4g} | {100 * r.shrink:.1f} % | {100 * r.closure:.1f} % | {chans} | {r.delta_bic:.4g} | "
                 f"{'; '.join(r.improves)} | {'yes' if r.accepted else 'no'} | {pars} |")
    md = out / "report.md"
    md.write_text("\n".join(L) + "\n", encoding="utf-8")
    return md
