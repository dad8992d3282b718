"""Infeasibility certificates for the levels of P4 from a relaxation that needs no SDP solver.

Why: near the edge of feasibility Clarabel often stops with ``NumericalError`` (on the chapter 6
closed loop with the shipped settings, 118 of the 119 solver errors of the seed-3 study were such
levels, one was a panic) instead of proving infeasibility. Algorithm 1 must not read such an error
as "infeasible"; this module can prove it instead, independently of the SDP solver.

The relaxation (a necessary condition for a level to be feasible, every formulation of P4):

* every covariance of the plan is at least the regularised one-step noise,
  ``X(i) >= F W F' + eta I = X(1)`` for ``i >= 1`` (the LMIs (6.23) and the joint form give
  ``X(i+1) - X(1) >= [A B] Sigma(i) [A B]' >= 0``), and ``U(i) >= 0``; the slopes ``kappa`` of
  (6.15) are >= 0, so each linearised chance constraint
  ``b' xbar(i) + kappa b' X(i) b <= r`` implies ``b' xbar(i) <= r - kappa b' X(1) b``;
* what is left is linear in the mean inputs (the condensed prediction (5.7), in P4's scaled
  coordinates): ``A_r z <= b_r``;
* the stability constraint (6.33) bounds the convex mean cost ``Jm(z) <= bound``, so a level is
  also infeasible when ``min Jm`` over ``A_r z <= b_r`` exceeds the bound.

Two certificates follow, each checked by arithmetic of our own after the solver:

1. ``"farkas"``: the phase-1 LP ``min t  s.t.  A_r z - t <= b_r`` (HiGHS) has ``t* > 0``; its row
   multipliers ``y >= 0, 1'y = 1`` with ``A_r' y = 0`` prove ``A_r z <= b_r`` empty
   (``y' A_r z = 0 > ... >= -y' b_r`` is impossible when ``y' b_r < 0``); the certificate is kept
   only when ``|A_r' y| <= 1e-9 sum(y |A_r|)`` and ``y' b_r < -margin`` (the C ladder's test);
2. ``"stability"``: the QP ``min Jm(z)`` over the relaxed set (DAQP, an exact active-set method)
   exceeds the bound by more than ``margin`` relative.

Neither can call a feasible level infeasible (up to the margins): both only ever remove
constraints of P4. Neither can prove feasibility.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.guard import call_guarded
from smpc.qp.condensed import prediction_matrices
from smpc.sdp.problem import Level
from smpc.sdp.scaled import ScaledP4

__all__ = ["InfeasibilityCertificate", "RelaxedLevels"]

#: margin of each certificate, in the scaled coordinates where every bound is O(1)
MARGIN = 1e-7


@dataclass(frozen=True)
class InfeasibilityCertificate:
    """Outcome of :meth:`RelaxedLevels.certify`.

    Attributes
    ----------
    proved : bool
        True: the level is infeasible at this state (for the probabilities given).
    kind : {"farkas", "stability", ""}
    margin : float
        ``-y' b_r`` (Farkas, > 0 when proved) or ``(min Jm - bound) / max(1, bound)`` (stability).
    message : str
        What was found (also why nothing was proved).
    """

    proved: bool
    kind: str
    margin: float
    message: str


class RelaxedLevels:
    """The relaxation of each P4 level of one scaled problem (see the module notes).

    Parameters
    ----------
    problem : ScaledP4
        Its scaled model, constraint data and :meth:`~smpc.sdp.scaled.ScaledP4.kappas` are used.
    """

    def __init__(self, problem: ScaledP4) -> None:
        if not isinstance(problem, ScaledP4):
            raise ValidationError("problem", f"expected a ScaledP4, got {type(problem).__name__}")
        self.problem = problem
        d = problem.data
        pm = prediction_matrices(problem.As, problem.Bs, d.N)
        self.n, self.m, self.N = d.n, d.m, d.N
        self.Abar = np.asarray(pm.Abar).reshape(d.N, d.n, d.n)  # xbar(i+1) = Abar[i] x + Bbar[i] z
        self.Bbar = np.asarray(pm.Bbar).reshape(d.N, d.n, d.N * d.m)
        X1 = problem.X1s
        self.var_x = np.einsum("ij,jk,ik->i", problem.Bxs, X1, problem.Bxs)
        self.var_f = None if problem.Hfs is None else np.einsum("ij,jk,ik->i", problem.Hfs, X1, problem.Hfs)
        # mean cost Jm(z) = z' H z + 2 f(x)' z + c(x), without x'Qx (moved into the bound, as in P4)
        Ws = [problem.Qs] * (d.N - 1) + [problem.Ss]
        H = np.kron(np.eye(d.N), problem.Rs)
        for i in range(d.N):
            H = H + self.Bbar[i].T @ Ws[i] @ self.Bbar[i]
        self.H = 0.5 * (H + H.T)
        self.Ws = Ws

    # ------------------------------------------------------------------ rows of the relaxation
    def rows(self, level: object, xs: NDArray[np.float64], px: ArrayLike,
             pu: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``A_r, b_r`` of the relaxed level at the scaled state ``xs``: ``A_r z <= b_r``."""
        P, d = self.problem, self.problem.data
        N, m = self.N, self.m
        chance = level in (Level.P3, Level.P3p)
        k = P.kappas(px, pu) if chance else {}
        A_rows: list[NDArray[np.float64]] = []
        b_rows: list[NDArray[np.float64]] = []

        def state_rows(Bx: NDArray[np.float64], i: int, rhs: NDArray[np.float64]) -> None:
            A_rows.append(Bx @ self.Bbar[i - 1])
            b_rows.append(rhs - Bx @ self.Abar[i - 1] @ xs)

        def input_rows(i: int, rhs: NDArray[np.float64]) -> None:
            E = np.zeros((P.Cus.shape[0], N * m))
            E[:, i * m:(i + 1) * m] = P.Cus
            A_rows.append(E)
            b_rows.append(np.asarray(rhs, dtype=float))

        if P.Bxs.shape[0] and level in (Level.P3, Level.P3p, Level.P3pp):
            for i in range(1, N + 1):
                if not chance:
                    rhs = d.xmax
                elif i == 1:
                    rhs = k["rx1"]
                else:
                    rhs = k["rx"] - k["kx"] * self.var_x
                state_rows(P.Bxs, i, rhs)
        if P.Cus.shape[0] and level is not Level.P3v:
            last = 1 if level is Level.P3iv else N
            for i in range(last):
                input_rows(i, d.umax if not chance else (k["ru0"] if i == 0 else k["ru"]))
        if level is Level.P3 and P.Hfs is not None:
            terminal = P.terminal_rows()
            if terminal is not None:
                kf, rf = terminal
                assert self.var_f is not None, "var_f is computed whenever Hfs is set"
                state_rows(P.Hfs, N, rf - kf * self.var_f)
        if not A_rows:
            return np.zeros((0, N * m)), np.zeros(0)
        return np.vstack(A_rows), np.concatenate(b_rows)

    # ------------------------------------------------------------------ certificates
    def certify(self, level: object, x: ArrayLike, px: ArrayLike, pu: ArrayLike,
                stability_bound: float = math.inf) -> InfeasibilityCertificate:
        """Try to prove the level infeasible at the (unscaled) state ``x``; never raises."""
        call = call_guarded(self._certify, level, x, px, pu, stability_bound)
        if not call.ok:
            return InfeasibilityCertificate(False, "", math.nan, f"certificate failed: {call.error}")
        assert call.value is not None, "a guarded call that succeeded holds _certify's certificate"
        return call.value

    def _certify(self, level: object, x: ArrayLike, px: ArrayLike, pu: ArrayLike,
                 stability_bound: float) -> InfeasibilityCertificate:
        P = self.problem
        xs = np.linalg.solve(P.Tx, np.asarray(x, dtype=float).reshape(self.n))
        if not np.all(np.isfinite(xs)):
            return InfeasibilityCertificate(False, "", math.nan, "non-finite state")
        Ar, br = self.rows(level, xs, px, pu)
        if Ar.shape[0]:
            cert = _farkas(Ar, br)
            if cert.proved or cert.kind == "error":
                return cert
        if P.data.stability and math.isfinite(stability_bound):
            return self._stability(xs, Ar, br, stability_bound - float(xs @ P.Qs @ xs))
        return InfeasibilityCertificate(False, "", math.nan, "relaxation feasible, no stability bound")

    def _stability(self, xs: NDArray[np.float64], Ar: NDArray[np.float64], br: NDArray[np.float64],
                   bound: float) -> InfeasibilityCertificate:
        from smpc.qp.backends import get_backend

        f = np.zeros(self.N * self.m)
        c = 0.0
        for i in range(self.N):
            ax = self.Abar[i] @ xs
            f += self.Bbar[i].T @ self.Ws[i] @ ax
            c += float(ax @ self.Ws[i] @ ax)
        sol = get_backend("daqp").solve(2 * self.H, 2 * f, Ar if Ar.shape[0] else None, None, br if Ar.shape[0] else None)
        if sol.status.value != "optimal":
            return InfeasibilityCertificate(False, "", math.nan, f"stability QP: {sol.status.value}")
        z = np.asarray(sol.x)
        jmin = float(z @ self.H @ z + 2 * f @ z + c)  # recomputed: the QP's own objective is not trusted
        margin = (jmin - bound) / max(1.0, abs(bound))
        ok = margin > MARGIN and bool(np.all(Ar @ z <= br + 1e-9)) if Ar.shape[0] else margin > MARGIN
        return InfeasibilityCertificate(bool(ok), "stability" if ok else "", margin,
                                        f"min mean cost {jmin:.6g} vs bound {bound:.6g}")


