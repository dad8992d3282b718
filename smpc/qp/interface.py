"""The one interface of the QP solver backends: :class:`QPBackend`, its data and its solution.

Every backend solves the dense convex QP::

    minimise    0.5 z' H z + f' z
    subject to  l  <= A_ineq z <= u        (rows; +-inf where a side is absent)
                lb <=        z <= ub        (simple bounds; optional)

through ``backend.solve(H, f, A_ineq, l, u, warm_start=None, lb=None, ub=None)``
and returns a :class:`QPSolution`. A backend object is stateful: the first call
(or a call whose ``H``, ``A_ineq`` or pattern of infinite bounds differs from
the previous one) sets the solver up; later calls only update the vectors
``f, l, u, lb, ub`` (PIQP ``DenseSolver.update``, Clarabel ``update(q=, b=)``,
OSQP ``update(q=, l=, u=)``, DAQP ``Model.update``). ``H`` and ``A_ineq`` are
compared by identity first, then by value: do not modify them in place between
calls (pass read-only arrays, as :class:`~smpc.qp.condensed.CondensedQP` does).

Multipliers follow one sign convention for every backend, the KKT conditions
being::

    H z + f + A_ineq' y_ineq + y_bounds = 0,
    y > 0 only where the upper side is active, y < 0 only where the lower side is.

Status maps (raw solver status -> :class:`~smpc.controllers.SolverStatus`):
only a fully solved status maps to ``OPTIMAL``; infeasible (also "almost"
infeasible) -> ``INFEASIBLE``; iteration or time cap -> ``MAX_ITERATIONS``;
reduced accuracy ("almost solved", "solved inaccurate") -> ``INACCURATE``;
anything else (unbounded, numerical trouble, an exception inside the solver)
-> ``ERROR``. ``QPSolution.x`` is NaN for ``INFEASIBLE`` and ``ERROR``; it is
the solver's last iterate for ``INACCURATE`` and ``MAX_ITERATIONS``.

Tolerances
----------
The condensed MPC QP has a large linear term (for the arm's Comparison 2 the
objective is about -1.6e4 while the moves are of order 0.2 N m), so stopping
on a *relative* duality gap of 1e-8 / 1e-9 (the solvers' defaults) leaves
errors of 1e-5 to 1e-4 in the moves, and DAQP's default absolute primal
tolerance 1e-6 lets a 0.002 deflection bound be exceeded by 1e-6. The
defaults here are therefore tight (about 2-4 more interior-point iterations);
over 200 random arm states PIQP, Clarabel and DAQP then agree with an exact
active-set solution to about 1e-9 and OSQP (polished) to about 1e-7. Pass
looser settings for speed when that accuracy is not needed.
"""

from __future__ import annotations

import abc
import importlib
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.guard import all_finite, call_guarded

__all__ = ["BackendUnavailableError", "QPSolution", "QPBackend", "QPData", "RawResult"]


class BackendUnavailableError(ValidationError, ImportError):
    """The requested QP backend is registered but its package is not installed."""


@dataclass(frozen=True, eq=False)
class QPSolution:
    """Result of one QP solve.

    Attributes
    ----------
    x : (n,) array
        Minimiser; NaN when the status is ``INFEASIBLE`` or ``ERROR``.
    status : SolverStatus
        Mapped status (module docstring).
    iterations : int
        Solver iterations (``-1`` when unknown).
    solve_time_s : float
        Wall-clock time of the call [s], setup or update included.
    objective : float
        ``0.5 x'Hx + f'x`` evaluated here (the same for every backend); NaN without ``x``.
    y_ineq : (k,) array
        Multipliers of ``l <= A_ineq x <= u`` (sign convention in the module docstring).
    y_bounds : (n,) array
        Multipliers of ``lb <= x <= ub``.
    backend : str
        Backend name.
    raw_status : str
        The solver's own status.
    setup : bool
        True when this call set the solver up (first call or changed ``H``/``A_ineq``).
    """

    x: NDArray[np.float64]
    status: SolverStatus
    iterations: int
    solve_time_s: float
    objective: float
    y_ineq: NDArray[np.float64]
    y_bounds: NDArray[np.float64]
    backend: str
    raw_status: str
    setup: bool = False


