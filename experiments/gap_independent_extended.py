"""The extended case set of the independent generator (``smpc gap benchmark --generator independent --set extended``).

Issue 24: a real rig logs at its own rate, with its own excitation, with coloured, quantised or humming sensors,
with several effects at once and with its angle sensor on either side of a gearbox's play. The default set
(:func:`experiments.gap_independent.independent_cases`) stays as it was, so that its results remain comparable;
this set adds, in the independent simulator's own forms:

* single effects (:data:`SINGLE_CASES`), each at one magnitude of :data:`~experiments.gap_independent.INDEPENDENT_MAGNITUDES`
  and a sample rate / excitation spread over 100, 200, 500 and 1000 Hz, chirp, multisine, random telegraph and
  steps-only dithers, and open loop (a torque-doublet sequence, no feedback); the gauge offset among them; three
  of them with coloured or quantised sensor noise; five under other closed-loop laws (PD plus a clamped integral,
  PD plus strain-rate feedback of the gauge: ``controller`` in :data:`LOG_CONFIGS`; the delay at its smaller
  magnitude there: 8.5 ms behind the strain-rate feedback drives the loop into a limit cycle at the drive's limit,
  28 mm of tip deflection, an experiment no lab would log);
* backlash with the angle sensor on the motor shaft behind a large reflected inertia and a soft, damped contact
  (:data:`BACKLASH_SIDES` ``motor_soft``: the issue's hidden-case class) and on the arm's hub (``arm``);
* no-effect logs under every noise form of :data:`~experiments.gap_independent.NOISE_FORMS` and at other rates,
  excitations and controllers (right verdict ``none``; for mains hum ``none`` or ``unexplained``);
* pairs of effects in one log (:data:`PAIRS`, case kind ``pair``; right: both accepted and nothing else), each
  effect at a magnitude it is named at alone on the default set;
* the two effects outside the library (cogging, the gauge amplifier's bandwidth; right verdict ``unexplained``).

Each case's seed is the CRC-32 of its name (stable whatever cases are added); its configuration (rate, excitation,
noise, sensor side, effects) is in its ``params`` and, spelled out, in :func:`case_configuration`.
"""

from __future__ import annotations

import math
import zlib
from typing import Any, Mapping, Sequence

import numpy as np

from experiments.gap_cases import BenchmarkCase
from experiments.gap_independent import INDEPENDENT_MAGNITUDES, NOISE_FORMS, OUTSIDE_LIBRARY, effect_ids, log_settings
from smpc.errors import ValidationError

__all__ = ["LOG_CONFIGS", "BACKLASH_SIDES", "SINGLE_CASES", "PAIRS", "NONE_CASES", "OUTSIDE_CASES", "extended_cases",
           "case_configuration"]

#: Sample rate [Hz] and excitation per tag (``log`` of a case's params).
LOG_CONFIGS: Mapping[str, dict[str, Any]] = {
    "200hz-chirp": {"rate_hz": 200.0},
    "100hz-telegraph": {"rate_hz": 100.0, "dither": "telegraph"},
    "100hz-multisine": {"rate_hz": 100.0, "dither": "multisine"},
    "100hz-steps": {"rate_hz": 100.0, "dither": "none"},
    "200hz-telegraph": {"rate_hz": 200.0, "dither": "telegraph"},
    "200hz-multisine": {"rate_hz": 200.0, "dither": "multisine"},
    "200hz-steps": {"rate_hz": 200.0, "dither": "none"},
    "200hz-openloop-chirp": {"rate_hz": 200.0, "open_loop": True},
    "500hz-chirp": {"rate_hz": 500.0},
    "500hz-multisine": {"rate_hz": 500.0, "dither": "multisine"},
    "500hz-telegraph": {"rate_hz": 500.0, "dither": "telegraph"},
    "500hz-steps": {"rate_hz": 500.0, "dither": "none"},
    "500hz-openloop-multisine": {"rate_hz": 500.0, "dither": "multisine", "open_loop": True},
    "1000hz-chirp": {"rate_hz": 1000.0},
    "1000hz-multisine": {"rate_hz": 1000.0, "dither": "multisine"},
    "1000hz-steps": {"rate_hz": 1000.0, "dither": "none"},
    "200hz-pid-chirp": {"rate_hz": 200.0, "controller": "pid"},
    "200hz-tipfb-multisine": {"rate_hz": 200.0, "dither": "multisine", "controller": "pd_tip"},
    "500hz-pid-telegraph": {"rate_hz": 500.0, "dither": "telegraph", "controller": "pid"},
}

