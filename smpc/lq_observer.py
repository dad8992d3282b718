"""The LQ regulator with observer and integral action of thesis 4.7.3, designed and run as a sampled controller.

:func:`design_lq_observer_integral` gives the continuous design (:class:`LQObserverIntegralDesign`:
state feedback and integral gains by LQ on the integral-augmented model, observer gain by pole
placement, reference feed-forward); :class:`LQObserverIntegral` discretises the whole controller
(emulation, ZOH or Tustin) and runs it on the measurement vector. Like the other classical laws
(:mod:`smpc.classic`), ``step(x, ref)`` takes the measurements ``y``, not a state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from smpc.compensator import CompensatorController, discretize_compensator, measurement_vector, scalar_reference
from smpc.controllers import StepResult
from smpc.errors import SMPCError, ValidationError
from smpc.lqr import LQRResult, lqr_continuous
from smpc.systems import LTISystem, augment_integral
from smpc.validation import positive_int, real_scalar

__all__ = ["LQObserverIntegralDesign", "design_lq_observer_integral", "LQObserverIntegral"]


@dataclass(frozen=True, eq=False)
class LQObserverIntegralDesign:
    """Continuous-time design of thesis 4.7.3 (signs: ``u = K [x; v]``, observer ``A + L C``).

    Plant ``x' = A x + B u``, ``y = C x``; integrator ``v' = r - C_k x``
    (augmented model ``[[A, 0], [-C_k, 0]]``, ``[B; 0]``, reference input ``[0; 1]``).

    Attributes
    ----------
    lq : LQRResult
        Continuous LQ design on the augmented model; ``lq.K`` (1 x n+1 for one
        input) is for ``u = K [x; v]`` (the thesis's ``tau = -K chi`` has the
        opposite sign).
    K_x : (m, n) array
        State part of ``lq.K``.
    K_v : (m, 1) array
        Integral part of ``lq.K``.
    L : (n, p) array
        Observer gain for ``x_hat' = A x_hat + B u - L (y - C x_hat)``, i.e.
        error dynamics ``A + L C`` (the thesis's sign).
    observer_poles : (n,) complex array
        Eigenvalues of ``A + L C`` (the requested ones, as placed).
    controller_poles : (n+1,) complex array
        Eigenvalues of the augmented ``A_aug + B_aug K``.
    x_ss, u_ss : (n,), (m,) arrays
        Equilibrium per unit reference: ``A x_ss + B u_ss = 0``, ``C_k x_ss = 1``
        (used by ``reference="state"``).
    N_r : (m,) array
        Reference feed-forward ``u_ss - K_x x_ss`` (zero for ``reference="integral"``).
    controller : LTISystem
        The continuous controller: state ``[x_hat; v]``, inputs ``[y; r]``, output ``u``.
    plant : LTISystem
        The continuous design model.
    output_index : int
    integral_of : {"measurement", "estimate"}
    reference : {"state", "integral"}
    """

    lq: LQRResult
    K_x: NDArray[np.float64]
    K_v: NDArray[np.float64]
    L: NDArray[np.float64]
    observer_poles: NDArray[np.complex128]
    controller_poles: NDArray[np.complex128]
    x_ss: NDArray[np.float64]
    u_ss: NDArray[np.float64]
    N_r: NDArray[np.float64]
    controller: LTISystem
    plant: LTISystem
    output_index: int
    integral_of: str
    reference: str

    def closed_loop_matrix(self) -> NDArray[np.float64]:
        """State matrix of plant + controller in continuous time, state ``[x; x_hat; v]``.

        Its eigenvalues are ``controller_poles`` together with
        ``observer_poles`` (separation principle).
        """
        P, Ctl = self.plant, self.controller
        n, nc = P.n_states, Ctl.n_states
        p = P.n_outputs
        By = Ctl.B[:, :p]
        Dy = Ctl.D[:, :p]
        M = np.zeros((n + nc, n + nc))
        M[:n, :n] = P.A + P.B @ Dy @ P.C
        M[:n, n:] = P.B @ Ctl.C
        M[n:, :n] = By @ P.C
        M[n:, n:] = Ctl.A
        return M


def _observer_gain(system: LTISystem, observer_poles: ArrayLike) -> tuple[NDArray, NDArray]:
    """Observer gain ``L`` with ``eig(A + L C) = observer_poles`` (place_poles on ``(A', C')``: ``eig(A' - C' G)``,
    ``L = -G'``), and the eigenvalues placed (checked against the request to 1e-6)."""
    n = system.n_states
    poles = np.atleast_1d(np.asarray(observer_poles, dtype=complex)).reshape(-1)
    if poles.size != n:
        raise ValidationError("observer_poles", f"expected {n} poles (one per plant state), got {poles.size}")
    if not np.all(np.isfinite(poles)):
        raise ValidationError("observer_poles", "must be finite")
    if np.any(poles.real >= 0):
        raise ValidationError("observer_poles", "must lie in the open left half-plane")
    rank_c = int(np.linalg.matrix_rank(system.C))
    vals, counts = np.unique(np.round(poles, 12), return_counts=True)
    if np.any(counts > rank_c):
        raise ValidationError("observer_poles", f"a pole repeated {counts.max()} times cannot be placed with "
                                                f"rank(C) = {rank_c} outputs (multiplicity must be <= rank C)")
    place_arg = poles.real if np.all(poles.imag == 0) else poles
    try:
        res = scipy.signal.place_poles(system.A.T, system.C.T, place_arg)
    except ValueError as exc:
        raise ValidationError("observer_poles", f"cannot be placed: {exc}") from exc
    L = -np.asarray(res.gain_matrix).T
    placed = np.linalg.eigvals(system.A + L @ system.C)
    if not _same_multiset(placed, poles, 1e-6):
        raise SMPCError(f"observer_poles: placement inaccurate, got {np.sort_complex(placed)} for {np.sort_complex(poles)}")
    return L, placed


def _reference_feedforward(system: LTISystem, k: int, K_x: NDArray,
                           reference: str) -> tuple[NDArray, NDArray, NDArray]:
    """``(x_ss, u_ss, N_r)`` per unit reference: the equilibrium with output ``k`` at 1 and the feed-forward
    ``N_r = u_ss - K_x x_ss`` (``reference="state"``), zeros for ``reference="integral"``."""
    n, m = system.n_states, system.n_inputs
    if reference == "state":
        M = np.block([[system.A, system.B], [system.C[k:k + 1, :], np.zeros((1, m))]])
        rhs = np.zeros(n + 1)
        rhs[n] = 1.0
        sol, *_ = np.linalg.lstsq(M, rhs, rcond=None)
        if np.linalg.norm(M @ sol - rhs) > 1e-9 * max(1.0, float(np.linalg.norm(M))):
            raise ValidationError("reference", "no equilibrium of the plant gives the controlled output 1; use reference='integral'")
        x_ss, u_ss = sol[:n], sol[n:]
        N_r = u_ss - K_x @ x_ss
    else:
        x_ss, u_ss = np.zeros(n), np.zeros(m)
        N_r = np.zeros(m)
    return x_ss, u_ss, N_r


def _controller_system(system: LTISystem, k: int, K_x: NDArray, K_v: NDArray, L: NDArray, N_r: NDArray,
                       integral_of: str) -> LTISystem:
    """The continuous controller of 4.7.3: state ``[x_hat; v]``, inputs ``[y (p); r (1)]``, output ``u``."""
    n, m, p = system.n_states, system.n_inputs, system.n_outputs
    A, B, C = system.A, system.B, system.C
    Ac = np.zeros((n + 1, n + 1))
    Ac[:n, :n] = A + L @ C + B @ K_x
    Ac[:n, n:] = B @ K_v
    Bc = np.zeros((n + 1, p + 1))
    Bc[:n, :p] = -L
    Bc[:n, p] = B @ N_r
    Bc[n, p] = 1.0
    if integral_of == "measurement":
        Bc[n, k] = -1.0
    else:
        Ac[n, :n] = -C[k, :]
    Cc = np.hstack([K_x, K_v])
    Dc = np.zeros((m, p + 1))
    Dc[:, p] = N_r
    ctl = LTISystem(Ac, Bc, Cc, Dc, None, None,
                    tuple(f"{s}_hat" for s in system.state_names) + ("v",), system.output_names + ("ref",),
                    system.input_names)
    return ctl


def design_lq_observer_integral(system: LTISystem, Q: ArrayLike, R: ArrayLike, observer_poles: ArrayLike, *,
                                output_index: int = 0,
                                integral_of: Literal["measurement", "estimate"] = "measurement",
                                reference: Literal["state", "integral"] = "state") -> LQObserverIntegralDesign:
    """Continuous LQ + full-order observer + integral action, thesis 4.7.3.

    Steps (thesis 4.7.3, Fig. 4.15):

    1. augment the continuous plant with ``v' = r - C_k x`` (:func:`smpc.systems.augment_integral`);
    2. LQ gain from :func:`smpc.lqr.lqr_continuous` with ``Q`` ((n+1) x (n+1)) and ``R``
       (thesis: ``Q = diag(50, 1, 1, 1, 0.05)``, ``R = 1000``);
    3. full-order Luenberger observer of the plant state from *all* outputs,
       eigenvalues of ``A + L C`` placed at ``observer_poles`` with
       ``scipy.signal.place_poles`` on the dual pair ``(A', C')`` (thesis:
       ``-5, -5, -10, -10``; a repeated pole is placeable when its multiplicity
       does not exceed ``rank C``, here 2 outputs);
    4. controller ``u = K_x x_hat + K_v v + N_r r``,
       ``x_hat' = A x_hat + B u - L (y - C x_hat)``,
       ``v' = r - y_k`` (``integral_of="measurement"``) or ``r - C_k x_hat`` (``"estimate"``, as printed).

    Parameters
    ----------
    system : LTISystem
        Continuous plant (``Ts is None``), ``D = 0``.
    Q : (n+1, n+1) array
        LQ weight on ``[x; v]``.
    R : (m, m) array
        LQ input weight.
    observer_poles : (n,) array
        Requested eigenvalues of ``A + L C`` [rad/s] (complex ones in conjugate pairs).
    output_index : int
        Output whose error is integrated (0: hub angle).
    integral_of : {"measurement", "estimate"}
        Integrate the measured output (default: zero steady-state error for
        any plant the loop stabilises, e.g. with gain errors or a constant
        torque offset, the reason the thesis adds the integrator) or its
        estimate ``C_k x_hat`` (the thesis's printed regulator, ``v = C1 x_hat - theta0``
        up to the sign; with a model mismatch it leaves an offset).
    reference : {"state", "integral"}
        ``"state"``: regulate ``x_hat`` to the equilibrium ``x_ss r`` with the
        feed-forward ``N_r r`` (the reference acts at once);
        ``"integral"``: the reference enters only through ``v`` (the printed
        equations taken literally; with ``Q[v, v] = 0.05`` the integral pole is
        at about -0.03 rad/s, so a step takes minutes).

    Returns
    -------
    LQObserverIntegralDesign

    Raises
    ------
    ValidationError
        Discrete or feed-through model, shapes, unplaceable poles
        (field ``observer_poles``), no equilibrium for ``reference="state"``.
    """
    if not isinstance(system, LTISystem):
        raise ValidationError("system", f"expected an LTISystem, got {type(system).__name__}")
    if system.is_discrete:
        raise ValidationError("system", "the 4.7.3 design is continuous: pass the continuous model (Ts=None)")
    if np.any(system.D != 0):
        raise ValidationError("system", "the observer assumes y = C x (D = 0)")
    if integral_of not in ("measurement", "estimate"):
        raise ValidationError("integral_of", f"expected 'measurement' or 'estimate', got {integral_of!r}")
    if reference not in ("state", "integral"):
        raise ValidationError("reference", f"expected 'state' or 'integral', got {reference!r}")
    n, p = system.n_states, system.n_outputs
    k = positive_int("output_index", output_index, minimum=0)
    if k >= p:
        raise ValidationError("output_index", f"expected 0..{p - 1}, got {k}")
    aug = augment_integral(system, k)
    lq = lqr_continuous(aug.system.A, aug.system.B, Q, R)
    K_x = lq.K[:, :n]
    K_v = lq.K[:, n:]

    L, placed = _observer_gain(system, observer_poles)

    x_ss, u_ss, N_r = _reference_feedforward(system, k, K_x, reference)

    ctl = _controller_system(system, k, K_x, K_v, L, N_r, integral_of)
    f = _freeze
    return LQObserverIntegralDesign(lq, f(K_x), f(K_v), f(L), f(placed), f(lq.closed_loop_poles), f(x_ss), f(u_ss),
                                    f(N_r), ctl, system, k, integral_of, reference)


def _freeze(a: NDArray) -> NDArray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def _same_multiset(a: NDArray, b: NDArray, tol: float) -> bool:
    rest = list(np.asarray(a, dtype=complex))  # the members of a not yet matched
    for z in np.asarray(b, dtype=complex):
        j = int(np.argmin([abs(z - w) for w in rest]))
        if abs(z - rest[j]) > tol * max(1.0, abs(z)):
            return False
        rest.pop(j)
    return True


class LQObserverIntegral(CompensatorController):
    """The 4.7.3 regulator (LQ + observer + integral) run as a sampled controller.

    The continuous controller of :func:`design_lq_observer_integral` (state
    ``[x_hat; v]``, inputs ``[y; r]``, output ``u``) is discretised as a whole
    (*emulation*) with ``scipy.signal.cont2discrete``:

    - ``method="zoh"`` (default): exact for ``y`` and ``r`` held over the
      sample, ``u(k) = Cc xi(k) + Dc [y(k); r(k)]``; as ``Dc`` has no ``y``
      part, ``u(k)`` uses the measurements up to ``k-1`` (one-sample delay,
      negligible when ``Ts`` is small next to the observer poles);
    - ``method="tustin"``: bilinear map (direct feed-through of ``y(k)``).

    The observer inside integrates the controller's own ``u``; if the plant
    clips it, the estimate is biased while clipping.

    Parameters
    ----------
    system, Q, R, observer_poles, output_index, integral_of, reference
        As :func:`design_lq_observer_integral`.
    Ts : float
        Sample time [s].
    method : {"zoh", "tustin"}

    Notes
    -----
    ``step(x, ref)``: ``x`` is the measurement vector ``y`` (all outputs used
    by the observer, rad and m for the arm), ``ref`` the reference of
    ``y[output_index]`` (rad).
    """

    def __init__(self, system: LTISystem, Q: ArrayLike, R: ArrayLike, observer_poles: ArrayLike, Ts: float, *,
                 output_index: int = 0, integral_of: Literal["measurement", "estimate"] = "measurement",
                 reference: Literal["state", "integral"] = "state", method: str = "zoh") -> None:
        self.design = design_lq_observer_integral(system, Q, R, observer_poles, output_index=output_index,
                                                  integral_of=integral_of, reference=reference)
        self.Ts = real_scalar("Ts", Ts, positive=True)
        self.method = method
        c = self.design.controller
        self._core = discretize_compensator(c.A, c.B, c.C, c.D, self.Ts, method)
        self.n_inputs: int = system.n_inputs
        self._p = system.n_outputs

    @property
    def x_hat(self) -> NDArray[np.float64]:
        """Current plant-state estimate (a copy)."""
        return self._core.xi[:-1].copy()

    @property
    def integral(self) -> float:
        """Current integrator state ``v`` [output unit x s]."""
        return float(self._core.xi[-1])

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        """One sample: ``u(k) = Cd xi(k) + Dd [y(k); r(k)]``, then advance ``xi``.

        Parameters
        ----------
        x : (p,) array
            Measurement vector ``y(k)``.
        ref : float or (1,) array, optional
            Reference of ``y[output_index]``; 0 when ``None``.
        """
        t0 = time.perf_counter()
        y = measurement_vector("x", x, 0)
        if y.size != self._p:
            raise ValidationError("x", f"expected the {self._p} measured outputs, got {y.size}")
        v = np.append(y, scalar_reference(ref))
        return self._respond(v, t0, lambda: {"x_hat": self.x_hat, "integral": self.integral})
