"""The independent arm's experiments: PD loops (or open-loop torque sequences) with a dither, its own sensors,
rig-log files.

Sensors: the potentiometer (``theta[deg] = 68.1027 V - 109.0188``) and the strain-gauge bridge
(``w[mm] = 7.506 V``) read by a 16-bit converter over +-10 V; the voltage noise is white plus a
coloured part, ``n_k = e_k + c_k``: first-order autoregressive, ``c_k = phi c_{k-1} + sqrt(1 - phi^2) q_k``,
or a second-order low-pass (``lowpass2``: two equal real poles at ``phi``, scaled to the same variance), with
the hub angle's and the gauge's levels set apart, plus an optional mains pickup ``A sin(2 pi f t + phase)`` on
each channel (random phase). In place of the potentiometer the hub angle may be read by an incremental encoder
(``encoder_counts`` counts per revolution: the reading is the count, no analog noise). The truth's sensor effects
(zero offsets, the gauge amplifier's bandwidth, its nonlinearity) act on the voltages before the converter.

The controller is the thesis's PD law (5.2) (the thesis's fast gains, in SI units) on the measured hub angle,
with a filtered backward-difference derivative (or, ``Excitation.controller``, that law plus a clamped integral
of the hub error, or plus strain-rate feedback of the gauge: :data:`CONTROLLERS`), plus a dither added to the command (:class:`Excitation`): a
linear chirp (the default), a random-phase multisine over the chirp's band, a random telegraph signal, or none
(the reference steps only). Open loop (``Excitation.open_loop``) there is no feedback: each reference step is
made by a torque doublet sized for the nominal rigid inertia, plus the dither (its band raised to 2 Hz, so
that it does not walk the free hub away). Any sample rate: :func:`pd_at_rate` keeps the derivative filter's
time constant and the integration sub-step of the 200 Hz default.

Shapes (training and held-out experiments differ):

* ``pd_steps_up`` (training): two reference steps, chirp 0.5 -> 30 Hz;
* ``pd_steps_large`` (training): larger steps, chirp 30 -> 0.5 Hz at a larger amplitude;
* ``pd_hold_a`` / ``pd_hold_b`` (held out): one step then a hold, chirp 1 -> 25 Hz / 20 -> 1 Hz.

(The other dithers use each shape's band and amplitude.)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from experiments.independent_arm.beam import ArmConstants
from experiments.independent_arm.physics import GaugeLag, GaugeNonlinearity, SensorOffset, Truth, simulate_truth
from plants.flexible_arm.logs import RigLog, write_log

__all__ = ["SensorConfig", "PDConfig", "Excitation", "DITHERS", "CONTROLLERS", "INDEPENDENT_SHAPES", "pd_at_rate", "make_independent_log",
           "write_independent_log"]

INDEPENDENT_SHAPES = ("pd_steps_up", "pd_steps_large", "pd_hold_a", "pd_hold_b")
#: Dithers added to the command: a linear chirp, a random-phase multisine, a random telegraph signal, none.
DITHERS = ("chirp", "multisine", "telegraph", "none")
#: Closed-loop laws on the measured signals: the PD law (5.2); PD plus a clamped integral of the hub error; PD plus
#: strain-rate feedback (the gauge's filtered backward difference, damping the first flexural mode).
CONTROLLERS = ("pd", "pid", "pd_tip")
#: The integral gain [N m/(rad s)] (integral time Kp / Ki = 5 s, slower than the PD loop's slow pole, Kp / Kd = 1.7 /s) and the integral torque's clamp [N m]; the
#: strain-rate gain [N m s/m] (the tip's deflection rate fed back through the same derivative filter, adding to the
#: command: with the gauge's sign it damps the first mode, the tip's rms deflection on a chirp-dithered hold 1.9 ->
#: 1.6 mm; five times more feeds the gauge noise through and excites the mode instead, 4.1 mm).
PID_KI = 0.01
PID_CLAMP = 0.03
TIP_RATE_GAIN = 0.2
#: Multisine lines; telegraph switching rate [1/s] (mean dwell 50 ms: a Lorentzian spectrum, corner 6.4 Hz).
MULTISINE_LINES = 12
TELEGRAPH_RATE = 20.0
#: Open loop: each doublet's half [s] (four flexural periods: little residual vibration), the steps' scale
#: against the closed loop's (the largest, 0.8 rad, then takes 0.12 N m), the dither's lowest frequency [Hz].
DOUBLET_HALF_S = 0.6
OPEN_LOOP_STEP_SCALE = 0.5
OPEN_LOOP_MIN_HZ = 2.0


@dataclass(frozen=True)
class SensorConfig:
    """Sensor noise [V] (white and coloured parts; ``coloured_gauge_V`` the gauge's coloured part, ``None``:
    ``coloured_V``), the coloured part's pole and order (1: AR(1); 2: a second-order low-pass of two poles at
    ``phi``), mains pickup [V] at ``mains_hz`` on both channels, the converter; ``encoder_counts`` > 0: the hub
    angle read by an incremental encoder of that many counts per revolution instead of the potentiometer."""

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
    encoder_counts: int = 0


@dataclass(frozen=True)
class Excitation:
    """What drives an experiment: the dither (:data:`DITHERS`), whether the loop is closed and by which law
    (:data:`CONTROLLERS`)."""

    dither: str = "chirp"
    open_loop: bool = False
    controller: str = "pd"

    def __post_init__(self) -> None:
        if self.dither not in DITHERS:
            raise ValueError(f"dither: expected one of {DITHERS}, got {self.dither!r}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller: expected one of {CONTROLLERS}, got {self.controller!r}")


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


def pd_at_rate(rate_hz: float, duration_s: float, substep_s: float) -> PDConfig:
    """The PD loop at ``rate_hz`` [Hz] with the 200 Hz default's derivative-filter time constant (its pole
    ``1 - d_filter`` = 0.7 per 5 ms: 14 ms) and integration sub-steps of about ``substep_s`` [s]."""
    if not 10.0 <= rate_hz <= 10000.0:
        raise ValueError(f"rate_hz: expected a sample rate between 10 and 10000 Hz, got {rate_hz}")
    base = PDConfig()
    Ts = 1.0 / rate_hz
    d_filter = base.d_filter if Ts == base.Ts else 1.0 - (1.0 - base.d_filter) ** (Ts / base.Ts)
    return PDConfig(d_filter=d_filter, Ts=Ts, duration_s=duration_s, substeps=max(1, int(round(Ts / substep_s))))


class _Sensors:
    def __init__(self, cfg: SensorConfig, rng: np.random.Generator, gauge: GaugeNonlinearity | None = None,
                 Ts: float = 0.005, offset: SensorOffset | None = None, lag: GaugeLag | None = None) -> None:
        if cfg.order not in (1, 2) or not abs(cfg.phi) < 1:
            raise ValueError(f"order/phi: expected order 1 or 2 and |phi| < 1, got {cfg.order}, {cfg.phi}")
        if cfg.encoder_counts < 0:
            raise ValueError(f"encoder_counts: expected 0 (potentiometer) or a count per revolution, got {cfg.encoder_counts}")
        self.cfg, self.rng, self.gauge, self.Ts = cfg, rng, gauge, Ts
        self.offset = offset if offset is not None else SensorOffset()
        # the amplifier's low-pass, exact for a bridge voltage linear between samples:
        # y_k = a y_{k-1} + (1 - a) x_{k-1} + (x_k - x_{k-1}) (1 - tau (1 - a) / Ts), a = exp(-Ts / tau)
        self.lag_a: float | None = None
        self.lag_c = 0.0
        if lag is not None:
            wc_Ts = 2.0 * math.pi * lag.corner_hz * Ts
            self.lag_a = math.exp(-wc_Ts)
            self.lag_c = 1.0 - (1.0 - self.lag_a) / wc_Ts
        self.lag_state: tuple[float, float] | None = None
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
        v_th = (math.degrees(theta) - c.pot_offset_deg) / c.pot_deg_per_V + noise[0] + self.offset.pot_V
        v_w = self._lag(1e3 * w / c.gauge_mm_per_V + self.offset.gauge_V)
        if self.gauge is not None:
            v_w = self.gauge.volts(v_w)
        v_w += noise[1]
        if c.encoder_counts:
            step = 2.0 * math.pi / c.encoder_counts
            th = step * round(theta / step)
        else:
            th = math.radians(c.pot_deg_per_V * self._adc(v_th) + c.pot_offset_deg)
        return th, 1e-3 * c.gauge_mm_per_V * self._adc(v_w)

    def _lag(self, x: float) -> float:
        """The gauge amplifier's output [V] for the bridge voltage ``x`` [V] at this sample (at rest before the first)."""
        if self.lag_a is None:
            return x
        y0, x0 = self.lag_state if self.lag_state is not None else (x, x)
        y = self.lag_a * y0 + (1.0 - self.lag_a) * x0 + (x - x0) * self.lag_c
        self.lag_state = (y, x)
        return y


