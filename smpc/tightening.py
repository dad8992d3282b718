r"""Cantelli tightening of chance constraints: exact (6.14), linearised (6.15), mean-only (Remark 1).

A chance constraint (6.11) ``P(b'x >= xmax) <= p`` on a random ``x`` with mean ``xbar`` and
covariance ``X`` is implied by the deterministic pair (6.12), (6.13)::

    b'xbar <= xmax - delta,        delta >= 0,        (1 - p)/p * b'Xb <= delta^2

because Cantelli's inequality gives ``P(b'x >= b'xbar + delta) <= s / (s + delta^2)`` with
``s = b'Xb``, for **any** distribution with that mean and variance. Eliminating ``delta`` gives

    b'xbar <= xmax - sqrt(s) * sqrt((1 - p)/p)                                   (6.14, exact)

The margin ``sqrt(k s)``, ``k = (1-p)/p``, is concave in ``s`` and hence in ``X``: (6.14) is not a
convex constraint in ``(xbar, X)`` and cannot enter the SDP as it stands. The thesis linearises at
``delta0 = eps * xmax``: since ``delta^2 >= 2 delta0 delta - delta0^2`` (tangent of a convex
function), ``k s <= 2 delta0 delta - delta0^2`` implies (6.13); the smallest such ``delta`` is
``delta0/2 + k s/(2 delta0)``, whence

    b'xbar <= (1 - eps/2) xmax - (1 - p)/(2 eps xmax p) * b'Xb                   (6.15, linearised)

which is **linear in X** (``b'Xb = tr(b b' X)``): this is why Problem P4 can use it.

Conservativeness (proved here, verified in the tests): for ``delta0 > 0``

    margin_lin - margin_exact = delta0/2 + k s/(2 delta0) - sqrt(k s) = (delta0 - sqrt(k s))^2 / (2 delta0) >= 0,

so the linearised bound never exceeds the exact one, with equality only at the tangent variance
``s* = delta0^2 p/(1-p)`` (where the exact margin equals ``eps * xmax``). Even at ``X = 0`` the
linearised bound is ``(1 - eps/2) xmax``, a deterministic back-off of ``eps xmax / 2``.
The tangent majorises the concave margin, so replacing ``X`` by any ``X~ >= X`` (what the LMIs
(6.23), (6.25) provide) keeps the constraint conservative because the coefficient of ``b'Xb`` is
``>= 0``.

``xmax <= 0``: the thesis's point ``delta0 = eps xmax`` is then ``<= 0``. At ``xmax = 0`` (6.15)
divides by zero. For ``xmax < 0`` the tangent point is negative, the resulting ``delta`` is
negative and (6.15) gives a bound **above** ``xmax`` (e.g. ``(1 - eps/2) xmax > xmax`` already at
``X = 0``): it is anti-conservative and wrong. :func:`linearisation_point` therefore refuses
``eps * xmax <= 0`` (field ``bound``) unless an explicit positive ``delta0`` is given; any
``delta0 > 0`` yields a valid conservative constraint (the identity above holds for every
``delta0 > 0``). Constraints whose violation side is written with a positive bound (as all those
of the thesis's example are, e.g. ``P(-chi1 >= pi)``) are unaffected.

``eps``: the thesis states ``eps in [0, 1]``; ``eps = 0`` is impossible (division by zero), so
``(0, 1]`` is enforced. ``eps`` is the exact margin, as a fraction of ``xmax``, at which the
linearisation is tight.

``p = 1`` (Remark 1): the Cantelli factor is zero and the constraint is the mean constraint
``b'xbar <= xmax`` (also what Algorithm 1's step 5 uses, "(6.14) with delta = 0"). The
linearised functions return that too, **not** the ``p -> 1`` limit ``(1 - eps/2) xmax`` of
(6.15): the linearised bound is discontinuous at ``p = 1`` (the exact one is continuous).

Input constraints are tightened the same way with ``c``, ``ubar`` and the input covariance
``U = K X K'`` (6.24).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.constraints import ChanceConstraint, StackedConstraints, stack_constraints
from smpc.errors import ValidationError

__all__ = [
    "Method",
    "cantelli_factor",
    "exact_margin",
    "linearised_margin",
    "linearisation_point",
    "directional_variance",
    "tightened_bound",
    "tightened_bound_exact",
    "tightened_bound_linearised",
    "tightened_bounds",
    "LinearisedTightening",
    "linearised_tightening",
    "constraint_residuals",
]

Method = Literal["exact", "linearised", "mean"]
_METHODS = ("exact", "linearised", "mean")


# --------------------------------------------------------------------------------------------
# scalar building blocks (vectorised)
# --------------------------------------------------------------------------------------------
def _real_array(name: str, value: ArrayLike) -> NDArray[np.float64]:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected real number(s), got {type(value).__name__}") from exc
    if isinstance(value, bool) or arr.dtype == bool:
        raise ValidationError(name, f"expected real number(s), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, "all entries must be finite (found NaN or inf)")
    return arr


def _probabilities(p: ArrayLike) -> NDArray[np.float64]:
    arr = _real_array("probability", p)
    if not np.all((arr > 0.0) & (arr <= 1.0)):
        bad = arr[~((arr > 0.0) & (arr <= 1.0))].ravel()[0]
        raise ValidationError("probability", f"must satisfy 0 < p <= 1 (p = 1: mean-only, Remark 1), got {bad}")
    return arr


def _variances(s: ArrayLike) -> NDArray[np.float64]:
    arr = _real_array("variance", s)
    if np.any(arr < 0.0):
        raise ValidationError("variance", f"must be >= 0 (b'Xb of a PSD X), got {arr[arr < 0.0].ravel()[0]}")
    return arr


def _out(a: NDArray) -> NDArray[np.float64] | float:
    return float(a) if np.ndim(a) == 0 else a


def cantelli_factor(p: ArrayLike) -> NDArray[np.float64] | float:
    """``sqrt((1 - p)/p)``, the Cantelli margin per standard deviation in (6.14); 0 at ``p = 1``."""
    pa = _probabilities(p)
    return _out(np.sqrt((1.0 - pa) / pa))


def exact_margin(variance: ArrayLike, p: ArrayLike) -> NDArray[np.float64] | float:
    """Exact back-off ``sqrt(b'Xb) sqrt((1-p)/p)`` of (6.14), for ``variance = b'Xb >= 0``."""
    s = _variances(variance)
    return _out(np.sqrt(s) * np.asarray(cantelli_factor(p)))


def linearisation_point(bound: ArrayLike, eps: ArrayLike, delta0: ArrayLike | None = None) -> NDArray[np.float64] | float:
    """The point ``delta0`` of (6.15): ``eps * bound`` (the thesis), or the given ``delta0``.

    Parameters
    ----------
    bound : float or array
        ``xmax``.
    eps : float or array
        In ``(0, 1]`` (the thesis's ``[0, 1]`` minus the singular ``0``).
    delta0 : float or array, optional
        Explicit positive linearisation point, overriding ``eps * bound``; needed when
        ``bound <= 0`` (see the module notes).

    Raises
    ------
    ValidationError
        ``eps`` outside ``(0, 1]``; ``delta0 <= 0``; ``bound`` with ``eps * bound <= 0`` and
        no ``delta0`` (field ``bound``).
    """
    if delta0 is not None:
        d = _real_array("delta0", delta0)
        if np.any(d <= 0.0):
            raise ValidationError("delta0", f"the linearisation point must be > 0, got {d[d <= 0.0].ravel()[0]}")
        return _out(np.broadcast_to(d, np.broadcast_shapes(np.shape(d), np.shape(bound))).copy())
    e = _real_array("eps", eps)
    if not np.all((e > 0.0) & (e <= 1.0)):
        raise ValidationError("eps", f"must satisfy 0 < eps <= 1 (eps = 0 divides by zero in (6.15)), got "
                                     f"{e[~((e > 0.0) & (e <= 1.0))].ravel()[0]}")
    b = _real_array("bound", bound)
    d = e * b
    if np.any(d <= 0.0):
        bad = np.broadcast_to(b, d.shape)[d <= 0.0].ravel()[0]
        raise ValidationError("bound", f"the linearisation point eps * bound of (6.15) must be > 0, got bound = {bad}; "
                                       "(6.15) is undefined at bound = 0 and anti-conservative for bound < 0: "
                                       "pass an explicit delta0 > 0")
    return _out(d)


def linearised_margin(variance: ArrayLike, p: ArrayLike, delta0: ArrayLike) -> NDArray[np.float64] | float:
    """Linearised back-off ``delta0/2 + (1-p)/(2 delta0 p) b'Xb`` of (6.15); 0 where ``p = 1`` (Remark 1).

    Always ``>= exact_margin(variance, p)`` (the difference is ``(delta0 - sqrt(k s))^2/(2 delta0)``).
    ``delta0`` is only checked (``> 0``) where ``p < 1``.
    """
    s = _variances(variance)
    pa = _probabilities(p)
    d = _real_array("delta0", delta0)
    s, pa, d = np.broadcast_arrays(s, pa, d)
    active = pa < 1.0
    if np.any(d[active] <= 0.0):
        raise ValidationError("delta0", f"the linearisation point must be > 0, got {d[active & (d <= 0.0)].ravel()[0]}")
    out = np.zeros(s.shape)
    out[active] = d[active] / 2.0 + (1.0 - pa[active]) / (2.0 * d[active] * pa[active]) * s[active]
    return _out(out)


def directional_variance(directions: ArrayLike, cov: ArrayLike) -> NDArray[np.float64]:
    """``b' X b`` for every direction and every covariance.

    Parameters
    ----------
    directions : (d,) or (r, d) array
    cov : (..., d, d) array
        One or many covariances (e.g. ``Propagation.X`` of shape ``(N+1, n, n)``).

    Returns
    -------
    array of shape ``(...)`` for one direction, ``(..., r)`` for ``r`` of them; clipped at 0
    (rounding in a PSD ``X``).
    """
    D = _real_array("directions", directions)
    C = _real_array("cov", cov)
    if C.ndim < 2 or C.shape[-1] != C.shape[-2]:
        raise ValidationError("cov", f"expected (..., d, d) covariance(s), got shape {C.shape}")
    if D.shape[-1] != C.shape[-1] or D.ndim not in (1, 2):
        raise ValidationError("directions", f"expected (d,) or (r, d) with d = {C.shape[-1]}, got shape {D.shape}")
    if D.ndim == 1:
        v = np.einsum("j,...jk,k->...", D, C, D)
    else:
        v = np.einsum("rj,...jk,rk->...r", D, C, D)
    return np.clip(v, 0.0, None)


# --------------------------------------------------------------------------------------------
# tightened bounds
# --------------------------------------------------------------------------------------------
def _method(method: object) -> Method:
    if method not in _METHODS:
        raise ValidationError("method", f"expected one of {_METHODS}, got {method!r}")
    return method  # type: ignore[return-value]


def tightened_bound(direction: ArrayLike, bound: float, p: float, cov: ArrayLike, method: Method = "exact", *,
                    eps: float | None = None, delta0: float | None = None) -> NDArray[np.float64] | float:
    """Right-hand side ``r`` of the deterministic constraint ``direction' mean <= r`` implying (6.11).

    Parameters
    ----------
    direction : (d,) array
        ``b`` (or ``c`` for inputs).
    bound : float
        ``xmax``.
    p : float
        Probability in ``(0, 1]``.
    cov : (..., d, d) array
        Covariance(s) ``X`` (or ``U`` for inputs); vectorised over leading dimensions.
    method : {"exact", "linearised", "mean"}
        (6.14); (6.15) at ``delta0 = eps * bound``; or the mean constraint (``r = bound``,
        Remark 1 / Algorithm 1 step 5).
    eps, delta0 : float, optional
        Linearisation point for ``"linearised"`` (``eps`` required unless ``delta0`` is given).

    Returns
    -------
    float or array of shape ``cov.shape[:-2]``.
    """
    method = _method(method)
    b = _scalar_bound(bound)
    s = directional_variance(direction, cov)
    pa = _probabilities(p)
    if method == "mean":
        return _out(np.full(np.shape(s), b))
    if method == "exact":
        return _out(b - np.asarray(exact_margin(s, pa)))
    if np.all(pa == 1.0):
        return _out(np.full(np.shape(s), b))
    if eps is None and delta0 is None:
        raise ValidationError("eps", "the linearised tightening (6.15) needs eps (or an explicit delta0)")
    d0 = linearisation_point(b, eps if eps is not None else 1.0, delta0)
    return _out(b - np.asarray(linearised_margin(s, pa, d0)))


def _scalar_bound(bound: object) -> float:
    """``bound`` as a finite float (field ``bound``)."""
    arr = _real_array("bound", bound)  # type: ignore[arg-type]
    if arr.ndim != 0:
        raise ValidationError("bound", f"expected a scalar, got shape {arr.shape}")
    return float(arr)


def tightened_bound_exact(direction: ArrayLike, bound: float, p: float, cov: ArrayLike) -> NDArray[np.float64] | float:
    """(6.14): ``bound - sqrt(b'Xb) sqrt((1-p)/p)``; see :func:`tightened_bound`."""
    return tightened_bound(direction, bound, p, cov, "exact")


def tightened_bound_linearised(direction: ArrayLike, bound: float, p: float, cov: ArrayLike, eps: float | None = None, *,
                               delta0: float | None = None) -> NDArray[np.float64] | float:
    """(6.15): ``(1 - eps/2) bound - (1-p)/(2 eps bound p) b'Xb`` (``bound`` where ``p = 1``)."""
    return tightened_bound(direction, bound, p, cov, "linearised", eps=eps, delta0=delta0)


def _stacked(constraints: StackedConstraints | Sequence[ChanceConstraint], on: str | None, dimension: int) -> StackedConstraints:
    if isinstance(constraints, StackedConstraints):
        if constraints.directions.shape[1] != dimension:
            raise ValidationError("cov", f"expected covariances of size {constraints.directions.shape[1]}, got {dimension}")
        return constraints
    if on is None:
        raise ValidationError("on", "needed ('state' or 'input') when a list of ChanceConstraint is given")
    return stack_constraints(constraints, on, dimension)  # type: ignore[arg-type]


def tightened_bounds(constraints: StackedConstraints | Sequence[ChanceConstraint], cov: ArrayLike,
                     method: Method = "exact", *, on: str | None = None, eps: ArrayLike | None = None,
                     delta0: ArrayLike | None = None) -> NDArray[np.float64]:
    """Tightened right-hand sides of many constraints at many time steps.

    Parameters
    ----------
    constraints : StackedConstraints or sequence of ChanceConstraint
        With a sequence, ``on`` selects the state or input constraints in it.
    cov : (..., d, d) array
        Covariances, e.g. ``Propagation.X`` (states) or ``Propagation.U`` (inputs).
    method : {"exact", "linearised", "mean"}
    eps, delta0 : float or (r,) array, optional
        Linearisation points (per constraint if arrays); ``p = 1`` constraints need neither.

    Returns
    -------
    (..., r) array
        ``out[..., j]`` is the right-hand side for constraint ``j``: ``b_j' mean <= out[..., j]``.
    """
    method = _method(method)
    C = _real_array("cov", cov)
    if C.ndim < 2:
        raise ValidationError("cov", f"expected (..., d, d) covariance(s), got shape {C.shape}")
    st = _stacked(constraints, on, C.shape[-1])
    r = len(st)
    lead = C.shape[:-2]
    if r == 0:
        return np.zeros(lead + (0,))
    s = directional_variance(st.directions, C)
    b, p = st.bounds, st.probabilities
    if method == "mean":
        return np.broadcast_to(b, lead + (r,)).copy()
    if method == "exact":
        return b - np.asarray(exact_margin(s, p))
    d0 = _delta0_for(st, eps, delta0)
    return b - np.asarray(linearised_margin(s, p, d0))


def _delta0_for(st: StackedConstraints, eps: ArrayLike | None, delta0: ArrayLike | None) -> NDArray[np.float64]:
    """Per-constraint linearisation points (1 where ``p = 1``: unused there)."""
    r = len(st)
    active = st.probabilities < 1.0
    d0 = np.ones(r)
    if not np.any(active):
        return d0
    if delta0 is not None:
        d = np.broadcast_to(_real_array("delta0", delta0), (r,))
        d0[active] = np.asarray(linearisation_point(st.bounds[active], 1.0, d[active]))
        return d0
    if eps is None:
        raise ValidationError("eps", "the linearised tightening (6.15) needs eps (or an explicit delta0)")
    e = np.broadcast_to(_real_array("eps", eps), (r,))
    try:
        d0[active] = np.asarray(linearisation_point(st.bounds[active], e[active]))
    except ValidationError as exc:
        if exc.field != "bound":
            raise
        j = [i for i in np.flatnonzero(active) if not e[i] * st.bounds[i] > 0.0][0]
        raise ValidationError("bound", f"constraint {st.names[j]!r}: {str(exc).split(': ', 1)[1]}") from exc
    return d0


# --------------------------------------------------------------------------------------------
# the affine form used by the SDP
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LinearisedTightening:
    """The constraints (6.15) as affine functions of the mean and covariance, for the SDP (P4).

    Constraint ``j`` reads

        directions[j] @ mean + cov_coefficients[j] * directions[j] @ cov @ directions[j] <= rhs[j]

    i.e. ``b'xbar + tr(cov_weights[j] X) <= rhs[j]``, linear in ``(xbar, X)`` (states) or in
    ``(ubar, U)`` (inputs; ``U >= K X K'`` from (6.25)). ``cov_coefficients >= 0``, so any
    covariance upper bound keeps the constraint conservative.

    Attributes
    ----------
    on : {"state", "input"}
    directions : (r, d) array
    cov_coefficients : (r,) array
        ``(1 - p)/(2 delta0 p)``; ``0`` where ``p = 1`` (Remark 1) or ``method="mean"``.
    rhs : (r,) array
        ``bound - delta0/2``; ``bound`` where ``p = 1`` or ``method="mean"``.
    delta0 : (r,) array
        Linearisation points (``nan`` where unused).
    names : tuple of str
    """

    on: str
    directions: NDArray[np.float64]
    cov_coefficients: NDArray[np.float64]
    rhs: NDArray[np.float64]
    delta0: NDArray[np.float64]
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.names)

    def cov_weights(self) -> NDArray[np.float64]:
        """``(r, d, d)``: ``cov_coefficients[j] * b_j b_j'``, so the covariance term is ``tr(W_j X)``."""
        D = self.directions
        return self.cov_coefficients[:, None, None] * np.einsum("rj,rk->rjk", D, D)

    def lhs(self, mean: ArrayLike, cov: ArrayLike) -> NDArray[np.float64]:
        """Left-hand sides for ``mean (..., d)`` and ``cov (..., d, d)``: ``(..., r)``."""
        M = _real_array("mean", mean)
        return M @ self.directions.T + self.cov_coefficients * directional_variance(self.directions, cov)

    def residuals(self, mean: ArrayLike, cov: ArrayLike) -> NDArray[np.float64]:
        """``lhs - rhs`` (``<= 0`` where satisfied)."""
        return self.lhs(mean, cov) - self.rhs


def linearised_tightening(constraints: StackedConstraints | Sequence[ChanceConstraint], *, on: str | None = None,
                          dimension: int | None = None, eps: ArrayLike | None = None,
                          delta0: ArrayLike | None = None, mean_only: bool = False) -> LinearisedTightening:
    """Affine data of (6.15) for a set of constraints (see :class:`LinearisedTightening`).

    Parameters
    ----------
    constraints : StackedConstraints or sequence of ChanceConstraint
        A sequence needs ``on`` and ``dimension``.
    eps, delta0 : float or (r,) array, optional
        As in :func:`tightened_bounds`.
    mean_only : bool
        Drop every variance term and keep ``rhs = bound`` (Algorithm 1 step 5, "(6.14) with
        delta = 0", exit code 3).
    """
    if isinstance(constraints, StackedConstraints):
        st = constraints
    else:
        if dimension is None:
            raise ValidationError("dimension", "needed when a list of ChanceConstraint is given")
        st = _stacked(constraints, on, dimension)
    r = len(st)
    if mean_only or r == 0:
        return LinearisedTightening(st.on, st.directions, np.zeros(r), np.array(st.bounds, dtype=float),
                                    np.full(r, np.nan), st.names)
    d0 = _delta0_for(st, eps, delta0)
    p = st.probabilities
    active = p < 1.0
    coef = np.where(active, (1.0 - p) / (2.0 * d0 * p), 0.0)
    rhs = np.where(active, st.bounds - d0 / 2.0, st.bounds)
    d0 = np.where(active, d0, np.nan)
    for a in (coef, rhs, d0):
        a.setflags(write=False)
    return LinearisedTightening(st.on, st.directions, coef, rhs, d0, st.names)


def constraint_residuals(constraints: StackedConstraints | Sequence[ChanceConstraint], mean: ArrayLike, cov: ArrayLike,
                         method: Method = "exact", *, on: str | None = None, eps: ArrayLike | None = None,
                         delta0: ArrayLike | None = None) -> NDArray[np.float64]:
    """``b_j' mean - tightened_bound_j`` for ``mean (..., d)`` and ``cov (..., d, d)``: ``(..., r)``, ``<= 0`` when met."""
    M = _real_array("mean", mean)
    C = _real_array("cov", cov)
    st = _stacked(constraints, on, C.shape[-1])
    return M @ st.directions.T - tightened_bounds(st, C, method, eps=eps, delta0=delta0)