def _farkas(Ar: NDArray[np.float64], br: NDArray[np.float64]) -> InfeasibilityCertificate:
    """Phase-1 LP ``min t s.t. Ar z - t <= br, t >= -1`` and the check of its multipliers."""
    from scipy.optimize import linprog

    k, nz = Ar.shape
    scale = np.maximum(np.abs(Ar).max(axis=1), 1e-300)  # unit rows: the margin reads in the bounds' units
    As, bs = Ar / scale[:, None], br / scale
    c = np.zeros(nz + 1)
    c[-1] = 1.0
    lp = linprog(c, A_ub=np.hstack([As, -np.ones((k, 1))]), b_ub=bs, bounds=[(None, None)] * nz + [(-1.0, None)],
                 method="highs")
    if lp.status != 0:
        return InfeasibilityCertificate(False, "error", math.nan, f"phase-1 LP: {lp.message}")
    if lp.x[-1] <= MARGIN:
        return InfeasibilityCertificate(False, "", float(-lp.x[-1]), f"relaxation feasible (t* = {lp.x[-1]:.3g})")
    y = np.clip(-np.asarray(lp.ineqlin.marginals, dtype=float), 0.0, None)
    if not y.sum() > 0:
        return InfeasibilityCertificate(False, "", math.nan, "phase-1 LP gave no multipliers")
    y = y / y.sum()
    resid = np.abs(As.T @ y)
    tol = 1e-9 * (np.abs(As).T @ y) + 1e-12
    gap = float(-(bs @ y))
    if np.all(resid <= tol) and gap > MARGIN:
        return InfeasibilityCertificate(True, "farkas", gap, f"Farkas multipliers: y' b = {-gap:.3g} < 0")
    return InfeasibilityCertificate(False, "", gap, f"multipliers failed the check (max |A'y| {resid.max():.2e})")
