"""QP solver backends behind one interface, and their registry.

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

Backends
--------
``"piqp"`` (default)
    PIQP dense interface (``piqp.DenseSolver``, proximal interior point);
    ``warm_start`` is ignored (interior-point method).
``"clarabel"``
    Clarabel's Python API (``clarabel.DefaultSolver``), presolve disabled so
    that data updates are allowed; ``warm_start`` ignored.
``"osqp"``
    OSQP (ADMM) with polishing; uses ``warm_start`` (primal only). Its
    solve runs with Python's ``sys.stdout`` redirected unless ``verbose``
    (OSQP 1.x prints a polishing notice otherwise), so it is not thread-safe.
``"daqp"``
    DAQP (dual active set, ``daqp.Model``), only when ``pip install daqp``
    was done; ``warm_start`` ignored (DAQP keeps its own working set).

``settings`` passed to :func:`get_backend` are the solver's own option names
(``eps_abs`` for PIQP, ``tol_gap_abs`` for Clarabel, ...).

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
import contextlib
import importlib
import io
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.guard import all_finite, call_guarded

__all__ = [
    "DEFAULT_BACKEND",
    "BackendUnavailableError",
    "QPSolution",
    "QPBackend",
    "QPData",
    "RawResult",
    "PIQPBackend",
    "ClarabelBackend",
    "OSQPBackend",
    "DAQPBackend",
    "register_backend",
    "known_backends",
    "available_backends",
    "get_backend",
]

DEFAULT_BACKEND = "piqp"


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
                raise ValidationError("solver_settings", f"{self.name} has no setting {key!r}")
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


_REGISTRY: dict[str, type[QPBackend]] = {}


def register_backend(cls: type[QPBackend]) -> type[QPBackend]:
    """Class decorator adding a :class:`QPBackend` subclass to the registry under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, QPBackend)) or not cls.name:
        raise ValidationError("cls", "expected a QPBackend subclass with a non-empty name")
    _REGISTRY[cls.name] = cls
    return cls


def known_backends() -> tuple[str, ...]:
    """Names of every registered backend, installed or not."""
    return tuple(_REGISTRY)


def available_backends() -> tuple[str, ...]:
    """Names of the registered backends whose package imports (the default first)."""
    names = [n for n, c in _REGISTRY.items() if c.is_available()]
    return tuple(sorted(names, key=lambda n: n != DEFAULT_BACKEND))


def get_backend(name: str = DEFAULT_BACKEND, **settings: Any) -> QPBackend:
    """A fresh backend object.

    Parameters
    ----------
    name : str
        One of :func:`known_backends` (``"piqp"``, ``"clarabel"``, ``"osqp"``, ``"daqp"``).
    **settings
        Solver options in the solver's own names.

    Raises
    ------
    ValidationError
        ``field == "solver"``: unknown name (the message lists the known ones).
    BackendUnavailableError
        ``field == "solver"``: known but not installed (the message says how to install it).
    """
    if not isinstance(name, str) or name.lower() not in _REGISTRY:
        raise ValidationError("solver", f"unknown QP backend {name!r}; choose one of {sorted(_REGISTRY)} "
                                        f"(installed: {list(available_backends())})")
    cls = _REGISTRY[name.lower()]
    if not cls.is_available():
        raise BackendUnavailableError("solver", f"QP backend {cls.name!r} is not installed ({cls.install_hint}); "
                                                f"installed: {list(available_backends())}")
    return cls(**settings)


