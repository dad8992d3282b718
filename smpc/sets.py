"""Polytopes in H-form, maximal positively invariant sets and the terminal set of thesis (6.17).

Everything here is generic (no plant is imported). A :class:`Polytope` is the set
``{x : H x <= h}``; the linear programmes (emptiness, Chebyshev ball, redundancy,
the invariance checks of the MPI algorithm) are solved by HiGHS through its own
Python interface ``highspy`` (one solver object per thread, reused: the same
simplex as :func:`scipy.optimize.linprog`'s ``method="highs"``, without the
wrapper's per-call option checks and matrix conversions, about 5x less time per
LP on these small dense problems; tested against ``linprog`` on random LPs).

Terminal ingredients of chapter 6
---------------------------------
- (6.16): the terminal weight ``S = P`` (see :func:`smpc.lqr.terminal_cost`).
- (6.17): the terminal set ``Xf`` is positively invariant for the closed loop
  ``x+ = (A + B K_LQ) x`` and admissible (``x in X`` and ``K_LQ x in U``) at every
  point; :func:`terminal_set` computes the *maximal* such set
  (:func:`maximal_positively_invariant_set`, Gilbert and Tan 1991, Kolmanovsky and
  Gilbert 1998).
- (6.4): the chance version ``P(x(t+N) not in Xf) <= p_xf`` is turned into a
  deterministic constraint on the mean ``xbar(t+N)`` by :func:`tighten_polytope`
  (Cantelli per facet, union bound over facets: conservative, documented there).

Numerics
--------
States of mechanical systems differ in scale by orders of magnitude (the arm's tip
deflection is ~1e-3, its rates ~1). Every LP here is solved on rows of ``H``
normalised to unit Euclidean norm, and the MPI algorithm additionally works in
coordinates ``z = D^-1 x`` with ``D`` diagonal from the bounding box of ``X``, so
that all bounds are O(1) and the tolerances, which are relative
(``tol * max(1, |b_i|)`` on normalised rows), mean the same in every direction.
HiGHS is run with primal/dual feasibility tolerances of 1e-10 (its defaults are
1e-7, absolute, which is too coarse for a 1e-9 redundancy test).
"""

from __future__ import annotations

import math
import threading
import warnings
from dataclasses import dataclass, field
from typing import Literal

import highspy
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.errors import SMPCError, ValidationError
from smpc.validation import as_matrix, positive_int, real_scalar, symmetric_psd, square_matrix

__all__ = [
    "Polytope",
    "ChebyshevBall",
    "MPICertificate",
    "MPIResult",
    "MPINotConvergedWarning",
    "maximal_positively_invariant_set",
    "terminal_set",
    "input_constraint_polytope",
    "cantelli_margins",
    "tighten_polytope",
]

#: HiGHS options used for every LP of this module.
_HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
#: A row whose norm is below this (relative to the largest row norm of the set) is treated as zero.
_ZERO_ROW = 1e-13


class LPError(SMPCError):
    """An LP of this module ended with a status other than optimal / infeasible / unbounded."""


def _freeze(a: NDArray) -> NDArray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class _LPOutcome:
    status: str  # "optimal" | "infeasible" | "unbounded"
    value: float  # maximum of c'x (nan unless optimal; +inf when unbounded)
    x: NDArray[np.float64] | None


_LOCAL = threading.local()
_HS = highspy.HighsModelStatus


def _highs() -> highspy.Highs:
    """This thread's HiGHS instance (quiet, with the module's tolerances)."""
    hs = getattr(_LOCAL, "highs", None)
    if hs is None:
        hs = highspy.Highs()
        hs.setOptionValue("output_flag", False)
        for k, v in _HIGHS_OPTIONS.items():
            hs.setOptionValue(k, v)
        _LOCAL.highs = hs
    return hs


