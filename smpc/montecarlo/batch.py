"""Batched runner for controllers that answer many states in one call (a :class:`BatchPolicy`).

A controller whose answer depends on the current state only (no memory between samples), such
as the offline-tightened QP SMPC, can be evaluated for every run of a batch at once: one call
per time step instead of one per run and step. Where the call goes to compiled code (the C
ladder of :mod:`rt`, which loops over the states in C), the Python overhead is paid once per
time step of the whole batch.

The recursion is the one of :func:`smpc.montecarlo.loop.simulate_run` on a linear plant,
vectorised over runs (row ``r`` of every array is run ``r``)::

    y_k      = C x_k + v_k
    x(k|k-1) = xhat0_prior (k = 0)  |  A x(k-1|k-1) + B u_{k-1}
    x(k|k)   = x(k|k-1) + L (y_k - C x(k|k-1))            (kalman; true_state: x_k; measurement: y_k)
    u_k      = policy(x(k|k))                              non-finite -> u_{k-1} held (u_{-1} = 0)
    x_{k+1}  = A x_k + B u_k + F w_k

Rows are computed independently, so a run's trajectory equals the plain loop's to rounding
(tested to 1e-10 on the arm with the compiled ladder).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError

__all__ = ["BatchAnswer", "BatchPolicy", "batch_policy_of", "batched_policy_loop", "STATUS_INDEX"]

#: index of each :class:`SolverStatus` in ``list(SolverStatus)`` (the store's status codes)
STATUS_INDEX = {s: i for i, s in enumerate(SolverStatus)}


@dataclass(frozen=True, eq=False)
class BatchAnswer:
    """A policy's answers for a batch of states.

    Attributes
    ----------
    u : (B, m) array
        Commands.
    exit_code : (B,) int array
        Exit code per state (``-1``: none).
    status : (B,) int array
        Index of the :class:`SolverStatus` in ``list(SolverStatus)``.
    """

    u: NDArray[np.float64]
    exit_code: NDArray[np.int64]
    status: NDArray[np.int64]


@runtime_checkable
class BatchPolicy(Protocol):
    """A memoryless state-feedback law evaluated for many states in one call."""

    def solve_batch(self, X: NDArray[np.float64]) -> BatchAnswer:
        """Answers for the states ``X`` (B, n); row ``r`` of every call belongs to the same run.

        A policy may also define ``begin_batch(rows)``, called when a batch of runs starts (to
        reset per-run state such as a solver's warm start), and ``releases_gil = True`` when
        ``solve_batch`` spends its time outside the GIL (compiled code called through ctypes) and
        separate instances share no state: the engine then runs groups on threads, one
        instance each, instead of worker processes.
        """
        ...


def batch_policy_of(controller: Any) -> BatchPolicy | None:
    """The controller's batch policy (``controller.batch_policy()``), or ``None`` when it has none."""
    fn = getattr(controller, "batch_policy", None)
    if not callable(fn):
        return None
    pol = fn()
    return pol if isinstance(pol, BatchPolicy) else None


def batched_policy_loop(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64],
                        F: NDArray[np.float64], policy: BatchPolicy, X0: NDArray[np.float64],
                        W: NDArray[np.float64], V: NDArray[np.float64], *, feedback: str = "true_state",
                        L: NDArray[np.float64] | None = None,
                        xprior0: NDArray[np.float64] | None = None) -> dict[str, NDArray[Any]]:
    """Simulate ``R`` runs of the closed loop at once (module docstring).

    Parameters
    ----------
    A, B, C, F : arrays (n, n), (n, m), (p, n), (n, q)
        Discrete plant (the design model).
    policy : BatchPolicy
    X0 : (R, n) array
        Initial states.
    W, V : (R, K, q), (R, K, p) arrays
        Process and measurement noise per run and step.
    feedback : {"true_state", "estimate", "measurement"}
    L : (n, p) array, optional
        Steady-state Kalman gain (``feedback="estimate"``).
    xprior0 : (n,) array, optional
        Prior mean of the first measurement's state (``feedback="estimate"``).

    Returns
    -------
    dict
        ``x`` (R, K+1, n), ``u`` (R, K, m), ``x_hat`` (R, K, n_in), ``y`` (R, K, p),
        ``exit_code`` (R, K) int8, ``status`` (R, K) int8, ``solve_time_s`` (K,) (the batch call's
        time divided by ``R``).
    """
    if feedback not in ("true_state", "estimate", "measurement"):
        raise ValidationError("feedback", f"expected 'true_state', 'estimate' or 'measurement', got {feedback!r}")
    if feedback == "estimate" and (L is None or xprior0 is None):
        raise ValidationError("L", "feedback='estimate' needs the Kalman gain L and the prior xprior0")
    A, B, C, F = (np.asarray(M, dtype=float) for M in (A, B, C, F))
    X0 = np.asarray(X0, dtype=float)
    R, n = X0.shape
    K = W.shape[1]
    m, p = B.shape[1], C.shape[0]
    n_in = {"true_state": n, "estimate": n, "measurement": p}[feedback]
    X = np.empty((R, K + 1, n))
    U = np.empty((R, K, m))
    XH = np.empty((R, K, n_in))
    Y = np.empty((R, K, p))
    codes = np.empty((R, K), dtype=np.int8)
    status = np.empty((R, K), dtype=np.int8)
    st = np.empty(K)
    begin = getattr(policy, "begin_batch", None)
    if callable(begin):
        begin(R)
    x = X0.copy()
    X[:, 0] = x
    u_prev = np.zeros((R, m))
    xpost = None
    for k in range(K):
        y = x @ C.T + V[:, k]
        if feedback == "true_state":
            xin = x
        elif feedback == "measurement":
            xin = y
        else:
            xpr = np.broadcast_to(np.asarray(xprior0, dtype=float), (R, n)) if xpost is None else xpost @ A.T + u_prev @ B.T
            xpost = xpr + (y - xpr @ C.T) @ np.asarray(L).T
            xin = xpost
        t0 = time.perf_counter()
        ans = policy.solve_batch(np.ascontiguousarray(xin))
        st[k] = (time.perf_counter() - t0) / R
        u = np.array(ans.u, dtype=float).reshape(R, m)
        bad = ~np.all(np.isfinite(u), axis=1)
        u[bad] = u_prev[bad]
        Y[:, k] = y
        XH[:, k] = xin
        U[:, k] = u
        codes[:, k] = ans.exit_code
        status[:, k] = ans.status
        x = x @ A.T + u @ B.T + W[:, k] @ F.T
        X[:, k + 1] = x
        u_prev = u
    return {"x": X, "u": U, "x_hat": XH, "y": Y, "exit_code": codes, "status": status, "solve_time_s": st}
