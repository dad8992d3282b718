"""Compiled inner solves of the structured P4 solver (:mod:`smpc.sdp.structured`).

For fixed multipliers the covariance part of P4's Lagrangian is a covariance-steering problem

    ``min_K  sum_i tr(Qt(i) X(i)) + tr(Rt(i) K(i) X(i) K(i)') + tr(St X(N))``,
    ``X(i+1) = (A + B K(i)) X(i) (A + B K(i))' + F W F'`` (6.7), ``X(1)`` data,

with ``Qt = Q + sum lambda kappa c c'`` over the state rows of stage i (``Rt``: input rows,
``St``: stage N), which the lossless relaxation ``U >= K X K'`` (:mod:`smpc.sdp.p4`, "joint")
makes exactly the SDP's covariance part; a backward Riccati recursion solves it (the gain does not
depend on ``X``), a forward pass gives ``X``. :func:`cov_hessian` differentiates the rows'
covariance terms with respect to the weights (forward mode through the recursion, the envelope
theorem for ``P``): the dual's curvature for the outer Newton iteration.

The functions are compiled by numba (``nopython``, cached on disk) when it is installed and run as
plain Python otherwise (same results, slower). Chosen by measurement
(``experiments/benchmarks/bench_sdp_structured.py``; see docs/notes/issue15.md).
"""

from __future__ import annotations

import numpy as np

try:  # optional: the ``fast`` extra
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is missing
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

__all__ = ["HAVE_NUMBA", "cov_hessian", "cov_solve"]


@njit(cache=True)
def _weights(N, n, m, Q, R, S, kind, stage, coef, w):  # noqa: ANN001, ANN202
    """Stage weights Qt (N+1, n, n) (index N: St) and Rt (N, m, m) for row weights ``w = lambda kappa``."""
    Qt = np.empty((N + 1, n, n))
    Rt = np.empty((N, m, m))
    for i in range(N):
        Qt[i] = Q
        Rt[i] = R
    Qt[N] = S
    for j in range(kind.size):
        if w[j] == 0.0:
            continue
        i = stage[j]
        if kind[j] == 0:
            c = coef[j, :n]
            Qt[i] += w[j] * np.outer(c, c)
        else:
            c = coef[j, :m]
            Rt[i] += w[j] * np.outer(c, c)
    return Qt, Rt


@njit(cache=True)
def cov_solve(A, B, FWF, X1, Q, R, S, N, kind, stage, coef, w):  # noqa: ANN001, ANN201
    """Riccati backward, covariance forward, for row weights ``w`` (nr,).

    Returns ``K`` (N, m, n) (``K(0) = 0``), ``X`` (N+1, n, n) (``X(0) = 0``), ``Minv`` (N, m, m),
    ``Acl`` (N, n, n), ``covval`` (nr,) (``c' X(i) c`` or ``c' K X K' c`` per row), and the
    unweighted variance cost ``sum_{i=1}^{N-1} tr(Q X) + tr(R K X K') + tr(S X(N))``.
    """
    n, m = B.shape
    Qt, Rt = _weights(N, n, m, Q, R, S, kind, stage, coef, w)
    K = np.zeros((N, m, n))
    Minv = np.zeros((N, m, m))
    Acl = np.zeros((N, n, n))
    P = Qt[N].copy()
    for i in range(N - 1, 0, -1):
        PB = P @ B
        M = Rt[i] + B.T @ PB
        Mi = np.linalg.inv(0.5 * (M + M.T))
        Ki = -Mi @ (PB.T @ A)
        Ac = A + B @ Ki
        K[i] = Ki
        Minv[i] = Mi
        Acl[i] = Ac
        P = Qt[i] + Ki.T @ Rt[i] @ Ki + Ac.T @ P @ Ac
        P = 0.5 * (P + P.T)
    Acl[0] = A
    X = np.zeros((N + 1, n, n))
    X[1] = X1
    cost = 0.0
    for i in range(1, N):
        Xi = X[i]
        U = K[i] @ Xi @ K[i].T
        cost += np.trace(Q @ Xi) + np.trace(R @ U)
        Xn = Acl[i] @ Xi @ Acl[i].T + FWF
        X[i + 1] = 0.5 * (Xn + Xn.T)
    cost += np.trace(S @ X[N])
    covval = np.zeros(kind.size)
    for j in range(kind.size):
        i = stage[j]
        if kind[j] == 0:
            c = coef[j, :n]
            covval[j] = c @ X[i] @ c
        else:
            c = coef[j, :m]
            covval[j] = c @ (K[i] @ X[i] @ K[i].T) @ c
    return K, X, Minv, Acl, covval, cost


@njit(cache=True)
def cov_hessian(A, B, K, X, Minv, Acl, N, kind, stage, coef, idx):  # noqa: ANN001, ANN201
    """``J[a, b] = d covval[idx[a]] / d w[idx[b]]`` at the Riccati solution (symmetric, NSD).

    One forward-mode sweep per column: the weight of row ``idx[b]`` perturbs ``Qt``/``St`` (state
    row) or ``Rt`` (input row) by ``c c'``; backward ``dK = -Minv (B' dP Acl + dRt K)``,
    ``dP = dQt + Acl' dP Acl + K' dRt K`` (envelope theorem), forward
    ``dX+ = Acl dX Acl' + B dK X Acl' + (.)'``.
    """
    n, m = B.shape
    k = idx.size
    J = np.zeros((k, k))
    dK = np.zeros((N, m, n))
    dX = np.zeros((N + 1, n, n))
    for b in range(k):
        jb = idx[b]
        sb = stage[jb]
        dQc = np.zeros((n, n))
        dRc = np.zeros((m, m))
        if kind[jb] == 0:
            c = coef[jb, :n]
            dQc = np.outer(c, c)
        else:
            cu = coef[jb, :m]
            dRc = np.outer(cu, cu)
        dP = np.zeros((n, n))
        if kind[jb] == 0 and sb == N:
            dP = dQc.copy()
        dK[:] = 0.0
        for i in range(N - 1, 0, -1):
            if i > sb:
                continue
            dR = dRc if (kind[jb] == 1 and i == sb) else np.zeros((m, m))
            dK[i] = -Minv[i] @ (B.T @ dP @ Acl[i] + dR @ K[i])
            dPn = Acl[i].T @ dP @ Acl[i] + K[i].T @ dR @ K[i]
            if kind[jb] == 0 and i == sb:
                dPn += dQc
            dP = 0.5 * (dPn + dPn.T)
        dX[:] = 0.0
        for i in range(1, N):
            T = B @ dK[i] @ X[i] @ Acl[i].T
            dX[i + 1] = Acl[i] @ dX[i] @ Acl[i].T + T + T.T
        for a in range(k):
            ja = idx[a]
            i = stage[ja]
            if kind[ja] == 0:
                c = coef[ja, :n]
                J[a, b] = c @ dX[i] @ c
            else:
                cu = coef[ja, :m]
                T2 = dK[i] @ X[i] @ K[i].T
                dU = T2 + T2.T + K[i] @ dX[i] @ K[i].T
                J[a, b] = cu @ dU @ cu
    return 0.5 * (J + J.T)
