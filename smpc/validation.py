"""Argument checks whose error messages name the argument.

Every public constructor of the project validates its inputs up front through
these helpers (in the spirit of python-control), so a user sees
``ValidationError: B: expected 4 rows (one per state), got 3`` instead of a
broadcasting error deep inside a solver.
"""

from __future__ import annotations

import math
import warnings
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError


def as_matrix(name: str, value: ArrayLike, *, rows: int | None = None, cols: int | None = None) -> NDArray[np.float64]:
    """Return ``value`` as a finite 2-D float array, checking its shape.

    A 1-D input is refused (ambiguous between a row and a column): callers
    pass ``np.atleast_2d`` or an explicit column themselves.
    """
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a real matrix, got {type(value).__name__}") from exc
    if arr.ndim != 2:
        raise ValidationError(name, f"expected a 2-D matrix, got an array with {arr.ndim} dimension(s)")
    if rows is not None and arr.shape[0] != rows:
        raise ValidationError(name, f"expected {rows} rows, got {arr.shape[0]} (shape {arr.shape})")
    if cols is not None and arr.shape[1] != cols:
        raise ValidationError(name, f"expected {cols} columns, got {arr.shape[1]} (shape {arr.shape})")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, "all entries must be finite (found NaN or inf)")
    arr.setflags(write=False)
    return arr


def square_matrix(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """:func:`as_matrix` that also requires a square shape (a state matrix ``A``)."""
    M = as_matrix(name, value)
    if M.shape[0] != M.shape[1]:
        raise ValidationError(name, f"expected a square matrix, got shape {M.shape}")
    return M


def as_vector(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    """Return ``value`` as a finite float vector of length ``size`` (any shape with that many entries)."""
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a real vector of length {size}") from exc
    if arr.shape != (size,):
        raise ValidationError(name, f"expected {size} values, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, "all entries must be finite")
    return arr


def real_scalar(
    name: str,
    value: object,
    *,
    positive: bool = False,
    nonnegative: bool = False,
    allow_inf: bool = False,
    low: float | None = None,
    high: float | None = None,
    high_inclusive: bool = True,
) -> float:
    """Return ``value`` as a float after checking sign and range.

    Booleans are refused (``True`` is not a mass). ``low`` is inclusive;
    ``high`` is inclusive unless ``high_inclusive`` is false.
    """
    if isinstance(value, bool) or not isinstance(value, (Real, np.floating, np.integer)):
        raise ValidationError(name, f"expected a real number, got {value!r} ({type(value).__name__})")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ValidationError(name, f"expected a finite number, got {v}")
    if positive and not v > 0:
        raise ValidationError(name, f"must be > 0, got {v}")
    if nonnegative and not v >= 0:
        raise ValidationError(name, f"must be >= 0, got {v}")
    if low is not None and v < low:
        raise ValidationError(name, f"must be >= {low}, got {v}")
    if high is not None and (v > high or (not high_inclusive and v == high)):
        op = "<=" if high_inclusive else "<"
        raise ValidationError(name, f"must be {op} {high}, got {v}")
    return v


def positive_int(name: str, value: object, *, minimum: int = 1) -> int:
    """Return ``value`` as an int ``>= minimum`` (booleans refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(name, f"expected an integer >= {minimum}, got {value!r}")
    if int(value) < minimum:
        raise ValidationError(name, f"expected an integer >= {minimum}, got {value}")
    return int(value)


def symmetric_psd(name: str, value: ArrayLike, *, size: int | None = None, tol: float = 1e-10, definite: bool = False) -> NDArray[np.float64]:
    """Check a square symmetric positive (semi-)definite matrix.

    Symmetry is checked to ``tol`` relative to the largest entry; the smallest
    eigenvalue must be ``>= -tol * max(1, |lambda_max|)`` (or ``> 0`` when
    ``definite``). Returns the symmetrised matrix.
    """
    M = as_matrix(name, value, rows=size, cols=size)
    if M.shape[0] != M.shape[1]:
        raise ValidationError(name, f"expected a square matrix, got shape {M.shape}")
    scale = max(1.0, float(np.max(np.abs(M)))) if M.size else 1.0
    if not np.allclose(M, M.T, atol=tol * scale, rtol=0.0):
        raise ValidationError(name, "expected a symmetric matrix")
    S = 0.5 * (M + M.T)
    eig = np.linalg.eigvalsh(S) if S.size else np.zeros(0)
    if eig.size:
        lmax = float(np.max(np.abs(eig)))
        if definite and not eig.min() > tol * max(1.0, lmax):
            raise ValidationError(name, f"expected a positive definite matrix, smallest eigenvalue {eig.min():.3e}")
        if eig.min() < -tol * max(1.0, lmax):
            raise ValidationError(name, f"expected a positive semidefinite matrix, smallest eigenvalue {eig.min():.3e}")
    S.setflags(write=False)
    return S


def check_solver_options(value: Any, old_name: str | None = None, old_value: Any = None) -> dict[str, Any]:
    """The ``solver_options`` mapping of a controller, accepting a deprecated older name of it.

    ``solver_options`` is the one name of a solver's own settings throughout the package; the
    names it replaced (``solver_settings`` of :class:`smpc.LinearMPC`, ``backend_settings`` of
    :class:`smpc.TightenedConfig`) are still accepted, with a ``DeprecationWarning``.

    Parameters
    ----------
    value : dict or None
        What was given as ``solver_options`` (``None``: nothing).
    old_name : str, optional
        The deprecated name, for the warning and the errors.
    old_value : dict or None
        What was given under the deprecated name.

    Returns
    -------
    dict
        A copy of the options (empty when none were given).
    """
    if old_value is not None:
        warnings.warn(f"{old_name} is deprecated: pass solver_options", DeprecationWarning, stacklevel=3)
        if value:
            raise ValidationError("solver_options", f"given both solver_options and its deprecated name {old_name}")
        value = old_value
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ValidationError("solver_options", f"expected a dict of the solver's own settings, got {type(value).__name__}")
    return dict(value)

