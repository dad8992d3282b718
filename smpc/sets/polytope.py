"""The :class:`Polytope` in H-form (``{x : H x <= h}``) and its LP-based operations, :class:`ChebyshevBall`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import SMPCError, ValidationError
from smpc.sets import lp
from smpc.sets.lp import normalise_rows, slack_tol
from smpc.validation import as_matrix, positive_int, real_scalar


def frozen_array(a: NDArray) -> NDArray:
    """A read-only float copy of ``a``."""
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a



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
        lo = real_vector("lower", lower)
        hi = real_vector("upper", upper, size=lo.shape[0], allow_inf=True)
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
        Hn, hn, infeasible = normalise_rows(self.H, self.h)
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
        Hn, hn, infeasible = normalise_rows(self.H, self.h)
        if infeasible:
            out = np.zeros(X2.shape[0], dtype=bool)
        else:
            out = np.all(X2 @ Hn.T - hn <= slack_tol(hn, tol), axis=1)
        return bool(out[0]) if single else out

    # ------------------------------------------------------------------ LPs
    def is_empty(self) -> bool:
        """Whether no point satisfies ``H x <= h`` (feasibility LP, HiGHS)."""
        Hn, hn, infeasible = normalise_rows(self.H, self.h)
        if infeasible:
            return True
        if Hn.shape[0] == 0:
            return False
        return lp.lp_max(np.zeros(self.dim), Hn, hn).status is lp.LPStatus.INFEASIBLE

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
        Hn, hn, infeasible = normalise_rows(self.H, self.h)
        n = self.dim
        if infeasible:
            raise SMPCError("chebyshev_center: the polytope is empty")
        if Hn.shape[0] == 0:
            return ChebyshevBall(frozen_array(np.zeros(n)), math.inf)
        A = np.hstack([Hn, np.ones((Hn.shape[0], 1))])
        c = np.zeros(n + 1)
        c[-1] = 1.0
        out = lp.lp_max(c, A, hn)
        if out.status is lp.LPStatus.INFEASIBLE:
            raise SMPCError("chebyshev_center: the polytope is empty")
        if out.status is lp.LPStatus.UNBOUNDED:
            cap = np.zeros((1, n + 1))
            cap[0, -1] = 1.0
            capped = lp.lp_max(c, np.vstack([A, cap]), np.concatenate([hn, [1e6]]))
            assert capped.x is not None
            return ChebyshevBall(frozen_array(capped.x[:n]), math.inf)
        assert out.x is not None
        if out.value < 0.0:
            # H x <= h - r|H| feasible only for negative r: the set is empty
            raise SMPCError("chebyshev_center: the polytope is empty")
        return ChebyshevBall(frozen_array(out.x[:n]), float(out.value))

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
        Hn, hn, infeasible = normalise_rows(self.H, self.h)
        if infeasible:
            raise SMPCError("bounding_box: the polytope is empty")
        n = self.dim
        lo, hi = np.full(n, -np.inf), np.full(n, np.inf)
        for j in range(n):
            e = np.zeros(n)
            e[j] = 1.0
            up = lp.lp_max(e, Hn, hn)
            if up.status is lp.LPStatus.INFEASIBLE:
                raise SMPCError("bounding_box: the polytope is empty")
            hi[j] = up.value
            lo[j] = -lp.lp_max(-e, Hn, hn).value
        return frozen_array(lo), frozen_array(hi)

    def support(self, c: ArrayLike) -> float:
        """Support function ``max_{x in P} c'x`` (``inf`` if unbounded, ``-inf`` if empty)."""
        cv = real_vector("c", c, size=self.dim)
        Hn, hn, infeasible = normalise_rows(self.H, self.h)
        if infeasible:
            return -math.inf
        out = lp.lp_max(cv, Hn, hn)
        return -math.inf if out.status is lp.LPStatus.INFEASIBLE else out.value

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
        Hn, hn, infeasible = normalise_rows(self.H, self.h)
        n = self.dim
        if infeasible or (Hn.shape[0] and lp.lp_max(np.zeros(n), Hn, hn).status is lp.LPStatus.INFEASIBLE):
            return Polytope(np.zeros((1, n)), np.array([-1.0]))
        Hn, hn = _dedupe(Hn, hn)
        keep = np.ones(Hn.shape[0], dtype=bool)
        for i in range(Hn.shape[0]):
            keep[i] = False
            Hs = np.vstack([Hn[keep], Hn[i]])
            hs = np.concatenate([hn[keep], [hn[i] + 1.0]])
            out = lp.lp_max(Hn[i], Hs, hs)
            if not (out.status is lp.LPStatus.OPTIMAL and out.value <= hn[i] + slack_tol(hn[i], tol)):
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
            h = h - self.H @ real_vector("b", b, size=self.dim)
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
            return frozen_array(np.array([[lo[0]], [hi[0]]]))
        D = np.maximum(np.abs(lo), np.abs(hi))
        D[D <= 0.0] = 1.0
        scaled = Polytope(self.H * D[None, :], self.h)  # z = x / D
        ball = scaled.chebyshev_center()
        if ball.radius <= 1e-12:
            raise SMPCError("vertices: the polytope has an empty interior")
        Hn, hn, _ = normalise_rows(scaled.H, scaled.h)
        hs = HalfspaceIntersection(np.hstack([Hn, -hn[:, None]]), np.asarray(ball.center, dtype=float))
        Z = np.asarray(hs.intersections, dtype=float)
        merge = 1e2 * tol
        uniq: list[NDArray] = []
        for z in Z:
            if not any(np.max(np.abs(z - u)) <= merge for u in uniq):
                uniq.append(z)
        return frozen_array(np.array(uniq) * D[None, :])


def real_vector(name: str, value: ArrayLike, size: int | None = None, *,
                allow_inf: bool = True) -> NDArray[np.float64]:
    """``value`` as a float vector (of ``size`` entries when given; +-inf allowed unless ``allow_inf`` is
    False, NaN never); a ValidationError naming ``name`` otherwise."""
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
