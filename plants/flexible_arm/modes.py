"""Flexural modes of the arm in the pseudo-pinned frame: (3.36), (3.53)-(3.57).

Mode shapes are ``phi(x) = A sin(bx) + B cos(bx) + C sinh(bx) + D cosh(bx)`` with
``w^2 = b^4 EI / rho`` and the boundary conditions (F = 0 in (3.53))::

    phi(0) = 0
    EI phi''(0) + J0 w^2 phi'(0) = 0      hub inertia
    EI phi''(L) - Jp w^2 phi'(L) = 0      payload rotary inertia
    EI phi'''(L) + Mp w^2 phi(L) = 0      payload mass

Numerics
--------
The determinant of this 4x4 system in the sin/cos/sinh/cosh basis is the
characteristic equation (3.36); it grows like ``cosh(bL)^2`` and loses every
digit for the higher modes. We evaluate it instead in the bounded basis
``{sin bx, cos bx, e^{b(x-L)}, e^{-bx}}`` with each row divided by a positive
factor: that function equals (3.36) times a strictly positive function of b,
so it has the same roots with the same sign changes, and stays O(1) for any b.
Roots are bracketed on a grid in ``lambda = bL`` fine enough to separate them
(spacing < 1/20 of the smallest possible root gap), then refined with Brent's
method; local minima of ``|f|`` that do not change sign are checked for
(near-)double roots so none is missed, and duplicates are merged.

``J0 = inf`` gives the clamped hub (clamped-free beam when Mp = Jp = 0:
``1 + cos(bL) cosh(bL) = 0``); ``J0 = 0`` the pinned hub (pinned-free:
``tan(bL) = tanh(bL)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache, cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq, minimize_scalar

from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar

if TYPE_CHECKING:  # annotations only: params imports nothing from here, but the type is all that is needed
    from plants.flexible_arm.params import ArmParameters

__all__ = [
    "BeamBoundary",
    "ModeShape",
    "characteristic_function",
    "characteristic_determinant",
    "characteristic_roots",
    "compute_modes",
    "clamped_free_roots",
    "pinned_free_roots",
]

_QUAD_NODES = 256


@dataclass(frozen=True)
class BeamBoundary:
    """The scalars of the eigenproblem (SI units).

    Parameters
    ----------
    L : float
        Beam length [m].
    rho : float
        Linear density [kg/m].
    EI : float
        Flexural rigidity [N m^2].
    J0 : float
        Hub inertia [kg m^2]; ``math.inf`` clamps the hub.
    Mp, Jp : float
        Tip mass [kg] and rotary inertia [kg m^2].
    """

    L: float
    rho: float
    EI: float
    J0: float
    Mp: float
    Jp: float

    def __post_init__(self) -> None:
        for f in ("L", "rho", "EI"):
            real_scalar(f, getattr(self, f), positive=True)
        real_scalar("J0", self.J0, nonnegative=True, allow_inf=True)
        real_scalar("Mp", self.Mp, nonnegative=True)
        real_scalar("Jp", self.Jp, nonnegative=True)

    @classmethod
    def from_params(cls, params: ArmParameters) -> "BeamBoundary":
        """From an :class:`~plants.flexible_arm.params.ArmParameters`."""
        return cls(params.L, params.rho, params.EI, params.J0, params.Mp, params.Jp)

    @property
    def clamped(self) -> bool:
        """True when the hub is clamped (``J0 = inf``)."""
        return math.isinf(self.J0)

    def omega(self, lam: float) -> float:
        """Natural frequency [rad/s] of root ``lam = b L``: ``w = b^2 sqrt(EI/rho)``."""
        b = lam / self.L
        return b * b * math.sqrt(self.EI / self.rho)


def _basis(lam: float | NDArray[np.float64], s: ArrayLike) -> NDArray[np.float64]:
    """Basis functions and scaled derivatives at ``s = x/L``.

    Returns an array of shape (4, 4, ...): [derivative order k][basis j], the
    k-th derivative divided by ``b^k``. Basis: sin, cos, e^{lam(s-1)}, e^{-lam s}.
    """
    s = np.asarray(s, dtype=float)
    sn, cs = np.sin(lam * s), np.cos(lam * s)
    e1, e2 = np.exp(lam * (s - 1.0)), np.exp(-lam * s)
    return np.array([
        [sn, cs, e1, e2],
        [cs, -sn, e1, -e2],
        [-sn, -cs, e1, e2],
        [-cs, sn, e1, -e2],
    ])


def _boundary_matrix(lam: float, bc: BeamBoundary) -> NDArray[np.float64]:
    """Rows of the four boundary conditions in the bounded basis, each row scaled to O(1)."""
    f0 = _basis(lam, 0.0)
    fL = _basis(lam, 1.0)
    rl3 = bc.rho * bc.L**3
    # dimensionless inertia ratios times lambda powers; every row below is (3.53) divided by EI b^k
    # and by a positive factor (1 + kappa) so that kappa -> inf is a finite limit.
    k0 = math.inf if bc.clamped else bc.J0 * lam**3 / rl3
    kp = bc.Jp * lam**3 / rl3
    km = bc.Mp * lam / (bc.rho * bc.L)
    r1 = f0[0]
    r2 = f0[1] if math.isinf(k0) else (f0[2] + k0 * f0[1]) / (1.0 + k0)
    r3 = (fL[2] - kp * fL[1]) / (1.0 + kp)
    r4 = (fL[3] + km * fL[0]) / (1.0 + km)
    return np.array([r1, r2, r3, r4])


def characteristic_function(lam: float, bc: BeamBoundary) -> float:
    """Well-scaled characteristic function of ``lam = b L`` (same roots and signs as (3.36))."""
    return float(np.linalg.det(_boundary_matrix(float(lam), bc)))


def characteristic_values(lams: ArrayLike, bc: BeamBoundary) -> NDArray[np.float64]:
    """:func:`characteristic_function` at each of ``lams`` (1-D) at once: the same rows, stacked, and one batched
    determinant (the root search's grid; about 30 x faster than a loop over the scalar function, and equal to it
    to rounding, which only the signs on the grid are read for)."""
    lam = np.asarray(lams, dtype=float).reshape(-1)
    f0 = _basis(lam, 0.0)  # (4, 4, N)
    fL = _basis(lam, 1.0)
    rl3 = bc.rho * bc.L**3
    kp = bc.Jp * lam**3 / rl3
    km = bc.Mp * lam / (bc.rho * bc.L)
    r1 = f0[0]  # every row already (4, N): the basis is evaluated at each lambda
    if bc.clamped:
        r2 = f0[1]
    else:
        k0 = bc.J0 * lam**3 / rl3
        r2 = (f0[2] + k0 * f0[1]) / (1.0 + k0)
    r3 = (fL[2] - kp * fL[1]) / (1.0 + kp)
    r4 = (fL[3] + km * fL[0]) / (1.0 + km)
    M = np.stack([r1, r2, r3, r4])  # (4 rows, 4 basis, N)
    return np.asarray(np.linalg.det(np.moveaxis(M, -1, 0)), dtype=float)


def characteristic_determinant(lam: float, bc: BeamBoundary) -> float:
    """The determinant (3.36) itself, in the sin/cos/sinh/cosh basis (dimensional, unscaled).

    Provided for comparison with the thesis; it overflows for large ``lam``.
    Use :func:`characteristic_function` for root finding.
    """
    b = lam / bc.L
    L = bc.L
    w2_over = b**4 / bc.rho  # w^2 / EI
    def row(x: float, k: int) -> NDArray[np.float64]:
        sn, cs, sh, ch = math.sin(b * x), math.cos(b * x), math.sinh(b * x), math.cosh(b * x)
        table = [[sn, cs, sh, ch], [cs, -sn, ch, sh], [-sn, -cs, sh, ch], [-cs, sn, ch, sh]]
        return np.array(table[k]) * b**k
    J0 = bc.J0
    if math.isinf(J0):
        r2 = row(0.0, 1)
    else:
        r2 = row(0.0, 2) + J0 * w2_over * row(0.0, 1)
    M = np.array([row(0.0, 0), r2, row(L, 2) - bc.Jp * w2_over * row(L, 1), row(L, 3) + bc.Mp * w2_over * row(L, 0)])
    return float(np.linalg.det(M))


def characteristic_roots(bc: BeamBoundary, n: int, *, lam_max: float | None = None) -> NDArray[np.float64]:
    """First ``n`` positive roots ``lam_i = b_i L`` of (3.36), ascending.

    Parameters
    ----------
    bc : BeamBoundary
        The eigenproblem.
    n : int
        Number of roots wanted (>= 1).
    lam_max : float, optional
        Upper end of the search; default enough for ``n`` roots (roots are at
        most about pi apart, the search widens until ``n`` are found).
    """
    n = positive_int("n", n)
    h = 0.01  # grid spacing in lambda; consecutive roots are >= ~0.5 apart for physical ratios
    hi = lam_max if lam_max is not None else math.pi * (n + 2)
    roots: list[float] = []
    # lambda = 0 is the rigid-body rotation (f ~ lambda^k there, no sign change); the first
    # flexural root exceeds 5e-3 unless the payload outweighs the beam by more than ~1e8.
    lo = 5e-3
    while True:
        grid = np.arange(lo, hi + h, h)
        vals = characteristic_values(grid, bc)
        for i in range(len(grid) - 1):
            a, b = grid[i], grid[i + 1]
            fa, fb = vals[i], vals[i + 1]
            if fa == 0.0 and i > 0:
                roots.append(float(a))
            elif fa * fb < 0:
                roots.append(brentq(characteristic_function, a, b, args=(bc,), xtol=1e-14, rtol=1e-15, maxiter=200))
        # local minima of |f| without a sign change: possible double roots
        av = np.abs(vals)
        for i in range(1, len(grid) - 1):
            if av[i] <= av[i - 1] and av[i] <= av[i + 1] and vals[i - 1] * vals[i + 1] > 0:
                res = minimize_scalar(lambda x: abs(characteristic_function(x, bc)), bounds=(grid[i - 1], grid[i + 1]),
                                      method="bounded", options={"xatol": 1e-13})
                if res.fun < 1e-12:
                    roots.append(float(res.x))
        roots = sorted(roots)
        merged: list[float] = []
        for r in roots:
            if not merged or r - merged[-1] > 1e-8 * max(1.0, r):
                merged.append(r)
        roots = merged
        if len(roots) >= n or lam_max is not None:
            break
        lo, hi = hi, hi + math.pi * (n - len(roots) + 2)
    if len(roots) < n:
        raise ValidationError("n", f"only {len(roots)} roots found below lam_max={lam_max}")
    return np.array(roots[:n])


def clamped_free_roots(n: int) -> NDArray[np.float64]:
    """Roots of ``1 + cos(l) cosh(l) = 0`` (clamped-free beam), closed form refined by Brent."""
    f = lambda x: math.cos(x) + 1.0 / math.cosh(x)  # noqa: E731  (1 + cos cosh = 0 divided by cosh)
    out = []
    for k in range(1, positive_int("n", n) + 1):
        guess = (2 * k - 1) * math.pi / 2
        out.append(brentq(f, guess - 1.2, guess + 1.2) if k == 1 else brentq(f, guess - 0.5, guess + 0.5))
    return np.array(out)


def pinned_free_roots(n: int) -> NDArray[np.float64]:
    """Positive roots of ``tan(l) = tanh(l)`` (pinned-free beam, flexural modes only).

    The k-th root lies within 0.3 of ``(4k+1) pi / 4``, below the pole of tan at
    ``(k + 1/2) pi``.
    """
    g = lambda x: math.tan(x) - math.tanh(x)  # noqa: E731
    out = []
    for k in range(1, positive_int("n", n) + 1):
        guess = (4 * k + 1) * math.pi / 4
        out.append(brentq(g, guess - 0.3, min(guess + 0.3, (k + 0.5) * math.pi - 1e-9)))
    return np.array(out)


@dataclass(frozen=True)
class ModeShape:
    """One mass-normalised flexural mode ``phi_pi(x)`` of the pseudo-pinned frame.

    The shape is stored in the bounded basis (see the module notes) and
    converted to the thesis's coefficients A, B, C, D on request. The sign is
    fixed so that ``phi'_pi(0) > 0`` (for a clamped hub, ``phi(L) > 0``).

    Attributes
    ----------
    index : int
        Mode number, 1-based.
    lam : float
        Dimensionless root ``b L`` of (3.36).
    beta : float
        Wavenumber b [1/m].
    omega : float
        Natural frequency [rad/s].
    coeffs : (4,) array
        Coefficients of ``sin, cos, e^{b(x-L)}, e^{-bx}``.
    bc : BeamBoundary
        The eigenproblem it solves.
    """

    index: int
    lam: float
    beta: float
    omega: float
    coeffs: NDArray[np.float64]
    bc: BeamBoundary

    @property
    def frequency_hz(self) -> float:
        """Natural frequency [Hz]."""
        return self.omega / (2 * math.pi)

    def derivative(self, x: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        """``d^k phi / dx^k`` at ``x`` [m] (k = 0..3); units 1/(sqrt(kg) m^(k-1))."""
        if order not in (0, 1, 2, 3):
            raise ValidationError("order", f"expected 0, 1, 2 or 3, got {order}")
        s = np.asarray(x, dtype=float) / self.bc.L
        return np.tensordot(self.coeffs, _basis(self.lam, s)[order], axes=(0, 0)) * self.beta**order

    def __call__(self, x: ArrayLike) -> NDArray[np.float64]:
        """``phi_pi(x)``."""
        return self.derivative(x, 0)

    @property
    def slope_at_hub(self) -> float:
        """``phi'_pi(0)`` [1/(m sqrt(kg))]: how strongly the torque excites the mode (3.59)."""
        return float(self.derivative(0.0, 1))

    @property
    def tip_deflection_gain(self) -> float:
        """``phi_ci(L) = phi_pi(L) - L phi'_pi(0)`` [1/sqrt(kg)]: tip deflection per modal coordinate (3.60)."""
        return float(self.derivative(self.bc.L, 0)) - self.bc.L * self.slope_at_hub

    def clamped_shape(self, x: ArrayLike) -> NDArray[np.float64]:
        """``phi_ci(x) = phi_pi(x) - x phi'_pi(0)`` (3.60): deflection relative to the hub tangent."""
        x = np.asarray(x, dtype=float)
        return self(x) - x * self.slope_at_hub

    @cached_property
    def thesis_coefficients(self) -> tuple[float, float, float, float]:
        """(A, B, C, D) of ``A sin + B cos + C sinh + D cosh`` (may be huge for high modes)."""
        a, b, c1, d1 = (float(v) for v in self.coeffs)
        e = math.exp(-self.lam)
        return a, b, c1 * e - d1, c1 * e + d1


