"""The terminal set of thesis (6.17) and its chance version (6.4): admissible invariant set of the LQ loop, Cantelli margins."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.sets.invariant import MPIResult, maximal_positively_invariant_set
from smpc.sets.polytope import Polytope, real_vector
from smpc.validation import as_matrix, real_scalar, square_matrix, symmetric_psd


def _bounds(name: str, value: ArrayLike | None, m: int, default: float) -> NDArray[np.float64]:
    if value is None:
        return np.full(m, default)
    arr = real_vector(name, value)
    if arr.size == 1:
        arr = np.full(m, float(arr[0]))
    if arr.shape != (m,):
        raise ValidationError(name, f"expected a scalar or {m} values (one per input), got {arr.size}")
    return arr


def input_constraint_polytope(K: ArrayLike, u_min: ArrayLike | None, u_max: ArrayLike | None) -> Polytope:
    """``{x : u_min <= K x <= u_max}`` (input constraints mapped to the states); infinite bounds give no row."""
    K = as_matrix("K", K)
    m = K.shape[0]
    lo = _bounds("u_min", u_min, m, -np.inf)
    hi = _bounds("u_max", u_max, m, np.inf)
    if np.any(lo > hi):
        raise ValidationError("u_min", "must be <= u_max element-wise")
    U = Polytope.box(lo, hi)  # in u-space
    return U.affine_preimage(K)


def terminal_set(A: ArrayLike, B: ArrayLike, K: ArrayLike, state_constraints: Polytope | None,
                 u_min: ArrayLike | None, u_max: ArrayLike | None, *, max_iter: int = 200, tol: float = 1e-9,
                 warn: bool = True) -> MPIResult:
    """Terminal set ``Xf`` of thesis (6.17): the MPI set of ``A + B K`` under ``x in X`` and ``K x in U``.

    ``Xf`` is positively invariant for ``x+ = (A + B K) x`` and every point of
    it satisfies the state constraints and, with ``u = K x``, the input
    constraints, so that the LQ law is admissible forever after ``x(t+N)``
    enters it; with the terminal weight ``S = P`` of (6.16) this gives the
    usual stability argument.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    K : (m, n) array
        Gain for ``u = K x`` (the convention of :mod:`smpc.lqr`: pass
        ``dlqr(A, B, Q, R).K``); ``A + B K`` must be Schur stable.
    state_constraints : Polytope or None
        ``X`` (``None``: no state constraints).
    u_min, u_max : float or (m,) array or None
        Input bounds (``+-inf`` or ``None`` for none).
    max_iter, tol, warn
        As in :func:`maximal_positively_invariant_set`.

    Returns
    -------
    MPIResult

    Raises
    ------
    ValidationError
        Shapes; ``A + B K`` not Schur stable (field ``K``).
    """
    A = square_matrix("A", A)
    n = A.shape[0]
    B = as_matrix("B", B, rows=n)
    K = as_matrix("K", K, rows=B.shape[1], cols=n)
    Ac = A + B @ K
    rho = float(np.max(np.abs(np.linalg.eigvals(Ac))))
    if rho >= 1.0:
        raise ValidationError("K", f"A + B K is not Schur stable (spectral radius {rho:.6g}); "
                                   "for the convention u = K x pass dlqr(...).K, not its negative")
    if state_constraints is not None:
        if not isinstance(state_constraints, Polytope):
            raise ValidationError("state_constraints", f"expected a Polytope or None, got {type(state_constraints).__name__}")
        if state_constraints.dim != n:
            raise ValidationError("state_constraints", f"dimension {state_constraints.dim} differs from the {n} states")
        X = state_constraints
    else:
        X = Polytope.whole_space(n)
    XU = X.intersect(input_constraint_polytope(K, u_min, u_max))
    return maximal_positively_invariant_set(Ac, XU, max_iter=max_iter, tol=tol, warn=warn)


# ====================================================================== chance version (6.4)
def cantelli_margins(H: ArrayLike, X_cov: ArrayLike, p: ArrayLike) -> NDArray[np.float64]:
    """Cantelli back-offs ``sqrt(h_i' X h_i) sqrt((1 - p_i) / p_i)`` of thesis (6.14), one per row.

    ``p_i = 1`` gives 0 (mean-only, Remark 1).
    """
    Hm = as_matrix("H", H)
    Xc = symmetric_psd("X_cov", X_cov, size=Hm.shape[1], tol=1e-9)
    pv = real_vector("p", p)
    if pv.size == 1:
        pv = np.full(Hm.shape[0], float(pv[0]))
    if pv.shape[0] != Hm.shape[0]:
        raise ValidationError("p", f"expected a scalar or {Hm.shape[0]} probabilities (one per row), got {pv.size}")
    if np.any(~(pv > 0.0)) or np.any(pv > 1.0):
        raise ValidationError("p", "probabilities must lie in (0, 1]")
    var = np.maximum(np.einsum("ij,jk,ik->i", Hm, Xc, Hm), 0.0)
    return np.sqrt(var) * np.sqrt((1.0 - pv) / pv)


def tighten_polytope(P: Polytope, X_cov: ArrayLike, p: float, *, reduce: bool = True,
                     allocation: Literal["bonferroni", "per_face"] = "bonferroni") -> Polytope:
    """Deterministic surrogate of the terminal chance constraint (6.4), ``P(x in P fails) <= p``.

    For ``x = xbar + e`` with ``E e = 0`` and ``Cov e = X_cov`` (any
    distribution), the returned set ``P_t`` is such that

        xbar in P_t   implies   P(x not in P) <= p.

    Construction: each row ``h_i' x <= b_i`` of ``P`` (after removing redundant
    rows when ``reduce``) becomes

        h_i' xbar <= b_i - sqrt(h_i' X_cov h_i) sqrt((1 - p_i) / p_i),     p_i = p / n_rows,

    i.e. Cantelli's inequality (thesis (6.14)) per facet gives
    ``P(h_i' x > b_i) <= p_i``, and the union bound gives
    ``P(x not in P) <= sum_i p_i = p``.

    Conservatism (documented on purpose): (i) Cantelli holds for every
    distribution with that covariance, so for Gaussian errors the per-facet
    probability is much smaller than ``p_i`` (for ``p_i = 0.1`` the back-off is
    3 sigma, where a Gaussian needs 1.28 sigma); (ii) the union bound counts
    the overlap of the facets' violation events twice and splits ``p``
    uniformly, so the back-off grows like ``sqrt(n_rows / p)`` with the number
    of facets. Removing redundant rows first (``reduce=True``) only lowers the
    conservatism: ``x`` leaves ``P`` iff it violates some facet. The result may
    be empty when the covariance is large compared with ``P``.

    ``allocation="per_face"`` gives every facet the whole ``p`` (``p_i = p``):
    then only each facet's own violation probability is bounded by ``p``, **not**
    the probability of leaving the set (which may be up to ``n_rows * p``). It
    is offered because the union bound over the many facets of an MPI set
    (49 for the arm of Section 6.6) makes the back-offs so large that the
    tightened set is often empty; use it knowingly.

    ``p = 1`` is the exact mean-only option (Remark 1 of the thesis, delta = 0):
    (6.4) is then no constraint at all and, as the thesis does, the set itself
    is imposed on the mean, ``xbar(t+N) in P``; the rows are returned unchanged
    (normalised).

    Parameters
    ----------
    P : Polytope
        The terminal set ``Xf`` (e.g. ``terminal_set(...).set``).
    X_cov : (n, n) array
        Covariance of ``x(t+N)`` (symmetric PSD), from (6.7).
    p : float
        ``p_xf`` in ``(0, 1]``.
    reduce : bool
        Remove redundant rows of ``P`` before splitting ``p``.
    allocation : {"bonferroni", "per_face"}
        ``"bonferroni"`` (default, the union bound): ``p_i = p / n_rows``, a guarantee on the set;
        ``"per_face"``: ``p_i = p``, a guarantee per facet only.

    Returns
    -------
    Polytope
        Rows normalised to unit norm, bounds reduced by the back-offs.
    """
    if not isinstance(P, Polytope):
        raise ValidationError("P", f"expected a Polytope, got {type(P).__name__}")
    p = real_scalar("p", p, low=0.0, high=1.0)
    if p <= 0.0:
        raise ValidationError("p", f"must be > 0 (a zero violation probability cannot be met by a bound on the variance), got {p}")
    symmetric_psd("X_cov", X_cov, size=P.dim, tol=1e-9)
    if allocation not in ("bonferroni", "per_face"):
        raise ValidationError("allocation", f"expected 'bonferroni' or 'per_face', got {allocation!r}")
    base = P.remove_redundant() if reduce else P.normalized()
    if p == 1.0 or base.n_constraints == 0:
        return base
    pi = p / base.n_constraints if allocation == "bonferroni" else p
    return Polytope(base.H, base.h - cantelli_margins(base.H, X_cov, pi))
