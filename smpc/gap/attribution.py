"""Which effect causes the gap and how far it shrinks: fit, rank, accept, select, attribute.

For each candidate effect the base model is augmented with it and the
effect's few parameters are fitted on the *training* logs by bounded least
squares (:func:`scipy.optimize.least_squares`, trust-region reflective, in
coordinates normalised to the bounds, multi-start) on the multiple-shooting
prediction error. Each fit is then scored on the *held-out* logs (other
experiments): the gap metric is the mean squared prediction residual in
units of each channel's noise floor (1 = the noise floor).

Acceptance of an effect (all three):

1. it lowers the held-out gap;
2. it wins on the information criterion on the training logs:
   ``BIC = SSE + k ln(N)`` (SSE of the normalised residuals, k fitted parameters, N values) below
   the current model's;
3. it improves what the localisation flagged: the held-out excess energy
   (above the floor) of at least one flagged band, regime or channel falls by
   ``improve_fraction`` or more.

Verdict: ``none`` when the localisation flags nothing; otherwise the best
accepted effect by held-out gap if it closes at least ``min_closure`` of the
gap down to the noise floor *and* it can, by its physics, act on every output
channel where the localisation flagged structure with an excess of at least
``channel_min_excess`` over the floor (the library's ``effect_channels``: a
gauge-only torsional mode tuned onto the second flexural mode closes the
gauge's gap but cannot produce the second mode's hub-angle residual), else
``unexplained``. After forward selection, a model made only of *smooth*
effects (the library's ``effect_is_smooth``: everything but stick-slip
friction and backlash on the arm) must also bring the held-out gap below
``margin`` times the noise floor, the level below which the localisation
flags no excess: fitted by least squares, such a model reproduces a rig with
that effect to the noise, so what it leaves above the floor is something the
library lacks (measured on the benchmark's second seed set: a payload change
imitating a withheld cable spring closed 97.9 % of the gap but left 116 floor
units, while every correct smooth verdict ended at most 1.05 times the floor).
Nonsmooth effects keep only the closure test: their predictions jump with the
timing of each stick or gap crossing, and correct friction fits leave up to a
few percent of a large gap. The share of each flagged channel's excess that a
candidate closes is reported (``channel_closure``) but not used: a correct
stick-slip friction fit can leave most of a small hub-angle excess.

Candidates whose held-out gaps are within ``confound_tol`` of the best's reduction are *confounded*: the
held-out data cannot prefer one of them, so the verdict among them is the one
with the fewest fitted parameters (the "one standard error" rule of model
selection: the simplest model within the noise of the best), ties broken by
the lowest BIC; the library says which experiment would separate them. (Measured
on the withheld-effect benchmark: a 7 % gauge-scale error is reproduced to the
noise floor by a gauge-only torsional mode tuned onto the first flexural mode,
whose three parameters fit the training logs slightly better in-sample.) Greedy forward selection adds further effects while
the remaining gap is significant and an addition passes the same tests on
the remaining gap.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from smpc.errors import ValidationError
from smpc.gap.data import GapData, estimate_noise_std
from smpc.gap.floor import channel_excess_all, choose_noise, noise_summary
from smpc.gap.noise import NoiseModel, quantisation_step, white_noise_model
from smpc.gap.family import CandidateLibrary, ModelFamily
from smpc.gap.horizon import horizon_length, predictability_horizons
from smpc.gap.lines import find_lines, remove_lines
from smpc.gap.localize import (Localization, band_energy, localize, regime_energy, residual_peak_hz)
from smpc.gap.power import detectable_excess, effect_excess
from smpc.gap.prediction import Prediction, noise_floor_gap, pooled_gap, predict
from smpc.gap.verdict import (Answer, channel_excess, channel_gaps, experiment_closure, finding_remarks,
                              form_mismatch_tests, parameter_intervals, parameters_at_bound)

__all__ = ["GapConfig", "CandidateFit", "SelectionStep", "GapDiagnosis", "fit_candidate", "diagnose", "METRIC",
           "confounded_choice"]

METRIC = ("mean squared multiple-shooting prediction residual on the held-out logs, each channel in units of its "
          "noise floor (1 = noise floor; segment states re-estimated by least squares)")


@dataclass(frozen=True)
class GapConfig:
    """Settings of a diagnosis.

    Attributes
    ----------
    segment_s : float
        Multiple-shooting segment length [s].
    alpha : float
        Level of the corrected localisation tests.
    correction : {"holm", "bh"}
        Multiple-comparison correction (Holm: family-wise; BH: false-discovery rate).
    margin : float
        Minimum ratio to the noise floor for a floor-based flag.
    min_closure : float
        Share of the gap down to the noise floor an effect must close to be the verdict. 0.9: an effect that
        leaves more than a tenth of the excess unexplained is at most part of the cause, and naming it would
        mislead; the ranking still lists it. (Set after the first benchmark run, where correct verdicts closed
        >= 0.93 and wrong ones on library-withheld logs 0.61-0.87; checked on a second run with fresh seeds.)
    channel_min_excess : float
        Held-out excess over the floor (mean squared normalised residual, floor units) of a flagged channel
        above which the verdict must be able to act on that channel. 0.1: the benchmark's library-withheld
        second-mode logs leave 0.2-0.3 on the hub angle, which a gauge-only torsional mode cannot touch
        (it closes -8 % to +9 % of it); logs of a true torsional mode have at most 0.03 there. A channel
        out of reach whose excess the fitted effect closes by ``min_closure`` anyway counts as reached: the
        base's segment states, fitted to every channel, spread a misread gauge into the hub angle (the rig
        benchmark's gauge nonlinearity: hub-angle excess closed 99 % by the gauge-only candidate).
    add_closure : float
        Share of the *remaining* gap a further effect must close to be added by forward selection.
    confound_tol : float
        Two accepted candidates are confounded when their held-out gaps differ by less than this share of the
        best's remaining excess over the floor (plus 0.1 % of the initial excess).
    improve_fraction : float
        Reduction of a flagged item's excess energy that counts as improving it.
    max_effects : int
        Forward selection stops after this many effects.
    screen_top : int
        Candidates (by single-effect held-out gap) tried at each later selection step.
    nonlinear_steps : int
        Gauss-Newton steps of the segment-state fit on nonlinear candidates. 5: with 2, the segment states of
        a stick-slip friction model had not converged on logs with large stiction (tau_s = 0.065 N m), and the
        held-out gap of the right, well-fitted friction model stayed at 78-87 % closure (three friction cases of
        the benchmark's two seed sets went to ``unexplained``); with 5 they close 99.5-100 %.
    material_excess : float
        Held-out excess over the floor (floor units) some channel must reach for the gap to be material;
        below it the verdict is ``none`` whatever a localisation test says (its findings become remarks).
        0.15: the independent benchmark's no-effect logs, with slightly coloured sensor noise the
        model-free floor sees only in part, sit at 0.00-0.10; the smallest effect of either benchmark
        leaves 0.8 (a 7 % gauge-scale error), or, pooled over both channels, 0.38 (the independent arm's
        gauge 4 % more sensitive on one side, ``sensor_nonlinearity`` m0/s3).
    item_closure : float
        Share of each materially flagged band, regime and channel a smooth model that does not reach the
        floor must close to be the right effect in a slightly wrong form (``form_mismatch``).
    partial_closure : float
        A nonsmooth effect (stick-slip friction, backlash) closing at least this share but less than
        ``min_closure`` is the verdict with ``form_mismatch`` when it passes the same physical tests
        (closure of at least this share on each held-out experiment). 0.8: the independent
        benchmark's backlash with a progressive contact, fitted by the linear contact at the right gap,
        inertia and damping, closed 81-88 %; the rig benchmark's wrong verdicts on library-withheld logs
        closed 61-87 % but with smooth effects, which this does not apply to.
    bound_tol : float
        A fitted physical parameter within this share of its range of a bound (other than its neutral
        value) counts as at the bound.
    max_nfev : int
        Least-squares evaluations per start.
    n_starts : int
        Starts (best by initial cost) refined by least squares.
    noise_std : tuple of float or None
        Noise floor per channel [output units]; ``None``: estimated from each log.
    horizon_halvings : int
        A nonsmooth best candidate that closes less than ``min_closure`` and is chaotic on the held-out logs
        (:func:`smpc.gap.horizon.predictability_horizons`: a displacement of ``horizon_eps`` of its state scale
        reaches the noise floor within a segment) is judged again, with the base, on segments halved until they
        are no longer than its shortest horizon, at most this many times (3: 0.5 s -> 62.5 ms); 0 disables it.
        Measured on the independent benchmark's 0.8 deg play behind 3e-4 kg m^2: the true model (its own
        contact law and parameters) closes 100 % of the held-out gap, but 5 % off in the gap and 20 % in the
        contact frequency close 63 % over 0.5 s segments, 91 % over 0.25 s and 98 % over 0.1 s.
    horizon_eps : float
        The displacement of the predictability test, relative to the state scale.
    rank_without_gap : bool
        Fit and rank every candidate also when there is no gap to explain (the localisation flags nothing,
        or the held-out excess is not material). Off by default: the verdict is ``none`` either way, and the
        fits are most of a diagnosis's time (a no-effect log of the rig benchmark: about 30 s of 31 s).
    extension_gate : float
        A candidate whose parameters extend a nested form (friction's pre-sliding beside the rigid stick) is
        fitted in its nested form first; its extension is fitted too when the nested form removes at least this
        share of the base model's training misfit (it is then a plausible explanation, whose form matters), or
        when the extension's starts at the nested optimum lower the cost by more than BIC charges for it.
        0.5: on the independent LuGre logs the rigid stick removes 95 % and the extension takes the closure from
        94.9 % to 99.8 % (seed 8102); a candidate removing less than half is far from any verdict, and fitting
        its extension in every case cost 6-13 % of a case's time.
    noise_model : {"auto", "white"}
        ``auto``: the channels' noise is coloured where the window medians of the base residual say so
        (:func:`smpc.gap.noise.noise_from_residuals`), white of the model-free standard deviation elsewhere; a
        noise log given to :func:`diagnose` overrides both. ``white``: always the model-free white floor (the
        diagnosis before issue 24).
    power : bool
        Compute the power of a ``none`` (:mod:`smpc.gap.power`): the smallest detectable excess per channel and,
        with a library that has ``smallest_effect``, whether the logs could show each effect at its smallest
        physical size; where they could not show one of them the verdict is ``inconclusive``.
    """

    segment_s: float = 0.5
    alpha: float = 0.01
    correction: str = "holm"
    margin: float = 1.25
    min_closure: float = 0.9
    channel_min_excess: float = 0.1
    add_closure: float = 0.5
    confound_tol: float = 0.1
    improve_fraction: float = 0.3
    max_effects: int = 3
    screen_top: int = 3
    nonlinear_steps: int = 5
    material_excess: float = 0.15
    item_closure: float = 0.8
    partial_closure: float = 0.8
    bound_tol: float = 0.005
    max_nfev: int = 20
    n_starts: int = 1
    noise_std: tuple[float, ...] | None = None
    horizon_halvings: int = 3
    horizon_eps: float = 1e-3
    rank_without_gap: bool = False
    extension_gate: float = 0.5
    noise_model: str = "auto"
    power: bool = True

    def __post_init__(self) -> None:
        if self.noise_model not in ("auto", "white"):
            raise ValidationError("noise_model", f"expected 'auto' or 'white', got {self.noise_model!r}")
        if not self.segment_s > 0:
            raise ValidationError("segment_s", f"must be > 0, got {self.segment_s}")
        if not 0 < self.alpha < 1:
            raise ValidationError("alpha", f"must be in (0, 1), got {self.alpha}")
        if self.correction not in ("holm", "bh"):
            raise ValidationError("correction", f"expected 'holm' or 'bh', got {self.correction!r}")
        if not 0 <= self.min_closure <= 1:
            raise ValidationError("min_closure", f"must be in [0, 1], got {self.min_closure}")
        if not self.channel_min_excess >= 0:
            raise ValidationError("channel_min_excess", f"must be >= 0, got {self.channel_min_excess}")
        if not 0 <= self.add_closure <= 1:
            raise ValidationError("add_closure", f"must be in [0, 1], got {self.add_closure}")
        if self.max_effects < 1:
            raise ValidationError("max_effects", f"must be >= 1, got {self.max_effects}")
        if self.horizon_halvings < 0:
            raise ValidationError("horizon_halvings", f"must be >= 0, got {self.horizon_halvings}")
        if not self.horizon_eps > 0:
            raise ValidationError("horizon_eps", f"must be > 0, got {self.horizon_eps}")
        if not 0 <= self.extension_gate <= 1:
            raise ValidationError("extension_gate", f"must be in [0, 1], got {self.extension_gate}")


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

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["improves"] = list(self.improves)
        d["cannot_reach"] = list(self.cannot_reach)
        d["at_bound"] = list(self.at_bound)
        return d


@dataclass(frozen=True)
class SelectionStep:
    """Forward selection: the model after adding ``effect``."""

    effects: tuple[str, ...]
    effect: str
    gap_after: float
    shrink: float
    closure: float
    params: dict[str, float]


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
        leave on each log set and whether it is visible on both.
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
            "steps": [{"effects": list(s.effects), "effect": s.effect, "gap_after": s.gap_after, "shrink": s.shrink,
                       "closure_to_floor": s.closure, "params": s.params} for s in self.steps],
            "confounded": [list(c) for c in self.confounded], "separating_experiments": self.separating,
            "localization": self.localization.as_dict(),
            "localization_after": self.localization_after.as_dict() if self.localization_after else None,
            "seconds": {"total": self.seconds, **self.stage_seconds}, "material": self.material,
            "remarks": list(self.remarks), "noise": self.noise, "detectable": self.detectable, "power": self.power,
            "form_mismatch": self.form_mismatch, "remaining_excess": self.remaining_excess,
            "answer": self.answer.as_dict() if self.answer is not None else None,
            "horizon": self.horizon,
        }


def _sigmas(logs: Sequence[GapData], cfg: GapConfig) -> list[NoiseModel]:
    """Each log's white noise model: ``cfg.noise_std`` (source ``given``) or the model-free estimate
    (:func:`smpc.gap.data.estimate_noise_std`, source ``difference``), with the quantisation steps seen."""
    out = []
    for d in logs:
        steps = [quantisation_step(d.y[:, c]) for c in range(d.y.shape[1])]
        if cfg.noise_std is not None:
            s = np.asarray(cfg.noise_std, dtype=float)
            if s.shape != (d.y.shape[1],) or np.any(s <= 0):
                raise ValidationError("noise_std", f"expected {d.y.shape[1]} positive values, got {cfg.noise_std}")
            out.append(white_noise_model(s, "given", "GapConfig.noise_std", steps))
        else:
            out.append(white_noise_model(estimate_noise_std(d.y), "difference", "white, of the model-free standard "
                                         "deviation of each log's high-order differences", steps))
    return out


def _predict_all(fam: ModelFamily, theta: NDArray[np.float64], logs: Sequence[GapData],
                 sig: Sequence[NoiseModel | NDArray[np.float64]], cfg: GapConfig) -> list[Prediction]:
    out = []
    for d, s in zip(logs, sig):
        nm = s if isinstance(s, NoiseModel) else None
        out.append(predict(fam, theta, d, nm.std if nm is not None else np.asarray(s, dtype=float),
                           segment_samples=max(8, int(round(cfg.segment_s / d.Ts))),
                           nonlinear_steps=cfg.nonlinear_steps, noise=nm))
    return out


def _least_squares_multistart(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                              cand: Sequence[NDArray[np.float64]], lo: NDArray[np.float64], span: NDArray[np.float64],
                              diff_step: NDArray[np.float64], cfg: GapConfig
                              ) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """Rank ``cand`` by their cost, refine the ``cfg.n_starts`` best by bounded least squares (on the unit
    box ``z``): the best ``z``, its cost and the best-ranked start's ``z``."""
    q = lo.size
    costs = []
    for s in cand:
        r = resid((s - lo) / span)
        costs.append(float(r @ r))
    order = np.argsort(costs)[: max(1, cfg.n_starts)]
    best_z, best_c = None, math.inf
    for i in order:
        z0 = np.clip((cand[i] - lo) / span, 1e-9, 1 - 1e-9)
        sol = scipy.optimize.least_squares(resid, z0, bounds=(np.zeros(q), np.ones(q)), method="trf",
                                           diff_step=np.asarray(diff_step, float), max_nfev=cfg.max_nfev,
                                           x_scale=1.0)
        c = 2.0 * float(sol.cost)
        if c < best_c:
            best_z, best_c = sol.x, c
        if costs[i] < best_c:
            best_z, best_c = z0, costs[i]
    z_start = np.clip((cand[order[0]] - lo) / span, 1e-9, 1 - 1e-9)
    return best_z, best_c, z_start


def _simplex_polish(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]], z: NDArray[np.float64],
                    cost: float) -> tuple[NDArray[np.float64], float]:
    """Nelder-Mead from ``z`` on the unit box (initial simplex: 20 % of each range, towards the box's inside),
    ``10 q`` evaluations; the better of its end and ``(z, cost)``. Derivative-free, so it follows a valley of
    a nonsmooth cost where a finite-difference Jacobian stalls (on the rig's backlash log of 0.8 deg,
    from 0.65 deg: 0.801 deg in 40 evaluations; a 5 % simplex needed 80)."""
    q = z.size

    def f(x: NDArray[np.float64]) -> float:
        r = resid(np.clip(x, 0.0, 1.0))
        return float(r @ r)

    z = np.clip(np.asarray(z, float), 0.0, 1.0)
    simplex = np.vstack([z] + [z + 0.2 * np.where(z[i] < 0.5, 1.0, -1.0) * np.eye(q)[i] for i in range(q)])
    res = scipy.optimize.minimize(f, z, method="Nelder-Mead",
                                  options={"maxfev": 10 * q, "initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-6})
    if np.isfinite(res.fun) and res.fun < cost:
        return np.clip(res.x, 0.0, 1.0), float(res.fun)
    return z, cost


def _scalar_polish(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]], theta: NDArray[np.float64],
                   best_c: float, best_z: NDArray[np.float64], z0_best: NDArray[np.float64], lo: NDArray[np.float64],
                   hi: NDArray[np.float64], span: NDArray[np.float64], names: Sequence[str]
                   ) -> tuple[NDArray[np.float64], float]:
    """Bounded scalar searches on the parameters least squares barely moved from their start (a
    piecewise-flat cost: stick/slip, backlash on a time grid), one at a time, the others fixed: within a
    factor 2 of the value (a parameter fitted as its base-10 logarithm, ``*.log10_*``: within log10(2))."""
    theta = theta.copy()
    log_scaled = [n.rpartition(".")[2].startswith("log10_") for n in names]
    for j in range(theta.size):
        if abs(float(best_z[j]) - float(z0_best[j])) >= 1e-3 or (theta[j] <= 0 and not log_scaled[j]):
            continue
        if log_scaled[j]:
            a, b = max(lo[j], theta[j] - math.log10(2.0)), min(hi[j], theta[j] + math.log10(2.0))
        else:
            a, b = max(lo[j], theta[j] / 2), min(hi[j], theta[j] * 2)

        def cost_j(x: float, j: int = j) -> float:
            th = theta.copy()
            th[j] = x
            r = resid((th - lo) / span)
            return float(r @ r)

        res = scipy.optimize.minimize_scalar(cost_j, bounds=(a, b), method="bounded",
                                             options={"xatol": 1e-3 * (1.0 if log_scaled[j] else theta[j]),
                                                      "maxiter": 12})
        if res.fun < best_c:
            theta[j], best_c = float(res.x), float(res.fun)
    return theta, best_c


