"""Classical output-feedback controllers of the thesis: PD (5.2), SISO lead loop (4.7.2), LQ + observer + integral (4.7.3).

PD and the lead loop are here; the LQ design with observer and integral action is
:mod:`smpc.lq_observer` (its names are importable from here too), the compensator core they share
:mod:`smpc.compensator`.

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
from typing import Literal, Sequence

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from smpc.compensator import CompensatorController, discretize_compensator, measurement_vector, scalar_reference
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.lq_observer import LQObserverIntegral, LQObserverIntegralDesign, design_lq_observer_integral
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
        y = measurement_vector("x", x, self.output_index)
        r = scalar_reference(ref)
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


# --------------------------------------------------------------------------- SISO lead loop (4.7.2)
class SISOController(CompensatorController):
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
        self._core = discretize_compensator(A, B, C, D, self.Ts, method)
        self.n_inputs: int = 1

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
        y = measurement_vector("x", x, self.output_index)
        e = self.scale * (scalar_reference(ref) - y[self.output_index])
        return self._respond(np.array([e]), t0, lambda: {"error": e})
