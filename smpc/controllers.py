"""The controller interface every controller of the project implements.

A controller is a small stateful object sampled at ``Ts``: at each sample it
receives its input vector (a state estimate for state-feedback laws, the
measured outputs for output-feedback laws such as PD; each controller's
docstring says which) and, optionally, a reference, and returns a
:class:`StepResult`. Statuses are enums; a controller never returns a control
it could not compute without saying so in ``status``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["SolverStatus", "StepResult", "Controller"]


class SolverStatus(enum.Enum):
    """Outcome of one controller step (solver statuses mapped to ours)."""

    OPTIMAL = "optimal"              #: solved to the solver's tolerance
    INACCURATE = "inaccurate"        #: solver stopped with reduced accuracy; never treated as optimal
    INFEASIBLE = "infeasible"        #: the optimisation problem has no solution
    MAX_ITERATIONS = "max_iterations"  #: iteration or time cap hit
    ERROR = "error"                  #: numerical failure / solver exception
    NOT_APPLICABLE = "not_applicable"  #: a fixed law (LQR, PD, filter): nothing to solve

    @property
    def usable(self) -> bool:
        """True when the returned control is the law's exact answer (optimal or a fixed law)."""
        return self in (SolverStatus.OPTIMAL, SolverStatus.NOT_APPLICABLE)


@dataclass(frozen=True)
class StepResult:
    """What a controller returns at one sample.

    Attributes
    ----------
    u : (m,) array
        Control to apply over the next sample [input units, N m for the arm].
    status : SolverStatus
        How ``u`` was obtained.
    solve_time_s : float
        Wall-clock time of the step [s].
    exit_code : int or None
        Relaxation exit code 0-6 for the stochastic MPC (Table 6.1); ``None`` otherwise.
    plan : Any
        Controller-specific plan (predicted inputs/states, gains), or ``None``.
    info : dict
        Extra diagnostics (iterations, objective, ...).
    """

    u: NDArray[np.float64]
    status: SolverStatus
    solve_time_s: float = 0.0
    exit_code: int | None = None
    plan: Any = None
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    """A sampled controller.

    Attributes
    ----------
    Ts : float
        Sample time [s].
    n_inputs : int
        Length of ``StepResult.u``.
    """

    Ts: float
    n_inputs: int

    def reset(self) -> None:
        """Forget all internal state (integrators, previous solutions, warm starts)."""
        ...

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        """One sample: input vector ``x`` (see the class docstring) and optional reference."""
        ...