@dataclass(frozen=True)
class _Box:
    """The bounds of a fit's parameters (``span`` = ``hi - lo``, 1 where they coincide), their finite-difference
    steps and names."""

    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    span: NDArray[np.float64]
    diff_step: NDArray[np.float64]
    names: tuple[str, ...]

    def part(self, idx: NDArray[np.int64]) -> "_Box":
        return _Box(self.lo[idx], self.hi[idx], self.span[idx], self.diff_step[idx], tuple(self.names[i] for i in idx))


def _fit_in_box(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]], cand: Sequence[NDArray[np.float64]],
                box: _Box, cfg: GapConfig, smooth: bool) -> tuple[NDArray[np.float64], float]:
    """Multi-start least squares from ``cand`` on the unit box of ``box``, then the polish (scalar searches for a
    smooth family, Nelder-Mead for a nonsmooth one; see :func:`fit_candidate`): ``theta`` and its cost."""
    best_z, best_c, z0_best = _least_squares_multistart(resid, cand, box.lo, box.span, box.diff_step, cfg)
    if smooth:
        return _scalar_polish(resid, box.lo + np.clip(best_z, 0.0, 1.0) * box.span, best_c, best_z, z0_best, box.lo,
                              box.hi, box.span, box.names)
    z, c = _simplex_polish(resid, best_z, best_c)
    return box.lo + z * box.span, c


