"""Unmodelled effects of the virtual rig, each a small parametrised object.

The canonical ids (the vocabulary of the sim-to-real gap diagnosis) are the
``id`` class attributes below. Every effect has physical defaults, documented
with their reasoning; the rig (:mod:`plants.flexible_arm.rig`) composes any
set of them. Units are SI (rad, m, s, N m, kg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Literal, Mapping

from smpc.errors import ValidationError
from smpc.validation import real_scalar

__all__ = [
    "Effect", "Friction", "Backlash", "TimeDelay", "TorqueGain", "SensorOffset", "SensorScale", "SensorNonlinearity",
    "SecondMode", "TorsionalMode", "StiffnessSoftening", "PayloadMismatch", "CableSpring",
    "EFFECT_TYPES", "make_effect",
]


@dataclass(frozen=True)
class Effect:
    """Base class: an unmodelled effect with a canonical ``id``."""

    id: ClassVar[str] = ""

    def describe(self) -> dict[str, Any]:
        """``{"id": ..., <parameter>: value}`` for logs and sidecars."""
        return {"id": self.id, **{f.name: getattr(self, f.name) for f in fields(self)}}


@dataclass(frozen=True)
class Friction(Effect):
    """Hub friction: Coulomb + stiction (3.61), optionally Stribeck.

    The rig integrates it as an exact stick/slip hybrid (zero-velocity events
    located within the step), the d -> 0 limit of Karnopp's dead zone.
    Defaults: Table 4.11 (tau_s = 0.065, tau_c = 0.0055 N m).

    Parameters
    ----------
    tau_s, tau_c : float
        Breakaway and Coulomb torques [N m].
    model : {"karnopp", "stribeck"}
        Slip law: constant ``tau_c`` or Stribeck ``tau_c + (tau_s - tau_c) exp(-(v/v_s)^2)``.
    v_s : float
        Stribeck velocity [rad/s].
    viscous : float
        Viscous coefficient [N m s/rad] added to the slip torque.
    presliding : float
        Pre-sliding displacement [rad]: the hub angle by which the contact's asperities (LuGre's bristles)
        deflect before it breaks away, ``tau_s / k_b`` for a bristle stiffness ``k_b``. 0 (the default): the
        rigid stick above. Positive: the stuck hub is held elastically, by ``k_b z_b + c_b z_b'`` about
        where it stopped (``z_b`` loaded with the slip torque at the stop), until that torque exceeds
        ``tau_s``; the LuGre model's pre-sliding and frictional memory in stick/slip form (Dupont et al.
        2002, elasto-plastic, linear up to breakaway).
    bristle_damping : float
        The bristles' damping ``c_b`` [N m s/rad] while pre-sliding (LuGre's sigma1).
    """

    id: ClassVar[str] = "friction"
    tau_s: float = 0.065
    tau_c: float = 0.0055
    model: Literal["karnopp", "stribeck"] = "karnopp"
    v_s: float = 0.05
    viscous: float = 0.0
    presliding: float = 0.0
    bristle_damping: float = 0.0

    def __post_init__(self) -> None:
        real_scalar("friction.tau_s", self.tau_s, nonnegative=True)
        real_scalar("friction.tau_c", self.tau_c, nonnegative=True)
        if self.tau_c > self.tau_s:
            raise ValidationError("friction.tau_c", f"must not exceed tau_s={self.tau_s}, got {self.tau_c}")
        if self.model not in ("karnopp", "stribeck"):
            raise ValidationError("friction.model", f"expected 'karnopp' or 'stribeck', got {self.model!r}")
        real_scalar("friction.v_s", self.v_s, positive=True)
        real_scalar("friction.viscous", self.viscous, nonnegative=True)
        real_scalar("friction.presliding", self.presliding, nonnegative=True)
        real_scalar("friction.bristle_damping", self.bristle_damping, nonnegative=True)
        if self.presliding > 0 and self.tau_s <= 0:
            raise ValidationError("friction.tau_s", f"must be positive with presliding={self.presliding} "
                                                    f"(the bristle stiffness is tau_s / presliding), got {self.tau_s}")

    @property
    def bristle_stiffness(self) -> float:
        """``k_b = tau_s / presliding`` [N m/rad]; 0 for the rigid stick."""
        return self.tau_s / self.presliding if self.presliding > 0 else 0.0

    def slip_magnitude(self, speed: float) -> float:
        """Friction torque magnitude while slipping at ``speed = |theta'|`` [N m]."""
        if self.model == "karnopp":
            return self.tau_c + self.viscous * speed
        return self.tau_c + (self.tau_s - self.tau_c) * math.exp(-((speed / self.v_s) ** 2)) + self.viscous * speed


