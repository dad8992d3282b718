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
(``experiments/benchmarks/bench_sdp_kernels.py``: 3.3x faster per evaluation than a ``jit`` JAX
function, as fast as its ``vmap`` over 64; see docs/concepts/sdp.md).
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba is a core dependency; without it (a broken install) the same code runs as plain Python
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised where numba is missing
    HAVE_NUMBA = False

    # mypy reports any fallback definition of an imported name (no-redef) and keeps numba's typed signature
    def njit(*args, **kwargs):  # type: ignore[no-redef]
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

__all__ = ["HAVE_NUMBA", "cov_hessian", "cov_solve"]


@njit(cache=True)
def _weights(N, n, m, Q, R, S, kind, stage, coef, w):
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
def cov_solve(A, B, FWF, X1, Q, R, S, N, kind, stage, coef, w):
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
    PB = np.zeros((n, m))
    M = np.zeros((m, m))
    G = np.zeros((m, n))
    T1 = np.zeros((n, n))
    T2 = np.zeros((n, n))
    KR = np.zeros((n, m))
    for i in range(N - 1, 0, -1):
        _mm(P, B, PB)
        _tmm(B, PB, M)
        Mi = np.linalg.inv(0.5 * (M + M.T) + Rt[i])
        _tmm(PB, A, G)  # B' P A
        _mm(Mi, G, K[i])
        for p in range(m):
            for q in range(n):
                K[i, p, q] = -K[i, p, q]
        _mm(B, K[i], T1)
        for p in range(n):
            for q in range(n):
                Acl[i, p, q] = A[p, q] + T1[p, q]
        Minv[i] = Mi
        _tmm(K[i], Rt[i], KR)  # K' Rt
        _mm(KR, K[i], T1)  # K' Rt K
        _mm(P, Acl[i], T2)
        _tmm(Acl[i], T2, P)  # Acl' P Acl
        for p in range(n):
            for q in range(n):
                T2[p, q] = P[p, q] + T1[p, q] + Qt[i, p, q]
        for p in range(n):
            for q in range(n):
                P[p, q] = 0.5 * (T2[p, q] + T2[q, p])
    for p in range(n):
        for q in range(n):
            Acl[0, p, q] = A[p, q]
    X = np.zeros((N + 1, n, n))
    X[1] = X1
    cost = 0.0
    U = np.zeros((m, m))
    KX = np.zeros((m, n))
    for i in range(1, N):
        _mm(K[i], X[i], KX)
        _mmt(KX, K[i], U)
        for p in range(n):
            for q in range(n):
                cost += Q[p, q] * X[i, q, p]
        for p in range(m):
            for q in range(m):
                cost += R[p, q] * U[q, p]
        _mm(Acl[i], X[i], T1)
        _mmt(T1, Acl[i], T2)
        for p in range(n):
            for q in range(n):
                X[i + 1, p, q] = 0.5 * (T2[p, q] + T2[q, p]) + FWF[p, q]
    for p in range(n):
        for q in range(n):
            cost += S[p, q] * X[N, q, p]
    covval = np.zeros(kind.size)
    for j in range(kind.size):
        i = stage[j]
        c = coef[j]
        acc = 0.0
        if kind[j] == 0:
            for p in range(n):
                for q in range(n):
                    acc += c[p] * X[i, p, q] * c[q]
        else:
            kc = np.zeros(n)
            for q in range(n):
                for r in range(m):
                    kc[q] += c[r] * K[i, r, q]
            for p in range(n):
                for q in range(n):
                    acc += kc[p] * X[i, p, q] * kc[q]
        covval[j] = acc
    return K, X, Minv, Acl, covval, cost


@njit(cache=True, inline="always")
def _mm(A, B, out):
    """out = A @ B (no allocation)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[k, j]
            out[i, j] = acc


@njit(cache=True, inline="always")
def _tmm(A, B, out):
    """out = A' @ B (no allocation)."""
    for i in range(A.shape[1]):
        for j in range(B.shape[1]):
            acc = 0.0
            for k in range(A.shape[0]):
                acc += A[k, i] * B[k, j]
            out[i, j] = acc


@njit(cache=True, inline="always")
def _mmt(A, B, out):
    """out = A @ B' (no allocation)."""
    for i in range(A.shape[0]):
        for j in range(B.shape[0]):
            acc = 0.0
            for k in range(A.shape[1]):
                acc += A[i, k] * B[j, k]
            out[i, j] = acc


