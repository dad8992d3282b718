"""Fitting a candidate family on the training logs and scoring it on the held-out logs.

Bounded least squares (:func:`scipy.optimize.least_squares`, trust-region reflective) in coordinates
normalised to the bounds, multi-start, then a polish (scalar searches for a smooth family, Nelder-Mead for a
nonsmooth one); a family whose parameters extend a nested form is fitted nested first (:func:`fit_candidate`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from smpc.errors import ValidationError
from smpc.gap.config import GapConfig
from smpc.gap.data import GapData, estimate_noise_std
from smpc.gap.family import ModelFamily
from smpc.gap.noise import NoiseModel, quantisation_step, white_noise_model
from smpc.gap.prediction import Prediction, pooled_gap, predict
from smpc.gap.results import CandidateFit

__all__ = ['white_noise_models', 'predict_logs', 'fit_candidate', 'FitMemo']


def white_noise_models(logs: Sequence[GapData], cfg: GapConfig) -> list[NoiseModel]:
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


def predict_logs(fam: ModelFamily, theta: NDArray[np.float64], logs: Sequence[GapData],
                 sig: Sequence[NoiseModel | NDArray[np.float64]], cfg: GapConfig) -> list[Prediction]:
    out = []
    for d, s in zip(logs, sig):
        nm = s if isinstance(s, NoiseModel) else None
        out.append(predict(fam, theta, d, nm.std if nm is not None else np.asarray(s, dtype=float),
                           segment_samples=max(8, int(round(cfg.segment_s / d.Ts))),
                           nonlinear_steps=cfg.nonlinear_steps, noise=nm))
    return out


#: A nonlinear family with more starts than this ranks them first by a cheap cost (one Gauss-Newton step of the
#: segment-state fit instead of ``GapConfig.nonlinear_steps``) and by the full cost only the best this many. Measured
#: on the benchmark's friction logs (43 backlash starts): the cheap ranking takes a quarter of the full one's time
#: and puts the start that is best by the full cost third.
SCREEN_STARTS = 6


@dataclass(frozen=True)
class _Residual:
    """A fit's residual on the unit box ``z`` (``full``), with a cheaper one for ranking starts (``cheap``, or
    ``None``: the full one ranks them)."""

    full: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    cheap: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None

    def __call__(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.full(z)

    def composed(self, embed: Callable[[NDArray[np.float64]], NDArray[np.float64]]) -> "_Residual":
        """The residual of ``embed(z)`` (a fit of some of the parameters, the others held)."""
        ch = self.cheap
        return _Residual(lambda z: self.full(embed(z)), None if ch is None else (lambda z: ch(embed(z))))


def _start_costs(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]], zs: Sequence[NDArray[np.float64]]
                 ) -> list[float]:
    """The cost of each start ``z`` (infinite beyond the ``SCREEN_STARTS`` best by the cheap cost, where the
    residual has one and there are more starts)."""
    cheap = getattr(resid, "cheap", None)
    keep: Sequence[int] = range(len(zs))
    if cheap is not None and len(zs) > SCREEN_STARTS:
        pre = [float(r @ r) for r in (cheap(z) for z in zs)]
        keep = [int(i) for i in np.argsort(pre, kind="stable")[:SCREEN_STARTS]]
    costs = [math.inf] * len(zs)
    for i in keep:
        r = resid(zs[i])
        costs[i] = float(r @ r)
    return costs


def _least_squares_multistart(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]],
                              cand: Sequence[NDArray[np.float64]], lo: NDArray[np.float64], span: NDArray[np.float64],
                              diff_step: NDArray[np.float64], cfg: GapConfig
                              ) -> tuple[NDArray[np.float64], float, NDArray[np.float64]]:
    """Rank ``cand`` by their cost (:func:`_start_costs`), refine the ``cfg.n_starts`` best by bounded least squares
    (on the unit box ``z``): the best ``z``, its cost and the best-ranked start's ``z``."""
    q = lo.size
    costs = _start_costs(resid, [(s - lo) / span for s in cand])
    order = np.argsort(costs)[: max(1, cfg.n_starts)]
    best_z: NDArray[np.float64] = np.clip((cand[order[0]] - lo) / span, 1e-9, 1 - 1e-9)
    best_c = math.inf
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


