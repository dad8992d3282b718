"""The independent arm's physics: the truth a benchmark log is generated from.

Continuous dynamics (modes from :mod:`.beam`), integrated by a fixed-step classical Runge-Kutta
scheme of its own on a sub-grid of ``h = Ts / substeps`` with the drive torque held over each
sub-step. Each effect has its own form here, deliberately different from the candidate library's:

* friction: Stribeck curve with viscous term and a regularised sign (``tanh(v / v_eps)``), no
  stick/slip switching; or LuGre's bristle model (pre-sliding, frictional lag) with the same curve;
* backlash: the motor's reflected inertia ``J_m`` (rotor, gear, coupling, carved out of ``J0``) sits
  behind the play and meets the fork through a progressive, damped contact
  ``f = k_c d (1 + |d| / d_0) + c_c (omega_m - omega_hub)`` (penetration ``d``, in contact only); the
  angle sensor reads the motor side (``sensor="motor"``: an encoder or potentiometer on the motor shaft) or the
  arm side of the play (``sensor="arm"``: on the hub of the beam, the load);
* stiffness softening: the first mode's stiffness falls with the tip deflection by a law of another
  shape (``duffing``: ``1 - a (w / w_s)^2``, floored at 0.3; ``exponential``: ``1 - a (1 - exp(-(w / w_s)^2))``);
* time delay: a first-in-first-out line on the integration sub-grid (any multiple of ``h``, not of ``Ts``);
* payload change: an extra mass at the tip whose rotary inertia grows with it (a solid sphere),
  modes recomputed;
* second flexural mode: the model carries two modes;
* torque gain: the drive's torque constant off by a factor (after its current limit);
* cogging (outside the candidate library): a position-periodic motor torque ``A sin(n theta_hub)``;
* gauge nonlinearity: the strain-gauge amplifier's output voltage ``v`` bent by a law of its own
  (``compression``: ``v_c tanh(v / v_c)``, a soft saturation; ``biased``: the same saturation about the
  amplifier's bias ``v_b``, ``v_c (tanh((v + v_b) / v_c) - tanh(v_b / v_c)) / sech^2(v_b / v_c)``, calibrated
  to unit gain at rest; ``asymmetric``: ``v (1 + kappa tanh(v / v_k))``, a bridge more sensitive in one
  direction), applied by the sensors (:mod:`.experiments`);
* sensor offset: the potentiometer's and the gauge bridge's zero off by a voltage (a wiper offset, a bridge
  imbalance), added before the converter by the sensors;
* gauge amplifier bandwidth (outside the candidate library): the strain-gauge amplifier's first-order low-pass
  ``1 / (s / (2 pi f_c) + 1)`` on the bridge voltage, integrated exactly for a deflection linear between samples
  by the sensors.

The sub-steps of each sample run compiled (:mod:`._kernel`, numba) when numba is installed; the pure-Python
loop (:func:`_simulate_python`) is the reference they equal (bit for bit here, measured on the benchmark's logs)
and the fallback. The arm's modes are remembered per (constants, mode count).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from experiments.independent_arm._kernel import HAVE_NUMBA, N_PARAMS, advance_sample
from experiments.independent_arm.beam import ArmConstants, Modes, pinned_modes

__all__ = ["Truth", "StribeckFriction", "LuGreFriction", "CompliantBacklash", "Softening", "Cogging", "GaugeNonlinearity",
           "SensorOffset", "GaugeLag", "BACKLASH_SENSOR_SIDES", "simulate_truth", "arm_modes"]

#: Where the angle sensor sits relative to a backlash: on the motor shaft or on the arm's hub (the load).
BACKLASH_SENSOR_SIDES = ("motor", "arm")


@dataclass(frozen=True)
class StribeckFriction:
    """``tau_f = (Fc + (Fs - Fc) exp(-(v/vs)^2)) tanh(v / v_eps) + b v`` [N m], v the hub rate [rad/s]."""

    Fc: float = 0.01
    Fs: float = 0.03
    vs: float = 0.05
    b: float = 0.002
    v_eps: float = 2e-3


@dataclass(frozen=True)
class LuGreFriction:
    """LuGre friction: bristle deflection ``z`` [rad] with ``dz/dt = v - sigma0 |v| z / g(v)``,
    ``g(v) = Fc + (Fs - Fc) exp(-(v/vs)^2)``; ``tau_f = sigma0 z + sigma1 dz/dt + b v`` [N m]. At rest the
    bristles hold the hub elastically (pre-sliding over ``g / sigma0``), in steady sliding it is the
    Stribeck curve; no switching and no regularised sign."""

    Fc: float = 0.01
    Fs: float = 0.03
    vs: float = 0.05
    b: float = 0.002
    sigma0: float = 20.0
    sigma1: float = 0.05


@dataclass(frozen=True)
class CompliantBacklash:
    """Play ``+-half_gap`` [rad] behind the reflected inertia ``J_m`` [kg m^2]; a progressive contact
    ``f = k_c d (1 + |d| / d_0) + c_c (omega_m - omega_hub)`` (penetration ``d``, stiffness ``k_c``
    [N m/rad] at first contact, doubling at ``d_0`` [rad]; ``c_c`` from the damping ratio ``zeta_c`` of
    the contact oscillator on ``J_m`` at ``k_c``). ``sensor``: which side of the play the angle sensor reads
    (:data:`BACKLASH_SENSOR_SIDES`); the whole gap is ``2 half_gap``."""

    half_gap: float = math.radians(0.3)
    J_m: float = 1.5e-4
    k_c: float = 30.0
    zeta_c: float = 0.3
    d_0: float = 2e-3
    sensor: str = "motor"

    def __post_init__(self) -> None:
        if self.sensor not in BACKLASH_SENSOR_SIDES:
            raise ValueError(f"sensor: expected one of {BACKLASH_SENSOR_SIDES}, got {self.sensor!r}")


@dataclass(frozen=True)
class Softening:
    """First-mode stiffness factor as a function of the tip deflection ``w`` [m]; see the module text."""

    law: str = "duffing"
    a: float = 0.3
    w_s: float = 0.02

    def factor(self, w: float) -> float:
        r2 = (w / self.w_s) ** 2
        if self.law == "duffing":
            return max(1.0 - self.a * r2, 0.3)
        if self.law == "exponential":
            return 1.0 - self.a * (1.0 - math.exp(-r2))
        raise ValueError(f"law: expected 'duffing' or 'exponential', got {self.law!r}")


@dataclass(frozen=True)
class Cogging:
    """Cogging torque ``amp sin(n theta_hub)`` [N m] (n cycles per revolution)."""

    amp: float = 0.01
    n: int = 12


@dataclass(frozen=True)
class GaugeNonlinearity:
    """The gauge amplifier's static characteristic [V -> V]; see the module text."""

    law: str = "compression"
    v_c: float = 6.66
    v_b: float = 0.0
    kappa: float = 0.06
    v_k: float = 2.66

    def volts(self, v: float) -> float:
        if self.law == "compression":
            return self.v_c * math.tanh(v / self.v_c)
        if self.law == "biased":
            t0 = math.tanh(self.v_b / self.v_c)
            return self.v_c * (math.tanh((v + self.v_b) / self.v_c) - t0) / (1.0 - t0 * t0)
        if self.law == "asymmetric":
            return v * (1.0 + self.kappa * math.tanh(v / self.v_k))
        raise ValueError(f"law: expected 'compression', 'biased' or 'asymmetric', got {self.law!r}")