def _lp_max(c: NDArray, H: NDArray, h: NDArray) -> _LPOutcome:
    """``max c'x  s.t.  H x <= h`` with free variables (HiGHS)."""
    n = c.shape[0]
    m = H.shape[0]
    if m == 0:
        if np.allclose(c, 0.0):
            return _LPOutcome("optimal", 0.0, np.zeros(n))
        return _LPOutcome("unbounded", math.inf, None)
    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_ = n
    lp.num_row_ = m
    lp.col_cost_ = -np.asarray(c, dtype=float)
    lp.col_lower_ = np.full(n, -inf)
    lp.col_upper_ = np.full(n, inf)
    lp.row_lower_ = np.full(m, -inf)
    lp.row_upper_ = np.asarray(h, dtype=float)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.arange(0, m * n + 1, n, dtype=np.int32)
    lp.a_matrix_.index_ = np.tile(np.arange(n, dtype=np.int32), m)
    lp.a_matrix_.value_ = np.ascontiguousarray(H, dtype=float).ravel()
    hs = _highs()
    hs.clearSolver()
    hs.passModel(lp)
    hs.run()
    st = hs.getModelStatus()
    if st == _HS.kUnboundedOrInfeasible:
        # presolve could not tell which: decide without it (as scipy's wrapper does)
        hs.setOptionValue("presolve", "off")
        try:
            hs.run()
        finally:
            hs.setOptionValue("presolve", "choose")
        st = hs.getModelStatus()
    if st == _HS.kOptimal:
        return _LPOutcome("optimal", float(-hs.getInfo().objective_function_value),
                          np.array(hs.getSolution().col_value, dtype=float))
    if st == _HS.kInfeasible:
        return _LPOutcome("infeasible", math.nan, None)
    if st == _HS.kUnbounded:
        return _LPOutcome("unbounded", math.inf, None)
    raise LPError(f"HiGHS failed: model status {hs.modelStatusToString(st)}")


def _normalise_rows(H: NDArray, h: NDArray) -> tuple[NDArray, NDArray, bool]:
    """Rows scaled to unit norm; zero rows dropped when trivially true.

    Returns ``(Hn, hn, infeasible)``, ``infeasible`` being true when a zero row
    ``0 x <= h_i`` with ``h_i < 0`` makes the set empty.
    """
    if H.shape[0] == 0:
        return H.copy(), h.copy(), False
    norms = np.linalg.norm(H, axis=1)
    scale = max(float(norms.max()), 1e-300)
    zero = norms <= _ZERO_ROW * scale
    infeasible = bool(np.any(h[zero] < 0.0))
    keep = ~zero
    Hn = H[keep] / norms[keep, None]
    hn = h[keep] / norms[keep]
    return Hn, hn, infeasible


def _slack_tol(b: NDArray | float, tol: float) -> NDArray | float:
    """Relative tolerance on a normalised row: ``tol * max(1, |b|)``."""
    return tol * np.maximum(1.0, np.abs(b))


@dataclass(frozen=True)
class ChebyshevBall:
    """The largest Euclidean ball inside a polytope.

    Attributes
    ----------
    center : (n,) array
    radius : float
        ``inf`` when the polytope contains arbitrarily large balls (then
        ``center`` is the centre of a ball of radius 1e6 found by a capped LP),
        ``< 0`` never (an empty polytope raises in :meth:`Polytope.chebyshev_center`).
    """

    center: NDArray[np.float64]
    radius: float


