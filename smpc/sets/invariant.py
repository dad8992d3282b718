"""Maximal positively invariant sets of ``x+ = A x`` in a polytope (Gilbert-Tan / Kolmanovsky-Gilbert), with certificate.

The set of the terminal constraint of thesis (6.17) (via :func:`smpc.sets.terminal_set`). The LPs are
solved in coordinates ``z = D^-1 x`` scaled by the bounding box of ``X``, on normalised rows (see
:mod:`smpc.sets`, "Numerics").
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.errors import SMPCError, ValidationError
from smpc.sets import lp
from smpc.sets.lp import ZERO_ROW, LPError, normalise_rows, slack_tol
from smpc.sets.polytope import Polytope, frozen_array, real_vector
from smpc.validation import positive_int, real_scalar, square_matrix


class MPINotConvergedWarning(UserWarning):
    """:func:`maximal_positively_invariant_set` stopped at ``max_iter`` without a certificate."""


@dataclass(frozen=True, eq=False)
class MPICertificate:
    """Why the returned set is (or is not) the maximal positively invariant set.

    Attributes
    ----------
    k_star : int or None
        Determinedness index: ``O_inf = O_{k*} = {x : A^j x in X, j = 0..k*}``
        (the first ``k* + 1`` constraint blocks determine the set) and the block
        ``j = k* + 1`` is redundant. ``None`` when not converged.
    margins : (r_X,) array
        For each row ``i`` of ``X`` (normalised, in the scaled coordinates of the
        computation), ``b_i - max_{x in O_{k*}} H_i A^{k*+1} x``: all
        ``>= -tol * max(1, |b_i|)`` when converged (``inf`` for a row of the
        block that vanished numerically). For a non-converged run they are those
        of the last block tested (some negative).
    min_margin : float
        ``min(margins)``.
    n_lps : int
        Number of LPs solved (block checks, not counting the final reduction).
    k_bound : int or None
        A priori upper bound on ``k*`` from a contraction argument (see
        :func:`maximal_positively_invariant_set`, Notes); ``None`` when it does
        not apply (``X`` unbounded, origin not in the interior of ``X``).
    contraction_rate : float or None
        The rate ``lam < 1`` of the quadratic norm used for ``k_bound``.
    scaling : (n,) array
        The diagonal state scaling ``D`` used (``x = D z``).
    """

    k_star: int | None
    margins: NDArray[np.float64]
    min_margin: float
    n_lps: int
    k_bound: int | None
    contraction_rate: float | None
    scaling: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class MPIResult:
    """Result of :func:`maximal_positively_invariant_set`.

    Attributes
    ----------
    set : Polytope
        ``O_inf`` when ``converged`` (irredundant rows, unit norm, original
        coordinates); otherwise ``O_{max_iter}``, an **outer** approximation of
        ``O_inf`` that is in general *not* invariant.
    iterations : int
        Number of constraint blocks added after ``X`` itself (``= k*`` when
        converged, ``= max_iter`` otherwise).
    converged : bool
        Whether the termination test ``O_{k+1} = O_k`` succeeded.
    certificate : MPICertificate
    is_outer_approximation : bool
        ``not converged``: the set contains ``O_inf`` but may be larger.
    """

    set: Polytope
    iterations: int
    converged: bool
    certificate: MPICertificate
    is_outer_approximation: bool = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "is_outer_approximation", not self.converged)

    @property
    def n_facets(self) -> int:
        """Number of rows of :attr:`set` (facets: redundant rows were removed)."""
        return self.set.n_constraints


def _state_scaling(X: Polytope) -> NDArray[np.float64]:
    """``D_j = max(|lo_j|, |hi_j|)`` of the bounding box of ``X`` (1 where unbounded or degenerate)."""
    lo, hi = X.bounding_box()
    d = np.maximum(np.abs(lo), np.abs(hi))
    d[~np.isfinite(d)] = 1.0
    d[d <= 0.0] = 1.0
    return d


def _k_bound(Az: NDArray, Hz: NDArray, hz: NDArray, box_z: NDArray) -> tuple[int | None, float | None]:
    """A priori bound on ``k*`` from a quadratic Lyapunov norm (see the Notes of the MPI function)."""
    if Hz.shape[0] == 0 or not np.all(np.isfinite(box_z)) or np.any(hz <= 0.0):
        return None, None
    rho = float(np.max(np.abs(np.linalg.eigvals(Az))))
    if rho >= 1.0:
        return None, None
    n = Az.shape[0]
    best: tuple[int | None, float | None] = (None, None)
    for theta in (0.5, 0.8, 0.9, 0.95, 0.99):
        r = rho + theta * (1.0 - rho)  # target rate, between rho and 1
        try:
            P = scipy.linalg.solve_discrete_lyapunov((Az / r).T, np.eye(n))
        except (np.linalg.LinAlgError, ValueError):
            continue
        P = 0.5 * (P + P.T)
        w, V = np.linalg.eigh(P)
        if w.min() <= 0:
            continue
        Ph = V @ np.diag(np.sqrt(w)) @ V.T
        Pmh = V @ np.diag(1.0 / np.sqrt(w)) @ V.T
        lam = float(np.linalg.norm(Ph @ Az @ Pmh, 2))  # ||A x||_P <= lam ||x||_P
        if not lam < 1.0:
            continue
        Pinv = V @ np.diag(1.0 / w) @ V.T
        c_in = float(np.min(hz**2 / np.einsum("ij,jk,ik->i", Hz, Pinv, Hz)))  # {x'Px <= c_in} in X
        c_out = float(w.max() * np.sum(box_z**2))  # X in box in {x'Px <= c_out}
        if c_out <= c_in:
            k = 0
        else:
            k = int(math.ceil(math.log(c_in / c_out) / (2.0 * math.log(lam))))
        # A^j x in X for all j >= k and all x in X; the last block that can bind is k - 1
        kb = max(k - 1, 0)
        if best[0] is None or kb < best[0]:
            best = (kb, lam)
    return best


def _mpi_scaling(scaling: ArrayLike | str | None, X: Polytope, n: int) -> NDArray[np.float64]:
    """The diagonal ``D`` of ``x = D z`` chosen by ``scaling`` ("auto": the bounding box of ``X``; None: ones)."""
    if isinstance(scaling, str):
        if scaling != "auto":
            raise ValidationError("scaling", f"expected 'auto', None or a vector of {n} positive entries, got {scaling!r}")
        return _state_scaling(X)
    if scaling is None:
        return np.ones(n)
    D = real_vector("scaling", scaling, size=n, allow_inf=False)
    if np.any(D <= 0):
        raise ValidationError("scaling", "entries must be > 0")
    return D


def _block_margins(Hk: NDArray, G: NDArray, g: NDArray, bx: NDArray, tol: float) -> tuple[NDArray, list[int], int]:
    """Redundancy of the block ``Hk z <= bx`` (rows ``H A^{k+1}``) over the working set ``G z <= g``.

    Returns the margins ``b_i - max_{O_k} H_i A^{k+1} z`` in the units of the normalised rows of ``X``
    (``-inf`` when unbounded), the rows that are not redundant, and the number of LPs solved.
    """
    r = Hk.shape[0]
    norms = np.linalg.norm(Hk, axis=1)
    margins = np.full(r, np.inf)
    new_rows: list[int] = []
    n_lps = 0
    for i in range(r):
        if norms[i] <= ZERO_ROW:
            # the row vanished numerically (A^{k+1} H_i' = 0): 0 <= b_i holds iff b_i >= 0
            if bx[i] < -slack_tol(bx[i], tol):
                margins[i] = bx[i]
                new_rows.append(i)
            continue
        c = Hk[i] / norms[i]
        bi = bx[i] / norms[i]
        out = lp.lp_max(c, G, g)
        n_lps += 1
        if out.status is lp.LPStatus.INFEASIBLE:  # pragma: no cover - O_k is checked non-empty below
            raise LPError("maximal_positively_invariant_set: the working set became infeasible")
        m_i = bi - out.value  # -inf when unbounded
        margins[i] = m_i * norms[i]  # back to the units of row i of X (normalised)
        if not m_i >= -slack_tol(bi, tol):
            new_rows.append(i)
    return margins, new_rows, n_lps


def _mpi_blocks(Az: NDArray, Hx: NDArray, bx: NDArray, *, max_iter: int, tol: float,
                prune: bool) -> tuple[list[NDArray], list[NDArray], int, bool, NDArray, int]:
    """The iteration ``O_{k+1} = O_k ∩ {H A^{k+1} z <= b}`` in scaled coordinates, until a block is redundant.

    Returns the working set's row blocks ``(W_H, W_h)``, ``k``, whether it converged, the last block's
    margins and the number of LPs solved.
    """
    r = Hx.shape[0]
    # working set O_k (pruned rows), and the un-normalised current block H A^k
    if prune and r:
        Pz = Polytope(Hx, bx).remove_redundant(tol)
        W_H, W_h = [Pz.H], [Pz.h]
    else:
        W_H, W_h = [Hx], [bx]
    Hk = Hx.copy()
    n_lps = 0
    converged = False
    k = 0
    margins = np.full(r, np.inf)
    while True:
        Hk = Hk @ Az  # rows of block k + 1: H A^{k+1}
        margins, new_rows, lps = _block_margins(Hk, np.vstack(W_H), np.concatenate(W_h), bx, tol)
        n_lps += lps
        if not new_rows:
            converged = True
            break
        if k >= max_iter:
            break
        k += 1
        norms = np.linalg.norm(Hk, axis=1)
        if prune:
            idx = np.array(new_rows)
            W_H.append(Hk[idx] / norms[idx, None])
            W_h.append(bx[idx] / norms[idx])
        else:
            nz = norms > ZERO_ROW
            W_H.append(Hk[nz] / norms[nz, None])
            W_h.append(bx[nz] / norms[nz])
        if Polytope(np.vstack(W_H), np.concatenate(W_h)).is_empty():
            # O_k empty (the origin is not in X): O_inf is empty, and so are all later sets
            converged = True
            margins = np.full(r, np.inf)
            break
    return W_H, W_h, k, converged, margins, n_lps


def maximal_positively_invariant_set(A: ArrayLike, X: Polytope, *, max_iter: int = 200, tol: float = 1e-9,
                                     prune: bool = True, scaling: ArrayLike | str | None = "auto",
                                     warn: bool = True) -> MPIResult:
    """Maximal positively invariant (MPI) set of ``x+ = A x`` in ``X`` (Gilbert-Tan / Kolmanovsky-Gilbert).

    ``O_inf = {x : A^k x in X for all k >= 0}`` is computed as the limit of

        O_k = {x : x in X, A x in X, ..., A^k x in X},

    stopping at the first ``k*`` with ``O_{k*+1} = O_{k*}``. The test is exact
    up to ``tol``: for every row ``H_i x <= b_i`` of ``X`` the LP
    ``max_{x in O_k} H_i A^{k+1} x`` is solved and compared with ``b_i``; all
    within the bound means the block ``A^{k+1} x in X`` is redundant, hence
    ``O_{k+1} = O_k`` and, by induction, ``O_inf = O_k``. This is the set used
    for the terminal constraint of thesis (6.17) (via :func:`terminal_set`).

    Parameters
    ----------
    A : (n, n) array
        Autonomous dynamics; for finite determination ``A`` should be Schur
        stable and ``X`` bounded with the origin in its interior (otherwise the
        iteration may stop at ``max_iter``).
    X : Polytope
        Constraint set (dimension ``n``).
    max_iter : int
        Largest number of blocks added after ``X`` (the last set is
        ``O_{max_iter}``).
    tol : float
        Relative tolerance of the redundancy tests (normalised rows, scaled
        coordinates: a row counts as redundant when its LP maximum is
        ``<= b_i + tol * max(1, |b_i|)``).
    prune : bool
        Add to the working set only the rows of each new block that are not
        already implied (default; the set is unchanged, the LPs are smaller).
    scaling : "auto", None or (n,) array
        Diagonal ``D`` of the change of coordinates ``x = D z`` in which the
        LPs are solved: ``"auto"`` takes ``max(|lo_j|, |hi_j|)`` of the bounding
        box of ``X`` (1 where unbounded), ``None`` no scaling.
    warn : bool
        Emit :class:`MPINotConvergedWarning` when ``max_iter`` is reached
        (the flag ``converged=False`` is set in any case).

    Returns
    -------
    MPIResult
        The set without redundant rows, the iteration count, the convergence
        flag and the :class:`MPICertificate`.

    Raises
    ------
    ValidationError
        Shapes, ``tol``, ``max_iter``, ``scaling``; ``X`` empty (field ``X``).

    Notes
    -----
    *A priori bound on k* (reported as ``certificate.k_bound``).* Let ``P > 0``
    with ``||A x||_P <= lam ||x||_P``, ``lam < 1`` (from a Lyapunov equation
    for ``A / r``, ``rho(A) < r < 1``). If ``X`` lies in the box ``|z_j| <= d_j``
    it lies in ``E_out = {z'Pz <= c_out}``, ``c_out = lam_max(P) |d|^2``; and
    ``E_in = {z'Pz <= c_in}``, ``c_in = min_i b_i^2 / (H_i P^-1 H_i')``, lies in
    ``X`` when ``b > 0``. For ``j >= k = ceil(log(c_in / c_out) / (2 log lam))``,
    ``A^j X`` is in ``E_in``, inside ``X``: every block ``j >= k`` is redundant, so
    ``k* <= k - 1``. The bound is loose (it ignores the shape of ``X``) but shows
    the scaling ``k* = O(log(size ratio) / log(1 / rho))``. The best over a few
    ``r`` is reported.

    When ``max_iter`` is hit the returned set is ``O_{max_iter}``, which
    contains ``O_inf`` but need not be invariant; the result says so
    (``converged=False``, ``is_outer_approximation=True``) and a warning is
    emitted. It is never returned silently as if it were ``O_inf``.
    """
    A = square_matrix("A", A)
    n = A.shape[0]
    if not isinstance(X, Polytope):
        raise ValidationError("X", f"expected a Polytope, got {type(X).__name__}")
    if X.dim != n:
        raise ValidationError("X", f"dimension {X.dim} differs from the {n} states of A")
    max_iter = positive_int("max_iter", max_iter, minimum=0)
    tol = real_scalar("tol", tol, nonnegative=True)
    if X.is_empty():
        raise ValidationError("X", "the constraint set is empty")

    D = _mpi_scaling(scaling, X, n)
    # scaled coordinates: x = D z;  X: H D z <= h;  z+ = D^-1 A D z
    Az = (A * D[None, :]) / D[:, None]
    Hx, bx, infeasible = normalise_rows(X.H * D[None, :], X.h)
    if infeasible:  # pragma: no cover - caught by is_empty above
        raise ValidationError("X", "the constraint set is empty")

    box_z = np.full(n, np.inf)
    try:
        lo, hi = Polytope(Hx, bx).bounding_box()
        box_z = np.maximum(np.abs(lo), np.abs(hi))
    except SMPCError:  # pragma: no cover
        pass
    k_bound, lam = _k_bound(Az, Hx, bx, box_z)
    W_H, W_h, k, converged, margins, n_lps = _mpi_blocks(Az, Hx, bx, max_iter=max_iter, tol=tol, prune=prune)

    Oz = Polytope(np.vstack(W_H), np.concatenate(W_h)).remove_redundant(tol)
    # back to x = D z: H_z z <= h  <=>  (H_z D^-1) x <= h
    O = Polytope(Oz.H / D[None, :], Oz.h).normalized()
    finite = margins[np.isfinite(margins)]
    cert = MPICertificate(k_star=k if converged else None, margins=frozen_array(margins),
                          min_margin=float(finite.min()) if finite.size else math.inf, n_lps=n_lps,
                          k_bound=k_bound, contraction_rate=lam, scaling=frozen_array(D))
    if not converged and warn:
        warnings.warn(f"maximal_positively_invariant_set: not converged after max_iter={max_iter} blocks "
                      f"(smallest margin {cert.min_margin:.3e}); the returned set O_{max_iter} is an outer "
                      "approximation of the MPI set and need not be invariant", MPINotConvergedWarning, stacklevel=2)
    return MPIResult(O, k if converged else max_iter, converged, cert)
