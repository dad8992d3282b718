"""Discrete Kalman filters in the *filter* (current-estimate) form of thesis (5.13).

Model (5.13)::

    x(k+1) = A x(k) + B u(k) + v_x(k),     E[v_x v_x'] = Qn     (process noise)
    y(k)   = C x(k) + v_y(k),              E[v_y v_y'] = Rn     (measurement noise)

``v_x`` and ``v_y`` white, Gaussian, uncorrelated with each other and with
``x(0) ~ N(x0, P0)``. With ``process_noise="disturbance"`` the process noise
enters through the model's ``F`` instead: ``v_x = F w``, ``E[w w'] = Qn``, so
the state-level covariance is ``F Qn F'``. The thesis's arm filter uses the
state form with ``Qn = 100 I4``, ``Rn = I2`` (Table 5.1).

Recursion (5.13), the filter form (the estimate at ``k`` uses ``y`` up to ``k``;
MATLAB's ``kalman`` "current" estimator)::

    predict:  x(k|k-1) = A x(k-1|k-1) + B u(k-1)
              P(k|k-1) = A P(k-1|k-1) A' + Qn
    correct:  L(k)     = P(k|k-1) C' [C P(k|k-1) C' + Rn]^-1
              x(k|k)   = x(k|k-1) + L(k) [y(k) - C x(k|k-1)]
              P(k|k)   = P(k|k-1) - L(k) C P(k|k-1)

i.e. ``x(k+1|k+1) = A x(k|k) + B u(k) + L(k+1)[y(k+1) - C(A x(k|k) + B u(k))]``
as printed in the thesis. The one-step *predictor* ``x(k+1|k)`` (estimate from
``y`` up to ``k``) is available too (:attr:`KalmanFilter.x_prior` after
:meth:`predict`; its gain is ``A L``).

The steady-state prior covariance ``Pbar = lim P(k|k-1)`` is the stabilising
solution of the *filter* DARE (the dual of the LQR one)::

    Pbar = A Pbar A' - A Pbar C' (C Pbar C' + Rn)^-1 C Pbar A' + Qn

computed with ``scipy.linalg.solve_discrete_are(A', C', Qn, Rn)``; the
steady-state gain is ``L = Pbar C' (C Pbar C' + Rn)^-1`` and the posterior
covariance ``P = Pbar - L C Pbar``.

Loop order (thesis and :mod:`smpc.simulation`): at sample ``k`` measure
``y(k)``, call ``update(y(k), u(k-1))`` to get ``x(k|k)``, compute ``u(k)``
from it, apply it. Right after :meth:`KalmanFilter.reset` the stored estimate
``x0`` is the prior of the *first* measurement, so the first ``update`` only
corrects (its ``u_prev`` is not used).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.lqr import scalar_to_matrix
from smpc.systems import LTISystem
from smpc.validation import as_matrix, as_vector, square_matrix, symmetric_psd

__all__ = ["KalmanGains", "steady_state_kalman", "KalmanFilter", "TimeVaryingKalmanFilter"]

ProcessNoise = Literal["state", "disturbance"]


def _freeze(a: NDArray) -> NDArray:
    a = np.array(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class KalmanGains:
    """Steady-state Kalman filter of (5.13).

    Attributes
    ----------
    L : (n, p) array
        Filter (current-estimate) gain: ``x(k|k) = x(k|k-1) + L (y(k) - C x(k|k-1))``.
    P_prior : (n, n) array
        ``Pbar = lim P(k|k-1)``, the stabilising solution of the filter DARE.
    P_post : (n, n) array
        ``lim P(k|k) = Pbar - L C Pbar``, covariance of ``x(k) - x(k|k)``.
    predictor_gain : (n, p) array
        ``A L``: gain of the one-step predictor
        ``x(k+1|k) = A x(k|k-1) + B u(k) + A L (y(k) - C x(k|k-1))``.
    error_poles : (n,) complex array
        Eigenvalues of ``A - A L C`` (= those of ``A - L C A``), the estimation
        error dynamics; inside the unit circle.
    Qn : (n, n) array
        State-level process-noise covariance used (``F Qn F'`` in the disturbance form).
    Rn : (p, p) array
        Measurement-noise covariance.
    """

    L: NDArray[np.float64]
    P_prior: NDArray[np.float64]
    P_post: NDArray[np.float64]
    predictor_gain: NDArray[np.float64]
    error_poles: NDArray[np.complex128]
    Qn: NDArray[np.float64]
    Rn: NDArray[np.float64]


def _undetectable_modes(A: NDArray, C: NDArray, tol: float = 1e-9) -> list[complex]:
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(C, 2)) if C.size else 0.0)
    bad = []
    for lam in np.linalg.eigvals(A):
        if abs(lam) < 1.0 - tol:
            continue
        sv = np.linalg.svd(np.vstack([A - lam * np.eye(n), C]), compute_uv=False)
        if sv.size < n or sv[n - 1] <= tol * scale:
            bad.append(complex(lam))
    return bad


def steady_state_kalman(A: ArrayLike, C: ArrayLike, Qn: ArrayLike, Rn: ArrayLike) -> KalmanGains:
    """Steady-state gain and covariances of the filter (5.13) from the dual DARE.

    Parameters
    ----------
    A : (n, n) array
        Discrete state matrix.
    C : (p, n) array
        Output matrix.
    Qn : (n, n) array
        State-level process-noise covariance, symmetric PSD.
    Rn : (p, p) array
        Measurement-noise covariance, symmetric positive definite.

    Returns
    -------
    KalmanGains

    Raises
    ------
    ValidationError
        Shapes, ``Qn`` not PSD, ``Rn`` not PD, ``(A, C)`` not detectable
        (field ``C``), or no stabilising solution (field ``Qn``: a mode on the
        unit circle not excited by the process noise).
    """
    A = square_matrix("A", A)
    n = A.shape[0]
    C = as_matrix("C", C, cols=n)
    p = C.shape[0]
    if p == 0:
        raise ValidationError("C", "at least one measured output is needed")
    Qn = symmetric_psd("Qn", scalar_to_matrix(Qn), size=n)
    Rn = symmetric_psd("Rn", scalar_to_matrix(Rn), size=p, definite=True)
    bad = _undetectable_modes(A, C)
    if bad:
        raise ValidationError("C", "(A, C) is not detectable: the mode(s) "
                                   + ", ".join(f"{z:.6g}" for z in bad)
                                   + " on or outside the unit circle are unobservable, so no convergent filter exists")
    try:
        Pbar = scipy.linalg.solve_discrete_are(A.T, C.T, Qn, Rn)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValidationError("Qn", "the filter Riccati equation has no stabilising solution "
                                    f"(is a mode on the unit circle not excited by the process noise?): {exc}") from exc
    Pbar = 0.5 * (Pbar + Pbar.T)
    S = C @ Pbar @ C.T + Rn
    L = np.linalg.solve(S, C @ Pbar).T          # Pbar C' S^-1 (S, Pbar symmetric)
    Ppost = Pbar - L @ C @ Pbar
    Ppost = 0.5 * (Ppost + Ppost.T)
    poles = np.linalg.eigvals(A - A @ L @ C)
    if np.max(np.abs(poles)) >= 1.0:
        raise ValidationError("Qn", f"the filter Riccati solution is not stabilising (max |pole| {np.max(np.abs(poles)):.6g})")
    return KalmanGains(_freeze(L), _freeze(Pbar), _freeze(Ppost), _freeze(A @ L), _freeze(poles), Qn, Rn)


def _state_noise(system: LTISystem, Qn: ArrayLike, process_noise: str) -> NDArray[np.float64]:
    if process_noise == "state":
        return symmetric_psd("Qn", scalar_to_matrix(Qn), size=system.n_states)
    if process_noise == "disturbance":
        if system.n_disturbances == 0:
            raise ValidationError("process_noise", "'disturbance' needs a model with a disturbance input F (n x q, q > 0)")
        W = symmetric_psd("Qn", scalar_to_matrix(Qn), size=system.n_disturbances)
        return system.F @ W @ system.F.T
    raise ValidationError("process_noise", f"expected 'state' or 'disturbance', got {process_noise!r}")


def _vector(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    return as_vector(name, value, size)


class _FilterBase:
    """Shared state handling: the estimate is either a prior x(k|k-1) or a posterior x(k|k)."""

    system: LTISystem
    Ts: float
    _x: NDArray[np.float64]
    _P: NDArray[np.float64]
    _posterior: bool

    if TYPE_CHECKING:  # each filter's own time and measurement updates, which update() and estimate() call
        def predict(self, u: ArrayLike) -> NDArray[np.float64]: ...

        def correct(self, y: ArrayLike) -> NDArray[np.float64]: ...

    def _predict_mean(self, u: ArrayLike) -> None:
        """``x(k+1|k) = A x(k|k) + B u(k)`` (a posterior estimate is required); the filter updates ``P``."""
        if not self._posterior:
            raise ValidationError("u", "predict() needs a corrected estimate x(k|k); call correct(y) first")
        s = self.system
        self._x = s.A @ self._x + s.B @ _vector("u", u, s.n_inputs)

    def _require_prior(self) -> None:
        """A measurement update needs a prior estimate x(k|k-1)."""
        if self._posterior:
            raise ValidationError("y", "the estimate already includes a measurement at this sample; call predict(u) first")

    def _correct_mean(self, y: ArrayLike, L: NDArray[Any]) -> None:
        """``x(k|k) = x(k|k-1) + L (y(k) - C x(k|k-1))`` with the gain ``L`` (n, p); the innovation is kept as
        ``last_innovation``. The filter updates ``P``."""
        s = self.system
        innovation = _vector("y", y, s.n_outputs) - s.C @ self._x
        self._x = self._x + L @ innovation
        self.last_innovation = innovation

    def _setup(self, system: LTISystem, Qn: ArrayLike, Rn: ArrayLike, process_noise: str) -> None:
        if not isinstance(system, LTISystem):
            raise ValidationError("system", f"expected an LTISystem, got {type(system).__name__}")
        if not system.is_discrete:
            raise ValidationError("system", "the Kalman filter needs a discrete-time model: call system.discretize(Ts) first")
        if np.any(system.D != 0):
            raise ValidationError("system", "the filter assumes y = C x + v (D = 0), as in (5.13)")
        self.system = system
        self.Ts = float(system.Ts)  # type: ignore[arg-type]
        self.Qn = _state_noise(system, Qn, process_noise)
        self.Rn = symmetric_psd("Rn", scalar_to_matrix(Rn), size=system.n_outputs, definite=True)
        self.process_noise = process_noise

    @property
    def x_hat(self) -> NDArray[np.float64]:
        """Current estimate (a copy): ``x(k|k)`` after a correction, ``x(k|k-1)`` after a prediction or reset."""
        return self._x.copy()

    @property
    def P(self) -> NDArray[np.float64]:
        """Error covariance of :attr:`x_hat` (a copy): ``P(k|k)`` or ``P(k|k-1)``."""
        return self._P.copy()

    @property
    def is_posterior(self) -> bool:
        """True when :attr:`x_hat` already includes the latest measurement."""
        return self._posterior

    def update(self, y: ArrayLike, u_prev: ArrayLike | None = None) -> NDArray[np.float64]:
        """One sample of (5.13): predict with ``u_prev`` (if needed), correct with ``y``.

        Parameters
        ----------
        y : (p,) array
            Measurement ``y(k)``.
        u_prev : (m,) array, optional
            Input ``u(k-1)`` applied since the previous measurement. Required
            when the stored estimate is a posterior ``x(k-1|k-1)``; not used
            when it is already the prior of this sample (right after
            :meth:`reset` or :meth:`predict`).

        Returns
        -------
        x_hat : (n,) array
            ``x(k|k)``.
        """
        if self._posterior:
            if u_prev is None:
                raise ValidationError("u_prev", "the input applied since the last measurement is needed to predict")
            self.predict(u_prev)
        return self.correct(y)

    def estimate(self, y: ArrayLike, u_prev: ArrayLike) -> NDArray[np.float64]:
        """Alias of :meth:`update` with the argument order of ``smpc.simulation.Estimator``."""
        return self.update(y, u_prev)


class KalmanFilter(_FilterBase):
    """Steady-state Kalman filter, filter form of (5.13) with the constant gain ``L``.

    Parameters
    ----------
    system : LTISystem
        Discrete model ``x+ = A x + B u (+ F w)``, ``y = C x`` (``D = 0``).
    Qn : array
        Process-noise covariance: ``(n, n)`` on the state (``process_noise="state"``,
        the thesis's form) or ``(q, q)`` of ``w`` through ``F``
        (``process_noise="disturbance"``).
    Rn : (p, p) array
        Measurement-noise covariance (positive definite).
    x0 : (n,) array, optional
        Default prior mean of the first measurement's state (zeros).
    process_noise : {"state", "disturbance"}

    Attributes
    ----------
    gains : KalmanGains
        ``L``, ``P_prior``, ``P_post``, ...
    L : (n, p) array
        Constant filter gain.

    Notes
    -----
    The covariance does not evolve: :attr:`P` is ``gains.P_post`` after a
    correction and ``gains.P_prior`` after a prediction or reset; the ``P0``
    argument of :meth:`reset` is accepted for interface compatibility with
    :class:`TimeVaryingKalmanFilter` and not used.
    """

    def __init__(self, system: LTISystem, Qn: ArrayLike, Rn: ArrayLike, *, x0: ArrayLike | None = None,
                 process_noise: ProcessNoise = "state") -> None:
        self._setup(system, Qn, Rn, process_noise)
        self.gains = steady_state_kalman(system.A, system.C, self.Qn, self.Rn)
        self.L = self.gains.L
        n = system.n_states
        self._x0 = np.zeros(n) if x0 is None else _vector("x0", x0, n)
        self.reset()

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Start again from the prior ``x0`` (default: the constructor's) of the first measurement.

        ``P0`` is validated but not used (the gain is constant).
        """
        n = self.system.n_states
        self._x = self._x0.copy() if x0 is None else _vector("x0", x0, n)
        if P0 is not None:
            symmetric_psd("P0", P0, size=n)
        self._P = np.array(self.gains.P_prior)
        self._posterior = False

    def predict(self, u: ArrayLike) -> NDArray[np.float64]:
        """``x(k+1|k) = A x(k|k) + B u(k)``; returns it. Needs a posterior estimate."""
        self._predict_mean(u)
        self._P = np.array(self.gains.P_prior)
        self._posterior = False
        return self._x.copy()

    def correct(self, y: ArrayLike) -> NDArray[np.float64]:
        """``x(k|k) = x(k|k-1) + L (y(k) - C x(k|k-1))``; returns it. Needs a prior estimate."""
        self._require_prior()
        self._correct_mean(y, self.L)
        self._P = np.array(self.gains.P_post)
        self._posterior = True
        return self._x.copy()


class TimeVaryingKalmanFilter(_FilterBase):
    """Kalman filter (5.13) propagating ``P(k|k-1)``, ``P(k|k)`` and the gain ``L(k)``.

    Same constructor and methods as :class:`KalmanFilter`, plus ``P0`` (the
    covariance of ``x(0)`` around ``x0``, default ``gains.P_prior`` of the
    steady-state filter, with which the two filters coincide). ``L(k)`` tends
    to the steady-state ``L`` and ``P(k|k-1)`` to ``Pbar`` under the usual
    detectability/stabilisability conditions (the thesis's "convergence of
    L(k) to L").

    The correction uses the Joseph form
    ``P(k|k) = (I - L C) P(k|k-1) (I - L C)' + L Rn L'`` (algebraically equal to
    ``P(k|k-1) - L C P(k|k-1)`` of (5.13), numerically symmetric and PSD).

    Attributes
    ----------
    gain : (n, p) array
        ``L(k)`` used by the latest correction (``None`` before the first).
    """

    def __init__(self, system: LTISystem, Qn: ArrayLike, Rn: ArrayLike, *, x0: ArrayLike | None = None,
                 P0: ArrayLike | None = None, process_noise: ProcessNoise = "state") -> None:
        self._setup(system, Qn, Rn, process_noise)
        n = system.n_states
        self._x0 = np.zeros(n) if x0 is None else _vector("x0", x0, n)
        if P0 is None:
            self._P0 = np.array(steady_state_kalman(system.A, system.C, self.Qn, self.Rn).P_prior)
        else:
            self._P0 = np.array(symmetric_psd("P0", P0, size=n))
        self.gain: NDArray[np.floating[Any]] | None = None  # float64; np.linalg.solve's stub says floating
        self.reset()

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Start again from ``x(0) ~ N(x0, P0)`` (defaults: the constructor's), as a prior."""
        n = self.system.n_states
        self._x = self._x0.copy() if x0 is None else _vector("x0", x0, n)
        self._P = self._P0.copy() if P0 is None else np.array(symmetric_psd("P0", P0, size=n))
        self._posterior = False
        self.gain = None

    def predict(self, u: ArrayLike) -> NDArray[np.float64]:
        """``x(k+1|k) = A x(k|k) + B u``, ``P(k+1|k) = A P(k|k) A' + Qn``."""
        self._predict_mean(u)
        s = self.system
        P = s.A @ self._P @ s.A.T + self.Qn
        self._P = 0.5 * (P + P.T)
        self._posterior = False
        return self._x.copy()

    def correct(self, y: ArrayLike) -> NDArray[np.float64]:
        """``L(k) = P(k|k-1) C' (C P(k|k-1) C' + Rn)^-1``, then the measurement update."""
        self._require_prior()
        s = self.system
        C = s.C
        S = C @ self._P @ C.T + self.Rn
        L = np.linalg.solve(S, C @ self._P).T
        self._correct_mean(y, L)
        IKC = np.eye(s.n_states) - L @ C
        P = IKC @ self._P @ IKC.T + L @ self.Rn @ L.T
        self._P = 0.5 * (P + P.T)
        self._posterior = True
        self.gain = L
        return self._x.copy()
