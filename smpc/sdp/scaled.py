"""Problem P4 in the solvers' coordinates: :class:`ScaledP4`, built once from :class:`~smpc.sdp.problem.P4Data`.

States and inputs are scaled (``x = Tx x_s``, ``u = Tu u_s``) so that every constraint bound is O(1)
(:mod:`smpc.sdp.p4`, "Numerics"). :func:`scale_p4` computes the scales and the scaled model, weights
and constraint rows once; :class:`ScaledP4` is the only thing the solvers read -- the structured
solver (:mod:`smpc.sdp.structured`), the relaxation certificates (:mod:`smpc.sdp.certify`), the cvxpy
levels (:mod:`smpc.sdp.cvxpy_levels`) and the C code generator (:mod:`rt.sdp_codegen`) -- together
with what every solver needs of the chance constraints at given probabilities (:meth:`ScaledP4.kappas`,
(6.14), (6.15)), the terminal rows, the right side of the stability constraint (6.33) and the way
back to an unscaled :class:`~smpc.sdp.problem.P4Solution` (:meth:`ScaledP4.plan_solution`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.lqr import dlqr
from smpc.sdp.problem import P4Data, P4Solution

__all__ = ["ScaledP4", "scale_p4", "sym"]


def sym(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """The symmetric part ``(M + M') / 2``."""
    return 0.5 * (M + M.T)


@dataclass(frozen=True, eq=False)
class ScaledP4:
    """P4's data in the solvers' coordinates (read-only; :func:`scale_p4` builds it).

    Attributes
    ----------
    data : P4Data
        The unscaled problem.
    Tx, Tu : (n, n), (m, m) arrays
        The diagonal scales, ``x = Tx x_s``, ``u = Tu u_s``.
    As, Bs, Fs : arrays
        The scaled model ``Tx^-1 A Tx``, ``Tx^-1 B Tu``, ``Tx^-1 F``.
    Qs, Rs, Ss : arrays
        The scaled weights (symmetrised).
    Bxs, Cus : arrays
        The chance constraints' state and input rows in scaled coordinates.
    Hfs : array or None
        The terminal set's rows in scaled coordinates.
    X1s : (n, n) array
        ``X(1) = F W F' + eta I`` (scaled; data, since ``K(0) = 0``).
    K_fixed, K_fixed_s : arrays
        The LQ gain ``K_LQ`` (unscaled, scaled) used after the feedback horizon.
    cost_scale : float
        The constant the objective is divided by.
    """

    data: P4Data
    Tx: NDArray[np.float64]
    Tu: NDArray[np.float64]
    As: NDArray[np.float64]
    Bs: NDArray[np.float64]
    Fs: NDArray[np.float64]
    Qs: NDArray[np.float64]
    Rs: NDArray[np.float64]
    Ss: NDArray[np.float64]
    Bxs: NDArray[np.float64]
    Cus: NDArray[np.float64]
    Hfs: NDArray[np.float64] | None
    X1s: NDArray[np.float64]
    K_fixed: NDArray[np.float64]
    K_fixed_s: NDArray[np.float64]
    cost_scale: float

    def terminal_form_in_force(self) -> str:
        """The terminal constraint's form in force: ``data.terminal_form``, or ``"mean"`` when ``p_xf = 1``."""
        return "mean" if self.data.p_xf >= 1.0 else self.data.terminal_form

    def terminal_rows(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Slopes and right sides of the terminal rows, ``Hf xbar(N) + kf * diag(Hf X(N) Hf') <= rf``.

        ``kf = (1 - p) / (2 eps hf p)`` and ``rf = (1 - eps/2) hf`` (6.15) with ``p = p_xf``
        (``"facet"``) or ``p_xf / rows`` (``"union"``); ``kf = 0``, ``rf = hf`` for ``"mean"``.
        ``None`` without a terminal set.
        """
        d = self.data
        if d.Hf is None or d.hf is None:
            return None
        form = self.terminal_form_in_force()
        if form == "mean":
            return np.zeros_like(d.hf), d.hf.copy()
        pj = d.p_xf / d.Hf.shape[0] if form == "union" else d.p_xf
        kf, rf = (1 - pj) / (2 * d.eps * d.hf * pj), (1 - d.eps / 2) * d.hf
        if d.state_error_cov is not None:  # Cov(x(N)) = X(N) + P_e: the P_e part is data
            rf = rf - kf * self.error_variance(d.Hf)
        return kf, rf

    def error_variance(self, rows: ArrayLike) -> NDArray[np.float64]:
        """``diag(rows P_e rows')`` for (unscaled) constraint rows (k, n); zeros without ``state_error_cov``."""
        b = np.asarray(rows, dtype=float).reshape(-1, self.data.n)
        if self.data.state_error_cov is None:
            return np.zeros(b.shape[0])
        return np.einsum("ij,jk,ik->i", b, self.data.state_error_cov, b)

    def kappas(self, px: ArrayLike, pu: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Parameter values for probabilities ``px`` (r,), ``pu`` (s,): (6.15) slopes and the exact i = 1 bound."""
        d = self.data
        px = np.asarray(px, dtype=float).reshape(-1)
        pu = np.asarray(pu, dtype=float).reshape(-1)
        out: dict[str, NDArray[np.float64]] = {}
        # p = 1 (Remark 1): the exact mean constraint b' xbar <= xmax, not the linearised (1 - eps/2) xmax
        if d.Bx.shape[0]:
            out["kx"] = (1 - px) / (2 * d.eps * d.xmax * px)
            out["rx"] = np.where(px >= 1.0, d.xmax, (1 - d.eps / 2) * d.xmax)
            var1 = np.einsum("ij,jk,ik->i", self.Bxs, self.X1s, self.Bxs)
            if d.state_error_cov is not None:  # Cov(x(i)) = X(i) + P_e (output feedback): the P_e part is data
                var_e = self.error_variance(d.Bx)
                var1 = var1 + var_e
            if d.first_stage == "exact":  # (6.14): convex where the covariance is data
                out["rx1"] = d.xmax - np.sqrt(np.clip(var1, 0, None)) * np.sqrt((1 - px) / px)
            else:  # (6.15), as at every other stage
                out["rx1"] = out["rx"] - out["kx"] * var1
            if d.state_error_cov is not None:
                out["rx"] = out["rx"] - out["kx"] * var_e
        if d.Cu.shape[0]:
            out["ku"] = (1 - pu) / (2 * d.eps * d.umax * pu)
            out["ru"] = np.where(pu >= 1.0, d.umax, (1 - d.eps / 2) * d.umax)
            # u(0) has zero variance: exact (6.14) is u(0) <= umax, linearised (6.15) (1 - eps/2) umax
            out["ru0"] = d.umax.copy() if d.first_stage == "exact" else out["ru"].copy()
        return out

    def stability_rhs(self, xs: NDArray[np.float64], stability_bound: float) -> float:
        """The right side of the stability constraint as the level writes it (scaled state ``xs``)."""
        d = self.data
        x_cost = float(xs @ self.Qs @ xs)
        x = self.Tx @ xs
        if math.isfinite(stability_bound):
            bound = stability_bound
        else:  # inactive: any value above every plan's mean cost; a huge one hurts the solver
            xi, j0 = np.asarray(x, dtype=float).reshape(d.n), 0.0
            for _ in range(d.N):
                j0 += float(xi @ d.Q @ xi)
                xi = d.A @ xi
            j0 += float(xi @ d.S @ xi)
            bound = 100.0 * max(1.0, j0 + float(np.max(np.linalg.eigvalsh(d.S))) * float(np.asarray(x) @ np.asarray(x)))
        return bound if d.formulation == "thesis" else bound - x_cost

    def plan_solution(self, ubs: NDArray[np.float64], xbs: NDArray[np.float64], Xs: Any, Ks: Any, Us: Any,
                      status: SolverStatus, dt: float, raw: str) -> P4Solution:
        """A :class:`P4Solution` (unscaled, with the plan's costs) from the scaled plan: ``ubs`` (N, m),
        ``xbs`` (N+1, n), ``Xs`` (N+1) x (n, n), ``Ks`` (N) x (m, n), ``Us`` (N) x (m, m)."""
        d = self.data
        N = d.N
        Tx, Tu = self.Tx, self.Tu
        ubar = ubs @ Tu.T
        xbar = xbs @ Tx.T
        sx, su = np.diag(Tx), np.diag(Tu)  # the scales are diagonal: T M T' = M * outer(s, s)
        Xa = np.asarray(Xs, dtype=float)
        X = 0.5 * (Xa + Xa.transpose(0, 2, 1)) * np.outer(sx, sx)
        K = np.asarray(Ks, dtype=float) * np.outer(su, 1 / sx)
        Ua = np.asarray(Us, dtype=float)
        U = 0.5 * (Ua + Ua.transpose(0, 2, 1)) * np.outer(su, su)
        Q, R, S = d.Q, d.R, d.S
        mean = float(np.einsum("ij,jk,ik->", xbar[:N], Q, xbar[:N]) + np.einsum("ij,jk,ik->", ubar, R, ubar)
                     + xbar[N] @ S @ xbar[N])
        KXK = np.einsum("imn,inp,iqp->imq", K, X[:N], K)
        var = float(np.einsum("jk,ikj->", Q, X[:N]) + np.einsum("jk,ikj->", R, KXK) + np.trace(S @ X[N]))
        return P4Solution(status, ubar, K, xbar, X, U, mean + var, mean, dt, raw)


def scale_p4(d: P4Data) -> ScaledP4:
    """The scales of ``d`` (constrained states: their tightest bound; the others: their natural spread
    under the LQ loop with the input at its bound) and the problem in those coordinates."""
    n, m = d.n, d.m
    su0 = np.ones(m)
    for j in range(m):
        rows = np.abs(d.Cu[:, j]) > 0
        if np.any(rows):
            su0[j] = np.min(d.umax[rows] / np.abs(d.Cu[rows, j]))
    if d.x_scale is None:
        # constrained states: their tightest bound; the others: their natural spread when the
        # input moves at its bound under the LQ loop, sqrt(diag(dlyap(Ac, B diag(su^2) B')))
        K = dlqr(d.A, d.B, d.Q, d.R).K
        Ac = d.A + d.B @ K
        try:
            Xu = scipy.linalg.solve_discrete_lyapunov(Ac, d.B @ np.diag(su0**2) @ d.B.T)
            sx = np.sqrt(np.clip(np.diag(Xu), 0, None))
        except (np.linalg.LinAlgError, ValueError):
            sx = np.ones(n)
        for j in range(n):
            rows = np.abs(d.Bx[:, j]) > 0
            if np.any(rows):
                sx[j] = np.min(d.xmax[rows] / np.abs(d.Bx[rows, j]))
            if not sx[j] > 0:
                sx[j] = 1.0
    else:
        sx = np.asarray(d.x_scale, dtype=float).reshape(n)
    if d.u_scale is None:
        su = su0
    else:
        su = np.asarray(d.u_scale, dtype=float).reshape(m)
    if np.any(sx <= 0) or np.any(su <= 0):
        raise ValidationError("x_scale", "scales must be positive")
    Tx, Tu = np.diag(sx), np.diag(su)
    Txi, Tui = np.diag(1 / sx), np.diag(1 / su)
    As = Txi @ d.A @ Tx
    Bs = Txi @ d.B @ Tu
    Fs = Txi @ d.F
    Qs = sym(Tx @ d.Q @ Tx)
    Rs = sym(Tu @ d.R @ Tu)
    Ss = sym(Tx @ d.S @ Tx)
    Bxs = d.Bx @ Tx
    Cus = d.Cu @ Tu
    Hfs = None if d.Hf is None else d.Hf @ Tx
    X1s = sym(Fs @ d.W @ Fs.T) + d.eta * np.eye(d.n)
    K_fixed = dlqr(d.A, d.B, d.Q, d.R).K
    K_fixed_s = Tui @ K_fixed @ Tx
    cost_scale = max(1.0, float(np.trace(Ss)))
    return ScaledP4(d, Tx, Tu, As, Bs, Fs, Qs, Rs, Ss, Bxs, Cus, Hfs, X1s, K_fixed, K_fixed_s, cost_scale)
