"""The chapter 6 SMPC on the C structured solver as the primary of :func:`rt.loop.run_loop` (issue 15).

:class:`Chapter6SDPC` is a picklable factory (as :class:`experiments.rt_primaries.Chapter6SDP`): in the
primary's child process it builds the chapter 6 :class:`smpc.stochastic.StochasticMPC` and returns it
compiled, :class:`experiments.compiled_sdp.CompiledStochasticMPC` (the structured P4 solver and
Algorithm 1 with the stability memory in C, :mod:`rt.sdp_codegen`; the library cached by the hash of data
and sources), a Controller whose step is one ``smpc_sdp_ctrl_step`` call through ctypes: exit codes 0-6 are
OPTIMAL, 7 (no level gave a plan) INFEASIBLE so that the loop's fallback answers, as for the Python
StochasticMPC, 8 (non-finite state) ERROR. ``smpc rt run --primary sdp-c``.

:class:`Chapter6OutputFeedbackC` is the same for the output-feedback SMPC (issue 25,
:class:`smpc.OutputFeedbackSMPC`): designed for the rig's measurements (hub angle and tip deflection
with the sensor noise ``measurement_std``), its chance constraints tightened with the stationary
estimation-error covariance of the Kalman filter the loop runs (:func:`output_feedback_estimator`: the
design's filter, noise :data:`RIG_MEASUREMENT_STD`). ``smpc rt run --primary ofb-c``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from experiments.compiled_sdp import CompiledStochasticMPC
from experiments.rt_primaries import Chapter6SDP

__all__ = ["Chapter6SDPC", "Chapter6OutputFeedbackC", "RIG_MEASUREMENT_STD", "output_feedback_estimator"]

#: the rig's measurement noise the output-feedback primary is designed for: hub angle [rad], tip deflection [m]
#: (the flagship's measured setting, issue 25: 1.7 mrad and 0.5 mm)
RIG_MEASUREMENT_STD = (1.7e-3, 0.5e-3)


@dataclass(frozen=True)
class Chapter6SDPC(Chapter6SDP):
    """Build the chapter 6 SMPC in C: the fields of :class:`Chapter6SDP` (``Ts`` [s], ``W`` [(N m)^2];
    ``warm_up``: one untimed step at ``[theta0, 0, 0, 0]``, then ``reset()``)."""

    def __call__(self) -> CompiledStochasticMPC:
        from experiments.chapter6 import Chapter6Config, build_controllers

        ctrl = CompiledStochasticMPC(build_controllers(Chapter6Config(Ts=float(self.Ts), W=float(self.W)))["smpc"])
        if self.warm_up:
            ctrl.step(np.array([self.theta0, 0.0, 0.0, 0.0]))
            ctrl.reset()
        return ctrl


@dataclass(frozen=True)
class Chapter6OutputFeedbackC(Chapter6SDP):
    """Build the chapter 6 output-feedback SMPC in C (fields of :class:`Chapter6SDP`; ``measurement_std``:
    the standard deviations of the hub angle [rad] and the tip deflection [m] it is designed for)."""

    measurement_std: tuple[float, float] = RIG_MEASUREMENT_STD

    def __call__(self) -> CompiledStochasticMPC:
        from experiments.chapter6 import chapter6_constraints, discrete_model
        from smpc.output_feedback import OutputFeedbackSMPC
        from smpc.stochastic import SMPCConfig

        cfg, filt = _design_filter(self.Ts, self.W, self.measurement_std)
        design = OutputFeedbackSMPC(discrete_model(cfg), [[cfg.W]], filt.Rn, np.diag(cfg.Qdiag), [[cfg.R]],
                                    chapter6_constraints(cfg),
                                    SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf, solver="structured"),
                                    observer=filt)
        ctrl = CompiledStochasticMPC(design)
        if self.warm_up:
            ctrl.step(np.array([self.theta0, 0.0, 0.0, 0.0]))
            ctrl.reset()
        return ctrl


def _design_filter(Ts: float, W: float, std: tuple[float, ...]) -> tuple[Any, Any]:
    """The chapter 6 configuration at ``Ts``, ``W`` and the steady-state Kalman filter of the rig's
    measurements (noise ``std``) that both the primary's design and the loop's estimator use."""
    from experiments.chapter6 import Chapter6Config, discrete_model
    from smpc.kalman import KalmanFilter

    cfg = Chapter6Config(Ts=float(Ts), W=float(W))
    V = np.diag([float(s) ** 2 for s in std])
    return cfg, KalmanFilter(discrete_model(cfg), [[cfg.W]], V, process_noise="disturbance")


def output_feedback_estimator(Ts: float, W: float, std: tuple[float, float] = RIG_MEASUREMENT_STD) -> Any:
    """The loop's estimator for :class:`Chapter6OutputFeedbackC`: the design's own steady-state Kalman filter
    (:func:`_design_filter`, the filter :class:`smpc.OutputFeedbackSMPC` is given as its observer), whose error
    covariance is the primary's ``P_e``, behind the loop's bad-sample rule (:class:`rt.loop_estimator.LoopEstimator`)."""
    from rt.loop_estimator import LoopEstimator

    return LoopEstimator(_design_filter(Ts, W, std)[1])
