"""``smpc study output-feedback``: what a loop that measures outputs sees, per controller, on the same noise.

Plant: the peer segway (:mod:`plants.ampyc_linear`, ``x+ = A x + B u + w``) with a position-only
measurement ``y = x1 + v`` (:data:`SCENARIOS`). The loop runs the steady-state Kalman filter of
(5.13) (:class:`smpc.KalmanFilter`, current-estimate form, the filter ``smpc.simulate(feedback="estimate")``
runs) and hands each controller what it would get on a rig:

``perfect_state_smpc``
    :class:`smpc.StochasticMPC` given the true state (the reference: no rig gives it).
``certainty_equivalent_smpc``
    The same controller given the estimate ``x(k|k)`` (today's deployment).
``output_feedback_smpc``
    :class:`smpc.OutputFeedbackSMPC` given the estimate (chance constraints on ``Xhat + P_e``).
``nominal_mpc_certainty_equivalent``
    :class:`smpc.NominalMPC` (hard bounds, no back-off) given the estimate.

Noise (one law per study, all of mean 0 and the design's covariances; the standardised draws of
:func:`experiments.peer_study.standard_noise`, the two-point law with kick probability ``q``
(``q = p`` by default: the law that attains Cantelli's bound at the design probability)): the process noise ``w = chol(W) e``, the measurement
noise ``v = sqrt(V) e`` and the filter's initial error ``x(0) - x(0|-1) = chol(Pbar) e`` (the
stationary filter's prior covariance, as the design assumes). Run ``r`` draws them from
``SeedSequence(seed, spawn_key=(law index, r))``; every controller of the run sees the same ones.

Violations of ``d' v <= b`` at each step (states ``x(1..T)``, inputs ``u(0..T-1)``) are counted
over the runs (:func:`experiments.peer_report.violation_counts`); each estimate has a Clopper-Pearson
interval at level ``1 - alpha / m`` (Bonferroni over the ``m`` constraint-step pairs of a controller,
``alpha = 0.05``). A controller *holds p* when no corrected interval lies wholly above ``p``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from experiments.output_feedback_arm import ARM_SCENARIOS, ArmRigScenario, arm_constraints, arm_weights
from experiments.peer_report import violation_counts
from experiments.peer_study import LAWS, standard_noise
from experiments.peer_study import SCENARIOS as PEER_SCENARIOS
from plants.ampyc_linear import SegwayParameters, segway_constraints, segway_system, segway_weights
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar

__all__ = ["ALL_SCENARIOS", "CONTROLLERS", "SCENARIOS", "OFStudyConfig", "problem", "build_controllers", "design_filter", "run_noise", "simulate_run",
           "summarise_controller", "summarise"]

CONTROLLERS = ("perfect_state_smpc", "certainty_equivalent_smpc", "output_feedback_smpc",
               "nominal_mpc_certainty_equivalent", "tightened_qp_certainty_equivalent", "tightened_qp_output_feedback")

#: named scenarios: the peer study's plant with a position-only measurement of standard deviation
#: ``measurement_std_deg``. ``velocity_bound``: the velocity bound (20 deg/s) binds from the first steps,
#: where the unmeasured velocity's estimation error (std 2.4 deg/s against the process noise's 1.3) is
#: largest relative to the one-step covariance; ``notebook``: ampyc's own problem.
SCENARIOS: dict[str, SegwayParameters] = {"velocity_bound": PEER_SCENARIOS["velocity_bound"],
                                          "notebook": PEER_SCENARIOS["notebook"]}

#: every ``--scenario``: the segway's (:data:`SCENARIOS`) and the arm's on the virtual rig
#: (:data:`experiments.output_feedback_arm.ARM_SCENARIOS`)
ALL_SCENARIOS: tuple[str, ...] = tuple(sorted(SCENARIOS)) + tuple(sorted(ARM_SCENARIOS))


@dataclass(frozen=True)
class OFStudyConfig:
    """Configuration of the output-feedback study (recorded in its JSON).

    Parameters
    ----------
    runs : int
        Monte Carlo runs (1000 for the issue's target; fewer for a look).
    seed : int
        Root seed.
    scenario : str
        One of :data:`ALL_SCENARIOS`: a segway scenario (:data:`SCENARIOS`) or an arm one on the virtual rig
        (:data:`experiments.output_feedback_arm.ARM_SCENARIOS`: its sensor chain and horizon are the
        scenario's, ``measurement_std_deg`` and ``horizon`` are not used).
    law : str
        Noise law of ``w``, ``v`` and the initial error (:data:`experiments.peer_study.LAWS`).
    probability : float
        Design ``p`` of every chance constraint (0.2: with the ``velocity_bound`` scenario the constraint binds
        from the first steps and, under the two-point law, the true-state SMPC's violation reaches p).
    measurement_std_deg : float
        Standard deviation of the position measurement [deg] (1.0).
    horizon : int
        SMPC horizon ``N`` (10, the notebook's).
    alpha : float
        Family-wise error of the Bonferroni-corrected Clopper-Pearson intervals (0.05).
    tolerance : float
        Relative slack not counted as a violation (1e-4, the solvers' accuracy).
    two_point_q : float, optional
        Kick probability of the two-point law (``None``: ``q = p``, Cantelli's extremal law at the design
        probability, whose kick ``sqrt((1-q)/q) sigma`` then equals the one-step back-off exactly, so a mean on
        the back-off is met but not crossed; ``q`` a little below ``p`` crosses it with probability ``q``).
    controllers : tuple of str
        Subset of :data:`CONTROLLERS`.
    """

    runs: int = 1000
    seed: int = 0
    scenario: str = "velocity_bound"
    law: str = "gaussian"
    probability: float = 0.2
    measurement_std_deg: float = 1.0
    horizon: int = 10
    alpha: float = 0.05
    tolerance: float = 1e-4
    two_point_q: float | None = None
    controllers: tuple[str, ...] = CONTROLLERS

    def __post_init__(self) -> None:
        positive_int("runs", self.runs)
        positive_int("horizon", self.horizon, minimum=2)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValidationError("seed", f"expected an integer >= 0, got {self.seed!r}")
        if self.scenario not in ALL_SCENARIOS:
            raise ValidationError("scenario", f"expected one of {list(ALL_SCENARIOS)}, got {self.scenario!r}")
        if self.law not in LAWS:
            raise ValidationError("law", f"expected one of {LAWS}, got {self.law!r}")
        real_scalar("probability", self.probability, positive=True, high=1.0, high_inclusive=False)
        real_scalar("measurement_std_deg", self.measurement_std_deg, positive=True)
        real_scalar("alpha", self.alpha, positive=True, high=1.0, high_inclusive=False)
        real_scalar("tolerance", self.tolerance, nonnegative=True)
        if self.two_point_q is not None:
            real_scalar("two_point_q", self.two_point_q, positive=True, high=1.0, high_inclusive=False)
        if not self.controllers or any(c not in CONTROLLERS for c in self.controllers):
            raise ValidationError("controllers", f"expected some of {CONTROLLERS}, got {self.controllers!r}")

    @property
    def is_arm(self) -> bool:
        """Whether the scenario is the arm on the virtual rig."""
        return self.scenario in ARM_SCENARIOS

    @property
    def plant(self) -> SegwayParameters:
        """The segway scenario's parameters (an arm scenario: :attr:`arm`)."""
        if self.is_arm:
            raise ValidationError("scenario", f"{self.scenario!r} is an arm scenario (OFStudyConfig.arm)")
        return dataclasses.replace(SCENARIOS[self.scenario], horizon=self.horizon)

    @property
    def arm(self) -> ArmRigScenario:
        """The arm scenario's parameters."""
        if not self.is_arm:
            raise ValidationError("scenario", f"{self.scenario!r} is a segway scenario (OFStudyConfig.plant)")
        return ARM_SCENARIOS[self.scenario]

    @property
    def q(self) -> float:
        """The two-point law's kick probability in force."""
        return self.probability if self.two_point_q is None else float(self.two_point_q)

    @property
    def V(self) -> NDArray[np.float64]:
        """``Cov(v)`` (1, 1) [rad^2]."""
        return np.array([[math.radians(self.measurement_std_deg) ** 2]])

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["plant"] = asdict(self.arm if self.is_arm else self.plant)
        if self.is_arm:
            from experiments.output_feedback_arm import arm_measurement_cov

            d["plant"].update(steps=self.arm.steps, design_V=np.diag(arm_measurement_cov(self.arm)).tolist(),
                              delay_in_design_model=False)
        return d


C_POSITION = np.array([[1.0, 0.0]])


def build_controllers(config: OFStudyConfig) -> dict[str, Any]:
    """The controllers of ``config`` on its plant (one instance each, reset per run)."""
    if config.is_arm:
        from experiments.output_feedback_arm import build_arm_controllers

        return build_arm_controllers(config.arm, config.probability, config.controllers)
    from smpc.nominal import NominalMPC
    from smpc.output_feedback import OutputFeedbackSMPC
    from smpc.stochastic import SMPCConfig, StochasticMPC
    from smpc.tightened import TightenedConfig, TightenedSMPC

    plant = config.plant
    sysd = segway_system(plant)
    Q, R = segway_weights(plant)
    cons = segway_constraints(plant, config.probability)
    cfg = SMPCConfig(N=plant.horizon)
    out: dict[str, Any] = {}
    ofb: OutputFeedbackSMPC | None = None
    for name in config.controllers:
        if name in ("output_feedback_smpc", "tightened_qp_output_feedback") and ofb is None:
            ofb = OutputFeedbackSMPC(sysd, plant.W, config.V, Q, R, cons, cfg, C=C_POSITION)
        if name == "output_feedback_smpc":
            out[name] = ofb
        elif name == "nominal_mpc_certainty_equivalent":
            out[name] = NominalMPC(sysd, Q, R, plant.horizon, cons)
        elif name == "tightened_qp_certainty_equivalent":  # offline-tightened with the disturbance alone
            out[name] = TightenedSMPC(sysd, plant.W, Q, R, cons, TightenedConfig(N=plant.horizon, p_xf=cfg.p_xf))
        elif name == "tightened_qp_output_feedback":  # the estimate's model, Cov = X(i) + P_e offline
            assert ofb is not None  # built above for either output-feedback controller
            out[name] = TightenedSMPC(ofb.system, ofb.S, Q, R, cons, TightenedConfig(N=plant.horizon, p_xf=cfg.p_xf),
                                      state_error_cov=ofb.P_e)
        else:
            out[name] = StochasticMPC(sysd, plant.W, Q, R, cons, cfg)
    return out


def design_filter(config: OFStudyConfig, x0: NDArray[np.float64] | None = None) -> Any:
    """The loop's steady-state Kalman filter (the one :class:`smpc.OutputFeedbackSMPC` designs with), prior mean ``x0``."""
    from smpc.kalman import KalmanFilter

    sysd = segway_system(config.plant).with_outputs(C_POSITION)
    return KalmanFilter(sysd, config.plant.W, config.V, x0=x0, process_noise="disturbance")


def run_noise(config: OFStudyConfig, run: int, P_prior: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Run ``run``'s draws: ``w`` (T, 2), ``v`` (T, 1), the filter's initial error ``e0`` (2,) of covariance ``P_prior``."""
    seq = np.random.SeedSequence(config.seed, spawn_key=(LAWS.index(config.law), run))
    rng = np.random.default_rng(seq)
    T = config.plant.steps
    e = standard_noise(config.law, (T * 2 + T + 2,), rng, q=config.q)  # two-point: Cantelli's law at q
    w = e[: 2 * T].reshape(T, 2) @ np.linalg.cholesky(config.plant.W).T
    v = e[2 * T: 3 * T].reshape(T, 1) * math.sqrt(float(config.V[0, 0]))
    e0 = np.linalg.cholesky(P_prior) @ e[3 * T:]
    return {"w": w, "v": v, "e0": e0}


def simulate_run(controllers: dict[str, Any], config: OFStudyConfig, noise: dict[str, NDArray[np.float64]],
                 make_filter: Callable[[NDArray[np.float64]], Any]) -> dict[str, NDArray]:
    """Every controller's loop (plant, filter, controller) from ``x0`` on the same draws.

    Returns per controller ``x`` (T+1, 2) true states, ``xhat`` (T, 2), ``u`` (T, 1), ``t`` (T,) step
    times [s], ``code`` (T,) exit codes (-1: none).
    """
    plant = config.plant
    sysd = segway_system(plant)
    A, B = sysd.A, sysd.B
    T = plant.steps
    out: dict[str, NDArray] = {}
    for name, ctrl in controllers.items():
        x, xh = np.empty((T + 1, 2)), np.empty((T, 2))
        u, t, code = np.empty((T, 1)), np.empty(T), np.full(T, -1, dtype=np.int64)
        x[0] = plant.x0
        filt = make_filter(plant.x0 - noise["e0"])  # prior of the first measurement: x(0) - e0
        ctrl.reset()
        u_prev = np.zeros(1)
        for k in range(T):
            y = C_POSITION @ x[k] + noise["v"][k]
            xh[k] = filt.estimate(y, u_prev)
            t0 = time.perf_counter()
            res = ctrl.step(x[k].copy() if name == "perfect_state_smpc" else xh[k].copy())
            t[k] = time.perf_counter() - t0
            u[k] = res.u
            code[k] = -1 if res.exit_code is None else int(res.exit_code)
            u_prev = u[k]
            x[k + 1] = A @ x[k] + B @ u[k] + noise["w"][k]
        out.update({f"{name}_x": x, f"{name}_xhat": xh, f"{name}_u": u, f"{name}_t": t, f"{name}_code": code})
    return out


def _interval(k: int, n: int, level: float) -> tuple[float, float]:
    from smpc import clopper_pearson

    return clopper_pearson(k, n, level)


def summarise_controller(config: OFStudyConfig, x: NDArray, u: NDArray, t: NDArray, code: NDArray) -> dict[str, Any]:
    """One controller's entry: ``holds_p``, ``worst_violation``, ``per_constraint``, cost, times, exit codes."""
    cons, Q, R = problem(config)
    n = x.shape[0]
    counts, _ = violation_counts(x, u, cons, config.tolerance)
    m = counts.size
    level = 1.0 - config.alpha / m
    p = config.probability
    per: dict[str, Any] = {}
    worst: dict[str, Any] | None = None
    for j, c in enumerate(cons):
        row = counts[j]
        s = int(np.argmax(row))
        lo, hi = _interval(int(row[s]), n, level)
        entry = {"p_hat": row[s] / n, "ci_low": lo, "ci_high": hi, "step": s + 1 if c.on == "state" else s,
                 "above_p": bool(lo > p), "steps_above_p": int(sum(_interval(int(k), n, level)[0] > p for k in row)),
                 "per_step_counts": row.tolist()}
        per[c.name] = entry
        if worst is None or entry["p_hat"] > worst["p_hat"]:
            worst = {"p_hat": entry["p_hat"], "ci_low": lo, "ci_high": hi, "constraint": c.name, "step": entry["step"]}
    cost = np.einsum("rti,ij,rtj->r", x[:, :-1], Q, x[:, :-1]) + np.einsum("rti,ij,rtj->r", u, R, u)
    se = float(cost.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    codes, freq = np.unique(code, return_counts=True)
    return {"holds_p": not any(v["above_p"] for v in per.values()), "worst_violation": worst, "per_constraint": per,
            "cost": {"mean": float(cost.mean()), "ci_low": float(cost.mean() - 1.96 * se),
                     "ci_high": float(cost.mean() + 1.96 * se)},
            "solve_time_ms": {"median": 1e3 * float(np.median(t)), "p99": 1e3 * float(np.percentile(t, 99))},
            "exit_code_counts": {str(int(c)): int(f) for c, f in zip(codes, freq)},
            "interval_level": level, "family_size": m}


def problem(config: OFStudyConfig) -> tuple[list[Any], NDArray[np.float64], NDArray[np.float64]]:
    """The scenario's chance constraints at the design ``p`` and its weights ``Q``, ``R``."""
    if config.is_arm:
        return arm_constraints(config.arm, config.probability), *arm_weights(config.arm)
    return segway_constraints(config.plant, config.probability), *segway_weights(config.plant)


def _stacked(runs: list[dict[str, NDArray]], name: str) -> list[NDArray]:
    """Controller ``name``'s ``x``, ``u``, ``t``, ``code`` over the runs, stacked along a first axis."""
    return [np.stack([r[f"{name}_{key}"] for r in runs]) for key in ("x", "u", "t", "code")]


def summarise(config: OFStudyConfig, runs: list[dict[str, NDArray]]) -> dict[str, Any]:
    """Every controller's entry over ``runs`` (the stored arrays of :func:`simulate_run`)."""
    res: dict[str, Any] = {}
    for c in config.controllers:
        x, u, t, code = _stacked(runs, c)
        res[c] = summarise_controller(config, x, u, t.reshape(-1), code.reshape(-1))
    ref = res.get("perfect_state_smpc")
    for r in res.values():
        r["cost_ratio_to_perfect_state"] = None if ref is None else r["cost"]["mean"] / ref["cost"]["mean"]
    return res
