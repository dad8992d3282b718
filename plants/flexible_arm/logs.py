"""The rig-log interchange format: a CSV a real rig's DAQ can also write.

CSV with header ``t,u,theta,w_tip`` and an optional fifth column ``ref``:

=======  =====  ==========================================================
column   unit   meaning
=======  =====  ==========================================================
t        s      sample time, uniform sampling, strictly increasing
u        N m    commanded torque *before* the drive's saturation
theta    rad    hub angle (potentiometer)
w_tip    m      tip deflection, sign convention of REFERENCE.md
ref      rad    hub-angle reference (optional)
=======  =====  ==========================================================

An optional JSON sidecar with the same stem (``run.csv`` -> ``run.json``)
holds metadata: ``Ts``, ``controller``, ``effects``, ``seed``, ``versions``,
``units``... Files are written atomically (temporary file, then rename), so a
crash never leaves a half-written log behind. Readers validate the header,
the values, the sampling and the units and refuse bad files with a message
that names the column.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError

__all__ = ["RigLog", "write_log", "read_log", "LOG_COLUMNS", "LOG_UNITS", "log_from_simulation"]

LOG_COLUMNS = ("t", "u", "theta", "w_tip")
LOG_UNITS: Mapping[str, str] = {"t": "s", "u": "N m", "theta": "rad", "w_tip": "m", "ref": "rad"}
_W_TIP_MAX = 0.387  # no deflection exceeds the beam length: larger values mean mm
_THETA_MAX = 20 * math.pi  # ten turns: larger values mean degrees
_U_MAX = 50.0  # N m; the drive gives 0.214: larger values mean mN m or amperes


@dataclass(frozen=True)
class RigLog:
    """One logged experiment (arrays of equal length K, SI units).

    Attributes
    ----------
    t, u, theta, w_tip : (K,) arrays
        Columns of the CSV.
    ref : (K,) array or None
        Optional reference column.
    metadata : dict
        Sidecar content (empty when there is none).
    """

    t: NDArray[np.float64]
    u: NDArray[np.float64]
    theta: NDArray[np.float64]
    w_tip: NDArray[np.float64]
    ref: NDArray[np.float64] | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cols = {"t": self.t, "u": self.u, "theta": self.theta, "w_tip": self.w_tip}
        if self.ref is not None:
            cols["ref"] = self.ref
        K = None
        for name, v in cols.items():
            a = np.asarray(v, dtype=float).reshape(-1)
            if K is None:
                K = a.size
            elif a.size != K:
                raise ValidationError(name, f"expected {K} values (as many as t), got {a.size}")
            if not np.all(np.isfinite(a)):
                bad = int(np.flatnonzero(~np.isfinite(a))[0])
                raise ValidationError(name, f"non-finite value in row {bad + 1}")
            object.__setattr__(self, name, a)
        if K is None or K < 2:
            raise ValidationError("t", "a log needs at least 2 samples")
        dt = np.diff(self.t)
        if np.any(dt <= 0):
            bad = int(np.flatnonzero(dt <= 0)[0])
            raise ValidationError("t", f"must be strictly increasing (row {bad + 2})")
        Ts = float(np.median(dt))
        if np.max(np.abs(dt - Ts)) > 1e-6 * Ts + 1e-9:
            bad = int(np.argmax(np.abs(dt - Ts)))
            raise ValidationError("t", f"sampling is not uniform: step {dt[bad]:.6g} s at row {bad + 2} vs median {Ts:.6g} s")
        if np.max(np.abs(self.w_tip)) > _W_TIP_MAX:
            raise ValidationError("w_tip", f"values up to {np.max(np.abs(self.w_tip)):.4g} exceed the beam length {_W_TIP_MAX} m: expected metres (mm given?)")
        if np.max(np.abs(self.theta)) > _THETA_MAX:
            raise ValidationError("theta", f"values up to {np.max(np.abs(self.theta)):.4g} exceed ten turns: expected radians (degrees given?)")
        if np.max(np.abs(self.u)) > _U_MAX:
            raise ValidationError("u", f"values up to {np.max(np.abs(self.u)):.4g}: expected N m")
        md_ts = self.metadata.get("Ts") if isinstance(self.metadata, dict) else None
        if md_ts is not None and abs(float(md_ts) - Ts) > 1e-6 * Ts + 1e-9:
            raise ValidationError("Ts", f"sidecar says {md_ts} s but the t column is sampled at {Ts:.6g} s")
        units = self.metadata.get("units") if isinstance(self.metadata, dict) else None
        if isinstance(units, Mapping):
            for k, uu in units.items():
                if k in LOG_UNITS and uu != LOG_UNITS[k]:
                    raise ValidationError(k, f"sidecar declares unit {uu!r}, the format requires {LOG_UNITS[k]!r}")

    @property
    def Ts(self) -> float:
        """Sample time [s]."""
        return float(np.median(np.diff(self.t)))

    def __len__(self) -> int:
        return int(self.t.size)


def _sidecar(path: Path) -> Path:
    return path.with_suffix(".json")


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_log(path: str | Path, log: RigLog) -> Path:
    """Write ``log`` as CSV (``%.17g``: lossless) plus a JSON sidecar when it has metadata."""
    p = Path(path)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    header = list(LOG_COLUMNS) + (["ref"] if log.ref is not None else [])
    w.writerow(header)
    cols = [log.t, log.u, log.theta, log.w_tip] + ([log.ref] if log.ref is not None else [])
    for row in zip(*cols):
        w.writerow([f"{v:.17g}" for v in row])
    md = {"Ts": log.Ts, "units": {k: LOG_UNITS[k] for k in header}, **log.metadata}
    _atomic_write(_sidecar(p), json.dumps(md, indent=2, default=str) + "\n")
    _atomic_write(p, buf.getvalue())
    return p


def read_log(path: str | Path) -> RigLog:
    """Read and validate a rig log (and its sidecar when present).

    Raises
    ------
    ValidationError
        Wrong or missing header columns, non-numeric or non-finite values, non-uniform
        or non-increasing time, implausible units, a sidecar that contradicts the data.
    """
    p = Path(path)
    if not p.is_file():
        raise ValidationError("path", f"no such log file: {p}")
    with p.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValidationError("header", f"{p.name} is empty; expected the header {','.join(LOG_COLUMNS)}[,ref]")
    header = [h.strip() for h in rows[0]]
    if tuple(header[:4]) != LOG_COLUMNS or header[4:] not in ([], ["ref"]):
        raise ValidationError("header", f"{p.name} has columns {header}; expected {','.join(LOG_COLUMNS)} with an optional ref column")
    data = rows[1:]
    ncol = len(header)
    arr = np.empty((len(data), ncol))
    for i, r in enumerate(data):
        if len(r) != ncol:
            raise ValidationError("row", f"{p.name} row {i + 2} has {len(r)} fields, expected {ncol}")
        for j, v in enumerate(r):
            try:
                arr[i, j] = float(v)
            except ValueError:
                raise ValidationError(header[j], f"{p.name} row {i + 2}: {v!r} is not a number") from None
    md: dict[str, Any] = {}
    sc = _sidecar(p)
    if sc.is_file():
        try:
            md = json.loads(sc.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ValidationError("sidecar", f"{sc.name} is not valid JSON: {exc}") from exc
        if not isinstance(md, dict):
            raise ValidationError("sidecar", f"{sc.name} must hold a JSON object")
    return RigLog(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4] if ncol == 5 else None, md)


def log_from_simulation(result: Any, *, ref_index: int | None = 0, metadata: Mapping[str, Any] | None = None) -> RigLog:
    """A :class:`RigLog` from an :class:`smpc.simulation.SimulationResult` of the arm.

    Columns: ``t`` the sampling instants, ``u`` the commands, ``theta`` and ``w_tip``
    the measured outputs (as a DAQ records them); ``ref`` the ``ref_index``-th
    entry of the reference when the run had one.
    """
    ref = None
    if result.ref is not None and ref_index is not None:
        ref = np.asarray(result.ref)[:, ref_index]
    md = {"Ts": result.Ts, **dict(result.metadata), **dict(metadata or {})}
    return RigLog(result.t, result.u[:, 0], result.y_meas[:, 0], result.y_meas[:, 1], ref, md)