# ======================================================================================
@register_backend
class PIQPBackend(QPBackend):
    """PIQP's dense solver ``piqp.DenseSolver``: ``setup(P, c, A, b, G, h_l, h_u, x_l, x_u)`` once, then ``update``.

    Default settings (tighter than PIQP's own ``eps_abs = 1e-8``, ``eps_rel = 1e-9``,
    see "Tolerances" in the module docstring): ``eps_abs = eps_rel = 1e-12``,
    ``eps_duality_gap_abs = 1e-12``, ``eps_duality_gap_rel = 1e-14``,
    ``eps_primal_inf = 1e-6`` (PIQP's 1e-4 missed one infeasible Comparison 2
    QP in 3000, running into ``max_iter`` instead; 1e-6 classified all 3000 as
    DAQP and Clarabel did, at about 9 instead of 4 iterations per infeasible
    QP), ``verbose = False``.
    """

    name = "piqp"
    module = "piqp"
    install_hint = "pip install piqp"
    DEFAULTS = {"verbose": False, "eps_abs": 1e-12, "eps_rel": 1e-12, "eps_duality_gap_abs": 1e-12,
                "eps_duality_gap_rel": 1e-14, "eps_primal_inf": 1e-6}
    STATUS_MAP = {
        "PIQP_SOLVED": SolverStatus.OPTIMAL,
        "PIQP_PRIMAL_INFEASIBLE": SolverStatus.INFEASIBLE,
        "PIQP_MAX_ITER_REACHED": SolverStatus.MAX_ITERATIONS,
        "PIQP_DUAL_INFEASIBLE": SolverStatus.ERROR,    # unbounded: impossible with H > 0
        "PIQP_NUMERICS": SolverStatus.ERROR,
        "PIQP_UNSOLVED": SolverStatus.ERROR,
        "PIQP_INVALID_SETTINGS": SolverStatus.ERROR,
    }

    def _setup(self, d: QPData) -> None:
        import piqp

        s = piqp.DenseSolver()
        self._apply_settings(s.settings)
        k = d.A.shape[0]
        s.setup(np.asfortranarray(d.H), d.f, None, None,
                np.asfortranarray(d.A) if k else None, d.l if k else None, d.u if k else None,
                d.lb if d.has_bounds else None, d.ub if d.has_bounds else None)
        self._solver = s

    def _update(self, d: QPData) -> None:
        k = d.A.shape[0]
        kw: dict[str, Any] = {"c": d.f}
        if k:
            kw.update(h_l=d.l, h_u=d.u)
        if d.has_bounds:
            kw.update(x_l=d.lb, x_u=d.ub)
        self._solver.update(**kw)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        status = self._solver.solve()
        r = self._solver.result
        k = d.A.shape[0]
        y_i = np.array(r.z_u) - np.array(r.z_l) if k else np.zeros(0)
        y_b = np.array(r.z_bu) - np.array(r.z_bl) if d.has_bounds else np.zeros(d.H.shape[0])
        return RawResult(np.array(r.x), y_i, y_b, status, int(r.info.iter))


