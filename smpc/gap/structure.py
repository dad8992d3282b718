"""Structural choices of a candidate family: parameters that choose between two structures at their bounds.

Which side of a gearbox's play an angle sensor reads is not a size but a structure (the arm's library: the share of
the play the sensor sees, 1 motor side, 0 arm side). Such a parameter is not fitted continuously: least squares and
the simplex follow the cost from the best start and stop where the path crosses a ridge (measured on the
independent arm's arm-side play, seed 8300: from the motor-side start a continuous fit ended at 0.87, where the arm
side, the other parameters as fitted, costs 24 % less), and an extra fitted dimension moves the needle search of a
rattling play (the independent chaotic-play log 8003 went from 96 % to 79 % closure at its horizon). So the
candidate is fitted with each structural parameter held at its ``initial`` value (the family's default structure,
from the starts that have it: the fit is the one without the choice), then each other bound: the candidate is
refitted with it held there, from every start, where the first fit removes ``GapConfig.extension_gate`` of the base
model's training misfit (a plausible explanation, whose structure matters: the gate of a nested form's extension),
and otherwise from the first fit's values only where those cost less with the other structure; the other
structure replaces the first where both its held-out gap and its training BIC are lower (:func:`fit_with_structures`;
a refit from a given fit starts from that fit's structure). Neither alone tells the sides apart reliably: on the
motor-side play 8301 the arm-side fit had the lower BIC and closed 97.1 % of the held-out gap, the motor-side fit
99.1 %; on the chaotic play 8003 (motor side), with the held-out gap alone, the verdict's closure at the horizon
fell from 96 % to 90 %.
Measured on the arm-side play 8300: with the check at the first fit's values alone the candidate stayed on the motor side;
the fit from every start is what finds the arm side.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.gap.config import GapConfig
from smpc.gap.data import GapData
from smpc.gap.family import ModelFamily
from smpc.gap.fitting import FitMemo, fit_candidate, predict_logs
from smpc.gap.noise import NoiseModel
from smpc.gap.results import CandidateFit

__all__ = ["HeldFamily", "fit_with_structures"]


class HeldFamily:
    """``family`` with the parameters ``held`` (``{index: value}``) held at their values: a
    :class:`smpc.gap.family.ModelFamily` of the other parameters (``expand`` gives back the whole vector)."""

    def __init__(self, family: ModelFamily, held: dict[int, float]) -> None:
        self.family, self.held = family, dict(held)
        q = len(family.param_names)
        self.free = np.array([i for i in range(q) if i not in self.held], dtype=np.int64)
        self.param_names = tuple(family.param_names[i] for i in self.free)
        self.lower = np.asarray(family.lower, float)[self.free]
        self.upper = np.asarray(family.upper, float)[self.free]
        self.initial = np.asarray(family.initial, float)[self.free]
        self.diff_step = np.asarray(family.diff_step, float)[self.free]
        ext = tuple(getattr(family, "extension", ()))
        self.extension = tuple(int(np.flatnonzero(self.free == i)[0]) for i in ext if i not in self.held)

    def expand(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        full = np.empty(len(self.family.param_names))
        full[self.free] = np.asarray(theta, float)
        for i, v in self.held.items():
            full[i] = v
        return full

    def n_states(self, theta: NDArray[np.float64]) -> int:
        return self.family.n_states(self.expand(theta))

    def state_scale(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.family.state_scale(self.expand(theta))

    def is_linear(self, theta: NDArray[np.float64]) -> bool:
        return self.family.is_linear(self.expand(theta))

    def state_fit_steps(self, theta: NDArray[np.float64]) -> int:
        steps = getattr(self.family, "state_fit_steps", None)
        return int(steps(self.expand(theta))) if steps is not None else 1_000_000

    def simulate_segments(self, theta: NDArray[np.float64], data: GapData, starts: NDArray[np.int64], length: int,
                          x0: NDArray[np.float64], **kw: Any) -> Any:
        return self.family.simulate_segments(self.expand(theta), data, starts, length, x0, **kw)

    def starts(self, theta_hint: dict[str, float]) -> list[NDArray[np.float64]]:
        return self.held_starts(self.family.starts(theta_hint))

    def held_starts(self, starts: Sequence[NDArray[np.float64]]) -> list[NDArray[np.float64]]:
        """The whole-vector ``starts`` that have the held values, reduced to the free parameters."""
        return [np.asarray(s, float)[self.free] for s in starts
                if all(abs(float(s[i]) - v) <= 1e-12 for i, v in self.held.items())]


def _expanded(fam: HeldFamily, fit: CandidateFit, nfev: int = 0, seconds: float = 0.0) -> CandidateFit:
    theta = fam.expand(fit.theta)
    return CandidateFit(fit.effects, dict(zip(fam.family.param_names, map(float, theta))), theta, fit.train_gap,
                        fit.test_gap, fit.bic, fit.nfev + nfev, fit.seconds + seconds, fit.test_predictions, fit.polished)


def structure_flips(family: ModelFamily, values: dict[int, float]) -> list[tuple[int, float]]:
    """``(index, bound)`` for each bound of each structural parameter (``family.structural``) other than its value
    in ``values`` (``{index: value}``): the other structures a fit holding ``values`` can be tried in."""
    lo, hi = np.asarray(family.lower, float), np.asarray(family.upper, float)
    return [(j, float(bound)) for j in getattr(family, "structural", ()) for bound in (lo[j], hi[j])
            if abs(float(bound) - values[j]) > 1e-12]


def fit_with_structures(family: ModelFamily, train: Sequence[GapData], test: Sequence[GapData], cfg: GapConfig, *,
                        train_sigma: Sequence[NoiseModel | NDArray[np.float64]],
                        test_sigma: Sequence[NoiseModel | NDArray[np.float64]], starts: Sequence[NDArray[np.float64]],
                        effects: tuple[str, ...], smooth: bool = True, base_cost: float | None = None,
                        refine: str = "full", memo: FitMemo | None = None) -> CandidateFit:
    """:func:`smpc.gap.fitting.fit_candidate` of ``family`` with its structural parameters (``family.structural``,
    optional) chosen between their bounds (see the module text); the same fit where the family has none. The
    starts are whole vectors; the structure first held is the one they all have (a refit from a given fit), else
    the family's ``initial`` one, fitted from the starts that have it (all, where none has it); another structure's
    fit replaces it where both its held-out gap and its BIC are lower. ``refine``, ``memo``: :func:`fit_candidate`'s
    (each structure's fit with them)."""
    idx = tuple(getattr(family, "structural", ()))
    kw: dict[str, Any] = {"train_sigma": train_sigma, "test_sigma": test_sigma, "effects": effects, "smooth": smooth,
                          "refine": refine, "memo": memo}
    if not idx:
        return fit_candidate(family, train, test, cfg, starts=starts, base_cost=base_cost, **kw)
    init = np.asarray(family.initial, float)

    def held_fit(held: dict[int, float], st: Sequence[NDArray[np.float64]]) -> tuple[HeldFamily, CandidateFit]:
        fam = HeldFamily(family, held)
        own = fam.held_starts(st) or [np.asarray(s, float)[fam.free] for s in st]
        return fam, fit_candidate(fam, train, test, cfg, starts=own, base_cost=base_cost, **kw)

    # the structure the starts agree on (a refit from a given fit keeps its structure), else the default
    held0 = {j: float(starts[0][j]) if starts and all(abs(float(s[j]) - float(starts[0][j])) <= 1e-12 for s in starts)
             else float(init[j]) for j in idx}
    fam, fit = held_fit(held0, starts)
    best = _expanded(fam, fit)

    def cost(th: NDArray[np.float64]) -> float:
        return float(sum(p.sse for p in predict_logs(family, th, train, train_sigma, cfg)))

    c0 = cost(best.theta)
    # the other structures in full (from every start) where this one is a plausible explanation: it removes
    # cfg.extension_gate of the base model's misfit, as a nested form must before its extension is fitted
    gate = base_cost is not None and c0 <= (1.0 - cfg.extension_gate) * base_cost
    nfev, seconds = best.nfev, best.seconds
    for j, bound in structure_flips(family, held0):
        held = dict(held0)
        held[j] = bound
        flipped = best.theta.copy()
        flipped[j] = bound
        if not gate and not cost(flipped) < c0:
            continue
        alt = [flipped] + ([np.where(np.arange(flipped.size) == j, bound, np.asarray(s, float)) for s in starts]
                           if gate else [])
        fam2, fit2 = held_fit(held, alt)
        nfev, seconds = nfev + fit2.nfev, seconds + fit2.seconds
        if fit2.test_gap < best.test_gap and fit2.bic < best.bic:  # both the held-out and the training logs
            best = _expanded(fam2, fit2)
    return CandidateFit(best.effects, best.params, best.theta, best.train_gap, best.test_gap, best.bic, nfev, seconds,
                        best.test_predictions, best.polished)