def _schedule(shape: str, rng: np.random.Generator) -> tuple[list[tuple[float, float]], float, float, float]:
    """The reference steps ``[(t, r)]`` [s, rad] of one shape and its dither's amplitude [N m] and band
    ``f0 -> f1`` [Hz] (random draws from ``rng``)."""
    sgn = 1.0 if rng.random() < 0.5 else -1.0
    if shape in ("pd_steps_up", "pd_steps_large"):
        big = shape == "pd_steps_large"
        r1 = sgn * math.radians(rng.uniform(25, 40) if big else rng.uniform(10, 20))
        r2 = r1 - sgn * math.radians(rng.uniform(35, 55) if big else rng.uniform(15, 25))
        ts = rng.uniform(2.2, 2.8)
        a = rng.uniform(0.012, 0.018) if big else rng.uniform(0.006, 0.01)
        f0, f1 = (30.0, 0.5) if big else (0.5, 30.0)
        return [(0.2, r1), (ts, r2)], a, f0, f1
    if shape in ("pd_hold_a", "pd_hold_b"):
        r1 = sgn * math.radians(rng.uniform(15, 30))
        ts = rng.uniform(0.3, 0.6)
        a = rng.uniform(0.008, 0.014)
        f0, f1 = (1.0, 25.0) if shape == "pd_hold_a" else (20.0, 1.0)
        return [(ts, r1)], a, f0, f1
    raise ValueError(f"shape: expected one of {INDEPENDENT_SHAPES}, got {shape!r}")


