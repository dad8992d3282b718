"""Summary, table, figure and JSON of ``smpc study peer`` (:mod:`experiments.peer_study`).

Violation of a constraint ``d' v <= b`` at a step: ``d' v > b + 1e-4 max(1, |b|)`` (states at steps ``1..T``, inputs at
``0..T-1``), counted over the runs; each step's probability has a Clopper-Pearson interval. The
table gives per constraint the *worst step* (largest estimate; its interval), and ``joint`` the
worst step of "some state constraint violated" (what ampyc's PRS bounds, ``P(x(k) notin X) <= p``).
A controller *holds p* at a law when no interval lies wholly above ``p`` (the data do not reject
it); the worst of ``T`` steps is biased upward, so a flag errs against the controller.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from experiments.peer_study import PeerConfig, load_runs, run_study
from plants.ampyc_linear import segway_constraints, segway_weights
from smpc.constraints import ChanceConstraint
from smpc.errors import ValidationError
from smpc.montecarlo.stats import bootstrap_mean, clopper_pearson

__all__ = ["violation_counts", "summarise_law", "make_peer", "format_markdown"]

_LABELS = {"smpc_sdp": "ours: SDP SMPC (P4 + Alg. 1)", "smpc_qp": "ours: tightened QP SMPC",
           "ampyc_prs_ri": "ampyc: PRS SMPC, recovery init.", "ampyc_prs_if": "ampyc: PRS SMPC, indirect feedback",
           "ampyc_ct": "ampyc: constraint-tightening SMPC"}


def violation_counts(x: NDArray, u: NDArray, constraints: Sequence[ChanceConstraint],
                     tolerance: float = 0.0) -> tuple[NDArray, NDArray]:
    """Per constraint and step, the number of runs violating it (``d' v > b + tolerance max(1, |b|)``).

    Parameters
    ----------
    x : (R, T+1, n) array
        States of ``R`` runs.
    u : (R, T, m) array
        Inputs.
    constraints : sequence of ChanceConstraint
        ``P(d' v >= b) <= p``.
    tolerance : float
        Relative slack that is not counted (a QP solver's accuracy: OSQP returns ``u = -5.00006`` on
        ``|u| <= 5``).

    Returns
    -------
    counts : (c, T) int array
        Runs violating constraint ``j`` at its ``t``-th step (states: ``x(t+1)``; inputs: ``u(t)``).
    joint : (T,) int array
        Runs with some state constraint violated at ``x(t+1)``.
    """
    T = u.shape[1]
    counts = np.zeros((len(constraints), T), dtype=np.int64)
    joint = np.zeros((x.shape[0], T), dtype=bool)
    for j, c in enumerate(constraints):
        v = (x[:, 1:] if c.on == "state" else u) @ c.direction
        viol = v > c.bound + tolerance * max(1.0, abs(c.bound))
        counts[j] = viol.sum(axis=0)
        if c.on == "state":
            joint |= viol
    return counts, joint.sum(axis=0)


def _worst(counts: NDArray, n: int, p: float, conf: float) -> dict[str, Any]:
    t = int(np.argmax(counts))
    k = int(counts[t])
    lo, hi = clopper_pearson(k, n, conf)
    return {"step": t + 1, "k": k, "n": n, "p_hat": k / n, "ci_low": lo, "ci_high": hi, "above_design": bool(lo > p)}


def summarise_law(config: PeerConfig, out: Path, law: str, *, partial: bool = False) -> dict[str, Any]:
    """Per controller: violations (worst step and per step), cost, step times, relaxations and fallbacks."""
    runs = list(load_runs(config, out, law, partial=partial))
    n = len(runs)
    if n == 0:
        raise ValidationError("runs", f"no stored run of law {law!r} in {out}")
    cons = segway_constraints(config.plant, config.probability)
    Q, R = segway_weights(config.plant)
    p, conf = config.probability, config.confidence
    res: dict[str, Any] = {}
    for c in config.controllers:
        x = np.stack([r[f"{c}_x"] for r in runs])
        u = np.stack([r[f"{c}_u"] for r in runs])
        t = np.concatenate([r[f"{c}_t"] for r in runs])
        rel = np.stack([r[f"{c}_relaxed"] for r in runs])
        fb = np.stack([r[f"{c}_fallback"] for r in runs])
        counts, joint = violation_counts(x, u, cons, config.tolerance)
        per = {cn.name: _worst(counts[j], n, p, conf) for j, cn in enumerate(cons)}
        cost = (np.einsum("rti,ij,rtj->r", x[:, :-1], Q, x[:, :-1]) + np.einsum("rti,ij,rtj->r", u, R, u))
        bs = bootstrap_mean(cost, seed=config.seed, confidence=conf)
        jw = _worst(joint, n, p, conf)
        res[c] = {
            "violation": per, "joint_state": jw,
            "holds_p": not (any(v["above_design"] for v in per.values()) or (c.startswith("ampyc_prs") and jw["above_design"])),
            "per_step_counts": {cn.name: counts[j].tolist() for j, cn in enumerate(cons)},
            "per_step_joint": joint.tolist(),
            "cost": {"mean": bs.mean, "ci_low": bs.ci_low, "ci_high": bs.ci_high},
            "step_time_ms": {"median": 1e3 * float(np.median(t)), "p99": 1e3 * float(np.percentile(t, 99)),
                             "max": 1e3 * float(t.max())},
            "relaxed_steps": float(rel.mean()), "fallback_steps": float(fb.mean()),
            "runs_with_relaxation": float(rel.any(axis=1).mean()), "runs_with_fallback": float(fb.any(axis=1).mean()),
            "position_max_deg": {"median": float(np.rad2deg(np.median(x[:, :, 0].max(axis=1)))),
                                 "p99": float(np.rad2deg(np.percentile(x[:, :, 0].max(axis=1), 99)))},
        }
    base = "ampyc_prs_ri" if "ampyc_prs_ri" in res else next(iter(res))
    for c, r in res.items():  # interleaved in one process (every run steps every controller): ratios are fair
        r["step_time_ratio"] = {"baseline": base, "median": r["step_time_ms"]["median"] / res[base]["step_time_ms"]["median"]}
    return {"runs": n, "controllers": res}


def _ci(v: dict[str, Any]) -> str:
    return f"{v['p_hat']:.3f} [{v['ci_low']:.3f}, {v['ci_high']:.3f}]" + (" **>p**" if v["above_design"] else "")


def format_markdown(doc: dict[str, Any]) -> str:
    """The tables of the study (one per noise law)."""
    cfg = doc["config"]
    lines = [f"Design: P(violation) <= p = {cfg['probability']} per constraint and step (ampyc: P(x(k) in X) >= "
             f"{1 - cfg['probability']:.2f} jointly); {cfg['runs']} runs per law, {cfg['plant']['steps']} steps, "
             f"N = {cfg['plant']['horizon']}, x0 = {tuple(cfg['plant']['x0_deg'])} deg, deg/s, bounds |x1| <= "
             f"{cfg['plant']['position_bound_deg']} deg, |x2| <= {cfg['plant']['velocity_bound_deg']} deg/s, "
             f"|u| <= {cfg['plant']['input_bound']}, two-point q = {cfg['two_point_q']}, seed {cfg['seed']}. Cells: worst-step violation probability "
             f"[{cfg['confidence']:.0%} Clopper-Pearson]; **>p**: the interval lies above p.", ""]
    for law, s in doc["laws"].items():
        names = list(next(iter(s["controllers"].values()))["violation"])
        lines += [f"### noise: {law} ({s['runs']} of {cfg['runs']} runs)", "",
                  "| controller | " + " | ".join(names) + " | joint (states) | holds p | cost mean [CI] "
                  "| step ms median / p99 | median step time ratio | relaxed steps | fallback steps |",
                  "|---" * (len(names) + 8) + "|"]
        for c, r in s["controllers"].items():
            cost = r["cost"]
            cells = [_ci(r["violation"][nm]) for nm in names]
            lines.append(f"| {_LABELS.get(c, c)} | " + " | ".join(cells) + f" | {_ci(r['joint_state'])} | "
                         f"{'yes' if r['holds_p'] else '**no**'} | {cost['mean']:.2f} [{cost['ci_low']:.2f}, "
                         f"{cost['ci_high']:.2f}] | {r['step_time_ms']['median']:.1f} / {r['step_time_ms']['p99']:.1f} | "
                         f"{r['step_time_ratio']['median']:.3g} x {r['step_time_ratio']['baseline']} | "
                         f"{100 * r['relaxed_steps']:.1f} % | {100 * r['fallback_steps']:.2f} % |")
        lines.append("")
    return "\n".join(lines)


def _figure(doc: dict[str, Any], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    laws = list(doc["laws"])
    p, conf = doc["config"]["probability"], doc["config"]["confidence"]
    fig, axes = plt.subplots(1, len(laws), figsize=(4.6 * len(laws), 3.6), sharey=True, squeeze=False)
    for ax, law in zip(axes[0], laws):
        s = doc["laws"][law]
        n = s["runs"]
        ctrls = list(s["controllers"].items())
        k_all = np.array([r["per_step_joint"] for _, r in ctrls])
        active = np.flatnonzero(k_all.any(axis=0))
        last = int(active[-1]) + 1 if active.size else 1
        shown = min(k_all.shape[1], max(last + 3, 8))
        steps = np.arange(1, shown + 1)
        for i, (c, r) in enumerate(ctrls):  # each controller's estimate and 95 % interval, side by side per step
            k = k_all[i, :shown]
            ci = np.array([clopper_pearson(int(v), n, conf) for v in k])
            dx = (i - (len(ctrls) - 1) / 2) * 0.14
            ax.errorbar(steps + dx, k / n, yerr=[k / n - ci[:, 0], ci[:, 1] - k / n], fmt="o", ms=3, lw=1,
                        capsize=1.5, label=_LABELS.get(c, c))
        ax.axhline(p, color="k", ls="--", lw=1, label=f"design p = {p}")
        ax.set_title(f"{law} noise ({n} runs)")
        ax.set_xlabel("step k")
    axes[0][0].set_ylabel("P(some state constraint violated at x(k))\n(estimate, 95 % Clopper-Pearson)")
    axes[0][0].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _versions() -> dict[str, str]:
    from importlib import metadata

    from experiments.versions import versions

    v = versions()
    for name in ("ampyc", "osqp", "casadi", "polytope"):
        try:
            v[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            v[name] = "not installed"
    return v


def make_peer(config: PeerConfig, out: Path, json_path: Path | None = None, *, workers: int = 1,
              progress: bool = True, simulate: bool = True) -> dict[str, Any]:
    """Run (resuming) and summarise the study; writes ``peer.md``, ``peer.json`` and ``peer.png`` in ``out``.

    ``simulate=False`` summarises the runs stored so far (each law's count is in its table heading
    and in ``laws.<law>.runs`` of the JSON, against ``config.runs``).
    """
    out = Path(out)
    simulated = run_study(config, out, workers=workers, progress=progress) if simulate else 0
    doc: dict[str, Any] = {"config": config.to_dict(), "versions": _versions(),
                           "seeds": {"root": config.seed, "run_seed": "SeedSequence(root, spawn_key=(law index, run))",
                                     "law_index": {law: i for i, law in enumerate(("gaussian", "uniform", "two_point"))}},
                           "simulated_now": simulated,
                           "laws": {}, "laws_without_runs": []}
    for law in config.laws:
        try:
            doc["laws"][law] = summarise_law(config, out, law, partial=not simulate)
        except ValidationError:
            if simulate:
                raise
            doc["laws_without_runs"].append(law)
    doc["figure"] = str(out / "peer.png")
    _figure(doc, out / "peer.png")
    (out / "peer.md").write_text(format_markdown(doc) + "\n")
    jp = json_path or out / "peer.json"
    jp.parent.mkdir(parents=True, exist_ok=True)
    jp.write_text(json.dumps(doc, indent=1, default=_json_default))
    return doc


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return None if math.isnan(o) else float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