#: Backlash with the angle sensor on either side of the play (the whole gap is twice ``half_gap``: 1.0 deg):
#: ``motor_soft``, an encoder on the motor shaft behind a reflected inertia of 3e-4 kg m^2 (52 % of J0) meeting the
#: fork through a soft, well damped contact (8 N m/rad, damping ratio 0.5: 26 Hz on the shaft); ``arm``, the sensor on
#: the arm's hub (the load side, inside the PD loop) with the default set's motor and contact.
BACKLASH_SIDES: Mapping[str, dict[str, Any]] = {
    "motor_soft": {"half_gap": math.radians(0.5), "J_m": 3e-4, "k_c": 8.0, "zeta_c": 0.5, "sensor": "motor"},
    "arm": {"half_gap": math.radians(0.5), "J_m": 1.5e-4, "k_c": 30.0, "zeta_c": 0.3, "sensor": "arm"},
}

#: Single-effect cases: (effect, magnitude index or backlash side, log-config tag, noise form or None, seed index).
SINGLE_CASES: tuple[tuple[str, int | str, str, str | None, int], ...] = (
    ("friction", 0, "100hz-telegraph", None, 1),
    ("friction", 1, "500hz-multisine", None, 1),
    ("friction", 0, "200hz-chirp", "ar9", 1),
    ("backlash", "motor_soft", "200hz-chirp", None, 1),
    ("backlash", "motor_soft", "500hz-multisine", None, 2),
    ("backlash", "arm", "200hz-chirp", None, 1),
    ("backlash", "arm", "100hz-telegraph", None, 2),
    ("time_delay", 0, "500hz-multisine", None, 1),
    ("time_delay", 1, "1000hz-steps", None, 1),
    ("time_delay", 0, "200hz-chirp", "encoder", 1),
    ("torque_gain", 0, "100hz-steps", None, 1),
    ("torque_gain", 1, "200hz-openloop-chirp", None, 1),
    ("stiffness_softening", 0, "500hz-telegraph", None, 1),
    ("stiffness_softening", 1, "200hz-multisine", None, 1),
    ("payload_mismatch", 0, "1000hz-chirp", None, 1),
    ("payload_mismatch", 1, "100hz-multisine", None, 1),
    ("second_mode", 0, "500hz-chirp", None, 1),
    ("second_mode", 1, "200hz-telegraph", None, 1),
    ("sensor_nonlinearity", 0, "200hz-steps", None, 1),
    ("sensor_nonlinearity", 1, "500hz-openloop-multisine", None, 1),
    ("sensor_offset", 0, "200hz-chirp", None, 1),
    ("sensor_offset", 1, "100hz-telegraph", None, 1),
    ("sensor_offset", 1, "200hz-chirp", "lowpass2", 1),
    ("friction", 1, "200hz-pid-chirp", None, 1),
    ("time_delay", 0, "200hz-tipfb-multisine", None, 1),  # at m1 (8.5 ms) the delayed strain-rate loop limit-cycles
    ("torque_gain", 0, "500hz-pid-telegraph", None, 1),
    ("second_mode", 1, "200hz-tipfb-multisine", None, 1),
    ("payload_mismatch", 1, "200hz-pid-chirp", None, 1),
)

#: Pairs of effects in one log: (effects, magnitude index of each, log-config tag, seed index). Friction at m0 (at
#: m1 its breakaway, 0.045 N m, holds the hub through the small training steps, so the pair would hinge on one log).
PAIRS: tuple[tuple[tuple[str, str], tuple[int, int], str, int], ...] = (
    (("friction", "time_delay"), (0, 1), "200hz-chirp", 1),
    (("friction", "time_delay"), (0, 1), "500hz-multisine", 2),
    (("backlash", "sensor_offset"), (0, 1), "200hz-chirp", 1),
    (("torque_gain", "friction"), (1, 0), "200hz-chirp", 1),
    (("time_delay", "second_mode"), (0, 1), "200hz-chirp", 1),
    (("payload_mismatch", "friction"), (1, 0), "200hz-chirp", 1),
    (("backlash", "friction"), (0, 0), "200hz-chirp", 1),
    (("sensor_nonlinearity", "time_delay"), (1, 1), "200hz-chirp", 1),
    (("stiffness_softening", "torque_gain"), (0, 0), "200hz-chirp", 1),
)

#: No-effect cases: (noise form or None, log-config tag, seed index).
NONE_CASES: tuple[tuple[str | None, str, int], ...] = (
    *((name, "200hz-chirp", 2) for name in NOISE_FORMS),
    (None, "100hz-telegraph", 1),
    (None, "1000hz-multisine", 1),
    (None, "200hz-openloop-chirp", 1),
    (None, "500hz-steps", 1),
    ("mains", "500hz-chirp", 1),
    (None, "200hz-pid-chirp", 1),
    (None, "200hz-tipfb-multisine", 1),
)

#: Effects outside the library: (effect, log-config tag, seed index).
OUTSIDE_CASES: tuple[tuple[str, str, int], ...] = (
    ("gauge_lag", "200hz-chirp", 1),
    ("gauge_lag", "500hz-multisine", 2),
    ("gauge_lag", "200hz-openloop-chirp", 3),
    ("cogging", "100hz-telegraph", 1),
)


