"""Modal model of the arm from the characteristic equation, written from REFERENCE.md section 1 alone.

Pseudo-pinned Euler-Bernoulli beam with hub inertia ``J0``, tip mass ``Mp`` and tip rotary inertia
``Jp``. Shapes ``phi(x) = a sin bx + c sinh bx + d (cosh bx - cos bx)`` satisfy ``phi(0) = 0``; the
other three boundary conditions (hub inertia, tip rotary inertia, tip mass) form a 3x3 system whose
determinant vanishes at the natural wavenumbers ``b`` (``w^2 = b^4 E I / rho``). Each shape is
normalised with the mass of the whole arm (``rho int phi^2 + J0 phi'(0)^2 + Mp phi(L)^2 + Jp
phi'(L)^2 = 1``) by Gauss-Legendre quadrature. The modal equations are the thesis's (3.62) form
``J alpha'' = tau``, ``delta'' + 2 xi w delta' + w^2 delta = phi'(0) tau``; the hub reads
``alpha + sum phi'(0) delta`` and the gauge the deflection relative to the hub tangent,
``sum (phi(L) - L phi'(0)) delta``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

__all__ = ["ArmConstants", "Modes", "arm_constants", "pinned_modes"]


@dataclass(frozen=True)
class ArmConstants:
    """Physical constants of the arm (SI), REFERENCE.md section 1 (Section 4.2 set).

    Attributes
    ----------
    L, rho, E, I : float
        Beam length [m], linear density [kg/m], Young's modulus [Pa], second moment [m^4].
    J0, Mp, Jp : float
        Hub inertia [kg m^2], payload mass [kg], payload rotary inertia [kg m^2].
    xi : float
        Modal damping ratio.
    tau_max : float
        Drive torque limit kt * I_cont [N m].
    J_hub : float
        Motor rotor inertia [kg m^2] (part of J0).
    """

    L: float = 0.387
    rho: float = 0.09
    E: float = 6.4081e9
    I: float = 2.95e-11
    J0: float = 5.7775e-4
    Mp: float = 0.163
    Jp: float = 1.1606e-4
    xi: float = 0.034
    tau_max: float = 0.0611 * 3.51
    J_hub: float = 1.41e-6

    @property
    def J_total(self) -> float:
        """Rigid-body inertia about the hub, thesis (3.20) [kg m^2]."""
        return self.J0 + self.Jp + self.rho * self.L ** 3 / 3.0 + self.Mp * self.L ** 2


def arm_constants(**changes: float) -> ArmConstants:
    """The Section 4.2 constants with ``changes`` applied."""
    return replace(ArmConstants(), **changes)


@dataclass(frozen=True)
class Modes:
    """Flexural modes of the pinned arm.

    Attributes
    ----------
    omega : (N,) array
        Natural frequencies [rad/s].
    slope0 : (N,) array
        ``phi_i'(0)`` (positive by convention).
    tip : (N,) array
        Gauge gain ``phi_i(L) - L phi_i'(0)`` [m per modal unit].
    J : float
        Rigid-body inertia [kg m^2].
    """

    omega: NDArray[np.float64]
    slope0: NDArray[np.float64]
    tip: NDArray[np.float64]
    J: float


def _basis(b: float, x: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Values and derivatives 0..3 of the three basis functions at ``x``: shape (4, 3, ...)."""
    x = np.asarray(x, dtype=float)
    s, c, sh, ch = np.sin(b * x), np.cos(b * x), np.sinh(b * x), np.cosh(b * x)
    f = [np.stack([s, sh, ch - c]), np.stack([c, ch, sh + s]), np.stack([-s, sh, ch + c]), np.stack([-c, ch, sh - s])]
    return np.stack([fk * b ** k for k, fk in enumerate(f)])


def _bc_matrix(b: float, k: ArmConstants) -> NDArray[np.float64]:
    """The three boundary conditions besides phi(0) = 0, rows scaled to comparable size."""
    w2 = b ** 4 * k.E * k.I / k.rho
    EI = k.E * k.I
    d0 = _basis(b, 0.0)
    dL = _basis(b, k.L)
    scale = np.cosh(b * k.L)
    rows = [EI * d0[2] + k.J0 * w2 * d0[1],
            (EI * dL[2] - k.Jp * w2 * dL[1]) / scale,
            (EI * dL[3] + k.Mp * w2 * dL[0]) / scale]
    return np.array(rows) / (EI * b ** 3)


def _det(b: float, k: ArmConstants) -> float:
    return float(np.linalg.det(_bc_matrix(b, k)))


def pinned_modes(k: ArmConstants, n_modes: int = 2) -> Modes:
    """The first ``n_modes`` flexural modes (roots of the determinant, scanned then refined by Brent).

    Parameters
    ----------
    k : ArmConstants
    n_modes : int
        Number of modes (>= 1).

    Returns
    -------
    Modes
    """
    if n_modes < 1:
        raise ValueError(f"n_modes: must be >= 1, got {n_modes}")
    grid = np.linspace(0.05, (n_modes + 2) * math.pi / k.L, 4000)
    vals = np.array([_det(b, k) for b in grid])
    roots: list[float] = []
    for i in range(grid.size - 1):
        if np.sign(vals[i]) != np.sign(vals[i + 1]) and np.isfinite(vals[i]) and np.isfinite(vals[i + 1]):
            r = brentq(_det, grid[i], grid[i + 1], args=(k,), xtol=1e-14)
            if abs(_det(r, k)) < 1e-6 * (abs(vals[i]) + abs(vals[i + 1])) + 1e-9:  # not a pole
                roots.append(r)
        if len(roots) == n_modes:
            break
    if len(roots) < n_modes:
        raise RuntimeError(f"found {len(roots)} of {n_modes} modes")
    xg, wg = np.polynomial.legendre.leggauss(200)
    xq = 0.5 * k.L * (xg + 1.0)
    wq = 0.5 * k.L * wg
    om, sl, tp = [], [], []
    for b in roots:
        M = _bc_matrix(b, k)
        coef = np.linalg.svd(M)[2][-1]  # null vector
        phi = coef @ _basis(b, xq)[0]
        d0 = _basis(b, 0.0) @ coef
        dL = _basis(b, k.L) @ coef
        mass = k.rho * float(wq @ phi ** 2) + k.J0 * d0[1] ** 2 + k.Mp * dL[0] ** 2 + k.Jp * dL[1] ** 2
        s = (1.0 if d0[1] > 0 else -1.0) / math.sqrt(mass)
        om.append(b * b * math.sqrt(k.E * k.I / k.rho))
        sl.append(s * d0[1])
        tp.append(s * (dL[0] - k.L * d0[1]))
    return Modes(np.array(om), np.array(sl), np.array(tp), k.J_total)
