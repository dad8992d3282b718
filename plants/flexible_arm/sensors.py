"""Sensors of the arm: potentiometer, strain-gauge bridge, and the 16-bit ADC.

Calibrations (REFERENCE.md section 1):

* potentiometer (2.3.1): ``theta[deg] = 68.1027 V - 109.0188``
* strain gauge (4.4):    ``w[mm] = 7.506 V``

Both signals are sampled by a 16-bit converter with a +-10 V range. A sensor
model maps the true physical value to the voltage the calibration implies,
adds Gaussian voltage noise, quantises, and maps back to SI units (rad, m),
exactly as the rig's software reads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar

__all__ = ["ADC", "LinearCalibration", "Sensor", "potentiometer", "strain_gauge",
           "POTENTIOMETER_CALIBRATION", "STRAIN_GAUGE_CALIBRATION"]


@dataclass(frozen=True)
class ADC:
    """An ideal mid-tread quantiser with clipping.

    Parameters
    ----------
    bits : int
        Resolution (16 on the rig).
    v_min, v_max : float
        Input range [V] (-10, +10 on the rig).
    """

    bits: int = 16
    v_min: float = -10.0
    v_max: float = 10.0

    def __post_init__(self) -> None:
        positive_int("bits", self.bits)
        real_scalar("v_min", self.v_min)
        real_scalar("v_max", self.v_max)
        if not self.v_max > self.v_min:
            raise ValidationError("v_max", f"must exceed v_min={self.v_min}, got {self.v_max}")

    @property
    def lsb(self) -> float:
        """Quantisation step [V]: ``(v_max - v_min) / 2^bits``."""
        return (self.v_max - self.v_min) / 2**self.bits

    def quantize(self, volts: ArrayLike) -> NDArray[np.float64]:
        """Round to the nearest code and clip to the range (codes 0 .. 2^bits - 1)."""
        v = np.asarray(volts, dtype=float)
        code = np.clip(np.round((v - self.v_min) / self.lsb), 0, 2**self.bits - 1)
        return self.v_min + code * self.lsb


@dataclass(frozen=True)
class LinearCalibration:
    """``physical = gain * V + offset`` in the calibration's unit.

    Parameters
    ----------
    gain, offset : float
        Slope [unit/V] and offset [unit].
    unit : str
        Unit of the calibration's physical side (``"deg"``, ``"mm"``).
    to_si : float
        Factor from ``unit`` to SI (deg -> rad: pi/180; mm -> m: 1e-3).
    """

    gain: float
    offset: float
    unit: str
    to_si: float

    def __post_init__(self) -> None:
        g = real_scalar("gain", self.gain)
        if g == 0:
            raise ValidationError("gain", "must be nonzero")
        real_scalar("offset", self.offset)
        real_scalar("to_si", self.to_si, positive=True)

    def volts_to_si(self, volts: ArrayLike) -> NDArray[np.float64]:
        return (self.gain * np.asarray(volts, dtype=float) + self.offset) * self.to_si

    def si_to_volts(self, value: ArrayLike) -> NDArray[np.float64]:
        return (np.asarray(value, dtype=float) / self.to_si - self.offset) / self.gain


POTENTIOMETER_CALIBRATION = LinearCalibration(68.1027, -109.0188, "deg", math.pi / 180.0)
STRAIN_GAUGE_CALIBRATION = LinearCalibration(7.506, 0.0, "mm", 1e-3)


@dataclass(frozen=True)
class Sensor:
    """Calibration + voltage noise + ADC.

    Parameters
    ----------
    calibration : LinearCalibration
        Voltage-to-physical map of the channel.
    adc : ADC
        Converter (16 bit, +-10 V by default).
    noise_std : float
        Standard deviation of white Gaussian noise on the voltage [V].
    name : str
        Channel name for logs.
    """

    calibration: LinearCalibration
    adc: ADC = field(default_factory=ADC)
    noise_std: float = 0.0
    name: str = "sensor"

    def __post_init__(self) -> None:
        real_scalar("noise_std", self.noise_std, nonnegative=True)

    @property
    def resolution(self) -> float:
        """One ADC step in SI units (rad or m)."""
        return abs(self.calibration.gain) * self.adc.lsb * self.calibration.to_si

    def measure(self, value: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Measured value (SI) of the true ``value`` (SI): noise, quantisation, calibration back.

        ``rng`` is required when ``noise_std > 0`` (randomness is always seeded by the caller).
        """
        v = self.calibration.si_to_volts(value)
        if self.noise_std > 0:
            if rng is None:
                raise ValidationError("rng", "a numpy Generator is required when noise_std > 0")
            v = v + rng.normal(0.0, self.noise_std, size=np.shape(v))
        return self.calibration.volts_to_si(self.adc.quantize(v))


def potentiometer(noise_std: float = 0.0, adc: ADC | None = None) -> Sensor:
    """The hub potentiometer (theta [rad])."""
    return Sensor(POTENTIOMETER_CALIBRATION, adc or ADC(), noise_std, "theta")


def strain_gauge(noise_std: float = 0.0, adc: ADC | None = None) -> Sensor:
    """The strain-gauge bridge calibrated to tip deflection (w [m])."""
    return Sensor(STRAIN_GAUGE_CALIBRATION, adc or ADC(), noise_std, "w_tip")
