"""The flagship study: stochastic vs nominal MPC on the arm, the example of thesis 6.6.

Setting (REFERENCE.md section 3): the one-mode arm discretised at Ts = 0.02 s,
additive torque noise of variance 4e-4 (N m)^2 held over each sample, N = 20,
K_LQ and S = P from Q = diag(50, 1, 1, 1), R = 100, eps = 0.2, mu = 1.1, all
probabilities 0.6 on ``-pi <= chi1 <= 0.5236``, ``|chi2| <= 0.0021``,
``|chi4| <= 0.02``, ``|tau| <= 0.124``. Perfect state information, as the thesis
assumes (the controllers see the true state of the linear model).

Assumptions where the thesis is silent (all recorded in the results):
the manoeuvre is -90 deg to 0 at rest over 5 s (250 steps, what Figures 6.1-6.5
suggest); the terminal probability p_xf = 0.6 with a union bound over Xf's facets;
the nominal MPC is :class:`smpc.nominal.NominalMPC` (the same bounds as hard
constraints, state constraints dropped when its QP is infeasible); both
controllers see the same noise realisation in a run; run ``r`` uses the noise
of ``SeedSequence(seed).spawn(runs)[r]``.

Each run is stored as it finishes (``DIR/runs/<config hash>/run_<seed>_<index>.npz``, written
atomically); rerunning the same configuration skips the finished runs, so an
interrupted study resumes without losing work.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import stats

from experiments.versions import versions
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters
from smpc.constraints import ChanceConstraint
from smpc.nominal import NominalMPC

if TYPE_CHECKING:
    from smpc.stochastic import StochasticMPC

# smpc.stochastic (the SDP controller) imports cvxpy, about 3 s: only the functions that build an SDP
# controller import it, so the QP kinds of this module start their Monte Carlo workers without it.

__all__ = ["Chapter6Config", "chapter6_constraints", "build_controllers", "run_one", "run_chapter6", "summarize"]

CONTROLLERS = ("smpc", "nominal")


@dataclass(frozen=True)
class Chapter6Config:
    """The study's configuration (every field recorded in the results)."""

    params: str = "default"
    Ts: float = 0.02
    W: float = 4e-4
    N: int = 20
    Qdiag: tuple[float, ...] = (50.0, 1.0, 1.0, 1.0)
    R: float = 100.0
    eps: float = 0.2
    mu: float = 1.1
    p: float = 0.6
    p_xf: float = 0.6
    theta0_deg: float = -90.0
    duration_s: float = 5.0
    chi1_max: float = 0.5236
    chi1_min: float = -math.pi
    chi2_max: float = 0.0021
    chi4_max: float = 0.02
    tau_max: float = 0.124
    formulation: str = "joint"
    solver: str = "structured"
    terminal: str = "mpi"
    stability: bool = True
    feedback_horizon: int | None = None
    #: the terminal chance constraint (6.4): per facet at p_xf, as the thesis reformulates it (smpc.sdp.p4)
    terminal_form: str = "facet"
    #: the chance constraints whose covariance is data (i = 1 states, i = 0 input): (6.15), the thesis's P2/P3
    first_stage: str = "linearised"
    terminal_fallback: str = "mean"
    #: Algorithm 1's search from the previous sample's answer (smpc.relaxation: the same exit codes as "bisection",
    #: fewer SDPs per step: 1.81 against 1.97 on --runs 2 --seed 11, experiments/benchmarks/bench_chapter6_step.py)
    relaxation_search: str = "guided"

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.Ts))

    def digest(self) -> str:
        """Hash identifying the configuration (finished runs are reused only under the same one)."""
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]


def chapter6_constraints(cfg: Chapter6Config) -> list[ChanceConstraint]:
    """The chance constraints of 6.6, each one-sided with probability ``cfg.p``."""
    p = cfg.p
    return (ChanceConstraint.box(0, cfg.chi1_min, cfg.chi1_max, p, size=4)
            + ChanceConstraint.box(1, -cfg.chi2_max, cfg.chi2_max, p, size=4)
            + ChanceConstraint.box(3, -cfg.chi4_max, cfg.chi4_max, p, size=4)
            + ChanceConstraint.box(0, -cfg.tau_max, cfg.tau_max, p, size=1, on="input"))


