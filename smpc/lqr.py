"""Linear quadratic regulators: discrete (thesis (5.3)), continuous (4.7.3) and the terminal cost (6.16).

Sign convention
---------------
Every gain in this module is returned for the law

    u = K x                 (closed loop A + B K)

as in chapter 6 of the thesis (``A + B K``, ``u = ubar + K (x - xbar)``).
Chapter 5 (5.3) and section 4.7.3 write ``u = -K x`` instead, so the thesis's
``K = (R + B'PB)^-1 B'PA`` is **minus** the ``K`` returned here. python-control's
``control.dlqr`` / ``control.lqr`` also return the ``u = -K x`` gain.

Cost (discrete)      J = sum_k x'Qx + u'Ru + 2 x'N u
Cost (continuous)    J = int   x'Qx + u'Ru + 2 x'N u dt

Discrete Riccati equation (5.3), with the optional cross term ``N``::

    P = A'PA + Q - (A'PB + N)(R + B'PB)^-1 (B'PA + N')
    K = -(R + B'PB)^-1 (B'PA + N')

Continuous::

    0 = A'P + PA + Q - (PB + N) R^-1 (B'P + N')
    K = -R^-1 (B'P + N')
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.systems import LTISystem
from smpc.validation import as_matrix, as_vector, square_matrix, symmetric_psd

__all__ = [
    "LQRResult",
    "dlqr",
    "lqr_continuous",
    "terminal_cost",
    "is_stabilizable",
    "LQRController",
    "scalar_to_matrix",
]

TimeDomain = Literal["discrete", "continuous"]
_ScalarT = TypeVar("_ScalarT", bound=np.generic)
_Matrix = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class LQRResult:
    """Solution of an infinite-horizon LQ problem.

    Attributes
    ----------
    K : (m, n) array
        State-feedback gain for ``u = K x`` (minus the thesis's (5.3) ``K``).
    P : (n, n) array
        Stabilising solution of the Riccati equation; the optimal cost from
        ``x0`` is ``x0' P x0``.
    closed_loop_poles : (n,) array
        Eigenvalues of ``A + B K`` (z-plane for :func:`dlqr`, s-plane for
        :func:`lqr_continuous`); complex, or real when every pole is real
        (as ``numpy.linalg.eigvals`` returns them).
    """

    K: NDArray[np.float64]
    P: NDArray[np.float64]
    closed_loop_poles: NDArray[np.inexact[Any]]


def _freeze(a: NDArray[_ScalarT]) -> NDArray[_ScalarT]:
    a = np.array(a)
    a.setflags(write=False)
    return a


def scalar_to_matrix(value: ArrayLike) -> ArrayLike:
    """Let a plain number stand for a 1 x 1 weight (``R = 1000``); everything else is left to the checks."""
    try:
        return np.array([[float(np.asarray(value))]]) if np.ndim(value) == 0 and not isinstance(value, bool) else value
    except (TypeError, ValueError):
        return value


def _check_problem(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike | None,
) -> tuple[_Matrix, _Matrix, _Matrix, _Matrix, _Matrix]:
    Am = square_matrix("A", A)
    n = Am.shape[0]
    Bm = as_matrix("B", B, rows=n)
    m = Bm.shape[1]
    if m == 0:
        raise ValidationError("B", "the system needs at least one input")
    Qm = symmetric_psd("Q", scalar_to_matrix(Q), size=n)
    Rm = symmetric_psd("R", scalar_to_matrix(R), size=m, definite=True)
    if N is None:
        Nm = np.zeros((n, m))
    else:
        Nm = as_matrix("N", N, rows=n, cols=m)
        # the joint stage-cost weight [[Q, N], [N', R]] must be PSD (Q - N R^-1 N' >= 0)
        symmetric_psd("N", np.block([[Qm, Nm], [Nm.T, Rm]]), tol=1e-9)
    return Am, Bm, Qm, Rm, Nm


def is_stabilizable(A: ArrayLike, B: ArrayLike, domain: TimeDomain = "discrete", *, tol: float = 1e-9) -> bool:
    """PBH test: every mode of ``A`` that is not asymptotically stable is controllable from ``B``.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    domain : {"discrete", "continuous"}
        Stability region: ``|lambda| < 1`` or ``Re(lambda) < 0``.
    tol : float
        Relative tolerance on the stability margin and on the rank test
        ``rank [A - lambda I, B] = n``.

    Returns
    -------
    bool
    """
    return not _unstabilizable_modes(as_matrix("A", A), as_matrix("B", B), domain, tol)


def _unstabilizable_modes(A: NDArray, B: NDArray, domain: TimeDomain, tol: float) -> list[complex]:
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)) if B.size else 0.0)
    bad: list[complex] = []
    for lam in np.linalg.eigvals(A):
        unstable = abs(lam) >= 1.0 - tol if domain == "discrete" else lam.real >= -tol * scale
        if not unstable:
            continue
        M = np.hstack([A - lam * np.eye(n), B])
        sv = np.linalg.svd(M, compute_uv=False)
        if sv.size < n or sv[n - 1] <= tol * scale:
            bad.append(complex(lam))
    return bad


def _stabilizability_error(A: NDArray, B: NDArray, domain: TimeDomain) -> None:
    bad = _unstabilizable_modes(A, B, domain, 1e-9)
    if bad:
        where = "on or outside the unit circle" if domain == "discrete" else "in the closed right half-plane"
        modes = ", ".join(f"{z:.6g}" for z in bad)
        raise ValidationError("B", f"(A, B) is not stabilisable: the mode(s) {modes} of A {where} "
                                   "are not controllable from B, so no stabilising LQ gain exists")


def dlqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike | None = None) -> LQRResult:
    """Discrete-time infinite-horizon LQR, thesis (5.2)-(5.3).

    Minimises ``sum_k x'Qx + u'Ru + 2 x'N u`` for ``x+ = A x + B u``.

    Parameters
    ----------
    A : (n, n) array
        Discrete state matrix.
    B : (n, m) array
        Discrete input matrix.
    Q : (n, n) array
        State weight, symmetric PSD.
    R : (m, m) array
        Input weight, symmetric positive definite (a plain number for ``m = 1``).
    N : (n, m) array, optional
        Cross weight (zero when omitted); ``[[Q, N], [N', R]]`` must be PSD.

    Returns
    -------
    LQRResult
        ``K`` for ``u = K x`` with ``K = -(R + B'PB)^-1 (B'PA + N')``,
        ``P`` the stabilising DARE solution, poles of ``A + B K`` (z-plane).

    Raises
    ------
    ValidationError
        Wrong shapes, ``Q`` not PSD, ``R`` not PD, ``(A, B)`` not stabilisable
        (field ``B``), or no stabilising solution because a mode on the unit
        circle is unobservable through ``Q`` (field ``Q``).
    """
    Am, Bm, Qm, Rm, Nm = _check_problem(A, B, Q, R, N)
    _stabilizability_error(Am, Bm, "discrete")
    try:
        P = scipy.linalg.solve_discrete_are(Am, Bm, Qm, Rm, s=Nm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValidationError("Q", "the discrete Riccati equation has no stabilising solution "
                                   f"(is a mode on the unit circle unobservable through Q?): {exc}") from exc
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(Rm + Bm.T @ P @ Bm, Bm.T @ P @ Am + Nm.T)
    poles = np.linalg.eigvals(Am + Bm @ K)
    if np.max(np.abs(poles)) >= 1.0:
        raise ValidationError("Q", f"the Riccati solution is not stabilising (max |pole| = {np.max(np.abs(poles)):.6g}); "
                                   "check that (Q, A) has no unobservable mode on the unit circle")
    return LQRResult(_freeze(K), _freeze(P), _freeze(poles))


def lqr_continuous(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike | None = None) -> LQRResult:
    """Continuous-time infinite-horizon LQR (the LQ design of thesis 4.7.3).

    Minimises ``int x'Qx + u'Ru + 2 x'N u dt`` for ``x' = A x + B u``.

    Parameters
    ----------
    A : (n, n) array
        Continuous state matrix.
    B : (n, m) array
    Q : (n, n) array
        Symmetric PSD state weight.
    R : (m, m) array
        Symmetric PD input weight.
    N : (n, m) array, optional
        Cross weight.

    Returns
    -------
    LQRResult
        ``K = -R^-1 (B'P + N')`` for ``u = K x`` (the thesis's 4.7.3 writes
        ``tau = -K chi`` with ``K = R^-1 B'P``, i.e. minus this one), ``P`` the
        stabilising CARE solution, poles of ``A + B K`` [rad/s].

    Raises
    ------
    ValidationError
        As :func:`dlqr`, with the continuous stability region.
    """
    Am, Bm, Qm, Rm, Nm = _check_problem(A, B, Q, R, N)
    _stabilizability_error(Am, Bm, "continuous")
    try:
        P = scipy.linalg.solve_continuous_are(Am, Bm, Qm, Rm, s=Nm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValidationError("Q", "the continuous Riccati equation has no stabilising solution "
                                   f"(is a mode on the imaginary axis unobservable through Q?): {exc}") from exc
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(Rm, Bm.T @ P + Nm.T)
    poles = np.linalg.eigvals(Am + Bm @ K)
    if np.max(poles.real) >= 0.0:
        raise ValidationError("Q", f"the Riccati solution is not stabilising (max Re(pole) = {np.max(poles.real):.6g}); "
                                   "check that (Q, A) has no unobservable mode on the imaginary axis")
    return LQRResult(_freeze(K), _freeze(P), _freeze(poles))


def terminal_cost(A: ArrayLike, B: ArrayLike, K: ArrayLike, Q: ArrayLike, R: ArrayLike) -> NDArray[np.float64]:
    """Terminal weight ``S = P`` of thesis (6.16) for a given stabilising gain.

    Solves the discrete Lyapunov equation

        A_c' P A_c - P = -Q_c,     A_c = A + B K,     Q_c = Q + K' R K     (6.16)

    so that ``x' P x`` is the infinite-horizon cost of ``u = K x`` from ``x``.
    When ``K`` is the LQR gain of ``(Q, R)`` this ``P`` is the DARE solution.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    K : (m, n) array
        Gain for ``u = K x``; ``A + B K`` must be Schur stable.
    Q : (n, n) array
        Symmetric PSD.
    R : (m, m) array
        Symmetric PSD (definiteness not needed here).

    Returns
    -------
    P : (n, n) array
        Symmetric PSD solution (read-only).

    Raises
    ------
    ValidationError
        Shapes, or ``A + B K`` not Schur stable (field ``K``): then the cost is
        infinite and (6.16) has no PSD solution.
    """
    Am = square_matrix("A", A)
    n = Am.shape[0]
    Bm = as_matrix("B", B, rows=n)
    m = Bm.shape[1]
    Km = as_matrix("K", K, rows=m, cols=n)
    Qm = symmetric_psd("Q", scalar_to_matrix(Q), size=n)
    Rm = symmetric_psd("R", scalar_to_matrix(R), size=m)
    Ac = Am + Bm @ Km
    rho = float(np.max(np.abs(np.linalg.eigvals(Ac))))
    if rho >= 1.0:
        raise ValidationError("K", f"A + B K is not Schur stable (spectral radius {rho:.6g}); (6.16) has no PSD solution")
    Qc = Qm + Km.T @ Rm @ Km
    # scipy solves a X a^H - X + q = 0; with a = Ac' this is Ac' X Ac - X + Qc = 0
    P = scipy.linalg.solve_discrete_lyapunov(Ac.T, Qc)
    return _freeze(0.5 * (P + P.T))


def _bound(name: str, value: ArrayLike | None, m: int, default: float) -> NDArray[np.float64]:
    if value is None:
        return np.full(m, default)
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(m, float(arr[0]))
    if arr.shape != (m,):
        raise ValidationError(name, f"expected a scalar or {m} values (one per input), got shape {np.shape(value)}")
    if np.any(np.isnan(arr)):
        raise ValidationError(name, "must not contain NaN")
    return arr


def _vector(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    return as_vector(name, value, size)


class LQRController:
    """Discrete LQR state feedback ``u = K (x - x_ref)`` with optional saturation (thesis 5.3).

    Implements :class:`smpc.controllers.Controller`. Its input ``x`` is the
    full state (or a state estimate, e.g. from :class:`smpc.kalman.KalmanFilter`).

    Parameters
    ----------
    system : LTISystem
        Discrete-time model (``Ts`` set) used for the design.
    Q : (n, n) array
        Symmetric PSD state weight.
    R : (m, m) array
        Symmetric PD input weight.
    u_min, u_max : float or (m,) array, optional
        Input bounds; the control is clipped to them (``info["saturated"]``
        says when it was). ``None`` means unbounded.

    Attributes
    ----------
    K : (m, n) array
        Gain for ``u = K x`` (minus the thesis's (5.3) gain).
    P : (n, n) array
        DARE solution (the MPC terminal weight S = P of Comparison 1).
    lqr : LQRResult
        Full design result.

    Notes
    -----
    The reference ``ref`` passed to :meth:`step` is a *target state*
    ``x_ref`` (``None`` = the origin). There is no input feed-forward: ``x_ref``
    must be an equilibrium reached with ``u = 0`` (for the arm, any hub angle
    at rest, ``[theta, 0, 0, 0]``); otherwise a steady-state offset remains.
    """

    def __init__(self, system: LTISystem, Q: ArrayLike, R: ArrayLike, *,
                 u_min: ArrayLike | None = None, u_max: ArrayLike | None = None) -> None:
        if not isinstance(system, LTISystem):
            raise ValidationError("system", f"expected an LTISystem, got {type(system).__name__}")
        if system.Ts is None:  # not system.is_discrete
            raise ValidationError("system", "LQRController needs a discrete-time model: call system.discretize(Ts) first")
        self.system = system
        self.lqr = dlqr(system.A, system.B, Q, R)
        self.K = self.lqr.K
        self.P = self.lqr.P
        self.Ts: float = float(system.Ts)
        self.n_inputs: int = system.n_inputs
        m = system.n_inputs
        self.u_min = _bound("u_min", u_min, m, -np.inf)
        self.u_max = _bound("u_max", u_max, m, np.inf)
        if np.any(self.u_min > self.u_max):
            raise ValidationError("u_min", "must be <= u_max element-wise")

    def reset(self) -> None:
        """Nothing to forget: the law is static."""

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        """``u = clip(K (x - ref), u_min, u_max)``.

        Parameters
        ----------
        x : (n,) array
            State (estimate) at this sample.
        ref : (n,) array, optional
            Target state; the origin when ``None``.

        Returns
        -------
        StepResult
            ``status = NOT_APPLICABLE``; ``info["saturated"]`` (bool) and
            ``info["u_unsaturated"]`` (the law before clipping).
        """
        t0 = time.perf_counter()
        n = self.system.n_states
        xv = _vector("x", x, n)
        e = xv if ref is None else xv - _vector("ref", ref, n)
        u_lin = self.K @ e
        u = np.clip(u_lin, self.u_min, self.u_max)
        saturated = bool(np.any(u != u_lin))
        return StepResult(u, SolverStatus.NOT_APPLICABLE, time.perf_counter() - t0,
                          info={"saturated": saturated, "u_unsaturated": u_lin})