def _fit_nested(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]], cand: Sequence[NDArray[np.float64]],
                box: _Box, neutral: NDArray[np.float64], ext: tuple[int, ...], cfg: GapConfig, smooth: bool,
                base_cost: float | None) -> NDArray[np.float64]:
    """Fit a family whose parameters ``ext`` extend a nested form (given back by their ``neutral`` values).

    The nested form first, from the starts whose extension is neutral. Then every parameter is fitted from all
    the starts (the extension's among them, as without a nested form) when the nested form removed at least
    ``cfg.extension_gate`` of ``base_cost`` (the cost at ``neutral`` when not given), or when one of the
    extension's starts placed at the nested optimum lowers its cost by more than BIC charges for the extension
    (``log n`` per parameter, ``n`` residual values); the better of the two fits is kept. The nested form costs what it cost before the
    extension existed; the extension is paid for where the data ask for it (friction's pre-sliding: the rigid
    stick first). A scan alone does not find it: on the LuGre log 8102 no extension start at the rigid stick's
    optimum lowers its cost (its breakaway torque, 0.093 N m, is inflated to mimic the bristles), while the
    joint fit from the grid reaches 3 % of it."""
    q = box.lo.size
    idx_e = np.asarray(ext, dtype=np.int64)
    free = np.setdiff1d(np.arange(q), idx_e)
    z_neutral = (neutral - box.lo) / box.span
    is_nested = [bool(np.allclose(c[idx_e], neutral[idx_e])) for c in cand]

    def resid_free(zf: NDArray[np.float64]) -> NDArray[np.float64]:
        z = z_neutral.copy()
        z[free] = zf
        return resid(z)

    nested = [c[free] for c, k in zip(cand, is_nested) if k] or [c[free] for c in cand]
    th_free, cost = _fit_in_box(resid_free, nested, box.part(free), cfg, smooth)
    theta = neutral.copy()
    theta[free] = th_free
    trials = []
    for c, k in zip(cand, is_nested):
        if not k:
            t = theta.copy()
            t[idx_e] = c[idx_e]
            if not any(np.array_equal(t, u) for u in trials):
                trials.append(t)
    if not trials:
        return theta
    if base_cost is None:
        r = resid(z_neutral)
        base_cost = float(r @ r)
    wanted = cost <= (1.0 - cfg.extension_gate) * base_cost
    for t in ([] if wanted else trials):
        r = resid((t - box.lo) / box.span)
        if float(r @ r) < cost - idx_e.size * math.log(max(r.size, 2)):
            wanted = True
            break
    if not wanted:
        return theta
    th_full, c_full = _fit_in_box(resid, cand, box, cfg, smooth)
    return th_full if c_full < cost else theta


