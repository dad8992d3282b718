"""Finite-element Euler-Bernoulli model of the hub-beam-payload arm (see the package docstring)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import eigh

__all__ = ["BeamArm", "ArmData", "ARM", "fe_matrices", "build_arm"]


@dataclass(frozen=True)
class ArmData:
    """Numeric arm data in SI units (values of the thesis's Section 4.2 set).

    Attributes
    ----------
    L : beam length [m]; rho : linear density [kg/m]; EI : flexural rigidity [N m^2];
    J0 : hub + fork inertia [kg m^2]; Mp : tip mass [kg]; Jp : tip rotary inertia [kg m^2];
    zeta : damping ratio given to every flexural mode [-]; tau_max : drive limit [N m].
    """

    L: float = 0.387
    rho: float = 0.09
    EI: float = 6.4081e9 * 2.95e-11
    J0: float = 5.7775e-4
    Mp: float = 0.163
    Jp: float = 1.1606e-4
    zeta: float = 0.034
    tau_max: float = 0.0611 * 3.51


ARM = ArmData()


def fe_matrices(a: ArmData, n_el: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Global mass and stiffness matrices of the pinned-at-the-axis beam.

    Degrees of freedom: node 0's slope (the hub angle, the beam is clamped to
    the hub and its root is on the axis, so node 0's displacement is 0), then
    ``(v_i, s_i)`` for nodes 1..n_el (absolute transverse displacement [m] and
    slope [rad], small-angle). Hermite-cubic elements (consistent mass);
    the hub inertia sits on node 0's slope, the payload's mass and rotary
    inertia on the last node. Shapes ``(2 n_el + 1, 2 n_el + 1)``.
    """
    le = a.L / n_el
    ke = a.EI / le**3 * np.array([[12, 6 * le, -12, 6 * le], [6 * le, 4 * le**2, -6 * le, 2 * le**2],
                                  [-12, -6 * le, 12, -6 * le], [6 * le, 2 * le**2, -6 * le, 4 * le**2]])
    me = a.rho * le / 420.0 * np.array([[156, 22 * le, 54, -13 * le], [22 * le, 4 * le**2, 13 * le, -3 * le**2],
                                        [54, 13 * le, 156, -22 * le], [-13 * le, -3 * le**2, -22 * le, 4 * le**2]])
    nfull = 2 * (n_el + 1)
    M = np.zeros((nfull, nfull))
    K = np.zeros((nfull, nfull))
    for e in range(n_el):
        idx = slice(2 * e, 2 * e + 4)
        M[idx, idx] += me
        K[idx, idx] += ke
    M[1, 1] += a.J0
    M[-2, -2] += a.Mp
    M[-1, -1] += a.Jp
    keep = np.arange(1, nfull)  # drop v_0 = 0 (pinned on the axis)
    return M[np.ix_(keep, keep)], K[np.ix_(keep, keep)]


@dataclass(frozen=True)
class BeamArm:
    """The arm in modal coordinates of the FE model, truncated at ``w_cut``.

    Attributes
    ----------
    omega : (m,) natural frequencies [rad/s], omega[0] = 0 (the rigid rotation)
    hub : (m,) hub-angle row (node 0's slope per modal coordinate)
    tipdef : (m,) tip deflection row ``v_N - L s_0`` (deflection from the hub's tangent line)
    tipv : (m,) absolute tip displacement row
    damping : (m,) modal damping ``2 zeta omega``
    J : rigid-body inertia about the axis [kg m^2]
    """

    omega: NDArray[np.float64]
    hub: NDArray[np.float64]
    tipdef: NDArray[np.float64]
    tipv: NDArray[np.float64]
    damping: NDArray[np.float64]
    J: float
    data: ArmData


def build_arm(a: ArmData = ARM, n_el: int = 8, w_cut: float = 2500.0, flex_modes: int | None = None) -> BeamArm:
    """Mass-normalised modes of :func:`fe_matrices`, those below ``w_cut`` [rad/s] kept
    (and at most ``flex_modes`` flexural ones beside the rigid rotation, when given).

    The sign of each mode is fixed so that its hub slope is positive (a positive
    hub torque excites it positively).
    """
    M, K = fe_matrices(a, n_el)
    lam, V = eigh(K, M)
    lam = np.clip(lam, 0.0, None)
    w = np.sqrt(lam)
    w[0] = 0.0  # the rigid rotation (eigh returns round-off)
    V = V / np.sqrt(np.einsum("ij,ij->j", V, M @ V))
    sel = w < w_cut
    if flex_modes is not None:
        sel &= np.arange(w.size) <= flex_modes
    w, V = w[sel], V[:, sel]
    hub = V[0, :].copy()
    flip = np.where(hub < 0, -1.0, 1.0)
    V = V * flip
    hub = V[0, :]
    tipv = V[-2, :]
    tipdef = tipv - a.L * hub
    damping = 2.0 * a.zeta * w
    damping[0] = 0.0
    J = 1.0 / hub[0] ** 2
    return BeamArm(omega=w, hub=hub, tipdef=tipdef, tipv=tipv, damping=damping, J=float(J), data=a)