@register_backend
class ClarabelBackend(QPBackend):
    """Clarabel (``clarabel.DefaultSolver``): the rows become one nonnegative cone.

    ``l <= A z <= u`` and ``lb <= z <= ub`` are written ``A_c z + s = b``,
    ``s >= 0`` with one row per finite side (``A z <= u``, ``-A z <= -l``,
    ``z <= ub``, ``-z <= -lb``); later calls update ``q`` and ``b``.
    Default settings: ``tol_gap_abs = tol_feas = 1e-12``, ``tol_gap_rel = 1e-14``,
    ``tol_ktratio = 1e-10`` (Clarabel's own are 1e-8 / 1e-8 / 1e-8 / 1e-6; see
    "Tolerances"), ``presolve_enable = False`` (so that ``update`` is allowed),
    ``verbose = False``. When only Clarabel's reduced tolerances are met it
    reports ``AlmostSolved`` (-> ``INACCURATE``).
    """

    name = "clarabel"
    module = "clarabel"
    install_hint = "pip install clarabel"
    DEFAULTS = {"verbose": False, "presolve_enable": False, "tol_gap_abs": 1e-12, "tol_gap_rel": 1e-14,
                "tol_feas": 1e-12, "tol_ktratio": 1e-10}
    STATUS_MAP = {
        "Solved": SolverStatus.OPTIMAL,
        "AlmostSolved": SolverStatus.INACCURATE,
        "PrimalInfeasible": SolverStatus.INFEASIBLE,
        "AlmostPrimalInfeasible": SolverStatus.INFEASIBLE,
        "DualInfeasible": SolverStatus.ERROR,
        "AlmostDualInfeasible": SolverStatus.ERROR,
        "MaxIterations": SolverStatus.MAX_ITERATIONS,
        "MaxTime": SolverStatus.MAX_ITERATIONS,
        "NumericalError": SolverStatus.ERROR,
        "InsufficientProgress": SolverStatus.ERROR,
        "CallbackTerminated": SolverStatus.ERROR,
        "Unsolved": SolverStatus.ERROR,
    }

    @staticmethod
    def _status_key(raw: Any) -> str:
        # clarabel.SolverStatus prints as its bare name ("Solved"); be tolerant of "SolverStatus.Solved".
        return str(raw).rsplit(".", 1)[-1]

    def _rows(self, d: QPData) -> NDArray[np.float64]:
        """Right-hand side ``b`` of the finite sides; records their indices in ``self._idx``."""
        up, lo = np.flatnonzero(np.isfinite(d.u)), np.flatnonzero(np.isfinite(d.l))
        bup, blo = np.flatnonzero(np.isfinite(d.ub)), np.flatnonzero(np.isfinite(d.lb))
        self._idx = (up, lo, bup, blo)
        return np.concatenate([d.u[up], -d.l[lo], d.ub[bup], -d.lb[blo]])

    def _setup(self, d: QPData) -> None:
        import clarabel
        import scipy.sparse as sp

        n = d.H.shape[0]
        b = self._rows(d)
        up, lo, bup, blo = self._idx
        eye = np.eye(n)
        Ac = np.vstack([d.A[up], -d.A[lo], eye[bup], -eye[blo]]).reshape(-1, n)
        st = clarabel.DefaultSettings()
        self._apply_settings(st)
        cones = [clarabel.NonnegativeConeT(Ac.shape[0])] if Ac.shape[0] else []
        self._solver = clarabel.DefaultSolver(sp.csc_matrix(np.triu(d.H)), d.f, sp.csc_matrix(Ac), b, cones, st)

    def _update(self, d: QPData) -> None:
        b = self._rows(d)
        self._solver.update(q=d.f, b=b)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        sol = self._solver.solve()
        n, k = d.H.shape[0], d.A.shape[0]
        up, lo, bup, blo = self._idx
        z = np.asarray(sol.z, dtype=float)
        i = 0
        y_i = np.zeros(k)
        y_b = np.zeros(n)
        for idx, target, sign in ((up, y_i, 1.0), (lo, y_i, -1.0), (bup, y_b, 1.0), (blo, y_b, -1.0)):
            target[idx] += sign * z[i:i + idx.size]
            i += idx.size
        return RawResult(np.asarray(sol.x, dtype=float), y_i, y_b, sol.status, int(sol.iterations))