def _reference(steps: list[tuple[float, float]], t: float) -> float:
    """The reference [rad] at ``t`` [s]: the last step's level at or before ``t`` (0 before the first)."""
    r = 0.0
    for t0, level in steps:
        if t >= t0:
            r = level
    return r


def _dither(exc: Excitation, a: float, f0: float, f1: float, T: float, rng: np.random.Generator) -> Callable[[float], float]:
    """The dither ``d(t)`` [N m] of amplitude ``a`` over the band ``f0 -> f1`` (the chirp's; the multisine and the
    telegraph at the chirp's rms ``a / sqrt 2``); ``rng`` draws the multisine's phases and the telegraph's switches."""
    if exc.open_loop:
        f0, f1 = max(f0, OPEN_LOOP_MIN_HZ), max(f1, OPEN_LOOP_MIN_HZ)
    if exc.dither == "chirp":
        return lambda t: a * math.sin(2.0 * math.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / T))
    if exc.dither == "multisine":
        freqs = np.geomspace(min(f0, f1), max(f0, f1), MULTISINE_LINES)
        phases = rng.uniform(0.0, 2.0 * math.pi, MULTISINE_LINES)
        amp = a / math.sqrt(MULTISINE_LINES)
        return lambda t: float(amp * np.sum(np.sin(2.0 * math.pi * freqs * t + phases)))
    if exc.dither == "telegraph":
        switches = np.cumsum(rng.exponential(1.0 / TELEGRAPH_RATE, int(3 * TELEGRAPH_RATE * T) + 10))
        level = a / math.sqrt(2.0) * (1.0 if rng.random() < 0.5 else -1.0)
        return lambda t: level * (-1.0) ** int(np.searchsorted(switches, t, side="right"))
    return lambda t: 0.0


def _doublets(steps: list[tuple[float, float]]) -> Callable[[float], float]:
    """Open-loop torque [N m] making each reference step by a smooth doublet
    (``+A sin^2(pi s / T)`` for ``T``, then its negative) that moves the nominal rigid arm
    (:attr:`.beam.ArmConstants.J_total`) by the step: ``A T^2 / (2 J) = step``."""
    J = ArmConstants().J_total
    T = DOUBLET_HALF_S
    pulses = []
    prev = 0.0
    for t0, r in steps:
        pulses.append((t0, 2.0 * (r - prev) * J / T ** 2))
        prev = r

    def torque(t: float) -> float:
        for t0, A in pulses:
            if t0 <= t < t0 + 2.0 * T:
                return (A if t < t0 + T else -A) * math.sin(math.pi * (t - t0) / T) ** 2
        return 0.0

    return torque


