"""Chance constraints on states and inputs, thesis (6.2), and the terminal constraint (6.4).

Meaning
-------
A :class:`ChanceConstraint` is always **one-sided** and reads, as in (6.2) and (6.11),

    P( direction' v  >=  bound )  <=  probability,        v = x(k + j) or u(k + j)

so ``direction`` is the thesis's ``b_r`` (states) or ``c_s`` (inputs), ``bound`` its
``x_r^max`` / ``u_s^max`` and ``probability`` its ``p_x(r)`` / ``p_u(s)``. A lower limit
``P(d'v <= lo) <= p`` is stored as ``P((-d)'v >= -lo) <= p`` (:meth:`ChanceConstraint.lower`),
so the thesis's ``P(chi1 <= -pi) <= 0.6`` becomes ``direction = -e1, bound = pi``.

``probability = 1`` is allowed and is *not* "no constraint": by Remark 1 of the thesis the
deterministic counterpart is then the mean constraint ``d'vbar <= bound`` (Cantelli's margin
``sqrt((1-p)/p)`` vanishes), which is what step 5 of Algorithm 1 uses.

Two-sided limits
----------------
``|v_i| <= a`` (or ``lo <= v_i <= hi``) is represented by two one-sided constraints. By default
(:meth:`ChanceConstraint.box` with ``split=False``) **each side gets the full probability p**,
exactly as the thesis lists its example (section 6.6: ``P(chi2 >= 0.0021) <= 0.6`` and
``P(chi2 <= -0.0021) <= 0.6``). The two-sided event then only has the union bound
``P(|v_i| >= a) <= 2 p`` (vacuous for p >= 0.5). ``split=True`` gives each side ``p / 2`` instead,
which guarantees ``P(v_i outside [lo, hi]) <= p`` by Boole's inequality at the price of larger
margins. The first is the thesis's choice and the default; the second is the conservative one.

Horizon steps
-------------
(6.2) imposes state constraints for ``j > 0`` and input constraints for ``j >= 0``; over a horizon
``N`` that is ``i = 1..N`` for states and ``i = 0..N-1`` for inputs (the section 6.6 example's
``i = t+1..t+N`` and ``i = t..t+N-1``): :meth:`ChanceConstraint.steps`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.validation import as_matrix, positive_int, real_scalar

__all__ = [
    "Target",
    "ChanceConstraint",
    "StackedConstraints",
    "stack_constraints",
    "check_constraints",
    "TerminalConstraint",
]

Target = Literal["state", "input"]
_TARGETS = ("state", "input")


def _direction(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """A finite, nonzero 1-D direction vector (read-only)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a real vector, got {type(value).__name__}") from exc
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1:
        raise ValidationError(name, f"expected a 1-D vector, got an array of shape {arr.shape}")
    if arr.size == 0:
        raise ValidationError(name, "expected a nonempty vector")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, "all entries must be finite (found NaN or inf)")
    if not np.any(arr != 0.0):
        raise ValidationError(name, "must be nonzero (a zero direction constrains nothing: 0 >= bound is deterministic)")
    arr.setflags(write=False)
    return arr


def _probability(name: str, value: object) -> float:
    p = real_scalar(name, value)
    if not 0.0 < p <= 1.0:
        raise ValidationError(name, f"must satisfy 0 < p <= 1 (p = 1 means a mean-only constraint, Remark 1), got {p}")
    return p


def _target(name: str, value: object) -> Target:
    if value not in _TARGETS:
        raise ValidationError(name, f"expected 'state' or 'input', got {value!r}")
    return cast(Target, value)  # one of _TARGETS, checked above


def _fmt(x: float) -> str:
    return f"{x:.6g}"


