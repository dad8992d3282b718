"""The arm's effect library for the sim-to-real gap diagnosis (:mod:`smpc.gap`).

The candidate library is the virtual rig's own effects: a model "augmented
with effect E" is the rig's physics with E switched on (quantisation and
noise off), so the diagnosis' model family and the data generator share one
implementation of each effect. Each effect exposes a few physical fit
parameters with bounds (:data:`EFFECT_SPECS`); the others keep their rig
defaults.

For speed the family does not step :class:`~plants.flexible_arm.rig.VirtualRig`
itself: it takes the rig's matrices (``A``, ``B``, the output and velocity
rows, which include the second and torsional modes, the cable spring and the
payload change) and propagates them exactly (ZOH, with the input delay as an
exact two-part hold) for many segments at once. The nonlinear effects are
integrated on sub-steps of at most 1 ms:

* friction: implicit (time-stepping) Coulomb/stiction law, the hub sticks when
  the torque that stops it within the step is below the breakaway torque; with
  a fitted pre-sliding displacement the stuck hub is held elastically by the
  contact's bristles (LuGre's pre-sliding in stick/slip form) until their
  torque reaches the breakaway torque;
* stiffness softening: the rig's softening force at the sub-step's (linear) midpoint, held;
* backlash: depends on the input only (the rig's shaft-in-the-gap model), so the
  play and the torque reaching the fork are computed once per log on the rig's
  own 0.2 ms grid, then the fork is propagated exactly; the shaft stops at the
  other side of the gap and its momentum is lost (the rig's plastic stop). The
  shaft's inertia (the reflected inertia of rotor, gear and coupling, between
  J_hub and J0) and the contact's compliance are fitted; from 1e-5 kg m^2 on, the
  shaft is a second body (plants.flexible_arm.gap_backlash).

Unobservable parameters are not fitted: the potentiometer offset is absorbed
by the hub angle estimated at each segment start (a shift of the rigid mode),
so ``sensor_offset`` fits the gauge offset only; likewise ``sensor_nonlinearity`` fits the gauge's
characteristic only (the potentiometer's is absorbed the same way over these experiments' excursions).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.effects import EFFECT_TYPES, Effect, Friction, SensorNonlinearity, make_effect
from plants.flexible_arm.gap_backlash import MAX_SUBSTEP as _TWO_BODY_STEP
from plants.flexible_arm.gap_backlash import TWO_BODY_MIN_INERTIA, two_body_segments
from plants.flexible_arm.gap_kernels import HAVE_NUMBA, input_only_play, stepped_segments
from plants.flexible_arm.logs import RigLog
from plants.flexible_arm.params import ArmParameters, resolve_parameters
from plants.flexible_arm.rig import VirtualRig
from smpc.errors import ValidationError
from smpc.gap.data import GapData, range_censored
from smpc.gap.family import RegimeSpec
from smpc.systems import zoh_discretize

__all__ = ["FitParameter", "EffectSpec", "EFFECT_SPECS", "ArmGapFamily", "ArmCandidateLibrary",
           "gap_data_from_log", "SEPARATING_EXPERIMENTS", "BASES"]

#: Base models of ``smpc gap diagnose --base``.
BASES = ("linear", "full")

_MAX_SUBSTEP = 1e-3   # s, sub-step of the nonlinear effects
_BACKLASH_STEP = 2e-4  # s, the rig's max_step (backlash shaft dynamics)
_V_STICK = 1e-4       # rad/s: a segment starting slower than this may stick at once


@dataclass(frozen=True)
class FitParameter:
    """One fitted parameter of an effect.

    Attributes
    ----------
    name : str
        Field of the effect's dataclass.
    lower, upper : float
        Bounds [unit].
    start : float
        Default starting value [unit].
    unit : str
    shape : bool
        A parameter of a law family's shape (an exponent), not a physical quantity: its bounds delimit
        the family, so a fit at one of them says nothing about physical plausibility (the verdict rule's
        at-a-bound test skips it, :func:`smpc.gap.attribution.diagnose`).
    extends : bool
        The parameter extends a nested form, which its ``start`` (neutral) value gives back (friction's
        pre-sliding: 0 is the rigid stick). The fit takes the nested form first and the extension only where
        the nested form explains much of the misfit or the extension lowers its cost
        (:attr:`ArmGapFamily.extension`, :attr:`smpc.gap.attribution.GapConfig.extension_gate`).
    """

    name: str
    lower: float
    upper: float
    start: float
    unit: str
    shape: bool = False
    extends: bool = False

    def __post_init__(self) -> None:
        if not (self.lower <= self.start <= self.upper):
            raise ValidationError(f"{self.name}.start", f"must lie in [{self.lower}, {self.upper}], got {self.start}")


@dataclass(frozen=True)
class EffectSpec:
    """How the diagnosis fits one effect of the rig.

    Attributes
    ----------
    id : str
        Canonical effect id.
    params : tuple of FitParameter
    grid : tuple of tuples
        Extra starting points (multi-start), one value per fitted parameter.
    diff_step : float
        Finite-difference step of the least-squares Jacobian, as a fraction of each parameter's range.
    signature : str
        What the effect looks like in the residual (for reports).
    channels : tuple of str or None
        The output channels the effect can change by its physics (``None``: every channel, because it acts
        on the dynamics or has a parameter per sensor). A gauge-only torsional mode cannot produce a
        hub-angle residual; the verdict rule uses this (:func:`smpc.gap.attribution.diagnose`).
    confirm : str
        The experiment that would confirm the effect on the rig (reported with the verdict).
    smooth : bool
        The augmented model's outputs depend smoothly on the inputs and states (``False`` for stick-slip
        friction and backlash, whose predictions jump with the timing of a stick or a gap crossing). A
        fitted model of smooth effects must reach the noise floor to be a verdict.
    """

    id: str
    params: tuple[FitParameter, ...]
    grid: tuple[tuple[float, ...], ...] = ()
    diff_step: float = 1e-4
    signature: str = ""
    channels: tuple[str, ...] | None = None
    smooth: bool = True
    confirm: str = ""


_deg = math.pi / 180.0

_J_HUB = 1.41e-6   # kg m^2, the motor's rotor (Table 4.1): the least inertia behind a play
_J0 = 5.7775e-4    # kg m^2, hub + fork (Section 4.2): the most (the play cannot sit outside the hub)



def _log_centres(lo: float, hi: float, k: int) -> list[float]:
    """Geometric centres of ``k`` equal logarithmic bins of ``[lo, hi]`` (``lo > 0``)."""
    a, b = math.log(lo), math.log(hi)
    return [math.exp(a + (i + 0.5) * (b - a) / k) for i in range(k)]


def _backlash_grid() -> tuple[tuple[float, float, float, float], ...]:
    """The backlash candidate's multi-start grid, derived from the parameters' physical ranges only.

    Two-body starts (a reflected inertia behind the play): the half gap at the geometric centres of six equal
    log-bins of 1e-4-0.03 rad (from under half the potentiometer's LSB, 3.6e-4 rad, to the parameter's bound:
    0.009-1.1 deg) x the reflected inertia at the centres of five log-bins of TWO_BODY_MIN_INERTIA-J0
    (1.5e-5-3.8e-4 kg m^2), at the contact frequency's middle log-bin of 30-250 Hz (87 Hz) and damping
    ratio 0.3 (the parameter's neutral start). The cost has a narrow valley along gap ~ inertia (measured on
    the independent benchmark's logs: +-0.3 dex of inertia or +-40 % of gap from the valley cost as much as
    no backlash), so the grid covers the plane and least squares plus the scalar searches of
    :func:`smpc.gap.attribution.fit_candidate` refine the best start. Input-only starts (the motor's own
    J_hub behind the play, the rig's model): the centres of three log-bins of the whole gap range
    1e-5-0.03 rad. Every start is evaluated once (30 + 3 evaluations) and the best refined.
    """
    two = tuple((g, math.log10(j), _log_centres(30.0, 250.0, 3)[1], 0.3)
                for j in _log_centres(TWO_BODY_MIN_INERTIA, _J0, 5) for g in _log_centres(1e-4, 0.03, 6))
    return two + tuple((g, math.log10(_J_HUB), 150.0, 0.3) for g in _log_centres(1e-5, 0.03, 12))


EFFECT_SPECS: Mapping[str, EffectSpec] = {s.id: s for s in (
    EffectSpec("friction", (FitParameter("tau_c", 0.0, 0.05, 0.0055, "N m"), FitParameter("tau_s", 0.0, 0.2, 0.065, "N m"),
                            FitParameter("viscous", 0.0, 0.02, 0.0, "N m s/rad"),
                            # the Stribeck velocity of the slip law tau_c + (tau_s - tau_c) exp(-(v/v_s)^2): 0 is the
                            # rig's constant slip torque (neutral); lubricated drives show 0.001-0.1 rad/s at the
                            # output, 0.5 rad/s is where the curve merges with the viscous range at the arm's speeds
                            FitParameter("stribeck_velocity", 0.0, 0.5, 0.0, "rad/s"),
                            # pre-sliding (LuGre's bristles): the deflection at breakaway, 0 the rigid stick
                            # (neutral); rolling and sliding contacts pre-slide by micrometres to some tens of
                            # micrometres, 1e-4-1e-2 rad over a drive's gear and bearing radii; the damping as a
                            # ratio to the critical damping of the arm's total inertia J on the bristles
                            FitParameter("presliding", 0.0, 0.01, 0.0, "rad", extends=True),
                            FitParameter("bristle_zeta", 0.0, 1.0, 0.0, "", extends=True)),
               grid=((0.002, 0.002, 0.0, 0.0, 0.0, 0.0), (0.01, 0.03, 0.0, 0.0, 0.0, 0.0), (0.02, 0.1, 0.0, 0.0, 0.0, 0.0),
                     (0.01, 0.03, 0.003, 0.0, 0.0, 0.0), (0.01, 0.03, 0.002, 0.01, 0.0, 0.0),
                     (0.01, 0.03, 0.002, 0.05, 0.0, 0.0), (0.02, 0.05, 0.005, 0.02, 0.0, 0.0),
                     (0.01, 0.03, 0.002, 0.02, 5e-4, 0.1), (0.02, 0.05, 0.005, 0.02, 2e-3, 0.1),
                     (0.02, 0.05, 0.005, 0.02, 5e-3, 0.1)), diff_step=2e-3,
               signature="residual concentrated near zero hub velocity and at reversals", smooth=False,
               confirm="slow constant-velocity moves at several speeds in both directions (the friction torque "
                       "against speed: Coulomb level, breakaway, viscous slope) and a slowly rising torque at rest "
                       "(the breakaway torque, and the hub angle before it: the pre-sliding)"),
    EffectSpec("backlash", (FitParameter("half_gap", 1e-5, 0.03, 0.1 * _deg, "rad"),
                            FitParameter("log10_motor_inertia", math.log10(_J_HUB), math.log10(_J0), math.log10(_J_HUB),
                                         "log10(kg m^2)"),
                            FitParameter("contact_frequency_hz", 30.0, 250.0, 150.0, "Hz"),
                            FitParameter("contact_zeta", 0.02, 1.0, 0.3, "")),
               # starts from the physical ranges alone (:func:`_backlash_grid`): nothing in it is a value a
               # benchmark's truth was chosen from
               grid=_backlash_grid(),
               diff_step=1e-3, signature="hub-angle steps at torque reversals", smooth=False,
               confirm="torque reversals at rest with the tip deflection logged (the potentiometer moves by the "
                       "full gap while the gauge stays at rest), or a dial gauge on the fork while the motor is "
                       "turned by hand"),
    EffectSpec("time_delay", (FitParameter("delay", 0.0, 0.05, 0.003, "s"),),
               grid=((0.001,), (0.008,), (0.02,)), diff_step=1e-3,
               signature="input cross-correlation peak at a lag, residual growing with frequency",
               confirm="a torque step logged with a fast current probe on the drive (the delay between the "
                       "command and the current), or a swept sine: phase falling linearly with frequency"),
    EffectSpec("torque_gain", (FitParameter("gain", 0.3, 2.0, 1.0, ""),), grid=((0.8,), (1.25,)),
               signature="residual proportional to the response on both channels",
               confirm="a static torque measurement (lever and force gauge) at a few commanded currents"),
    EffectSpec("sensor_offset", (FitParameter("w_tip", -0.01, 0.01, 0.0, "m"),),
               signature="constant tip-deflection residual",
               confirm="a log at rest with the arm unloaded (the gauge's zero)"),
    EffectSpec("sensor_scale", (FitParameter("theta", 0.5, 1.5, 1.0, ""), FitParameter("w_tip", 0.5, 1.5, 1.0, "")),
               grid=((1.0, 0.9), (1.0, 1.1)),
               signature="residual proportional to one channel's response",
               confirm="a static calibration of the sensor against an external reference (protractor, laser "
                       "tracker or dial gauge) at several positions"),
    # bounds: a gain change of up to 50 % at the gauge's 50 mm reference deflection (two thirds of its range; a
    # chain bent further is unusable), either sign (a bridge's asymmetric sensitivity, an amplifier near
    # saturation). The potentiometer's terms are not fitted (as its offset): over these experiments' excursions
    # the segment fit absorbs them, and fitted on the training logs' small excursions they extrapolate badly to
    # the held-out angles (measured, rig benchmark m0/s3: theta_cubic at its bound 0.1 from training angles of
    # -6..18 deg, the held-out hub-angle excess 3.8 x larger than the base's on -36..0 deg)
    EffectSpec("sensor_nonlinearity", (FitParameter("w_quadratic", -0.5, 0.5, 0.0, ""),
                                       FitParameter("w_cubic", -0.5, 0.5, 0.0, "")),
               grid=((0.0, -0.1), (0.1, 0.0), (-0.1, 0.0)),
               signature="tip-deflection residual that grows faster than the deflection (harmonics of the flexural "
                         "oscillation, no phase drift)", channels=("w_tip",),
               confirm="a static calibration of the strain gauge against a laser or dial gauge at several tip "
                       "deflections in both directions (a curved calibration line), or free decays: the measured "
                       "envelope departs from exponential while the frequency stays"),
    EffectSpec("second_mode", (FitParameter("xi", 0.002, 0.3, 0.034, ""),), grid=((0.01,), (0.1,)), diff_step=1e-3,
               signature="residual in the band of the second flexural mode",
               confirm="a swept sine from 10 to 30 Hz with both sensors: a resonance near 18 Hz on both"),
    EffectSpec("torsional_mode", (FitParameter("frequency_hz", 5.0, 150.0, 30.0, "Hz"), FitParameter("zeta", 0.002, 0.3, 0.02, ""),
                                  FitParameter("gain", -0.02, 0.02, 1e-3, "m/(N m)")),
               grid=((20.0, 0.02, 1e-3), (45.0, 0.02, 1e-3)), diff_step=1e-3,
               signature="narrow-band tip-deflection residual with no hub-angle counterpart", channels=("w_tip",),
               confirm="a swept sine around the fitted frequency with a second gauge on the other face of the "
                       "beam (torsion shows with opposite signs, bending with the same)"),
    EffectSpec("stiffness_softening", (FitParameter("epsilon", 0.0, 0.9, 0.2, ""), FitParameter("w_ref", 0.002, 0.1, 0.02, "m"),
                                       FitParameter("shape", 0.5, 2.0, 1.0, "", shape=True)),
               grid=((0.05, 0.02, 1.0), (0.5, 0.02, 1.0), (0.5, 0.03, 1.5), (0.3, 0.01, 0.7)), diff_step=1e-3,
               signature="residual growing with deflection amplitude (frequency drop at large deflection)",
               confirm="free decays from two or three tip amplitudes (the first-mode frequency falling with "
                       "the amplitude traces the softening law)"),
    EffectSpec("payload_mismatch", (FitParameter("delta_mass", -0.1, 0.3, 0.0, "kg"),
                                    # the payload's rotary inertia is as unknown as its mass: from -Jp (a point
                                    # mass) to +3 Jp (Jp = 1.16e-4 kg m^2, Table 4.1)
                                    FitParameter("delta_inertia", -1.1e-4, 3.5e-4, 0.0, "kg m^2")),
               grid=((0.03, 0.0), (-0.03, 0.0), (0.1, 0.0)),
               diff_step=1e-3, signature="first-mode frequency and rigid-body gain shifted",
               confirm="weighing the payload and measuring its rotary inertia (a torsion pendulum), or free decays "
                       "at a small amplitude (the first-mode frequency)"),
    EffectSpec("cable_spring", (FitParameter("stiffness", 0.0, 0.3, 0.01, "N m/rad"), FitParameter("damping", 0.0, 0.05, 0.0, "N m s/rad")),
               grid=((0.05, 0.0), (0.002, 0.0)), diff_step=1e-3,
               signature="hub-angle residual growing with the angle (restoring torque)",
               confirm="the motor unpowered, the arm displaced by hand to a few angles: a restoring torque "
                       "proportional to the angle"),
)}

#: Experiments that tell two effects apart (unordered pairs); a generic sentence is used otherwise.
SEPARATING_EXPERIMENTS: Mapping[frozenset[str], str] = {
    frozenset({"torque_gain", "sensor_scale"}): "a static calibration of both sensors against an external reference "
    "(laser tracker, protractor) or a run where friction matters: a torque gain scales the response relative to the "
    "friction torque, a sensor scale does not",
    frozenset({"sensor_scale", "sensor_nonlinearity"}): "a static calibration of the strain gauge at several tip "
    "deflections in both directions: a scale error is a straight line, a nonlinearity curves",
    frozenset({"stiffness_softening", "sensor_nonlinearity"}): "free decays from two deflection amplitudes: "
    "softening lowers the frequency at large amplitude, a gauge nonlinearity changes only the measured amplitude",
    frozenset({"torque_gain", "payload_mismatch"}): "a swept sine around the first flexural mode: a payload change "
    "shifts the resonance, a torque gain only scales it",
    frozenset({"friction", "cable_spring"}): "slow constant-velocity moves over a large angle in both directions: "
    "Coulomb friction is constant, the cable torque grows with the angle",
    frozenset({"friction", "backlash"}): "torque reversals at rest with the tip deflection logged: backlash moves the "
    "potentiometer without moving the fork (no deflection), stiction moves neither",
    frozenset({"time_delay", "second_mode"}): "a swept sine up to 40 Hz: a delay adds phase linearly with frequency, "
    "the second mode adds a resonance at 18 Hz",
    frozenset({"second_mode", "torsional_mode"}): "a swept sine with both sensors: the torsional mode shows on the "
    "gauge only, the second flexural mode also on the hub angle",
    frozenset({"stiffness_softening", "payload_mismatch"}): "free decays from two deflection amplitudes: softening "
    "lowers the frequency only at large amplitude, a payload change at every amplitude",
}


def _separating(a: str, b: str) -> str:
    text = SEPARATING_EXPERIMENTS.get(frozenset({a, b}))
    if text:
        return text
    sa, sb = EFFECT_SPECS[a].signature, EFFECT_SPECS[b].signature
    return (f"an experiment that excites where their signatures differ ({a}: {sa}; {b}: {sb}), "
            "e.g. a swept sine plus slow reversals, logged with both sensors")


@dataclass(frozen=True)
class _Config:
    """Everything the batch simulator needs for one parameter vector."""

    n: int
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    th_row: NDArray[np.float64]
    wg_row: NDArray[np.float64]
    vel_row: NDArray[np.float64]
    scale: tuple[float, float]
    offset: tuple[float, float]
    tau_max: float
    gain: float
    delay: float
    friction: tuple[float, float, float, float, float] | None  # tau_c, tau_s, Stribeck velocity (0: constant slip
    # torque), bristle stiffness (0: rigid stick) and damping
    softening: tuple[float, float, float, float, int, float] | None  # eps, w_ref, g1, w1^2, row, shape
    backlash: tuple[float, float, float, float] | None  # half gap, motor inertia, contact frequency, damping ratio
    state_scale: NDArray[np.float64]
    sensor_map: SensorNonlinearity | None = None  # the sensors' static characteristic, if any

    @property
    def two_body(self) -> bool:
        """Backlash behind a reflected inertia >= TWO_BODY_MIN_INERTIA, alone among the nonlinear effects
        (then simulated as two bodies, :mod:`plants.flexible_arm.gap_backlash`; with friction or
        softening, or a smaller inertia, the input-only model)."""
        return (self.backlash is not None and self.backlash[1] >= TWO_BODY_MIN_INERTIA
                and self.friction is None and self.softening is None)


class ArmGapFamily:
    """The control model augmented with a set of rig effects, as a :class:`smpc.gap.family.ModelFamily`.

    Parameters
    ----------
    params : ArmParameters
        The model's parameter set (before effects).
    effects : sequence of str
        Candidate effect ids whose parameters are fitted (order = order of ``theta``).
    base_effects : sequence of Effect
        Effects always present with fixed values (``--base full``: the thesis's friction);
        a candidate with the same id replaces them.
    """

    def __init__(self, params: ArmParameters, effects: Sequence[str] = (), base_effects: Sequence[Effect] = ()) -> None:
        for e in effects:
            if e not in EFFECT_SPECS:
                raise ValidationError("effects", f"unknown effect id {e!r}; expected one of {sorted(EFFECT_SPECS)}")
        if len(set(effects)) != len(effects):
            raise ValidationError("effects", f"an effect is listed twice: {list(effects)}")
        self.params = params
        self.effects = tuple(effects)
        self.base_effects = tuple(b for b in base_effects if b.id not in self.effects)
        specs = [EFFECT_SPECS[e] for e in self.effects]
        self.param_names = tuple(f"{s.id}.{p.name}" for s in specs for p in s.params)
        self.lower = np.array([p.lower for s in specs for p in s.params], dtype=float)
        self.upper = np.array([p.upper for s in specs for p in s.params], dtype=float)
        self.initial = np.array([p.start for s in specs for p in s.params], dtype=float)
        self.diff_step = np.array([s.diff_step for s in specs for _ in s.params], dtype=float)
        #: indices of the parameters that extend a nested form (:attr:`FitParameter.extends`)
        self.extension = tuple(i for i, p in enumerate(p for s in specs for p in s.params) if p.extends)
        self._configs: OrderedDict[tuple[float, ...], _Config] = OrderedDict()
        self._inputs: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._modal_rigs: dict[tuple[Any, ...], VirtualRig] = {}
        self._disc: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._lin: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._tau_sub: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
        self._no_backlash: dict[int, tuple[_Config, _Config]] = {}
        self._forced: OrderedDict[tuple[Any, ...], Any] = OrderedDict()

    # ------------------------------------------------------------------ parameters -> effects
    def effect_objects(self, theta: NDArray[np.float64]) -> list[Effect]:
        """The rig effects at ``theta`` (base effects included); see :meth:`effects_and_extras`."""
        return self.effects_and_extras(theta)[0]

    def effects_and_extras(self, theta: NDArray[np.float64]) -> tuple[list[Effect], dict[str, float]]:
        """The rig effects at ``theta`` and the fitted quantities the rig's effects do not carry.

        The friction's viscous coefficient becomes the damping of a (stiffless) cable spring, which is
        the same hub torque ``-b theta_hub'`` (added to a fitted cable spring's damping when both are
        present); the friction's bristle damping is fitted as a damping ratio on the arm's inertia J,
        ``c_b = 2 zeta sqrt(k_b J)`` with ``k_b = tau_s / presliding`` (no pre-sliding without a breakaway
        torque); the backlash's inertia is fitted as its base-10 logarithm; the backlash's contact
        frequency [Hz] and damping ratio and the softening law's shape exponent are returned in
        ``extras`` (``contact_frequency_hz``, ``contact_zeta``, ``softening_shape``).
        """
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.size != len(self.param_names):
            raise ValidationError("theta", f"expected {len(self.param_names)} values {self.param_names}, got {theta.size}")
        out: list[Effect] = list(self.base_effects)
        extras: dict[str, float] = {}
        viscous = 0.0
        i = 0
        for eid in self.effects:
            spec = EFFECT_SPECS[eid]
            vals = {p.name: float(theta[i + j]) for j, p in enumerate(spec.params)}
            i += len(spec.params)
            if eid == "friction":
                vals["tau_s"] = max(vals["tau_s"], vals["tau_c"])
                viscous = vals.pop("viscous", 0.0)
                v_s = vals.pop("stribeck_velocity", 0.0)
                if v_s > 0:
                    vals["model"], vals["v_s"] = "stribeck", v_s
                zeta = vals.pop("bristle_zeta", 0.0)
                if vals.get("presliding", 0.0) > 0 and vals["tau_s"] > 0:
                    k_b = vals["tau_s"] / vals["presliding"]
                    vals["bristle_damping"] = 2.0 * zeta * math.sqrt(k_b * float(self.params.J))
                else:
                    vals["presliding"] = 0.0
            elif eid == "backlash":
                vals["motor_inertia"] = 10.0 ** vals.pop("log10_motor_inertia")
                extras["contact_frequency_hz"] = vals.pop("contact_frequency_hz")
                extras["contact_zeta"] = vals.pop("contact_zeta")
            elif eid == "stiffness_softening":
                extras["softening_shape"] = vals.pop("shape", 1.0)
            elif eid == "payload_mismatch" and "delta_inertia" in vals:
                vals["delta_inertia"] = max(vals["delta_inertia"], -float(self.params.Jp))  # Jp + dJ >= 0
            out.append(make_effect(eid, **vals))
        if viscous > 0:
            cs = next((e for e in out if e.id == "cable_spring"), None)
            if cs is None:
                out.append(make_effect("cable_spring", stiffness=0.0, damping=viscous))
            else:
                out[out.index(cs)] = make_effect("cable_spring", stiffness=float(cs.stiffness),  # type: ignore[attr-defined]
                                                 damping=float(cs.damping) + viscous,  # type: ignore[attr-defined]
                                                 theta0=float(cs.theta0))  # type: ignore[attr-defined]
        return out, extras

    def named(self, theta: NDArray[np.float64]) -> dict[str, float]:
        """``{"effect.parameter": value}``."""
        return {k: float(v) for k, v in zip(self.param_names, np.asarray(theta, dtype=float))}

    def _config(self, theta: NDArray[np.float64]) -> _Config:
        key = tuple(np.round(np.asarray(theta, dtype=float), 15))
        c = self._configs.get(key)
        if c is not None:
            self._configs.move_to_end(key)
            return c
        effs, extras = self.effects_and_extras(theta)
        rig = self._rig(effs)
        by = {e.id: e for e in effs}
        fr = by.get("friction")
        soft = by.get("stiffness_softening")
        bl = by.get("backlash")
        so, sc = by.get("sensor_offset"), by.get("sensor_scale")
        sn = by.get("sensor_nonlinearity")
        N = rig.N
        n = rig.n_model_states
        ss = np.ones(n)
        ss[0] = 1e-2
        ss[1:N + 1] = 1e-4
        ss[N + 1] = 1e-1
        ss[N + 2:2 * N + 2] = 1e-3 * np.maximum(rig.model.omegas, 1.0) / 45.0
        if n > 2 * N + 2:
            ss[2 * N + 2] = 1e-4
            ss[2 * N + 3] = 1e-2
        c = _Config(
            n=n, A=np.array(rig.A), B=np.array(rig.B), th_row=np.array(rig.theta_row), wg_row=np.array(rig.wgauge_row),
            vel_row=np.array(rig.vel_row),
            scale=(float(sc.theta), float(sc.w_tip)) if sc is not None else (1.0, 1.0),  # type: ignore[attr-defined]
            offset=(float(so.theta), float(so.w_tip)) if so is not None else (0.0, 0.0),  # type: ignore[attr-defined]
            tau_max=float(rig.params.tau_max), gain=float(getattr(by.get("torque_gain"), "gain", 1.0)),
            delay=float(getattr(by.get("time_delay"), "delay", 0.0)),
            friction=(float(fr.tau_c), float(fr.tau_s), float(fr.v_s) if fr.model == "stribeck" else 0.0,
                      float(fr.bristle_stiffness), float(fr.bristle_damping))
            if isinstance(fr, Friction) else None,
            softening=(float(soft.epsilon), float(soft.w_ref), float(rig.model.tip_gains[0]),  # type: ignore[attr-defined]
                       float(rig.model.omegas[0] ** 2), N + 2, extras.get("softening_shape", 1.0))
            if soft is not None else None,
            backlash=(float(bl.half_gap), float(bl.motor_inertia),  # type: ignore[attr-defined]
                      extras.get("contact_frequency_hz", 200.0), extras.get("contact_zeta", 0.3))
            if bl is not None else None,
            state_scale=ss,
            sensor_map=sn if isinstance(sn, SensorNonlinearity) else None,
        )
        self._configs[key] = c
        if len(self._configs) > 64:
            self._configs.popitem(last=False)
        return c

    def _rig(self, effs: Sequence[Effect]) -> VirtualRig:
        """The rig with the effects that shape its matrices (second mode, payload, torsional mode, cable spring).

        The mode shapes (the costly part) are computed once per payload and mode count; the torsional
        and cable-spring terms are added by :meth:`VirtualRig.with_effects`, which reuses them.
        """
        by = {e.id: e for e in effs}
        modal = tuple(by[k] for k in ("second_mode", "payload_mismatch") if k in by)
        params = self.params
        bl = by.get("backlash")
        if (bl is not None and float(bl.motor_inertia) >= TWO_BODY_MIN_INERTIA  # type: ignore[attr-defined]
                and "friction" not in by and "stiffness_softening" not in by):
            # two bodies: the shaft's reflected inertia is part of J0, the fork keeps the rest
            params = dataclasses.replace(params, J0=max(0.0, params.J0 - float(bl.motor_inertia)))  # type: ignore[attr-defined]
        key = (params.J0,) + tuple(e.describe().__repr__() for e in modal)
        base = self._modal_rigs.get(key)
        if base is None:
            base = VirtualRig(params, list(modal), quantize=False)
            self._modal_rigs[key] = base
            if len(self._modal_rigs) > 64:
                self._modal_rigs.pop(next(iter(self._modal_rigs)))
        extra = [by[k] for k in ("torsional_mode", "cable_spring") if k in by]
        if not extra:
            return base
        return base.with_effects(extra)

    # ------------------------------------------------------------------ ModelFamily protocol
    def n_states(self, theta: NDArray[np.float64]) -> int:
        c = self._config(theta)
        return c.n + 2 if c.two_body else c.n

    def state_scale(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        c = self._config(theta)
        return np.concatenate([c.state_scale, [1e-3, 1e-1]]) if c.two_body else c.state_scale

    def is_linear(self, theta: NDArray[np.float64]) -> bool:
        c = self._config(theta)
        return _linear_dynamics(c) and c.sensor_map is None

    def state_fit_steps(self, theta: NDArray[np.float64]) -> int:
        """Gauss-Newton steps the segment-state fit needs at most (:class:`smpc.gap.family.ModelFamily`):
        2 when the only nonlinearity is the sensors' static map, which is near the identity (on the
        independent benchmark's logs 2 and 5 steps give the same fitted candidate and gaps to 6 digits,
        in 0.9 s against 2.1 s); otherwise no limit."""
        return 2 if _linear_dynamics(self._config(theta)) else 1_000_000

    def starts(self, theta_hint: dict[str, float]) -> list[NDArray[np.float64]]:
        """The default start, the specs' grid (one effect varied at a time) and data-driven hints.

        ``theta_hint["peak_hz.w_tip"]`` (the base residual's spectral peak on the gauge) seeds the
        torsional mode's frequency.
        """
        out = [self.initial.copy()]
        i = 0
        for eid in self.effects:
            spec = EFFECT_SPECS[eid]
            k = len(spec.params)
            for g in spec.grid:
                th = self.initial.copy()
                th[i:i + k] = g
                out.append(th)
            if eid == "torsional_mode" and theta_hint.get("peak_hz.w_tip"):
                f = float(np.clip(theta_hint["peak_hz.w_tip"], spec.params[0].lower, spec.params[0].upper))
                for gain in (1e-3, -1e-3):
                    th = self.initial.copy()
                    th[i:i + k] = (f, 0.02, gain)
                    out.append(th)
            i += k
        return out

    def _input_arrays(self, c: _Config, data: GapData, nsub: int) -> tuple[Any, ...]:
        """Per-sub-step input sequences for one log (cached)."""
        key = (id(data), c.tau_max, c.gain, c.delay, c.backlash, nsub)
        hit = self._inputs.get(key)
        if hit is not None and hit[0] is data:
            return hit[1]
        Ts = data.Ts
        h = Ts / nsub
        a = c.gain * np.clip(data.u[:, 0], -c.tau_max, c.tau_max)
        K = a.size
        if c.backlash is None:
            pad = int(math.ceil(c.delay / Ts)) + 2
            ap = np.concatenate([np.zeros(pad), a])
            terms = []
            for j in range(nsub):
                cj = math.floor((j * h - c.delay) / Ts + 1e-12)
                tau_j = (cj + 1) * Ts + c.delay - j * h
                k_idx = np.arange(K) + pad + cj
                if tau_j >= h - 1e-12 * Ts:
                    terms.append(((1.0, ap[k_idx]),))
                else:
                    frac = max(0.0, tau_j) / h
                    terms.append(((frac, ap[k_idx]), (1.0 - frac, ap[k_idx + 1])))
            out: tuple[Any, ...] = ("delay", terms, np.zeros(K))
        else:
            half, Jm = c.backlash[0], c.backlash[1]
            nf = max(1, int(math.ceil(h / _BACKLASH_STEP - 1e-9)))
            hf = h / nf
            tf = (np.arange(K * nsub * nf) * hf)  # fine-step start times
            src = np.floor((tf - c.delay) / Ts + 1e-9).astype(np.int64)
            af = np.where(src >= 0, a[np.clip(src, 0, K - 1)], 0.0)
            trans, play = input_only_play(af, float(half), float(Jm), float(hf), nsub * nf)
            tr = trans.reshape(K, nsub, nf).mean(axis=2)
            out = ("held", [((1.0, tr[:, j]),) for j in range(nsub)], play)
        self._inputs[key] = (data, out)
        if len(self._inputs) > 256:
            self._inputs.popitem(last=False)
        return out

    def _discretized(self, c: _Config, h: float, nsub: int, terms: Any, soft: bool) -> tuple[Any, ...]:
        """ZOH matrices over a sub-step, the two-part delayed-hold input vectors, the softening vector (cached)."""
        fr = tuple(tuple(t[0] for t in terms[j]) for j in range(nsub))
        key = (id(c), round(h, 15), fr, soft)
        hit = self._disc.get(key)
        if hit is not None and hit[0] is c:
            return hit[1]
        A, Bv = c.A, c.B
        n = c.n
        Ad, (Bd,) = zoh_discretize(A, [Bv[:, None]], h)
        Bd = Bd[:, 0]
        mats_v: list[list[tuple[int, NDArray[np.float64]]]] = []
        for j in range(nsub):
            row: list[tuple[int, NDArray[np.float64]]] = []
            if len(terms[j]) == 1:
                row.append((0, Bd))
            else:
                f0 = terms[j][0][0]
                if f0 > 0:
                    _, (G1,) = zoh_discretize(A, [Bv[:, None]], f0 * h)
                    A2 = zoh_discretize(A, [], (1 - f0) * h)[0]
                    row.append((0, A2 @ G1[:, 0]))
                f1 = terms[j][1][0]
                if f1 > 0:
                    _, (G2,) = zoh_discretize(A, [Bv[:, None]], f1 * h)
                    row.append((1, G2[:, 0]))
            mats_v.append(row)
        Ed = None
        if soft and c.softening is not None:
            e_row = np.zeros((n, 1))
            e_row[c.softening[4], 0] = 1.0
            Ed = zoh_discretize(A, [e_row], h)[1][0][:, 0]
        out = (Ad, Bd, mats_v, Ed)
        self._disc[key] = (c, out)
        if len(self._disc) > 128:
            self._disc.popitem(last=False)
        return out

    def simulate_segments(self, theta: NDArray[np.float64], data: GapData, starts: NDArray[np.int64], length: int,
                          x0: NDArray[np.float64], *, linearize: bool = False,
                          return_state: bool = False, stepped: bool = False) -> Any:
        """Batch simulation of segments (see :meth:`smpc.gap.family.ModelFamily.simulate_segments`).

        Outputs ``[theta (rad), w_tip (m)]`` as the sensors read them (scale, offset, backlash play);
        with ``return_state`` also the state after the last sample's step, shape (B, n).
        A linear configuration is evaluated in closed form (:meth:`_linear_segments`), a nonlinear
        one (friction, softening) by the same recurrence compiled with numba
        (:func:`plants.flexible_arm.gap_kernels.stepped_segments`; with JAX, :func:`_stepped_segments_jax`,
        where numba is missing); ``stepped=True`` forces the numpy recurrence (the reference both
        are tested against).
        """
        c = self._config(theta)
        if c.two_body:
            return self._two_body(c, data, np.asarray(starts, dtype=np.int64), length, np.asarray(x0, dtype=float),
                                  linearize, return_state, stepped)
        return self.simulate_segments_config(c, data, starts, length, x0, linearize=linearize,
                                             return_state=return_state, stepped=stepped)

    def simulate_segments_config(self, c: _Config, data: GapData, starts: NDArray[np.int64], length: int,
                                 x0: NDArray[np.float64], *, linearize: bool = False, return_state: bool = True,
                                 stepped: bool = False) -> Any:
        """:meth:`simulate_segments` for a resolved configuration (no two-body backlash)."""
        fric = None if linearize else c.friction
        soft = None if linearize else c.softening
        nsub = 1 if (fric is None and soft is None) else max(1, int(math.ceil(data.Ts / _MAX_SUBSTEP - 1e-9)))
        h = data.Ts / nsub
        kind, terms, play = self._input_arrays(c, data, nsub)
        n = c.n
        Ad, Bd, mats_v, Ed = self._discretized(c, h, nsub, terms, soft is not None)
        mats = [[(vec, terms[j][part][1]) for part, vec in mats_v[j]] for j in range(nsub)]
        AdT = Ad.T
        starts = np.asarray(starts, dtype=np.int64)
        Bn = starts.size
        X = np.array(x0, dtype=float).reshape(Bn, n)
        if not (fric is None and soft is None and not stepped):
            F, has_f = self._forced_increments(c, data, nsub, mats)
        if fric is None and soft is None and not stepped:  # linear: closed form, no loop over time
            Y, X = self._linear_segments(c, Ad, mats[0], starts, length, X, (id(c), round(h, 15), tuple(
                part for part, _ in mats_v[0])))
        elif not stepped and HAVE_NUMBA:
            fr = np.array((*fric, h) if fric is not None else (0.0,) * 6, dtype=float)
            sp = np.array((*soft[:4], soft[5]) if soft is not None else (0.0, 1.0, 0.0, 0.0, 1.0), dtype=float)
            Y, X = stepped_segments(X, AdT.copy(), np.column_stack([c.th_row, c.wg_row]), F, has_f,
                                    Ed if Ed is not None else np.zeros(n), np.ascontiguousarray(c.vel_row, dtype=float),
                                    np.ascontiguousarray(Bd, dtype=float), fr, sp, fric is not None, soft is not None,
                                    starts, int(length), _V_STICK)
        elif not stepped and _jax_ok() and (fric is None or fric[3] == 0.0):  # the JAX scan: rigid stick only
            Y, X = _stepped_segments_jax(c, Ad, Bd, F, Ed, fric, soft, starts, length, X)
        else:
            Y, X = self._stepped_segments(c, Bd, AdT, F, has_f, Ed, fric, soft, starts, length, X, h)
        if c.backlash is not None:
            idx = starts[:, None] + np.arange(length)[None, :]
            Y[:, :, 0] += play[idx]
        _measured(c, Y, linearize)
        return (Y, X) if return_state else Y

    def _forced_increments(self, c: _Config, data: GapData, nsub: int, mats: Sequence[Sequence[tuple[Any, Any]]]
                           ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Forced increment of each sub-step for every sample of the log, (nsub, K, n), and which sub-steps
        have one (cached per configuration and log: the segment fit calls it thousands of times)."""
        key = (id(c), id(data), nsub)
        hit = self._forced.get(key)
        if hit is not None and hit[0] is c and hit[1] is data:
            return hit[2]
        F = np.zeros((nsub, data.K, c.n))
        has = np.zeros(nsub, dtype=np.bool_)
        for j in range(nsub):
            for vec, arr in mats[j]:
                F[j] += arr[:, None] * vec[None, :]
                has[j] = True
        self._forced[key] = (c, data, (F, has))
        if len(self._forced) > 16:
            self._forced.popitem(last=False)
        return F, has

    def _two_body(self, c: _Config, data: GapData, starts: NDArray[np.int64], length: int, x0: NDArray[np.float64],
                  linearize: bool, return_state: bool, stepped: bool) -> Any:
        """Segments with two-body backlash (:mod:`plants.flexible_arm.gap_backlash`); ``linearize``: the fork
        alone, driven by the motor torque (the shaft's two states carried unchanged)."""
        n = c.n
        if linearize:
            c_lin = self._no_backlash.get(id(c))
            if c_lin is None or c_lin[0] is not c:
                c_lin = (c, dataclasses.replace(c, backlash=None))
                self._no_backlash[id(c)] = c_lin
            Y, X = self.simulate_segments_config(c_lin[1], data, starts, length, x0[:, :n])
            return (Y, np.column_stack([X, x0[:, n:]])) if return_state else Y
        nsub = max(1, int(math.ceil(data.Ts / _TWO_BODY_STEP - 1e-9)))
        key = (id(data), c.tau_max, c.gain, c.delay, nsub)
        hit = self._tau_sub.get(key)
        if hit is None or hit[0] is not data:
            a = c.gain * np.clip(data.u[:, 0], -c.tau_max, c.tau_max)
            h = data.Ts / nsub
            t = (np.arange(data.K * nsub) * h)
            src = np.floor((t - c.delay) / data.Ts + 1e-9).astype(np.int64)
            hit = (data, np.where(src >= 0, a[np.clip(src, 0, data.K - 1)], 0.0).reshape(data.K, nsub))
            self._tau_sub[key] = hit
            if len(self._tau_sub) > 64:
                self._tau_sub.popitem(last=False)
        half, Jm, fc, zeta = c.backlash  # type: ignore[misc]
        Y, X = two_body_segments(c.A, c.B.reshape(-1), c.th_row, c.wg_row, c.vel_row, hit[1], nsub, data.Ts / nsub,
                                 (half, Jm, fc, zeta), starts, length, x0,
                                 backend="numba" if HAVE_NUMBA and not stepped else "numpy")
        _measured(c, Y, False)
        return (Y, X) if return_state else Y

    def _linear_segments(self, c: _Config, Ad: NDArray[np.float64], terms: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
                         starts: NDArray[np.int64], length: int, X0: NDArray[np.float64],
                         key: tuple[Any, ...]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Segments of a linear configuration in closed form (one sub-step per sample).

        ``x(i) = Ad^i x0 + sum_{l<i} Ad^(i-1-l) sum_t b_t a_t(k+l)``, so the outputs are
        ``C Ad^i x0`` (observability powers) plus a Toeplitz product of each input term with its
        Markov parameters ``C Ad^j b_t``; the end state uses ``Ad^L`` and ``Ad^(L-1-l) b_t``. Equal
        to the sample-by-sample recurrence of :meth:`_stepped_segments` up to rounding (tested).

        Returns
        -------
        Y : (B, length, 2) array
            Unscaled sensor outputs (theta, w_gauge).
        X : (B, n) array
            State after the last sample's step.
        """
        L = int(length)
        ck = key + (L,)
        hit = self._lin.get(ck)
        if hit is not None and hit[0] is c:
            CAm, AL, toe, ends = hit[1]
        else:
            n = c.n
            C = np.vstack([c.th_row, c.wg_row])  # (2, n)
            pw = np.empty((L + 1, n, n))  # Ad^0 .. Ad^L
            pw[0] = np.eye(n)
            for i in range(1, L + 1):
                pw[i] = Ad @ pw[i - 1]
            CA = np.einsum("pn,inm->ipm", C, pw[:L])  # (L, 2, n)
            CAm = np.ascontiguousarray(CA.transpose(2, 0, 1).reshape(n, 2 * L))  # x0 -> (i, p)
            AL = pw[L]
            toe, ends = [], []
            ii, ll = np.meshgrid(np.arange(L), np.arange(L), indexing="ij")
            lag = ii - 1 - ll
            for vec, _arr in terms:
                mk = CA @ vec  # (L, 2): C Ad^j b
                T = np.where((lag >= 0)[:, :, None], mk[np.clip(lag, 0, L - 1)], 0.0)  # (i, l, p)
                toe.append(np.ascontiguousarray(T.transpose(1, 0, 2).reshape(L, 2 * L)))  # a(l) -> (i, p)
                ends.append(np.einsum("inm,m->in", pw[L - 1::-1][:L], vec))  # (L, n): Ad^(L-1-l) b
            self._lin[ck] = (c, (CAm, AL, toe, ends))
            if len(self._lin) > 64:
                self._lin.popitem(last=False)
        # the forced response depends on the segment start only: computed once per distinct start
        # (callers tile the starts for finite-difference perturbations of the initial state)
        us, inv = np.unique(starts, return_inverse=True)
        idx = us[:, None] + np.arange(L)[None, :]
        Yf = np.zeros((us.size, 2 * L))
        Xf = np.zeros((us.size, X0.shape[1]))
        for (vec, arr), T, E in zip(terms, toe, ends):
            Ub = arr[idx]  # (S, L)
            Yf += Ub @ T
            Xf += Ub @ E
        Y = (X0 @ CAm + Yf[inv]).reshape(-1, L, 2)
        Xe = X0 @ AL.T + Xf[inv]
        return Y, Xe

    def _stepped_segments(self, c: _Config, Bd: NDArray[np.float64], AdT: NDArray[np.float64], F: NDArray[np.float64],
                          has_f: NDArray[np.bool_], Ed: NDArray[np.float64] | None, fric: Any, soft: Any,
                          starts: NDArray[np.int64], length: int, X: NDArray[np.float64], h: float
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Segments stepped sample by sample, with friction and softening when present; ``F`` (nsub, K, n), ``has_f``:
        the forced increments of :meth:`_forced_increments` (one gather per sub-step); ``h`` the sub-step [s].

        Friction: each sub-step first propagates the state without it (rate ``v*`` at its end); the torque that
        stops the hub within the sub-step is ``v* / b`` (``b``: the end rate per unit friction torque). A
        stuck hub, or one whose Coulomb torque would reverse it within the sub-step, sticks while that
        torque is within ``tau_s``, else slips with the slip law. With pre-sliding (a bristle stiffness
        ``k_b = tau_s / presliding``, damping ``c_b``) the hub sticks elastically: the bristles deflect by
        ``z_b`` (loaded with the static torque at a segment start at rest, with the slip torque when the hub
        stops) and hold it with ``k_b z_b + c_b z_b'``, implicit in the sub-step's end rate,
        ``(k_b z_b + (k_b h + c_b) v*) / (1 + b (k_b h + c_b))``, until that torque exceeds ``tau_s``
        (breakaway). It tends to the rigid stick as ``presliding -> 0``: the LuGre model's pre-sliding and
        frictional memory in the stick/slip form (Dupont et al.'s elasto-plastic model, with a linear
        bristle up to breakaway)."""
        Bn = starts.size
        Y = np.empty((Bn, length, 2))
        Cm = np.column_stack([c.th_row, c.wg_row])  # (n, 2)
        vel = c.vel_row
        nsub = F.shape[0]
        if soft is not None:
            eps, wref, g1, w1sq, _, shp = soft
        if fric is not None:
            tau_c, tau_s, v_s, kb, cb = fric
            b = float(vel @ Bd)
            keff = kb * h + cb
            v = X @ vel
            stuck = np.abs(v) < _V_STICK
            zb = np.zeros(Bn)
            fresh = True
        for i in range(length):
            k = starts + i
            Y[:, i, :] = X @ Cm
            for j in range(nsub):
                Xn = X @ AdT
                if has_f[j]:
                    Xn += F[j][k]
                if soft is not None:
                    d1 = 0.5 * (X[:, 1] + Xn[:, 1])  # midpoint of the linear step: second order
                    r2 = ((g1 * d1 / wref) ** 2) ** shp
                    Xn += (w1sq * d1 * eps * r2 / (1.0 + r2))[:, None] * Ed[None, :]
                if fric is not None:
                    v_star = Xn @ vel
                    hold = v_star / b
                    sgn_prev = np.sign(v)
                    crossing = (~stuck) & ((np.sign(v_star - b * tau_c * sgn_prev) != sgn_prev) | (sgn_prev == 0))
                    sc = stuck | crossing
                    if kb > 0:  # elastic stick: the bristles' torque k_b z_b + c_b z_b', implicit in the end rate
                        if fresh:
                            zb = np.where(stuck, np.clip((v_star - v) / b, -tau_s, tau_s) / kb, zb)
                        zb = np.where(crossing, _slip_level(np, tau_c, tau_s, v_s, v, 0.0) * sgn_prev / kb, zb)
                        hold = (kb * zb + keff * v_star) / (1.0 + b * keff)
                    stick = sc & (np.abs(hold) <= tau_s)
                    sgn = np.where(sc, np.sign(hold), sgn_prev)
                    tf = np.where(stick, hold, _slip_level(np, tau_c, tau_s, v_s, v, v_star - b * tau_c * sgn) * sgn)
                    Xn -= tf[:, None] * Bd[None, :]
                    v = v_star - b * tf
                    if kb > 0:
                        zb = np.where(stick, zb + h * v, zb)
                    stuck = stick
                    fresh = False
                X = Xn
        return Y, X


def _linear_dynamics(c: _Config) -> bool:
    """No friction, softening or two-body backlash: the state propagates linearly (the outputs may still pass
    through the sensors' static map)."""
    return c.friction is None and c.softening is None and not c.two_body


def _measured(c: _Config, Y: NDArray[np.float64], linearize: bool) -> None:
    """The sensors' static maps on true outputs ``Y`` (B, L, 2), in place: the nonlinearity (the rig's own law,
    :meth:`SensorNonlinearity.apply`; skipped for the linear part, ``linearize``), then scale and offset (as
    :meth:`VirtualRig.measure`)."""
    sn = c.sensor_map
    if sn is not None and not linearize:
        Y[:, :, 0] = sn.apply_theta(Y[:, :, 0])
        Y[:, :, 1] = sn.apply(Y[:, :, 1])
    Y[:, :, 0] = c.scale[0] * Y[:, :, 0] + c.offset[0]
    Y[:, :, 1] = c.scale[1] * Y[:, :, 1] + c.offset[1]


def _slip_level(xp: Any, tau_c: Any, tau_s: Any, v_s: Any, v0: Any, v1: Any) -> Any:
    """Slip torque magnitude over a sub-step [N m]: ``tau_c + (tau_s - tau_c) exp(-(v/v_s)^2)`` at the
    step's mean speed ``v = (|v0| + |v1|) / 2`` (start, and end with the Coulomb torque), ``tau_c`` for
    ``v_s = 0`` (continuous in ``v_s -> 0``: a breakaway step has ``v > 0``); numpy or jax.numpy."""
    v = 0.5 * (xp.abs(v0) + xp.abs(v1))
    r = v / xp.maximum(v_s, 1e-12)
    return tau_c + (tau_s - tau_c) * xp.where(v_s > 0, xp.exp(-xp.minimum(r * r, 700.0)), 0.0)


@functools.lru_cache(maxsize=1)
def _jax_ok() -> bool:
    """JAX importable (a core dependency; the numpy recurrence is used otherwise)."""
    try:
        import jax

        jax.config.update("jax_enable_x64", True)
    except ImportError:  # pragma: no cover - jax is a core dependency
        return False
    return True


@functools.lru_cache(maxsize=None)
def _stepped_kernel(nsub: int, has_fric: bool, has_soft: bool) -> Any:
    """The jitted scan of :meth:`ArmGapFamily._stepped_segments` (one compilation per shape and flags)."""
    import jax
    import jax.numpy as jnp

    def run(X0, AdT, Cm, forced, Ed, vel, Bd, fr, sp):
        b = vel @ Bd
        tau_c, tau_s, v_s = fr[0], fr[1], fr[2]
        eps, wref, g1, w1sq, shp = sp[0], sp[1], sp[2], sp[3], sp[4]

        def body(carry, Fi):
            X, v, stuck = carry
            y = X @ Cm
            for j in range(nsub):
                Xn = X @ AdT + Fi[j]
                if has_soft:
                    d1 = 0.5 * (X[:, 1] + Xn[:, 1])
                    r2 = ((g1 * d1 / wref) ** 2) ** shp
                    Xn = Xn + (w1sq * d1 * eps * r2 / (1.0 + r2))[:, None] * Ed[None, :]
                if has_fric:
                    v_star = Xn @ vel
                    hold = v_star / b
                    sgn_prev = jnp.sign(v)
                    crossing = (~stuck) & ((jnp.sign(v_star - b * tau_c * sgn_prev) != sgn_prev) | (sgn_prev == 0))
                    sc = stuck | crossing
                    stick = sc & (jnp.abs(hold) <= tau_s)
                    sgn = jnp.where(sc, jnp.sign(hold), sgn_prev)
                    tf = jnp.where(stick, hold, _slip_level(jnp, tau_c, tau_s, v_s, v, v_star - b * tau_c * sgn) * sgn)
                    Xn = Xn - tf[:, None] * Bd[None, :]
                    v = v_star - b * tf
                    stuck = stick
                X = Xn
            return (X, v, stuck), y

        v0 = X0 @ vel
        (XL, _, _), Y = jax.lax.scan(body, (X0, v0, jnp.abs(v0) < _V_STICK), forced)
        return jnp.swapaxes(Y, 0, 1), XL

    return jax.jit(run)


def _stepped_segments_jax(c: _Config, Ad: NDArray[np.float64], Bd: NDArray[np.float64], F: NDArray[np.float64],
                          Ed: NDArray[np.float64] | None, fric: Any, soft: Any, starts: NDArray[np.int64],
                          length: int, X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:meth:`ArmGapFamily._stepped_segments` as one ``jax.lax.scan`` (float64; same operations in the same order);
    ``F`` (nsub, K, n): :meth:`ArmGapFamily._forced_increments`."""
    import jax.numpy as jnp

    n, nsub = c.n, F.shape[0]
    idx = starts[:, None] + np.arange(length)[None, :]  # (B, L)
    forced = np.ascontiguousarray(F[:, idx].transpose(2, 0, 1, 3))  # (L, nsub, B, n)
    fr = np.array(fric[:3] if fric is not None else (0.0, 0.0, 0.0), dtype=float)
    sp = np.array((*soft[:4], soft[5]) if soft is not None else (0.0, 1.0, 0.0, 0.0, 1.0), dtype=float)
    kern = _stepped_kernel(int(nsub), fric is not None, soft is not None)
    Y, XL = kern(jnp.asarray(X), jnp.asarray(Ad.T), jnp.asarray(np.column_stack([c.th_row, c.wg_row])),
                 jnp.asarray(forced), jnp.asarray(Ed if Ed is not None else np.zeros(n)), jnp.asarray(c.vel_row),
                 jnp.asarray(Bd), jnp.asarray(fr), jnp.asarray(sp))
    return np.array(Y), np.array(XL)


class ArmCandidateLibrary:
    """The arm's candidate library (:class:`smpc.gap.family.CandidateLibrary`).

    Parameters
    ----------
    params : str, path or ArmParameters, optional
        The control model's parameter set (default set when omitted).
    base : {"linear", "full"}
        ``linear``: one flexural mode, saturation, no friction; ``full``: plus the set's friction (Table 4.11).
    effect_ids : sequence of str, optional
        Candidates (default: all twelve canonical ids).
    """

    def __init__(self, params: str | ArmParameters | None = None, base: str = "linear",
                 effect_ids: Sequence[str] | None = None) -> None:
        if base not in BASES:
            raise ValidationError("base", f"expected one of {BASES}, got {base!r}")
        self.params = resolve_parameters(params)
        self.base = base
        ids = tuple(EFFECT_TYPES) if effect_ids is None else tuple(effect_ids)
        for e in ids:
            if e not in EFFECT_SPECS:
                raise ValidationError("effect_ids", f"unknown effect id {e!r}; expected one of {sorted(EFFECT_SPECS)}")
        self.effect_ids = ids
        self.base_effects: tuple[Effect, ...] = (
            (Friction(tau_s=self.params.tau_s, tau_c=self.params.tau_c),) if base == "full" else ())
        self.regimes = RegimeSpec(position_channel=0, deflection_channel=1, input_limit=float(self.params.tau_max),
                                  velocity_threshold=0.05, near_limit=0.9, reversal_window_s=0.05)
        self._families: dict[tuple[str, ...], ArmGapFamily] = {}

    def family(self, effects: Sequence[str]) -> ArmGapFamily:
        key = tuple(effects)
        if key not in self._families:
            self._families[key] = ArmGapFamily(self.params, key, self.base_effects)
        return self._families[key]

    def separating_experiment(self, a: str, b: str) -> str:
        return _separating(a, b)

    def effect_channels(self, effect: str) -> tuple[str, ...] | None:
        """Output channels ``effect`` can change (``None``: all); see :attr:`EffectSpec.channels`."""
        return EFFECT_SPECS[effect].channels

    def effect_is_smooth(self, effect: str) -> bool:
        """Whether the model augmented with ``effect`` is smooth; see :attr:`EffectSpec.smooth`."""
        return EFFECT_SPECS[effect].smooth

    def hints(self, residual_peak_hz: dict[str, float]) -> dict[str, float]:
        return {f"peak_hz.{k}": v for k, v in residual_peak_hz.items()}

    def param_is_shape(self, name: str) -> bool:
        """Whether ``"effect.parameter"`` is a law family's shape exponent (:attr:`FitParameter.shape`)."""
        eid, _, pname = name.partition(".")
        spec = EFFECT_SPECS.get(eid)
        return bool(spec and any(p.name == pname and p.shape for p in spec.params))

    def confirming_experiment(self, effect: str) -> str:
        """The experiment that would confirm ``effect`` on the rig (:attr:`EffectSpec.confirm`)."""
        return EFFECT_SPECS[effect].confirm

    def smallest_effect(self, effect: str) -> NDArray[np.float64] | None:
        """``theta`` of ``family((effect,))`` at the effect's smallest physical size
        (:data:`plants.flexible_arm.gap_power.SMALLEST_EFFECTS`; ``None`` where none is given)."""
        from plants.flexible_arm.gap_power import SMALLEST_EFFECTS

        size = SMALLEST_EFFECTS.get(effect)
        if size is None:
            return None
        fam = self.family((effect,))
        return np.array([size.get(n.partition(".")[2], v) for n, v in zip(fam.param_names, fam.initial)], dtype=float)

    def describe(self) -> dict[str, Any]:
        return {"params": self.params.name, "base": self.base, "candidates": list(self.effect_ids),
                "base_effects": [e.describe() for e in self.base_effects],
                "fit_parameters": {k: [f"{p.name} [{p.unit}] in [{p.lower}, {p.upper}]" for p in s.params]
                                   for k, s in EFFECT_SPECS.items() if k in self.effect_ids}}


def sensor_ranges() -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Measurable range of the rig's channels (theta [rad], w_tip [m]) and one quantisation step each.

    The potentiometer and the strain-gauge bridge are read by a 16-bit +-10 V converter
    (:mod:`plants.flexible_arm.sensors`), so each channel ends where the calibration maps +-10 V:
    theta at (68.1027 * (+-10) - 109.0188) deg (beyond the arm's travel), w_tip at +-75.06 mm,
    which a large deflection reaches.
    """
    from plants.flexible_arm.sensors import potentiometer, strain_gauge

    lo, hi, step = [], [], []
    for sensor in (potentiometer(), strain_gauge()):
        adc = sensor.adc
        codes = np.array([0, 2**adc.bits - 1])  # the converter's first and last code (quantize clips to them)
        ends = np.sort(sensor.calibration.volts_to_si(adc.v_min + codes * adc.lsb))
        lo.append(float(ends[0]))
        hi.append(float(ends[1]))
        step.append(float(sensor.resolution))
    return np.array(lo), np.array(hi), np.array(step)


def gap_data_from_log(log: RigLog, name: str = "log") -> GapData:
    """A :class:`~smpc.gap.data.GapData` (u: (K, 1) N m; y: theta rad, w_tip m) from a rig log.

    Values within one quantisation step of a sensor's range end are marked censored (clipped by the
    converter, :func:`sensor_ranges`): they take no part in the diagnosis's fits and gap.
    """
    y = np.column_stack([log.theta, log.w_tip])
    lo, hi, step = sensor_ranges()
    valid = ~range_censored(y, lo, hi, 0.5 * step)
    return GapData(name, log.t, log.u[:, None], y, ("theta", "w_tip"), dict(log.metadata), valid)