@dataclass(frozen=True)
class Backlash(Effect):
    """Play between the motor shaft (where the potentiometer sits) and the fork.

    While the shaft crosses the gap no torque reaches the fork; the shaft
    (inertia ``motor_inertia``, the motor's J_hub of Table 4.1) accelerates at
    ``tau / motor_inertia`` relative to the fork and stops plastically at the
    other side. The potentiometer reads shaft angle = fork angle + play position.
    Default half gap 0.1 deg: an order of magnitude typical of a clamped fork.
    """

    id: ClassVar[str] = "backlash"
    half_gap: float = math.radians(0.1)
    motor_inertia: float = 1.41e-6

    def __post_init__(self) -> None:
        real_scalar("backlash.half_gap", self.half_gap, positive=True)
        real_scalar("backlash.motor_inertia", self.motor_inertia, positive=True)


@dataclass(frozen=True)
class TimeDelay(Effect):
    """Input transport delay between the command and the drive's torque [s] (any value >= 0).

    Default 3 ms: DAQ output, drive current loop and bus latency of a PC-based rig.
    """

    id: ClassVar[str] = "time_delay"
    delay: float = 0.003

    def __post_init__(self) -> None:
        real_scalar("time_delay.delay", self.delay, nonnegative=True)


@dataclass(frozen=True)
class TorqueGain(Effect):
    """Drive torque-constant error: applied torque = ``gain * sat(command)``.

    Default 0.9: a 10 % low kt (catalogue tolerance of brushless torque constants),
    which also lowers the real torque limit.
    """

    id: ClassVar[str] = "torque_gain"
    gain: float = 0.9

    def __post_init__(self) -> None:
        real_scalar("torque_gain.gain", self.gain, positive=True)


@dataclass(frozen=True)
class SensorOffset(Effect):
    """Constant offset added to each measured channel (theta [rad], w_tip [m]).

    Defaults: 0.5 deg on the potentiometer (zero not re-referenced), 0.5 mm on the
    strain gauge (bridge drift).
    """

    id: ClassVar[str] = "sensor_offset"
    theta: float = math.radians(0.5)
    w_tip: float = 0.5e-3

    def __post_init__(self) -> None:
        real_scalar("sensor_offset.theta", self.theta)
        real_scalar("sensor_offset.w_tip", self.w_tip)


@dataclass(frozen=True)
class SensorScale(Effect):
    """Calibration gain error of each channel: measured = scale * true.

    Defaults: 1.0 on the potentiometer, 0.93 on the strain gauge (a laser-vs-gauge
    calibration off by the scatter of Figure 4.7).
    """

    id: ClassVar[str] = "sensor_scale"
    theta: float = 1.0
    w_tip: float = 0.93

    def __post_init__(self) -> None:
        real_scalar("sensor_scale.theta", self.theta, positive=True)
        real_scalar("sensor_scale.w_tip", self.w_tip, positive=True)


@dataclass(frozen=True)
class SensorNonlinearity(Effect):
    """Static nonlinearity of each sensor chain, beside its scale (applied before scale and offset):
    ``measured w = w (1 + w_quadratic r + w_cubic r^2)``, ``r = w / w_ref``, and the same law on the
    potentiometer, ``theta (1 + theta_quadratic s + theta_cubic s^2)``, ``s = theta / theta_ref``.

    The quadratic terms are an asymmetric sensitivity (a gauge bridge more sensitive in tension than
    in compression, a potentiometer track's bow), the cubic terms a compression (< 0, an amplifier
    that saturates softly) or expansion of large readings. Each is a relative gain change at the
    reference reading: ``w_ref`` = 50 mm (the gauge chain reads +-75 mm; the experiments' deflections
    reach 20-60 mm), ``theta_ref`` = 1 rad about the hub's zero. Defaults: an 8 % compression of the
    gauge at 50 mm, a linear potentiometer.

    A potentiometer's nonlinearity of physical size is hard to see on this arm: over its 1362 deg
    electrical travel a bow of 2 % of the travel changes a reading by 0.18 deg across the experiments'
    50 deg excursions, which the diagnosis' segment fit absorbs into each segment's hub angle
    (measured: ``tests/experiments/test_gap_independent.py``); the diagnosis' candidate fits the gauge's
    coefficients only.
    """

    id: ClassVar[str] = "sensor_nonlinearity"
    w_quadratic: float = 0.0
    w_cubic: float = -0.08
    theta_quadratic: float = 0.0
    theta_cubic: float = 0.0
    w_ref: float = 0.05
    theta_ref: float = 1.0

    def __post_init__(self) -> None:
        for name in ("w_quadratic", "w_cubic", "theta_quadratic", "theta_cubic"):
            real_scalar(f"sensor_nonlinearity.{name}", getattr(self, name))
        real_scalar("sensor_nonlinearity.w_ref", self.w_ref, positive=True)
        real_scalar("sensor_nonlinearity.theta_ref", self.theta_ref, positive=True)

    def apply_theta(self, theta: Any) -> Any:
        """Measured hub angle [rad] for the true one (scalar or array)."""
        return _bent(theta, self.theta_quadratic, self.theta_cubic, self.theta_ref)

    def apply(self, w: Any) -> Any:
        """Measured deflection [m] for the true one ``w`` [m] (scalar or array)."""
        return _bent(w, self.w_quadratic, self.w_cubic, self.w_ref)