@dataclass(frozen=True, eq=False)
class Polytope:
    """The polyhedron ``{x in R^n : H x <= h}`` (H-representation).

    Parameters
    ----------
    H : (r, n) array
        Constraint normals, one row per half-space. ``r = 0`` (a ``(0, n)``
        array) is the whole space ``R^n``. Rows need not be normalised and may
        be redundant; all-zero rows are allowed (``0 <= h_i`` is either always
        true or makes the set empty).
    h : (r,) array
        Bounds (finite).

    Notes
    -----
    The arrays are stored read-only. Methods that return a new polytope never
    modify this one. "Polytope" is used loosely: the set may be unbounded
    (see :meth:`is_bounded`).
    """

    H: NDArray[np.float64]
    h: NDArray[np.float64]

    def __post_init__(self) -> None:
        H = as_matrix("H", self.H)
        if H.shape[1] == 0:
            raise ValidationError("H", "the dimension (number of columns) must be at least 1")
        try:
            h = np.array(self.h, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValidationError("h", f"expected a real vector, got {type(self.h).__name__}") from exc
        if h.ndim == 2 and 1 in h.shape:
            h = h.reshape(-1)
        if h.ndim != 1:
            raise ValidationError("h", f"expected a vector, got an array of shape {h.shape}")
        if h.shape[0] != H.shape[0]:
            raise ValidationError("h", f"expected {H.shape[0]} entries (one per row of H), got {h.shape[0]}")
        if not np.all(np.isfinite(h)):
            raise ValidationError("h", "all entries must be finite (drop a row instead of giving it an infinite bound)")
        h.setflags(write=False)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def box(cls, lower: ArrayLike, upper: ArrayLike) -> Polytope:
        """The box ``{x : lower <= x <= upper}``; infinite bounds give no row.

        Parameters
        ----------
        lower, upper : (n,) arrays
            Element-wise bounds, ``lower <= upper``; ``-inf`` / ``+inf`` allowed.
        """
        lo = _vector("lower", lower)
        hi = _vector("upper", upper, size=lo.shape[0], allow_inf=True)
        if np.any(np.isnan(lo)):
            raise ValidationError("lower", "must not contain NaN")
        if np.any(lo == np.inf):
            raise ValidationError("lower", "must not contain +inf")
        if np.any(hi == -np.inf):
            raise ValidationError("upper", "must not contain -inf")
        if np.any(lo > hi):
            i = int(np.argmax(lo > hi))
            raise ValidationError("upper", f"must be >= lower element-wise (index {i}: {hi[i]} < {lo[i]})")
        n = lo.shape[0]
        eye = np.eye(n)
        up = np.isfinite(hi)
        dn = np.isfinite(lo)
        H = np.vstack([eye[up], -eye[dn]]) if (up.any() or dn.any()) else np.zeros((0, n))
        h = np.concatenate([hi[up], -lo[dn]])
        return cls(H, h)

    @classmethod
    def whole_space(cls, n: int) -> Polytope:
        """``R^n`` (no constraint)."""
        return cls(np.zeros((0, positive_int("n", n))), np.zeros(0))

    # ------------------------------------------------------------------ basic properties
    @property
    def dim(self) -> int:
        """Dimension ``n`` of the ambient space."""
        return int(self.H.shape[1])

    @property
    def n_constraints(self) -> int:
        """Number of rows ``r`` of ``H`` (facets once :meth:`remove_redundant` has run)."""
        return int(self.H.shape[0])

    def __repr__(self) -> str:
        return f"Polytope(dim={self.dim}, n_constraints={self.n_constraints})"

    def normalized(self) -> Polytope:
        """The same set with unit-norm rows; trivially true zero rows dropped.

        A zero row with a negative bound (the set is empty) is kept as
        ``0 x <= -1``.
        """
        Hn, hn, infeasible = _normalise_rows(self.H, self.h)
        if infeasible:
            Hn = np.vstack([Hn, np.zeros((1, self.dim))])
            hn = np.concatenate([hn, [-1.0]])
        return Polytope(Hn, hn)

    def contains(self, x: ArrayLike, tol: float = 1e-9) -> bool | NDArray[np.bool_]:
        """Whether ``x`` satisfies every row to a relative tolerance.

        Row ``i`` is accepted when ``(H_i x - h_i) / |H_i| <= tol * max(1, |h_i| / |H_i|)``.

        Parameters
        ----------
        x : (n,) or (k, n) array
            One point or ``k`` points (one per row).
        tol : float
            Relative tolerance (>= 0).

        Returns
        -------
        bool, or (k,) bool array for several points.
        """
        tol = real_scalar("tol", tol, nonnegative=True)
        X = np.asarray(x, dtype=float)
        single = X.ndim == 1
        X2 = np.atleast_2d(X)
        if X2.ndim != 2 or X2.shape[1] != self.dim:
            raise ValidationError("x", f"expected a point of dimension {self.dim} (or an array of them, one per row), got shape {X.shape}")
        Hn, hn, infeasible = _normalise_rows(self.H, self.h)
        if infeasible:
            out = np.zeros(X2.shape[0], dtype=bool)
        else:
            out = np.all(X2 @ Hn.T - hn <= _slack_tol(hn, tol), axis=1)
        return bool(out[0]) if single else out

    # ------------------------------------------------------------------ LPs
    def is_empty(self) -> bool:
        """Whether no point satisfies ``H x <= h`` (feasibility LP, HiGHS)."""
        Hn, hn, infeasible = _normalise_rows(self.H, self.h)
        if infeasible:
            return True
        if Hn.shape[0] == 0:
            return False
        return _lp_max(np.zeros(self.dim), Hn, hn).status == "infeasible"

    def chebyshev_center(self) -> ChebyshevBall:
        """Centre and radius of the largest ball in the set.

        Solves ``max r  s.t.  H_i x + |H_i| r <= h_i`` (unit-norm rows).

        Returns
        -------
        ChebyshevBall
            Radius ``0`` for a non-empty set with empty interior, ``inf`` for a
            set containing arbitrarily large balls.

        Raises
        ------
        SMPCError
            When the set is empty.
        """
        Hn, hn, infeasible = _normalise_rows(self.H, self.h)
        n = self.dim
        if infeasible:
            raise SMPCError("chebyshev_center: the polytope is empty")
        if Hn.shape[0] == 0:
            return ChebyshevBall(_freeze(np.zeros(n)), math.inf)
        A = np.hstack([Hn, np.ones((Hn.shape[0], 1))])
        c = np.zeros(n + 1)
        c[-1] = 1.0
        out = _lp_max(c, A, hn)
        if out.status == "infeasible":
            raise SMPCError("chebyshev_center: the polytope is empty")
        if out.status == "unbounded":
            cap = np.zeros((1, n + 1))
            cap[0, -1] = 1.0
            capped = _lp_max(c, np.vstack([A, cap]), np.concatenate([hn, [1e6]]))
            assert capped.x is not None
            return ChebyshevBall(_freeze(capped.x[:n]), math.inf)
        assert out.x is not None
        if out.value < 0.0:
            # H x <= h - r|H| feasible only for negative r: the set is empty
            raise SMPCError("chebyshev_center: the polytope is empty")
        return ChebyshevBall(_freeze(out.x[:n]), float(out.value))

    def is_bounded(self) -> bool:
        """Whether the set is bounded (2 n LPs; an empty set counts as bounded)."""
        if self.is_empty():
            return True
        return bool(np.all(np.isfinite(self.bounding_box()[1])))

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Smallest box containing the set: ``(lower, upper)`` with ``+-inf`` where unbounded (2 n LPs).

        Raises
        ------
        SMPCError
            When the set is empty.
        """
        Hn, hn, infeasible = _normalise_rows(self.H, self.h)
        if infeasible:
            raise SMPCError("bounding_box: the polytope is empty")
        n = self.dim
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        for j in range(n):
            e = np.zeros(n)
            e[j] = 1.0
            up = _lp_max(e, Hn, hn)
            if up.status == "infeasible":
                raise SMPCError("bounding_box: the polytope is empty")
            hi[j] = up.value
            lo[j] = -_lp_max(-e, Hn, hn).value
        return _freeze(lo), _freeze(hi)

    def support(self, c: ArrayLike) -> float:
        """Support function ``max_{x in P} c'x`` (``inf`` if unbounded, ``-inf`` if empty)."""
        cv = _vector("c", c, size=self.dim)
        Hn, hn, infeasible = _normalise_rows(self.H, self.h)
        if infeasible:
            return -math.inf
        out = _lp_max(cv, Hn, hn)
        return -math.inf if out.status == "infeasible" else out.value

    def remove_redundant(self, tol: float = 1e-9) -> Polytope:
        """The same set without redundant rows (one LP per row), rows normalised.

        Row ``i`` is redundant when ``max H_i x`` over the remaining rows (and
        ``H_i x <= h_i + 1``, to keep the LP bounded) is ``<= h_i + tol * max(1, |h_i|)``.
        Rows are tested in order and removed as soon as found redundant, so of
        two identical rows one is kept. Exact duplicates (after normalisation)
        are removed first without an LP.

        Parameters
        ----------
        tol : float
            Relative tolerance on the normalised rows.

        Returns
        -------
        Polytope
            Unit-norm rows, each a facet (up to ``tol``). An empty set is
            returned as the single row ``0 x <= -1``.
        """
        tol = real_scalar("tol", tol, nonnegative=True)
        Hn, hn, infeasible = _normalise_rows(self.H, self.h)
        n = self.dim
        if infeasible or (Hn.shape[0] and _lp_max(np.zeros(n), Hn, hn).status == "infeasible"):
            return Polytope(np.zeros((1, n)), np.array([-1.0]))
        Hn, hn = _dedupe(Hn, hn)
        keep = np.ones(Hn.shape[0], dtype=bool)
        for i in range(Hn.shape[0]):
            keep[i] = False
            Hs = np.vstack([Hn[keep], Hn[i]])
            hs = np.concatenate([hn[keep], [hn[i] + 1.0]])
            out = _lp_max(Hn[i], Hs, hs)
            if not (out.status == "optimal" and out.value <= hn[i] + _slack_tol(hn[i], tol)):
                keep[i] = True
        return Polytope(Hn[keep], hn[keep])

    # ------------------------------------------------------------------ operations
    def intersect(self, other: Polytope) -> Polytope:
        """``self ∩ other`` (rows stacked, nothing removed)."""
        if not isinstance(other, Polytope):
            raise ValidationError("other", f"expected a Polytope, got {type(other).__name__}")
        if other.dim != self.dim:
            raise ValidationError("other", f"dimension {other.dim} differs from this polytope's {self.dim}")
        return Polytope(np.vstack([self.H, other.H]), np.concatenate([self.h, other.h]))

    def affine_preimage(self, A: ArrayLike, b: ArrayLike | None = None) -> Polytope:
        """``{x : A x + b in P}`` = ``{x : H A x <= h - H b}``.

        Parameters
        ----------
        A : (n, m) array
            Linear map from ``R^m`` into this polytope's ``R^n``.
        b : (n,) array, optional
            Offset (zero when omitted).
        """
        Am = as_matrix("A", A, rows=self.dim)
        h = self.h.copy()
        if b is not None:
            h = h - self.H @ _vector("b", b, size=self.dim)
        return Polytope(self.H @ Am, h)

    def vertices(self, tol: float = 1e-9) -> NDArray[np.float64]:
        """Vertices of a bounded, full-dimensional polytope (small dimensions; used by tests).

        Uses :class:`scipy.spatial.HalfspaceIntersection` (Qhull) from the
        Chebyshev centre, in coordinates scaled by the bounding box (so that a
        1e-3-wide direction is as well resolved as a 1-wide one). Intersections
        closer than ``100 tol`` per coordinate (relative to the box) are merged:
        Qhull reports a degenerate vertex once per facet combination. For
        ``n = 1`` the two end points are returned.

        Returns
        -------
        (v, n) array

        Raises
        ------
        SMPCError
            When the set is empty, unbounded or has an empty interior.
        """
        from scipy.spatial import HalfspaceIntersection

        tol = real_scalar("tol", tol, positive=True)
        lo, hi = self.bounding_box()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise SMPCError("vertices: the polytope is unbounded")
        if self.dim == 1:
            return _freeze(np.array([[lo[0]], [hi[0]]]))
        D = np.maximum(np.abs(lo), np.abs(hi))
        D[D <= 0.0] = 1.0
        scaled = Polytope(self.H * D[None, :], self.h)  # z = x / D
        ball = scaled.chebyshev_center()
        if ball.radius <= 1e-12:
            raise SMPCError("vertices: the polytope has an empty interior")
        Hn, hn, _ = _normalise_rows(scaled.H, scaled.h)
        hs = HalfspaceIntersection(np.hstack([Hn, -hn[:, None]]), np.asarray(ball.center, dtype=float))
        Z = np.asarray(hs.intersections, dtype=float)
        merge = 1e2 * tol
        uniq: list[NDArray] = []
        for z in Z:
            if not any(np.max(np.abs(z - u)) <= merge for u in uniq):
                uniq.append(z)
        return _freeze(np.array(uniq) * D[None, :])


def _vector(name: str, value: ArrayLike, size: int | None = None, *, allow_inf: bool = True) -> NDArray[np.float64]:
    try:
        arr = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a real vector, got {type(value).__name__}") from exc
    if size is not None and arr.shape[0] != size:
        raise ValidationError(name, f"expected {size} entries, got {arr.shape[0]}")
    if np.any(np.isnan(arr)) or (not allow_inf and not np.all(np.isfinite(arr))):
        raise ValidationError(name, "entries must be finite numbers" if not allow_inf else "must not contain NaN")
    return arr


def _dedupe(Hn: NDArray, hn: NDArray, tol: float = 1e-12) -> tuple[NDArray, NDArray]:
    """Drop rows whose normal equals an earlier one's (keeping the smaller bound)."""
    if Hn.shape[0] <= 1:
        return Hn, hn
    keys = np.round(Hn / 1e-11).astype(np.int64)
    order: dict[bytes, int] = {}
    keep: list[int] = []
    hk = hn.copy()
    for i in range(Hn.shape[0]):
        k = keys[i].tobytes()
        j = order.get(k)
        if j is not None and np.max(np.abs(Hn[i] - Hn[j])) <= tol * 10:
            hk[j] = min(hk[j], hn[i])
            continue
        order[k] = i
        keep.append(i)
    return Hn[keep], hk[keep]


# ====================================================================== MPI sets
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
    D = _vector("scaling", scaling, size=n, allow_inf=False)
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
        if norms[i] <= _ZERO_ROW:
            # the row vanished numerically (A^{k+1} H_i' = 0): 0 <= b_i holds iff b_i >= 0
            if bx[i] < -_slack_tol(bx[i], tol):
                margins[i] = bx[i]
                new_rows.append(i)
            continue
        c = Hk[i] / norms[i]
        bi = bx[i] / norms[i]
        out = _lp_max(c, G, g)
        n_lps += 1
        if out.status == "infeasible":  # pragma: no cover - O_k is checked non-empty below
            raise LPError("maximal_positively_invariant_set: the working set became infeasible")
        m_i = bi - out.value  # -inf when unbounded
        margins[i] = m_i * norms[i]  # back to the units of row i of X (normalised)
        if not m_i >= -_slack_tol(bi, tol):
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
            nz = norms > _ZERO_ROW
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
    Hx, bx, infeasible = _normalise_rows(X.H * D[None, :], X.h)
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
    cert = MPICertificate(k_star=k if converged else None, margins=_freeze(margins),
                          min_margin=float(finite.min()) if finite.size else math.inf, n_lps=n_lps,
                          k_bound=k_bound, contraction_rate=lam, scaling=_freeze(D))
    if not converged and warn:
        warnings.warn(f"maximal_positively_invariant_set: not converged after max_iter={max_iter} blocks "
                      f"(smallest margin {cert.min_margin:.3e}); the returned set O_{max_iter} is an outer "
                      "approximation of the MPI set and need not be invariant", MPINotConvergedWarning, stacklevel=2)
    return MPIResult(O, k if converged else max_iter, converged, cert)


# ====================================================================== terminal set (6.17)
def _bounds(name: str, value: ArrayLike | None, m: int, default: float) -> NDArray[np.float64]:
    if value is None:
        return np.full(m, default)
    arr = _vector(name, value)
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
    pv = _vector("p", p)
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