@dataclass(frozen=True, eq=False, init=False)
class ChanceConstraint:
    """One-sided chance constraint ``P(direction' v >= bound) <= probability``, thesis (6.2)/(6.11).

    Parameters
    ----------
    direction : (d,) array
        ``b`` (``on="state"``, ``d = n``) or ``c`` (``on="input"``, ``d = m``); nonzero, finite.
        A ``(1, d)`` or ``(d, 1)`` array is flattened.
    bound : float
        ``x^max`` or ``u^max``; finite, any sign. (The linearised tightening (6.15) needs
        ``bound > 0`` unless an explicit linearisation point is given, see
        :mod:`smpc.tightening`.)
    probability : float
        Admitted violation probability ``p`` in ``(0, 1]``; ``p = 1`` means the mean-only
        constraint ``direction' vbar <= bound`` (Remark 1).
    on : {"state", "input"}
        Whether ``v`` is the state ``x(k + j)`` (``j >= 1``) or the input ``u(k + j)`` (``j >= 0``).
    name : str, optional
        Label used in reports (which constraints Algorithm 1 relaxed); generated when omitted.
    two_sided : bool
        Informational: ``True`` when this constraint is one half of a two-sided pair made by
        :meth:`box`. It does not change the meaning (each half is an ordinary one-sided
        constraint) but lets reports group the halves.

    Raises
    ------
    ValidationError
        Naming ``direction``, ``bound``, ``probability``, ``on``, ``name`` or ``two_sided``.
    """

    # the attributes as construction leaves them: the direction a read-only float vector, the name
    # generated when none is given
    direction: NDArray[np.float64]
    bound: float
    probability: float
    on: Target
    name: str
    two_sided: bool

    def __init__(self, direction: ArrayLike, bound: float, probability: float, on: Target = "state",
                 name: str | None = None, two_sided: bool = False) -> None:
        d = _direction("direction", direction)
        b = real_scalar("bound", bound)
        p = _probability("probability", probability)
        target = _target("on", on)
        if name is not None and not isinstance(name, str):
            raise ValidationError("name", f"expected a string or None, got {name!r}")
        if not isinstance(two_sided, (bool, np.bool_)):
            raise ValidationError("two_sided", f"expected a bool, got {two_sided!r}")
        set_ = object.__setattr__
        set_(self, "direction", d)
        set_(self, "bound", b)
        set_(self, "probability", p)
        set_(self, "on", target)
        set_(self, "name", name if name else self._default_name(d, b, target))
        set_(self, "two_sided", bool(two_sided))

    # --- constructors -------------------------------------------------------------------------
    @classmethod
    def upper(cls, direction: ArrayLike, bound: float, probability: float, *, on: Target = "state",
              name: str | None = None) -> "ChanceConstraint":
        """``P(direction' v >= bound) <= probability``: keep ``direction' v`` below ``bound``."""
        return cls(direction, bound, probability, on, name)

    @classmethod
    def lower(cls, direction: ArrayLike, bound: float, probability: float, *, on: Target = "state",
              name: str | None = None) -> "ChanceConstraint":
        """``P(direction' v <= bound) <= probability``, stored as ``P((-direction)' v >= -bound) <= p``."""
        d = _direction("direction", direction)
        b = real_scalar("bound", bound)
        return cls(0.0 - d, 0.0 - b, probability, on, name)  # 0.0 - x: no -0.0 entries

    @classmethod
    def box(cls, index: int, lo: float | None, hi: float | None, probability: float, *, size: int,
            on: Target = "state", split: bool = False, name: str | None = None) -> list["ChanceConstraint"]:
        """One-sided constraints for ``lo <= v[index] <= hi`` (either side may be ``None`` or infinite).

        Parameters
        ----------
        index : int
            Component of ``v`` (``0 <= index < size``).
        lo, hi : float or None
            Limits; ``None`` or ``-inf`` / ``+inf`` drops that side. When both are given,
            ``lo < hi`` is required.
        probability : float
            ``p`` in ``(0, 1]``.
        size : int
            Dimension of ``v`` (``n`` for states, ``m`` for inputs).
        on : {"state", "input"}
        split : bool
            ``False`` (the thesis's choice, section 6.6): each side gets ``p``, so only
            ``P(outside) <= 2p`` is implied. ``True``: each side gets ``p / 2`` when both sides
            are present, so ``P(outside) <= p`` (Boole).
        name : str, optional
            Prefix of the generated names (``"<name> upper"``, ``"<name> lower"``).

        Returns
        -------
        list of ChanceConstraint
            ``[upper, lower]`` (those present), each with ``two_sided=True`` when both are.
        """
        size = positive_int("size", size)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= int(index) < size:
            raise ValidationError("index", f"expected an integer in [0, {size}), got {index!r}")
        index = int(index)
        p = _probability("probability", probability)
        on = _target("on", on)
        if not isinstance(split, (bool, np.bool_)):
            raise ValidationError("split", f"expected a bool, got {split!r}")
        lo_v = None if lo is None else real_scalar("lo", lo, allow_inf=True)
        hi_v = None if hi is None else real_scalar("hi", hi, allow_inf=True)
        if lo_v is not None and lo_v == math.inf:
            raise ValidationError("lo", "must not be +inf")
        if hi_v is not None and hi_v == -math.inf:
            raise ValidationError("hi", "must not be -inf")
        lo_f = lo_v if lo_v is not None and math.isfinite(lo_v) else None  # the finite limits (None: no side)
        hi_f = hi_v if hi_v is not None and math.isfinite(hi_v) else None
        if lo_f is None and hi_f is None:
            raise ValidationError("hi", "at least one finite limit (lo or hi) is needed")
        if lo_f is not None and hi_f is not None and not lo_f < hi_f:
            raise ValidationError("lo", f"must be < hi, got lo = {lo_v}, hi = {hi_v}")
        both = lo_f is not None and hi_f is not None
        p_side = p / 2.0 if (split and both) else p
        e = np.zeros(size)
        e[index] = 1.0
        sym = "x" if on == "state" else "u"
        out: list[ChanceConstraint] = []
        if hi_f is not None:
            nm = f"{name} upper" if name else f"{sym}[{index}] <= {_fmt(hi_f)}"
            out.append(cls(e, hi_f, p_side, on, nm, both))
        if lo_f is not None:
            nm = f"{name} lower" if name else f"{sym}[{index}] >= {_fmt(lo_f)}"
            out.append(cls(0.0 - e, 0.0 - lo_f, p_side, on, nm, both))
        return out

    # --- queries ------------------------------------------------------------------------------
    @property
    def dimension(self) -> int:
        """Length of :attr:`direction`."""
        return int(self.direction.shape[0])

    @property
    def mean_only(self) -> bool:
        """``True`` when ``probability == 1`` (Remark 1: the constraint acts on the mean only)."""
        return self.probability == 1.0

    def check(self, n_states: int, n_inputs: int) -> "ChanceConstraint":
        """Check :attr:`direction` against the system's dimensions; returns ``self``.

        Raises
        ------
        ValidationError
            Field ``direction`` (with the constraint's name) when its length is not ``n_states``
            (``on="state"``) or ``n_inputs`` (``on="input"``).
        """
        n_states = positive_int("n_states", n_states)
        n_inputs = positive_int("n_inputs", n_inputs)
        want = n_states if self.on == "state" else n_inputs
        if self.dimension != want:
            what = "states" if self.on == "state" else "inputs"
            raise ValidationError("direction", f"constraint {self.name!r} on the {self.on} has {self.dimension} "
                                               f"entries, expected {want} (the number of {what})")
        return self

    def with_probability(self, probability: float) -> "ChanceConstraint":
        """Copy with another ``p`` (Algorithm 1, step 3: ``p <- min(1, mu p)``)."""
        return ChanceConstraint(self.direction, self.bound, probability, self.on, self.name, self.two_sided)

    def steps(self, N: int) -> range:
        """Prediction steps on which (6.2) imposes this constraint: ``1..N`` (state), ``0..N-1`` (input)."""
        N = positive_int("N", N)
        return range(1, N + 1) if self.on == "state" else range(0, N)

    def value(self, v: ArrayLike) -> NDArray[np.float64]:
        """``direction' v`` for ``v`` of shape ``(..., d)``."""
        arr = np.asarray(v, dtype=float)
        if arr.shape[-1:] != (self.dimension,):
            raise ValidationError("v", f"expected last dimension {self.dimension}, got shape {arr.shape}")
        return arr @ self.direction

    def violated(self, v: ArrayLike) -> NDArray[np.bool_]:
        """The event of (6.2), ``direction' v >= bound``, for samples ``v`` of shape ``(..., d)``."""
        return self.value(v) >= self.bound

    # --- identity -----------------------------------------------------------------------------
    def _key(self) -> tuple:
        return (tuple(self.direction.tolist()), self.bound, self.probability, self.on, self.name, self.two_sided)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ChanceConstraint):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    @staticmethod
    def _default_name(d: NDArray, bound: float, on: Target) -> str:
        sym = "x" if on == "state" else "u"
        nz = np.flatnonzero(d)
        if nz.size == 1:
            i = int(nz[0])
            c = float(d[i])
            if c == 1.0:
                return f"{sym}[{i}] <= {_fmt(bound)}"
            if c == -1.0:
                return f"{sym}[{i}] >= {_fmt(-bound)}"
            return f"{_fmt(c)} {sym}[{i}] <= {_fmt(bound)}"
        return f"{'b' if on == 'state' else 'c'}'{sym} <= {_fmt(bound)}"