def _bent(x: Any, quadratic: float, cubic: float, ref: float) -> Any:
    """``x (1 + quadratic r + cubic r^2)``, ``r = x / ref`` (:class:`SensorNonlinearity`'s law)."""
    r = x / ref
    return x * (1.0 + quadratic * r + cubic * r * r)


@dataclass(frozen=True)
class SecondMode(Effect):
    """The second flexural mode (114.5 rad/s with the default set), absent from the control model.

    Parameters
    ----------
    xi : float or None
        Its damping ratio (``None``: the same as the first mode's).
    """

    id: ClassVar[str] = "second_mode"
    xi: float | None = None

    def __post_init__(self) -> None:
        if self.xi is not None:
            real_scalar("second_mode.xi", self.xi, low=0.0, high=1.0, high_inclusive=False)


@dataclass(frozen=True)
class TorsionalMode(Effect):
    """A lightly damped torsional mode seen by the strain gauge only (Section 4.4, Figure 4.5).

    ``eta'' + 2 zeta w_t eta' + w_t^2 eta = w_t^2 gain u``; the gauge reads
    ``w_tip + eta``. Defaults: 30 Hz, zeta = 0.02, static gain 1e-3 m/(N m),
    which puts its resonance about 40 dB below the first flexural peak.
    """

    id: ClassVar[str] = "torsional_mode"
    frequency_hz: float = 30.0
    zeta: float = 0.02
    gain: float = 1e-3

    def __post_init__(self) -> None:
        real_scalar("torsional_mode.frequency_hz", self.frequency_hz, positive=True)
        real_scalar("torsional_mode.zeta", self.zeta, low=0.0, high=1.0, high_inclusive=False)
        real_scalar("torsional_mode.gain", self.gain)


@dataclass(frozen=True)
class StiffnessSoftening(Effect):
    """First-mode stiffness falling with deflection amplitude (Figure 4.4).

    The first mode's restoring term ``w1^2 delta1`` becomes
    ``w1^2 delta1 (1 - epsilon r^2 / (1 + r^2))`` with ``r = w_tip1 / w_ref``:
    bounded (always restoring) and smooth. At a tip amplitude ``w_ref`` the
    free-oscillation frequency falls by roughly ``epsilon / 5`` (harmonic balance).
    Defaults: epsilon = 0.2, w_ref = 20 mm, so a few per cent at the deflections
    of chapter 5, as the sweeps of Figure 4.4 show.
    """

    id: ClassVar[str] = "stiffness_softening"
    epsilon: float = 0.2
    w_ref: float = 0.02

    def __post_init__(self) -> None:
        real_scalar("stiffness_softening.epsilon", self.epsilon, low=0.0, high=1.0, high_inclusive=False)
        real_scalar("stiffness_softening.w_ref", self.w_ref, positive=True)


@dataclass(frozen=True)
class PayloadMismatch(Effect):
    """The payload differs from the model's: ``Mp + delta_mass``, ``Jp + delta_inertia``.

    Default +0.013 kg: the part tables of 4.2.2 sum to 0.1759 kg against the
    0.163 kg of Table 4.1.
    """

    id: ClassVar[str] = "payload_mismatch"
    delta_mass: float = 0.013
    delta_inertia: float = 0.0

    def __post_init__(self) -> None:
        real_scalar("payload_mismatch.delta_mass", self.delta_mass)
        real_scalar("payload_mismatch.delta_inertia", self.delta_inertia)


@dataclass(frozen=True)
class CableSpring(Effect):
    """Restoring torque of the cables and the air pipe: ``-k (theta - theta0) - c theta'``.

    Default k = 0.01 N m/rad (a 0.6 deg static error against the 0.0055 N m
    Coulomb level), no damping.
    """

    id: ClassVar[str] = "cable_spring"
    stiffness: float = 0.01
    damping: float = 0.0
    theta0: float = 0.0

    def __post_init__(self) -> None:
        real_scalar("cable_spring.stiffness", self.stiffness, nonnegative=True)
        real_scalar("cable_spring.damping", self.damping, nonnegative=True)
        real_scalar("cable_spring.theta0", self.theta0)


EFFECT_TYPES: Mapping[str, type[Effect]] = {
    cls.id: cls
    for cls in (Friction, Backlash, TimeDelay, TorqueGain, SensorOffset, SensorScale, SecondMode,
                TorsionalMode, StiffnessSoftening, PayloadMismatch, CableSpring, SensorNonlinearity)
}


def make_effect(effect_id: str, **params: Any) -> Effect:
    """Build an effect from its canonical id and parameters (for configuration files)."""
    try:
        cls = EFFECT_TYPES[effect_id]
    except KeyError:
        raise ValidationError("effect", f"unknown effect id {effect_id!r}; expected one of {sorted(EFFECT_TYPES)}") from None
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise ValidationError(f"{effect_id}.{unknown[0]}", f"unknown parameter; expected one of {sorted(names)}")
    return cls(**params)
