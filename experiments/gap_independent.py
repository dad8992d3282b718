"""The gap benchmark on logs the library did not generate (``smpc gap benchmark --generator independent``).

The logs come from :mod:`experiments.independent_arm` (its own modal model, integrator, sensors and effect
forms, a 200 Hz PD loop with a chirp dither), are written as rig-log CSV + JSON files, read back through
:func:`plants.flexible_arm.logs.read_log` and diagnosed with the whole candidate library. Training: the
``pd_steps_up`` and ``pd_steps_large`` experiments; held out: ``pd_hold_a`` and ``pd_hold_b``.

Cases (the default set, :func:`independent_cases`): eight effects at two magnitudes and three seeds each
(:data:`DEFAULT_EFFECTS` of :data:`INDEPENDENT_MAGNITUDES`), LuGre friction at three seeds (:data:`INDEPENDENT_FORMS`),
no-effect logs, no-effect logs with other sensor noise (:data:`DEFAULT_NOISE_FORMS`), and logs with cogging torque,
an effect outside the library (the right verdict is ``unexplained``). The extended set (:func:`extended_cases`,
``smpc gap benchmark --generator independent --set extended``) adds other sample rates and excitations, every
noise form, pairs of effects, the angle sensor on either side of a backlash and a second effect outside the
library (:mod:`experiments.gap_independent_extended`).
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from experiments.independent_arm.experiments import (
    Excitation,
    PDConfig,
    SensorConfig,
    make_independent_log,
    pd_at_rate,
    write_independent_log,
)
from experiments.independent_arm.physics import (
    Cogging,
    CompliantBacklash,
    GaugeLag,
    GaugeNonlinearity,
    LuGreFriction,
    SensorOffset,
    Softening,
    StribeckFriction,
    Truth,
)

__all__ = ["INDEPENDENT_MAGNITUDES", "INDEPENDENT_FORMS", "NOISE_FORMS", "OUTSIDE_LIBRARY", "independent_truth", "independent_logs",
           "TRAIN_SHAPES", "TEST_SHAPES", "DEFAULT_EFFECTS", "DEFAULT_NOISE_FORMS", "DEFAULT_OUTSIDE", "log_settings",
           "effect_ids"]

TRAIN_SHAPES = ("pd_steps_up", "pd_steps_large")
TEST_SHAPES = ("pd_hold_a", "pd_hold_b")
#: Log lengths [s] (200 Hz): 14 s of data per case.
DURATIONS_S = {"pd_steps_up": 4.0, "pd_steps_large": 4.0, "pd_hold_a": 3.0, "pd_hold_b": 3.0}
#: Runge-Kutta sub-steps per 5 ms sample (h = 62.5 us). The simulator's regularised friction
#: ``Fs tanh(v / v_eps)`` is stiff near rest: its slope ``Fs / v_eps`` on the arm's inertia gives an eigenvalue
#: of up to ``0.045 / (2e-3 * 5.8e-4) = 3.9e4 /s``, and classical RK4 is stable only for ``h |lambda| < 2.8``:
#: at the simulator's default 10 sub-steps (``h |lambda| = 19``) the hub chatters numerically near rest, and
#: the friction logs differed from a converged integration by up to 1.5 deg and 4 mm (measured: 10 vs 80
#: sub-steps), hundreds of noise levels, which no physical model can reproduce. At 80 the friction logs agree
#: with 160 sub-steps to a pot LSB and 0.02 mm rms (the noise: 0.13 deg, 0.016-0.028 mm); the backlash logs
#: stay sensitive to the step at every resolution (a rattling shaft is a chaotic impact oscillator), which the
#: benchmark keeps as the physics it is (tests/experiments/test_gap_independent.py).
SUBSTEPS = 80
#: The integration sub-step [s] at every sample rate (80 per 5 ms sample).
SUBSTEP_S = 0.005 / SUBSTEPS

#: Two magnitudes per effect, in the independent simulator's own forms (see its physics module).
INDEPENDENT_MAGNITUDES: Mapping[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "friction": ({"Fc": 0.01, "Fs": 0.03, "vs": 0.05, "b": 0.002}, {"Fc": 0.02, "Fs": 0.045, "vs": 0.02, "b": 0.005}),
    "backlash": ({"half_gap": math.radians(0.3), "J_m": 1.5e-4, "k_c": 30.0, "zeta_c": 0.3},
                 {"half_gap": math.radians(0.8), "J_m": 3e-4, "k_c": 60.0, "zeta_c": 0.2}),
    "time_delay": ({"delay": 0.0035}, {"delay": 0.0085}),
    "torque_gain": ({"gain": 0.88}, {"gain": 1.12}),
    "stiffness_softening": ({"law": "duffing", "a": 0.3, "w_s": 0.02}, {"law": "exponential", "a": 0.4, "w_s": 0.012}),
    "payload_mismatch": ({"delta_mass": 0.02}, {"delta_mass": 0.05}),
    "second_mode": ({"xi2": 0.034}, {"xi2": 0.012}),
    # a bridge 4 % more sensitive on one side (from 20 mm on); the gauge amplifier saturating softly at 50 mm
    # (6.66 V) about its 2 V bias, calibrated at rest
    "sensor_nonlinearity": ({"law": "asymmetric", "kappa": 0.04, "v_k": 2.66}, {"law": "biased", "v_c": 6.66, "v_b": 2.0}),
    # the potentiometer's wiper 7.3 mV off (0.5 deg) and the gauge bridge 67 mV out of balance (0.5 mm); the bridge
    # alone 0.2 V out of balance (-1.5 mm) (the extended set only)
    "sensor_offset": ({"pot_V": 7.3e-3, "gauge_V": 0.067}, {"pot_V": 0.0, "gauge_V": -0.2}),
}
#: The effects of the default set (the ones it had before the extended set; it stays as it was).
DEFAULT_EFFECTS = ("friction", "backlash", "time_delay", "torque_gain", "stiffness_softening", "payload_mismatch",
                   "second_mode", "sensor_nonlinearity")

#: Further forms of an effect beside its two magnitudes, cases ``ind:<effect>/<form>/s<k>`` (seeds 8100 + k):
#: LuGre's dynamic friction with the m1 Stribeck curve and bristles of 20 N m/rad (pre-sliding 0.13 deg at
#: breakaway) and 0.05 N m s/rad (a damping ratio of 0.03 on the arm's inertia): at rest the hub is held
#: elastically, as by a spring, which the candidate's rigid stick cannot do.
INDEPENDENT_FORMS: Mapping[str, Mapping[str, dict[str, Any]]] = {
    "friction": {"lugre": {"Fc": 0.02, "Fs": 0.045, "vs": 0.02, "b": 0.005, "sigma0": 20.0, "sigma1": 0.05}},
}

#: No-effect logs with other sensor noise (cases ``ind:none/<name>/s<k>``, seeds 9600 + k; right verdict ``none``,
#: for mains pickup ``none`` or ``unexplained``): the hub angle's noise dominated by a low-pass coloured part
#: (6 mV beside the 2 mV white: nine tenths of its variance; AR(1) coefficients 0.3-0.9 at 200 Hz, corners 36 to
#: 3.4 Hz; a second-order low-pass of two poles at 0.8), as behind a filtered potentiometer amplifier, the gauge's
#: as by default; mains hum at 50 Hz of 1.5 mV on both channels (the white noise's 2 mV is the broadband level).
#: The extended set's further forms: both channels AR(1) at 0.7 (4 mV coloured beside 2 mV white: 0.8 of the
#: variance; the gauge's 0.03 mm of coloured noise), the hub angle read by an encoder of 4096 counts per revolution
#: (1.53 mrad steps, no analog noise: at rest the reading does not move), a 12-bit converter (4.9 mV steps beside
#: the 2 mV white noise: 0.33 deg and 37 um), mains hum at 60 Hz.
NOISE_FORMS: Mapping[str, dict[str, Any]] = {
    **{f"ar{int(round(10 * phi))}": {"coloured_V": 6e-3, "phi": phi, "coloured_gauge_V": 0.6e-3}
       for phi in (0.3, 0.6, 0.9)},
    "lowpass2": {"coloured_V": 6e-3, "phi": 0.8, "order": 2, "coloured_gauge_V": 0.6e-3},
    "mains": {"mains_V": 1.5e-3, "mains_hz": 50.0},
    "ar7_both": {"coloured_V": 4e-3, "phi": 0.7},
    "encoder": {"encoder_counts": 4096},
    "adc12": {"bits": 12},
    "mains60": {"mains_V": 1.5e-3, "mains_hz": 60.0},
}
#: The noise forms of the default set (the ones it had before the extended set).
DEFAULT_NOISE_FORMS = ("ar3", "ar6", "ar9", "lowpass2", "mains")

#: Effects the candidate library has no form for (right verdict: ``unexplained``): cogging torque, and the gauge
#: amplifier's bandwidth, a first-order low-pass at 12 Hz on the bridge voltage (an anti-aliasing filter set low:
#: at the first mode's 7.3 Hz the gauge reads 0.85 of the deflection 31 degrees late, the hub angle is untouched).
OUTSIDE_LIBRARY: Mapping[str, dict[str, Any]] = {"cogging": {"amp": 0.006, "n": 12}, "gauge_lag": {"corner_hz": 12.0}}
#: The outside effects of the default set.
DEFAULT_OUTSIDE = ("cogging",)


def _truth_changes(effect: str, p: Mapping[str, Any]) -> dict[str, Any]:
    """The :class:`Truth` fields that carry ``effect`` (an id of :data:`INDEPENDENT_MAGNITUDES` or
    :data:`OUTSIDE_LIBRARY`) with the parameters ``p``."""
    if effect == "friction":  # with bristle parameters (sigma0, sigma1): LuGre's dynamic friction
        return {"friction": LuGreFriction(**p) if "sigma0" in p else StribeckFriction(**p)}
    if effect == "backlash":
        return {"backlash": CompliantBacklash(**p)}
    if effect == "time_delay":
        return {"delay": float(p["delay"])}
    if effect == "torque_gain":
        return {"gain": float(p["gain"])}
    if effect == "stiffness_softening":
        return {"softening": Softening(**p)}
    if effect == "payload_mismatch":
        return {"delta_mass": float(p["delta_mass"])}
    if effect == "second_mode":
        return {"n_modes": 2, "xi2": float(p["xi2"])}
    if effect == "sensor_nonlinearity":
        return {"gauge": GaugeNonlinearity(**p)}
    if effect == "sensor_offset":
        return {"offset": SensorOffset(**p)}
    if effect == "cogging":
        return {"cogging": Cogging(**p)}
    if effect == "gauge_lag":
        return {"gauge_lag": GaugeLag(**p)}
    raise ValueError(f"effect: no independent form for {effect!r}")


def effect_ids(effect: str | None) -> tuple[str, ...]:
    """The effect ids of a case's ``effect``: none, one, or several joined by ``+`` (a pair)."""
    return tuple(effect.split("+")) if effect else ()