@dataclass(frozen=True, eq=False)
class StackedConstraints:
    """The constraints on one target as arrays, for vectorised tightening and for the SDP.

    Attributes
    ----------
    on : {"state", "input"}
    directions : (r, d) array
        Row ``j`` is constraint ``j``'s direction.
    bounds : (r,) array
    probabilities : (r,) array
    names : tuple of str
    indices : tuple of int
        Positions of these constraints in the list given to :func:`stack_constraints`.
    """

    on: Target
    directions: NDArray[np.float64]
    bounds: NDArray[np.float64]
    probabilities: NDArray[np.float64]
    names: tuple[str, ...]
    indices: tuple[int, ...]

    def __len__(self) -> int:
        return len(self.names)


def _ro(a: ArrayLike) -> NDArray[np.float64]:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def stack_constraints(constraints: Sequence[ChanceConstraint], on: Target, dimension: int) -> StackedConstraints:
    """Collect the constraints of ``constraints`` acting on ``on`` into arrays.

    Parameters
    ----------
    constraints : sequence of ChanceConstraint
    on : {"state", "input"}
    dimension : int
        ``n`` or ``m``; every selected direction must have this length (checked, field
        ``constraints[i].direction``). An empty selection gives ``(0, dimension)`` arrays.
    """
    on = _target("on", on)
    dimension = positive_int("dimension", dimension)
    rows, bounds, probs, names, idx = [], [], [], [], []
    for i, c in enumerate(constraints):
        if not isinstance(c, ChanceConstraint):
            raise ValidationError(f"constraints[{i}]", f"expected a ChanceConstraint, got {type(c).__name__}")
        if c.on != on:
            continue
        if c.dimension != dimension:
            raise ValidationError(f"constraints[{i}].direction",
                                  f"constraint {c.name!r} has {c.dimension} entries, expected {dimension}")
        rows.append(c.direction)
        bounds.append(c.bound)
        probs.append(c.probability)
        names.append(c.name)
        idx.append(i)
    D = np.array(rows, dtype=float).reshape(len(rows), dimension)
    return StackedConstraints(on, _ro(D), _ro(bounds), _ro(probs), tuple(names), tuple(idx))


