"""The arm's candidate library for the sim-to-real gap diagnosis (:class:`smpc.gap.family.CandidateLibrary`).

It assembles the effect table (:mod:`plants.flexible_arm.gap_effect_table`) and the model family
(:class:`plants.flexible_arm.gap_family.ArmGapFamily`, one per set of candidate effects) into what
:func:`smpc.gap.attribution.diagnose` asks of a plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.effects import EFFECT_TYPES, Effect, Friction
from plants.flexible_arm.gap_effect_table import EFFECT_SPECS, separating_experiment
from plants.flexible_arm.gap_family import ArmGapFamily
from plants.flexible_arm.params import ArmParameters, resolve_parameters
from smpc.errors import ValidationError
from smpc.gap.family import RegimeSpec

__all__ = ["BASES", "ArmCandidateLibrary"]

#: Base models of ``smpc gap diagnose --base``.
BASES = ("linear", "full")


class ArmCandidateLibrary:
    """The arm's candidate library (:class:`smpc.gap.family.CandidateLibrary`).

    Parameters
    ----------
    params : str, path or ArmParameters, optional
        The control model's parameter set (default set when omitted).
    base : {"linear", "full"}
        ``linear``: one flexural mode, saturation, no friction; ``full``: plus the set's friction (Table 4.11).
    effect_ids : sequence of str, optional
        Candidates (default: all twelve canonical ids).
    """

    def __init__(self, params: str | ArmParameters | None = None, base: str = "linear",
                 effect_ids: Sequence[str] | None = None) -> None:
        if base not in BASES:
            raise ValidationError("base", f"expected one of {BASES}, got {base!r}")
        self.params = resolve_parameters(params)
        self.base = base
        ids = tuple(EFFECT_TYPES) if effect_ids is None else tuple(effect_ids)
        for e in ids:
            if e not in EFFECT_SPECS:
                raise ValidationError("effect_ids", f"unknown effect id {e!r}; expected one of {sorted(EFFECT_SPECS)}")
        self.effect_ids = ids
        self.base_effects: tuple[Effect, ...] = (
            (Friction(tau_s=self.params.tau_s, tau_c=self.params.tau_c),) if base == "full" else ())
        self.regimes = RegimeSpec(position_channel=0, deflection_channel=1, input_limit=float(self.params.tau_max),
                                  velocity_threshold=0.05, near_limit=0.9, reversal_window_s=0.05)
        self._families: dict[tuple[str, ...], ArmGapFamily] = {}

    def family(self, effects: Sequence[str]) -> ArmGapFamily:
        key = tuple(effects)
        if key not in self._families:
            self._families[key] = ArmGapFamily(self.params, key, self.base_effects)
        return self._families[key]

    def separating_experiment(self, a: str, b: str) -> str:
        return separating_experiment(a, b)

    def effect_channels(self, effect: str) -> tuple[str, ...] | None:
        """Output channels ``effect`` can change (``None``: all); see :attr:`EffectSpec.channels`."""
        return EFFECT_SPECS[effect].channels

    def effect_is_smooth(self, effect: str) -> bool:
        """Whether the model augmented with ``effect`` is smooth; see :attr:`EffectSpec.smooth`."""
        return EFFECT_SPECS[effect].smooth

    def hints(self, residual_peak_hz: dict[str, float]) -> dict[str, float]:
        return {f"peak_hz.{k}": v for k, v in residual_peak_hz.items()}

    def param_is_shape(self, name: str) -> bool:
        """Whether ``"effect.parameter"`` is a law family's shape exponent (:attr:`FitParameter.shape`)."""
        eid, _, pname = name.partition(".")
        spec = EFFECT_SPECS.get(eid)
        return bool(spec and any(p.name == pname and p.shape for p in spec.params))

    def confirming_experiment(self, effect: str) -> str:
        """The experiment that would confirm ``effect`` on the rig (:attr:`EffectSpec.confirm`)."""
        return EFFECT_SPECS[effect].confirm

    def structure(self, parameters: dict[str, dict[str, Any]]) -> dict[str, Any]:
        """The structural choices of a named model (:attr:`smpc.gap.verdict.Answer.structure`) from its fitted
        ``parameters`` (``{"effect.parameter": {"value": v, "interval95": [lo, hi]}}``): with a backlash, which side
        of the play the angle sensor reads (``motor`` where the fitted share of the play it sees,
        ``sensor_side``, is 0.5 or more, ``arm`` below) and the whole gap ``2 half_gap`` [rad] with its interval."""
        out: dict[str, Any] = {}
        side, half = parameters.get("backlash.sensor_side"), parameters.get("backlash.half_gap")
        if side is not None and half is not None:
            out["backlash"] = {"sensor_side": "motor" if side["value"] >= 0.5 else "arm",
                               "play_seen": side["value"], "play_seen_interval95": list(side["interval95"]),
                               "gap_rad": 2.0 * half["value"], "gap_interval95": [2.0 * x for x in half["interval95"]]}
        return out

    def neutral_value(self, effect: str) -> float | None:
        """The value of a one-parameter effect at which it vanishes, where that lies inside its bounds
        (:attr:`FitParameter.neutral`: a torque gain's 1, a gauge offset's 0); ``None`` otherwise."""
        params = EFFECT_SPECS[effect].params
        return params[0].neutral if len(params) == 1 else None

    def smallest_effect(self, effect: str) -> NDArray[np.float64] | None:
        """``theta`` of ``family((effect,))`` at the effect's smallest physical size
        (:data:`plants.flexible_arm.gap_power.SMALLEST_EFFECTS`; ``None`` where none is given)."""
        from plants.flexible_arm.gap_power import SMALLEST_EFFECTS

        size = SMALLEST_EFFECTS.get(effect)
        if size is None:
            return None
        fam = self.family((effect,))
        return np.array([size.get(n.partition(".")[2], v) for n, v in zip(fam.param_names, fam.initial)], dtype=float)

    def describe(self) -> dict[str, Any]:
        return {"params": self.params.name, "base": self.base, "candidates": list(self.effect_ids),
                "base_effects": [e.describe() for e in self.base_effects],
                "fit_parameters": {k: [f"{p.name} [{p.unit}] in [{p.lower}, {p.upper}]" for p in s.params]
                                   for k, s in EFFECT_SPECS.items() if k in self.effect_ids}}