def independent_truth(effect: str | None, params: Mapping[str, Any]) -> Truth:
    """The independent arm with ``effect`` (an id of :data:`INDEPENDENT_MAGNITUDES` or :data:`OUTSIDE_LIBRARY`, or
    several joined by ``+``, then ``params`` holds each one's parameters under its id)."""
    ids = effect_ids(effect)
    if not ids:
        return Truth()
    if len(ids) == 1:
        return Truth(**_truth_changes(ids[0], params))
    changes: dict[str, Any] = {}
    for eid in ids:
        if eid not in params:
            raise ValueError(f"params: expected the parameters of {eid!r} under its id for the effects {effect!r}")
        part = _truth_changes(eid, params[eid])
        if set(part) & set(changes):
            raise ValueError(f"effect: {effect!r} sets {sorted(set(part) & set(changes))} twice")
        changes.update(part)
    return Truth(**changes)


def log_settings(params: Mapping[str, Any]) -> tuple[float, Excitation]:
    """A case's sample rate [Hz] and excitation from its ``params["log"]`` (``rate_hz``, ``dither``, ``open_loop``,
    ``controller``; default: 200 Hz, a chirp, the PD loop closed)."""
    log = dict(params.get("log", {}))
    unknown = set(log) - {"rate_hz", "dither", "open_loop", "controller"}
    if unknown:
        raise ValueError(f"log: expected rate_hz, dither, open_loop, controller, got {sorted(unknown)}")
    return float(log.get("rate_hz", 200.0)), Excitation(str(log.get("dither", "chirp")), bool(log.get("open_loop", False)),
                                                          str(log.get("controller", "pd")))