def fit_candidate(family: ModelFamily, train: Sequence[GapData], test: Sequence[GapData], cfg: GapConfig = GapConfig(), *,
                  train_sigma: Sequence[NoiseModel | NDArray[np.float64]] | None = None,
                  test_sigma: Sequence[NoiseModel | NDArray[np.float64]] | None = None,
                  starts: Sequence[NDArray[np.float64]] | None = None, effects: tuple[str, ...] = (),
                  smooth: bool = True, base_cost: float | None = None) -> CandidateFit:
    """Fit a family's parameters on ``train`` (bounded least squares) and score it on ``test``.

    Parameters
    ----------
    family : ModelFamily
    train, test : sequences of GapData
    cfg : GapConfig
    train_sigma, test_sigma : sequences of NoiseModel or (p,) arrays, optional
        Noise models (or white standard deviations) per log (estimated when omitted).
    starts : sequence of (q,) arrays, optional
        Starting points (default ``family.starts({})``); the ``cfg.n_starts`` best by initial cost are refined.
        With a family ``extension`` (parameters extending a nested form, :class:`smpc.gap.family.ModelFamily`)
        the nested form is fitted from the starts whose extension is neutral, and the others' extension values
        are tried at its optimum (:func:`_fit_nested`).
    base_cost : float, optional
        The base model's training cost (sum of squared normalised residuals), against which
        ``cfg.extension_gate`` is judged; default: the family's cost at ``initial``.
    effects : tuple of str
        Label of the candidate.
    smooth : bool
        The family's outputs depend smoothly on ``theta`` (:meth:`CandidateLibrary.effect_is_smooth`). For a
        nonsmooth one (stick/slip, backlash) the finite-difference Jacobian of least squares is unreliable and
        it may stop short in a valley the parameters trade along (on the rig's backlash log of 0.8 deg it
        stopped at 0.65 deg with the inertia just above J_hub, 18 % above the least cost), so a Nelder-Mead
        search of ``10 q`` evaluations follows it (:func:`_simplex_polish`) instead of the scalar searches a
        smooth family gets (:func:`_scalar_polish`, on the parameters least squares barely moved): on the
        independent benchmark's backlash logs m0/s1-s3 the scalar searches before Nelder-Mead ended at
        closures 0.913, 0.818, 0.945, Nelder-Mead alone at 0.938, 0.902, 0.951 in half the time.

    Returns
    -------
    CandidateFit
    """
    t0 = time.perf_counter()
    ts = list(train_sigma) if train_sigma is not None else _sigmas(train, cfg)
    vs = list(test_sigma) if test_sigma is not None else _sigmas(test, cfg)
    lo, hi = np.asarray(family.lower, float), np.asarray(family.upper, float)
    q = lo.size
    span = np.where(hi > lo, hi - lo, 1.0)
    nfev = 0

    def resid(z: NDArray[np.float64]) -> NDArray[np.float64]:
        nonlocal nfev
        nfev += 1
        th = lo + np.clip(z, 0.0, 1.0) * span
        return np.concatenate([p.residual.ravel() for p in _predict_all(family, th, train, ts, cfg)])

    if q == 0:
        theta = np.zeros(0)
    else:
        cand = [np.clip(np.asarray(s, float), lo, hi) for s in (starts if starts else family.starts({}))]
        box = _Box(lo, hi, span, np.asarray(family.diff_step, float), tuple(family.param_names))
        ext = tuple(getattr(family, "extension", ()))
        if ext:
            theta = _fit_nested(resid, cand, box, np.clip(np.asarray(family.initial, float), lo, hi), ext, cfg, smooth,
                                base_cost)
        else:
            theta, _ = _fit_in_box(resid, cand, box, cfg, smooth)
    tr = _predict_all(family, theta, train, ts, cfg)
    te = _predict_all(family, theta, test, vs, cfg)
    n_tr = sum(p.n_values for p in tr)
    sse = sum(p.sse for p in tr)
    names = tuple(family.param_names)
    return CandidateFit(effects, {k: float(v) for k, v in zip(names, theta)}, theta, pooled_gap(tr), pooled_gap(te),
                        float(sse + q * math.log(n_tr)), nfev, time.perf_counter() - t0, tuple(te))


def _flagged_energies(loc: Localization, preds: Sequence[Prediction], spec: Any) -> list[tuple[str, float]]:
    """``(label, held-out excess energy)`` of what the localisation flagged, in report order: each
    flagged band (``band NAME CHANNEL``), regime (``regime NAME``) and whitened channel (``channel
    CH``, sorted); ``overall`` (the pooled gap) when only windows were flagged. :func:`_improvements`
    compares two of these; the base's is computed once per localisation, not once per candidate."""
    out: list[tuple[str, float]] = []
    names = preds[0].data.output_names
    for f in loc.flagged("band"):
        band = (float(f.details["f_lo_hz"]), float(f.details["f_hi_hz"]))
        out.append((f"band {f.name} {f.channel}", float(band_energy(preds, band, names.index(f.channel))[0])))
    regs = loc.flagged("regime")
    if regs:
        re_ = regime_energy(preds, spec)
        out += [(f"regime {f.name}", float(re_.get(f.name, (math.nan, 0))[0])) for f in regs]
    chans = sorted({f.channel for f in loc.flagged() if f.kind in ("whiteness", "input_xcorr")})
    if chans:
        g = _channel_gaps(preds)
        out += [(f"channel {ch}", float(g[names.index(ch)])) for ch in chans]
    if not out:  # only windows were flagged: the overall gap stands for them
        out.append(("overall", float(pooled_gap(preds))))
    return out


def _improvements(loc: Localization, before: list[tuple[str, float]], after: Sequence[Prediction], spec: Any,
                  cfg: GapConfig) -> tuple[str, ...]:
    """Flagged bands, regimes and channels (:func:`_flagged_energies` of the base, ``before``) whose
    held-out excess energy falls by ``improve_fraction`` with ``after``."""
    now = dict(_flagged_energies(loc, after, spec))
    return tuple(label for label, b in before
                 if math.isfinite(b) and b > 1 and (b - now[label]) / (b - 1) >= cfg.improve_fraction)


_channel_gaps = channel_gaps