def input_box(su: StackedConstraints, m: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Box ``lo <= u <= hi`` implied by the input constraints acting on one input each
    (others are ignored; ``-inf``/``inf`` where there is no bound)."""
    lo, hi = np.full(m, -np.inf), np.full(m, np.inf)
    for c, b in zip(su.directions, su.bounds):
        nz = np.flatnonzero(c)
        if nz.size == 1:
            j = int(nz[0])
            if c[j] > 0:
                hi[j] = min(hi[j], b / c[j])
            else:
                lo[j] = max(lo[j], b / c[j])
    return lo, hi


def check_constraints(constraints: Sequence[ChanceConstraint], n_states: int, n_inputs: int) -> tuple[ChanceConstraint, ...]:
    """Check every constraint's dimension (errors name ``constraints[i].direction``); returns a tuple."""
    out = []
    for i, c in enumerate(constraints):
        if not isinstance(c, ChanceConstraint):
            raise ValidationError(f"constraints[{i}]", f"expected a ChanceConstraint, got {type(c).__name__}")
        try:
            c.check(n_states, n_inputs)
        except ValidationError as exc:
            raise ValidationError(f"constraints[{i}].{exc.field}", str(exc).split(": ", 1)[1]) from exc
        out.append(c)
    return tuple(out)


@dataclass(frozen=True, eq=False)
class TerminalConstraint:
    """The terminal chance constraint (6.4), ``P(x(t+N) not in Xf) <= p_xf``, with ``Xf = {x : H x <= h}``.

    This only holds the data; the set itself (the maximal positively invariant set of (6.17))
    is computed elsewhere. Its deterministic counterpart is obtained face by face through
    :meth:`as_chance_constraints`.

    Parameters
    ----------
    H : (r, n) array
        Face normals of ``Xf`` (no zero row).
    h : (r,) array
        Offsets; ``h >= 0`` is not required here, but ``Xf`` must contain the origin in the thesis
        (checked by :meth:`contains_origin`).
    probability : float
        ``p_xf`` in ``(0, 1]``.

    Raises
    ------
    ValidationError
        Naming ``H``, ``h`` or ``probability``.
    """

    H: NDArray[np.float64]
    h: NDArray[np.float64]
    probability: float

    def __post_init__(self) -> None:
        H = as_matrix("H", self.H)
        if H.shape[0] == 0:
            raise ValidationError("H", "the terminal set needs at least one face")
        if np.any(np.all(H == 0.0, axis=1)):
            raise ValidationError("H", "has a zero row (a face with no normal)")
        h = np.array(self.h, dtype=float).reshape(-1)
        if h.shape != (H.shape[0],):
            raise ValidationError("h", f"expected {H.shape[0]} entries (one per row of H), got shape {np.shape(self.h)}")
        if not np.all(np.isfinite(h)):
            raise ValidationError("h", "all entries must be finite")
        h.setflags(write=False)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "probability", _probability("probability", self.probability))

    @property
    def n_faces(self) -> int:
        return int(self.H.shape[0])

    def contains_origin(self) -> bool:
        """``0 in Xf`` (``h >= 0``), as the thesis requires of ``Xf``."""
        return bool(np.all(self.h >= 0.0))

    def as_chance_constraints(self, allocation: Literal["bonferroni", "per_face"] = "bonferroni") -> list[ChanceConstraint]:
        """One-sided state constraints on ``x(t+N)`` that imply (6.4).

        ``"bonferroni"`` (default, conservative): each face ``j`` gets ``p_xf / r``; then
        ``P(x notin Xf) = P(U_j {H_j x > h_j}) <= sum_j P(H_j x >= h_j) <= p_xf`` (Boole).
        ``"per_face"``: each face gets ``p_xf``, which mirrors the thesis's per-side treatment
        of two-sided limits but implies only ``P(x notin Xf) <= r p_xf``.
        With ``p_xf = 1`` every face gets ``p = 1`` under either allocation: (6.4) is then vacuous
        and, as in Remark 1, the constraint is kept on the mean (``xbar(t+N) in Xf``).
        """
        if allocation not in ("bonferroni", "per_face"):
            raise ValidationError("allocation", f"expected 'bonferroni' or 'per_face', got {allocation!r}")
        if self.probability == 1.0 or allocation == "per_face":
            p = self.probability
        else:
            p = self.probability / self.n_faces
        return [ChanceConstraint(self.H[j], float(self.h[j]), p, "state", f"Xf face {j}")
                for j in range(self.n_faces)]