def discrete_model(cfg: Chapter6Config) -> Any:
    """The arm's one-mode model (thesis 6.6) of the configuration's parameter set, discretised at ``Ts``."""
    return ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)


def build_controllers(cfg: Chapter6Config) -> dict[str, Any]:
    """``{"smpc": StochasticMPC, "nominal": NominalMPC}`` for the configuration."""
    from smpc.stochastic import SMPCConfig, StochasticMPC

    sysd = discrete_model(cfg)
    Q = np.diag(cfg.Qdiag)
    cons = chapter6_constraints(cfg)
    smpc = StochasticMPC(sysd, [[cfg.W]], Q, [[cfg.R]], cons,
                         SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf, terminal=cfg.terminal,
                                    stability=cfg.stability, formulation=cfg.formulation, solver=cfg.solver,
                                    feedback_horizon=cfg.feedback_horizon, terminal_form=cfg.terminal_form,
                                    first_stage=cfg.first_stage, terminal_fallback=cfg.terminal_fallback,
                                    relaxation_search=cfg.relaxation_search))
    nominal = NominalMPC(sysd, Q, [[cfg.R]], cfg.N, cons)
    return {"smpc": smpc, "nominal": nominal}


def run_one(cfg: Chapter6Config, seed: np.random.SeedSequence, controllers: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
    """One noise realisation, both controllers. Returns arrays (time-major, per controller prefix)."""
    ctrls = controllers or build_controllers(cfg)
    sysd = discrete_model(cfg)
    K = cfg.steps
    w = np.random.default_rng(seed).normal(0.0, math.sqrt(cfg.W), K)
    x0 = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    out: dict[str, np.ndarray] = {"w": w, "x0": x0}
    for name in CONTROLLERS:
        out.update({f"{name}_{k}": v for k, v in run_controller(ctrls[name], sysd, x0, w).items()})
    return out


def run_controller(c: Any, sysd: Any, x0: np.ndarray, w: np.ndarray) -> dict[str, np.ndarray]:
    """One controller over one realisation; a failure (a solver panic included) is recorded, not raised:
    ``failed``, ``error`` (type, message, step) and ``traceback``; the steps it did not reach are NaN."""
    from smpc.guard import PASS_THROUGH, describe_exception

    K = w.size
    X = np.full((K + 1, 4), np.nan)
    U = np.full(K, np.nan)
    codes = np.full(K, -1, dtype=np.int64)
    st = np.full(K, np.nan)
    cpu = np.full(K, np.nan)  # the step's thread CPU time [s]: what it cost whatever the machine's load
    status = np.full(K, "failed", dtype="U16")
    nsolves = np.zeros(K, dtype=np.int64)
    errs = np.zeros(K, dtype=np.int64)
    retries = np.zeros(K, dtype=np.int64)
    slack = np.full(K, np.nan)
    active = np.zeros(K, dtype=bool)
    x = x0.copy()
    X[0] = x
    err, tb, k, form = "", "", -1, ""
    try:
        c.reset()
        for k in range(K):
            t0, c0 = time.perf_counter(), time.thread_time()
            r = c.step(x)
            st[k], cpu[k] = time.perf_counter() - t0, time.thread_time() - c0
            u = float(r.u[0]) if np.all(np.isfinite(r.u)) else (U[k - 1] if k else 0.0)
            U[k] = u
            codes[k] = -1 if r.exit_code is None else int(r.exit_code)
            status[k] = r.status.value
            nsolves[k] = int(r.info.get("solves", 1))
            errs[k] = int(r.info.get("solver_errors", 0))
            retries[k] = int(r.info.get("retries", 0))
            slack[k] = float(r.info.get("stability_slack", np.nan))
            active[k] = bool(r.info.get("stability_active", False))
            form = form or str(r.info.get("terminal_form", ""))
            x = sysd.A @ x + sysd.B[:, 0] * u + sysd.F[:, 0] * w[k]
            X[k + 1] = x
    except PASS_THROUGH:
        raise
    except BaseException as exc:  # noqa: BLE001 - one failed run never ends the study
        import traceback

        err, tb = f"{describe_exception(exc)} (step {max(k, 0)})", traceback.format_exc()
    return {"x": X, "u": U, "exit": codes, "solve_s": st, "solve_cpu_s": cpu, "status": status, "solves": nsolves, "solver_errors": errs,
            "retries": retries, "stability_slack": slack, "stability_active": active, "failed": np.array(bool(err)),
            "error": np.array(err), "traceback": np.array(tb), "terminal_form": np.array(form)}


_WORKER: dict[str, Any] = {}


def _worker_run(cfg: Chapter6Config, seed: np.random.SeedSequence, index: int) -> tuple[int, dict[str, np.ndarray]]:
    if _WORKER.get("digest") != cfg.digest():  # one compiled problem per worker
        _WORKER["controllers"] = build_controllers(cfg)
        _WORKER["digest"] = cfg.digest()
    return index, run_one(cfg, seed, _WORKER["controllers"])


def _save_atomic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def run_chapter6(cfg: Chapter6Config, runs: int, seed: int, out: Path, *, workers: int | None = None,
                 progress: bool = True) -> list[dict[str, np.ndarray]]:
    """Run (or resume) ``runs`` realisations into ``out/runs``; return all runs in order."""
    from tqdm.auto import tqdm

    rundir = out / "runs" / cfg.digest()
    rundir.mkdir(parents=True, exist_ok=True)
    (rundir / "config.json").write_text(json.dumps({**asdict(cfg), "seed": seed}, indent=2))
    seeds = np.random.SeedSequence(seed).spawn(runs)
    path = lambda i: rundir / f"run_{seed}_{i:04d}.npz"  # noqa: E731
    todo = [i for i in range(runs) if not path(i).exists()]
    nw = workers if workers is not None else min(len(todo), os.cpu_count() or 1)
    bar = tqdm(total=runs, initial=runs - len(todo), desc="chapter 6 runs", unit="run", disable=not progress)
    if todo and nw <= 1:
        ctrls = build_controllers(cfg)
        for i in todo:
            _save_atomic(path(i), run_one(cfg, seeds[i], ctrls))
            bar.update(1)
    elif todo:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=nw, mp_context=mp.get_context("spawn")) as ex:
            futs = [ex.submit(_worker_run, cfg, seeds[i], i) for i in todo]
            for f in as_completed(futs):
                i, arrays = f.result()
                _save_atomic(path(i), arrays)
                bar.update(1)
    bar.close()
    return [dict(np.load(path(i))) for i in range(runs)]


