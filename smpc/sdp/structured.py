"""A structure-exploiting solver for Problem P4: the Lagrangian dual with Riccati inner solves.

Method (issue 15, route 1). Dualise every row of the level (:mod:`smpc.sdp.structure`) with
``lambda >= 0`` and the stability constraint (6.33) with ``sigma >= 0``. For fixed multipliers the
Lagrangian splits into

* the mean part ``(1 + sigma) Vm(u) + lambda' (C u + E x)``: ``Vm`` is the condensed mean cost
  ``u' H u + 2 f(x)' u + c0(x)`` (prediction (5.7), ``H`` constant), so its minimiser is
  ``u = -H^-1 (f + C' lambda / (2 (1 + sigma)))``;
* the covariance part, a covariance-steering problem with weights ``Q + sum lambda kappa c c'``,
  ``R + ...``, solved exactly by a backward Riccati recursion (:mod:`smpc.sdp.structured_kernels`;
  exact because of the lossless relaxation ``U >= K X K'``).

The dual function ``g(lambda, sigma)`` is concave and smooth; its gradient is the rows' residuals
at the inner minimiser. It is maximised by a projected Newton method (Bertsekas 1982): the
epsilon-active multipliers at zero with negative residual are fixed at zero, Newton on the others
with the exact Hessian (constant mean part ``C H^-1 C'``, the covariance part by forward-mode
sensitivities of the Riccati recursion), projected Armijo line search, warm-started from the
previous sample's multipliers moved one stage.

Answers (never a plan that is not certified):

* ``OPTIMAL``: the inner minimiser is primal feasible (every row and the stability bound within
  ``feas_tol`` of its scale, scaled coordinates) and the duality gap ``-lambda' r - sigma r_s`` is
  below ``gap_tol`` relative; the plan's cost is then within the gap of the SDP's optimum.
* ``INFEASIBLE``: only with a Farkas-type certificate checked by :func:`farkas_value`: multipliers
  ``y >= 0`` whose Lagrangian without the cost is positive at its minimum over all plans
  (a lower bound computed independently of the Newton iteration), which no feasible plan allows.
* ``None`` (unknown: iteration cap, stalled line search, non-finite data, multipliers diverging
  without a certificate): :class:`smpc.sdp.p4.P4Problem` hands the level to Clarabel.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.sdp.problem import P4Solution
from smpc.sdp.scaled import ScaledP4
from smpc.sdp.structure import INPUT, STATE, LevelRows, level_rows
from smpc.sdp.structured_kernels import HAVE_NUMBA, box_qp, cov_hessian, cov_solve, neg_hessian, njit

__all__ = ["StructuredLevels", "StructuredP4", "StructuredResult", "StructuredStatus", "farkas_value", "structured_solution"]

#: Armijo halvings along a step of the restricted model, then along one of the full model (see ``_newton``).
LS_SHORT, LS_ITER = 4, 30
#: Level rows kept per solver (one entry per level and probability vector; oldest dropped first).
ROWS_CACHE = 256
#: The Farkas check runs once the multipliers' sum passes CERT_START * max(1, |cost|), then each time it has
#: grown CERT_GROWTH-fold since the last check.
CERT_START, CERT_GROWTH = 10.0, 10.0
#: Rows in the model step: lambda > 0 or residual above -CAND_MARGIN of the row's scale.
CAND_MARGIN = 0.01
#: (6.33) is declared infeasible on its own when the least mean cost exceeds the bound by this share of it.
STAB_MARGIN = 1e-9


class StructuredStatus(enum.StrEnum):
    """How one structured solve ended (a ``str``: compares and prints as its value)."""

    OPTIMAL = "optimal"        #: converged; the plan is in the result
    INFEASIBLE = "infeasible"  #: proved: a checked Farkas certificate, or (6.33) alone
    UNKNOWN = "unknown"        #: undecided (the reason says why): handed to Clarabel by P4


@dataclass
class StructuredResult:
    """Outcome of one structured solve (scaled coordinates).

    ``status`` is a :class:`StructuredStatus` (``"optimal"``, ``"infeasible"`` or ``"unknown"``, with
    ``reason``); for an optimum
    ``u`` (N, m), ``xbar`` (N+1, n), ``K`` (N, m, n), ``X`` (N+1, n, n); ``lam``, ``sigma`` the
    multipliers; ``certificate`` the Farkas multipliers and their checked value when infeasible.
    """

    status: StructuredStatus
    reason: str = ""
    iterations: int = 0
    evaluations: int = 0
    u: NDArray[np.float64] | None = None
    xbar: NDArray[np.float64] | None = None
    K: NDArray[np.float64] | None = None
    X: NDArray[np.float64] | None = None
    lam: NDArray[np.float64] | None = None
    sigma: float = 0.0
    primal: float = math.nan
    dual: float = math.nan
    max_residual: float = math.nan
    certificate: dict[str, Any] = field(default_factory=dict)


class StructuredLevel:
    """What a level needs that does not change between solves: rows' structure, mean maps, warm start."""

    def __init__(self, solver: "StructuredP4", rows: LevelRows) -> None:
        N, n, m = solver.N, solver.n, solver.m
        nr = rows.size
        C = np.zeros((nr, N * m))
        E = np.zeros((nr, n))
        for j in range(nr):
            i = int(rows.stage[j])
            if rows.kind[j] == STATE:
                c = rows.coef[j, :n]
                C[j] = c @ solver.Gam[(i - 1) * n:i * n]
                E[j] = c @ solver.Phi[(i - 1) * n:i * n]
            else:
                C[j, i * m:(i + 1) * m] = rows.coef[j, :m]
        self.C, self.E = C, E
        self.L = scipy.linalg.cho_solve(solver.Hc, C.T) if nr else np.zeros((N * m, 0))  # H^-1 C'
        self.Hcc = np.ascontiguousarray(C @ self.L)  # C H^-1 C'
        self.kind = np.ascontiguousarray(rows.kind)
        self.stage = np.ascontiguousarray(rows.stage)
        self.coef = np.ascontiguousarray(rows.coef)
        key = {(int(f), int(s), int(b)): j for j, (f, s, b) in enumerate(zip(rows.family, rows.stage, rows.block))}
        self.shift = np.array([key.get((int(f), int(s) + 1, int(b)), j)
                               for j, (f, s, b) in enumerate(zip(rows.family, rows.stage, rows.block))], dtype=np.int64)
        self.warm: tuple[NDArray[np.float64], NDArray[np.float64], float] | None = None  # (x, lam, sigma)
        #: the multipliers of this level's last Farkas certificate per probability vector (checked first next time)
        self.certificates: dict[tuple[bytes, bytes], NDArray[np.float64]] = {}


