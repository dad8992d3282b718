"""Versions of the interpreter and the numerical stack, recorded in every result file."""

from __future__ import annotations

import platform
import sys
from importlib import metadata

_PACKAGES = ("smpc-arm", "numpy", "scipy", "cvxpy", "clarabel", "piqp", "daqp", "highspy", "numba", "jax", "matplotlib")


def versions() -> dict[str, str]:
    """``{"python": ..., "platform": ..., package: version or "not installed"}``."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out