@dataclass(frozen=True)
class SensorOffset:
    """Zero errors of the sensors [V]: the potentiometer's wiper offset ``pot_V`` and the gauge bridge's
    imbalance ``gauge_V`` (before the amplifier's nonlinearity and the converter)."""

    pot_V: float = 0.0
    gauge_V: float = 0.0


@dataclass(frozen=True)
class GaugeLag:
    """The gauge amplifier's first-order low-pass, corner ``corner_hz`` [Hz] (an anti-aliasing or a
    noise filter of the bridge amplifier)."""

    corner_hz: float = 12.0

    def __post_init__(self) -> None:
        if not self.corner_hz > 0:
            raise ValueError(f"corner_hz: expected a positive corner frequency, got {self.corner_hz}")


@dataclass(frozen=True)
class Truth:
    """What the independent arm is made of.

    Attributes
    ----------
    constants : ArmConstants
    n_modes : int
    xi2 : float or None
        Damping ratio of the second mode (``None``: ``constants.xi``).
    delay : float
        Input delay [s] (rounded to the integration sub-grid).
    gain : float
        Torque-constant factor.
    friction, backlash, softening, cogging : optional effect forms
    delta_mass : float
        Extra payload mass [kg].
    gauge : GaugeNonlinearity or None
        The strain-gauge chain's nonlinearity (applied by the sensors, not the dynamics).
    offset : SensorOffset or None
        The sensors' zero errors (applied by the sensors).
    gauge_lag : GaugeLag or None
        The gauge amplifier's bandwidth (applied by the sensors).
    """

    constants: ArmConstants = field(default_factory=ArmConstants)
    n_modes: int = 1
    xi2: float | None = None
    delay: float = 0.0
    gain: float = 1.0
    friction: StribeckFriction | LuGreFriction | None = None
    backlash: CompliantBacklash | None = None
    softening: Softening | None = None
    cogging: Cogging | None = None
    delta_mass: float = 0.0
    gauge: GaugeNonlinearity | None = None
    offset: SensorOffset | None = None
    gauge_lag: GaugeLag | None = None

    def describe(self) -> dict[str, object]:
        """JSON-ready description (for the log's sidecar)."""
        from dataclasses import asdict

        return asdict(self)


