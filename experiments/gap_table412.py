"""The thesis's own sim-to-real gap: Table 4.12 (open-loop bang-bang rotations), and what end angles can tell.

Table 4.12 of the thesis (section 4.7.1) gives, for bang-bang torque profiles designed on the model
without friction, the designed hub rotation, the rotation of the full model (with the friction of
Table 4.11) and the mean and standard deviation of the measured rotation over repeated runs. There
are no time series: the multiple-shooting diagnosis of :func:`smpc.gap.diagnose` (localisation per
band, window and regime, fits on training logs, held-out ranking) needs logs (``t, u, theta,
w_tip``), so it cannot be run on this table. What end angles do allow is tested here, with the
measured standard deviations as the noise level:

1. is the gap significant (``z = (model - measured) / SD`` per amplitude)?
2. can one *static* distortion explain it: a constant factor (``measured = c model``: a torque gain
   or a potentiometer scale error; rest-to-rest rotation is linear in the torque for a frictionless
   double integrator) or a constant offset (``measured = model + b``: a sensor offset)? Weighted
   least squares and a chi-square test with 4 degrees of freedom.
3. the shape of the shortfall over the amplitude (``measured / model``), which no single effect of
   the library with a monotonic signature reproduces.

The numbers are the thesis's; nothing here is fitted to our simulator.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["TABLE_4_12", "analyse_table_4_12", "format_table_4_12"]

#: Table 4.12: designed rotation, full-model rotation, measured mean, measured SD [deg]
TABLE_4_12 = {
    "designed_deg": (20.0, 45.0, 60.0, 90.0, 120.0),
    "model_deg": (18.84, 42.70, 58.25, 85.00, 112.00),
    "measured_mean_deg": (10.49, 29.15, 51.60, 69.00, 67.62),
    "measured_sd_deg": (0.2545, 0.4560, 0.4490, 0.46, 2.01),
}


def _wls_fit(x: np.ndarray, y: np.ndarray, sd: np.ndarray, kind: str) -> dict[str, float]:
    w = 1.0 / sd ** 2
    if kind == "scale":  # y = c x
        c = float(np.sum(w * x * y) / np.sum(w * x * x))
        r = (y - c * x) / sd
        par = {"c": c}
    else:  # y = x + b
        b = float(np.sum(w * (y - x)) / np.sum(w))
        r = (y - x - b) / sd
        par = {"b_deg": b}
    chi2 = float(np.sum(r ** 2))
    dof = x.size - 1
    return {**par, "chi2": chi2, "dof": dof, "p_value": float(stats.chi2.sf(chi2, dof)),
            "max_abs_residual_sd": float(np.max(np.abs(r)))}


def analyse_table_4_12(table: dict[str, Any] | None = None, alpha: float = 0.01) -> dict[str, Any]:
    """The three tests of the module docstring on Table 4.12 (or another table with the same keys).

    Returns
    -------
    dict
        ``z`` per amplitude, ``gap_significant`` (Holm-corrected, level ``alpha``), ``ratio`` measured/model,
        ``scale`` and ``offset`` fits with chi-square p-values, ``conclusions`` and ``cannot`` (sentences).
    """
    t = table or TABLE_4_12
    model = np.asarray(t["model_deg"], float)
    meas = np.asarray(t["measured_mean_deg"], float)
    sd = np.asarray(t["measured_sd_deg"], float)
    z = (model - meas) / sd
    p = 2 * stats.norm.sf(np.abs(z))
    order = np.argsort(p)
    holm = np.empty_like(p)
    run = 0.0
    for k, i in enumerate(order):
        run = max(run, min(1.0, (p.size - k) * p[i]))
        holm[i] = run
    ratio = meas / model
    scale = _wls_fit(model, meas, sd, "scale")
    offset = _wls_fit(model, meas, sd, "offset")
    peak = int(np.argmax(ratio))
    conclusions = [
        f"The gap is real: the full model overshoots every measured rotation by {np.min(z):.0f} to {np.max(z):.0f} "
        f"standard deviations of the repeated runs (Holm-corrected p < {alpha:g} for all {z.size}).",
        f"No single static distortion explains it: a constant factor (torque gain or potentiometer scale; best "
        f"c = {scale['c']:.3f}) leaves chi2 = {scale['chi2']:.0f} on {scale['dof']} dof (p = {scale['p_value']:.1e}); "
        f"a constant offset (best b = {offset['b_deg']:.1f} deg) chi2 = {offset['chi2']:.0f} (p = {offset['p_value']:.1e}).",
        f"The shortfall is not monotonic in the amplitude: measured/model = "
        + ", ".join(f"{r:.2f}" for r in ratio)
        + f" (closest to the model at {t['designed_deg'][peak]:.0f} deg). Losses that shrink relative to the move as it grows "
        "(Coulomb friction and stiction against a profile whose torque grows with the amplitude, backlash) explain "
        "the small moves; a loss that grows with the amplitude (the drive's torque limit cutting the larger "
        "profiles' peaks, a cable spring's restoring torque) the large ones; this points to at least two effects.",
        f"The repeatability is good ({np.min(sd[:-1]):.2f}-{np.max(sd[:-1]):.2f} deg SD) except at the largest move "
        f"({sd[-1]:.2f} deg at {t['designed_deg'][-1]:.0f} deg, {sd[-1] / np.max(sd[:-1]):.1f} times more): "
        "consistent with a saturating or position-dependent effect there.",
    ]
    cannot = [
        "Which effects: end angles of five moves cannot separate friction from backlash or a cable spring, nor the "
        "torque limit from a torque gain that depends on the current; every energy-removing effect of the library "
        "lowers the end angle.",
        "Where: without time series there is no band, window or regime to localise (is the loss in the "
        "acceleration or the braking phase, at low speed or at reversals?).",
        "How far a model would shrink the gap on held-out data: the table has one experiment type; a fit to five "
        "numbers with two effects of two parameters each leaves one degree of freedom.",
        "What would: the logged torque and hub angle of these moves (interchange CSV), a second experiment type "
        "(slow constant-velocity sweeps in both directions: Coulomb friction is constant, a cable torque grows "
        "with the angle) and `smpc gap diagnose` on them.",
    ]
    return {"source": "thesis Table 4.12 (section 4.7.1)", "table": {k: list(v) for k, v in t.items()},
            "z": z.tolist(), "p_holm": holm.tolist(), "gap_significant": bool(np.all(holm < alpha)),
            "ratio_measured_model": ratio.tolist(), "scale": scale, "offset": offset,
            "conclusions": conclusions, "cannot": cannot}


def format_table_4_12(res: dict[str, Any]) -> str:
    """A markdown page of :func:`analyse_table_4_12`'s result."""
    t = res["table"]
    lines = ["# Table 4.12: what end angles can tell about the thesis's sim-to-real gap", "",
             "| designed [deg] | model [deg] | measured [deg] | SD [deg] | z | measured/model |", "|---|---|---|---|---|---|"]
    for i in range(len(t["designed_deg"])):
        lines.append(f"| {t['designed_deg'][i]:.0f} | {t['model_deg'][i]:.2f} | {t['measured_mean_deg'][i]:.2f} | "
                     f"{t['measured_sd_deg'][i]:.3f} | {res['z'][i]:.1f} | {res['ratio_measured_model'][i]:.3f} |")
    lines += ["", "## What the tool can conclude", ""] + [f"- {c}" for c in res["conclusions"]]
    lines += ["", "## What it cannot", ""] + [f"- {c}" for c in res["cannot"]]
    return "\n".join(lines) + "\n"


def write_table_4_12(out: str | Path) -> Path:
    """Write ``table412.md`` and ``table412.json`` into ``out``; returns the markdown path."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    res = analyse_table_4_12()
    (d / "table412.json").write_text(json.dumps(res, indent=1) + "\n", encoding="utf-8")
    md = d / "table412.md"
    md.write_text(format_table_4_12(res), encoding="utf-8")
    return md