def _cpu_summary(runs: list[dict[str, np.ndarray]], name: str) -> dict[str, float] | None:
    """Median, p95 and max of the controller's per-step thread CPU time [ms] (None: runs stored before it was recorded)."""
    if not all(f"{name}_solve_cpu_s" in r for r in runs):
        return None
    c = np.concatenate([r[f"{name}_solve_cpu_s"] for r in runs]) * 1e3
    return {"median": float(np.median(c)), "p95": float(np.percentile(c, 95)), "max": float(np.max(c))}


def exact_ci(k: int, n: int) -> tuple[float, float]:
    """95 % Clopper-Pearson interval of ``k`` in ``n`` by scipy's ``binomtest`` (``(nan, nan)`` for ``n = 0``)."""
    if n == 0:
        return (math.nan, math.nan)
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    return (float(ci.low), float(ci.high))


def _stability_summary(runs: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    """How often the ISS constraint (6.33) binds along the SMPC's closed loops, and its slack."""
    slack = np.concatenate([np.asarray(r.get("smpc_stability_slack", np.full(r["smpc_exit"].size, np.nan))) for r in runs])
    active = np.concatenate([np.asarray(r.get("smpc_stability_active", np.zeros(r["smpc_exit"].size, bool))) for r in runs])
    fin = slack[np.isfinite(slack)]
    k = int(np.sum(active))
    lo, hi = exact_ci(k, int(active.size))
    return {"steps": int(active.size), "active_steps": k, "active_fraction": k / max(1, active.size),
            "active_fraction_ci95": [lo, hi],
            "slack": ({"min": float(np.min(fin)), "median": float(np.median(fin)), "max": float(np.max(fin))}
                      if fin.size else {}),
            "steps_without_bound": int(np.sum(np.isinf(slack)))}


def summarize(cfg: Chapter6Config, runs: list[dict[str, np.ndarray]], seed: int, gain_tip: float) -> dict[str, Any]:
    """The JSON summary (keys named by the issue) from the stored runs.

    A run in which a controller failed is left out of every statistic of both controllers (the
    comparison is paired) and counted in ``failed_runs``; the intervals are on the finished runs.
    """
    ok = [all(not bool(r.get(f"{c}_failed", False)) for c in CONTROLLERS) for r in runs]
    failed = {c: [{"run": i, "error": str(r.get(f"{c}_error", ""))} for i, r in enumerate(runs)
                  if bool(r.get(f"{c}_failed", False))] for c in CONTROLLERS}
    runs = [r for r, good in zip(runs, ok) if good]
    R = len(runs)
    out: dict[str, Any] = {"runs": R, "runs_requested": len(ok), "seed": seed, "config": asdict(cfg), "versions": versions(),
                           "exit_code_counts": {}, "controllers": {}, "failed_runs": failed}
    if R == 0:
        out["thesis_findings"] = {}
        return out
    per_run: dict[str, dict[str, np.ndarray]] = {}
    for name in CONTROLLERS:
        codes = np.concatenate([r[f"{name}_exit"] for r in runs])
        out["exit_code_counts"][name] = {**{str(c): int(np.sum(codes == c)) for c in range(7)},
                                         "failed": int(np.sum(codes == 7))}
        over = np.array([max(0.0, math.degrees(float(np.max(r[f"{name}_x"][:, 0])))) for r in runs])
        defl = np.array([abs(gain_tip) * float(np.max(np.abs(r[f"{name}_x"][:, 1]))) * 1e3 for r in runs])
        viol_steps = np.concatenate([np.abs(r[f"{name}_x"][1:, 1]) > cfg.chi2_max for r in runs])
        viol_runs = np.array([bool(np.any(np.abs(r[f"{name}_x"][1:, 1]) > cfg.chi2_max)) for r in runs])
        st = np.concatenate([r[f"{name}_solve_s"] for r in runs]) * 1e3
        nv = int(np.sum(viol_steps))
        lo, hi = exact_ci(nv, viol_steps.size)
        per_run[name] = {"overshoot": over, "deflection": defl, "violated": viol_runs}
        out["controllers"][name] = {
            "max_overshoot_deg": float(np.max(over)),
            "mean_overshoot_deg": float(np.mean(over)),
            "max_abs_deflection_mm": float(np.max(defl)),
            "deflection_violation_fraction": nv / viol_steps.size,
            "deflection_violation_ci95": [lo, hi],
            "runs_with_deflection_violation": int(np.sum(viol_runs)),
            "solve_time_ms": {"median": float(np.median(st)), "p95": float(np.percentile(st, 95)), "max": float(np.max(st))},
            "solve_cpu_ms": _cpu_summary(runs, name),
            "mean_solves_per_step": float(np.mean(np.concatenate([r[f"{name}_solves"] for r in runs]))),
            "input_bound_exceeded_steps": int(np.sum(np.concatenate([np.abs(r[f"{name}_u"]) > cfg.tau_max + 1e-6 for r in runs]))),
            "solver_errors": int(sum(int(np.sum(r.get(f"{name}_solver_errors", 0))) for r in runs)),
            "steps_with_solver_errors": int(sum(int(np.sum(np.asarray(r.get(f"{name}_solver_errors", 0)) > 0)) for r in runs)),
            "retries": int(sum(int(np.sum(r.get(f"{name}_retries", 0))) for r in runs)),
            "failed_runs": len(failed[name]),
        }
    out["stability"] = _stability_summary(runs)
    out["terminal_form_used"] = sorted({str(r.get("smpc_terminal_form", "")) for r in runs} - {""})
    s, n = per_run["smpc"], per_run["nominal"]
    less = int(np.sum(s["overshoot"] < n["overshoot"]))
    lo, hi = exact_ci(less, R)
    f1 = {"holds": bool(less > R / 2), "evidence": f"SMPC overshoots less in {less} of {R} realisations "
          f"(95 % CI of the share {lo:.2f}-{hi:.2f}); mean overshoot {np.mean(s['overshoot']):.2f} vs "
          f"{np.mean(n['overshoot']):.2f} deg"}
    both = int(np.sum(n["violated"] & ~s["violated"]))
    lo2, hi2 = exact_ci(both, R)
    f2 = {"holds": bool(both > R / 2), "evidence": f"nominal violates |chi2| <= {cfg.chi2_max} while SMPC respects it in "
          f"{both} of {R} realisations (95 % CI {lo2:.2f}-{hi2:.2f}); nominal violates in {int(np.sum(n['violated']))}, "
          f"SMPC in {int(np.sum(s['violated']))}; per step the bound is exceeded in "
          f"{out['controllers']['nominal']['deflection_violation_fraction']:.1%} (nominal) vs "
          f"{out['controllers']['smpc']['deflection_violation_fraction']:.1%} (SMPC) of the steps"}
    codes = np.concatenate([r["smpc_exit"] for r in runs])
    relaxed = int(np.sum(codes >= 1))
    lo3, hi3 = exact_ci(relaxed, codes.size)
    f3 = {"holds": bool(relaxed / codes.size >= 0.1), "evidence": f"codes >= 1 in {relaxed} of {codes.size} steps "
          f"({relaxed / codes.size:.1%}, 95 % CI {lo3:.1%}-{hi3:.1%}; 'often' read as >= 10 % of steps)"}
    six = int(np.sum(codes == 6))
    lo4, hi4 = exact_ci(six, codes.size)
    f4 = {"holds": bool(six == 0), "evidence": f"code 6 in {six} of {codes.size} steps (95 % upper bound on its rate {hi4:.2%})"}
    out["thesis_findings"] = {
        "SMPC overshoots less than nominal MPC": f1,
        "nominal MPC violates a deflection constraint that SMPC respects": f2,
        "relaxation (exit codes >= 1) is often needed": f3,
        "exit code 6 never occurs": f4,
    }
    return out


# ---------------------------------------------------------------------------------------------
# Controller kinds for the Monte Carlo engine (``smpc mc run chapter6``)
# ---------------------------------------------------------------------------------------------
def _study_constraints(study: Any, n: int, m: int) -> list[ChanceConstraint]:
    out: list[ChanceConstraint] = []
    for c in study.constraints:
        size = n if c.signal == "state" else m
        on = "state" if c.signal == "state" else "input"
        lo = None if not math.isfinite(c.lower) else c.lower
        hi = None if not math.isfinite(c.upper) else c.upper
        out += ChanceConstraint.box(c.index, lo, hi, c.p, size=size, on=on)
    return out


def smpc_sdp_controller(params: dict[str, Any], system: Any, study: Any) -> StochasticMPC:
    """Monte Carlo factory: the stochastic MPC (P4 via Algorithm 1) on the study's chance constraints.

    ``params``: ``Q`` (diagonal), ``R``, ``W`` (noise variance), ``N``, ``eps``, ``mu``, ``p_xf``,
    ``terminal``, ``stability``, ``formulation``, ``solver``, ``solver_options`` (a table of the SDP
    solver's settings, e.g. ``{equilibrate_enable = false}`` for Clarabel), ``terminal_form``
    (``"union"``, ``"facet"``, ``"mean"``), ``terminal_fallback``, ``first_stage`` (``"exact"``,
    ``"linearised"``), ``relaxation_search``, ``fallback_chain`` (a list), ``time_limit_s``.
    """
    from smpc.sdp.fallback import DEFAULT_CHAIN
    from smpc.stochastic import SMPCConfig, StochasticMPC

    n, m = system.n_states, system.n_inputs
    cfg = SMPCConfig(N=int(params.get("N", 20)), eps=float(params.get("eps", 0.2)), mu=float(params.get("mu", 1.1)),
                     p_xf=float(params.get("p_xf", 0.6)), terminal=str(params.get("terminal", "mpi")),
                     stability=bool(params.get("stability", True)), formulation=str(params.get("formulation", "joint")),
                     solver=str(params.get("solver", "structured")), solver_options=dict(params.get("solver_options", {})),
                     feedback_horizon=None if params.get("feedback_horizon") is None else int(params["feedback_horizon"]),
                     terminal_form=str(params.get("terminal_form", "union")),
                     terminal_fallback=str(params.get("terminal_fallback", "mean")),
                     first_stage=str(params.get("first_stage", "exact")),
                     relaxation_search=str(params.get("relaxation_search", "bisection")),
                     fallback_chain=tuple(params.get("fallback_chain", DEFAULT_CHAIN)),
                     time_limit_s=None if params.get("time_limit_s") is None else float(params["time_limit_s"]))
    W = np.atleast_2d(np.asarray(params.get("W", [4e-4]), dtype=float))
    return StochasticMPC(system, W, np.diag(params.get("Q", [50.0, 1, 1, 1])), np.diag(params.get("R", [100.0])),
                         _study_constraints(study, n, m), cfg)


def smpc_sdp_c_controller(params: dict[str, Any], system: Any, study: Any) -> Any:
    """Monte Carlo factory: :func:`smpc_sdp_controller` answered by its C Algorithm 1 on the structured
    solver (:class:`experiments.compiled_sdp.CompiledStochasticMPC`; same parameters, ``solver`` must be
    ``"structured"``; an unknown level is relaxed instead of handed to Clarabel)."""
    from experiments.compiled_sdp import CompiledStochasticMPC

    return CompiledStochasticMPC(smpc_sdp_controller(params, system, study))


def nominal_mpc_controller(params: dict[str, Any], system: Any, study: Any) -> NominalMPC:
    """Monte Carlo factory: :class:`smpc.nominal.NominalMPC` on the study's constraint bounds."""
    n, m = system.n_states, system.n_inputs
    return NominalMPC(system, np.diag(params.get("Q", [50.0, 1, 1, 1])), np.diag(params.get("R", [100.0])),
                      int(params.get("N", 20)), _study_constraints(study, n, m), solver=str(params.get("solver", "piqp")))


def smpc_qp_controller(params: dict[str, Any], system: Any, study: Any) -> Any:
    """Monte Carlo factory: the offline-tightened QP SMPC (:class:`smpc.tightened.TightenedSMPC`)."""
    from smpc.tightened import TightenedConfig, TightenedSMPC

    n, m = system.n_states, system.n_inputs
    cfg = TightenedConfig(N=int(params.get("N", 20)), p_xf=float(params.get("p_xf", 0.6)),
                          backend=str(params.get("backend", "daqp")))
    W = np.atleast_2d(np.asarray(params.get("W", [4e-4]), dtype=float))
    return TightenedSMPC(system, W, np.diag(params.get("Q", [50.0, 1, 1, 1])), np.diag(params.get("R", [100.0])),
                         _study_constraints(study, n, m), cfg)


def smpc_qp_c_controller(params: dict[str, Any], system: Any, study: Any) -> Any:
    """Monte Carlo factory: :func:`smpc_qp_controller` answered by its compiled C ladder.

    (:class:`experiments.compiled_qp.CompiledTightenedSMPC`; same parameters; the ``backend``
    parameter is ignored.)
    """
    from experiments.compiled_qp import CompiledTightenedSMPC

    return CompiledTightenedSMPC(smpc_qp_controller(params, system, study))