def independent_logs(effect: str | None, params: Mapping[str, Any], seed: int,
                     directory: str | Path | None = None,
                     durations: Mapping[str, float] | None = None) -> tuple[list[Any], list[Any], float]:
    """Generate a case's four logs, write them as rig logs, read them back as :class:`GapData`.

    ``params`` may carry ``"sensors"``: the :class:`SensorConfig` fields of the case's sensor noise (default: the
    simulator's), and ``"log"``: its sample rate and excitation (:func:`log_settings`); ``durations`` overrides
    the log lengths [s] per shape (:data:`DURATIONS_S`). ``effect`` may name several effects (``a+b``).

    Returns
    -------
    (train, test, seconds) : the training and held-out GapData and the generation time [s].
    """
    from plants.flexible_arm.gap_log_data import gap_data_from_log
    from plants.flexible_arm.logs import read_log

    t0 = time.perf_counter()
    p = dict(params)
    sensors = SensorConfig(**p.pop("sensors", {}))
    rate_hz, excitation = log_settings(p)
    p.pop("log", None)
    truth = independent_truth(effect, p)
    dur = {**DURATIONS_S, **(durations or {})}
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        for i, shape in enumerate(TRAIN_SHAPES + TEST_SHAPES):
            pd = (PDConfig(duration_s=dur[shape], substeps=SUBSTEPS) if rate_hz == 200.0
                  else pd_at_rate(rate_hz, dur[shape], SUBSTEP_S))
            log = make_independent_log(shape, truth, seed + 100 * i, pd, sensors, excitation, effect_ids(effect))
            path = write_independent_log(Path(tmp) / f"{shape}.csv", log)
            out[shape] = gap_data_from_log(read_log(path), shape)
    return [out[s] for s in TRAIN_SHAPES], [out[s] for s in TEST_SHAPES], time.perf_counter() - t0


