"""The arm's effect table for the sim-to-real gap diagnosis (:mod:`smpc.gap`): what is fitted, and how.

Each candidate effect of the rig exposes a few physical fit parameters with bounds and starting grids
(:data:`EFFECT_SPECS`); the others keep their rig defaults. The table also holds each effect's residual
signature, the channels it can act on, the experiment that would confirm it, and the experiments that tell
two effects apart (:data:`SEPARATING_EXPERIMENTS`). The family that simulates the augmented models is
:class:`plants.flexible_arm.gap_family.ArmGapFamily`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from plants.flexible_arm.gap_backlash import TWO_BODY_MIN_INERTIA
from smpc.errors import ValidationError

__all__ = ["FitParameter", "EffectSpec", "EFFECT_SPECS", "SEPARATING_EXPERIMENTS", "separating_experiment"]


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
    structural : bool
        A structural choice between the two bounds (which side of a play the angle sensor reads): held at its
        start during a fit, then each other bound tried with the other parameters as fitted and the candidate
        refitted with it held there where that is better (:attr:`ArmGapFamily.structural`,
        :func:`smpc.gap.structure.fit_with_structures`). Fitted continuously, such a parameter stops where the
        path from its start crosses a ridge: on the independent arm's arm-side play (seed 8300) the fit moved the
        side from its motor-side start to 0.87 only, where 0 costs 24 % less.
    """

    name: str
    lower: float
    upper: float
    start: float
    unit: str
    shape: bool = False
    extends: bool = False
    structural: bool = False
    neutral: float | None = None

    def __post_init__(self) -> None:
        if not (self.lower <= self.start <= self.upper):
            raise ValidationError(f"{self.name}.start", f"must lie in [{self.lower}, {self.upper}], got {self.start}")
        if self.neutral is not None and not (self.lower < self.neutral < self.upper):
            raise ValidationError(f"{self.name}.neutral",
                                  f"must lie strictly inside ({self.lower}, {self.upper}), got {self.neutral}")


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


def _backlash_grid() -> tuple[tuple[float, float, float, float, float], ...]:
    """The backlash candidate's multi-start grid, derived from the parameters' physical ranges only.

    Two-body starts (a reflected inertia behind the play): the half gap at the geometric centres of six equal
    log-bins of 1e-4-0.03 rad (from under half the potentiometer's LSB, 3.6e-4 rad, to the parameter's bound:
    0.009-1.1 deg) x the reflected inertia at the centres of five log-bins of TWO_BODY_MIN_INERTIA-J0
    (1.5e-5-3.8e-4 kg m^2), at the contact frequency's middle log-bin of 30-250 Hz (87 Hz) and damping
    ratio 0.3 (the parameter's neutral start). The cost has a narrow valley along gap ~ inertia (measured on
    the independent benchmark's logs: +-0.3 dex of inertia or +-40 % of gap from the valley cost as much as
    no backlash), so the grid covers the plane and least squares plus the scalar searches of
    :func:`smpc.gap.attribution.fit_candidate` refine the best start. Input-only starts (the motor's own
    J_hub behind the play, the rig's model): the centres of twelve log-bins of the whole gap range
    1e-5-0.03 rad. Every start is evaluated once (30 + 12 evaluations) and the best refined. The starts have the
    angle sensor on the motor side (``sensor_side`` 1, the rig's): the side is a structural choice, held during a
    fit and tried on the other side after it (:func:`smpc.gap.structure.fit_with_structures`).
    """
    two = [(g, math.log10(j), _log_centres(30.0, 250.0, 3)[1], 0.3)
           for j in _log_centres(TWO_BODY_MIN_INERTIA, _J0, 5) for g in _log_centres(1e-4, 0.03, 6)]
    one = [(g, math.log10(_J_HUB), 150.0, 0.3) for g in _log_centres(1e-5, 0.03, 12)]
    return tuple(s + (1.0,) for s in two + one)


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
                            FitParameter("contact_zeta", 0.02, 1.0, 0.3, ""),
                            # which side of the play the angle sensor reads: the share of the play between the
                            # sensor and the fork, 1 an encoder or potentiometer on the motor shaft (the rig's), 0 on
                            # the arm's hub (a sensor on an intermediate gear stage sees a share of a play spread
                            # over the stages); a structural choice, whose bounds are its two sides (shape)
                            FitParameter("sensor_side", 0.0, 1.0, 1.0, "", shape=True, structural=True)),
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
    EffectSpec("torque_gain", (FitParameter("gain", 0.3, 2.0, 1.0, "", neutral=1.0),), grid=((0.8,), (1.25,)),
               signature="residual proportional to the response on both channels",
               confirm="a static torque measurement (lever and force gauge) at a few commanded currents"),
    EffectSpec("sensor_offset", (FitParameter("w_tip", -0.01, 0.01, 0.0, "m", neutral=0.0),),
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
    # the law 1 - epsilon q / (1 + q^knee)^(1/knee), q = (w / w_ref)^(2 shape): knee 1 is the rig's saturating law,
    # a large knee the polynomial (Duffing, cubic-force) law 1 - epsilon q up to a floor 1 - epsilon
    EffectSpec("stiffness_softening", (FitParameter("epsilon", 0.0, 0.9, 0.2, ""), FitParameter("w_ref", 0.002, 0.1, 0.02, "m"),
                                       FitParameter("shape", 0.5, 2.0, 1.0, "", shape=True),
                                       FitParameter("knee", 1.0, 8.0, 1.0, "", shape=True, extends=True)),
               grid=((0.05, 0.02, 1.0, 1.0), (0.5, 0.02, 1.0, 1.0), (0.5, 0.03, 1.5, 1.0), (0.3, 0.01, 0.7, 1.0),
                     (0.6, 0.03, 1.0, 4.0)), diff_step=1e-3,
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


def separating_experiment(a: str, b: str) -> str:
    """The experiment that tells effects ``a`` and ``b`` apart (:data:`SEPARATING_EXPERIMENTS`, else a
    sentence built from their signatures)."""
    text = SEPARATING_EXPERIMENTS.get(frozenset({a, b}))
    if text:
        return text
    sa, sb = EFFECT_SPECS[a].signature, EFFECT_SPECS[b].signature
    return (f"an experiment that excites where their signatures differ ({a}: {sa}; {b}: {sb}), "
            "e.g. a swept sine plus slow reversals, logged with both sensors")