@dataclass(frozen=True, eq=False)
class RawResult:
    """What a concrete backend's ``_solve`` hands back to :meth:`QPBackend.solve`.

    Attributes
    ----------
    x : (n,) array or None
        The solver's primal answer.
    y_ineq, y_bounds : arrays or None
        Multipliers in the common sign convention (None: zeros).
    raw_status : Any
        The solver's status; its name (``str``) is looked up in ``STATUS_MAP``.
    iterations : int
    """

    x: NDArray[np.float64] | None
    y_ineq: NDArray[np.float64] | None
    y_bounds: NDArray[np.float64] | None
    raw_status: Any
    iterations: int


@dataclass(frozen=True, eq=False)
class QPData:
    """One validated QP as a backend's ``_setup`` / ``_update`` / ``_solve`` see it (``+-inf`` where no bound)."""

    H: NDArray[np.float64]
    f: NDArray[np.float64]
    A: NDArray[np.float64]
    l: NDArray[np.float64]
    u: NDArray[np.float64]
    lb: NDArray[np.float64]
    ub: NDArray[np.float64]
    has_bounds: bool = field(default=False)


def _vec(name: str, value: ArrayLike | None, length: int, fill: float) -> NDArray[np.float64]:
    if value is None:
        return np.full(length, fill)
    v = np.asarray(value, dtype=float).reshape(-1) if np.ndim(value) else np.full(length, float(np.asarray(value)))
    if v.shape != (length,):
        raise ValidationError(name, f"expected length {length}, got shape {np.shape(value)}")
    if np.any(np.isnan(v)):
        raise ValidationError(name, "entries must not be NaN")
    return v