@njit(cache=True)
def cov_hessian(A, B, K, X, Minv, Acl, N, kind, stage, coef, idx):
    """``J[a, b] = d covval[idx[a]] / d w[idx[b]]`` at the Riccati solution (symmetric, NSD).

    Every perturbation is rank one: the weight of a state row ``c`` at stage ``s`` moves ``Qt(s)`` by
    ``c c'``, so (envelope theorem) ``dP(i) = u(i) u(i)'`` with ``u(s) = c``, ``u(i) = Acl(i)' u(i+1)``,
    and ``dK(i) = -Minv(i) beta(i) u(i)'`` with ``beta(i) = B' u(i+1)``; an input row moves ``Rt(s)``,
    with ``u(s) = K(s)' c``, ``beta(s) = c``. The row's own derivative is the same recursion run as an
    adjoint, which gives the closed form

        ``J[a, b] = -2 sum_i (beta_a(i)' Minv(i) beta_b(i)) (u_a(i)' X(i) u_b(i))``,

    O(N k^2 (n + m)) for k rows, with vectors only (checked against central differences of
    :func:`cov_solve` in the tests).
    """
    n, m = B.shape
    k = idx.size
    U = np.zeros((N + 1, k, n))
    Bt = np.zeros((N + 1, k, m))
    for a in range(k):
        j = idx[a]
        s = stage[j]
        c = coef[j]
        if kind[j] == 0:
            for p in range(n):
                U[s, a, p] = c[p]
        else:
            for p in range(n):
                acc = 0.0
                for r in range(m):
                    acc += K[s, r, p] * c[r]
                U[s, a, p] = acc
            for r in range(m):
                Bt[s, a, r] = c[r]
        for i in range(s - 1, 0, -1):
            for r in range(m):
                acc = 0.0
                for p in range(n):
                    acc += B[p, r] * U[i + 1, a, p]
                Bt[i, a, r] = acc
            for p in range(n):
                acc = 0.0
                for q in range(n):
                    acc += Acl[i, q, p] * U[i + 1, a, q]
                U[i, a, p] = acc
    J = np.zeros((k, k))
    MB = np.zeros((k, m))
    XU = np.zeros((k, n))
    for i in range(1, N):
        for b in range(k):
            for r in range(m):
                acc = 0.0
                for t in range(m):
                    acc += Minv[i, r, t] * Bt[i, b, t]
                MB[b, r] = acc
            for p in range(n):
                acc = 0.0
                for q in range(n):
                    acc += X[i, p, q] * U[i, b, q]
                XU[b, p] = acc
        for a in range(k):
            for b in range(a, k):
                t1 = 0.0
                for r in range(m):
                    t1 += Bt[i, a, r] * MB[b, r]
                if t1 == 0.0:
                    continue
                t2 = 0.0
                for p in range(n):
                    t2 += U[i, a, p] * XU[b, p]
                J[a, b] -= 2.0 * t1 * t2
    for a in range(k):
        for b in range(a):
            J[a, b] = J[b, a]
    return J


@njit(cache=True)
def _chol_append(H, L, F, nf, idx, ridge):
    """Append variable ``idx`` to the free set's factor ``L`` of ``H[F, F] + ridge I`` (row ``nf``);
    False when the block is not positive definite."""
    d = H[idx, idx] + ridge
    for j in range(nf):
        s = H[idx, F[j]]
        for t in range(j):
            s -= L[nf, t] * L[j, t]
        s /= L[j, j]
        L[nf, j] = s
        d -= s * s
    if not d > 0.0:
        return False
    L[nf, nf] = math.sqrt(d)
    F[nf] = idx
    return True


@njit(cache=True)
def _chol_delete(L, F, nf, pos, y):
    """Remove the free variable at position ``pos``: a rank-one update of the trailing block
    (``L22 L22' + x x'``), rows and ``F`` moved up one."""
    for i in range(pos + 1, nf):
        y[i] = L[i, pos]
    for c in range(pos + 1, nf):
        lkk, xk = L[c, c], y[c]
        rr = math.sqrt(lkk * lkk + xk * xk)
        cs, sn = rr / lkk, xk / lkk
        L[c, c] = rr
        for i in range(c + 1, nf):
            L[i, c] = (L[i, c] + sn * y[i]) / cs
            y[i] = cs * y[i] - sn * L[i, c]
    for i in range(pos, nf - 1):
        for j in range(pos):
            L[i, j] = L[i + 1, j]
        for j in range(pos, i + 1):
            L[i, j] = L[i + 1, j + 1]
        F[i] = F[i + 1]


@njit(cache=True)
def _box_gradient(H, hz0, z, F, nf, grad):
    """``grad = H (z - z0) - b = H[:, F] z[F] - (H z0 + b)`` (``z`` is zero off the free set)."""
    k = grad.size
    for i in range(k):
        grad[i] = -hz0[i]
    for a in range(nf):
        c = F[a]
        zc = z[c]
        if zc != 0.0:
            for i in range(k):
                grad[i] += H[c, i] * zc  # H symmetric: its row c


