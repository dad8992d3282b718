"""The independent arm's experiments: 200 Hz PD loops with a chirp dither, its own sensors, rig-log files.

Sensors: the potentiometer (``theta[deg] = 68.1027 V - 109.0188``) and the strain-gauge bridge
(``w[mm] = 7.506 V``) read by a 16-bit converter over +-10 V; the voltage noise is white plus a
coloured part, ``n_k = e_k + c_k``: first-order autoregressive, ``c_k = phi c_{k-1} + sqrt(1 - phi^2) q_k``,
or a second-order low-pass (``lowpass2``: two equal real poles at ``phi``, scaled to the same variance), with
the hub angle's and the gauge's levels set apart, plus an optional mains pickup ``A sin(2 pi f t + phase)`` on
each channel (random phase). The controller is the thesis's PD law (5.2) (the thesis's fast gains, in SI units) on the measured hub angle, with a filtered
backward-difference derivative, plus a linear chirp added to the command.

Shapes (training and held-out experiments differ):

* ``pd_steps_up`` (training): two reference steps, chirp 0.5 -> 30 Hz;
* ``pd_steps_large`` (training): larger steps, chirp 30 -> 0.5 Hz at a larger amplitude;
* ``pd_hold_a`` / ``pd_hold_b`` (held out): one step then a hold, chirp 1 -> 25 Hz / 20 -> 1 Hz.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.independent_arm.physics import GaugeNonlinearity, Truth, simulate_truth
from plants.flexible_arm.logs import RigLog, write_log

__all__ = ["SensorConfig", "PDConfig", "INDEPENDENT_SHAPES", "make_independent_log", "write_independent_log"]

INDEPENDENT_SHAPES = ("pd_steps_up", "pd_steps_large", "pd_hold_a", "pd_hold_b")


@dataclass(frozen=True)
class SensorConfig:
    """Sensor noise [V] (white and coloured parts; ``coloured_gauge_V`` the gauge's coloured part, ``None``:
    ``coloured_V``), the coloured part's pole and order (1: AR(1); 2: a second-order low-pass of two poles at
    ``phi``), mains pickup [V] at ``mains_hz`` on both channels, the converter."""

    white_V: float = 2e-3
    coloured_V: float = 0.6e-3
    phi: float = 0.7
    order: int = 1
    coloured_gauge_V: float | None = None
    mains_V: float = 0.0
    mains_hz: float = 50.0
    bits: int = 16
    v_range: float = 10.0
    pot_deg_per_V: float = 68.1027
    pot_offset_deg: float = -109.0188
    gauge_mm_per_V: float = 7.506


@dataclass(frozen=True)
class PDConfig:
    """PD gains [N m/rad, N m s/rad], weight of the first-order filter of the backward-difference
    derivative (0.3: about 11 Hz at 200 Hz; a lighter filter feeds the potentiometer noise through the
    derivative gain into the torque, and the arm's response to it above its first mode is broadband
    content the model-free noise floor cannot tell from sensor noise; a heavier one, or two stages,
    destabilises the first flexural mode), sample time [s], log length [s], Runge-Kutta sub-steps per
    sample."""

    Kp: float = 0.05
    Kd: float = 0.03
    d_filter: float = 0.3
    Ts: float = 0.005
    duration_s: float = 5.0
    substeps: int = 10


class _Sensors:
    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, gauge: GaugeNonlinearity | None = None,
                 Ts: float = 0.005) -> None:
        if cfg.order not in (1, 2) or not abs(cfg.phi) < 1:
            raise ValueError(f"order/phi: expected order 1 or 2 and |phi| < 1, got {cfg.order}, {cfg.phi}")
        self.cfg, self.rng, self.gauge, self.Ts = cfg, rng, gauge, Ts
        self.c = np.zeros(2)
        self.c1 = np.zeros((2, 2))  # the two stages of the second-order low-pass
        self.k = 0
        self.lsb = 2.0 * cfg.v_range / 2 ** cfg.bits
        # unit variance of the second-order low-pass (two equal poles phi): its impulse response is
        # (k + 1) phi^k, whose squares sum to (1 + phi^2) / (1 - phi^2)^3
        self.g2 = math.sqrt((1.0 - cfg.phi ** 2) ** 3 / (1.0 + cfg.phi ** 2))
        self.mains_phase = rng.uniform(0.0, 2.0 * math.pi, 2) if cfg.mains_V else np.zeros(2)
        cg = cfg.coloured_V if cfg.coloured_gauge_V is None else cfg.coloured_gauge_V
        self.coloured = np.array([cfg.coloured_V, cg])

    def _coloured(self) -> np.ndarray:
        c = self.cfg
        q = self.rng.standard_normal(2)
        if c.order == 1:
            self.c = c.phi * self.c + math.sqrt(1.0 - c.phi ** 2) * q
            return self.c
        self.c1[0] = c.phi * self.c1[0] + self.g2 * q
        self.c1[1] = c.phi * self.c1[1] + self.c1[0]
        return self.c1[1]

    def _adc(self, v: float) -> float:
        code = min(max(round((v + self.cfg.v_range) / self.lsb), 0), 2 ** self.cfg.bits - 1)
        return code * self.lsb - self.cfg.v_range

    def __call__(self, theta: float, w: float) -> tuple[float, float]:
        c = self.cfg
        noise = self.coloured * self._coloured() + c.white_V * self.rng.standard_normal(2)
        if c.mains_V:
            noise = noise + c.mains_V * np.sin(2.0 * math.pi * c.mains_hz * self.k * self.Ts + self.mains_phase)
        self.k += 1
        v_th = (math.degrees(theta) - c.pot_offset_deg) / c.pot_deg_per_V + noise[0]
        v_w = 1e3 * w / c.gauge_mm_per_V
        if self.gauge is not None:
            v_w = self.gauge.volts(v_w)
        v_w += noise[1]
        th = math.radians(c.pot_deg_per_V * self._adc(v_th) + c.pot_offset_deg)
        return th, 1e-3 * c.gauge_mm_per_V * self._adc(v_w)


def _schedule(shape: str, rng: np.random.Generator, T: float) -> tuple[Any, Any]:
    """Reference ``r(t)`` [rad] and dither ``d(t)`` [N m] of one shape (random draws from ``rng``)."""
    sgn = 1.0 if rng.random() < 0.5 else -1.0
    if shape in ("pd_steps_up", "pd_steps_large"):
        big = shape == "pd_steps_large"
        r1 = sgn * math.radians(rng.uniform(25, 40) if big else rng.uniform(10, 20))
        r2 = r1 - sgn * math.radians(rng.uniform(35, 55) if big else rng.uniform(15, 25))
        ts = rng.uniform(2.2, 2.8)
        a = rng.uniform(0.012, 0.018) if big else rng.uniform(0.006, 0.01)
        f0, f1 = (30.0, 0.5) if big else (0.5, 30.0)

        def ref(t: float) -> float:
            return 0.0 if t < 0.2 else (r1 if t < ts else r2)
    elif shape in ("pd_hold_a", "pd_hold_b"):
        r1 = sgn * math.radians(rng.uniform(15, 30))
        ts = rng.uniform(0.3, 0.6)
        a = rng.uniform(0.008, 0.014)
        f0, f1 = (1.0, 25.0) if shape == "pd_hold_a" else (20.0, 1.0)

        def ref(t: float) -> float:
            return 0.0 if t < ts else r1
    else:
        raise ValueError(f"shape: expected one of {INDEPENDENT_SHAPES}, got {shape!r}")

    def dither(t: float) -> float:
        return a * math.sin(2.0 * math.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / T))

    return ref, dither


def make_independent_log(shape: str, truth: Truth, seed: int, pd: PDConfig = PDConfig(),
                         sensors: SensorConfig = SensorConfig()) -> RigLog:
    """One experiment on the independent arm, as a rig log (SI units; sidecar: shape, seed, truth).

    Parameters
    ----------
    shape : one of :data:`INDEPENDENT_SHAPES`
    truth : Truth
    seed : int
        Seeds the schedule draws and the sensor noise.
    pd : PDConfig
    sensors : SensorConfig
    """
    rng = np.random.default_rng(seed)
    K = int(round(pd.duration_s / pd.Ts))
    ref, dither = _schedule(shape, rng, pd.duration_s)
    meas = _Sensors(sensors, rng, truth.gauge, pd.Ts)
    state = {"y": None, "v1": 0.0, "v": 0.0}
    refs = np.array([ref(k * pd.Ts) for k in range(K)])

    def pd_law(k: int, th: float, w: float) -> float:
        y0 = state["y"]
        if y0 is not None:
            state["v"] = (1 - pd.d_filter) * state["v"] + pd.d_filter * (th - y0) / pd.Ts
        state["y"] = th
        return pd.Kp * (refs[k] - th) - pd.Kd * state["v"] + dither(k * pd.Ts)

    u, th, w = simulate_truth(truth, pd.Ts, K, pd_law, meas, pd.substeps)
    t = np.arange(K) * pd.Ts
    return RigLog(t, u, th, w, refs, {"Ts": pd.Ts, "shape": shape, "seed": seed, "generator": "independent",
                                      "controller": f"PD Kp={pd.Kp} Kd={pd.Kd} + chirp", "truth": truth.describe(),
                                      "sensors": asdict(sensors)})


def write_independent_log(path: str | Path, log: RigLog) -> Path:
    """Write ``log`` in the interchange format (CSV + JSON sidecar) through the format's public writer."""
    return write_log(path, log)