def _checked_draws(draws: Sequence[int]) -> tuple[int, ...]:
    """``draws`` as a tuple of distinct positive seed indices, or a ValidationError naming ``draws``."""
    out = tuple(draws)
    if not out or any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1 for k in out) \
            or len(set(out)) != len(out):
        raise ValidationError("draws", f"expected distinct integers >= 1 (seed indices), got {list(out)!r}")
    return tuple(int(k) for k in out)


def _seed(name: str) -> int:
    """A case's seed: the CRC-32 of its name (the schedules and the noise draw from it and its neighbours)."""
    return zlib.crc32(name.encode()) % 1_000_000_000


def _params(base: Mapping[str, Any], tag: str, noise: str | None) -> dict[str, Any]:
    p = dict(base)
    if tag != "200hz-chirp":
        p["log"] = dict(LOG_CONFIGS[tag])
    if noise is not None:
        p["sensors"] = dict(NOISE_FORMS[noise])
    return p


def extended_cases(draws: Sequence[int] | None = None) -> list[BenchmarkCase]:
    """The extended set's cases (:data:`SINGLE_CASES`, :data:`NONE_CASES`, :data:`PAIRS`, :data:`OUTSIDE_CASES`),
    each ``generator="independent"`` with the whole library offered.

    ``draws``: the set drawn again at these seed indices instead of each case's own: a case ``.../sN`` becomes
    ``.../sK`` for each ``K``: the same effects, magnitudes, rate, excitation, controller and noise form, the
    sensor noise and the experiments' schedules drawn from the new name's seed (the CRC-32 of the name, as every
    case's), so that a result can be checked on draws it was not tuned on. A case whose own index is ``K`` is the
    set's case itself."""
    from plants.flexible_arm.effects import EFFECT_TYPES

    if draws is not None:
        draws = _checked_draws(draws)
    ids = tuple(EFFECT_TYPES)
    cases = []

    def add(name: str, effect: str | None, params: dict[str, Any], expected: str, kind: str) -> None:
        stem, _, _ = name.rpartition("/s")
        for n in [name] if draws is None else [f"{stem}/s{k}" for k in draws]:
            cases.append(BenchmarkCase(n, effect, params, _seed(n), ids, expected, kind, "independent"))

    for eid, mag, tag, noise, s in SINGLE_CASES:
        base = BACKLASH_SIDES[mag] if isinstance(mag, str) else INDEPENDENT_MAGNITUDES[eid][mag]
        form = mag if isinstance(mag, str) else f"m{mag}"
        add(f"ind:{eid}/{form}/{tag}{'/' + noise if noise else ''}/s{s}", eid, _params(base, tag, noise), eid, "effect")
    for noise, tag, s in NONE_CASES:
        add(f"ind:none/{noise or 'default'}/{tag}/s{s}", None, _params({}, tag, noise), "none", "none")
    for (a, b), (ma, mb), tag, s in PAIRS:
        both = {a: dict(INDEPENDENT_MAGNITUDES[a][ma]), b: dict(INDEPENDENT_MAGNITUDES[b][mb])}
        add(f"ind:pair:{a}+{b}/m{ma}+m{mb}/{tag}/s{s}", f"{a}+{b}", _params(both, tag, None), f"{a}+{b}", "pair")
    for eid, tag, s in OUTSIDE_CASES:
        add(f"ind:outside:{eid}/{tag}/s{s}", eid, _params(OUTSIDE_LIBRARY[eid], tag, None), "unexplained", "withheld")
    return cases


def case_configuration(effect: str | None, params: Mapping[str, Any]) -> dict[str, Any]:
    """An independent case's configuration spelled out (for its JSON): sample rate [Hz], dither, open loop, the
    noise form's name (``default``: the simulator's sensors; ``custom``: fields not of a named form) and fields,
    the effect ids and, with a backlash, the sensor's side and the whole gap [rad]."""
    rate_hz, exc = log_settings(params)
    sensors = dict(params.get("sensors", {}))
    noise = "default" if not sensors else next((k for k, v in NOISE_FORMS.items() if v == sensors), "custom")
    ids = effect_ids(effect)
    out: dict[str, Any] = {"rate_hz": rate_hz, "dither": exc.dither, "open_loop": exc.open_loop, "noise": noise,
                           "sensors": sensors, "effects": list(ids), "controller": exc.controller}
    if "backlash" in ids:
        bl = params["backlash"] if len(ids) > 1 else params
        out["backlash_sensor_side"] = bl.get("sensor", "motor")
        out["backlash_gap_rad"] = 2.0 * float(bl.get("half_gap", math.radians(0.3)))
    return out