@register_backend
class OSQPBackend(QPBackend):
    """OSQP (``osqp.OSQP``): the simple bounds become identity rows below ``A_ineq``.

    Default settings: ``eps_abs = eps_rel = 1e-7``, ``polishing = True``,
    ``max_iter = 20000``, ``verbose = False``. OSQP is a first-order method:
    expect agreement with the interior-point backends to about its tolerance,
    better when polishing succeeds.
    """

    name = "osqp"
    module = "osqp"
    install_hint = "pip install osqp"
    DEFAULTS = {"verbose": False, "eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True, "max_iter": 20000}
    STATUS_MAP = {
        "OSQP_SOLVED": SolverStatus.OPTIMAL,
        "OSQP_SOLVED_INACCURATE": SolverStatus.INACCURATE,
        "OSQP_PRIMAL_INFEASIBLE": SolverStatus.INFEASIBLE,
        "OSQP_PRIMAL_INFEASIBLE_INACCURATE": SolverStatus.INFEASIBLE,
        "OSQP_DUAL_INFEASIBLE": SolverStatus.ERROR,
        "OSQP_DUAL_INFEASIBLE_INACCURATE": SolverStatus.ERROR,
        "OSQP_MAX_ITER_REACHED": SolverStatus.MAX_ITERATIONS,
        "OSQP_TIME_LIMIT_REACHED": SolverStatus.MAX_ITERATIONS,
        "OSQP_NON_CVX": SolverStatus.ERROR,
        "OSQP_SIGINT": SolverStatus.ERROR,
        "OSQP_UNSOLVED": SolverStatus.ERROR,
    }

    @staticmethod
    def _osqp_name(raw: Any) -> str:
        if isinstance(raw, (int, np.integer)):
            import osqp

            for member in osqp.SolverStatus:
                if int(member.value) == int(raw):
                    return member.name
        return str(getattr(raw, "name", raw))

    @staticmethod
    def _status_key(raw: Any) -> str:
        return OSQPBackend._osqp_name(raw)

    def _stack(self, d: QPData) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if d.has_bounds:
            return np.concatenate([d.l, d.lb]), np.concatenate([d.u, d.ub])
        return d.l, d.u

    def _setup(self, d: QPData) -> None:
        import osqp
        import scipy.sparse as sp

        n = d.H.shape[0]
        A = np.vstack([d.A, np.eye(n)]) if d.has_bounds else d.A
        l, u = self._stack(d)
        s = osqp.OSQP()
        try:
            s.setup(P=sp.csc_matrix(np.triu(d.H)), q=d.f, A=sp.csc_matrix(A), l=l, u=u, **self.settings)
        except ValueError as exc:
            if "setting" in str(exc).lower():
                raise ValidationError("solver_settings", f"osqp: {exc}") from exc
            raise
        self._solver = s

    def _update(self, d: QPData) -> None:
        l, u = self._stack(d)
        self._solver.update(q=d.f, l=l, u=u)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        if warm_start is not None:
            self._solver.warm_start(x=warm_start)
        if self.settings.get("verbose", False):
            r = self._solver.solve(raise_error=False)
        else:  # OSQP 1.x prints "Polishing not needed ..." through Python's stdout even when not verbose
            with contextlib.redirect_stdout(io.StringIO()):
                r = self._solver.solve(raise_error=False)
        k = d.A.shape[0]
        y = np.asarray(r.y, dtype=float)
        y_i = y[:k].copy()
        y_b = y[k:].copy() if d.has_bounds else np.zeros(d.H.shape[0])
        return RawResult(np.asarray(r.x, dtype=float), y_i, y_b, int(r.info.status_val), int(r.info.iter))


@register_backend
class DAQPBackend(QPBackend):
    """DAQP (``daqp.Model``, dual active set): simple bounds are its first ``n`` constraints.

    Infinite bounds are passed as ``+-1e30`` (DAQP's infinity). Default
    settings: DAQP's own except ``primal_tol = 1e-9`` (its default 1e-6 is an
    absolute constraint violation, large against a 0.002 deflection bound).
    """

    name = "daqp"
    module = "daqp"
    install_hint = "pip install daqp"
    DEFAULTS = {"primal_tol": 1e-9}
    # exit flags (https://darnstrom.github.io/daqp/parameters)
    STATUS_MAP = {
        "1": SolverStatus.OPTIMAL,
        "2": SolverStatus.INACCURATE,      # soft optimal: soft constraints violated
        "-1": SolverStatus.INFEASIBLE,
        "-2": SolverStatus.ERROR,          # cycling
        "-3": SolverStatus.ERROR,          # unbounded
        "-4": SolverStatus.MAX_ITERATIONS,
        "-5": SolverStatus.ERROR,          # nonconvex
        "-6": SolverStatus.ERROR,          # initial working set overdetermined
    }
    _INF = 1e30

    def _b(self, d: QPData) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        bu = np.minimum(np.concatenate([d.ub, d.u]), self._INF)
        bl = np.maximum(np.concatenate([d.lb, d.l]), -self._INF)
        return bu, bl

    def _setup(self, d: QPData) -> None:
        import daqp

        model = daqp.Model()
        bu, bl = self._b(d)
        if self.settings:
            current = dict(model.settings)
            unknown = set(self.settings) - set(current)
            if unknown:
                raise ValidationError("solver_settings", f"daqp has no setting(s) {sorted(unknown)}")
            model.settings = {**current, **self.settings}
        # DAQP's Cython interface needs writable buffers: pass copies.
        model.setup(np.array(d.H, order="C"), np.array(d.f), np.array(d.A, order="C"), bu, bl)
        self._solver = model

    def _update(self, d: QPData) -> None:
        bu, bl = self._b(d)
        self._solver.update(f=np.array(d.f), bupper=bu, blower=bl)

    def _solve(self, d: QPData, warm_start: NDArray[np.float64] | None) -> RawResult:
        x, _fval, exitflag, info = self._solver.solve()
        n = d.H.shape[0]
        lam = np.asarray(info.get("lam", np.zeros(n + d.A.shape[0])), dtype=float)
        return RawResult(np.asarray(x, dtype=float), lam[n:].copy(), lam[:n].copy(), str(int(exitflag)),
                    int(info.get("iterations", -1)))
