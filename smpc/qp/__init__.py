"""Quadratic programs of linear MPC: condensed prediction (5.7), the QP (5.12), solver backends.

Modules
-------
condensed
    :class:`MPCProblem` (a validated, frozen description of one finite-horizon
    problem), :func:`prediction_matrices` / :class:`PredictionMatrices`
    (``X = A x + B U``, thesis (5.7), with a control horizon ``Nc``) and
    :func:`condense` / :class:`CondensedQP` (``H``, ``f(x)`` and the
    constraint rows of (5.12)).
interface
    The one interface of every QP solver,
    ``backend.solve(H, f, A_ineq, l, u, warm_start=None, lb=None, ub=None) -> QPSolution``
    (:class:`QPBackend`, its data, its solution, the status maps).
piqp_backend, clarabel_backend, osqp_backend, daqp_backend
    One module per solver package.
backends
    The registry that names them (PIQP the default; OSQP when the ``qp`` extra is installed)
    and :func:`get_backend`.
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
