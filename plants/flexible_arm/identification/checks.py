"""The argument checks shared by the identification procedures (vectors, equal lengths, uniform time)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError

FloatArray = NDArray[np.float64]



def checked_vector(name: str, value: ArrayLike, *, min_size: int = 1, positive: bool = False,
                   nonnegative: bool = False) -> FloatArray:
    """A finite 1-D float array of at least ``min_size`` entries (read-only copy)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a 1-D array of real numbers, got {type(value).__name__}") from exc
    if arr.ndim != 1:
        raise ValidationError(name, f"expected a 1-D array, got shape {arr.shape}")
    if arr.size < min_size:
        raise ValidationError(name, f"expected at least {min_size} samples, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, "all entries must be finite (found NaN or inf)")
    if positive and not np.all(arr > 0):
        raise ValidationError(name, f"all entries must be > 0, got min {arr.min()}")
    if nonnegative and not np.all(arr >= 0):
        raise ValidationError(name, f"all entries must be >= 0, got min {arr.min()}")
    arr.setflags(write=False)
    return arr


def same_length(name: str, arr: FloatArray, ref_name: str, ref: FloatArray) -> None:
    """Refuse ``arr`` (named ``name``) unless it has as many entries as ``ref`` (named ``ref_name``)."""
    if arr.size != ref.size:
        raise ValidationError(name, f"expected {ref.size} entries (the length of {ref_name}), got {arr.size}")


def uniform_time(name: str, t: FloatArray) -> float:
    """Sample time of a strictly increasing, uniformly sampled time vector [s]."""
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise ValidationError(name, "must be strictly increasing")
    h = float(np.median(dt))
    if np.max(np.abs(dt - h)) > 1e-6 * max(h, 1e-12) + 1e-9 * max(1.0, float(np.max(np.abs(t)))):
        raise ValidationError(name, "must be uniformly sampled (constant step)")
    return h