#: Least-squares results of earlier fits (:func:`fit_candidate`'s ``memo``): key -> (best z, its cost, start z).
FitMemo = dict[tuple[object, ...], tuple[NDArray[np.float64], float, NDArray[np.float64]]]


def _fit_in_box(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]], cand: Sequence[NDArray[np.float64]],
                box: _Box, cfg: GapConfig, smooth: bool, refine: str = "full",
                memo: tuple[FitMemo, tuple[object, ...]] | None = None) -> tuple[NDArray[np.float64], float]:
    """Multi-start least squares from ``cand`` on the unit box of ``box``, then the polish (scalar searches for a
    smooth family, Nelder-Mead for a nonsmooth one; see :func:`fit_candidate`): ``theta`` and its cost. ``refine``
    ``"least_squares"``: a nonsmooth family's Nelder-Mead polish left out (:func:`fit_candidate`). ``memo``: a
    :data:`FitMemo` and the tag of ``resid`` in it; the least squares of the same residual, box and starts is
    taken from there (or stored)."""
    key = None if memo is None else memo[1] + (box.names, box.lo.tobytes(), box.hi.tobytes(),
                                               tuple(np.asarray(c, float).tobytes() for c in cand))
    hit = memo[0].get(key) if memo is not None and key is not None else None
    if hit is None:
        hit = _least_squares_multistart(resid, cand, box.lo, box.span, box.diff_step, cfg)
        if memo is not None and key is not None:
            memo[0][key] = hit
    best_z, best_c, z0_best = hit
    if smooth:
        return _scalar_polish(resid, box.lo + np.clip(best_z, 0.0, 1.0) * box.span, best_c, best_z, z0_best, box.lo,
                              box.hi, box.span, box.names)
    if refine == "least_squares":
        z = np.clip(best_z, 0.0, 1.0)
        return box.lo + z * box.span, best_c
    z, c = _simplex_polish(resid, best_z, best_c)
    return box.lo + z * box.span, c


def _fit_nested(resid: Callable[[NDArray[np.float64]], NDArray[np.float64]], cand: Sequence[NDArray[np.float64]],
                box: _Box, neutral: NDArray[np.float64], ext: tuple[int, ...], cfg: GapConfig, smooth: bool,
                base_cost: float | None, refine: str = "full",
                memo: tuple[FitMemo, tuple[object, ...]] | None = None) -> NDArray[np.float64]:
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

    def embed(zf: NDArray[np.float64]) -> NDArray[np.float64]:
        z = z_neutral.copy()
        z[free] = zf
        return z

    resid_free = resid.composed(embed) if isinstance(resid, _Residual) else (lambda zf: resid(embed(zf)))

    nested = [c[free] for c, k in zip(cand, is_nested) if k] or [c[free] for c in cand]
    th_free, cost = _fit_in_box(resid_free, nested, box.part(free), cfg, smooth, refine, memo)
    theta = neutral.copy()
    theta[free] = th_free
    if refine == "nested":
        return theta
    trials: list[NDArray[np.float64]] = []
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
    th_full, c_full = _fit_in_box(resid, cand, box, cfg, smooth, refine, memo)
    return th_full if c_full < cost else theta


