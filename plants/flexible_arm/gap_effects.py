"""The arm's effect library for the sim-to-real gap diagnosis (:mod:`smpc.gap`), by role:

* :mod:`plants.flexible_arm.gap_effect_table`: the effect table (:data:`EFFECT_SPECS`: fitted parameters with
  bounds, start grids, signatures, channels, confirming experiments; :data:`SEPARATING_EXPERIMENTS`);
* :mod:`plants.flexible_arm.gap_family`: :class:`ArmGapFamily`, the control model augmented with rig effects,
  its segments simulated in batches (configuration: :mod:`plants.flexible_arm.gap_segment_config`; numpy
  references: :mod:`plants.flexible_arm.gap_segments`; compiled kernels: :mod:`plants.flexible_arm.gap_kernels`,
  :mod:`plants.flexible_arm.gap_kernels_jax`, :mod:`plants.flexible_arm.gap_backlash`);
* :mod:`plants.flexible_arm.gap_library`: :class:`ArmCandidateLibrary` (:data:`BASES`), what the diagnosis asks
  of the plant;
* :mod:`plants.flexible_arm.gap_log_data`: :func:`gap_data_from_log`, the rig's logs as the diagnosis's data.

The candidate library is the virtual rig's own effects: a model "augmented with effect E" is the rig's physics
with E switched on (quantisation and noise off), so the diagnosis' model family and the data generator share one
implementation of each effect. This module gathers the public names in one place.
"""

from __future__ import annotations

from plants.flexible_arm.gap_effect_table import EFFECT_SPECS, SEPARATING_EXPERIMENTS, EffectSpec, FitParameter
from plants.flexible_arm.gap_family import ArmGapFamily
from plants.flexible_arm.gap_library import BASES, ArmCandidateLibrary
from plants.flexible_arm.gap_log_data import gap_data_from_log, sensor_ranges

__all__ = ["FitParameter", "EffectSpec", "EFFECT_SPECS", "ArmGapFamily", "ArmCandidateLibrary",
           "gap_data_from_log", "SEPARATING_EXPERIMENTS", "BASES", "sensor_ranges"]
