"""Sensor calibrations, 16-bit quantisation and noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from plants.flexible_arm.sensors import ADC, POTENTIOMETER_CALIBRATION, potentiometer, strain_gauge
from smpc.errors import ValidationError


def test_calibrations_match_reference() -> None:
    """theta[deg] = 68.1027 V - 109.0188 (2.3.1); w[mm] = 7.506 V (4.4)."""
    assert math.degrees(float(POTENTIOMETER_CALIBRATION.volts_to_si(2.0))) == pytest.approx(68.1027 * 2 - 109.0188)
    assert float(strain_gauge().calibration.volts_to_si(1.0)) == pytest.approx(7.506e-3)
    th = np.linspace(-1, 1, 5)
    np.testing.assert_allclose(POTENTIOMETER_CALIBRATION.volts_to_si(POTENTIOMETER_CALIBRATION.si_to_volts(th)), th)


def test_quantisation_error_is_at_most_half_a_step(rng: np.random.Generator) -> None:
    adc = ADC()
    assert adc.lsb == pytest.approx(20 / 65536)
    v = rng.uniform(-9.9, 9.9, 10_000)
    err = adc.quantize(v) - v
    assert np.max(np.abs(err)) <= adc.lsb / 2 + 1e-12
    # clipping at the rails
    assert adc.quantize(50.0) == pytest.approx(10 - adc.lsb)
    assert adc.quantize(-50.0) == pytest.approx(-10)


def test_sensor_resolution() -> None:
    """Strain gauge: 7.506 mm/V * 20 V / 2^16 = 2.29 um per step; potentiometer 0.0208 deg."""
    assert strain_gauge().resolution == pytest.approx(7.506e-3 * 20 / 65536)
    assert math.degrees(potentiometer().resolution) == pytest.approx(68.1027 * 20 / 65536)


def test_noise_level_is_the_configured_one(rng: np.random.Generator) -> None:
    """Sample std of the measurement error matches noise_std * gain (chi-square 99.9 % interval)."""
    sg = strain_gauge(noise_std=0.01)
    n = 20_000
    err = sg.measure(np.full(n, 0.01), rng) - 0.01
    s2 = np.var(err, ddof=1)
    sigma2 = (0.01 * 7.506e-3) ** 2 + sg.resolution**2 / 12  # noise plus uniform quantisation error
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], n - 1) / (n - 1) * sigma2
    assert lo < s2 < hi


def test_noise_needs_a_generator() -> None:
    with pytest.raises(ValidationError, match="^rng"):
        strain_gauge(noise_std=0.01).measure(0.0)
    with pytest.raises(ValidationError, match="^v_max"):
        ADC(16, 1.0, -1.0)
