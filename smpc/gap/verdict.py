"""What a verdict needs besides the ranking: materiality, the partial (form-mismatch) answer, the user's answer.

* **Materiality.** A localisation test can detect a colouring of a residual that sits at the noise
  floor (slightly coloured sensor noise: the model-free floor sees only its high-frequency part). That
  is not a sim-to-real gap. The gap is *material* when some channel's held-out excess over the floor
  (mean squared normalised residual minus the floor, in floor units) reaches ``material_excess``;
  otherwise the verdict is ``none`` whatever a test says, and each flagged test is reported as a remark
  with its size.
* **Right effect in a slightly wrong form.** A fitted smooth model that closes most of the gap but
  cannot reach the floor is either the right effect in a form the library does not have exactly, or a
  wrong effect absorbing the gap. :func:`form_mismatch_tests` separates them on physical grounds: the
  closure must hold on each held-out experiment separately (a wrong effect imitates the gap of the
  excitation it was fitted on, not of every experiment); every flagged band, regime and channel with a
  material excess of at least a tenth of the largest must close by ``item_closure`` (the structure the localisation found is gone where it
  was found, not traded for another); and no physical parameter may sit at a bound other than its
  neutral value (a wrong effect stretches its parameters to the physical limit to mimic another).
* **The answer.** :class:`Answer`: the effect, its fitted parameters with linearised 95 % intervals,
  the share of the gap it closes per channel and per held-out experiment, what is left, and the
  experiment that would confirm it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from smpc.gap.localize import Localization
from smpc.gap.prediction import Prediction, noise_floor_gap, pooled_gap

__all__ = ["Answer", "channel_gaps", "channel_excess", "finding_remarks", "experiment_closure", "parameter_intervals",
           "parameters_at_bound", "form_mismatch_tests"]


def channel_gaps(predictions: Sequence[Prediction], whitened: bool = False) -> NDArray[np.float64]:
    """Per output channel: mean squared normalised residual over the valid samples (1 = noise floor); ``whitened``:
    of the residual whitened by the noise model (:attr:`Prediction.white_residual`)."""
    p = predictions[0].residual.shape[1]
    sse = np.zeros(p)
    cnt = np.zeros(p)
    for pr in predictions:
        sse += np.sum((pr.white_residual if whitened else pr.residual) ** 2, axis=0)
        cnt += np.count_nonzero(pr.valid, axis=0)
    return sse / np.maximum(cnt, 1)


def channel_excess(predictions: Sequence[Prediction], floor: float) -> dict[str, float]:
    """``{channel: held-out gap - floor}`` [floor units]."""
    names = predictions[0].data.output_names
    g = channel_gaps(predictions)
    return {ch: float(g[c]) - floor for c, ch in enumerate(names)}


def finding_remarks(loc: Localization) -> list[str]:
    """One sentence per flagged finding: the test, where, its statistic, corrected p-value and size.

    The size is what the test measured, in floor units where it has one: the channel's mean squared
    normalised residual (whiteness), the peak residual-input correlation (cross-correlation), the band,
    window or regime's power over the floor.
    """
    out = []
    for f in loc.flagged():
        where = ", ".join(x for x in (f.channel if f.channel != "*" else "", f.log if f.log != "*" else "") if x)
        if f.kind == "whiteness":
            size = f"channel gap {f.details.get('gap', math.nan):.3g} floor units"
        elif f.kind == "input_xcorr":
            size = f"peak correlation {f.details.get('peak_rho', math.nan):.3g} at lag {f.details.get('peak_lag_s', math.nan):.3g} s"
        else:
            size = f"{f.statistic:.3g} x the floor"
        out.append(f"{f.kind} {f.name}{' (' + where + ')' if where else ''}: statistic {f.statistic:.4g}, "
                   f"p_adj {f.p_adjusted:.2g}; size {size}")
    return out


def experiment_closure(before: Sequence[Prediction], after: Sequence[Prediction]) -> dict[str, float]:
    """Share of each held-out experiment's excess over its own floor that ``after`` closes."""
    out = {}
    for b, a in zip(before, after):
        fl = noise_floor_gap([b])
        gb, ga = pooled_gap([b]), pooled_gap([a])
        out[b.data.name] = float((gb - ga) / (gb - fl)) if gb > fl else 0.0
    return out


def parameter_intervals(family: Any, theta: NDArray[np.float64], residual: Callable[[NDArray[np.float64]], NDArray[np.float64]]
                        ) -> dict[str, tuple[float, float]]:
    """Linearised 95 % intervals of the fitted parameters.

    ``cov = s^2 (J' J)^-1`` with ``J`` the forward-difference Jacobian of the training residual (steps
    ``family.diff_step`` of each range) and ``s^2 = SSE / (N - q)`` (1 at the noise floor: the residual
    is normalised), clipped to the bounds. A direction the data do not determine gets the whole range.
    For the stick-slip and backlash candidates the cost is piecewise flat on small scales, so the
    interval is a local, optimistic statement.
    """
    lo, hi = np.asarray(family.lower, float), np.asarray(family.upper, float)
    q = lo.size
    if q == 0:
        return {}
    r0 = residual(theta)
    steps = np.asarray(family.diff_step, float) * np.where(hi > lo, hi - lo, 1.0)
    J = np.empty((r0.size, q))
    for j in range(q):
        th = theta.copy()
        h = steps[j] if theta[j] + steps[j] <= hi[j] else -steps[j]
        th[j] += h
        J[:, j] = (residual(th) - r0) / h
    s2 = float(r0 @ r0) / max(r0.size - q, 1)
    JtJ = J.T @ J
    out = {}
    try:
        cov = s2 * np.linalg.pinv(JtJ, rcond=1e-12)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:  # pragma: no cover - pinv is an SVD
        sd = np.full(q, math.inf)
    for j, name in enumerate(family.param_names):
        if not np.isfinite(sd[j]) or JtJ[j, j] == 0:
            out[name] = (float(lo[j]), float(hi[j]))
        else:
            out[name] = (float(max(lo[j], theta[j] - 1.96 * sd[j])), float(min(hi[j], theta[j] + 1.96 * sd[j])))
    return out