def fit_candidate(family: ModelFamily, train: Sequence[GapData], test: Sequence[GapData], cfg: GapConfig = GapConfig(), *,
                  train_sigma: Sequence[NoiseModel | NDArray[np.float64]] | None = None,
                  test_sigma: Sequence[NoiseModel | NDArray[np.float64]] | None = None,
                  starts: Sequence[NDArray[np.float64]] | None = None, effects: tuple[str, ...] = (),
                  smooth: bool = True, base_cost: float | None = None, refine: str = "full",
                  memo: FitMemo | None = None) -> CandidateFit:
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
    refine : {"full", "least_squares", "nested"}
        ``"full"``: least squares and the polish. ``"least_squares"``: a nonsmooth family's Nelder-Mead polish left
        out (its ``10 q`` evaluations per structure are about half of a backlash fit; the single-effect ranking
        fits every candidate so first and in full only those that can matter,
        :func:`smpc.gap.selection.fitted_candidates`); the fit comes back with ``polished`` False. A smooth family
        is fitted in full whatever ``refine`` says. ``"nested"``: a family with an ``extension`` fitted in its
        nested form only (the extension is not tried; ``polished`` False, and a ``"full"`` fit later with the same
        ``memo`` reuses the nested least squares), otherwise as ``"full"``.
    memo : FitMemo, optional
        Least-squares results of earlier fits of this family (held at the same structure) on the same logs, noise
        models and ``cfg``, reused where the same least squares comes up again (the same numbers; a ``"full"`` fit
        after a ``"least_squares"`` one adds only the polish and what that changes) and stored for later ones.

    Returns
    -------
    CandidateFit
    """
    if refine not in ("full", "least_squares", "nested"):
        raise ValidationError("refine", f"expected 'full', 'least_squares' or 'nested', got {refine!r}")
    t0 = time.perf_counter()
    ts = list(train_sigma) if train_sigma is not None else white_noise_models(train, cfg)
    vs = list(test_sigma) if test_sigma is not None else white_noise_models(test, cfg)
    lo, hi = np.asarray(family.lower, float), np.asarray(family.upper, float)
    q = lo.size
    span = np.where(hi > lo, hi - lo, 1.0)
    nfev = 0

    def resid_at(z: NDArray[np.float64], c: GapConfig) -> NDArray[np.float64]:
        nonlocal nfev
        nfev += 1
        th = lo + np.clip(z, 0.0, 1.0) * span
        return np.concatenate([p.residual.ravel() for p in predict_logs(family, th, train, ts, c)])

    cheap_cfg = dataclasses.replace(cfg, nonlinear_steps=min(cfg.nonlinear_steps, 1))
    if q == 0:
        theta = np.zeros(0)
    else:
        cand = [np.clip(np.asarray(s, float), lo, hi) for s in (starts if starts else family.starts({}))]
        nonlinear = cheap_cfg.nonlinear_steps < cfg.nonlinear_steps and not all(family.is_linear(c) for c in cand)
        resid = _Residual(lambda z: resid_at(z, cfg), (lambda z: resid_at(z, cheap_cfg)) if nonlinear else None)
        box = _Box(lo, hi, span, np.asarray(family.diff_step, float), tuple(family.param_names))
        # the residual's tag in the memo: the structure the family holds (the rest is the caller's to keep equal)
        tagged = None if memo is None else (memo, (tuple(sorted(getattr(family, "held", {}).items())),))
        ext = tuple(getattr(family, "extension", ()))
        if refine == "nested" and not ext:
            refine = "full"
        if ext:
            theta = _fit_nested(resid, cand, box, np.clip(np.asarray(family.initial, float), lo, hi), ext, cfg, smooth,
                                base_cost, refine, tagged)
        else:
            theta, _ = _fit_in_box(resid, cand, box, cfg, smooth, refine, tagged)
    tr = predict_logs(family, theta, train, ts, cfg)
    te = predict_logs(family, theta, test, vs, cfg)
    n_tr = sum(p.n_values for p in tr)
    sse = sum(p.sse for p in tr)
    names = tuple(family.param_names)
    return CandidateFit(effects, {k: float(v) for k, v in zip(names, theta)}, theta, pooled_gap(tr), pooled_gap(te),
                        float(sse + q * math.log(n_tr)), nfev, time.perf_counter() - t0, tuple(te),
                        (smooth and refine != "nested") or refine == "full" or q == 0)
