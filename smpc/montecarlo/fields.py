"""The field checks of the Monte Carlo study configuration: errors name the field by its dotted path.

Shared by the specs (:mod:`smpc.montecarlo.config`) and the TOML reader (:mod:`smpc.montecarlo.study_toml`):
``process_noise.variance``, ``constraints[2].upper`` are the ``path`` of a :class:`~smpc.errors.ValidationError`.
"""

from __future__ import annotations

import json
import math
from typing import Any, Mapping

import numpy as np

from smpc.errors import ValidationError
from smpc.validation import real_scalar, square_matrix

__all__ = ["check_keys", "checked_float", "checked_int", "checked_vector", "checked_matrix", "check_psd", "params_json",
           "plain", "json_default"]


def check_keys(path: str, table: Mapping[str, Any], allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> None:
    """Refuse a ``table`` at ``path`` that is not a table, has a key outside ``allowed`` or lacks one of ``required``."""
    if not isinstance(table, Mapping):
        raise ValidationError(path or "study", f"expected a table, got {type(table).__name__}")
    for key in table:
        if key not in allowed:
            raise ValidationError(f"{path}.{key}" if path else key, f"unknown key (allowed: {', '.join(allowed)})")
    for key in required:
        if key not in table:
            raise ValidationError(f"{path}.{key}" if path else key, "required key is missing")


def checked_float(path: str, value: Any, *, positive: bool = False, nonnegative: bool = False, allow_inf: bool = False) -> float:
    """``value`` as a real number (:func:`smpc.validation.real_scalar`), errors naming ``path``."""
    return real_scalar(path, value, positive=positive, nonnegative=nonnegative, allow_inf=allow_inf)


def checked_int(path: str, value: Any, *, minimum: int = 0) -> int:
    """``value`` as an integer ``>= minimum`` (a bool is refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(path, f"expected an integer, got {value!r}")
    if int(value) < minimum:
        raise ValidationError(path, f"must be >= {minimum}, got {value}")
    return int(value)


def checked_vector(path: str, value: Any, *, nonnegative: bool = False, size: int | None = None) -> tuple[float, ...]:
    """``value`` (a number or a list of them) as a non-empty tuple of floats, of ``size`` entries when given."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise ValidationError(path, f"expected a list of numbers, got {value!r}")
    out = tuple(checked_float(f"{path}[{i}]", v, nonnegative=nonnegative) for i, v in enumerate(value))
    if not out:
        raise ValidationError(path, "expected at least one value")
    if size is not None and len(out) != size:
        raise ValidationError(path, f"expected {size} values, got {len(out)}")
    return out


def checked_matrix(path: str, value: Any) -> tuple[tuple[float, ...], ...]:
    """``value`` as a matrix: a non-empty list of rows of equal length."""
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(r, (list, tuple)) for r in value):
        raise ValidationError(path, "expected a matrix (a list of rows)")
    rows = tuple(checked_vector(f"{path}[{i}]", r) for i, r in enumerate(value))
    if len({len(r) for r in rows}) != 1:
        raise ValidationError(path, "rows have different lengths")
    return rows


def check_psd(path: str, rows: tuple[tuple[float, ...], ...]) -> None:
    """Refuse a matrix that is not square, symmetric and positive semidefinite (relative tolerance 1e-12)."""
    M = square_matrix(path, rows)
    if not np.allclose(M, M.T, atol=1e-12 * max(1.0, float(np.abs(M).max()))):
        raise ValidationError(path, "expected a symmetric matrix")
    if np.linalg.eigvalsh(0.5 * (M + M.T)).min() < -1e-12 * max(1.0, float(np.abs(M).max())):
        raise ValidationError(path, "expected a positive semidefinite matrix")


def params_json(path: str, params: Any) -> str:
    """A factory's parameter table as canonical JSON (exact, immutable, hashable)."""
    if not isinstance(params, Mapping):
        raise ValidationError(path, "expected a table")
    try:
        return json.dumps(params, sort_keys=True, separators=(",", ":"), default=json_default)
    except TypeError as exc:
        raise ValidationError(path, f"values must be numbers, strings, booleans, arrays or tables: {exc}") from exc


def plain(v: Any) -> Any:
    """A spec value as plain JSON data: tuples as lists, infinities as ``"inf"`` / ``"-inf"``."""
    if isinstance(v, tuple):
        return [plain(x) for x in v]
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def json_default(o: Any) -> Any:
    """``json.dumps``'s ``default``: numpy integers, floats and arrays as Python numbers and lists."""
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
