"""Reproduction of chapter 5: PD, the LQR/MPC comparisons 1-5 and the sampling-time study.

Setting (REFERENCE.md section 2, thesis Tables 5.1-5.5): 180 deg rest-to-rest
manoeuvre (from -180 deg to 0, as in Figures 5.7-5.25), one-flexural-mode
control model, Kalman filter with Q = 100 I4, R = I2, N = Nc = 40, S = P,
Ts = 0.03 s. The plant is the :class:`~plants.flexible_arm.rig.VirtualRig`
(the same arm, saturated drive, 16-bit sensors, hub friction of Table 4.11
on for the comparisons and the PD runs, off for the sampling-time study).

Metrics (:func:`case_metrics`), all from the true plant on the fine grid unless
stated: settling time (2 % band on the hub angle), overshoot, peak |w(L)|, peak
commanded torque, and the fraction of samples and of inter-sample time where
the comparison's deflection constraint ``|chi_2| <= bound`` is violated (None
when the comparison has no deflection constraint).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plants.flexible_arm.effects import Friction
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters
from plants.flexible_arm.rig import VirtualRig
from smpc.classic import PDController
from smpc.integral import IntegralAction
from smpc.kalman import KalmanFilter
from smpc.lqr import LQRController
from smpc.metrics import overshoot, peak_abs, settling_time, violation_fraction, violation_time_fraction
from smpc.mpc import LinearMPC
from smpc.simulation import SimulationResult, simulate
from smpc.systems import augment_integral

__all__ = ["Chapter5Config", "COMPARISONS", "run_chapter5", "case_metrics"]


@dataclass(frozen=True)
class Comparison:
    """One row of Tables 5.1-5.5."""

    number: int
    R: float
    Qdiag: tuple[float, ...]
    tau_max: float | None
    chi2_max: float | None

    @property
    def integral(self) -> bool:
        return len(self.Qdiag) == 5


COMPARISONS: dict[int, Comparison] = {
    1: Comparison(1, 1000.0, (100, 1, 1, 1), None, None),
    2: Comparison(2, 1000.0, (100, 1, 1, 1), 0.214, 0.002),
    3: Comparison(3, 100.0, (100, 1, 1, 1), 0.214, None),
    4: Comparison(4, 100.0, (100, 1, 1, 1), 0.214, 0.003),
    5: Comparison(5, 1.0, (100, 1, 1, 1, 0.05), 0.214, 0.004),
}

PD_GAINS = {"slow": (0.0006, 0.001), "fast": (0.05, 0.03)}

#: Variants of Comparisons 1-5 rerun to show what the results depend on.
SENSITIVITIES = {
    "kalman_applied_input": "the Kalman filter predicts with the torque the drive applies (the command clipped to 0.2145 N m)",
    "coulomb_only": "Coulomb friction only (tau_s = tau_c = 0.0055 N m, no stiction)",
}


@dataclass(frozen=True)
class Chapter5Config:
    """Everything that defines the reproduction (recorded in the JSON)."""

    params: str = "default"
    duration_s: float = 5.0
    theta0_deg: float = -180.0
    theta_ref_deg: float = 0.0
    Ts: float = 0.03
    N: int = 40
    Nc: int = 40
    kalman_Q: float = 100.0
    kalman_R: float = 1.0
    friction: bool = True
    quantize: bool = True
    fine_step_s: float = 5e-4
    pd_Ts: float = 2e-4
    sampling_times: tuple[float, ...] = (0.03, 0.015, 0.005)
    solver: str = "piqp"
    seed: int = 0
    comparisons: tuple[int, ...] = (1, 2, 3, 4, 5)
    pd: bool = True
    kalman_input: str = "commanded"
    sensitivities: tuple[str, ...] = ("kalman_applied_input", "coulomb_only")


def _rig(cfg: Chapter5Config, friction: bool, *, coulomb_only: bool = False) -> VirtualRig:
    """The plant: stiction + Coulomb (Table 4.11), Coulomb only (tau_s = tau_c), or no friction."""
    fr = Friction(tau_s=0.0055, tau_c=0.0055) if coulomb_only else Friction()
    return VirtualRig(cfg.params, [fr] if friction else [], quantize=cfg.quantize)


def _x0(cfg: Chapter5Config) -> np.ndarray:
    return np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])


def _xref(cfg: Chapter5Config) -> np.ndarray:
    return np.array([math.radians(cfg.theta_ref_deg), 0.0, 0.0, 0.0])


def _controller(kind: str, comp: Comparison, model: ArmModel, Ts: float, cfg: Chapter5Config) -> Any:
    sysd = model.discrete(Ts)
    if comp.integral:
        aug = augment_integral(sysd, 0, name="int_e_theta")  # the accumulator IntegralAction implements
        design = aug.system
    else:
        aug, design = None, sysd
    Q = np.diag(comp.Qdiag)
    n = design.n_states
    if kind == "lqr":
        inner: Any = LQRController(design, Q, [[comp.R]])
    else:
        kw: dict[str, Any] = {}
        if comp.tau_max is not None:
            kw.update(u_min=-comp.tau_max, u_max=comp.tau_max)
        if comp.chi2_max is not None:
            G = np.zeros((2, n))
            G[0, 1], G[1, 1] = 1.0, -1.0
            kw["state_constraints"] = (G, np.array([comp.chi2_max, comp.chi2_max]))
        inner = LinearMPC(design, Q, [[comp.R]], cfg.N, Nc=cfg.Nc, S="lqr", solver=cfg.solver, fallback="shift", **kw)
    return IntegralAction(inner, aug) if aug is not None else inner


class SaturatedInputEstimator:
    """Feeds an estimator the torque the drive actually applies, ``clip(u, -tau_max, tau_max)``.

    The controller knows the drive's limit, so its Kalman filter should predict with the
    saturated torque; feeding it the commanded ("ideal") torque makes the estimate run
    ahead of the arm whenever the command saturates.
    """

    def __init__(self, inner: KalmanFilter, tau_max: float) -> None:
        self.inner, self.tau_max = inner, tau_max

    def reset(self) -> None:
        self.inner.reset()

    def estimate(self, y: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
        return self.inner.estimate(y, np.clip(u_prev, -self.tau_max, self.tau_max))


def _kalman(model: ArmModel, Ts: float, cfg: Chapter5Config, kalman_input: str | None = None) -> Any:
    """Kalman filter of 5.5, predicting with the "commanded" torque (the regulator's output, the
    reproduction's default: what a filter wired to the regulator output receives) or the
    "applied" one (:class:`SaturatedInputEstimator`)."""
    sysd = model.discrete(Ts)
    kf = KalmanFilter(sysd, cfg.kalman_Q * np.eye(4), cfg.kalman_R * np.eye(2), x0=_x0(cfg))
    mode = kalman_input or cfg.kalman_input
    if mode == "applied":
        return SaturatedInputEstimator(kf, model.params.tau_max)
    if mode == "commanded":
        return kf
    raise ValueError(f"kalman_input: expected 'applied' or 'commanded', got {mode!r}")


def _fine_steps(Ts: float, cfg: Chapter5Config) -> int:
    return max(5, int(round(Ts / cfg.fine_step_s)))


def case_metrics(res: SimulationResult, cfg: Chapter5Config, chi2_max: float | None, gain_tip: float) -> dict[str, Any]:
    """The metrics of one closed-loop run (keys as the issue's JSON interface names them)."""
    th_f = np.degrees(res.signals_fine["theta_fork"])
    w_f = res.signals_fine["w_flex"] * 1e3
    t_f = res.t_fine
    delta_f = res.x_fine[:, 1]
    idx = res.sample_indices_in_fine()
    target, start = cfg.theta_ref_deg, cfg.theta0_deg
    out: dict[str, Any] = {
        "settling_time_s": settling_time(t_f, th_f, target, start=start),
        "overshoot_deg": overshoot(th_f, target, start),
        "peak_abs_deflection_mm": peak_abs(w_f),
        "peak_abs_torque_nm": peak_abs(res.u),
        "peak_abs_applied_torque_nm": peak_abs(res.signals_fine["tau_applied"]),
        "violation_fraction_samples": None,
        "violation_fraction_intersample": None,
        "final_error_deg": float(th_f[-1] - target),
        "residual_deflection_mm": peak_abs(w_f[t_f >= t_f[-1] - 1.0]),
        "non_optimal_steps": int(sum(1 for s in res.status if not s.usable)),
        "mean_solve_time_ms": float(np.mean(res.solve_time_s) * 1e3),
    }
    if chi2_max is not None:
        out["deflection_bound_mm"] = abs(gain_tip) * chi2_max * 1e3
        out["violation_fraction_samples"] = violation_fraction(delta_f[idx], chi2_max, tol=1e-3 * chi2_max)
        out["violation_fraction_intersample"] = violation_time_fraction(t_f, delta_f, chi2_max, tol=1e-3 * chi2_max)
        out["peak_abs_chi2_at_samples"] = peak_abs(delta_f[idx])
        out["peak_abs_chi2_intersample"] = peak_abs(delta_f)
    return out


def _run(plant: VirtualRig, ctrl: Any, est: Any, cfg: Chapter5Config, Ts: float, *, feedback: str = "estimate") -> SimulationResult:
    return simulate(plant, ctrl, duration=cfg.duration_s, x0=_x0(cfg), estimator=est, feedback=feedback,
                    reference=_xref(cfg), fine_steps=_fine_steps(Ts, cfg) if feedback != "measurement" else 1,
                    seed=cfg.seed)


@dataclass
class Chapter5Results:
    """Raw runs (for the figures) and the metrics (for the table and JSON)."""

    config: Chapter5Config
    runs: dict[str, SimulationResult] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0


def run_chapter5(cfg: Chapter5Config = Chapter5Config(), *, progress: bool = True) -> Chapter5Results:
    """Run every case of chapter 5 and compute the metrics.

    Returns runs keyed ``"pd_slow"``, ``"pd_fast"``, ``"c{n}_lqr"``, ``"c{n}_mpc"``, ``"ts_{Ts}"`` and,
    ``"{sensitivity}:c{n}_lqr"``/``"_mpc"`` for each of :data:`SENSITIVITIES` in ``cfg.sensitivities``.
    """
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    params = get_parameters(cfg.params)
    model = ArmModel(params, 1)
    g = float(model.tip_gains[0])
    out = Chapter5Results(cfg)
    jobs: list[tuple[str, Any]] = []
    for name in PD_GAINS if cfg.pd else ():
        jobs.append((f"pd_{name}", None))
    for c in cfg.comparisons:
        jobs += [(f"c{c}_lqr", None), (f"c{c}_mpc", None)]
    for Ts in cfg.sampling_times:
        jobs.append((f"ts_{Ts:g}", None))
    for sens in cfg.sensitivities:
        if sens not in SENSITIVITIES:
            raise ValueError(f"sensitivities: unknown {sens!r}; expected some of {sorted(SENSITIVITIES)}")
        for c in cfg.comparisons:
            jobs += [(f"{sens}:c{c}_lqr", None), (f"{sens}:c{c}_mpc", None)]
    bar = tqdm(jobs, desc="chapter 5", unit="run", disable=not progress)
    comps: dict[str, Any] = {}
    pd: dict[str, Any] = {}
    study: dict[str, Any] = {}
    sens_out: dict[str, Any] = {}
    for key, _ in bar:
        bar.set_postfix_str(key)
        if key.startswith("pd_"):
            kp, kd = PD_GAINS[key[3:]]
            ctrl = PDController(kp, kd, cfg.pd_Ts)
            res = simulate(_rig(cfg, cfg.friction), ctrl, duration=cfg.duration_s, x0=_x0(cfg), feedback="measurement",
                           reference=np.array([math.radians(cfg.theta_ref_deg)]), fine_steps=1, seed=cfg.seed)
            pd[key[3:]] = case_metrics(res, cfg, None, g)
        elif key.startswith("ts_"):
            Ts = float(key[3:])
            comp = COMPARISONS[2]
            ctrl = _controller("mpc", comp, model, Ts, cfg)
            res = _run(_rig(cfg, False), ctrl, _kalman(model, Ts, cfg), cfg, Ts)
            study[f"{Ts:g}"] = case_metrics(res, cfg, comp.chi2_max, g)
        else:
            sens, _, k2 = key.rpartition(":")
            c = int(k2[1:k2.index("_")])
            kind = k2.split("_")[1]
            comp = COMPARISONS[c]
            ctrl = _controller(kind, comp, model, cfg.Ts, cfg)
            coulomb_only = sens == "coulomb_only"
            kin = "applied" if sens == "kalman_applied_input" else None
            res = _run(_rig(cfg, cfg.friction, coulomb_only=coulomb_only), ctrl, _kalman(model, cfg.Ts, cfg, kin), cfg, cfg.Ts)
            target = sens_out.setdefault(sens, {}) if sens else comps
            target.setdefault(str(c), {})[kind] = case_metrics(res, cfg, comp.chi2_max, g)
        out.runs[key] = res
    bar.close()
    diff = None
    if "c1_lqr" in out.runs and "c1_mpc" in out.runs:
        a, b = out.runs["c1_lqr"], out.runs["c1_mpc"]
        diff = float(max(np.max(np.abs(a.x_fine - b.x_fine)), np.max(np.abs(a.u - b.u))))
    kf = KalmanFilter(model.discrete(cfg.Ts), cfg.kalman_Q * np.eye(4), cfg.kalman_R * np.eye(2))
    slow = float(np.max(np.abs(kf.gains.error_poles)))
    out.metrics = {"comparisons": comps, "comparison1_max_abs_diff": diff, "sampling_study": study, "pd": pd,
                   "kalman": {"slowest_error_pole": slow, "time_constant_s": -cfg.Ts / math.log(slow)}}
    if sens_out:
        out.metrics["sensitivity"] = sens_out
    out.elapsed_s = time.perf_counter() - t_start
    return out