@cache
def _legendre_nodes() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss-Legendre nodes and weights on [-1, 1], computed once (``leggauss`` at 256 nodes takes about
    0.4 s, and a rig is built for every experiment and every candidate fit); read-only."""
    x, w = np.polynomial.legendre.leggauss(_QUAD_NODES)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def _quadrature(L: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x, w = _legendre_nodes()
    return 0.5 * L * (x + 1.0), 0.5 * L * w


def modal_mass(mi: ModeShape, mj: ModeShape) -> float:
    """Mass-weighted inner product (orthonormality condition of 3.4).

    ``rho int phi_i phi_j dx + J0 phi_i'(0) phi_j'(0) + Mp phi_i(L) phi_j(L) + Jp phi_i'(L) phi_j'(L)``
    (the hub term is dropped for a clamped hub, where ``phi'(0) = 0``).
    """
    bc = mi.bc
    x, w = _quadrature(bc.L)
    val = bc.rho * float(np.dot(w, mi(x) * mj(x)))
    if not bc.clamped:
        val += bc.J0 * mi.slope_at_hub * mj.slope_at_hub
    val += bc.Mp * float(mi(bc.L)) * float(mj(bc.L))
    val += bc.Jp * float(mi.derivative(bc.L, 1)) * float(mj.derivative(bc.L, 1))
    return val


def modal_stiffness(mi: ModeShape, mj: ModeShape) -> float:
    """``EI int phi_i'' phi_j'' dx``; equals ``delta_ij w_i^2`` for normalised modes."""
    x, w = _quadrature(mi.bc.L)
    return mi.bc.EI * float(np.dot(w, mi.derivative(x, 2) * mj.derivative(x, 2)))


def angular_momentum_residual(mode: ModeShape) -> float:
    """Left side of (3.57): ``rho int x phi dx + J0 phi'(0) + Mp L phi(L) + Jp phi'(L)`` (zero for a flexural mode)."""
    bc = mode.bc
    x, w = _quadrature(bc.L)
    hub = 0.0 if bc.clamped else bc.J0 * mode.slope_at_hub
    return bc.rho * float(np.dot(w, x * mode(x))) + hub + bc.Mp * bc.L * float(mode(bc.L)) + bc.Jp * float(mode.derivative(bc.L, 1))


def compute_modes(bc: BeamBoundary, n: int) -> tuple[ModeShape, ...]:
    """The first ``n`` flexural modes, mass-normalised, frequencies ascending.

    Each shape is the null vector of the boundary matrix at the root (smallest
    right singular vector), normalised so that :func:`modal_mass` is 1.
    """
    lams = characteristic_roots(bc, n)
    out = []
    for i, lam in enumerate(lams, start=1):
        M = _boundary_matrix(float(lam), bc)
        _, _, vt = np.linalg.svd(M)
        c = vt[-1].copy()
        mode = ModeShape(i, float(lam), float(lam) / bc.L, bc.omega(float(lam)), c, bc)
        scale = 1.0 / math.sqrt(modal_mass(mode, mode))
        ref = mode(bc.L) if bc.clamped else mode.slope_at_hub
        sign = 1.0 if float(ref) >= 0 else -1.0
        c = c * scale * sign
        c.setflags(write=False)
        out.append(ModeShape(i, float(lam), float(lam) / bc.L, bc.omega(float(lam)), c, bc))
    return tuple(out)
