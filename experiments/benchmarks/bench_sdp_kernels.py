"""The structured solver's dual evaluation in numba against JAX (run on demand; issue 15's choice of the kernels).

    python -m experiments.benchmarks.bench_sdp_kernels [--calls 2000] [--batch 64] [--repeat 5]

The covariance part of one dual evaluation (``smpc.sdp.structured_kernels.cov_solve``: the stage weights
from the row multipliers, the backward Riccati recursion, the forward covariance recursion and each row's
variance) on the chapter 6 arm's largest level (P3: 209 rows, N = 20, n = 4, m = 1) at multipliers taken
along the manoeuvre, three ways, interleaved in one process:

* numba, one call per evaluation (what the solver does);
* JAX ``jit`` (``lax.scan`` backward and forward, float64), one call per evaluation;
* JAX ``jit(vmap)`` over ``--batch`` evaluations at once (what a batched Monte Carlo of SDP SMPC runs would
  do), per evaluation, against numba looping over the same batch.

Printed: median and p99 per evaluation [us] and the ratios, and the largest difference of the JAX results
from numba's (K, X and the row variances; the check that both compute the same thing).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np


def _arm_level() -> tuple[tuple, np.ndarray]:
    """The chapter 6 P3 level's kernel arguments and row multipliers met along 40 steps of the manoeuvre."""
    from experiments.chapter6 import Chapter6Config, chapter6_constraints
    from plants.flexible_arm.model import ArmModel
    from plants.flexible_arm.params import get_parameters
    from smpc.sdp.p4 import Level
    from smpc.sdp.structure import level_rows
    from smpc.stochastic import SMPCConfig, StochasticMPC

    cfg = Chapter6Config()
    sysd = ArmModel(get_parameters(cfg.params), 1).discrete(cfg.Ts)
    c = StochasticMPC(sysd, [[cfg.W]], np.diag(cfg.Qdiag), [[cfg.R]], chapter6_constraints(cfg),
                      SMPCConfig(N=cfg.N, eps=cfg.eps, mu=cfg.mu, p_xf=cfg.p_xf, solver="structured"))
    sp = c.problem.primary.structured
    rows_p3 = level_rows(c.problem.primary.scaled, Level.P3, c.sx.probabilities, c.su.probabilities)
    lams: list[np.ndarray] = []
    inner = sp._evaluate

    def record(lv, rows, x, f, c0, stab, lam, sig):  # noqa: ANN001, ANN202
        if lam.size == rows_p3.size:
            lams.append(lam * rows.kappa)
        return inner(lv, rows, x, f, c0, stab, lam, sig)

    sp._evaluate = record
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    rng = np.random.default_rng(0)
    for _ in range(40):
        o = c.step(x)
        x = sysd.A @ x + sysd.B[:, 0] * o.u[0] + sysd.F[:, 0] * rng.normal(0, math.sqrt(cfg.W))
    args = (sp.A, sp.B, sp.FWF, sp.X1, sp.Q, sp.R, sp.S, sp.N, rows_p3.kind, rows_p3.stage, rows_p3.coef)
    return args, np.array([w for w in lams if np.any(w > 0)])


def jax_cov_solve(n: int, m: int, N: int, kind: np.ndarray, stage: np.ndarray, coef: np.ndarray):  # noqa: ANN201
    """A JAX function ``f(A, B, FWF, X1, Q, R, S, w) -> (K, X, covval)`` equal to ``cov_solve``'s outputs."""
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    is_state = jnp.asarray(kind == 0)
    st = jnp.asarray(stage)
    cx = jnp.asarray(coef[:, :n])
    cu = jnp.asarray(coef[:, :m])

    def f(A, B, FWF, X1, Q, R, S, w):  # noqa: ANN001, ANN202
        ws, wu = jnp.where(is_state, w, 0.0), jnp.where(is_state, 0.0, w)
        Qt = jnp.zeros((N + 1, n, n)).at[st].add(ws[:, None, None] * cx[:, :, None] * cx[:, None, :])
        Rt = jnp.zeros((N, m, m)).at[jnp.minimum(st, N - 1)].add(wu[:, None, None] * cu[:, :, None] * cu[:, None, :])
        Qt = Qt + jnp.concatenate([jnp.broadcast_to(Q, (N, n, n)), S[None]], axis=0)
        Rt = Rt + R

        def back(P, i):  # noqa: ANN001, ANN202
            M = B.T @ P @ B
            Mi = jnp.linalg.inv(0.5 * (M + M.T) + Rt[i])
            K = -Mi @ (B.T @ P @ A)
            Acl = A + B @ K
            P2 = Acl.T @ P @ Acl + K.T @ Rt[i] @ K + Qt[i]
            return 0.5 * (P2 + P2.T), (K, Acl)

        _, (Ks, Acls) = jax.lax.scan(back, Qt[N], jnp.arange(N - 1, 0, -1))
        Ks, Acls = Ks[::-1], Acls[::-1]  # stages 1..N-1

        def fwd(X, KA):  # noqa: ANN001, ANN202
            _, Acl = KA
            X2 = Acl @ X @ Acl.T
            return 0.5 * (X2 + X2.T) + FWF, X

        XN, Xs = jax.lax.scan(fwd, X1, (Ks, Acls))
        X = jnp.concatenate([jnp.zeros((1, n, n)), Xs, XN[None]], axis=0)
        K = jnp.concatenate([jnp.zeros((1, m, n)), Ks], axis=0)
        kc = jnp.einsum("jr,jrq->jq", cu, K[jnp.minimum(st, N - 1)])
        v = jnp.where(is_state[:, None], cx, kc)
        covval = jnp.einsum("jp,jpq,jq->j", v, X[st], v)
        return K, X, covval

    return f


