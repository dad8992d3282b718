"""The arm's rig logs as the gap diagnosis's data (:class:`smpc.gap.data.GapData`), with the sensors' range ends
marked censored."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.logs import RigLog
from smpc.gap.data import GapData, range_censored

__all__ = ["sensor_ranges", "gap_data_from_log"]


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
