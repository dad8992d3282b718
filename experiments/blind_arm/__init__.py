"""A blind simulator of the flexible arm for checking the gap diagnosis (issue 24).

Written without reading the project's physics, effects or diagnosis code; it shares no code with
them. Only the thesis's numbers (REFERENCE.md: Section 4.2 parameter set, torque limit,
potentiometer and gauge calibrations) and the log format (``plants/flexible_arm/logs.py``'s
docstring) were taken over.

Design choices
--------------
Arm (:mod:`.beam`)
    Finite-element Euler-Bernoulli beam, 8 Hermite-cubic elements with consistent mass, in
    absolute small-angle coordinates (nodal transverse displacement and slope in the inertial
    frame), the beam's root on the axis and clamped to the hub (node 0: displacement 0, slope =
    hub angle); hub inertia J0 = 5.7775e-4 kg m^2 on node 0's slope, payload Mp = 0.163 kg and
    Jp = 1.1606e-4 kg m^2 on the last node; L = 0.387 m, rho = 0.09 kg/m, EI = 6.4081e9 *
    2.95e-11 N m^2 (no offsets D1, D2, as the thesis's (3.20)/(3.36)). Not an assumed-modes
    model and no characteristic equation: the modes come from the generalised eigenproblem
    K v = w^2 M v, mass-normalised (the rigid rotation + 6 flexural modes below 2500 rad/s:
    45.67, 114.47, 266.6, 619, 1186, 1955 rad/s). The effect cases and the no-effect cases keep
    the rigid rotation and the FIRST flexural mode only (``Effects.flex_modes = 1``): the
    thesis's control model has one mode, and the library's ``second_mode`` is itself an effect,
    so a no-effect log must not carry it. Case ``allmodes`` keeps all six (the real arm's
    modal content, no other effect): its right verdict is ``second_mode``; the third mode
    (42.4 Hz) has no candidate of its own. Every flexural mode gets the damping
    ratio 0.034 (the thesis's log decrement, applied to all modes: modal damping, my choice).
    Outputs: hub angle (node 0's slope) and tip deflection ``v_N - L s_0`` (the tip's distance
    from the hub's tangent line, the strain gauge's calibrated quantity). Linear small-angle
    kinematics (no centrifugal stiffening), like the thesis.
Drive
    Torque command saturated at tau_max = 0.0611 * 3.51 N m, times the drive's gain (effect
    ``torque_gain``), delayed by the transport delay (effect ``time_delay``, applied at the
    integration step, so any multiple of 0.125 ms).
Integrator (:mod:`.sim`)
    Fixed-step classical Runge-Kutta, 40 steps per 5 ms sample (h = 0.125 ms): the regularised
    friction near rest (slope tau_s / v_eps on the hub's 5.8e-4 kg m^2 at high frequency) and a
    100 Hz contact need it. All experiments of a case run as one batch.
Sensors
    Potentiometer theta[deg] = 68.1027 V - 109.0188 and strain gauge w[mm] = 7.506 V, both read
    by a 16-bit converter over +-10 V (steps 3.6e-4 rad and 2.3e-6 m); noise added before the
    converter: hub 6e-4 rad (white, or AR(1) with the same marginal standard deviation), gauge
    2e-5 m white.
Controller
    PD (cf. (5.2)) on the measured hub angle at 200 Hz, kp = 0.3 N m/rad, kd = 0.06 N m s/rad, the
    rate a backward difference through a first-order low-pass at 25 Hz; plus a linear chirp
    dither of 0.01 N m (0.008 on the held-out logs) from 0.5 to 15 Hz (or 15 to 0.5). The log's
    ``u`` is the command before saturation. Reference: steps of 5-18 deg.
Effects (my own forms; sizes in :data:`CASES`)
    friction: ``(tau_c + (tau_s - tau_c) exp(-|v|/v_s)) tanh(v/v_eps) + b v`` on the hub
    (exponential, not Gaussian, Stribeck; tanh, not stick/slip); backlash: a motor-side body
    (1e-4 kg m^2, or 3e-4 with the sensor on the motor side, taken out of J0) coupled to the hub
    through a dead zone of +-0.5 deg with a linear spring-damper contact (100 Hz on the motor
    body, damping ratio 0.2) that can only push; the angle sensor on the hub, or on the motor
    shaft; time delay 6 ms; drive gain 0.85; strain-gauge offset 1 mm; payload +25 g as a
    point mass (Jp unchanged); friction without stiction (Coulomb 10 mN m + viscous).
    No-effect cases: white hub noise, and AR(1) 0.8 hub noise.
Logs
    Interchange CSV ``t,u,theta,w_tip,ref`` written with the csv module (:mod:`.csvlog`); the
    sidecar holds Ts, units, seed and controller but not the effect (the diagnosis stays blind).
"""

from __future__ import annotations

import numpy as np

from experiments.blind_arm.sim import Effects, Experiment, Loop, simulate

__all__ = ["CASES", "EXPERIMENTS", "LOOP", "case_logs"]

_D = np.pi / 180.0
LOOP = Loop()

# (case, expected verdict, effects)
CASES: list[tuple[str, str, Effects]] = [
    ("none", "none", Effects()),
    ("none_ar08", "none", Effects(hub_noise_ar=0.8)),
    ("friction", "friction", Effects(coulomb=0.015, stiction=0.022, viscous=0.004)),
    ("backlash_arm", "backlash", Effects(backlash=0.5 * _D, backlash_sensor="arm", j_motor=1e-4)),
    ("backlash_motor", "backlash", Effects(backlash=0.5 * _D, backlash_sensor="motor", j_motor=3e-4)),
    ("time_delay", "time_delay", Effects(delay=0.006)),
    ("torque_gain", "torque_gain", Effects(torque_gain=0.85)),
    ("sensor_offset", "sensor_offset", Effects(gauge_offset=0.001)),
    ("payload_mismatch", "payload_mismatch", Effects(extra_payload=0.025)),
    ("friction_coulomb", "friction", Effects(coulomb=0.010, stiction=0.010, viscous=0.002)),
    ("allmodes", "second_mode", Effects(flex_modes=None)),
]

# (role, experiment); seeds are set per case by experiments.blind_check
EXPERIMENTS: list[tuple[str, Experiment]] = [
    ("train1", Experiment(15.0, ((1.0, 15 * _D), (5.0, -5 * _D), (9.0, 10 * _D), (12.5, 0.0)), 0.5, 15.0, 0.01)),
    ("train2", Experiment(15.0, ((1.0, -12 * _D), (4.5, 8 * _D), (8.5, -15 * _D), (12.0, 0.0)), 15.0, 0.5, 0.01)),
    ("test1", Experiment(10.5, ((0.8, 10 * _D), (4.0, -8 * _D), (7.5, 5 * _D)), 1.0, 12.0, 0.008)),
    ("test2", Experiment(10.5, ((0.8, -18 * _D), (4.5, 6 * _D), (8.0, -3 * _D)), 12.0, 1.0, 0.008)),
]


def case_logs(name: str, seeds: list[int]) -> list[dict[str, np.ndarray]]:
    """The four logs of case ``name`` (order of :data:`EXPERIMENTS`), with the given seeds."""
    eff = dict((c[0], c[2]) for c in CASES)[name]
    exps = [Experiment(e.duration, e.steps, e.f0, e.f1, e.chirp_amp, seed=s) for (_, e), s in zip(EXPERIMENTS, seeds)]
    return simulate(exps, eff, LOOP)