def _feedback(pd: PDConfig, controller: str) -> Callable[[float, float, float], float]:
    """The closed-loop law ``(r, theta, w) -> u`` [rad, rad, m -> N m] on the measured signals (stateful: one call
    per sample): the PD law with the filtered backward-difference derivative; ``pid`` adds ``Ki`` times the
    integral of the hub error (rectangle rule, the integral torque clamped at +-:data:`PID_CLAMP`); ``pd_tip``
    adds :data:`TIP_RATE_GAIN` times the gauge's deflection rate through the same filter."""
    st = {"y": math.nan, "v": 0.0, "w": math.nan, "wv": 0.0, "i": 0.0}

    def law(r: float, th: float, w: float) -> float:
        if not math.isnan(st["y"]):
            st["v"] = (1 - pd.d_filter) * st["v"] + pd.d_filter * (th - st["y"]) / pd.Ts
            st["wv"] = (1 - pd.d_filter) * st["wv"] + pd.d_filter * (w - st["w"]) / pd.Ts
        st["y"], st["w"] = th, w
        u = pd.Kp * (r - th) - pd.Kd * st["v"]
        if controller == "pid":
            st["i"] = min(max(st["i"] + PID_KI * (r - th) * pd.Ts, -PID_CLAMP), PID_CLAMP)
            u += st["i"]
        elif controller == "pd_tip":
            u += TIP_RATE_GAIN * st["wv"]
        return u

    return law


def _law_name(pd: PDConfig, controller: str) -> str:
    """The sidecar's description of the law."""
    name = f"PD Kp={pd.Kp} Kd={pd.Kd}"
    if controller == "pid":
        return f"PID Kp={pd.Kp} Ki={PID_KI} (clamp {PID_CLAMP} N m) Kd={pd.Kd}"
    if controller == "pd_tip":
        return f"{name}, strain-rate feedback {TIP_RATE_GAIN} N m s/m"
    return name


def make_independent_log(shape: str, truth: Truth, seed: int, pd: PDConfig = PDConfig(),
                         sensors: SensorConfig = SensorConfig(), excitation: Excitation = Excitation(),
                         labels: Sequence[str] = ()) -> RigLog:
    """One experiment on the independent arm, as a rig log (SI units; sidecar: shape, seed, truth, excitation).

    Parameters
    ----------
    shape : one of :data:`INDEPENDENT_SHAPES`
    truth : Truth
    seed : int
        Seeds the schedule draws and the sensor noise (and, apart, the multisine's and the telegraph's draws).
    pd : PDConfig
        The loop's rate (``Ts``), length and gains (:func:`pd_at_rate` for other rates).
    sensors : SensorConfig
    excitation : Excitation
    labels : sequence of str
        The benchmark's names of the effects in ``truth`` (recorded in the sidecar as ``effects``).
    """
    rng = np.random.default_rng(seed)
    K = int(round(pd.duration_s / pd.Ts))
    steps, a, f0, f1 = _schedule(shape, rng)
    dither = _dither(excitation, a, f0, f1, pd.duration_s, np.random.default_rng([seed, 24]))
    meas = _Sensors(sensors, rng, truth.gauge, pd.Ts, truth.offset, truth.gauge_lag)
    refs = np.array([_reference(steps, k * pd.Ts) for k in range(K)])
    law = _feedback(pd, excitation.controller)

    def pd_law(k: int, th: float, w: float) -> float:
        return law(refs[k], th, w) + dither(k * pd.Ts)

    if excitation.open_loop:
        steps = [(t0, OPEN_LOOP_STEP_SCALE * r) for t0, r in steps]
        refs = np.array([_reference(steps, k * pd.Ts) for k in range(K)])
        ff = _doublets(steps)
        u, th, w = simulate_truth(truth, pd.Ts, K, lambda k, th, w: ff(k * pd.Ts) + dither(k * pd.Ts), meas, pd.substeps)
        controller = f"open loop: torque doublets + {excitation.dither}"
    else:
        u, th, w = simulate_truth(truth, pd.Ts, K, pd_law, meas, pd.substeps)
        controller = f"{_law_name(pd, excitation.controller)} + {excitation.dither}"
    t = np.arange(K) * pd.Ts
    meta = {"Ts": pd.Ts, "shape": shape, "seed": seed, "generator": "independent", "controller": controller,
            "truth": truth.describe(), "sensors": asdict(sensors)}
    if excitation != Excitation() or labels:
        meta.update(excitation=asdict(excitation), effects=list(labels))
    return RigLog(t, u, th, w, refs, meta)


def write_independent_log(path: str | Path, log: RigLog) -> Path:
    """Write ``log`` in the interchange format (CSV + JSON sidecar) through the format's public writer."""
    return write_log(path, log)
