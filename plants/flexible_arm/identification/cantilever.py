"""Thesis 4.3: Young's modulus from the cantilever test (``E = F l^3 / (3 I Delta)``, Table 4.10)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from plants.flexible_arm.identification.calibration import LinearFit, fit_linear
from plants.flexible_arm.identification.checks import FloatArray, checked_vector, same_length
from smpc.errors import ValidationError
from smpc.validation import real_scalar

STANDARD_GRAVITY: float = 9.80665
"""g [m/s^2]. (The thesis's Table 4.10 implies g l^3 / I about 0.12 % lower; see the tests.)"""

CANTILEVER_APPLIED_MASS: FloatArray = np.array([0.005, 0.010, 0.015, 0.020, 0.025])
"""Table 4.10: masses m1 hung at the free end [kg]."""
CANTILEVER_APPLIED_MASS.setflags(write=False)
CANTILEVER_DISPLACEMENT: FloatArray = np.array([0.023, 0.029, 0.034, 0.039, 0.044])
"""Table 4.10: tip displacements Delta [m]."""
CANTILEVER_DISPLACEMENT.setflags(write=False)
CANTILEVER_PLATE_MASS: float = 0.019
"""m2: the thin reinforcing plate at the tip, always loaded [kg] (4.3)."""


@dataclass(frozen=True)
class CantileverTestResult:
    """Result of :func:`youngs_modulus_cantilever`.

    Attributes
    ----------
    force : (n,) array
        ``F = (m1 + m2) g`` [N].
    displacement : (n,) array
        Delta [m].
    E : (n,) array
        Per-row ``E = F l^3 / (3 I Delta)`` [Pa] (Table 4.10's column).
    E_mean : float
        Mean of the per-row values [Pa].
    stiffness : LinearFit
        Least-squares line ``F = k Delta (+ F0)``: ``gain`` = k [N/m].
    E_ls : float
        ``k l^3 / (3 I)`` [Pa] from the fitted slope.
    E_ls_se : float
        Its standard error [Pa] (from ``stiffness.gain_se``).
    """

    force: FloatArray
    displacement: FloatArray
    E: FloatArray
    E_mean: float
    stiffness: LinearFit
    E_ls: float
    E_ls_se: float


def youngs_modulus_cantilever(applied_mass: ArrayLike, displacement: ArrayLike, *, length: float = 0.387,
                              I: float = 2.954e-11, extra_mass: float = CANTILEVER_PLATE_MASS,
                              g: float = STANDARD_GRAVITY, fit_intercept: bool = True) -> CantileverTestResult:
    """Young's modulus from the tip-load test of a cantilever (4.3, Table 4.10).

    Per row ``E = F l^3 / (3 I Delta)`` with ``F = (m1 + m2) g``; the least
    squares estimate uses the slope ``k = dF/dDelta`` of all rows,
    ``E = k l^3 / (3 I)`` (with an intercept by default, which absorbs a zero
    offset of the displacement reading; ``fit_intercept=False`` forces the line
    through the origin).

    Parameters
    ----------
    applied_mass : (n,) array
        Masses m1 [kg], > 0.
    displacement : (n,) array
        Tip displacements Delta [m], > 0.
    length : float
        Free length l [m] (L = 0.387, Table 4.1).
    I : float
        Second moment of area [m^4] (2.954e-11, Table 4.1).
    extra_mass : float
        m2, mass always present at the tip [kg] (the plate, 0.019).
    g : float
        Gravity [m/s^2].
    fit_intercept : bool
        Passed to :func:`fit_linear` for the slope.
    """
    m1 = checked_vector("applied_mass", applied_mass, min_size=1, positive=True)
    delta = checked_vector("displacement", displacement, min_size=1, positive=True)
    same_length("displacement", delta, "applied_mass", m1)
    l = real_scalar("length", length, positive=True)
    I = real_scalar("I", I, positive=True)
    m2 = real_scalar("extra_mass", extra_mass, nonnegative=True)
    g = real_scalar("g", g, positive=True)
    need = 3 if fit_intercept else 2
    if m1.size < need:
        raise ValidationError("applied_mass", f"expected at least {need} load cases for the least-squares slope, got {m1.size}")
    F = (m1 + m2) * g
    factor = l**3 / (3.0 * I)
    E = factor * F / delta
    fit = fit_linear(delta, F, fit_intercept=fit_intercept)
    if fit.gain <= 0:
        raise ValidationError("displacement", "the force-displacement slope is not positive")
    for arr in (F, E):
        arr.setflags(write=False)
    return CantileverTestResult(F, delta, E, float(E.mean()), fit, factor * fit.gain, factor * fit.gain_se)
