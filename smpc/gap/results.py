"""What a gap diagnosis gives back: fitted candidates, the ranking, the selection steps, the diagnosis."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.gap.localize import Localization
from smpc.gap.prediction import Prediction
from smpc.gap.verdict import Answer

__all__ = ['CandidateFit', 'RankedEffect', 'SelectionStep', 'GapDiagnosis']


@dataclass(frozen=True)
class CandidateFit:
    """A fitted candidate model (base + ``effects``).

    Attributes
    ----------
    effects : tuple of str
    params : dict
        ``{"effect.parameter": value}`` in the library's units.
    theta : (q,) array
    train_gap, test_gap : float
        Gap on the training and held-out logs.
    bic : float
        Training ``SSE + k ln N``.
    nfev : int
    seconds : float
    test_predictions : tuple of Prediction
    polished : bool
        False: a nonsmooth family fitted by least squares alone (``refine="least_squares"`` of
        :func:`smpc.gap.fitting.fit_candidate`).
    """

    effects: tuple[str, ...]
    params: dict[str, float]
    theta: NDArray[np.float64]
    train_gap: float
    test_gap: float
    bic: float
    nfev: int
    seconds: float
    test_predictions: tuple[Prediction, ...] = field(repr=False, default=())
    polished: bool = True


@dataclass(frozen=True)
class RankedEffect:
    """One row of the ranking (single-effect candidates, best first)."""

    effect: str
    gap_after: float
    shrink: float
    closure: float
    params: dict[str, float]
    bic: float
    delta_bic: float
    wins_ic: bool
    improves: tuple[str, ...]
    accepted: bool
    seconds: float
    channel_closure: dict[str, float] = field(default_factory=dict)
    """Share of the excess of each flagged channel (excess >= ``channel_min_excess``) this effect closes."""
    cannot_reach: tuple[str, ...] = ()
    """Flagged channels (excess >= ``channel_min_excess``) the effect cannot act on and does not close by ``min_closure``
    anyway: it is not the verdict."""
    at_bound: tuple[str, ...] = ()
    """Physical parameters fitted at a bound other than their neutral value (:func:`parameters_at_bound`)."""
    polished: bool = True
    """False: a nonsmooth candidate fitted by least squares alone, or a smooth one in its nested form alone (the
    softening law at knee 1), its full fit left out because it could change no decision (``GapConfig.polish_reach``,
    :func:`smpc.gap.selection.fitted_candidates`)."""

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["improves"] = list(self.improves)
        d["cannot_reach"] = list(self.cannot_reach)
        d["at_bound"] = list(self.at_bound)
        return d


@dataclass(frozen=True)
class SelectionStep:
    """Forward selection: the model after adding ``effect``.

    ``increment`` and ``given_others`` are ``effect``'s share of the final model's closure of the gap down to the
    noise floor (:func:`smpc.gap.several.closure_shares`): what this step added, and what the final model closes
    beyond the model of the other selected effects (leave-one-out); ``None`` until the selection ends.
    """

    effects: tuple[str, ...]
    effect: str
    gap_after: float
    shrink: float
    closure: float
    params: dict[str, float]
    increment: float | None = None
    given_others: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"effects": list(self.effects), "effect": self.effect, "gap_after": self.gap_after,
                "shrink": self.shrink, "closure_to_floor": self.closure, "params": self.params,
                "closure_increment": self.increment, "closure_given_others": self.given_others}


@dataclass(frozen=True)
class GapDiagnosis:
    """The answer to where / which / how far.

    Attributes
    ----------
    metric : str
    gap_before, gap_floor : float
        Held-out gap of the base model and of a perfect model (noise floor, state-fit dof removed).
    train_gap_before : float
    significant : bool
        Whether the localisation flagged anything.
    verdict : str
        Accepted effect id, ``none``, ``inconclusive`` (no material gap, but the training or the held-out logs could
        not have shown some effect of the library at its smallest physical size) or ``unexplained``.
    ranking : tuple of RankedEffect
    accepted : tuple of str
        Forward-selection order.
    steps : tuple of SelectionStep
    confounded : tuple of tuple of str
        Pairs that explain the data equally well.
    separating : dict
        ``"a|b"`` -> the experiment that would separate them.
    localization : Localization
        Base model on all logs.
    localization_after : Localization or None
        Final model on all logs.
    base_predictions, final_predictions : tuple of Prediction
        Held-out predictions (for the report).
    seconds : float
    reason : str
        Why the verdict is what it is (one sentence).
    noise : dict or None
        The channels' noise model and its source (:meth:`smpc.gap.noise.NoiseModel.as_dict`, per log set).
    detectable : dict or None
        Per channel, the smallest held-out excess over the floor these logs detect [floor units]
        (:func:`smpc.gap.power.detectable_excess`).
    power : dict or None
        The training logs' detectable excess and, per effect at its smallest physical size, the excess it would
        leave on each log set and whether it is visible on both; ``not_ruled_out``: the effects not visible
        (:func:`smpc.gap.answer.power_verdict`).
    stage_seconds : dict
        Seconds per stage (noise, baseline, candidates, selection, power, answer).
    """

    metric: str
    gap_before: float
    gap_floor: float
    train_gap_before: float
    significant: bool
    verdict: str
    ranking: tuple[RankedEffect, ...]
    accepted: tuple[str, ...]
    steps: tuple[SelectionStep, ...]
    confounded: tuple[tuple[str, str], ...]
    separating: dict[str, str]
    localization: Localization
    localization_after: Localization | None
    base_predictions: tuple[Prediction, ...] = field(repr=False, default=())
    final_predictions: tuple[Prediction, ...] = field(repr=False, default=())
    seconds: float = 0.0
    reason: str = ""
    material: bool = True
    remarks: tuple[str, ...] = ()
    form_mismatch: bool = False
    remaining_excess: float | None = None
    answer: Answer | None = None
    horizon: dict[str, Any] | None = None
    noise: dict[str, Any] | None = None
    detectable: dict[str, float] | None = None
    power: dict[str, Any] | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (keys of the issue: metric, gap_before, verdict, ranking, accepted, localization)."""
        return {
            "metric": self.metric, "gap_before": self.gap_before, "gap_floor": self.gap_floor,
            "train_gap_before": self.train_gap_before, "significant": self.significant, "verdict": self.verdict,
            "reason": self.reason,
            "ranking": [r.as_dict() for r in self.ranking], "accepted": list(self.accepted),
            "steps": [s.as_dict() for s in self.steps],
            "confounded": [list(c) for c in self.confounded], "separating_experiments": self.separating,
            "localization": self.localization.as_dict(),
            "localization_after": self.localization_after.as_dict() if self.localization_after else None,
            "seconds": {"total": self.seconds, **self.stage_seconds}, "material": self.material,
            "remarks": list(self.remarks), "noise": self.noise, "detectable": self.detectable, "power": self.power,
            "form_mismatch": self.form_mismatch, "remaining_excess": self.remaining_excess,
            "answer": self.answer.as_dict() if self.answer is not None else None,
            "horizon": self.horizon,
        }
