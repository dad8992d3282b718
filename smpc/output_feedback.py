"""Output-feedback stochastic MPC: Problem P4 on the Kalman estimate, chance constraints on the true state.

The thesis's P4 assumes the state is measured. A rig measures ``y = C x + v`` and the controller is
given the estimate ``xhat(t) = x(t|t)`` of the steady-state Kalman filter in the current-estimate
form of (5.13) (:class:`smpc.KalmanFilter`, the filter :func:`smpc.simulate` runs with
``feedback="estimate"``)::

    x(k+1) = A x(k) + B u(k) + F w(k),     Cov w = W
    y(k)   = C x(k) + v(k),                Cov v = V   (V > 0; w, v white, uncorrelated)
    xhat(k+1) = A xhat(k) + B u(k) + L nu(k+1),   nu(k+1) = y(k+1) - C (A xhat(k) + B u(k))

with ``L = Pbar C' S^-1``, ``S = C Pbar C' + V`` the innovation covariance and ``Pbar`` the filter
DARE's solution (:func:`smpc.steady_state_kalman`). Two facts of the Kalman filter make P4 serve
this case by data alone (Farina, Giulioni, Magni, Scattolini, Automatica 55, 2015, in the special
case of the Kalman gain):

* the innovations ``nu`` are white with covariance ``S``, uncorrelated with ``xhat(t)``: so the
  estimate obeys P4's model with ``F -> L`` and ``W -> S`` (``L S L'`` in place of ``F W F'``), and
  under ``u = ubar + K (xhat - xbar)`` its covariance ``Xhat(i) = Cov(xhat(t+i) - xbar(i))`` follows
  (6.7): ``Xhat(0) = 0``, ``Xhat(i+1) = (A + B K(i)) Xhat(i) (A + B K(i))' + L S L'``;
* the error ``e = x - xhat`` has covariance ``P_e = Pbar - L C Pbar`` (``gains.P_post``) and is
  orthogonal to every past innovation, hence to ``xhat(t+i) - xbar(i)``: ``x(t+i) = xhat(t+i) + e(t+i)``
  with ``Cov(x(t+i) - xbar(i)) = Xhat(i) + P_e``.

The state and terminal chance constraints are tightened with ``Xhat(i) + P_e``; ``P_e`` is data, so
it only moves the right sides (:attr:`smpc.sdp.p4.P4Data.state_error_cov`) and the structured solver
(:mod:`smpc.sdp.structured`) and Algorithm 1 are used unchanged, with their exit codes 0-7. The input
``u = ubar + K (xhat - xbar)`` depends on the estimate only: its covariance is ``K Xhat K'`` and its
constraints are those of P4.

Stationary, not time-varying
----------------------------
``P_e`` and ``L S L'`` are the steady-state ones. With the steady-state filter (constant ``L``) and an
initial error covariance ``Pbar`` (the prior of :class:`smpc.KalmanFilter` after ``reset``) the
innovations have covariance ``S`` and the error ``P_e`` at *every* sample: stationary is then exact
for the filter that is run, not an approximation. A time-varying filter would change ``L(k) S(k) L(k)'``
at every prediction stage, which P4's single ``F W F'`` (and the C port's single ``SDP_FWF``) cannot
hold; and after its transient it is the steady-state filter. So only a :class:`smpc.KalmanFilter`
is accepted as the observer.

Terminal set and ISS constraint
-------------------------------
* The mean dynamics are unchanged, so the terminal set Xf (6.17) (mean bounds under ``A + B K_LQ``)
  and its chance form (6.4) are those of :class:`smpc.StochasticMPC`; the terminal rows hold for the
  true ``x(t+N)`` (covariance ``Xhat(N) + P_e``: ``rf - kf diag(Hf P_e Hf')``).
  ``terminal_never_feasible`` uses ``X(N) >= L S L'`` and the shifted rows.
* The ISS constraint (6.33) is written for the estimate: ``V(xhat(t))``, ``V(xhat(t-1))`` and the
  "disturbance" ``xhat(t) - A xhat(t-1) - B u(t-1) = L nu(t)`` in place of ``F w(t-1)``; its constants
  (6.40), (6.41) do not depend on ``F``. It gives ISS of the estimate with respect to the innovations;
  the true state adds ``e``, whose covariance ``P_e`` is bounded (the error dynamics
  ``(I - L C) A`` are stable when ``(A, C)`` is detectable), so the closed loop stays mean-square bounded.

What the guarantee assumes
--------------------------
The model (A, B, C, F) exact; ``w``, ``v`` white, uncorrelated, with the covariances ``W``, ``V`` used in
the design; the steady-state Kalman filter above run on the same model with its initial error
covariance at most ``Pbar``. Cantelli's bound (6.14)/(6.15) then bounds ``P(b' x(t+i) >= xmax)`` for any
noise law of these covariances *unconditionally on the estimate's error*. Conditioned on the
information at ``t`` (what a receding-horizon guarantee is about) it holds when ``e(t)`` is independent of
``xhat(t)``, true for Gaussian noise; for non-Gaussian noise the estimation error is only uncorrelated
with the estimate, and the per-sample bound is a statement about the linear (second-order) model.

Observer gain
-------------
The Kalman gain is kept, for structure and by measurement. Structure: only the Kalman gain makes
``e`` orthogonal to the estimate; with any other gain ``Cov(x - xbar)`` has cross terms between
``xhat - xbar`` and ``e`` that depend on the plan's gains, and P4's structure (one covariance
recursion, ``P_e`` as data) no longer serves it. Measurement (:func:`observer_gain_sweep`): the
stationary variance of the true state along each constraint row under ``u = K_LQ xhat`` for the Kalman
gains of ``alpha V`` (any gain: the joint Lyapunov equation of ``(x, e)``,
:func:`stationary_output_feedback_covariance`), relative to ``alpha = 1``. On the peer segway
(position-only measurement, ``V = (1 deg)^2``) for ``alpha`` = 0.1, 0.3, 3, 10: position 0.919, 0.941,
1.110, 1.314; velocity 1.006, 1.004, 0.994, 0.982. A gain that trusts the measurement more trims the
position variance by up to 8 % (its standard deviation, Cantelli's back-off, by 4 %) and raises the
velocity's; the largest ratio over the rows is smallest at the Kalman gain. The gain of a retuned
observer is small against the loss of the orthogonality that lets P4 serve the problem.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.constraints import ChanceConstraint
from smpc.controllers import StepResult
from smpc.errors import ValidationError
from smpc.kalman import KalmanFilter, KalmanGains, TimeVaryingKalmanFilter, steady_state_kalman
from smpc.stochastic import SMPCConfig, SMPCPlan, StochasticMPC
from smpc.systems import LTISystem
from smpc.validation import as_matrix, symmetric_psd

__all__ = ["OutputFeedbackSMPC", "stationary_output_feedback_covariance", "observer_gain_sweep"]

#: relative tolerance when a given observer's model and covariances are compared with the design's
OBSERVER_MATCH_RTOL = 1e-9

#: Kalman filter fields -> the names of this module's arguments (errors name what the caller passed)
_FIELD = {"Qn": "W", "Rn": "V", "C": "C", "system": "system"}


def _measured_system(system: LTISystem, C: ArrayLike | None) -> LTISystem:
    """The model with the measured outputs ``y = C x`` (``D = 0``); checks what the filter needs."""
    if not isinstance(system, LTISystem) or not system.is_discrete:
        raise ValidationError("system", "expected a discrete LTISystem (call .discretize(Ts))")
    if system.n_disturbances == 0:
        raise ValidationError("system", "the model needs a disturbance matrix F (process noise F w)")
    n = system.n_states
    if C is None:
        if np.any(system.D != 0):
            raise ValidationError("system", "the measurement model is y = C x + v (D = 0); pass C explicitly")
        return system
    Cm = as_matrix("C", C, cols=n)
    if Cm.shape[0] == 0:
        raise ValidationError("C", f"expected at least one measured output (a (p, {n}) matrix)")
    return system.with_outputs(Cm)


def _kalman(system: LTISystem, W: NDArray[np.float64], V: NDArray[np.float64]) -> KalmanFilter:
    """The steady-state filter of the design, with the filter's errors renamed to this API's fields."""
    try:
        return KalmanFilter(system, W, V, process_noise="disturbance")
    except ValidationError as exc:
        raise ValidationError(_FIELD.get(exc.field, exc.field), str(exc).split(": ", 1)[-1]) from exc


def _check_observer(observer: Any, system: LTISystem, FWF: NDArray[np.float64], V: NDArray[np.float64]) -> KalmanFilter:
    """A given observer must be the steady-state filter of this design (same model and covariances)."""
    if isinstance(observer, TimeVaryingKalmanFilter) or not isinstance(observer, KalmanFilter):
        raise ValidationError("observer", "expected a steady-state smpc.KalmanFilter (the stationary design "
                                          f"assumes its constant gain), got {type(observer).__name__}")
    s = observer.system
    pairs = (("A", s.A, system.A), ("B", s.B, system.B), ("C", s.C, system.C), ("W", observer.Qn, FWF),
             ("V", observer.Rn, V))
    for name, got, want in pairs:
        if got.shape != want.shape or not np.allclose(got, want, rtol=OBSERVER_MATCH_RTOL, atol=0.0):
            raise ValidationError("observer", f"its {name} differs from the design's (the tightening would use "
                                              "another filter's covariances)")
    return observer


class OutputFeedbackSMPC(StochasticMPC):
    """Stochastic MPC on the Kalman estimate whose chance constraints hold for the true state.

    P4 and Algorithm 1 of :class:`smpc.StochasticMPC` on the estimate's model ``xhat+ = A xhat + B u +
    L nu`` (``F -> L``, ``W -> S``), with the filter's error covariance ``P_e`` added to every predicted
    state's covariance in the state and terminal chance constraints (module notes; equations in the
    documentation's concept page "Output feedback"). :meth:`step` takes the estimate ``x(t|t)``.

    Parameters
    ----------
    system : LTISystem
        Discrete model ``x+ = A x + B u + F w`` (``F`` required); its ``C`` is the measurement unless
        ``C`` is given.
    W : (q, q) array
        ``Cov(w)`` (process noise through ``F``), symmetric PSD.
    V : (p, p) array
        ``Cov(v)`` of the measurement noise, symmetric positive definite (the Kalman gain inverts
        ``C Pbar C' + V``; the limit ``V -> 0`` is approached with a small ``V``).
    Q, R : arrays
        Stage weights, as in :class:`smpc.StochasticMPC`.
    constraints : sequence of ChanceConstraint
        State and input chance constraints; the state ones are on the *true* state.
    config : SMPCConfig
    C : (p, n) array, optional
        Measurement matrix ``y = C x + v`` (default: ``system.C``, then ``system.D`` must be zero).
    observer : KalmanFilter, optional
        The steady-state filter that will be run (checked against ``system``, ``W``, ``V``); default: the
        one built from them (:meth:`make_observer` returns a fresh one).

    Attributes
    ----------
    measured_system : LTISystem
        The plant model with ``C`` (the base class's ``system`` is the estimate's model, ``F = L``).
    process_W, V : arrays
        ``Cov(w)``, ``Cov(v)``; the base class's ``W`` is the innovation covariance ``S``.
    gains : KalmanGains
        ``L``, ``P_prior = Pbar``, ``P_post = P_e`` of the filter.
    S : (p, p) array
        Innovation covariance ``C Pbar C' + V``.
    P_e : (n, n) array
        The filter's error covariance (``state_error_cov`` of the base class).

    Raises
    ------
    ValidationError
        ``C`` of the wrong shape, ``V`` not symmetric positive definite, ``W`` not PSD, ``(A, C)`` not
        detectable (field ``C``: an unobservable mode on or outside the unit circle), an ``observer``
        that is not this design's filter.
    """

    def __init__(self, system: LTISystem, W: ArrayLike, V: ArrayLike, Q: ArrayLike, R: ArrayLike,
                 constraints: Sequence[ChanceConstraint], config: SMPCConfig = SMPCConfig(), *,
                 C: ArrayLike | None = None, observer: KalmanFilter | None = None) -> None:
        measured = _measured_system(system, C)
        p = measured.n_outputs
        Wm = symmetric_psd("W", np.atleast_2d(np.asarray(W, dtype=float)), size=measured.n_disturbances)
        Vm = symmetric_psd("V", np.atleast_2d(np.asarray(V, dtype=float)), size=p)
        Vm = symmetric_psd("V", Vm, size=p, definite=True)
        FWF = measured.F @ Wm @ measured.F.T
        filt = _kalman(measured, Wm, Vm) if observer is None else _check_observer(observer, measured, FWF, Vm)
        gains: KalmanGains = filt.gains
        L = np.array(gains.L)
        S = measured.C @ gains.P_prior @ measured.C.T + Vm
        S = 0.5 * (S + S.T)
        self.measured_system = measured
        self.process_W = Wm
        self.V = Vm
        self.gains = gains
        self.S = S
        self.P_e = np.array(gains.P_post)
        self.observer = filt
        innovations = LTISystem(measured.A, measured.B, measured.C, None, L, measured.Ts, measured.state_names,
                                measured.input_names, measured.output_names,
                                tuple(f"innovation_{name}" for name in measured.output_names),
                                {**measured.metadata, "model": "Kalman estimate driven by its innovations"})
        super().__init__(innovations, S, Q, R, constraints, config, state_error_cov=self.P_e)

    def make_observer(self, x0: ArrayLike | None = None) -> KalmanFilter:
        """A fresh steady-state Kalman filter of this design (prior mean ``x0`` of the first measurement)."""
        return KalmanFilter(self.measured_system, self.process_W, self.V, x0=x0, process_noise="disturbance")

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        """One sample at the estimate ``x = x(t|t)`` of the filter (:meth:`smpc.StochasticMPC.step`)."""
        return super().step(x, ref)

    def true_state_covariance(self, plan: SMPCPlan) -> NDArray[np.float64]:
        """``Cov(x(t+i) - xbar(i))`` for ``i = 0..N`` along ``plan`` (N+1, n, n).

        ``Xhat(i) + P_e`` with ``Xhat(0) = 0`` and (6.7) driven by the innovations,
        ``Xhat(i+1) = (A + B K(i)) Xhat(i) (A + B K(i))' + L S L'``, propagated with the plan's gains
        (without the solver's regularisation ``eta``): what the chance constraints bound.
        """
        A, B = self.system.A, self.system.B
        L = self.gains.L
        LSL = L @ self.S @ L.T
        N, n = plan.K.shape[0], A.shape[0]
        Xh = np.zeros((N + 1, n, n))
        for i in range(N):
            Acl = A + B @ plan.K[i]
            Xi = Acl @ Xh[i] @ Acl.T + LSL
            Xh[i + 1] = 0.5 * (Xi + Xi.T)
        return Xh + self.P_e


def stationary_output_feedback_covariance(system: LTISystem, W: ArrayLike, V: ArrayLike, K: ArrayLike,
                                          G: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Stationary ``Cov(x)`` and ``Cov(e)`` under ``u = K xhat`` with a current-form observer of gain ``G``.

    ``xhat(k+1) = A xhat + B u + G (y(k+1) - C (A xhat + B u))`` for any constant ``G`` (the Kalman
    gain or not), so with ``z = [x; e]``, ``e = x - xhat``::

        x+ = (A + B K) x - B K e + F w
        e+ = (I - G C) A e + (I - G C) F w - G v+

    and ``Cov(z)`` solves a discrete Lyapunov equation (scipy). Returns ``(Cov(x), Cov(e))`` (n, n).

    Raises
    ------
    ValidationError
        Field ``K`` or ``G`` when ``A + B K`` or ``(I - G C) A`` is not stable (no stationary law).
    """
    A, B, C, F = system.A, system.B, system.C, system.F
    n, p = A.shape[0], C.shape[0]
    Km = as_matrix("K", K, rows=system.n_inputs, cols=n)
    Gm = as_matrix("G", G, rows=n, cols=p)
    Wm = symmetric_psd("W", np.atleast_2d(np.asarray(W, dtype=float)), size=F.shape[1])
    Vm = symmetric_psd("V", np.atleast_2d(np.asarray(V, dtype=float)), size=p)
    IGC = np.eye(n) - Gm @ C
    for name, M in (("K", A + B @ Km), ("G", IGC @ A)):
        if np.max(np.abs(np.linalg.eigvals(M))) >= 1.0:
            raise ValidationError(name, "the closed loop it gives is not stable: no stationary covariance")
    Phi = np.block([[A + B @ Km, -B @ Km], [np.zeros((n, n)), IGC @ A]])
    Gam = np.block([[F, np.zeros((n, p))], [IGC @ F, -Gm]])
    noise = scipy.linalg.block_diag(Wm, Vm)
    Z = scipy.linalg.solve_discrete_lyapunov(Phi, Gam @ noise @ Gam.T)
    Z = 0.5 * (Z + Z.T)
    return Z[:n, :n], Z[n:, n:]


def observer_gain_sweep(controller: OutputFeedbackSMPC, scales: Sequence[float] = (0.1, 0.3, 1.0, 3.0, 10.0)
                        ) -> dict[float, NDArray[np.float64]]:
    """The true state's stationary variance along each state constraint row, per observer gain.

    For each ``alpha`` in ``scales`` the gain is the steady-state Kalman gain designed with ``alpha V``
    (``alpha = 1``: the controller's own gain), the loop ``u = K_LQ xhat``
    (:func:`stationary_output_feedback_covariance`, true noise covariances ``W``, ``V``). Returns
    ``{alpha: diag(Bx Cov(x) Bx') / (the same with the Kalman gain)}`` (r,): a ratio above 1 is the
    extra variance, hence the extra back-off, that gain would cost the chance constraints.
    """
    ms = controller.measured_system
    FWF = ms.F @ controller.process_W @ ms.F.T
    Bx = controller.sx.directions
    variances: dict[float, NDArray[np.float64]] = {}
    for alpha in (1.0, *scales):
        G = steady_state_kalman(ms.A, ms.C, FWF, float(alpha) * controller.V).L
        Sx, _ = stationary_output_feedback_covariance(ms, controller.process_W, controller.V, controller.K_lq, G)
        variances[float(alpha)] = np.einsum("ij,jk,ik->i", Bx, Sx, Bx)
    ref = variances[1.0]
    return {float(a): variances[float(a)] / ref for a in scales}
