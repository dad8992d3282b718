"""Quadratic programs of linear MPC: condensed prediction (5.7), the QP (5.12), solver backends.

Modules
-------
condensed
    :class:`MPCProblem` (a validated, frozen description of one finite-horizon
    problem), :func:`prediction_matrices` / :class:`PredictionMatrices`
    (``X = A x + B U``, thesis (5.7), with a control horizon ``Nc``) and
    :func:`condense` / :class:`CondensedQP` (``H``, ``f(x)`` and the
    constraint rows of (5.12)).
backends
    A registry of QP solvers behind one interface,
    ``backend.solve(H, f, A_ineq, l, u, warm_start=None, lb=None, ub=None) -> QPSolution``:
    PIQP (default), Clarabel, OSQP and DAQP (when installed).
"""

from smpc.qp.backends import (
    BackendUnavailableError,
    QPBackend,
    QPData,
    QPSolution,
    RawResult,
    available_backends,
    get_backend,
    known_backends,
    register_backend,
)
from smpc.qp.condensed import (
    CondensedQP,
    InputTail,
    MPCProblem,
    PredictionMatrices,
    box_constraints,
    condense,
    prediction_matrices,
)

__all__ = [
    "BackendUnavailableError",
    "CondensedQP",
    "InputTail",
    "MPCProblem",
    "PredictionMatrices",
    "QPBackend",
    "QPData",
    "QPSolution",
    "RawResult",
    "available_backends",
    "box_constraints",
    "condense",
    "get_backend",
    "known_backends",
    "prediction_matrices",
    "register_backend",
]