class QPBackend(abc.ABC):
    """A QP solver set up once and then updated; subclasses wrap one solver package.

    Parameters
    ----------
    **settings
        Options in the solver's own names, applied at every setup (they
        override this backend's defaults, listed in ``DEFAULTS``).

    Attributes
    ----------
    setup_count : int
        How many times the underlying solver has been (re)built.

    Notes
    -----
    A new backend sets the class attributes ``name`` (registry key),
    ``module`` (package imported by :meth:`is_available`), ``install_hint``,
    ``DEFAULTS`` and ``STATUS_MAP`` (raw status name -> :class:`SolverStatus`),
    implements ``_setup(d)``, ``_update(d)`` (vectors only) and
    ``_solve(d, warm_start) -> RawResult`` on a :class:`QPData` ``d``, and is
    added with :func:`register_backend`. Validation, the setup-or-update
    decision, timing, the objective and NaN-filling are done here.
    """

    name: ClassVar[str] = ""
    module: ClassVar[str] = ""
    install_hint: ClassVar[str] = ""
    DEFAULTS: ClassVar[dict[str, Any]] = {}
    STATUS_MAP: ClassVar[dict[str, SolverStatus]] = {}
    _available: ClassVar[bool | None] = None
    # the solver package's object, built by _setup and None after _drop; Any: the packages ship no types
    _solver: Any

    def __init__(self, **settings: Any) -> None:
        self.settings: dict[str, Any] = {**self.DEFAULTS, **settings}
        self.setup_count = 0
        self._H: NDArray[np.float64] | None = None
        self._A: NDArray[np.float64] | None = None
        self._pattern: tuple[bytes, ...] | None = None

    # --- registry support ----------------------------------------------------------
    @classmethod
    def is_available(cls) -> bool:
        """True when the solver package imports."""
        if cls._available is None:
            try:
                importlib.import_module(cls.module)
                cls._available = True
            except ImportError:
                cls._available = False
        return bool(cls._available)

    @classmethod
    def map_status(cls, raw: Any) -> SolverStatus:
        """Map the solver's raw status (its name as a string) to :class:`SolverStatus`; unknown -> ``ERROR``."""
        return cls.STATUS_MAP.get(cls._status_key(raw), SolverStatus.ERROR)

    @staticmethod
    def _status_key(raw: Any) -> str:
        return str(getattr(raw, "name", raw))

    def reset(self) -> None:
        """Drop the solver object: the next :meth:`solve` sets it up again (no warm start survives)."""
        self._H = self._A = None
        self._pattern = None
        self._drop()

    # --- the interface ---------------------------------------------------------------
    def solve(self, H: ArrayLike, f: ArrayLike, A_ineq: ArrayLike | None = None, l: ArrayLike | None = None,
              u: ArrayLike | None = None, warm_start: ArrayLike | None = None, *, lb: ArrayLike | None = None,
              ub: ArrayLike | None = None) -> QPSolution:
        """Solve ``min 0.5 z'Hz + f'z`` s.t. ``l <= A_ineq z <= u``, ``lb <= z <= ub``.

        Parameters
        ----------
        H : (n, n) array
            Symmetric positive (semi)definite Hessian.
        f : (n,) array
            Linear term.
        A_ineq : (k, n) array, optional
            Constraint rows (none when omitted).
        l, u : (k,) arrays, optional
            Row bounds; ``-inf`` / ``+inf`` when omitted or where absent.
        warm_start : (n,) array, optional
            Primal guess; used by backends that can (OSQP), ignored otherwise.
        lb, ub : (n,) arrays, optional
            Simple bounds on ``z`` (``+-inf`` where none).

        Returns
        -------
        QPSolution
        """
        t0 = time.perf_counter()
        d = self._check(H, f, A_ineq, l, u, lb, ub)
        n, k = d.H.shape[0], d.A.shape[0]
        if np.any(d.l > d.u) or np.any(d.lb > d.ub):
            return self._result(d, None, np.zeros(k), np.zeros(n), "bounds crossed (l > u or lb > ub)",
                                SolverStatus.INFEASIBLE, 0, t0, False)
        pattern = tuple(np.isfinite(v).tobytes() for v in (d.l, d.u, d.lb, d.ub))
        need_setup = not (self._same(self._H, d.H) and self._same(self._A, d.A) and pattern == self._pattern)
        ws = None if warm_start is None else _vec("warm_start", warm_start, n, 0.0)

        def run() -> RawResult | ValidationError:
            try:
                if need_setup:
                    self._drop()
                    self._setup(d)
                    self.setup_count += 1
                    self._H, self._A, self._pattern = d.H, d.A, pattern
                else:
                    self._update(d)
                return self._solve(d, ws)
            except ValidationError as exc:  # our own checks (settings names): raised to the caller below
                return exc

        call = call_guarded(run)  # any failure inside the solver (a Rust panic too) is a status
        if call.ok and isinstance(call.value, ValidationError):
            self.reset()
            raise call.value
        if not call.ok:
            self.reset()
            return self._result(d, None, np.zeros(k), np.zeros(n), f"exception: {call.error}", SolverStatus.ERROR, -1,
                                t0, need_setup)
        raw = call.value
        # a call that succeeded returned run()'s value, and a ValidationError was raised above
        assert isinstance(raw, RawResult), f"run() returned {type(raw).__name__}"
        status = self.map_status(raw.raw_status)
        if status in (SolverStatus.OPTIMAL, SolverStatus.INACCURATE) and not all_finite(raw.x):
            return self._result(d, None, np.zeros(k), np.zeros(n), f"non-finite answer ({self._status_key(raw.raw_status)})",
                                SolverStatus.ERROR, raw.iterations, t0, need_setup)
        y_i = np.zeros(k) if raw.y_ineq is None else raw.y_ineq
        y_b = np.zeros(n) if raw.y_bounds is None else raw.y_bounds
        return self._result(d, raw.x, y_i, y_b, self._status_key(raw.raw_status), status, raw.iterations, t0, need_setup)

    # --- helpers ------------------------------------------------------------------------
    @staticmethod
    def _same(old: NDArray[np.float64] | None, new: NDArray[np.float64]) -> bool:
        return old is not None and (old is new or (old.shape == new.shape and np.array_equal(old, new)))

    def _check(self, H: ArrayLike, f: ArrayLike, A: ArrayLike | None, l: ArrayLike | None, u: ArrayLike | None,
               lb: ArrayLike | None, ub: ArrayLike | None) -> QPData:
        Hm = np.asarray(H, dtype=float)
        checked_H = Hm is self._H   # the very array of the last setup: already validated
        if not checked_H:
            if Hm.ndim != 2 or Hm.shape[0] != Hm.shape[1]:
                raise ValidationError("H", f"expected a square matrix, got shape {Hm.shape}")
            if not np.all(np.isfinite(Hm)):
                raise ValidationError("H", "entries must be finite")
        n = Hm.shape[0]
        fv = _vec("f", f, n, 0.0)
        if not np.all(np.isfinite(fv)):
            raise ValidationError("f", "entries must be finite")
        if A is None:
            Am = self._A if (self._A is not None and self._A.shape == (0, n)) else np.zeros((0, n))
        else:
            Am = np.asarray(A, dtype=float)
        if not (checked_H and Am is self._A):
            if Am.ndim != 2 or Am.shape[1] != n:
                raise ValidationError("A_ineq", f"expected shape (k, {n}), got {Am.shape}")
            if not np.all(np.isfinite(Am)):
                raise ValidationError("A_ineq", "entries must be finite")
        k = Am.shape[0]
        lv = _vec("l", l, k, -np.inf)
        uv = _vec("u", u, k, np.inf)
        lbv = _vec("lb", lb, n, -np.inf)
        ubv = _vec("ub", ub, n, np.inf)
        for nm, v, bad in (("l", lv, np.inf), ("u", uv, -np.inf), ("lb", lbv, np.inf), ("ub", ubv, -np.inf)):
            if np.any(v == bad):
                raise ValidationError(nm, f"entries must not be {bad}")
        has_bounds = bool(np.any(np.isfinite(lbv)) or np.any(np.isfinite(ubv)))
        return QPData(Hm, fv, Am, lv, uv, lbv, ubv, has_bounds)

    def _result(self, d: QPData, x: NDArray[np.float64] | None, y_i: NDArray[np.float64], y_b: NDArray[np.float64],
                raw_status: str, status: SolverStatus, iterations: int, t0: float, setup: bool) -> QPSolution:
        n = d.H.shape[0]
        if x is None or status in (SolverStatus.INFEASIBLE, SolverStatus.ERROR):
            xv = np.full(n, np.nan)
            obj = float("nan")
        else:
            xv = np.array(x, dtype=float).reshape(n)
            obj = float(0.5 * xv @ d.H @ xv + d.f @ xv)
        for a in (xv, y_i, y_b):
            a.setflags(write=False)
        return QPSolution(xv, status, int(iterations), time.perf_counter() - t0, obj, np.asarray(y_i, dtype=float),
                          np.asarray(y_b, dtype=float), self.name, raw_status, setup)

    def _apply_settings(self, target: Any) -> None:
        """Set ``self.settings`` as attributes of the solver's settings object, refusing unknown names."""
        for key, value in self.settings.items():
            if not hasattr(target, key):
                raise ValidationError("solver_options", f"{self.name} has no setting {key!r}")
            setattr(target, key, value)

    # --- what each backend implements -------------------------------------------------
    @abc.abstractmethod
    def _setup(self, d: QPData) -> None:
        """Build the solver for ``d`` (all data)."""

    @abc.abstractmethod
    def _update(self, d: QPData) -> None:
        """Update ``f`` and the bound vectors only (same ``H``, ``A_ineq`` and infinity pattern)."""

    @abc.abstractmethod
    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        """Run the solver."""

    def _drop(self) -> None:
        """Forget the solver object."""
        self._solver = None
