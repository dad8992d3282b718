"""The arm scenarios of ``smpc study output-feedback``: the flexible arm on the virtual rig, measured as the rig measures.

Plant: :class:`plants.flexible_arm.rig.VirtualRig` (one flexural mode, the drive's torque limit) with its
sensor chain: the hub potentiometer and the strain gauge, white Gaussian voltage noise on each channel
(``hub_noise_std`` [rad] and ``gauge_noise_std`` [m] in the sensor's units), both read through the rig's
16-bit +-10 V ADC (:class:`plants.flexible_arm.sensors.ADC`: one step is 0.363 mrad on the hub and 2.29 um on
the gauge), and the rig's input delay (:class:`plants.flexible_arm.effects.TimeDelay`, ``delay_s``: DAQ
output, drive current loop and bus latency; the controller's own computation adds to it on a rig).

The design (the controllers of :data:`experiments.output_feedback_study.CONTROLLERS`): the chapter 6 model
(:func:`experiments.chapter6.discrete_model`, the rig's own linear model sampled at ``Ts``), its SMPC
configuration (``N``, ``eps``, ``mu``, ``p_xf``, facet terminal form) with the exact first stage (6.14), and
weights, with the measurement covariance ``V = diag(sigma_i^2 + q_i^2 / 12)``: the voltage noise plus the
uniform quantisation variance of one ADC step ``q_i``. The delay is **not** in the design model (it would
need the previous command as a fifth state); :data:`ARM_SCENARIOS` holds each scenario with and without it,
so its effect is measured on the same draws.

Noise per run ``r`` (``SeedSequence(seed, spawn_key=(law index, r))``, spawned into two): the first child
draws the process torque ``w`` (T,) ``= sqrt(W) e`` and the filter's initial error ``e0 = chol(Pbar) e``
from the study's law (:func:`experiments.peer_study.standard_noise`); the second seeds the rig's voltage
noise (Gaussian, the rig's), the same for every controller of the run (two draws per sample whatever the
state), so every controller sees the same realisations.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.constraints import ChanceConstraint
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar

__all__ = ["ARM_SCENARIOS", "ArmRigScenario", "arm_constraints", "arm_filter", "arm_measurement_cov", "arm_model", "arm_rig",
           "arm_weights", "arm_run_noise", "build_arm_controllers", "simulate_arm_run"]


@dataclass(frozen=True)
class ArmRigScenario:
    """The arm on the virtual rig: manoeuvre, constraints, sensor chain (module notes).

    Parameters
    ----------
    theta0_deg : float
        Initial hub angle [deg] (at rest; the controllers regulate to 0).
    duration_s : float
        Simulated time [s] (``steps = duration_s / Ts``).
    velocity_bound : float
        ``|chi3| <= velocity_bound``: the hub velocity [rad/s], the constraint that binds during the swing.
    chi2_max, chi4_max, tau_max : float
        ``|chi2|`` (flexural coordinate), ``|chi4|`` (its rate) and ``|tau|`` [N m] bounds.
    hub_noise_std, gauge_noise_std : float
        Voltage noise of the potentiometer [rad] and the strain gauge [m], in the sensor's units
        (the flagship's measured setting: 1.7 mrad, 0.5 mm).
    quantize : bool
        Read both channels through the rig's 16-bit ADC.
    delay_s : float
        The rig's input delay [s] (0: none).
    Ts, W, N : float, float, int
        Sample time [s], variance of the torque noise held over a sample [(N m)^2], SMPC horizon.
    """

    theta0_deg: float = -20.0
    duration_s: float = 1.5
    velocity_bound: float = 0.5
    chi2_max: float = 0.0021
    chi4_max: float = 0.1
    tau_max: float = 0.124
    hub_noise_std: float = 1.7e-3
    gauge_noise_std: float = 0.5e-3
    quantize: bool = True
    delay_s: float = 0.003
    Ts: float = 0.02
    W: float = 4e-4
    N: int = 10

    def __post_init__(self) -> None:
        real_scalar("theta0_deg", self.theta0_deg)
        for name in ("duration_s", "velocity_bound", "chi2_max", "chi4_max", "tau_max", "Ts", "W"):
            real_scalar(name, getattr(self, name), positive=True)
        for name in ("hub_noise_std", "gauge_noise_std", "delay_s"):
            real_scalar(name, getattr(self, name), nonnegative=True)
        if self.delay_s >= self.Ts:
            raise ValidationError("delay_s", f"expected a delay shorter than Ts={self.Ts} s, got {self.delay_s}")
        positive_int("N", self.N, minimum=2)

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.Ts))

    @property
    def x0(self) -> NDArray[np.float64]:
        """``[alpha, delta1, alpha', delta1']`` at rest at ``theta0_deg``."""
        return np.array([math.radians(self.theta0_deg), 0.0, 0.0, 0.0])

    def replace(self, **changes: Any) -> "ArmRigScenario":
        return dataclasses.replace(self, **changes)


#: ``arm_rig``: the -20 deg swing under a 0.5 rad/s hub speed limit, measured with the rig's noise, ADC and
#: 3 ms input delay; ``arm_rig_no_delay``: the same without the delay (the design model's assumption).
ARM_SCENARIOS: dict[str, ArmRigScenario] = {"arm_rig": ArmRigScenario(),
                                            "arm_rig_no_delay": ArmRigScenario(delay_s=0.0)}


def _chapter6(sc: ArmRigScenario, p: float) -> Any:
    from experiments.chapter6 import Chapter6Config

    return Chapter6Config(Ts=sc.Ts, W=sc.W, N=sc.N, p=p, chi2_max=sc.chi2_max, chi4_max=sc.chi4_max,
                          tau_max=sc.tau_max)


@functools.lru_cache(maxsize=8)
def arm_model(sc: ArmRigScenario) -> Any:
    """The design model (the chapter 6 arm at ``Ts``; ``C``: hub angle and tip deflection; an immutable
    :class:`smpc.systems.LTISystem`, cached per scenario: the mode shapes take a while)."""
    from experiments.chapter6 import discrete_model

    return discrete_model(_chapter6(sc, 0.5))


def arm_constraints(sc: ArmRigScenario, p: float) -> list[ChanceConstraint]:
    """Chapter 6's chance constraints at ``p`` with the scenario's bounds, and ``|chi3| <= velocity_bound``."""
    from experiments.chapter6 import chapter6_constraints

    cons = chapter6_constraints(_chapter6(sc, p))
    return cons + ChanceConstraint.box(2, -sc.velocity_bound, sc.velocity_bound, p, size=4)


def arm_weights(sc: ArmRigScenario) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Chapter 6's ``Q = diag(50, 1, 1, 1)``, ``R = 100``."""
    cfg = _chapter6(sc, 0.5)
    return np.diag(cfg.Qdiag), np.array([[cfg.R]])


def _sensors() -> tuple[Any, Any]:
    from plants.flexible_arm.sensors import potentiometer, strain_gauge

    return potentiometer(), strain_gauge()


def arm_measurement_cov(sc: ArmRigScenario) -> NDArray[np.float64]:
    """``V`` (2, 2) [rad^2, m^2]: ``sigma_i^2`` plus, when quantised, one ADC step's ``q_i^2 / 12``."""
    var = []
    for sens, std in zip(_sensors(), (sc.hub_noise_std, sc.gauge_noise_std)):
        var.append(std**2 + (sens.resolution**2 / 12.0 if sc.quantize else 0.0))
    return np.diag(var)


def arm_rig(sc: ArmRigScenario) -> Any:
    """The virtual rig of the scenario (voltage noise, ADC, delay)."""
    from plants.flexible_arm.effects import TimeDelay
    from plants.flexible_arm.rig import VirtualRig

    pot, gauge = _sensors()
    volts = [std / (abs(s.calibration.gain) * s.calibration.to_si)
             for s, std in zip((pot, gauge), (sc.hub_noise_std, sc.gauge_noise_std))]
    effects = [TimeDelay(sc.delay_s)] if sc.delay_s > 0 else []
    return VirtualRig(effects=effects, theta_noise_std=volts[0], w_noise_std=volts[1], quantize=sc.quantize)


def build_arm_controllers(sc: ArmRigScenario, p: float, names: tuple[str, ...]) -> dict[str, Any]:
    """The controllers ``names`` (of :data:`experiments.output_feedback_study.CONTROLLERS`) designed for ``sc``."""
    from smpc.nominal import NominalMPC
    from smpc.output_feedback import OutputFeedbackSMPC
    from smpc.stochastic import SMPCConfig, StochasticMPC
    from smpc.tightened import TightenedConfig, TightenedSMPC

    c6 = _chapter6(sc, p)
    sysd, cons = arm_model(sc), arm_constraints(sc, p)
    Q, R = arm_weights(sc)
    W = np.array([[sc.W]])
    # the exact first stage (6.14): with chapter 6's linearised one (6.15) the tangent's margin eps/2 x_max
    # (0.05 rad/s on the speed limit) alone exceeds Cantelli's back-off (2 sigma = 0.03 rad/s at p = 0.2), so the
    # bound could never be tight and no violation of p could be seen
    cfg = SMPCConfig(N=sc.N, eps=c6.eps, mu=c6.mu, p_xf=c6.p_xf, terminal_form=c6.terminal_form,
                     first_stage="exact", terminal_fallback=c6.terminal_fallback, relaxation_search="guided")
    qp = TightenedConfig(N=sc.N, p_xf=c6.p_xf)
    ofb = None
    out: dict[str, Any] = {}
    for name in names:
        if name in ("output_feedback_smpc", "tightened_qp_output_feedback") and ofb is None:
            ofb = OutputFeedbackSMPC(sysd, W, arm_measurement_cov(sc), Q, R, cons, cfg)
        if name == "output_feedback_smpc":
            out[name] = ofb
        elif name == "nominal_mpc_certainty_equivalent":
            out[name] = NominalMPC(sysd, Q, R, sc.N, cons)
        elif name == "tightened_qp_certainty_equivalent":
            out[name] = TightenedSMPC(sysd, W, Q, R, cons, qp)
        elif name == "tightened_qp_output_feedback":
            assert ofb is not None  # built above for either output-feedback controller
            out[name] = TightenedSMPC(ofb.system, ofb.S, Q, R, cons, qp, state_error_cov=ofb.P_e)
        else:
            out[name] = StochasticMPC(sysd, W, Q, R, cons, cfg)
    return out


def arm_filter(sc: ArmRigScenario, x0: NDArray[np.float64] | None = None) -> Any:
    """The loop's steady-state Kalman filter (the output-feedback design's), prior mean ``x0``."""
    from smpc.kalman import KalmanFilter

    return KalmanFilter(arm_model(sc), [[sc.W]], arm_measurement_cov(sc), x0=x0, process_noise="disturbance")


@functools.lru_cache(maxsize=8)
def _prior_cov(sc: ArmRigScenario) -> NDArray[np.float64]:
    """The stationary filter's prior covariance ``Pbar`` (4, 4) (read-only)."""
    P = np.array(arm_filter(sc).gains.P_prior)
    P.setflags(write=False)
    return P


def arm_run_noise(sc: ArmRigScenario, law: str, q: float, seed: int, run: int) -> dict[str, Any]:
    """Run ``run``'s draws: ``w`` (T,) [N m], the filter's initial error ``e0`` (4,), ``rig_seed`` (module notes)."""
    from experiments.peer_study import LAWS, standard_noise

    draws, rig_seed = np.random.SeedSequence(seed, spawn_key=(LAWS.index(law), run)).spawn(2)
    e = standard_noise(law, (sc.steps + 4,), np.random.default_rng(draws), q=q)
    P_prior = _prior_cov(sc)
    return {"w": math.sqrt(sc.W) * e[: sc.steps], "e0": np.linalg.cholesky(P_prior) @ e[sc.steps:],
            "rig_seed": rig_seed}


def simulate_arm_run(controllers: dict[str, Any], sc: ArmRigScenario, noise: dict[str, Any],
                     rig: Any | None = None, filt: Any | None = None) -> dict[str, NDArray]:
    """Every controller's loop (rig, its sensors, the filter, the controller) on the same draws.

    Per sample: ``y = rig.measure()`` (noise, ADC), ``xhat = filter.estimate(y, u_prev)``, the controller's
    step (on the rig's true state for ``perfect_state_smpc``), then ``rig.advance(u, w, Ts)`` (the delay
    inside). ``rig``, ``filt``: the scenario's rig and design filter to reuse (reset here; built when
    omitted). Returns per controller ``x`` (T+1, 4) true states, ``xhat`` (T, 4), ``y`` (T, 2), ``u`` (T, 1),
    ``t`` (T,) step times [s], ``code`` (T,) exit codes (-1: none).
    """
    rig = arm_rig(sc) if rig is None else rig
    filt = arm_filter(sc) if filt is None else filt
    T = sc.steps
    out: dict[str, NDArray] = {}
    for name, ctrl in controllers.items():
        x, xh, y = np.empty((T + 1, 4)), np.empty((T, 4)), np.empty((T, 2))
        u, t, code = np.empty((T, 1)), np.empty(T), np.full(T, -1, dtype=np.int64)
        rig.reset(sc.x0, np.random.default_rng(noise["rig_seed"]))
        filt.reset(sc.x0 - noise["e0"])  # prior of the first measurement: x(0) - e0
        ctrl.reset()
        u_prev = np.zeros(1)
        for k in range(T):
            x[k] = rig.state()
            y[k] = rig.measure()
            xh[k] = filt.estimate(y[k], u_prev)
            t0 = time.perf_counter()
            res = ctrl.step(x[k].copy() if name == "perfect_state_smpc" else xh[k].copy())
            t[k] = time.perf_counter() - t0
            uk = np.asarray(res.u, dtype=float).reshape(-1)
            u[k] = uk if np.all(np.isfinite(uk)) else u_prev  # a controller without a plan holds its command
            code[k] = -1 if res.exit_code is None else int(res.exit_code)
            u_prev = u[k]
            rig.advance(u[k], np.array([noise["w"][k]]), sc.Ts)
        x[T] = rig.state()
        out.update({f"{name}_x": x, f"{name}_xhat": xh, f"{name}_y": y, f"{name}_u": u, f"{name}_t": t,
                    f"{name}_code": code})
    return out
