"""The structured P4 solver along the chapter 6 closed loop: every level answered by the structured solver
itself (no hand-over to Clarabel) and every exit code equal to the Clarabel controller's."""

from __future__ import annotations

import math

import numpy as np

from experiments.chapter6 import Chapter6Config, chapter6_constraints
from plants.flexible_arm.model import ArmModel
from plants.flexible_arm.params import get_parameters
from smpc.stochastic import SMPCConfig, StochasticMPC


def _ctrl(cfg: Chapter6Config, sysd, solver: str) -> StochasticMPC:  # noqa: ANN001
    return StochasticMPC(sysd, [[cfg.W]], np.diag(cfg.Qdiag), [[cfg.R]], chapter6_constraints(cfg),
                         SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf, solver=solver))


def test_the_manoeuvre_needs_no_clarabel_hand_over() -> None:
    """Steps 0-24 of the seed-0 manoeuvre: at steps 7-21 the P3 level is infeasible and the first Newton
    step from lambda = 0 (the model's covariance curvature on violated rows only: the opposite bound of a
    violated terminal row, whose mean part cancels, had none) overshot by ~1e9, so the line search stalled
    and 12 levels went to Clarabel. With the full model's step after LS_SHORT failed halvings every level
    is certified by the structured solver, and the exit codes equal Clarabel's on every step."""
    cfg = Chapter6Config()
    sysd = ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)
    fast, ref = _ctrl(cfg, sysd, "structured"), _ctrl(cfg, sysd, "CLARABEL")
    handed, solves = [], []
    inner = fast.problem.solve

    def solve(level, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
        sol = inner(level, *a, **k)
        solves.append(level)
        if sol.info.get("fallback"):
            handed.append((level, sol.info.get("structured")))
        return sol

    fast.problem.solve = solve
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    for k in range(25):
        a, b = fast.step(x), ref.step(x)
        assert a.exit_code == b.exit_code, (k, a.info["log"], b.info["log"])
        x = sysd.A @ x + sysd.B[:, 0] * b.u[0] + sysd.F[:, 0] * rng.normal(0, math.sqrt(cfg.W))
    assert len(solves) >= 25 and handed == []
