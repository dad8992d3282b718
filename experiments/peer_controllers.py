"""The controllers of the peer comparison (``smpc study peer``) behind one small interface.

Ours: :class:`smpc.stochastic.StochasticMPC` (Problem P4 + Algorithm 1, kind ``smpc_sdp``) and
:class:`smpc.tightened.TightenedSMPC` (offline-tightened QP, ``smpc_qp``), both with per-constraint
Cantelli chance constraints ``P(violation) <= p``.

ampyc 0.0.3's (its own classes, solver and defaults, driven as its notebooks drive them):

``ampyc_prs_ri``
    ``RecoveryInitializationSMPC`` (Hewing & Zeilinger 2018) with the probabilistic reachable sets of
    ``ampyc.utils.compute_prs`` at satisfaction level ``1 - p`` (chi-squared quantile of a Gaussian
    error, ``P(x(k) in X) >= 1 - p`` jointly), tightenings shifted along the run
    (``x_tight[:, k:k+N]``); solved at the measured state, else at the nominal ``z`` (the
    *recovery*: counted as ``relaxed``) with ``u = v + K (x - z)`` (notebook ``sim_SMPC``).
``ampyc_prs_if``
    ``IndirectFeedbackSMPC`` (Hewing, Wabersich & Zeilinger 2020), same PRS; the nominal ``z``
    carried from the previous solve.
``ampyc_ct``
    ``ConstraintTighteningSMPC`` (Kouvaritakis & Cannon 2016; notebook ``sim_RMPC_SMPC``) with
    the backoff ``sqrt(1 - p) W`` and the robust terminal set of the bounded disturbance set ``W``
    of ampyc's ``SMPCParams`` (``|w1| <= 0.2 deg``, ``|w2| <= 0.3 deg/s``, as shipped; the noise
    laws of the study are far wider, which this controller cannot know).

Every controller gets the same backup when it has nothing usable: the saturated LQR law
``clip(K_LQ x, -u_max, u_max)`` (``fallback``); ampyc's notebooks raise instead. The step time
is the wall-clock time of the whole step (every solve it made), in the same process.
"""

from __future__ import annotations

import contextlib
import io
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from plants.ampyc_linear import SegwayParameters, segway_constraints, segway_system, segway_weights
from smpc.errors import ValidationError
from smpc.lqr import dlqr

__all__ = ["OURS", "AMPYC", "PeerStep", "PeerController", "build_controllers", "saturated_lqr"]

#: controller kinds, ours and the peer's
OURS = ("smpc_sdp", "smpc_qp")
AMPYC = ("ampyc_prs_ri", "ampyc_prs_if", "ampyc_ct")


@dataclass(frozen=True)
class PeerStep:
    """One sample: the input ``u`` (m,), the step's wall time [s], whether a relaxation / recovery
    solve was needed (``relaxed``) and whether the backup law was applied (``fallback``)."""

    u: NDArray[np.float64]
    time_s: float
    relaxed: bool
    fallback: bool


class PeerController(Protocol):
    """What the study loop needs: ``reset(x0)`` before a run, ``step(x, k) -> PeerStep`` at sample ``k``."""

    def reset(self, x0: NDArray[np.float64]) -> None: ...

    def step(self, x: NDArray[np.float64], k: int) -> PeerStep: ...


