"""Classical output-feedback controllers of the thesis: PD (5.2), SISO lead loop (4.7.2), LQ + observer + integral (4.7.3).

All three are *output-feedback* laws: the vector ``x`` passed to ``step(x, ref)``
is the measurement vector ``y`` (for the arm ``[theta_hub (rad), w(L) (m)]``),
not a state. ``ref`` is the reference of the controlled output
``y[output_index]`` in the same units as ``y`` (a scalar or a length-1 array;
``None`` means 0).

Units of the thesis's gains
---------------------------
The thesis does not say in which unit its PD gains (5.2) and its lead
controller R(s) (4.7.2) read the angle error. Simulating the linear arm model
with the printed gains reproduces the thesis's figures only when the error is
in **degrees** (torque in N m): slow PD ``Kp = 0.0006`` gives a 0.108 N m initial
torque and -24 mm / +4 mm deflection (Figs 5.2-5.3: axes -30..10 mm,
-0.05..0.15 N m), whereas per radian the torque would be 0.002 N m and the arm
would barely move; the lead loop tracks the 40 deg, 0.2 Hz sinusoid of Fig. 4.9
only per degree (per radian its crossover is about 0.35 rad/s). So
:class:`PDController` and :class:`SISOController` take ``gains_per="deg"`` by
default: the measurement stays in rad, the controller multiplies the error by
180/pi before applying the gains. The LQ design (4.7.3) works on the model's
SI state (rad), as its weights are given for that state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus, StepResult
from smpc.errors import SMPCError, ValidationError
from smpc.lqr import LQRResult, lqr_continuous
from smpc.systems import LTISystem, augment_integral
from smpc.validation import positive_int, real_scalar

__all__ = [
    "PDController",
    "SISOController",
    "LQObserverIntegralDesign",
    "design_lq_observer_integral",
    "LQObserverIntegral",
]

GainUnit = Literal["deg", "rad"]
_DEG = 180.0 / math.pi


def _unit_scale(gains_per: str) -> float:
    if gains_per == "deg":
        return _DEG
    if gains_per == "rad":
        return 1.0
    raise ValidationError("gains_per", f"expected 'deg' or 'rad', got {gains_per!r}")


def _measurement(name: str, x: ArrayLike, index: int) -> NDArray[np.float64]:
    try:
        y = np.asarray(x, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, "expected a real measurement vector") from exc
    if y.size <= index:
        raise ValidationError(name, f"expected at least {index + 1} measured outputs, got {y.size}")
    if not np.all(np.isfinite(y)):
        raise ValidationError(name, "all entries must be finite")
    return y


def _reference(ref: ArrayLike | None) -> float:
    if ref is None:
        return 0.0
    r = np.asarray(ref, dtype=float).reshape(-1)
    if r.size != 1:
        raise ValidationError("ref", f"expected a scalar reference of the controlled output, got shape {np.shape(ref)}")
    if not np.isfinite(r[0]):
        raise ValidationError("ref", "must be finite")
    return float(r[0])


# --------------------------------------------------------------------------- PD (5.2)
class PDController:
    """Discrete PD on one measured output, thesis 5.2.

    Law (thesis 5.2, derivative on the measurement)::

        u(k) = Kp e(k) - Kd d/dt ym(k),     e = s (r - y[output_index]),  ym = s y[output_index]

    with ``s = 180/pi`` when ``gains_per="deg"`` (the thesis's gains, see the
    module docstring) and ``s = 1`` for ``"rad"``. With
    ``derivative_on="error"`` the derivative acts on ``e`` instead
    (``u = Kp e + Kd de/dt``, which kicks at reference steps); both laws agree
    for a constant reference.

    Derivative approximations (sample time ``Ts``):

    - ``"backward"``: ``d(k) = (z(k) - z(k-1)) / Ts``
    - ``"filtered"``: ``D(s) = s / (tau s + 1)`` discretised by backward Euler,
      ``d(k) = (tau d(k-1) + z(k) - z(k-1)) / (tau + Ts)``

    At the first sample after :meth:`reset` there is no previous value and the
    derivative is 0.

    Parameters
    ----------
    kp : float
        Proportional gain [input units per error unit] (thesis: slow 0.0006,
        fast 0.05 N m/deg).
    kd : float
        Derivative gain [input units s per error unit] (slow 0.001, fast 0.03 N m s/deg).
    Ts : float
        Sample time [s].
    output_index : int
        Which entry of the measurement vector is controlled (0 = hub angle).
    derivative : {"backward", "filtered"}
    tau : float, optional
        Derivative filter time constant [s]; required (> 0) for ``"filtered"``.
    derivative_on : {"measurement", "error"}
    gains_per : {"deg", "rad"}
        Unit of the error the gains multiply; the measurement is always in rad.

    Notes
    -----
    The thesis's fast PD (Kp = 0.05, Kd = 0.03 per degree) asks 9 N m at a 180 deg
    step, far above the 0.214 N m drive limit: its Fig. 5.6 is saturated; apply
    the saturation in the plant. The derivative gains are high for a sampled
    implementation: on the default 1-mode arm (linear, unsaturated) the
    backward-difference loop is stable only for ``Ts`` below about 0.88 ms
    (fast PD) and 19 ms (slow PD), so neither runs at the MPC's 0.03 s (the
    high-frequency gain from torque to hub rate, ``1/J + phi'(0)^2 = 1322``,
    times ``Kd 180/pi`` is of the order of ``2/Ts`` there); the thesis ran the
    PD in continuous-time Simulink.
    """

    def __init__(self, kp: float, kd: float, Ts: float, *, output_index: int = 0,
                 derivative: Literal["backward", "filtered"] = "backward", tau: float | None = None,
                 derivative_on: Literal["measurement", "error"] = "measurement",
                 gains_per: GainUnit = "deg") -> None:
        self.kp = real_scalar("kp", kp)
        self.kd = real_scalar("kd", kd)
        self.Ts = real_scalar("Ts", Ts, positive=True)
        self.output_index = positive_int("output_index", output_index, minimum=0)
        if derivative not in ("backward", "filtered"):
            raise ValidationError("derivative", f"expected 'backward' or 'filtered', got {derivative!r}")
        self.derivative = derivative
        if derivative == "filtered":
            if tau is None:
                raise ValidationError("tau", "the filtered derivative needs a time constant tau > 0 [s]")
            self.tau = real_scalar("tau", tau, positive=True)
        else:
            if tau is not None:
                raise ValidationError("tau", "only used with derivative='filtered'")
            self.tau = 0.0
        if derivative_on not in ("measurement", "error"):
            raise ValidationError("derivative_on", f"expected 'measurement' or 'error', got {derivative_on!r}")
        self.derivative_on = derivative_on
        self.gains_per = gains_per
        self.scale = _unit_scale(gains_per)
        self.n_inputs: int = 1
        self.reset()

    def reset(self) -> None:
        """Forget the previous sample (the next derivative is 0)."""
        self._z_prev: float | None = None
        self._d = 0.0

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        """One sample.

        Parameters
        ----------
        x : (p,) array
            Measurement vector ``y`` [rad for the controlled angle].
        ref : float or (1,) array, optional
            Reference of ``y[output_index]`` [rad]; 0 when ``None``.

        Returns
        -------
        StepResult
            ``u`` of shape (1,), ``NOT_APPLICABLE``; ``info`` holds ``error``,
            ``derivative`` (in the gains' units) and the two terms.
        """
        t0 = time.perf_counter()
        y = _measurement("x", x, self.output_index)
        r = _reference(ref)
        ym = self.scale * y[self.output_index]
        e = self.scale * r - ym
        z = ym if self.derivative_on == "measurement" else e
        if self._z_prev is None:
            d = 0.0
        elif self.derivative == "backward":
            d = (z - self._z_prev) / self.Ts
        else:
            d = (self.tau * self._d + z - self._z_prev) / (self.tau + self.Ts)
        self._z_prev = z
        self._d = d
        p_term = self.kp * e
        d_term = -self.kd * d if self.derivative_on == "measurement" else self.kd * d
        u = np.array([p_term + d_term])
        return StepResult(u, SolverStatus.NOT_APPLICABLE, time.perf_counter() - t0,
                          info={"error": e, "derivative": d, "p_term": p_term, "d_term": d_term})


# --------------------------------------------------------------------------- discrete state-space core
class _DiscreteStateSpace:
    """``xi+ = Ad xi + Bd v``, ``u = Cd xi + Dd v`` with state between steps."""

    def __init__(self, Ad: NDArray, Bd: NDArray, Cd: NDArray, Dd: NDArray) -> None:
        self.Ad, self.Bd, self.Cd, self.Dd = (np.array(M, dtype=float) for M in (Ad, Bd, Cd, Dd))
        for M in (self.Ad, self.Bd, self.Cd, self.Dd):
            M.setflags(write=False)
        self.xi = np.zeros(self.Ad.shape[0])

    def reset(self) -> None:
        self.xi = np.zeros(self.Ad.shape[0])

    def output_and_advance(self, v: NDArray) -> NDArray:
        u = self.Cd @ self.xi + self.Dd @ v
        self.xi = self.Ad @ self.xi + self.Bd @ v
        return u

    def frequency_response(self, omega: ArrayLike, Ts: float) -> NDArray[np.complex128]:
        """``H(e^{j w Ts}) = Cd (zI - Ad)^-1 Bd + Dd`` for each ``w`` [rad/s]; shape (len(w), outs, ins)."""
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        n = self.Ad.shape[0]
        out = np.empty((w.size, self.Cd.shape[0], self.Bd.shape[1]), dtype=complex)
        for i, wi in enumerate(w):
            z = np.exp(1j * wi * Ts)
            out[i] = self.Cd @ np.linalg.solve(z * np.eye(n) - self.Ad, self.Bd) + self.Dd
        return out


_DISC_METHODS = {"zoh": "zoh", "tustin": "bilinear", "bilinear": "bilinear"}


def _discretize(A: NDArray, B: NDArray, C: NDArray, D: NDArray, Ts: float, method: str) -> _DiscreteStateSpace:
    if method not in _DISC_METHODS:
        raise ValidationError("method", f"expected 'zoh' or 'tustin' ('bilinear'), got {method!r}")
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, C, D), Ts, method=_DISC_METHODS[method])
    return _DiscreteStateSpace(Ad, Bd, Cd, Dd)


# --------------------------------------------------------------------------- SISO lead loop (4.7.2)
class SISOController:
    """A continuous SISO compensator ``R(s)`` on one output's error, discretised (thesis 4.7.2).

    ``u = R(s) e`` with ``e = s (r - y[output_index])`` (``s = 180/pi`` for
    ``gains_per="deg"``, see the module docstring). The thesis's loop is
    ``R(s) = 5 (s + 1) / ((s + 5)(s + 300))`` (``num=[5, 5]``,
    ``den=[1, 305, 1500]``); its DC gain is ``5 * 1 / (5 * 300) = 1/300`` per
    degree.

    ``R(s)`` is realised in controllable canonical form (``scipy.signal.tf2ss``)
    and discretised with ``scipy.signal.cont2discrete``; the default is the
    bilinear (Tustin) map ``s = 2/Ts (z - 1)/(z + 1)``, which keeps the DC gain
    exactly and matches ``R(jw)`` at ``w << 2/Ts`` (frequency warping
    ``w -> 2/Ts tan(w Ts/2)``). The fast pole at 300 rad/s needs
    ``Ts << 1/300 s`` to be reproduced; Tustin keeps it stable for any ``Ts``.
    The difference equation ``xi+ = Ad xi + Bd e``, ``u = Cd xi + Dd e`` is run
    with its state ``xi`` kept between steps.

    Parameters
    ----------
    num, den : sequence of float
        Numerator and denominator of ``R(s)``, highest power first;
        ``len(num) <= len(den)`` (proper).
    Ts : float
        Sample time [s].
    output_index : int
        Controlled entry of the measurement vector.
    gains_per : {"deg", "rad"}
        Unit of the error ``R(s)`` acts on.
    method : {"tustin", "bilinear", "zoh"}
        Discretisation (``"zoh"``: input held, exact for the held error).
    """

    def __init__(self, num: Sequence[float], den: Sequence[float], Ts: float, *, output_index: int = 0,
                 gains_per: GainUnit = "deg", method: str = "tustin") -> None:
        num_a = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
        den_a = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
        if num_a.ndim != 1 or num_a.size == 0 or not np.all(np.isfinite(num_a)):
            raise ValidationError("num", "expected a nonzero finite 1-D coefficient sequence")
        if den_a.ndim != 1 or den_a.size == 0 or not np.all(np.isfinite(den_a)):
            raise ValidationError("den", "expected a nonzero finite 1-D coefficient sequence")
        if num_a.size > den_a.size:
            raise ValidationError("num", f"R(s) must be proper: numerator degree {num_a.size - 1} > denominator degree {den_a.size - 1}")
        self.num, self.den = num_a, den_a
        self.Ts = real_scalar("Ts", Ts, positive=True)
        self.output_index = positive_int("output_index", output_index, minimum=0)
        self.gains_per = gains_per
        self.scale = _unit_scale(gains_per)
        self.method = method
        if den_a.size < 2:
            raise ValidationError("den", "R(s) must have at least one pole (a static gain needs no discretisation)")
        A, B, C, D = scipy.signal.tf2ss(num_a, den_a)
        self._core = _discretize(A, B, C, D, self.Ts, method)
        self.n_inputs: int = 1

    @property
    def matrices(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Discrete ``(Ad, Bd, Cd, Dd)`` of the difference equation."""
        c = self._core
        return c.Ad, c.Bd, c.Cd, c.Dd

    def dc_gain(self) -> float:
        """Discrete DC gain ``H(1)`` [input units per error unit]."""
        return float(np.real(self._core.frequency_response([0.0], self.Ts)[0, 0, 0]))

    def frequency_response(self, omega: ArrayLike) -> NDArray[np.complex128]:
        """Discrete ``H(e^{j w Ts})`` at the angular frequencies ``omega`` [rad/s]; shape (len(omega),)."""
        return self._core.frequency_response(omega, self.Ts)[:, 0, 0]

    def continuous_frequency_response(self, omega: ArrayLike) -> NDArray[np.complex128]:
        """``R(j w)`` of the continuous design."""
        s: NDArray[np.complex128] = 1j * np.atleast_1d(np.asarray(omega, dtype=float))
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def reset(self) -> None:
        """Zero the compensator state."""
        self._core.reset()

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        """``u(k) = Cd xi(k) + Dd e(k)``, then ``xi(k+1) = Ad xi(k) + Bd e(k)``.

        Parameters
        ----------
        x : (p,) array
            Measurement vector [rad for the controlled angle].
        ref : float or (1,) array, optional
            Reference of the controlled output [rad]; 0 when ``None``.
        """
        t0 = time.perf_counter()
        y = _measurement("x", x, self.output_index)
        e = self.scale * (_reference(ref) - y[self.output_index])
        u = self._core.output_and_advance(np.array([e]))
        return StepResult(np.asarray(u, dtype=float).reshape(1), SolverStatus.NOT_APPLICABLE,
                          time.perf_counter() - t0, info={"error": e})


# --------------------------------------------------------------------------- LQ + observer + integral (4.7.3)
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


class LQObserverIntegral:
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
        self._core = _discretize(c.A, c.B, c.C, c.D, self.Ts, method)
        self.n_inputs: int = system.n_inputs
        self._p = system.n_outputs

    @property
    def matrices(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Discrete ``(Ad, Bd, Cd, Dd)`` of the controller (inputs ``[y; r]``)."""
        c = self._core
        return c.Ad, c.Bd, c.Cd, c.Dd

    @property
    def x_hat(self) -> NDArray[np.float64]:
        """Current plant-state estimate (a copy)."""
        return self._core.xi[:-1].copy()

    @property
    def integral(self) -> float:
        """Current integrator state ``v`` [output unit x s]."""
        return float(self._core.xi[-1])

    def reset(self) -> None:
        """Zero the estimate and the integrator."""
        self._core.reset()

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
        y = _measurement("x", x, 0)
        if y.size != self._p:
            raise ValidationError("x", f"expected the {self._p} measured outputs, got {y.size}")
        v = np.append(y, _reference(ref))
        u = self._core.output_and_advance(v)
        return StepResult(np.asarray(u, dtype=float).reshape(self.n_inputs), SolverStatus.NOT_APPLICABLE,
                          time.perf_counter() - t0, info={"x_hat": self.x_hat, "integral": self.integral})
