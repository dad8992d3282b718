"""Nominal (certainty-equivalent) MPC with the interface of the stochastic one.

The comparison of chapter 6 runs "a nominal MPC with the same tuning
parameters": the condensed QP of chapter 5 (:class:`smpc.mpc.LinearMPC`) with
S = P and the chance constraints' bounds used as hard constraints on the
predicted (noise-free) states and inputs, no back-off. With noise such a
problem can become infeasible; the thesis does not say what its nominal MPC
did then. We drop the state constraints for that step and keep the input
bounds (the usual practice, and the analogue of exit code 4 of Algorithm 1),
and report it through ``StepResult.exit_code`` (0: all constraints, 4: state
constraints removed), so exit-code histograms of both controllers compare.
"""

from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike

from smpc.constraints import ChanceConstraint, check_constraints, input_box, stack_constraints
from smpc.controllers import StepResult
from smpc.errors import ValidationError
from smpc.mpc import LinearMPC
from smpc.systems import LTISystem

__all__ = ["NominalMPC"]


class NominalMPC:
    """Hard-constrained MPC on the chance constraints' bounds, with state-constraint removal on infeasibility.

    Parameters
    ----------
    system : LTISystem
        Discrete model.
    Q, R : arrays
        Stage weights; ``S = P`` (the DARE solution).
    N : int
        Horizon.
    constraints : sequence of ChanceConstraint
        Their bounds become hard constraints (probabilities ignored); input constraints must be
        boxes on single inputs.
    solver : str
        QP backend (:mod:`smpc.qp.backends`).
    """

    def __init__(self, system: LTISystem, Q: ArrayLike, R: ArrayLike, N: int, constraints: Sequence[ChanceConstraint],
                 *, solver: str = "piqp") -> None:
        n, m = system.n_states, system.n_inputs
        cons = check_constraints(constraints, n, m)
        sx = stack_constraints(cons, "state", n)
        su = stack_constraints(cons, "input", m)
        if any(np.count_nonzero(c) != 1 for c in su.directions):
            raise ValidationError("constraints", "NominalMPC needs input constraints on single inputs (boxes)")
        lo, hi = input_box(su, m)
        kw: dict[str, Any] = dict(S="lqr", u_min=lo, u_max=hi, solver=solver)
        self.full = LinearMPC(system, Q, R, N, state_constraints=(sx.directions, sx.bounds) if len(sx) else None, **kw)
        self.inputs_only = LinearMPC(system, Q, R, N, **kw)
        self.Ts = self.full.Ts
        self.n_inputs = m

    def reset(self) -> None:
        self.full.reset()
        self.inputs_only.reset()

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        t0 = time.perf_counter()
        r = self.full.step(x, ref)
        if r.status.usable and np.all(np.isfinite(r.u)):
            return StepResult(r.u, r.status, time.perf_counter() - t0, 0, r.plan, {**r.info, "relaxed": ()})
        r2 = self.inputs_only.step(x, ref)
        return StepResult(r2.u, r2.status, time.perf_counter() - t0, 4, r2.plan,
                          {**r2.info, "relaxed": ("state",), "first_status": r.status.value})
