"""Nominal linear MPC, thesis 5.3-5.4: the condensed QP (5.12) solved at each sample.

:class:`LinearMPC` implements the :class:`~smpc.controllers.Controller`
protocol. The QP (Hessian, constraint matrix, solver workspace) is built once
per configuration (the solver is set up in the constructor, with one solve at
``x = 0``, so that bad solver settings fail there); each
:meth:`LinearMPC.step` only computes the linear term
``f(x, x_ref)`` and the constraint bounds, updates the solver and applies the
first move (receding horizon, 5.3).

Conventions
-----------
Reference
    ``step(x, ref)`` takes ``ref`` as a target *state* ``x_ref`` (shape
    ``(n,)``, held over the horizon; ``None`` means the origin). The cost
    (5.4) penalises ``x(k+i) - x_ref`` with ``Q`` (``S`` at ``i = N``) and the
    absolute input with ``R``, so ``x_ref`` should be an equilibrium reached
    with ``u = 0``: for the arm any hub angle with zero deflection and
    velocities is one (a double integrator plus damped modes), which is the
    thesis's rest-to-rest manoeuvre. Constraints act on the absolute states.
Control horizon
    ``Nc <= N`` free moves; after them the input is held at the last move
    (``input_tail="hold"``, default) or set to zero (``"zero"``); see
    :mod:`smpc.qp.condensed`.
Failures
    When the solver does not return a usable solution (status
    ``INFEASIBLE``, ``MAX_ITERATIONS`` or ``ERROR``) the step's status says
    so and ``u`` is the *fallback*: NaN (default, ``fallback="nan"``), zero
    (``"zero"``), the previous successful plan shifted by the number of
    samples since it was computed (``"shift"``, NaN when there is none), or
    ``fallback(x, ref) -> u`` for a callable. ``info["fallback"]`` names what
    was used. An ``INACCURATE`` solution is returned as ``u`` with that status.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Literal, Union

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.qp.backends import DEFAULT_BACKEND, QPBackend, get_backend
from smpc.qp.condensed import CondensedQP, InputTail, MPCProblem, condense
from smpc.systems import LTISystem
from smpc.validation import as_matrix, check_solver_options, symmetric_psd

__all__ = ["MPCPlan", "LinearMPC", "lqr_terminal_weight", "Fallback"]

Fallback = Union[Literal["nan", "zero", "shift"], Callable[[NDArray[np.float64], NDArray[np.float64] | None], ArrayLike]]
_USABLE = (SolverStatus.OPTIMAL, SolverStatus.INACCURATE)


@dataclass(frozen=True, eq=False)
class MPCPlan:
    """The open-loop plan of one MPC step (``StepResult.plan``).

    Attributes
    ----------
    U : (N, m) array
        Predicted inputs ``u(k) .. u(k+N-1)`` (the tail after ``Nc`` included).
    X : (N+1, n) array
        Predicted states ``x(k) .. x(k+N)`` (row 0 is the measured state).
    objective : float
        QP objective ``0.5 z'Hz + f'z`` (5.12).
    cost : float
        Cost (5.4) of the plan without the constant ``(x - x_ref)' Q (x - x_ref)`` term.
    """

    U: NDArray[np.float64]
    X: NDArray[np.float64]
    objective: float
    cost: float


def lqr_terminal_weight(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> NDArray[np.float64]:
    """Stabilising solution ``P`` of the discrete algebraic Riccati equation (5.3).

    ``P = A'PA + Q - A'PB (R + B'PB)^-1 B'PA``; with ``S = P`` unconstrained MPC
    equals the infinite-horizon LQR (Comparison 1).

    Parameters
    ----------
    A : (n, n), B : (n, m), Q : (n, n) PSD, R : (m, m) PD arrays

    Returns
    -------
    P : (n, n) array, symmetric
    """
    A = as_matrix("A", A)
    B = as_matrix("B", B, rows=A.shape[0])
    Q = symmetric_psd("Q", Q, size=A.shape[0])
    R = symmetric_psd("R", R, size=B.shape[1], definite=True)
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValidationError("S", f"'lqr' terminal weight: the Riccati equation (5.3) has no stabilising solution ({exc})") from exc
    P = 0.5 * (P + P.T)
    P.setflags(write=False)
    return P


def _weight(name: str, value: ArrayLike, size: int, *, definite: bool = False) -> NDArray[np.float64]:
    """A weight given as a matrix, a vector (its diagonal) or a scalar (times I)."""
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else value
    if isinstance(arr, str):
        raise ValidationError(name, f"expected a matrix, got {value!r}")
    if arr.ndim == 0:
        arr = float(arr) * np.eye(size)
    elif arr.ndim == 1:
        if arr.shape[0] != size:
            raise ValidationError(name, f"expected a diagonal of length {size}, got {arr.shape[0]}")
        arr = np.diag(arr)
    return symmetric_psd(name, arr, size=size, definite=definite)


def _constraint_pair(name: str, value: Any, cols: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    try:
        G, g = value
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, "expected a pair (G, g) meaning G v <= g") from exc
    Gm = as_matrix(name, np.atleast_2d(np.asarray(G, dtype=float)), cols=cols)
    gv = np.asarray(g, dtype=float).reshape(-1)
    if gv.shape != (Gm.shape[0],):
        raise ValidationError(name, f"g must have one entry per row of G ({Gm.shape[0]}), got shape {np.shape(g)}")
    if not np.all(np.isfinite(gv)):
        raise ValidationError(name, "g must be finite")
    return Gm, gv


class LinearMPC:
    """Finite-horizon linear MPC (5.4) with input and state/output constraints, solved as the QP (5.12).

    Parameters
    ----------
    system : LTISystem
        Discrete model (``Ts`` set); ``x+ = A x + B u`` (``F`` is ignored).
    Q : (n, n) array, (n,) diagonal or scalar
        State weight (PSD).
    R : (m, m) array, (m,) diagonal or scalar
        Input weight (positive definite).
    N : int
        Prediction horizon [samples].
    Nc : int, optional
        Control horizon ``<= N`` (default ``N``).
    S : (n, n) array, "lqr" or None
        Terminal weight on ``x(k+N)``: a PSD matrix, ``"lqr"`` for the DARE
        solution ``P`` of (5.3) (attribute :attr:`P`), or ``None`` for ``Q``.
    u_min, u_max : (m,) arrays or scalars, optional
        Input bounds [input units] (Constraint 41: ``|tau| <= 0.214`` N m).
    state_constraints : (G, g), optional
        Rows ``G x(k+i) <= g``, ``i = 1..N`` (Constraint 42: ``|chi_2| <= 0.002``
        is ``G = [[0, 1, 0, 0], [0, -1, 0, 0]]``, ``g = [0.002, 0.002]``;
        :func:`smpc.qp.condensed.box_constraints` builds such rows).
    output_constraints : (Gy, gy), optional
        Rows ``Gy y(k+i) <= gy`` on ``y = C x`` (rows that see a nonzero ``D``
        are refused), turned into state rows ``Gy C``.
    solver : str or QPBackend
        Backend name (:func:`smpc.qp.backends.available_backends`) or a
        configured backend object; default ``"piqp"``.
    solver_options : dict, optional
        Options for a named backend (the solver's own names).
    solver_settings : dict, optional
        Deprecated name of ``solver_options`` (accepted with a ``DeprecationWarning``).
    input_tail : {"hold", "zero"}
        Inputs after ``Nc``.
    fallback : {"nan", "zero", "shift"} or callable
        ``u`` returned when the QP has no usable solution (module docstring).
    warm_start : bool
        Pass the shifted previous solution to backends that use it (OSQP).

    Attributes
    ----------
    Ts : float
        Sample time [s].
    n_inputs, n_states : int
    problem : MPCProblem
    qp : CondensedQP
        The QP data, built once.
    P : (n, n) array or None
        DARE solution when ``S="lqr"``.
    """

    def __init__(self, system: LTISystem, Q: ArrayLike, R: ArrayLike, N: int, *, Nc: int | None = None,
                 S: ArrayLike | str | None = None, u_min: ArrayLike | None = None, u_max: ArrayLike | None = None,
                 state_constraints: tuple[ArrayLike, ArrayLike] | None = None,
                 output_constraints: tuple[ArrayLike, ArrayLike] | None = None,
                 solver: str | QPBackend = DEFAULT_BACKEND, solver_settings: dict[str, Any] | None = None,
                 input_tail: InputTail = "hold", fallback: Fallback = "nan", warm_start: bool = True,
                 solver_options: dict[str, Any] | None = None) -> None:
        if not isinstance(system, LTISystem):
            raise ValidationError("system", f"expected an LTISystem, got {type(system).__name__}")
        if system.Ts is None:  # not system.is_discrete
            raise ValidationError("system", "LinearMPC needs a discrete model; call system.discretize(Ts) first")
        n, m = system.n_states, system.n_inputs
        Qm = _weight("Q", Q, n)
        Rm = _weight("R", R, m, definite=True)
        self.P: NDArray[np.float64] | None = None
        if isinstance(S, str):
            if S != "lqr":
                raise ValidationError("S", f"expected a matrix, 'lqr' or None, got {S!r}")
            self.P = lqr_terminal_weight(system.A, system.B, Qm, Rm)
            Sm: NDArray[np.float64] | None = self.P
        else:
            Sm = None if S is None else _weight("S", S, n)
        rows: list[NDArray[np.float64]] = []
        rhs: list[NDArray[np.float64]] = []
        if state_constraints is not None:
            G, g = _constraint_pair("state_constraints", state_constraints, n)
            rows.append(G)
            rhs.append(g)
        if output_constraints is not None:
            Gy, gy = _constraint_pair("output_constraints", output_constraints, system.n_outputs)
            if np.any(np.abs(Gy @ system.D) > 0):
                raise ValidationError("output_constraints", "constrained outputs must have no feedthrough (Gy D != 0)")
            rows.append(Gy @ system.C)
            rhs.append(gy)
        if input_tail not in ("hold", "zero"):
            raise ValidationError("input_tail", f"expected 'hold' or 'zero', got {input_tail!r}")
        if not (fallback in ("nan", "zero", "shift") if isinstance(fallback, str) else callable(fallback)):
            raise ValidationError("fallback", f"expected 'nan', 'zero', 'shift' or a callable, got {fallback!r}")
        self.system = system
        self.Ts: float = float(system.Ts)
        self.n_inputs: int = m
        self.n_states: int = n
        self.problem = MPCProblem(system.A, system.B, Qm, Rm, N, S=Sm, Nc=Nc, u_min=u_min, u_max=u_max,
                                  G=np.vstack(rows) if rows else None, g=np.concatenate(rhs) if rhs else None,
                                  tail=input_tail)
        self.qp: CondensedQP = condense(self.problem)
        options = check_solver_options(solver_options, "solver_settings", solver_settings)
        if isinstance(solver, QPBackend):
            if options:
                raise ValidationError("solver_options", "give settings to the backend object itself")
            self._backend = solver
        else:
            self._backend = get_backend(solver, **options)
        self.fallback = fallback
        self.warm_start = bool(warm_start)
        self._lower = self.qp.lower()
        self._last_z: NDArray[np.float64] | None = None
        self._last_U: NDArray[np.float64] | None = None
        self._since_plan = 0
        self._prime()

    def _prime(self) -> None:
        """Set the solver up now (one solve at x = 0), so that bad settings fail here and every step is an update."""
        z = np.zeros(self.n_states)
        self._backend.solve(self.qp.H, self.qp.linear_term(z), self.qp.A_ineq, self._lower, self.qp.upper(z),
                            lb=self.qp.lb, ub=self.qp.ub)

    # --- Controller protocol ------------------------------------------------------------
    @property
    def backend(self) -> QPBackend:
        """The QP backend object (its ``setup_count`` shows the QP is set up once)."""
        return self._backend

    @property
    def N(self) -> int:
        """Prediction horizon."""
        return int(self.problem.N)

    @property
    def Nc(self) -> int:
        """Control horizon."""
        return int(self.problem.Nc)

    def reset(self) -> None:
        """Forget the previous plan and the warm start; the solver workspace is rebuilt (one setup)."""
        self._last_z = None
        self._last_U = None
        self._since_plan = 0
        self._backend.reset()
        self._prime()

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        """Solve the QP at state ``x`` and return the first move.

        Parameters
        ----------
        x : (n,) array
            Current state (or its estimate).
        ref : (n,) array, optional
            Target state ``x_ref`` (``None``: the origin).

        Returns
        -------
        StepResult
            ``u`` (m,), status, wall time of the step, ``plan`` (:class:`MPCPlan`,
            ``None`` when the QP gave no usable solution) and ``info``
            (``iterations``, ``objective``, ``backend``, ``raw_status``,
            ``qp_time_s``, ``fallback``).
        """
        t0 = time.perf_counter()
        xv = self._state("x", x)
        rv = None if ref is None else self._state("ref", ref)
        f = self.qp.linear_term(xv, rv)
        upper = self.qp.upper(xv)
        ws = self._shifted_guess() if self.warm_start else None
        sol = self._backend.solve(self.qp.H, f, self.qp.A_ineq, self._lower, upper, ws, lb=self.qp.lb, ub=self.qp.ub)
        info: dict[str, Any] = {"iterations": sol.iterations, "objective": sol.objective, "backend": sol.backend,
                                "raw_status": sol.raw_status, "qp_time_s": sol.solve_time_s, "qp_setup": sol.setup,
                                "fallback": None}
        if sol.status in _USABLE and np.all(np.isfinite(sol.x)):
            z = np.array(sol.x)
            U = self.qp.inputs(z)
            X = self.qp.states(xv, z)
            plan = MPCPlan(U, X, sol.objective, sol.objective + self.qp.constant_term(xv, rv))
            self._last_z, self._last_U, self._since_plan = z, U, 0
            u = U[0].copy()
        else:
            plan = None
            u, info["fallback"] = self._fallback(xv, rv)
            self._last_z = None
        u.setflags(write=False)
        return StepResult(u, sol.status, time.perf_counter() - t0, None, plan, info)

    # --- helpers -------------------------------------------------------------------
    def _state(self, name: str, v: ArrayLike) -> NDArray[np.float64]:
        a = np.asarray(v, dtype=float)
        if a.ndim == 2 and 1 in a.shape:   # accept a column or row vector
            a = a.reshape(-1)
        if a.shape != (self.n_states,):
            raise ValidationError(name, f"expected shape ({self.n_states},), got {np.shape(v)}")
        if not np.all(np.isfinite(a)):
            raise ValidationError(name, "entries must be finite (NaN or inf found)")
        return a

    def _shifted_guess(self) -> NDArray[np.float64] | None:
        if self._last_z is None:
            return None
        m = self.n_inputs
        z = self._last_z
        return np.concatenate([z[m:], z[-m:]]) if self.Nc > 1 else z.copy()

    def _fallback(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None) -> tuple[NDArray[np.float64], str]:
        m = self.n_inputs
        fb = self.fallback
        if callable(fb):
            u = np.asarray(fb(x, ref), dtype=float).reshape(-1)
            if u.shape != (m,):
                raise ValidationError("fallback", f"the fallback returned shape {u.shape}, expected ({m},)")
            return u.copy(), getattr(fb, "__name__", "callable")
        if fb == "zero":
            return np.zeros(m), "zero"
        if fb == "shift":
            if self._last_U is None:
                return np.full(m, np.nan), "shift (no previous plan: nan)"
            self._since_plan += 1
            i = min(self._since_plan, self.N - 1)
            return self._last_U[i].copy(), f"shift ({self._since_plan} sample(s) old plan)"
        return np.full(m, np.nan), "nan"