def _material_channels(loc: Localization, before: Sequence[Prediction], floor: float,
                       cfg: GapConfig) -> dict[int, tuple[str, float, float]]:
    """Flagged channels whose held-out excess over ``floor`` is at least ``cfg.channel_min_excess``:
    ``{index: (name, gap before, excess)}`` (computed once per diagnosis)."""
    names = before[0].data.output_names
    flagged = {f.channel for f in loc.flagged() if f.channel in names}
    b = _channel_gaps(before)
    return {c: (ch, float(b[c]), float(b[c]) - floor) for c, ch in enumerate(names)
            if ch in flagged and float(b[c]) - floor >= cfg.channel_min_excess}


def _channel_closure(material: dict[int, tuple[str, float, float]],
                     after: Sequence[Prediction]) -> dict[str, float]:
    """Share of each material channel's excess (:func:`_material_channels`) closed by ``after``."""
    if not material:
        return {}
    a = _channel_gaps(after)
    return {ch: (b - float(a[c])) / ex for c, (ch, b, ex) in material.items()}


def _closure(before: float, after: float, floor: float) -> float:
    d = before - floor
    return float((before - after) / d) if d > 0 else 0.0


def diagnose(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary,
             cfg: GapConfig = GapConfig(), noise: NoiseModel | None = None) -> GapDiagnosis:
    """Where the gap lies, which candidate effect causes it, how far it shrinks.

    Parameters
    ----------
    train : sequence of GapData
        Training logs (the fits).
    test : sequence of GapData
        Held-out logs (other experiments): ranking, acceptance and the gap numbers.
    library : CandidateLibrary
    cfg : GapConfig
    noise : NoiseModel, optional
        The channels' noise from a log at rest (:func:`smpc.gap.noise.noise_from_rest`); default: estimated from
        the logs (``cfg.noise_model``).

    Returns
    -------
    GapDiagnosis
    """
    t0 = time.perf_counter()
    _check_logs(train, test)
    if noise is not None and len(noise.channels) != train[0].y.shape[1]:
        raise ValidationError("noise", f"expected a model of {train[0].y.shape[1]} channels, got {len(noise.channels)}")
    stages: dict[str, float] = {}
    b = _baseline(train, test, library, cfg, noise, stages)
    train, test = b.train, b.test  # without narrowband pickup, where the baseline found and removed some
    gap = b.loc.significant and b.is_material
    t1 = time.perf_counter()
    fits, ranked = _rank_candidates(train, test, library, cfg, b) if gap or cfg.rank_without_gap else ({}, [])
    stages["candidates"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    v = _Verdict(final_preds=list(b.base_te))
    if b.loc.significant and not b.is_material:
        ch, ex = max(b.excess.items(), key=lambda kv: kv[1])
        v.reason = (f"the held-out gap ({b.gap_before:.4g}) has no material excess over the noise floor ({b.floor:.3g}; "
                    f"the largest, on {ch}, is {ex:.3g} < {cfg.material_excess:g} floor units): the {len(b.remarks)} "
                    "flagged localisation test(s) detect structure in a residual at the floor (see remarks), not a gap"
                    + ("" if cfg.rank_without_gap else "; no candidate fitted (GapConfig.rank_without_gap)"))
    elif b.loc.significant:
        _single_effect(library, cfg, b, fits, ranked, v)
        if v.verdict not in ("none", "unexplained"):
            # a verdict judged at a chaotic model's horizon: no further effect is added on the standard segments,
            # where the residual it leaves is the chaos's, not another effect's
            _forward_selection(train, test, library, cfg if v.horizon is None else dataclasses.replace(cfg, max_effects=1),
                               b, fits, ranked, v)
    elif not cfg.rank_without_gap:
        v.reason += "; no candidate fitted (GapConfig.rank_without_gap)"
    stages["selection"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    detectable = detectable_excess(b.base_te, cfg.alpha, cfg.material_excess)
    power = _power(train, test, library, cfg, b, detectable) if cfg.power and v.verdict == "none" else None
    if power is not None:
        _power_verdict(power, detectable, v)
    stages["power"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    answer = None
    if v.verdict not in ("none", "unexplained", "inconclusive"):
        hz = v.horizon
        answer = _answer(library, tuple(s.effect for s in v.steps), train, b.ts,
                         b.base_te if hz is None else hz.base_te,
                         v.final_preds if hz is None else list(hz.fit.test_predictions),
                         b.floor if hz is None else hz.floor, v.form_mismatch,
                         v.steps[-1].params if hz is None else hz.fit.params,
                         cfg if hz is None else dataclasses.replace(cfg, segment_s=hz.segment_s))
    stages["answer"] = time.perf_counter() - t1
    return GapDiagnosis(METRIC, b.gap_before, b.floor, pooled_gap(b.base_tr), b.loc.significant, v.verdict,
                        tuple(ranked), tuple(s.effect for s in v.steps), tuple(v.steps), tuple(v.confounded),
                        v.separating, b.loc, v.loc_after, tuple(b.base_te), tuple(v.final_preds),
                        time.perf_counter() - t0, v.reason, b.is_material, b.remarks, v.form_mismatch,
                        answer.remaining_excess if answer is not None else None, answer,
                        v.horizon.as_dict() if v.horizon is not None else None, b.noise, detectable, power,
                        {k: float(x) for k, x in stages.items()})


def _power(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
           b: _Baseline, detectable: dict[str, float]) -> dict[str, Any]:
    """The power of a ``none`` (:mod:`smpc.gap.power`): the training logs' detectable excess and, for each effect
    the library gives a smallest physical size (optional ``smallest_effect(effect) -> theta | None``), the
    excess it would leave on each log set and whether that reaches the detectable excess on some channel of both.
    The training logs count too: an effect they cannot show could not be fitted had the held-out gap been there."""
    det_tr = detectable_excess(b.base_tr, cfg.alpha, cfg.material_excess)
    out: dict[str, Any] = {"train_detectable": det_tr, "effects": {}}
    smallest = getattr(library, "smallest_effect", None)
    if smallest is None:
        return out
    cfg1 = dataclasses.replace(cfg, nonlinear_steps=1)  # an estimate of a size: one Gauss-Newton step is enough
    for eid in library.effect_ids:
        theta = smallest(eid)
        if theta is None:
            continue
        fam = library.family((eid,))
        ex_tr = effect_excess(b.base_tr, _predict_all(fam, np.asarray(theta, float), train, b.ts, cfg1))
        ex_te = effect_excess(b.base_te, _predict_all(fam, np.asarray(theta, float), test, b.vs, cfg1))
        seen = (any(ex_tr[c] >= det_tr[c] for c in det_tr) and any(ex_te[c] >= detectable[c] for c in detectable))
        out["effects"][eid] = {"train": ex_tr, "held_out": ex_te, "visible": bool(seen),
                               "params": dict(zip(fam.param_names, map(float, theta)))}
    return out


def _power_verdict(power: dict[str, Any], detectable: dict[str, float], v: _Verdict) -> None:
    """``none`` stays ``none`` (with what the logs could have shown) where the training and the held-out logs could
    each show every effect of the library at its smallest physical size; otherwise ``inconclusive``, naming those
    they could not show (too short or too weakly excited: the held-out logs cannot rule them out, or the training
    logs could not fit them)."""
    eff = power["effects"]
    det = ", ".join(f"{ch} {x:.3g}" for ch, x in detectable.items())
    hidden = sorted(e for e, r in eff.items() if not r["visible"])
    if hidden:
        worst = min(hidden, key=lambda e: min(max(eff[e]["train"].values()), max(eff[e]["held_out"].values())))
        v.verdict = "inconclusive"
        v.reason = (f"no material gap, but these logs could not have shown {len(hidden)} of the library's {len(eff)} "
                    f"effects at their smallest physical size ({', '.join(hidden)}; {worst} would leave "
                    f"{max(eff[worst]['train'].values()):.3g} floor units on the training logs against a detectable "
                    f"{max(power['train_detectable'].values()):.3g} and {max(eff[worst]['held_out'].values()):.3g} on "
                    f"the held-out logs against {max(detectable.values()):.3g}): log longer or more strongly excited "
                    "experiments")
        return
    v.reason += (f"; the held-out logs detect an excess of {det} floor units (detectable), and the logs would have "
                 f"shown each of the library's {len(eff)} effects at its smallest physical size" if eff else
                 f"; the held-out logs detect an excess of {det} floor units (detectable)")


def _check_logs(train: Sequence[GapData], test: Sequence[GapData]) -> None:
    if not train:
        raise ValidationError("train", "need at least one training log")
    if not test:
        raise ValidationError("test", "need at least one held-out log (another experiment)")
    names = train[0].output_names
    for d in list(train) + list(test):
        if d.output_names != names:
            raise ValidationError("test", f"log {d.name} has channels {d.output_names}, expected {names}")


@dataclass
class _Baseline:
    """The base model's predictions and what the localisation made of them (one diagnosis)."""

    ts: list[NoiseModel]
    vs: list[NoiseModel]
    base_tr: list[Prediction]
    base_te: list[Prediction]
    loc: Localization
    loc_kw: dict[str, Any]
    gap_before: float
    floor: float
    bic_base: float
    hints: Any
    material: dict[str, Any]
    excess: dict[str, float]
    is_material: bool
    remarks: tuple[str, ...]
    base_energies: list[tuple[str, float]]
    noise: dict[str, Any] = field(default_factory=dict)
    train: list[GapData] = field(default_factory=list)
    test: list[GapData] = field(default_factory=list)


@dataclass
class _Verdict:
    """The verdict as it is being decided (mutable while :func:`diagnose` runs)."""

    verdict: str = "none"
    reason: str = "the localisation flagged nothing: the gap is at the noise floor"
    form_mismatch: bool = False
    confounded: list[tuple[str, str]] = field(default_factory=list)
    separating: dict[str, str] = field(default_factory=dict)
    steps: list[SelectionStep] = field(default_factory=list)
    final_preds: list[Prediction] = field(default_factory=list)
    loc_after: Localization | None = None
    horizon: _Horizon | None = None


@dataclass(frozen=True)
class _Horizon:
    """A chaotic candidate judged on segments of its predictability horizon (:func:`_judged_at_horizon`)."""

    segment_s: float
    unpredictable: int
    segments: int
    fit: CandidateFit
    base_te: list[Prediction]
    base_energies: list[tuple[str, float]]
    gap_before: float
    floor: float
    closure: float

    def as_dict(self) -> dict[str, Any]:
        return {"segment_s": self.segment_s, "unpredictable_segments": self.unpredictable, "segments": self.segments,
                "gap_before": self.gap_before, "gap_after": self.fit.test_gap, "gap_floor": self.floor,
                "closure_to_floor": self.closure, "params": dict(self.fit.params),
                "closure_per_experiment": experiment_closure(self.base_te, self.fit.test_predictions)}


def _baseline(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
              noise_log: NoiseModel | None = None, stages: dict[str, float] | None = None) -> _Baseline:
    """The base model on every log under the chosen noise model (:func:`smpc.gap.floor.choose_noise`), the
    localisation of its residuals, the gap, the floor, the materiality (marginal and whitened excess), the hints."""
    stages = {} if stages is None else stages
    t0 = time.perf_counter()
    names = train[0].output_names
    ts, vs = _sigmas(train, cfg), _sigmas(test, cfg)
    base = library.family(())
    th0 = np.asarray(base.initial, float)
    base_tr = _predict_all(base, th0, train, ts, cfg)
    base_te = _predict_all(base, th0, test, vs, cfg)
    ev: dict[str, Any] = {}
    lines = find_lines(base_tr + base_te) if cfg.noise_std is None and cfg.noise_model == "auto" else []
    if lines:  # narrowband pickup: removed from the logs, reported with the noise model
        logs, ev["lines"] = remove_lines(list(train) + list(test), base_tr + base_te, lines)
        train, test = logs[:len(train)], logs[len(train):]
        ts, vs = _sigmas(train, cfg), _sigmas(test, cfg)
        base_tr = _predict_all(base, th0, train, ts, cfg)
        base_te = _predict_all(base, th0, test, vs, cfg)
    if cfg.noise_std is None or noise_log is not None:
        def repredict(models: list[NoiseModel]) -> list[Prediction]:
            return _predict_all(base, th0, list(train) + list(test), models, cfg)

        models, preds, ev_noise = choose_noise(base_tr + base_te, ts + vs, cfg.noise_model, noise_log,
                                               cfg.material_excess, repredict, len(train), cfg.alpha)
        ev.update(ev_noise)
        ts, vs = models[:len(train)], models[len(train):]
        base_tr, base_te = preds[:len(train)], preds[len(train):]
    summary = noise_summary(ts + vs, list(train) + list(test), ev)
    stages["noise"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    loc_kw = dict(alpha=cfg.alpha, correction=cfg.correction, margin=cfg.margin)
    loc = localize(base_tr + base_te, library.regimes, **loc_kw)
    gap_before = pooled_gap(base_te)
    floor = noise_floor_gap(base_te)
    peak: dict[str, float] = {}
    for c, ch in enumerate(names):
        f = residual_peak_hz(base_tr, c)
        if f:
            peak[ch] = f
    excess = channel_excess(base_te, floor)
    if not all(m.white for m in vs):
        # coloured noise: each channel against its own floor (the state fit absorbs more of a low-pass channel's
        # noise); a noise model fitted to the quiet windows leaves a gap in the other windows above it, so the
        # whitened residual's excess over its own floor counts as well
        ex = channel_excess_all(base_te)
        excess = {ch: float(ex[c]) for c, ch in enumerate(names)}
    out = _Baseline(ts, vs, base_tr, base_te, loc, loc_kw, gap_before, floor, sum(p.sse for p in base_tr),
                    library.hints(peak), _material_channels(loc, base_te, floor, cfg) if loc.significant else {},
                    excess, max(excess.values()) >= cfg.material_excess,
                    tuple(finding_remarks(loc)) if loc.significant else (),
                    _flagged_energies(loc, base_te, library.regimes) if loc.significant else [], summary,
                    list(train), list(test))
    stages["baseline"] = time.perf_counter() - t0
    return out


def _rank_candidates(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                     b: _Baseline) -> tuple[dict[str, CandidateFit], list[RankedEffect]]:
    """Every single effect fitted and ranked by its held-out gap (with BIC, improvements, closures)."""
    channels_of = getattr(library, "effect_channels", lambda effect: None)
    is_shape = getattr(library, "param_is_shape", lambda name: False)
    smooth_of = getattr(library, "effect_is_smooth", lambda effect: False)
    loc, gap_before, floor = b.loc, b.gap_before, b.floor
    fits: dict[str, CandidateFit] = {}
    ranked: list[RankedEffect] = []
    for eid in library.effect_ids:
        fam = library.family((eid,))
        fit = fit_candidate(fam, train, test, cfg, train_sigma=b.ts, test_sigma=b.vs, starts=fam.starts(b.hints),
                            effects=(eid,), smooth=smooth_of(eid), base_cost=b.bic_base)
        fits[eid] = fit
        imp = _improvements(loc, b.base_energies, fit.test_predictions, library.regimes, cfg) if loc.significant else ()
        wins = fit.bic < b.bic_base
        shrink = 1.0 - fit.test_gap / gap_before if gap_before > 0 else 0.0
        acc = bool(loc.significant and fit.test_gap < gap_before and wins and imp)
        chc = _channel_closure(b.material, fit.test_predictions)
        reach = channels_of(eid)
        # a channel outside the effect's physical reach whose excess the fit closes anyway (>= min_closure) was
        # the base's echo of the other channels (the segment states are fitted to all of them): reached
        unreached = tuple(ch for ch, c in chc.items() if reach is not None and ch not in reach and c < cfg.min_closure)
        ranked.append(RankedEffect(eid, fit.test_gap, shrink, _closure(gap_before, fit.test_gap, floor), fit.params,
                                   fit.bic, fit.bic - b.bic_base, wins, imp, acc, fit.seconds, chc, unreached,
                                   tuple(parameters_at_bound(fam, fit.theta, is_shape, cfg.bound_tol))))
    ranked.sort(key=lambda r: r.gap_after)
    return fits, ranked


def _single_effect(library: CandidateLibrary, cfg: GapConfig, b: _Baseline, fits: dict[str, CandidateFit],
                   ranked: list[RankedEffect], v: _Verdict) -> None:
    """The best accepted single effect (confounded ones named with their separating experiment), or why
    none is the cause; a nonsmooth effect that closes most of the gap may be a partial (form_mismatch) answer."""
    v.verdict = "unexplained"
    floor, gap_before = b.floor, b.gap_before
    accepted_rows = [r for r in ranked if r.accepted]
    if not accepted_rows:
        v.reason = "no candidate lowers the held-out gap, wins on BIC and improves what the localisation flagged"
        return
    best = accepted_rows[0]
    tol = cfg.confound_tol * max(best.gap_after - floor, 0.0) + 1e-3 * max(gap_before - floor, 0.0)
    group = [r for r in accepted_rows if r.gap_after - best.gap_after <= tol]
    for r in group[1:]:
        v.confounded.append((best.effect, r.effect))
        v.separating[f"{best.effect}|{r.effect}"] = library.separating_experiment(best.effect, r.effect)
    choice = confounded_choice(group)
    smooth = bool(getattr(library, "effect_is_smooth", lambda effect: False)(choice.effect))
    closure, fit, base_te, energies, at = choice.closure, fits[choice.effect], b.base_te, b.base_energies, ""
    if not smooth and closure < cfg.min_closure and not choice.cannot_reach and cfg.horizon_halvings > 0:
        hz = _judged_at_horizon(library, cfg, b, fit, choice.effect)
        if hz is not None:
            v.horizon = hz
            closure, fit, base_te, energies = hz.closure, hz.fit, hz.base_te, hz.base_energies
            at = (f" on segments of {1e3 * hz.segment_s:.4g} ms, its predictability horizon (the fitted model is "
                  f"chaotic: a displacement of {cfg.horizon_eps:g} of its state scale reaches the noise floor within "
                  f"{hz.unpredictable} of {hz.segments} held-out segments of {cfg.segment_s:g} s, over which it closes "
                  f"{100 * choice.closure:.1f} %)")
    why = ""
    checked = not smooth and closure >= cfg.partial_closure and not choice.cannot_reach
    if checked and (closure < cfg.min_closure or v.horizon is not None):
        # a partial answer, or a verdict reached only at the horizon: the physical tests must hold too
        checked, why = _form_mismatch(library, (choice.effect,), fit, b.loc, base_te, energies, cfg,
                                      cfg.partial_closure)
    if checked and closure < cfg.min_closure:
        v.verdict, v.form_mismatch = choice.effect, True
        v.reason = (f"{choice.effect} (a nonsmooth effect) closes {100 * closure:.1f} % of the gap down to the "
                    f"noise floor{at} (< {100 * cfg.min_closure:.0f} %, >= {100 * cfg.partial_closure:.0f} %); its "
                    "closure holds on every held-out experiment, every flagged structure closes and no physical "
                    "parameter sits at a bound: the right effect in a form the library does not have exactly "
                    "(form_mismatch)")
    elif closure < cfg.min_closure or (v.horizon is not None and not checked):
        v.reason = (f"the best accepted candidate, {choice.effect}, closes {100 * closure:.1f} % of the gap "
                    f"down to the noise floor{at}" + (f" (< {100 * cfg.min_closure:.0f} %)" if closure < cfg.min_closure
                                                      else "") + (f", and {why}" if why else "")
                    + ": at most part of the cause")
    elif choice.cannot_reach:
        v.reason = (f"the best accepted candidate, {choice.effect}, closes {100 * closure:.1f} % of the pooled "
                    f"gap but cannot act on {', '.join(choice.cannot_reach)}, where the localisation flagged "
                    "structure: it is not the cause")
    else:
        v.verdict = choice.effect
        v.reason = (f"{choice.effect} is accepted (lower held-out gap, lower BIC, improves what was flagged) and "
                    f"closes {100 * closure:.1f} % of the gap down to the noise floor{at}"
                    + ("; its closure holds on every held-out experiment and every flagged structure closes there"
                       if v.horizon is not None else ""))


def _judged_at_horizon(library: CandidateLibrary, cfg: GapConfig, b: _Baseline, fit: CandidateFit,
                       eid: str) -> _Horizon | None:
    """The fitted candidate ``eid`` and the base on the held-out logs over segments no longer than the
    candidate's predictability horizon (:mod:`smpc.gap.horizon`); ``None`` when it is not chaotic there."""
    fam = library.family((eid,))
    preds = list(fit.test_predictions)
    hs = [predictability_horizons(fam, fit.theta, p, eps=cfg.horizon_eps)[0] for p in preds]
    L = min(p.length for p in preds)
    Lh = horizon_length(np.concatenate(hs), L, max_halvings=cfg.horizon_halvings)
    if Lh is None:
        return None
    cfg_h = dataclasses.replace(cfg, segment_s=round(Lh * preds[0].data.Ts, 12))
    test = [p.data for p in preds]
    base = library.family(())
    base_te = _predict_all(base, np.asarray(base.initial, float), test, b.vs, cfg_h)
    # refitted on the training logs over the same segments, from the standard fit: over longer ones the
    # chaotic segments' residual, which no parameter can remove, dominates the cost the fit follows
    fit_h = fit_candidate(fam, [p.data for p in b.base_tr], test, cfg_h, train_sigma=b.ts, test_sigma=b.vs,
                          starts=[fit.theta], effects=fit.effects, smooth=False)
    gb, fl = pooled_gap(base_te), noise_floor_gap(base_te)
    unpredictable = int(sum(np.count_nonzero(h < p.length) for h, p in zip(hs, preds)))
    return _Horizon(cfg_h.segment_s, unpredictable, sum(p.starts.size for p in preds), fit_h, base_te,
                    _flagged_energies(b.loc, base_te, library.regimes), gb, fl, _closure(gb, fit_h.test_gap, fl))


def confounded_choice(group: Sequence[RankedEffect]) -> RankedEffect:
    """The verdict among candidates the held-out data cannot tell apart.

    One whose physical parameters sit inside their ranges comes before one that stretches a parameter to
    its physical limit (a wrong effect mimicking another does that: measured on the independent benchmark,
    a cable spring with its damping at the 0.05 N m s/rad bound stood in for Coulomb friction, 87.1 against
    friction's 87.9 % closure); then the fewest fitted parameters (the simplest model within the noise of
    the best), then the lowest BIC.
    """
    return min(group, key=lambda r: (bool(r.at_bound), len(r.params), r.bic))


def _forward_selection(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                       b: _Baseline, fits: dict[str, CandidateFit], ranked: list[RankedEffect], v: _Verdict) -> None:
    """Greedy forward selection from the single-effect verdict: add the screened effect that lowers the held-out
    gap most while the localisation still flags structure, BIC falls and the flagged structure improves; then
    the final model's smooth-effect check (form_mismatch or unexplained) and its localisation."""
    floor, gap_before = b.floor, b.gap_before
    current = (v.verdict,)
    cur_fit = fits[v.verdict]
    v.steps.append(SelectionStep(current, v.verdict, cur_fit.test_gap, 1 - cur_fit.test_gap / gap_before,
                                 _closure(gap_before, cur_fit.test_gap, floor), cur_fit.params))
    screened = [r.effect for r in ranked if r.effect != v.verdict and r.wins_ic and r.shrink > 0.05][: cfg.screen_top]
    while len(current) < cfg.max_effects and screened:
        added = _best_addition(train, test, library, cfg, b, current, cur_fit, screened)
        if added is None:
            break
        fit, eid = added
        current = current + (eid,)
        cur_fit = fit
        screened.remove(eid)
        v.steps.append(SelectionStep(current, eid, fit.test_gap, 1 - fit.test_gap / gap_before,
                                     _closure(gap_before, fit.test_gap, floor), fit.params))
    smooth_of = getattr(library, "effect_is_smooth", lambda effect: False)
    if all(smooth_of(e) for e in current) and cur_fit.test_gap > cfg.margin * floor:
        ok, why = _form_mismatch(library, current, cur_fit, b.loc, b.base_te, b.base_energies, cfg)
        lead = (f"the best model the library offers, base + {' + '.join(current)} (smooth effects), closes "
                f"{100 * v.steps[-1].closure:.1f} % of the gap but leaves a held-out gap of {cur_fit.test_gap:.4g}, "
                f"above {cfg.margin:g} x the noise floor ({floor:.3g})")
        if ok:
            v.form_mismatch = True
            v.reason = (f"{lead}; its closure holds on every held-out experiment, every flagged structure "
                        "closes and no physical parameter sits at a bound: the right effect in a form the "
                        "library does not have exactly (form_mismatch)")
        else:
            v.reason = f"{lead}, and {why}: the rest is an effect the library lacks"
            v.verdict = "unexplained"
            v.steps = []
    if v.verdict != "unexplained":
        v.final_preds = list(cur_fit.test_predictions)
        fam = library.family(current)
        v.loc_after = localize(_predict_all(fam, cur_fit.theta, train, b.ts, cfg) + v.final_preds, library.regimes,
                               **b.loc_kw)


def _best_addition(train: Sequence[GapData], test: Sequence[GapData], library: CandidateLibrary, cfg: GapConfig,
                   b: _Baseline, current: tuple[str, ...], cur_fit: CandidateFit,
                   screened: list[str]) -> tuple[CandidateFit, str] | None:
    """The screened effect whose addition to ``current`` lowers the held-out gap most, if it passes the tests
    (still flagged structure, lower gap and BIC, improves what is flagged, closes ``cfg.add_closure``)."""
    cur_tr = _predict_all(library.family(current), cur_fit.theta, train, b.ts, cfg)
    loc_cur = localize(cur_tr + list(cur_fit.test_predictions), library.regimes, **b.loc_kw)
    if not loc_cur.significant:
        return None
    cur_energies = _flagged_energies(loc_cur, list(cur_fit.test_predictions), library.regimes)
    best_add: tuple[CandidateFit, str] | None = None
    for eid in screened:
        fam = library.family(current + (eid,))
        st = [np.concatenate([cur_fit.theta, s[len(cur_fit.theta):]]) for s in fam.starts(b.hints)
              if np.allclose(s[:len(cur_fit.theta)], fam.initial[:len(cur_fit.theta)])]
        fit = fit_candidate(fam, train, test, cfg, train_sigma=b.ts, test_sigma=b.vs, starts=st,
                            effects=current + (eid,))
        if best_add is None or fit.test_gap < best_add[0].test_gap:
            best_add = (fit, eid)
    if best_add is None:
        return None
    fit, eid = best_add
    imp = _improvements(loc_cur, cur_energies, fit.test_predictions, library.regimes, cfg)
    if not (fit.test_gap < cur_fit.test_gap and fit.bic < cur_fit.bic and imp
            and _closure(cur_fit.test_gap, fit.test_gap, b.floor) >= cfg.add_closure):
        return None
    return best_add


def _form_mismatch(library: CandidateLibrary, current: tuple[str, ...], fit: CandidateFit, loc: Localization,
                   base_te: Sequence[Prediction], base_energies: list[tuple[str, float]],
                   cfg: GapConfig, min_closure: float | None = None) -> tuple[bool, str]:
    """:func:`smpc.gap.verdict.form_mismatch_tests` on the final model ``current`` (fitted as ``fit``)."""
    is_shape = getattr(library, "param_is_shape", lambda name: False)
    per_exp = experiment_closure(base_te, fit.test_predictions)
    after = dict(_flagged_energies(loc, list(fit.test_predictions), library.regimes))
    bound = parameters_at_bound(library.family(current), fit.theta, is_shape, cfg.bound_tol)
    return form_mismatch_tests(per_exp, base_energies, after, bound,
                               min_closure=cfg.min_closure if min_closure is None else min_closure,
                               item_closure=cfg.item_closure, material_excess=cfg.material_excess)


def _answer(library: CandidateLibrary, current: tuple[str, ...], train: Sequence[GapData],
            ts: Sequence[NoiseModel | NDArray[np.float64]], base_te: Sequence[Prediction], final: Sequence[Prediction],
            floor: float, form_mismatch: bool, params: dict[str, float], cfg: GapConfig) -> Answer:
    """The user's answer for the final model ``current`` (see :class:`smpc.gap.verdict.Answer`)."""
    fam = library.family(current)
    theta = np.array([params[n] for n in fam.param_names], dtype=float)

    def resid(th: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([p.residual.ravel() for p in _predict_all(fam, th, train, ts, cfg)])

    iv = parameter_intervals(fam, theta, resid)
    is_shape = getattr(library, "param_is_shape", lambda name: False)
    bound = tuple(parameters_at_bound(fam, theta, is_shape, cfg.bound_tol))
    names = base_te[0].data.output_names
    gb, ga = _channel_gaps(base_te), _channel_gaps(final)
    per_ch = {ch: float((gb[c] - ga[c]) / (gb[c] - floor)) for c, ch in enumerate(names) if gb[c] - floor > 0}
    after = pooled_gap(final)
    left_ex = after - floor
    left = (f"held-out gap {after:.4g} against a noise floor of {floor:.3g}: {left_ex:.3g} floor units above it"
            + ("; the library's form of the effect cannot reach the floor (another law of the same physics, or a "
               "second, smaller effect)" if form_mismatch else ""))
    confirm_of = getattr(library, "confirming_experiment", lambda effect: "")
    return Answer(current[0], form_mismatch, float(left_ex),
                  {k: {"value": float(params[k]), "interval95": [iv[k][0], iv[k][1]]} for k in fam.param_names},
                  per_ch, experiment_closure(base_te, final), left, "; ".join(confirm_of(e) for e in current), bound)