@njit(cache=True)
def box_qp(H, b, z0, max_iter):
    """``argmin q(z) = (z - z0)' H (z - z0) / 2 - b' (z - z0)`` over ``z >= 0`` (``H`` PSD, possibly
    singular) by a primal active-set method from ``z0 >= 0``.

    The working set holds the variables at zero; the free ones take the Newton step (a ridge of
    1e-11 of the largest diagonal keeps the system definite), cut by the ratio test; a variable at
    zero is released when its gradient is negative (the most negative first). The free block's
    Cholesky factor is kept up to date (a row appended per release, a rank-one update per deletion),
    as the C solver does (rt/templates/smpc_sdp.c). Returns ``(z, flag)``: flag 0 optimal, 1 unbounded
    (the step grew beyond 1e12 of ``z0``: a ray of ascent of the dual), 2 iteration cap, 3 singular
    system.
    """
    k = z0.size
    z = np.maximum(z0, 0.0)
    fixed = z <= 0.0
    dmax, bmax, zmax = 1.0, 0.0, 0.0
    for i in range(k):
        dmax = max(dmax, abs(H[i, i]))
        bmax = max(bmax, abs(b[i]))
        zmax = max(zmax, abs(z0[i]))
    ridge = 1e-11 * dmax
    big = 1e12 * max(1.0, zmax)
    tol = 1e-14 * max(1.0, bmax)
    hz0 = b + H @ z0
    L = np.zeros((k, k))
    F = np.zeros(k, dtype=np.int64)
    y = np.zeros(k)
    g = np.zeros(k)
    grad = np.zeros(k)
    nf = 0
    for i in range(k):
        if not fixed[i]:
            if not _chol_append(H, L, F, nf, i, ridge):
                return z, 3
            nf += 1
    fresh = False
    for _ in range(max_iter):
        if not fresh:
            _box_gradient(H, hz0, z, F, nf, grad)
        fresh = False
        if nf > 0:
            for i in range(nf):  # L y = grad[F], L' g = y
                acc = grad[F[i]]
                for j in range(i):
                    acc -= L[i, j] * y[j]
                y[i] = acc / L[i, i]
            for i in range(nf - 1, -1, -1):
                gi = y[i] / L[i, i]
                g[i] = gi
                for j in range(i):
                    y[j] -= L[i, j] * gi
            alpha, block, bpos = 1.0, -1, -1
            for a in range(nf):
                pa = -g[a]
                if not np.isfinite(pa):
                    return z, 3
                if pa < 0.0:
                    ratio = -z[F[a]] / pa
                    if ratio < alpha or (ratio == alpha and block >= 0 and F[a] < block):
                        alpha, block, bpos = ratio, F[a], a
            for a in range(nf):
                z[F[a]] += alpha * -g[a]
            if block >= 0:
                z[block] = 0.0
                fixed[block] = True
                _chol_delete(L, F, nf, bpos, y)
                nf -= 1
                continue
            if np.max(np.abs(z)) > big:
                return z, 1
            _box_gradient(H, hz0, z, F, nf, grad)
        fresh = True
        best, gbest = -1, -tol
        for i in range(k):
            if fixed[i] and grad[i] < gbest:
                gbest, best = grad[i], i
        if best < 0:
            return z, 0
        fixed[best] = False
        if not _chol_append(H, L, F, nf, best, ridge):
            return z, 3
        nf += 1
    return z, 2


@njit(cache=True)
def neg_hessian(Hcc, free, cov, J, kappa, lam, w, with_sigma):
    """``-Hessian`` of the dual on the rows ``free`` (sigma last when ``with_sigma``):
    ``Hcc[free, free] / (2 w) - kappa kappa' J`` (``J`` on the positions ``cov`` of ``free``), and the
    sigma row ``-Hcc[free] lam / (2 w^2)``, corner ``lam' Hcc lam / (2 w^3)`` (``w = 1 + sigma``)."""
    k = free.size
    size = k + 1 if with_sigma else k
    out = np.empty((size, size))
    for a in range(k):
        for b in range(k):
            out[a, b] = Hcc[free[a], free[b]] / (2.0 * w)
    for a in range(cov.size):
        ka = kappa[free[cov[a]]]
        for b in range(cov.size):
            out[cov[a], cov[b]] -= ka * kappa[free[cov[b]]] * J[a, b]
    if with_sigma:
        nz = np.flatnonzero(lam)
        corner = 0.0
        for a in range(nz.size):
            for b in range(nz.size):
                corner += lam[nz[a]] * Hcc[nz[a], nz[b]] * lam[nz[b]]
        for a in range(k):
            acc = 0.0
            for b in range(nz.size):
                acc += Hcc[free[a], nz[b]] * lam[nz[b]]
            out[a, k] = -acc / (2.0 * w * w)
            out[k, a] = out[a, k]
        out[k, k] = corner / (2.0 * w**3)
    return out