@lru_cache(maxsize=64)
def _pinned_modes_cached(k: ArmConstants, n_modes: int) -> Modes:
    """:func:`.beam.pinned_modes`, remembered per (constants, mode count): the root scan costs ~0.3 s, a
    benchmark case generates four logs of one truth and most truths share the arm's constants."""
    return pinned_modes(k, n_modes)


def arm_modes(truth: Truth) -> tuple[Modes, NDArray[np.float64]]:
    """Modes of the arm side (hub inertia ``J0 - J_m`` behind a backlash) and the damping ratio per mode."""
    k = truth.constants
    if truth.delta_mass:
        m = k.Mp + truth.delta_mass
        k = replace(k, Mp=m, Jp=k.Jp * m / k.Mp)
    if truth.backlash is not None:
        k = replace(k, J0=k.J0 - truth.backlash.J_m)
    modes = _pinned_modes_cached(k, truth.n_modes)
    modes = Modes(modes.omega.copy(), modes.slope0.copy(), modes.tip.copy(), modes.J)
    xi = np.full(truth.n_modes, k.xi)
    if truth.n_modes > 1 and truth.xi2 is not None:
        xi[1] = truth.xi2
    return modes, xi


def simulate_truth(truth: Truth, Ts: float, K: int, controller: Callable[[int, float, float], float],
                   measure: Callable[[float, float], tuple[float, float]], substeps: int = 20
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Run the sampled-data loop for ``K`` samples.

    Parameters
    ----------
    truth : Truth
    Ts : float
        Sample time [s].
    K : int
        Samples.
    controller : callable ``(k, theta_meas, w_meas) -> u_k`` [N m]
        Commanded torque (before the drive's limit), applied from ``t_k`` (plus the delay).
    measure : callable ``(theta, w_tip) -> (theta_meas, w_meas)``
        The sensors (noise, quantisation) at each sample.
    substeps : int
        Runge-Kutta steps per sample.

    Returns
    -------
    u, theta_meas, w_meas : (K,) arrays

    Notes
    -----
    The sub-steps of a sample run compiled (:mod:`._kernel`) when numba is installed, otherwise in the
    pure-Python reference :func:`_simulate_python`; both integrate the same equations by the same
    operations (equal to rounding: ``tests/experiments/test_independent_kernel.py``).
    """
    run = _simulate_compiled if HAVE_NUMBA else _simulate_python
    return run(truth, Ts, K, controller, measure, substeps)


def _simulate_python(truth: Truth, Ts: float, K: int, controller: Callable[[int, float, float], float],
                     measure: Callable[[float, float], tuple[float, float]], substeps: int = 20
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Pure-Python reference of :func:`simulate_truth` (same arguments and returns); the fallback without numba."""
    modes, xi = arm_modes(truth)
    N = truth.n_modes
    w, s, g = modes.omega, modes.slope0, modes.tip
    J = modes.J  # arm side (J0 - J_m behind a backlash)
    bl = truth.backlash
    fr, sf, cg = truth.friction, truth.softening, truth.cogging
    if bl is not None:
        c_c = 2.0 * bl.zeta_c * math.sqrt(bl.k_c * bl.J_m)
    h = Ts / substeps
    nd = int(round(truth.delay / h))
    fifo = [0.0] * nd
    tau_max = truth.constants.tau_max
    lugre = isinstance(fr, LuGreFriction)
    n = 2 * N + 2 + (2 if bl is not None else 0) + (1 if lugre else 0)

    def deriv(x: NDArray[np.float64], tau: float) -> NDArray[np.float64]:
        d, dd = x[1:N + 1], x[N + 2:2 * N + 2]
        th = x[0] + s @ d
        om = x[N + 1] + s @ dd
        if bl is not None:
            rel = x[2 * N + 2] - th
            pen = rel - bl.half_gap if rel > bl.half_gap else (rel + bl.half_gap if rel < -bl.half_gap else 0.0)
            f = bl.k_c * pen * (1.0 + abs(pen) / bl.d_0) + c_c * (x[2 * N + 3] - om) if pen != 0.0 else 0.0
            tau_m = tau
            tau = f
            vm = x[2 * N + 3]
        else:
            vm = om
        out = np.empty(n)
        if lugre:
            dz = vm - fr.sigma0 * abs(vm) * x[n - 1] / (fr.Fc + (fr.Fs - fr.Fc) * math.exp(-(vm / fr.vs) ** 2))
            fric = fr.sigma0 * x[n - 1] + fr.sigma1 * dz + fr.b * vm
            out[n - 1] = dz
        elif fr is not None:
            fric = (fr.Fc + (fr.Fs - fr.Fc) * math.exp(-(vm / fr.vs) ** 2)) * math.tanh(vm / fr.v_eps) + fr.b * vm
        else:
            fric = 0.0
        cog = cg.amp * math.sin(cg.n * th) if cg is not None else 0.0
        out[:N + 1] = x[N + 1:2 * N + 2]
        if bl is not None:
            out[2 * N + 2] = vm
            out[2 * N + 3] = (tau_m - fric - cog - f) / bl.J_m
            tau_arm = f
        else:
            tau_arm = tau - fric - cog
        out[N + 1] = tau_arm / J
        stiff = w ** 2 * d
        if sf is not None:
            stiff = stiff.copy()
            stiff[0] *= sf.factor(float(g @ d))
        out[N + 2:2 * N + 2] = -stiff - 2.0 * xi * w * dd + s * tau_arm
        return out

    x = np.zeros(n)
    u = np.empty(K)
    ym = np.empty((K, 2))
    motor = bl is not None and bl.sensor == "motor"
    for k in range(K):
        th = x[2 * N + 2] if motor else x[0] + s @ x[1:N + 1]
        ym[k] = measure(float(th), float(g @ x[1:N + 1]))
        u[k] = controller(k, float(ym[k, 0]), float(ym[k, 1]))
        for _ in range(substeps):
            fifo.append(u[k])
            tau = truth.gain * min(max(fifo.pop(0), -tau_max), tau_max)
            k1 = deriv(x, tau)
            k2 = deriv(x + 0.5 * h * k1, tau)
            k3 = deriv(x + 0.5 * h * k2, tau)
            k4 = deriv(x + h * k3, tau)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return u, ym[:, 0], ym[:, 1]


def _kernel_params(truth: Truth, J: float) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The compiled kernel's parameter vector and flags (layout: :mod:`._kernel`) for ``truth``, hub inertia ``J``."""
    prm = np.zeros(N_PARAMS)
    prm[0:3] = J, truth.gain, truth.constants.tau_max
    fr, bl, sf, cg = truth.friction, truth.backlash, truth.softening, truth.cogging
    if isinstance(fr, LuGreFriction):
        prm[3:7] = fr.Fc, fr.Fs, fr.vs, fr.b
        prm[17:19] = fr.sigma0, fr.sigma1
    elif fr is not None:
        prm[3:8] = fr.Fc, fr.Fs, fr.vs, fr.b, fr.v_eps
    if bl is not None:
        prm[8:13] = bl.half_gap, bl.J_m, bl.k_c, 2.0 * bl.zeta_c * math.sqrt(bl.k_c * bl.J_m), bl.d_0
    law = 0
    if sf is not None:
        laws = {"duffing": 1, "exponential": 2}
        if sf.law not in laws:
            raise ValueError(f"law: expected 'duffing' or 'exponential', got {sf.law!r}")
        law = laws[sf.law]
        prm[13:15] = sf.a, sf.w_s
    if cg is not None:
        prm[15:17] = cg.amp, cg.n
    kind = 0 if fr is None else (2 if isinstance(fr, LuGreFriction) else 1)
    flg = np.array([truth.n_modes, bl is not None, kind, law, cg is not None], dtype=np.int64)
    return prm, flg


def _simulate_compiled(truth: Truth, Ts: float, K: int, controller: Callable[[int, float, float], float],
                       measure: Callable[[float, float], tuple[float, float]], substeps: int = 20
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`simulate_truth` with the sub-steps of each sample in the compiled kernel (same arguments, returns)."""
    modes, xi = arm_modes(truth)
    N = truth.n_modes
    w, s, g = (np.ascontiguousarray(a, dtype=np.float64) for a in (modes.omega, modes.slope0, modes.tip))
    xi = np.ascontiguousarray(xi, dtype=np.float64)
    bl = truth.backlash is not None
    prm, flg = _kernel_params(truth, float(modes.J))
    h = Ts / substeps
    fifo = np.zeros(int(round(truth.delay / h)))
    n = 2 * N + 2 + (2 if bl else 0) + (1 if isinstance(truth.friction, LuGreFriction) else 0)
    x = np.zeros(n)
    work = np.empty((5, n))
    head = 0
    u = np.empty(K)
    ym = np.empty((K, 2))
    motor = truth.backlash is not None and truth.backlash.sensor == "motor"
    for k in range(K):
        th = x[2 * N + 2] if motor else x[0] + s @ x[1:N + 1]
        ym[k] = measure(float(th), float(g @ x[1:N + 1]))
        u[k] = controller(k, float(ym[k, 0]), float(ym[k, 1]))
        head = advance_sample(x, float(u[k]), substeps, h, fifo, head, w, s, g, xi, prm, flg, work)
    return u, ym[:, 0], ym[:, 1]
