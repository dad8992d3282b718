"""Shared plot style: the thesis's line styles, labels and units.

Thesis conventions (chapter 5 captions): reference black dotted, constrained
MPC blue dashed, LQR red solid, constraints black dashed; sampling-time study
Ts = 0.03 blue dashed, 0.015 green dash-dot, 0.005 red solid.
"""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")  # figures are written to files; no display needed

import matplotlib.pyplot as plt  # noqa: E402

LINE: dict[str, dict[str, Any]] = {
    "reference": {"color": "k", "linestyle": ":", "linewidth": 1.2, "label": "reference"},
    "constraint": {"color": "k", "linestyle": "--", "linewidth": 1.0, "label": "constraint"},
    "mpc": {"color": "tab:blue", "linestyle": "--", "linewidth": 1.6, "label": "constrained MPC"},
    "mpc_unconstrained": {"color": "tab:green", "linestyle": "-", "linewidth": 1.4, "label": "unconstrained MPC"},
    "lqr": {"color": "tab:red", "linestyle": "-", "linewidth": 1.2, "label": "LQR"},
    "pd": {"color": "tab:blue", "linestyle": "-", "linewidth": 1.4, "label": "PD"},
    "Ts=0.03": {"color": "tab:blue", "linestyle": "--", "linewidth": 1.4, "label": "Ts = 0.03 s"},
    "Ts=0.015": {"color": "tab:green", "linestyle": "-.", "linewidth": 1.4, "label": "Ts = 0.015 s"},
    "Ts=0.005": {"color": "tab:red", "linestyle": "-", "linewidth": 1.2, "label": "Ts = 0.005 s"},
}

LABEL = {
    "theta": r"$\theta_{hub}$ [deg]",
    "u": "Ideal torque [N m]",
    "tau": "Actual torque [N m]",
    "w": "Deflection [mm]",
    "t": "Time [s]",
}


def style(name: str, **overrides: Any) -> dict[str, Any]:
    """Keyword arguments for ``plot`` for a named line, with overrides."""
    return {**LINE[name], **overrides}


def new_figure(rows: int, cols: int = 1, *, height: float = 2.2, width: float = 7.0) -> tuple[Any, Any]:
    """A figure with ``rows x cols`` axes sharing the time axis."""
    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3})
    fig, axes = plt.subplots(rows, cols, figsize=(width, height * rows), sharex=True, squeeze=False)
    return fig, axes


def save(fig: Any, path: Any) -> None:
    """Tight layout, 130 dpi PNG, close the figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
