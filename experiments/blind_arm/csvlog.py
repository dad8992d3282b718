"""Writer of the interchange CSV ``t,u,theta,w_tip,ref`` and its JSON sidecar (own code, csv module)."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["write_csv_log", "UNITS"]

UNITS = {"t": "s", "u": "N m", "theta": "rad", "w_tip": "m", "ref": "rad"}
_COLUMNS = ("t", "u", "theta", "w_tip", "ref")


def write_csv_log(path: str | Path, cols: Mapping[str, np.ndarray], sidecar: Mapping[str, Any]) -> Path:
    """Write the five columns of ``cols`` to ``path`` and ``sidecar`` (plus ``Ts``, ``units``) beside it.

    Both files are written to a temporary name and renamed, so a crash leaves no half file.
    The sidecar carries no effect information (the diagnosis must stay blind).
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    t = np.asarray(cols["t"], dtype=float)
    n = t.size
    for c in _COLUMNS:
        a = np.asarray(cols[c], dtype=float)
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise ValueError(f"column {c!r}: expected {n} finite values")
    tmp = p.with_name(f".{p.name}.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(_COLUMNS)
        arrs = [np.asarray(cols[c], dtype=float) for c in _COLUMNS]
        for k in range(n):
            w.writerow([f"{a[k]:.12g}" for a in arrs])
    md = {"Ts": float(f"{np.median(np.diff(t)):.12g}"), "units": dict(UNITS), **dict(sidecar)}
    js = p.with_suffix(".json")
    tmpj = js.with_name(f".{js.name}.tmp")
    tmpj.write_text(json.dumps(md, indent=2) + "\n", encoding="utf-8")
    os.replace(tmpj, js)
    os.replace(tmp, p)
    return p