@dataclass
class _Eval:
    g: float
    primal: float
    r: NDArray[np.float64]
    rs: float
    u: NDArray[np.float64]
    K: NDArray[np.float64]
    X: NDArray[np.float64]
    Minv: NDArray[np.float64]
    Acl: NDArray[np.float64]


class StructuredP4:
    """The structured solver for the levels of one scaled P4 (:class:`~smpc.sdp.scaled.ScaledP4`).

    Parameters
    ----------
    problem : ScaledP4
        Supplies the scaled model and weights (``As``, ``Bs``, ``Qs``, ... ``cost_scale``).
    max_iter : int
        Newton iterations per solve (each: one Riccati solve, one Hessian, a line search).
    feas_tol, gap_tol : float
        Certification: rows within ``feas_tol * max(1, |rhs|)``, gap within ``gap_tol * max(1, |cost|)``.
    keep_certificates : bool
        Keep a level's Farkas certificate (per probability vector) and check it first at the next solve of that
        level: a proof at the new state answers INFEASIBLE without the Newton iteration (a level infeasible at
        consecutive samples, P3 along most of a closed loop); a failed check costs one :func:`farkas_value` and
        the solve goes on as without it. Verdicts, warm starts and plans are unchanged.
    """

    def __init__(self, problem: ScaledP4, *, max_iter: int = 60, feas_tol: float = 1e-8, gap_tol: float = 1e-9,
                 keep_certificates: bool = True) -> None:
        d = problem.data
        self.problem = problem
        self.N, self.n, self.m = d.N, d.n, d.m
        self.max_iter, self.feas_tol, self.gap_tol = max_iter, feas_tol, gap_tol
        self.keep_certificates = keep_certificates
        c = problem.cost_scale
        self.A, self.B = np.ascontiguousarray(problem.As), np.ascontiguousarray(problem.Bs)
        self.Q, self.R, self.S = problem.Qs / c, problem.Rs / c, problem.Ss / c
        self.FWF = _sym(problem.Fs @ d.W @ problem.Fs.T) + d.eta * np.eye(d.n)
        self.X1 = np.ascontiguousarray(problem.X1s)
        self.cost_scale = c
        N, n, m = self.N, self.n, self.m
        # condensed prediction xbar(1..N) = Phi x + Gam u (5.7)
        Phi = np.zeros((N * n, n))
        Gam = np.zeros((N * n, N * m))
        Ai = np.eye(n)
        for i in range(N):
            Ai = self.A @ Ai
            Phi[i * n:(i + 1) * n] = Ai
            for k in range(i + 1):
                Gam[i * n:(i + 1) * n, k * m:(k + 1) * m] = np.linalg.matrix_power(self.A, i - k) @ self.B
        Qbar = scipy.linalg.block_diag(*([self.Q] * (N - 1) + [self.S]))
        self.Phi, self.Gam = Phi, Gam
        H = np.kron(np.eye(N), self.R) + Gam.T @ Qbar @ Gam
        self.H = _sym(H)
        self.Hc = scipy.linalg.cho_factor(self.H)
        self.Fx = Gam.T @ Qbar @ Phi  # f(x) = Fx x
        self.Cx = Phi.T @ Qbar @ Phi  # c0(x) = x' Cx x
        self._levels: dict[Any, StructuredLevel] = {}
        self._rows_cache: dict[tuple[Any, bytes, bytes], LevelRows] = {}
        self.compiled = HAVE_NUMBA

    # ------------------------------------------------------------------ one dual evaluation
    def _evaluate(self, lv: StructuredLevel, rows: LevelRows, xs: NDArray[np.float64], f: NDArray[np.float64],
                  c0: float, stab: float, lam: NDArray[np.float64], sig: float) -> _Eval:
        w = 1.0 + sig
        Hf = self._Hinv_f
        u = -Hf - lv.L @ lam / (2 * w) if lam.size else -Hf
        Jm = float(u @ self.H @ u + 2 * f @ u + c0)
        K, X, Minv, Acl, covval, vcost = cov_solve(self.A, self.B, self.FWF, self.X1, self.Q, self.R, self.S, self.N,
                                                   lv.kind, lv.stage, lv.coef, lam * rows.kappa)
        r = lv.C @ u + lv.E @ xs + rows.kappa * covval - rows.rhs
        rs = Jm - stab
        primal = Jm + vcost
        g = primal + float(lam @ r) + (sig * rs if rows.stability else 0.0)
        return _Eval(g, primal, r, rs, u.reshape(self.N, self.m), K, X, Minv, Acl)

    def _neg_hessian(self, lv: StructuredLevel, rows: LevelRows, ev: _Eval, free: NDArray[np.intp], lam: NDArray[np.float64],
                     sig: float, with_sigma: bool, cov_rows: NDArray[np.intp] | None = None) -> NDArray[np.float64]:
        """``-Hessian`` of g on the rows ``free`` (and sigma last when ``with_sigma``): PSD. The covariance
        part is computed on the rows of ``free`` that are in ``cov_rows`` (all: None)."""
        kap = rows.kappa[free]
        sel = kap > 0
        if cov_rows is not None:
            mark = np.zeros(rows.size, dtype=bool)
            mark[cov_rows] = True
            sel &= mark[free]
        cov = np.flatnonzero(sel)
        J = np.zeros((0, 0))
        if cov.size:
            J = cov_hessian(self.A, self.B, ev.K, ev.X, ev.Minv, ev.Acl, self.N, lv.kind, lv.stage, lv.coef,
                            np.ascontiguousarray(free[cov]))
        return neg_hessian(lv.Hcc, free, cov, J, rows.kappa, lam, 1.0 + sig, with_sigma)

    # ------------------------------------------------------------------ solve
    def solve(self, level: Any, x: NDArray[np.float64], px: NDArray[np.float64], pu: NDArray[np.float64],
              stab: float) -> StructuredResult:
        """Solve ``level`` at the scaled state ``x`` with the stability bound ``stab`` (scaled, ``x'Qx``
        of the known state already subtracted, as :meth:`P4Problem.solve` writes it)."""
        rows = self._rows(level, px, pu)
        if level not in self._levels:
            self._levels[level] = StructuredLevel(self, rows)
        lv = self._levels[level]
        stab = stab / self.cost_scale
        if not (np.all(np.isfinite(x)) and math.isfinite(stab) and np.all(np.isfinite(rows.rhs))
                and np.all(np.isfinite(rows.kappa))):
            return StructuredResult(StructuredStatus.UNKNOWN, "non-finite data")
        f = self.Fx @ x
        c0 = float(x @ self.Cx @ x)
        self._Hinv_f = scipy.linalg.cho_solve(self.Hc, f)
        if rows.stability:  # (6.33) alone: the least mean cost over all plans above the bound
            beta = stab - (c0 - float(f @ self._Hinv_f))
            if beta < -STAB_MARGIN * max(1.0, abs(stab)):
                return StructuredResult(StructuredStatus.INFEASIBLE, "stability bound below the least mean cost", 0, 0,
                                        certificate={"proved": True, "value": -beta, "s": 1.0})
        key = (np.asarray(px, dtype=float).tobytes(), np.asarray(pu, dtype=float).tobytes())
        y = lv.certificates.get(key) if self.keep_certificates else None
        if y is not None:  # the previous verdict's certificate, checked at this state (a proof or nothing)
            cert = farkas_value(self, lv, rows, x, stab, y, 0.0)
            if cert["proved"]:
                return StructuredResult(StructuredStatus.INFEASIBLE, "Farkas certificate (kept)", 0, 0, certificate=cert)
            del lv.certificates[key]
        lam, sig = self._warm(lv, x)
        if not rows.stability:
            sig = 0.0
        res = self._newton(lv, rows, x, f, c0, stab, lam, sig)
        if self.keep_certificates and res.status is StructuredStatus.INFEASIBLE and "y" in res.certificate:
            if len(lv.certificates) >= ROWS_CACHE:
                lv.certificates.pop(next(iter(lv.certificates)))
            lv.certificates[key] = np.asarray(res.certificate["y"], dtype=float).copy()
        return res

    def _rows(self, level: Any, px: NDArray[np.float64], pu: NDArray[np.float64]) -> LevelRows:
        """:func:`level_rows`, memoised on ``(level, px, pu)``: Algorithm 1 revisits the same probabilities
        at every sample (the stored rows are read-only)."""
        key = (level, np.asarray(px, dtype=float).tobytes(), np.asarray(pu, dtype=float).tobytes())
        rows = self._rows_cache.get(key)
        if rows is None:
            if len(self._rows_cache) >= ROWS_CACHE:
                self._rows_cache.pop(next(iter(self._rows_cache)))
            rows = level_rows(self.problem, level, px, pu)
            for a in (rows.kind, rows.stage, rows.block, rows.family, rows.coef, rows.kappa, rows.rhs):
                a.flags.writeable = False
            self._rows_cache[key] = rows
        return rows

    def _warm(self, lv: StructuredLevel, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        nr = lv.C.shape[0]
        if lv.warm is None:
            return np.zeros(nr), 0.0
        x0, lam0, sig0 = lv.warm
        if np.array_equal(x0, x):  # the same sample (another probability of Algorithm 1's search)
            return lam0.copy(), sig0
        return lam0[lv.shift].copy(), sig0  # the previous sample's multipliers moved one stage

    def _newton(self, lv: StructuredLevel, rows: LevelRows, x: NDArray[np.float64], f: NDArray[np.float64], c0: float,
                stab: float, lam: NDArray[np.float64], sig: float) -> StructuredResult:
        ev = self._evaluate(lv, rows, x, f, c0, stab, lam, sig)
        nev = 1
        row_scale = np.maximum(1.0, np.abs(rows.rhs))
        stab_scale = max(1.0, abs(stab))
        lam_big = 1e6 * max(1.0, abs(ev.primal))
        next_cert = CERT_START * max(1.0, abs(ev.primal))
        for it in range(self.max_iter):
            if not (math.isfinite(ev.g) and np.all(np.isfinite(ev.r))):
                return StructuredResult(StructuredStatus.UNKNOWN, "non-finite iterate", it, nev)
            viol = max(float(np.max(ev.r / row_scale, initial=-np.inf)), ev.rs / stab_scale if rows.stability else -np.inf)
            gap = ev.primal - ev.g
            if viol <= self.feas_tol and abs(gap) <= self.gap_tol * max(1.0, abs(ev.primal)):
                lv.warm = (x.copy(), lam.copy(), sig)
                return self._optimal(x, ev, lam, sig, it, nev, viol)
            size = float(np.sum(lam)) + sig
            if size > next_cert:
                cert = farkas_value(self, lv, rows, x, stab, lam, sig)
                if cert["proved"]:
                    return StructuredResult(StructuredStatus.INFEASIBLE, "Farkas certificate", it, nev, certificate=cert)
                next_cert = CERT_GROWTH * max(next_cert, size)
                if size > 1e8 * lam_big:
                    return StructuredResult(StructuredStatus.UNKNOWN, "multipliers diverge without a certificate", it, nev)
            found = None
            for full in (False, True):
                # the model's covariance curvature on the rows with lambda > 0 or violated; when its step fails
                # the line search within LS_SHORT halvings (curvature the model left out, e.g. of a row's
                # opposite bound whose mean parts cancel), once more with the curvature of every candidate row
                step = self._step(lv, rows, ev, lam, sig, row_scale, full)
                if step is None:
                    return StructuredResult(StructuredStatus.UNKNOWN, "Newton model unbounded", it, nev)
                found, k = self._line_search(lv, rows, x, f, c0, stab, lam, sig, ev, step, LS_SHORT if not full else LS_ITER)
                nev += k
                if found is not None:
                    break
            if found is None:
                return StructuredResult(StructuredStatus.UNKNOWN, "line search stalled", it, nev)
            lam, sig, ev = found
        return StructuredResult(StructuredStatus.UNKNOWN, "iteration cap", self.max_iter, nev)

    def _line_search(self, lv: StructuredLevel, rows: LevelRows, x: NDArray[np.float64], f: NDArray[np.float64], c0: float,
                     stab: float, lam: NDArray[np.float64], sig: float, ev: _Eval,
                     step: tuple[NDArray[np.float64], float], tries: int) -> tuple[tuple[Any, float, _Eval] | None, int]:
        """Armijo backtracking on g along the model's step (``lam + alpha d >= 0`` for alpha in [0, 1]):
        the accepted ``(lam, sigma, evaluation)`` or None, and the number of evaluations."""
        lam_d, sig_d = step
        alpha = 1.0
        slope = float(ev.r @ lam_d) + (ev.rs * sig_d if rows.stability else 0.0)
        for k in range(tries):
            lam_t = np.maximum(0.0, lam + alpha * lam_d)
            sig_t = max(0.0, sig + alpha * sig_d) if rows.stability else 0.0
            ev_t = self._evaluate(lv, rows, x, f, c0, stab, lam_t, sig_t)
            if math.isfinite(ev_t.g) and ev_t.g >= ev.g + 1e-4 * alpha * slope - 1e-14 * max(1.0, abs(ev.g)):
                return (lam_t, sig_t, ev_t), k + 1
            alpha *= 0.5
        return None, tries

    def _step(self, lv: StructuredLevel, rows: LevelRows, ev: _Eval, lam: NDArray[np.float64], sig: float,
              row_scale: NDArray[np.float64], full: bool = False) -> tuple[NDArray[np.float64], float] | None:
        """The step to the maximiser of g's quadratic model over ``lambda, sigma >= 0`` (a bound-constrained
        QP, :func:`smpc.sdp.structured_kernels.box_qp`) on the candidate rows (``lambda > 0`` or residual
        above -CAND_MARGIN of the bound's scale; the others keep ``lambda = 0`` this step): the model's Hessian is exact
        for the mean part, and for the covariance part on the rows with ``lambda > 0`` or violated."""
        nr = lam.size
        cand = np.flatnonzero((lam > 0) | (ev.r > -CAND_MARGIN * row_scale))
        hot = None if full else np.flatnonzero((lam > 0) | (ev.r > 0))
        Hn = self._neg_hessian(lv, rows, ev, cand, lam, sig, rows.stability, cov_rows=hot)
        z0 = np.concatenate([lam[cand], [sig]]) if rows.stability else lam[cand]
        grad = np.concatenate([ev.r[cand], [ev.rs]]) if rows.stability else ev.r[cand]
        z, flag = box_qp(np.ascontiguousarray(Hn), np.ascontiguousarray(grad), np.ascontiguousarray(z0), 400)
        if flag != 0:
            return None
        d = z - z0
        lam_d = np.zeros(nr)
        lam_d[cand] = d[: cand.size]
        return lam_d, (float(d[-1]) if rows.stability else 0.0)

    def _optimal(self, xs: NDArray[np.float64], ev: _Eval, lam: NDArray[np.float64], sig: float, it: int, nev: int,
                 viol: float) -> StructuredResult:
        xbar = np.vstack([xs, (self.Phi @ xs + self.Gam @ ev.u.reshape(-1)).reshape(self.N, self.n)])
        return StructuredResult(StructuredStatus.OPTIMAL, "", it, nev, ev.u, xbar, ev.K, ev.X, lam, sig, ev.primal, ev.g, viol)


def _sym(M: NDArray[np.float64]) -> NDArray[np.float64]:
    return 0.5 * (M + M.T)


def _cov_lower_bound(solver: StructuredP4, rows: LevelRows, y: NDArray[np.float64]) -> float:
    """A lower bound on ``min_K sum_j y_j kappa_j c_j' Cov_j(K) c_j`` (:func:`_cov_bound_kernel`, written
    apart from the Riccati kernels of :mod:`smpc.sdp.structured_kernels` so that the certificate does not
    share their code)."""
    return float(_cov_bound_kernel(solver.A, solver.B, solver.FWF, solver.X1, solver.N, rows.kind, rows.stage,
                                   rows.coef, np.ascontiguousarray(y * rows.kappa)))


@njit(cache=True)
def _cov_bound_kernel(A, B, FWF, X1, N, kind, stage, coef, wts):  # noqa: ANN001, ANN202
    """The Riccati recursion on the row weights ``wts`` alone (no cost weights): where a stage's
    ``Rt + B'PB`` is ill-conditioned the PSD term ``A'PA - A'PB M^-1 B'PA`` is dropped (a smaller
    ``P``, so still a lower bound); negative eigenvalues of that term (round-off) are clipped."""
    n, m = B.shape
    Qt = np.zeros((N + 1, n, n))
    Rt = np.zeros((N, m, m))
    for j in range(wts.size):
        if not wts[j] > 0:
            continue
        i = stage[j]
        if kind[j] == STATE:
            for p in range(n):
                for q in range(n):
                    Qt[i, p, q] += wts[j] * coef[j, p] * coef[j, q]
        else:
            for p in range(m):
                for q in range(m):
                    Rt[i, p, q] += wts[j] * coef[j, p] * coef[j, q]
    P = Qt[N].copy()
    value = 0.0
    for i in range(N - 1, 0, -1):
        value += np.sum(P * FWF.T)
        M = Rt[i] + B.T @ P @ B
        M = 0.5 * (M + M.T)
        ev = np.linalg.eigvalsh(M)
        if ev[0] > 1e-10 * max(ev[-1], 1e-300):
            PA = P @ A
            T = A.T @ PA - PA.T @ B @ np.linalg.solve(M, B.T @ PA)
            ew, V = np.linalg.eigh(0.5 * (T + T.T))
            P = Qt[i] + (V * np.maximum(ew, 0.0)) @ V.T  # T is PSD in exact arithmetic
        else:
            P = Qt[i].copy()
    return value + np.sum(P * X1.T)


def _box_min(solver: StructuredP4, rows: LevelRows, z: NDArray[np.float64]) -> float:
    """``min z'u`` over the box that the level's single-input rows ``c_k u_k(i) <= rhs`` give each mean
    input (``-inf`` where ``z`` weighs an input without both bounds)."""
    N, m = solver.N, solver.m
    lo, hi = np.full(N * m, -np.inf), np.full(N * m, np.inf)
    for j in np.flatnonzero(rows.kind == INPUT):
        c = rows.coef[j, :m]
        nz = np.flatnonzero(c)
        if nz.size != 1:
            continue
        k = int(rows.stage[j]) * m + int(nz[0])
        v = rows.rhs[j] / c[nz[0]]
        if c[nz[0]] > 0:
            hi[k] = min(hi[k], v)
        else:
            lo[k] = max(lo[k], v)
    total = 0.0
    for q in np.flatnonzero(z):
        b = lo[q] if z[q] > 0 else hi[q]
        if not math.isfinite(b):
            return -math.inf
        total += z[q] * b
    return total


def farkas_value(solver: StructuredP4, lv: StructuredLevel, rows: LevelRows, x: NDArray[np.float64], stab: float,
                 lam: NDArray[np.float64], sig: float) -> dict[str, Any]:
    """Check the direction ``y = lam / |lam|`` as an infeasibility certificate of the level at ``x``.

    ``y >= 0`` proves the level infeasible when ``min over all plans of  y' r(plan) + s (Vm - bound)``
    is positive for some ``s >= 0`` (every feasible plan has ``r <= 0``, ``Vm <= bound``). The
    minimum over the mean inputs is closed form with the best ``s``: with ``z = C' y``,
    ``beta = bound - min_u Vm``, ``alpha = z' H^-1 z / 4``, it is
    ``-2 sqrt(alpha beta) - f' H^-1 z + y' E x``; with ``s = 0`` it is bounded below by ``z``'s
    minimum over the input box the level's rows imply (:func:`_box_min`); the larger bound counts. The
    minimum over the gains is bounded below by :func:`_cov_lower_bound`. ``proved`` when the total exceeds
    ``1e-9`` of the terms' magnitude. ``sig`` (the stability multiplier) is not needed: ``s`` is optimised.
    """
    scale = float(np.sum(lam))
    if not scale > 0:
        return {"proved": False, "value": -math.inf}
    y = lam / scale
    f = solver.Fx @ x
    c0 = float(x @ solver.Cx @ x)
    Hinv_f = scipy.linalg.cho_solve(solver.Hc, f)
    z = lv.C.T @ y
    alpha = 0.25 * float(z @ scipy.linalg.cho_solve(solver.Hc, z))
    beta = stab - (c0 - float(f @ Hinv_f))
    if rows.stability and beta < -STAB_MARGIN * max(1.0, abs(stab)):  # the stability bound alone is below the least mean cost
        return {"proved": True, "value": -beta, "y": np.zeros_like(y), "s": 1.0}
    # s = 0: no cost term; the mean inputs range over the box their own rows imply (c'u <= rhs holds for
    # every feasible plan since kappa c' U c >= 0), so min z'u over that box bounds the mean part
    mean = _box_min(solver, rows, z) + float(y @ (lv.E @ x))
    if rows.stability:
        mean = max(mean, -2.0 * math.sqrt(max(alpha, 0.0) * max(beta, 0.0)) - float(Hinv_f @ z) + float(y @ (lv.E @ x)))
    cov = _cov_lower_bound(solver, rows, y)
    value = mean + cov - float(y @ rows.rhs)
    mag = float(np.sum(y * np.abs(rows.rhs))) + abs(mean) + abs(cov) + 1e-300
    return {"proved": bool(value > 1e-9 * mag), "value": value, "y": y, "relative": value / mag}


def structured_solution(problem: ScaledP4, res: StructuredResult, dt: float) -> P4Solution | None:
    """The :class:`~smpc.sdp.problem.P4Solution` of a structured answer, or None when it is unknown
    (the caller then hands the level to Clarabel)."""
    info = {"solver": "structured", "fallback": False, "iterations": res.iterations, "evaluations": res.evaluations}
    if res.status is StructuredStatus.INFEASIBLE:
        info["certificate"] = res.certificate
        return P4Solution(SolverStatus.INFEASIBLE, None, None, None, None, None, math.nan, math.nan, dt,
                          "structured_infeasible", info)
    if res.status is not StructuredStatus.OPTIMAL:
        return None
    assert res.u is not None and res.xbar is not None and res.K is not None and res.X is not None, \
        "an OPTIMAL StructuredResult carries its plan"
    U = np.einsum("imn,inp,iqp->imq", res.K, res.X[:-1], res.K)
    sol = problem.plan_solution(res.u, res.xbar, res.X, res.K, U, SolverStatus.OPTIMAL, dt, "structured_optimal")
    info.update(max_residual=res.max_residual, gap=res.primal - res.dual, lam=res.lam, sigma=res.sigma)
    sol.info.update(info)
    return sol


class StructuredLevels:
    """The structured solver behind :class:`smpc.sdp.p4.P4Problem`'s one call (a :class:`smpc.sdp.p4.LevelSolver`).

    Its certified answers (a plan, or infeasibility with a checked certificate) are returned as a
    :class:`~smpc.sdp.problem.P4Solution`; an undecided solve, or any fault inside it, gives ``None``
    and the cvxpy levels (Clarabel) answer. ``last_info`` records the last solve's status, reason
    and iterations (P4Problem puts it into a fallback's ``info["structured"]``).
    """

    def __init__(self, scaled: ScaledP4) -> None:
        self.scaled = scaled
        self.solver = StructuredP4(scaled)
        self.last_info: dict[str, Any] = {}

    def solve(self, level: Any, xs: NDArray[np.float64], px: ArrayLike, pu: ArrayLike,
              stability_rhs: float) -> P4Solution | None:
        """The certified answer at the scaled state ``xs``, or None; ``stability_rhs`` as the level writes it."""
        t0 = time.perf_counter()
        try:
            stab = stability_rhs
            if self.scaled.data.formulation == "thesis":  # the thesis form keeps x'Qx of the known state in it
                stab -= float(xs @ self.scaled.Qs @ xs)
            res = self.solver.solve(level, xs, np.asarray(px, dtype=float).reshape(-1),
                                    np.asarray(pu, dtype=float).reshape(-1), stab)
        except Exception as exc:  # noqa: BLE001 - a fault of the structured solver hands the level to Clarabel
            self.last_info = {"status": "error", "reason": f"{type(exc).__name__}: {exc}"}
            return None
        self.last_info = {"status": res.status, "reason": res.reason, "iterations": res.iterations,
                          "evaluations": res.evaluations}
        return structured_solution(self.scaled, res, time.perf_counter() - t0)