@dataclass(frozen=True)
class _Backup:
    """The saturated LQR law ``clip(K x, -u_max, u_max)``."""

    K: NDArray[np.float64]
    u_max: float

    def __call__(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.clip(self.K @ x, -self.u_max, self.u_max)


def saturated_lqr(plant: SegwayParameters) -> _Backup:
    """The common backup law of every controller (module docstring)."""
    sysd = segway_system(plant)
    Q, R = segway_weights(plant)
    return _Backup(dlqr(sysd.A, sysd.B, Q, R).K, plant.input_bound)


class _Ours:
    """Adapter of a :class:`smpc.controllers.Controller` with exit codes (0: nothing relaxed)."""

    def __init__(self, ctrl: Any, backup: _Backup) -> None:
        self.ctrl, self.backup = ctrl, backup

    def reset(self, x0: NDArray[np.float64]) -> None:
        self.ctrl.reset()

    def step(self, x: NDArray[np.float64], k: int) -> PeerStep:
        t0 = time.perf_counter()
        res = self.ctrl.step(x)
        u = np.asarray(res.u, dtype=float)
        fallback = bool(res.info.get("fallback", False)) or not np.all(np.isfinite(u))
        if not np.all(np.isfinite(u)):
            u = self.backup(x)
        relaxed = res.exit_code not in (0, None) and not fallback
        return PeerStep(u, time.perf_counter() - t0, relaxed, fallback)


def _ampyc_system(plant: SegwayParameters, ct_w: tuple[float, float] | None) -> tuple[Any, Any]:
    """ampyc's ``SMPCParams`` and ``LinearSystem`` with our plant's numbers written in (equal by default)."""
    from ampyc.noise import GaussianNoise
    from ampyc.params import SMPCParams
    from ampyc.systems import LinearSystem

    sysd = segway_system(plant)
    Q, R = segway_weights(plant)
    cons = segway_constraints(plant)
    with contextlib.redirect_stdout(io.StringIO()):
        ap = SMPCParams()
    s = ap.sys
    s.A, s.B = np.array(sysd.A), np.array(sysd.B)
    s.A_x = np.array([c.direction for c in cons[:4]])
    s.b_x = np.array([c.bound for c in cons[:4]]).reshape(-1, 1)
    s.A_u = np.array([c.direction for c in cons[4:]])
    s.b_u = np.array([c.bound for c in cons[4:]]).reshape(-1, 1)
    if ct_w is not None:
        s.b_w = np.repeat(np.asarray(ct_w, dtype=float), 2).reshape(-1, 1)
    s.covariance = np.array(plant.W)
    s.noise_generator = GaussianNoise(np.zeros((2, 1)), s.covariance)
    ap.ctrl.N, ap.ctrl.Q, ap.ctrl.R = plant.horizon, Q, R
    return ap, LinearSystem(s)


class _AmpycPRS:
    """``RecoveryInitializationSMPC`` or ``IndirectFeedbackSMPC`` on the PRS tightenings (module docstring)."""

    def __init__(self, kind: str, ap: Any, asys: Any, p: float, steps: int, backup: _Backup) -> None:
        from ampyc.controllers import IndirectFeedbackSMPC, RecoveryInitializationSMPC
        from ampyc.utils import compute_prs

        N = ap.ctrl.N
        self.kind, self.N, self.backup = kind, N, backup
        self.A, self.B = np.array(asys.A), np.array(asys.B)
        self.x_tight, self.u_tight, _F, _pt, P, K = compute_prs(asys, 1.0 - p, steps + N)
        self.K = np.array(K)
        self.ctrl = (RecoveryInitializationSMPC(asys, ap.ctrl, K) if kind == "ampyc_prs_ri"
                     else IndirectFeedbackSMPC(asys, ap.ctrl, P, K))
        self.z = np.zeros(self.A.shape[0])

    def reset(self, x0: NDArray[np.float64]) -> None:
        self.z = np.array(x0, dtype=float)

    def _params(self, k: int) -> dict[str, Any]:
        d: dict[str, Any] = {"x_tight": self.x_tight[:, k:k + self.N], "u_tight": self.u_tight[:, k:k + self.N]}
        if self.kind == "ampyc_prs_if":
            d["z_0"] = self.z
        return d

    def step(self, x: NDArray[np.float64], k: int) -> PeerStep:
        t0 = time.perf_counter()
        ad = self._params(k)
        ubar, zbar, err = _solve(self.ctrl, x, ad)
        relaxed = False
        u: NDArray[np.float64] | None = None
        if err is None:
            u = np.array(ubar[:, 0], dtype=float)
        elif self.kind == "ampyc_prs_ri":  # recovery: the nominal state, u = v + K (x - z)
            relaxed = True
            ubar, zbar, err = _solve(self.ctrl, self.z, ad)
            if err is None:
                u = np.array(ubar[:, 0] + self.K @ (x - self.z), dtype=float)
        if u is None:
            u = self.backup(x)
            self.z = self.A @ x + self.B @ u  # nothing planned: restart the nominal at the prediction
            return PeerStep(u, time.perf_counter() - t0, relaxed, True)
        self.z = np.array(zbar[:, 1], dtype=float)
        return PeerStep(u, time.perf_counter() - t0, relaxed, False)


class _AmpycCT:
    """``ConstraintTighteningSMPC`` (module docstring)."""

    def __init__(self, ap: Any, asys: Any, p: float, backup: _Backup) -> None:
        from ampyc.controllers import ConstraintTighteningSMPC

        with contextlib.redirect_stdout(io.StringIO()):
            self.ctrl = ConstraintTighteningSMPC(asys, ap.ctrl, 1.0 - p)
        if self.ctrl.X_f.A.size == 0:
            raise ValidationError("ct_w", "ampyc's robust terminal set is empty for this disturbance set W")
        self.backup = backup

    def reset(self, x0: NDArray[np.float64]) -> None:
        return None

    def step(self, x: NDArray[np.float64], k: int) -> PeerStep:
        t0 = time.perf_counter()
        ubar, _x, err = _solve(self.ctrl, x, {})
        if err is None:
            return PeerStep(np.array(ubar[:, 0], dtype=float), time.perf_counter() - t0, False, False)
        return PeerStep(self.backup(x), time.perf_counter() - t0, False, True)


def _solve(ctrl: Any, x: NDArray[np.float64], params: dict[str, Any]) -> tuple[Any, Any, str | None]:
    """ampyc's ``solve`` with any exception (a solver panic included) turned into an error message."""
    try:
        ubar, xbar, err = ctrl.solve(np.asarray(x, dtype=float), additional_parameters=params, verbose=False)
    except BaseException as exc:  # noqa: BLE001 - solver boundary: a PanicException is a BaseException
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        return None, None, f"{type(exc).__name__}: {exc}"
    if err is None and (ubar is None or not np.all(np.isfinite(ubar))):
        err = "non-finite solution"
    return ubar, xbar, err


def build_controllers(names: tuple[str, ...], plant: SegwayParameters, p: float, steps: int, *,
                      ct_w: tuple[float, float] | None = None) -> dict[str, PeerController]:
    """The controllers named in ``names`` on ``plant`` at violation level ``p`` per constraint.

    Parameters
    ----------
    names : tuple of str
        Kinds from :data:`OURS` and :data:`AMPYC`.
    plant : SegwayParameters
    p : float
        Admitted violation probability per constraint (ampyc: satisfaction level ``1 - p``).
    steps : int
        Closed-loop steps (ampyc's PRS tightenings are computed for ``steps + N``).
    ct_w : (float, float), optional
        Half-widths of ampyc's disturbance box ``W`` [rad, rad/s] for ``ampyc_ct``; ``None``: ampyc's own.
    """
    from smpc.stochastic import SMPCConfig, StochasticMPC
    from smpc.tightened import TightenedConfig, TightenedSMPC

    unknown = [n for n in names if n not in OURS + AMPYC]
    if unknown:
        raise ValidationError("controllers", f"unknown kinds {unknown}; expected some of {OURS + AMPYC}")
    sysd, (Q, R), cons = segway_system(plant), segway_weights(plant), segway_constraints(plant, p)
    backup = saturated_lqr(plant)
    out: dict[str, PeerController] = {}
    ap_asys = _ampyc_system(plant, ct_w) if any(n in AMPYC for n in names) else None
    for name in names:
        if name == "smpc_sdp":
            out[name] = _Ours(StochasticMPC(sysd, plant.W, Q, R, cons, SMPCConfig(N=plant.horizon)), backup)
        elif name == "smpc_qp":
            out[name] = _Ours(TightenedSMPC(sysd, plant.W, Q, R, cons, TightenedConfig(N=plant.horizon)), backup)
        elif name == "ampyc_ct":
            out[name] = _AmpycCT(*ap_asys, p, backup)  # type: ignore[misc]
        else:
            out[name] = _AmpycPRS(name, *ap_asys, p, steps, backup)  # type: ignore[misc]
    return out