def parameters_at_bound(family: Any, theta: NDArray[np.float64], is_shape: Callable[[str], bool],
                        tol: float = 0.005) -> list[str]:
    """Physical parameters within ``tol`` of the range of a bound that is not their neutral value.

    The neutral value is the family's ``initial`` (no effect, or the rig's own value: zero viscous
    friction, a rigid contact, the motor's own inertia); shape parameters of a law family are skipped.
    """
    lo, hi, init = (np.asarray(family.lower, float), np.asarray(family.upper, float), np.asarray(family.initial, float))
    out = []
    for j, name in enumerate(family.param_names):
        if is_shape(name):
            continue
        span = hi[j] - lo[j]
        for bound in (lo[j], hi[j]):
            if abs(theta[j] - bound) <= tol * span and abs(init[j] - bound) > tol * span:
                out.append(name)
    return out


def form_mismatch_tests(per_experiment: dict[str, float], items_before: Sequence[tuple[str, float]],
                        items_after: dict[str, float], at_bound: Sequence[str], *, min_closure: float,
                        item_closure: float, material_excess: float) -> tuple[bool, str]:
    """Whether a model that closes most of the gap but not down to the floor is the right effect.

    Parameters
    ----------
    per_experiment : dict
        :func:`experiment_closure` of the model.
    items_before, items_after
        Held-out excess energy (floor units) of each flagged band / regime / channel, base and model.
    at_bound : sequence of str
        :func:`parameters_at_bound`.

    Returns
    -------
    (passed, why) : (bool, str)
    """
    low = {k: v for k, v in per_experiment.items() if v < min_closure}
    if low:
        k, v = min(low.items(), key=lambda kv: kv[1])
        return False, f"its closure does not hold on every held-out experiment ({k}: {100 * v:.1f} %)"
    kept = []
    largest = max((b - 1.0 for _, b in items_before if math.isfinite(b)), default=0.0)
    for label, b in items_before:
        # the structure that carries the gap: material, and at least a tenth of the largest flagged excess
        # (a nonsmooth fit may leave most of a small side item, e.g. a low band of the hub angle under a
        # deflection gap a hundred times larger)
        if math.isfinite(b) and b - 1.0 >= max(material_excess, 0.1 * largest):
            a = items_after.get(label, b)
            c = (b - a) / (b - 1.0)
            if c < item_closure:
                kept.append((label, c))
    if kept:
        label, c = min(kept, key=lambda x: x[1])
        return False, f"the residual keeps the flagged structure in {label} (closes {100 * c:.1f} % of it)"
    if at_bound:
        return False, f"fitted {', '.join(at_bound)} at a physical bound"
    return True, ""


@dataclass(frozen=True)
class Answer:
    """What a user needs to act on a verdict.

    Attributes
    ----------
    effect : str
    form_mismatch : bool
        The effect is right but the library's form of it does not reach the noise floor.
    remaining_excess : float
        Held-out gap after the final model minus the floor [floor units].
    parameters : dict
        ``{"effect.parameter": {"value": v, "interval95": [lo, hi]}}``.
    closure_per_channel, closure_per_experiment : dict
        Share of each channel's / held-out experiment's excess over the floor the final model closes.
    left : str
        What is left, in words.
    confirm : str
        The experiment that would confirm the effect.
    at_bound : tuple of str
        Physical parameters fitted at a bound (:func:`parameters_at_bound`).
    effects : tuple of str
        Every named effect, in the selection's order (``effect`` is the first).
    shares : dict
        Per named effect, its share of the final model's closure of the gap down to the noise floor:
        ``{"increment": what its selection step added, "given_others": what the final model closes beyond the
        other named effects (leave-one-out)}`` (:func:`smpc.gap.several.closure_shares`).
    confounded : tuple of dict
        Candidates the held-out data could not tell apart, ``{"effects": [chosen, other], "separating_experiment":
        ...}``: the named effect may be the other.
    structure : dict
        The library's structural choices of the named effects (optional ``structure(params) -> dict``: for the
        arm, which side of a backlash its angle sensor reads, with the gap and its interval).
    """

    effect: str
    form_mismatch: bool
    remaining_excess: float
    parameters: dict[str, dict[str, Any]]
    closure_per_channel: dict[str, float]
    closure_per_experiment: dict[str, float]
    left: str
    confirm: str
    at_bound: tuple[str, ...] = field(default=())
    effects: tuple[str, ...] = field(default=())
    shares: dict[str, dict[str, float]] = field(default_factory=dict)
    confounded: tuple[dict[str, Any], ...] = field(default=())
    structure: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["at_bound"] = list(self.at_bound)
        d["effects"] = list(self.effects)
        d["confounded"] = list(self.confounded)
        return d
