"""The arm's effects at their smallest physical size: what a ``none`` of the gap diagnosis must be able to rule out.

:func:`smpc.gap.diagnose` asks the library for each candidate at the smallest size that matters for control of
this arm (``ArmCandidateLibrary.smallest_effect``) and checks that the logs could have shown it
(:mod:`smpc.gap.power`); where they could not show more than a quarter of them the verdict is ``inconclusive``
(``GapConfig.power_share``). The sizes are about
half the smallest of the withheld-effect benchmark (``experiments.gap_benchmark.MAGNITUDES``, each named there
with an excess of at least 0.8 floor units) or the benchmark's smallest itself where half of it is below what a
standard set of logs shows (measured on the independent benchmark's no-effect logs: a 6.5 g payload left
0.10-0.15 floor units against a detectable 0.16), stated in the library's own parameters:

* friction: 3 mN m Coulomb and breakaway torque (half the rig's 5.5 mN m; 0.6 % of the drive's limit);
* backlash: a play of +-0.1 deg behind the motor's own inertia (a third of the potentiometer's resolution
  over a reversal, 0.36 mrad per LSB);
* time delay: 1 ms (a fifth of a 200 Hz sample);
* torque gain and sensor scales: 4 % (the spread of a drive's torque constant and a strain gauge's gauge factor
  over temperature);
* gauge offset: 0.3 mm; gauge nonlinearity: 5 % quadratic at the 50 mm reference (one side 5 % more sensitive
  there; the rig's default, an 8 % cubic compression at 50 mm, leaves 0.03 floor units on the independent
  benchmark's held-out logs, whose deflections stay small: a size these logs cannot show, not the smallest that
  matters);
* second flexural mode: present at its nominal damping (it has no smaller size);
* torsional mode: the rig's default, 1 mm/(N m) at 30 Hz, damping 0.02;
* stiffness softening: the rig's default 20 % at the 20 mm reference deflection; payload: 13 g (a fifth of the
  tip mass, the benchmark's smallest);
* cable spring: 10 mN m/rad (the benchmark's smallest).
"""

from __future__ import annotations

import math
from typing import Mapping

__all__ = ["SMALLEST_EFFECTS"]

#: Parameters of each effect at its smallest physical size (the others at the family's start values).
SMALLEST_EFFECTS: Mapping[str, Mapping[str, float]] = {
    "friction": {"tau_c": 0.003, "tau_s": 0.003, "viscous": 0.0, "stribeck_velocity": 0.0, "presliding": 0.0,
                 "bristle_zeta": 0.0},
    "backlash": {"half_gap": math.radians(0.1), "log10_motor_inertia": math.log10(1.41e-6)},
    "time_delay": {"delay": 0.001},
    "torque_gain": {"gain": 0.96},
    "sensor_offset": {"w_tip": 0.3e-3},
    "sensor_scale": {"theta": 1.0, "w_tip": 0.96},
    "sensor_nonlinearity": {"w_quadratic": 0.05, "w_cubic": 0.0},
    "second_mode": {"xi": 0.034},
    "torsional_mode": {"frequency_hz": 30.0, "zeta": 0.02, "gain": 1e-3},
    "stiffness_softening": {"epsilon": 0.2, "w_ref": 0.02, "shape": 1.0},
    "payload_mismatch": {"delta_mass": 0.013, "delta_inertia": 0.0},
    "cable_spring": {"stiffness": 0.01, "damping": 0.0},
}
