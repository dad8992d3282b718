"""Multiple-shooting prediction: the model driven by the logged input, state re-estimated per segment.

A free-run simulation of a model with a rigid (double-integrator) mode drifts
away from any log, so the comparison uses multiple shooting: the log is cut
into segments of ``L`` samples; at each segment start the model's state is a
free variable estimated by least squares on that segment's measurements
(weighted by the channels' noise floors), and the model then predicts the
segment from the logged input. For a family that is affine in the initial
state this is exact in one Gauss-Newton step (variable projection); for a
nonlinear family the first step uses its linear part and one or more steps
follow on the full model. The state's sensitivities are finite differences,
all segments and perturbations simulated in one batch.

The residual ``r = (y_measured - y_predicted) / sigma`` (per channel, units of
its noise floor) is what every statistic of the diagnosis uses. Censored values
(:attr:`GapData.valid` False: a sensor at the end of its range) have weight 0 in
the state fit and residual 0, and are not counted in :attr:`Prediction.n_values`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Callable, Sequence, cast

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError
from smpc.gap.data import GapData
from smpc.gap.family import ModelFamily
from smpc.gap.noise import NoiseModel, projected_floors, white_noise_model, whiten_segments
from smpc.validation import positive_int

__all__ = ["Prediction", "segment_starts", "predict", "pooled_gap", "noise_floor_gap", "channel_floors"]


@dataclass(frozen=True, eq=False)
class Prediction:
    """A model's multiple-shooting prediction of one log.

    Attributes
    ----------
    data : GapData
    sigma : (p,) array
        Noise floor per channel [output units].
    starts : (S,) int array
        First sample of each segment; segments have ``length`` samples.
    length : int
    index : (S * length,) int array
        Log samples covered, in order.
    y_pred : (S * length, p) array
        Predicted measurement at those samples.
    residual : (S * length, p) array
        ``(y - y_pred) / sigma``: dimensionless, 1 = the noise floor.
    x0 : (S, n) array
        Estimated state at each segment start.
    n_states : int
    state_basis : (S, length * p, n) array or None
        Orthonormal basis of each segment's weighted state sensitivity (the columns the state fit
        projects out of the residual; rows ordered sample-major, channel-minor). The whiteness test uses
        it for its reference distribution (:func:`smpc.gap.localize.ljung_box_reference`).
    noise : NoiseModel or None
        The channels' noise model (``sigma`` is its marginal standard deviation); ``None`` or white: the
        residual is its own whitened form.
    """

    data: GapData
    sigma: NDArray[np.float64]
    starts: NDArray[np.int64]
    length: int
    index: NDArray[np.int64]
    y_pred: NDArray[np.float64]
    residual: NDArray[np.float64]
    x0: NDArray[np.float64]
    n_states: int
    state_basis: NDArray[np.float64] | None = None
    noise: NoiseModel | None = None

    @cached_property
    def white_residual(self) -> NDArray[np.float64]:
        """(S * length, p): the residual whitened by the noise model, per segment and channel
        (:func:`smpc.gap.noise.whiten_segments`; unit-variance white noise under an exact model, before the state
        fit's projection). The residual itself when the noise is white."""
        if self.noise is None or self.noise.white:
            return self.residual
        S, L = self.starts.size, self.length
        out = self.residual.copy()
        for c, ch in enumerate(self.noise.channels):
            if ch.ar:
                out[:, c] = whiten_segments(self.residual[:, c].reshape(S, L), ch.ar).reshape(-1)
        out *= self.valid
        return out

    @cached_property
    def floors(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per channel, the expected sum of squared residuals of an exact model, marginal and whitened
        (:func:`smpc.gap.noise.projected_floors`); the noise model is taken as white when there is none."""
        if self.state_basis is None:
            f = np.count_nonzero(self.valid, axis=0).astype(float)
            return f, f
        model = self.noise if self.noise is not None else white_noise_model(self.sigma)
        return projected_floors(self.state_basis, self.valid, model)

    @property
    def sse(self) -> float:
        """Sum of squared normalised residuals."""
        return float(np.sum(self.residual ** 2))

    @property
    def valid(self) -> NDArray[np.bool_]:
        """(S * length, p): the values that count (not censored, :attr:`GapData.valid`)."""
        valid = self.data.valid
        assert valid is not None  # GapData.__post_init__ fills it
        return valid[self.index]

    @property
    def n_values(self) -> int:
        """Number of residual values that count (samples x channels, censored ones left out)."""
        return int(np.count_nonzero(self.valid))

    @property
    def gap(self) -> float:
        """Mean squared normalised residual (1 = noise floor, before the state fit's degrees of freedom)."""
        return self.sse / self.n_values

    @property
    def y_meas(self) -> NDArray[np.float64]:
        """Measured outputs at :attr:`index`, shape (S * length, p)."""
        return self.data.y[self.index]

    @property
    def u(self) -> NDArray[np.float64]:
        """Logged input at :attr:`index`, shape (S * length, m)."""
        return self.data.u[self.index]

    @property
    def t(self) -> NDArray[np.float64]:
        return self.data.t[self.index]


#: Damping factors of the Levenberg-Marquardt candidates of the nonlinear segment-state fit (relative to
#: ``diag(J'J)``): from nearly Gauss-Newton to nearly a scaled gradient step.
LM_DAMPING = (0.01, 1.0, 100.0)


def segment_starts(K: int, length: int) -> NDArray[np.int64]:
    """Starts of consecutive segments of ``length`` samples covering ``K`` samples (tail dropped).

    A log shorter than one segment is one segment of ``K`` samples (then ``length`` is reduced by the caller).
    """
    K = positive_int("K", K)
    length = positive_int("length", length)
    S = max(1, K // length)
    return np.arange(S, dtype=np.int64) * min(length, K)


def _gn_step(J: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gauss-Newton steps of every segment's state, (S, n), from its Jacobian (S, L p, n) and residual (S, L p)."""
    cn = np.linalg.norm(J, axis=1)  # column scaling, (S, n)
    cn = np.where(cn > 0, cn, 1.0)
    return np.einsum("snl,sl->sn", np.linalg.pinv(J / cn[:, None, :], rcond=1e-9), r) / cn


def _lm_step(J: NDArray[np.float64], r: NDArray[np.float64], lam: float) -> NDArray[np.float64]:
    """Levenberg-Marquardt steps (damping ``lam diag(J'J)``) of every segment's state, (S, n)."""
    JtJ = np.einsum("sln,slm->snm", J, J)
    g = np.einsum("sln,sl->sn", J, r)
    d = np.einsum("snn->sn", JtJ)
    A = JtJ + lam * d[:, :, None] * np.eye(J.shape[2])[None]
    return np.einsum("snm,sm->sn", np.linalg.pinv(A, rcond=1e-12), g)


def predict(family: ModelFamily, theta: NDArray[np.float64], data: GapData, sigma: NDArray[np.float64], *,
            segment_samples: int, nonlinear_steps: int = 2, noise: NoiseModel | None = None) -> Prediction:
    """Multiple-shooting prediction of ``data`` by ``family`` at parameters ``theta``.

    Parameters
    ----------
    family : ModelFamily
    theta : (q,) array
    data : GapData
    sigma : (p,) array
        Noise floor per channel (weights of the state fit and units of the residual).
    segment_samples : int
        Segment length L [samples]; a log shorter than L is one segment.
    nonlinear_steps : int
        Gauss-Newton steps on the full model after the linear-part step (nonlinear families only); at most
        ``family.state_fit_steps(theta)`` where the family has that optional method (a family whose
        nonlinearity is only a static, near-identity output map needs fewer).
    noise : NoiseModel, optional
        The channels' noise model, kept with the prediction for the whitened residual and the floors (the state
        fit is weighted by ``sigma`` alone).

    Returns
    -------
    Prediction
    """
    theta = np.asarray(theta, dtype=float)
    sigma = np.asarray(sigma, dtype=float).reshape(-1)
    p = data.y.shape[1]
    if sigma.shape != (p,) or np.any(~np.isfinite(sigma)) or np.any(sigma <= 0):
        raise ValidationError("sigma", f"expected {p} positive noise levels, got {sigma}")
    L = min(positive_int("segment_samples", segment_samples), data.K)
    starts = segment_starts(data.K, L)
    S = starts.size
    n = int(family.n_states(theta))
    scale = np.asarray(family.state_scale(theta), dtype=float)
    idx = (starts[:, None] + np.arange(L)[None, :])  # (S, L)
    ymeas = data.y[idx]  # (S, L, p)
    w = 1.0 / sigma
    assert data.valid is not None  # GapData.__post_init__ fills it
    wm = w * data.valid[idx]  # (S, L, p): the weights, 0 for censored values
    x0 = np.zeros((S, n))
    linear = bool(family.is_linear(theta))

    def jac_and_res(x: NDArray[np.float64], lin: bool, step: NDArray[np.float64],
                    y_at_x: NDArray[np.float64] | None = None,
                    sel: NDArray[np.int64] | None = None) -> tuple[NDArray[np.float64], ...]:
        # the weighted state Jacobian and residual of the segments ``sel`` (default all) at their states ``x``
        seg = np.arange(S) if sel is None else sel
        k = seg.size
        X = np.concatenate(([] if y_at_x is not None else [x]) + [x + step[i] * np.eye(n)[i] for i in range(n)],
                           axis=0)
        Y = cast(NDArray[np.float64], family.simulate_segments(theta, data, np.tile(starts[seg], X.shape[0] // k), L,
                                                               X, linearize=lin))
        Y = Y.reshape(-1, k, L, p)
        if y_at_x is not None:
            Y = np.concatenate([y_at_x[None], Y], axis=0)
        D = (Y[1:] - Y[0][None]) / step[:, None, None, None]
        J = np.moveaxis(D * wm[seg], 0, -1).reshape(k, L * p, n)
        r = ((ymeas[seg] - Y[0]) * wm[seg]).reshape(k, L * p)
        return J, r, Y[0], D

    J, r, Y0, D = jac_and_res(x0, True, scale)
    dx = _gn_step(J, r)
    x0 = x0 + dx
    y_lin: NDArray[np.float64] | None = None
    if linear:  # the prediction at every sample, censored ones included (their weight is 0 only in the fit)
        Jw = np.moveaxis(D * w, 0, -1).reshape(S, L * p, n)
        y_lin = Y0 + np.einsum("slpn,sn->slp", Jw.reshape(S, L, p, n), dx) / w
    else:
        x0, y_lin, J = _nonlinear_state_fit(family, theta, data, starts, L, ymeas, wm, x0, J, scale, nonlinear_steps,
                                            jac_and_res)
    ypred = y_lin.reshape(S * L, p)
    res = (ymeas.reshape(S * L, p) - ypred) * wm.reshape(S * L, p)
    basis = np.linalg.qr(J)[0] if n > 0 else None  # J: the last state-fit Jacobian (exact when linear)
    return Prediction(data, sigma, starts, L, idx.reshape(-1), ypred, res, x0, n, basis, noise)


def _nonlinear_state_fit(family: ModelFamily, theta: NDArray[np.float64], data: GapData, starts: NDArray[np.int64],
                         L: int, ymeas: NDArray[np.float64], wm: NDArray[np.float64], x0: NDArray[np.float64],
                         J: NDArray[np.float64], scale: NDArray[np.float64], nonlinear_steps: int,
                         jac_and_res: Callable[..., tuple[NDArray[np.float64], ...]]
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The segment states of a nonlinear family from the linearised step ``x0`` ((S, n), updated in place):
    Gauss-Newton on the full model with a per-segment line search, Levenberg-Marquardt steps and chaining
    (:func:`predict`). Returns the states, the outputs from them ((S, L, p)) and each segment's last state-fit
    Jacobian (of its last Gauss-Newton trial)."""
    S, n, p = starts.size, x0.shape[1], ymeas.shape[2]
    # Gauss-Newton on the full model with a per-segment backtracking line search, and chaining:
    # the end state of segment s-1 is tried as the start of segment s (a good guess when the
    # model is right, where a non-smooth model defeats the local Jacobian)
    Yc, Xend = family.simulate_segments(theta, data, starts, L, x0, linearize=False, return_state=True)
    sse = np.sum(((ymeas - Yc) * wm) ** 2, axis=(1, 2))

    # moved[s]: segment s's end state changed since segment s + 1 last tried it as its start (chain): a trial
    # of an unmoved one would repeat one already made, rejected then against a cost that has only fallen since
    moved = np.ones(S, dtype=bool)
    # changed[s]: segment s's state changed since its last Gauss-Newton trial. A trial from an unchanged state
    # repeats the last one exactly (the same Jacobian, steps and costs, each segment simulated on its own),
    # rejected then against the same cost: only the changed segments are tried (the same numbers)
    changed = np.ones(S, dtype=bool)

    def adopt(Xt: NDArray[np.float64], reps: int, sel: NDArray[np.int64] | None = None) -> None:
        # the candidate states Xt ((reps * S, n), or (len(sel), n) for the segments sel) where they lower the cost
        seg = np.arange(S) if sel is None else sel
        k = seg.size
        Yt, Xe = family.simulate_segments(theta, data, np.tile(starts[seg], reps), L, Xt, linearize=False,
                                          return_state=True)
        Yt = Yt.reshape(reps, k, L, p)
        st = np.sum(((ymeas[seg][None] - Yt) * wm[seg]) ** 2, axis=(2, 3))  # (reps, k)
        best = np.argmin(st, axis=0)
        Xt3, Xe3 = Xt.reshape(reps, k, n), Xe.reshape(reps, k, n)
        sb = st[best, np.arange(k)]
        m = np.flatnonzero(sb < sse[seg])  # the segments a candidate improves take its state, outputs and cost
        bm, sm = best[m], seg[m]
        x0[sm], Yc[sm], Xend[sm], sse[sm] = Xt3[bm, m], Yt[bm, m], Xe3[bm, m], sb[m]
        moved[sm] = True
        changed[sm] = True

    adopt(np.zeros_like(x0), 1)  # rest: the usual state at a log's start

    def chain() -> None:
        for _c in range(2 if S > 1 else 0):
            sel = np.flatnonzero(moved[:-1]) + 1
            moved[sel - 1] = False
            if sel.size:
                adopt(Xend[sel - 1].copy(), 1, sel)

    steps = int(nonlinear_steps)
    hint = getattr(family, "state_fit_steps", None)
    if hint is not None:
        steps = min(steps, int(hint(theta)))
    J = J.copy()  # per segment, its last state-fit Jacobian
    for _ in range(max(0, steps)):
        chain()
        act = np.flatnonzero(changed)
        changed[:] = False
        if act.size == 0:
            break
        # Yc: the outputs from x0, simulated with it (segments are simulated independently: the same numbers)
        Ja, r, _, _ = jac_and_res(x0[act], False, 1e-2 * scale, Yc[act], act)
        J[act] = Ja
        dx = _gn_step(Ja, r)
        alphas = (1.0, 0.5, 0.2)
        # besides the Gauss-Newton step and its fractions, Levenberg-Marquardt steps (damping
        # ``lam diag(J'J)``): a non-smooth model's local Jacobian makes the full step leave the
        # region where it holds (a hub that sticks, a shaft that leaves the contact) along its
        # poorly determined directions; the damped steps shorten those first
        lm = [_lm_step(Ja, r, lam) for lam in LM_DAMPING]
        xa = x0[act]
        adopt(np.concatenate([xa + a * dx for a in alphas] + [xa + d for d in lm], axis=0),
              len(alphas) + len(lm), act)
    chain()  # the last step's improvements passed on to the next segments
    return x0, Yc, J

def pooled_gap(predictions: Sequence[Prediction]) -> float:
    """The gap over several logs: total squared normalised residual / number of values (1 = noise floor)."""
    if not predictions:
        raise ValidationError("predictions", "need at least one prediction")
    return float(sum(p.sse for p in predictions) / sum(p.n_values for p in predictions))


def noise_floor_gap(predictions: Sequence[Prediction], whitened: bool = False) -> float:
    """Expected gap of a perfect model pooled over logs: ``1 - (states fitted) / (values)`` for white noise; for
    coloured noise the expectation under the noise model (:attr:`Prediction.floors`; ``whitened``: of the
    whitened residual)."""
    vals = sum(p.n_values for p in predictions)
    if all(p.noise is None or p.noise.white for p in predictions):
        dof = sum(p.starts.size * p.n_states for p in predictions)
        return float(max(0.0, 1.0 - dof / vals))
    return float(max(0.0, sum(float(np.sum(p.floors[1 if whitened else 0])) for p in predictions) / vals))


def channel_floors(predictions: Sequence[Prediction], whitened: bool = False) -> NDArray[np.float64]:
    """Per channel, the expected mean squared (``whitened``: whitened) residual of an exact model pooled over logs
    (:attr:`Prediction.floors`) [floor units]."""
    tot = sum(p.floors[1 if whitened else 0] for p in predictions)
    cnt = sum(np.count_nonzero(p.valid, axis=0) for p in predictions)
    return np.maximum(np.asarray(tot, dtype=float) / np.maximum(cnt, 1), 0.0)