def independent_cases(seeds: Sequence[int] = (1, 2, 3), magnitudes: Sequence[int] = (0, 1), n_none: int = 3,
                      outside: Sequence[str] = DEFAULT_OUTSIDE, effects: Sequence[str] | None = None,
                      forms: bool = True, noise_forms: Sequence[str] = DEFAULT_NOISE_FORMS) -> list[Any]:
    """The independent benchmark's cases (``BenchmarkCase`` with ``generator="independent"``): each effect at
    ``magnitudes`` and, with ``forms``, in its further forms (:data:`INDEPENDENT_FORMS`), at every seed; then
    ``n_none`` no-effect logs, a no-effect log per ``noise_forms`` (:data:`NOISE_FORMS`) at the first seed, and
    the ``outside`` effects at every seed."""
    from experiments.gap_cases import BenchmarkCase
    from plants.flexible_arm.effects import EFFECT_TYPES

    ids = tuple(EFFECT_TYPES)
    chosen = DEFAULT_EFFECTS if effects is None else tuple(e for e in effects if e in INDEPENDENT_MAGNITUDES)
    cases = []
    for eid in chosen:
        for mi in magnitudes:
            for s in seeds:
                cases.append(BenchmarkCase(f"ind:{eid}/m{mi}/s{s}", eid, dict(INDEPENDENT_MAGNITUDES[eid][mi]),
                                           7000 + 1000 * mi + s, ids, eid, "effect", "independent"))
        for form, params in (INDEPENDENT_FORMS.get(eid, {}).items() if forms else ()):
            for s in seeds:
                cases.append(BenchmarkCase(f"ind:{eid}/{form}/s{s}", eid, dict(params), 8100 + s, ids, eid, "effect",
                                           "independent"))
    for s in range(n_none):
        cases.append(BenchmarkCase(f"ind:none/s{s + 1}", None, {}, 9500 + s, ids, "none", "none", "independent"))
    for name in noise_forms:
        s0 = seeds[0] if seeds else 1
        cases.append(BenchmarkCase(f"ind:none/{name}/s{s0}", None, {"sensors": dict(NOISE_FORMS[name])}, 9600 + s0,
                                   ids, "none", "none", "independent"))
    for eid in outside:
        for s in seeds:
            cases.append(BenchmarkCase(f"ind:outside:{eid}/s{s}", eid, dict(OUTSIDE_LIBRARY[eid]), 9800 + s, ids,
                                       "unexplained", "withheld", "independent"))
    return cases