def _pct(ts: list[float]) -> tuple[float, float]:
    a = np.asarray(ts) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import jax
    import jax.numpy as jnp

    from smpc.sdp.structured_kernels import cov_solve

    kargs, W = _arm_level()
    A, B, FWF, X1, Q, R, S, N, kind, stage, coef = kargs
    n, m = B.shape
    f = jax_cov_solve(n, m, N, kind, stage, coef)
    mats = tuple(jnp.asarray(a) for a in (A, B, FWF, X1, Q, R, S))
    fj = jax.jit(f)
    fv = jax.jit(jax.vmap(f, in_axes=(None,) * 7 + (0,)))
    diff = 0.0
    for w in W[:: max(1, len(W) // 20)]:
        K, X, _, _, cv, _ = cov_solve(*kargs, w)
        Kj, Xj, cvj = (np.asarray(o) for o in jax.block_until_ready(fj(*mats, jnp.asarray(w))))
        diff = max(diff, float(np.max(np.abs(K - Kj))), float(np.max(np.abs(X - Xj))),
                   float(np.max(np.abs(cv - cvj))))
    t_nb, t_jx = [], []
    for k in range(args.calls):  # interleaved, one evaluation each
        w = W[k % len(W)]
        wj = jnp.asarray(w)
        if k % 2:
            t0 = time.perf_counter(); cov_solve(*kargs, w); t_nb.append(time.perf_counter() - t0)  # noqa: E702
            t0 = time.perf_counter(); jax.block_until_ready(fj(*mats, wj)); t_jx.append(time.perf_counter() - t0)  # noqa: E702
        else:
            t0 = time.perf_counter(); jax.block_until_ready(fj(*mats, wj)); t_jx.append(time.perf_counter() - t0)  # noqa: E702
            t0 = time.perf_counter(); cov_solve(*kargs, w); t_nb.append(time.perf_counter() - t0)  # noqa: E702
    b = min(args.batch, len(W))
    Wb, Wbj = W[:b], jnp.asarray(W[:b])
    jax.block_until_ready(fv(*mats, Wbj))  # compile outside the timing
    tb_nb, tb_jx = [], []
    for _ in range(args.repeat * 10):
        t0 = time.perf_counter()
        for w in Wb:
            cov_solve(*kargs, w)
        tb_nb.append((time.perf_counter() - t0) / b)
        t0 = time.perf_counter()
        jax.block_until_ready(fv(*mats, Wbj))  # compile outside the timing
        tb_jx.append((time.perf_counter() - t0) / b)
    print(f"chapter 6 P3 level: {kind.size} rows, N = {N}, n = {n}, m = {m}; {len(W)} multiplier vectors from the manoeuvre")
    print(f"  largest |JAX - numba| over K, X and the row variances: {diff:.1e}")
    for name, ts in (("numba, one call", t_nb), ("JAX jit, one call", t_jx), (f"numba, loop over {b}", tb_nb),
                     (f"JAX jit(vmap) over {b}", tb_jx)):
        med, p99 = _pct(ts)
        print(f"  {name:24s} per evaluation median {med:9.1f} us  p99 {p99:9.1f} us")
    print(f"  ratios (medians): JAX jit / numba {np.median(t_jx) / np.median(t_nb):.1f}x; "
          f"numba / JAX vmap (batched) {np.median(tb_nb) / np.median(tb_jx):.2f}x")


if __name__ == "__main__":
    main()
