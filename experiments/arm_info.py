"""``smpc arm info``: the arm's parameters, inertias and modes as a table or JSON."""

from __future__ import annotations

import math
from typing import Any

from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import FIELD_UNITS, resolve_parameters


def arm_info(params: str | None, n_modes: int) -> dict[str, Any]:
    """Everything ``smpc arm info`` prints, as a JSON-ready dict.

    Keys: ``params`` (``name``, ``values``, ``units``, ``provenance``), ``J``
    (thesis (3.20), used by the model), ``J_with_offsets`` (Section 4.2.2),
    ``modes`` (list of ``index``, ``lambda``, ``omega_rad_s``, ``frequency_hz``,
    ``phi_p_prime_0``, ``phi_c_L``), ``clamped_hub`` (``omega_rad_s``,
    ``frequency_hz``: first frequency with J0 -> inf).
    """
    p = resolve_parameters(params)
    model = ArmModel(p, n_modes)
    wc = model.clamped_frequency()
    return {
        "params": {
            "name": p.name,
            "values": p.as_dict(),
            "units": {k: u for k, (u, _) in FIELD_UNITS.items()},
            "provenance": dict(p.provenance),
        },
        "J": p.J,
        "J_with_offsets": p.J_with_offsets,
        "modes": [
            {
                "index": m.index,
                "lambda": m.lam,
                "omega_rad_s": m.omega,
                "frequency_hz": m.frequency_hz,
                "phi_p_prime_0": m.slope_at_hub,
                "phi_c_L": m.tip_deflection_gain,
            }
            for m in model.modes
        ],
        "clamped_hub": {"omega_rad_s": wc, "frequency_hz": wc / (2 * math.pi)},
    }


def format_arm_info(info: dict[str, Any]) -> str:
    """Human-readable tables of :func:`arm_info`'s result."""
    p = info["params"]
    lines = [f"Parameter set: {p['name']}", ""]
    w = max(len(k) for k in p["values"])
    lines.append(f"  {'field':<{w}}  {'value':>12}  {'unit':<7} source")
    for k, v in p["values"].items():
        lines.append(f"  {k:<{w}}  {v:>12.6g}  {p['units'][k]:<7} {p['provenance'].get(k, '')}")
    lines += [
        "",
        f"J (3.20, used by the model)       = {info['J']:.6g} kg m^2",
        f"J with offsets D1, D2 (4.2.2)     = {info['J_with_offsets']:.6g} kg m^2",
        "",
        f"  {'mode':>4}  {'lambda=bL':>10}  {'omega [rad/s]':>14}  {'f [Hz]':>9}  {'phi_p_prime(0)':>15}  {'phi_c(L)':>10}",
    ]
    for m in info["modes"]:
        lines.append(
            f"  {m['index']:>4}  {m['lambda']:>10.5f}  {m['omega_rad_s']:>14.4f}  {m['frequency_hz']:>9.4f}"
            f"  {m['phi_p_prime_0']:>15.4f}  {m['phi_c_L']:>10.4f}"
        )
    c = info["clamped_hub"]
    lines += ["", f"Clamped hub (J0 -> inf), first mode: {c['omega_rad_s']:.4f} rad/s = {c['frequency_hz']:.4f} Hz"]
    return "\n".join(lines)
