"""Condensed (single-shooting) form of a finite-horizon linear MPC problem, thesis 5.4.

For ``x+ = A x + B u`` the states over the horizon are an affine function of
the current state ``x = x(k)`` and the input sequence (thesis (5.6), (5.7))::

    X = Abar x + Bfull U_N,     X   = [x(k+1); ...; x(k+N)]        (N n,)
                                U_N = [u(k); ...; u(k+N-1)]        (N m,)

with ``Abar = [A; A^2; ...; A^N]`` and ``Bfull`` block lower triangular with
blocks ``A^(i-j-1) B``. The cost (5.4) without its constant ``x(k)' Q x(k)``
term is, with ``Qbar = blkdiag(Q, ..., Q, S)`` and ``Rbar = blkdiag(R, ..., R)``
(N blocks each, (5.9))::

    J = (X - Xr)' Qbar (X - Xr) + U_N' Rbar U_N
      = 0.5 z' H z + f' z + c

which is the QP (5.12): ``H = 2 (Bbar' Qbar Bbar + T' Rbar T)`` and
``f = 2 Bbar' Qbar (Abar x - Xr)`` (the thesis writes ``f' = 2 x' A' Q B``;
its ``H = 2 B'QB + R`` is a typesetting slip for ``2 (B'QB + R)``).

Control horizon
---------------
The decision vector is ``z = [u(k); ...; u(k+Nc-1)]`` (``Nc m`` moves) and
``U_N = T z``. The thesis uses ``Nc = N = 40`` in every comparison (Tables
5.1-5.5) and does not say what happens after ``Nc``; this module offers both
usual conventions through ``tail``:

* ``"hold"`` (default, MATLAB MPC Toolbox convention: the input increments
  are zero after the control horizon): ``u(k+i) = u(k+Nc-1)`` for
  ``i >= Nc``. The held inputs are weighted by ``R`` and respect the input
  bounds automatically.
* ``"zero"``: ``u(k+i) = 0`` for ``i >= Nc`` (requires ``0`` within the input
  bounds).

With ``Nc = N`` both are the plain (5.7). ``Bbar = Bfull T``.

Reference
---------
The state reference ``x_ref`` (constant over the horizon) enters only ``f``
and ``c``: ``Xr = 1_N (x) x_ref``. Constraints ``G x(k+i) <= g``,
``i = 1..N``, act on the absolute predicted states, so
``A_ineq z <= g_bar - E x`` with ``A_ineq = Gbar Bbar`` and ``E = Gbar Abar``
(the thesis's ``Lv U <= kv``; each row is scaled to unit norm, which leaves
the feasible set unchanged, see :class:`CondensedQP`). ``H`` and ``A_ineq`` depend only on the
configuration; ``f`` and the constraint bounds are affine in ``x`` (and
``x_ref``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.systems import StateInputSizes
from smpc.validation import as_matrix, positive_int, symmetric_psd

__all__ = [
    "InputTail",
    "MPCProblem",
    "PredictionMatrices",
    "CondensedQP",
    "box_constraints",
    "prediction_matrices",
    "condense",
]

InputTail = Literal["hold", "zero"]
_TAILS = ("hold", "zero")


# --- small validation helpers -----------------------------------------------------------
def _vector(name: str, value: ArrayLike, length: int, *, allow_pos_inf: bool = False,
            allow_neg_inf: bool = False) -> NDArray[np.float64]:
    """A read-only 1-D float vector of ``length``; a scalar is broadcast."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a real vector, got {type(value).__name__}") from exc
    if arr.ndim == 0:
        arr = np.full(length, float(arr))
    elif arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim != 1:
        raise ValidationError(name, f"expected a 1-D vector of length {length}, got shape {arr.shape}")
    if arr.shape[0] != length:
        raise ValidationError(name, f"expected length {length}, got {arr.shape[0]}")
    if np.any(np.isnan(arr)):
        raise ValidationError(name, "entries must not be NaN")
    if not allow_pos_inf and np.any(arr == np.inf):
        raise ValidationError(name, "entries must be finite (found +inf)")
    if not allow_neg_inf and np.any(arr == -np.inf):
        raise ValidationError(name, "entries must be finite (found -inf)")
    arr.setflags(write=False)
    return arr


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def box_constraints(lower: ArrayLike, upper: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rows ``G v <= g`` equivalent to ``lower <= v <= upper`` (infinite entries dropped).

    Parameters
    ----------
    lower, upper : (n,) arrays
        Bounds on each component of ``v`` (``-inf`` / ``+inf`` for none).

    Returns
    -------
    G : (r, n) array
        One row ``e_i'`` per finite upper bound, then one row ``-e_i'`` per
        finite lower bound.
    g : (r,) array
        ``upper_i`` resp. ``-lower_i``.

    Examples
    --------
    The deflection bound ``|chi_2| <= 0.002`` of Comparison 2 on a 4-state arm::

        G, g = box_constraints([-inf, -0.002, -inf, -inf], [inf, 0.002, inf, inf])
    """
    lo = np.array(lower, dtype=float).ravel()
    n = lo.shape[0]
    lo = _vector("lower", lo, n, allow_neg_inf=True)
    hi = _vector("upper", upper, n, allow_pos_inf=True)
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise ValidationError("lower", f"lower[{i}] = {lo[i]} exceeds upper[{i}] = {hi[i]}")
    eye = np.eye(n)
    up, dn = np.isfinite(hi), np.isfinite(lo)
    G = np.vstack([eye[up], -eye[dn]]) if n else np.zeros((0, 0))
    g = np.concatenate([hi[up], -lo[dn]])
    return _readonly(G.reshape(-1, n)), _readonly(g)


# --- the problem ----------------------------------------------------------------------
@dataclass(frozen=True, eq=False, init=False)
class MPCProblem(StateInputSizes):
    """One finite-horizon linear MPC problem, thesis (5.4) with the constraints of (5.12).

    Parameters
    ----------
    A : (n, n) array
        Discrete state matrix.
    B : (n, m) array
        Input matrix.
    Q : (n, n) array
        State weight (symmetric PSD) on ``x(k+1) .. x(k+N-1)``.
    R : (m, m) array
        Input weight (symmetric positive definite) on ``u(k) .. u(k+N-1)``.
    N : int
        Prediction horizon [samples].
    S : (n, n) array, optional
        Terminal weight on ``x(k+N)`` (symmetric PSD); ``Q`` when omitted.
    Nc : int, optional
        Control horizon, ``1 <= Nc <= N`` (default ``N``); see the module
        docstring for what happens after it.
    u_min, u_max : (m,) arrays or scalars, optional
        Input bounds, applied to every move (``-inf`` / ``+inf`` for none).
    G : (r, n) array, optional
        State constraint rows ``G x(k+i) <= g`` for ``i = 1..N``.
    g : (r,) array, optional
        Right-hand sides (finite).
    tail : {"hold", "zero"}
        Inputs after the control horizon.

    Raises
    ------
    ValidationError
        Naming the offending field (``"Nc"``, ``"R"``, ``"u_min"``, ...).
    """

    # the attributes as construction leaves them (the defaults of the optional arguments applied in
    # __init__: S = Q, Nc = N, unbounded inputs, no state rows)
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    N: int
    S: NDArray[np.float64]
    Nc: int
    u_min: NDArray[np.float64]
    u_max: NDArray[np.float64]
    G: NDArray[np.float64]
    g: NDArray[np.float64]
    tail: InputTail

    def __init__(
        self, A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: int, S: ArrayLike | None = None,
        Nc: int | None = None, u_min: ArrayLike | None = None, u_max: ArrayLike | None = None,
        G: ArrayLike | None = None, g: ArrayLike | None = None, tail: InputTail = "hold",
    ) -> None:
        Am = as_matrix("A", A)
        if Am.shape[0] != Am.shape[1] or Am.shape[0] == 0:
            raise ValidationError("A", f"expected a non-empty square matrix, got shape {Am.shape}")
        n = Am.shape[0]
        Bm = as_matrix("B", B, rows=n)
        m = Bm.shape[1]
        if m == 0:
            raise ValidationError("B", "the system needs at least one input")
        Qm = symmetric_psd("Q", Q, size=n)
        Rm = symmetric_psd("R", R, size=m, definite=True)
        Sm = Qm if S is None else symmetric_psd("S", S, size=n)
        N_ = positive_int("N", N)
        Nc_ = N_ if Nc is None else positive_int("Nc", Nc)
        if Nc_ > N_:
            raise ValidationError("Nc", f"the control horizon must not exceed the prediction horizon N = {N_}, got {Nc_}")
        lo = _vector("u_min", -np.inf if u_min is None else u_min, m, allow_neg_inf=True)
        hi = _vector("u_max", np.inf if u_max is None else u_max, m, allow_pos_inf=True)
        if np.any(lo > hi):
            i = int(np.argmax(lo > hi))
            raise ValidationError("u_min", f"u_min[{i}] = {lo[i]} exceeds u_max[{i}] = {hi[i]}")
        if (G is None) != (g is None):
            raise ValidationError("G" if G is None else "g", "give both G and g, or neither")
        if G is None or g is None:
            Gm = _readonly(np.zeros((0, n)))
            gv = _readonly(np.zeros(0))
        else:
            Gm = as_matrix("G", G, cols=n)
            gv = _vector("g", g, Gm.shape[0])
        if tail not in _TAILS:
            raise ValidationError("tail", f"expected one of {_TAILS}, got {tail!r}")
        if tail == "zero" and Nc_ < N_ and np.any((lo > 0) | (hi < 0)):
            raise ValidationError("tail", "tail='zero' sets the inputs after Nc to 0, which violates the input bounds")
        set_ = object.__setattr__
        for name, value in (("A", Am), ("B", Bm), ("Q", Qm), ("R", Rm), ("N", N_), ("S", Sm), ("Nc", Nc_),
                            ("u_min", lo), ("u_max", hi), ("G", Gm), ("g", gv), ("tail", tail)):
            set_(self, name, value)

    @property
    def n_variables(self) -> int:
        """Length of the QP decision vector ``z``: ``Nc m``."""
        return int(self.Nc) * self.n_inputs


# --- prediction (5.6), (5.7) ----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PredictionMatrices:
    """``X = Abar x + Bbar z`` over ``N`` steps with ``Nc`` free moves, thesis (5.7).

    Attributes
    ----------
    Abar : (N n, n) array
        ``[A; A^2; ...; A^N]``.
    Bbar : (N n, Nc m) array
        ``Bfull @ T``; equals the thesis's block-Toeplitz ``B`` when ``Nc = N``.
    T : (N m, Nc m) array
        Input map ``U_N = T z`` (identity blocks, then the tail convention).
    N, Nc : int
        Prediction and control horizons.
    tail : {"hold", "zero"}
        Inputs after ``Nc``.
    """

    Abar: NDArray[np.float64]
    Bbar: NDArray[np.float64]
    T: NDArray[np.float64]
    N: int
    Nc: int
    tail: InputTail

    @property
    def n_states(self) -> int:
        return self.Abar.shape[1]

    @property
    def n_inputs(self) -> int:
        return self.T.shape[0] // self.N

    def _moves(self, U: ArrayLike) -> NDArray[np.float64]:
        m = self.n_inputs
        z = np.asarray(U, dtype=float)
        if z.shape not in ((self.Nc * m,), (self.Nc, m)):
            raise ValidationError("U", f"expected the {self.Nc} free moves, shape ({self.Nc}, {m}) or ({self.Nc * m},), got {z.shape}")
        return z.reshape(-1)

    def inputs(self, U: ArrayLike) -> NDArray[np.float64]:
        """Full input sequence ``u(k) .. u(k+N-1)``, shape ``(N, m)``, from the ``Nc`` free moves."""
        return (self.T @ self._moves(U)).reshape(self.N, self.n_inputs)

    def predict(self, x0: ArrayLike, U: ArrayLike) -> NDArray[np.float64]:
        """Predicted states ``x(k+1) .. x(k+N)``, shape ``(N, n)``, by (5.7).

        Parameters
        ----------
        x0 : (n,) array
            Current state ``x(k)``.
        U : (Nc, m) or (Nc m,) array
            The free moves ``u(k) .. u(k+Nc-1)``.
        """
        x = np.asarray(x0, dtype=float)
        if x.shape != (self.n_states,):
            raise ValidationError("x0", f"expected shape ({self.n_states},), got {x.shape}")
        return (self.Abar @ x + self.Bbar @ self._moves(U)).reshape(self.N, self.n_states)


def _input_map(N: int, Nc: int, m: int, tail: str) -> NDArray[np.float64]:
    T = np.zeros((N * m, Nc * m))
    eye = np.eye(m)
    for i in range(N):
        if i < Nc:
            T[i * m:(i + 1) * m, i * m:(i + 1) * m] = eye
        elif tail == "hold":
            T[i * m:(i + 1) * m, (Nc - 1) * m:Nc * m] = eye
    return T


def prediction_matrices(A: ArrayLike, B: ArrayLike, N: int, Nc: int | None = None,
                        tail: InputTail = "hold") -> PredictionMatrices:
    """Build the condensed prediction ``X = Abar x + Bbar z`` (thesis (5.6), (5.7)).

    Parameters
    ----------
    A, B : (n, n) and (n, m) arrays
        Discrete state and input matrices, ``x(k+1) = A x(k) + B u(k)``.
    N : int
        Prediction horizon [samples].
    Nc : int, optional
        Control horizon ``<= N`` (default ``N``).
    tail : {"hold", "zero"}
        Inputs after ``Nc`` (module docstring).

    Returns
    -------
    PredictionMatrices
    """
    A = as_matrix("A", A)
    if A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise ValidationError("A", f"expected a non-empty square matrix, got shape {A.shape}")
    n = A.shape[0]
    B = as_matrix("B", B, rows=n)
    m = B.shape[1]
    N = positive_int("N", N)
    Nc = N if Nc is None else positive_int("Nc", Nc)
    if Nc > N:
        raise ValidationError("Nc", f"the control horizon must not exceed the prediction horizon N = {N}, got {Nc}")
    if tail not in _TAILS:
        raise ValidationError("tail", f"expected one of {_TAILS}, got {tail!r}")
    Abar = np.zeros((N * n, n))
    AkB = np.zeros((N, n, m))  # A^k B, k = 0..N-1
    Ak = np.eye(n)
    for k in range(N):
        AkB[k] = Ak @ B
        Ak = A @ Ak
        Abar[k * n:(k + 1) * n] = Ak
    Bfull = np.zeros((N * n, N * m))
    for i in range(N):          # block row i predicts x(k+i+1)
        for j in range(i + 1):  # contribution of u(k+j): A^(i-j) B
            Bfull[i * n:(i + 1) * n, j * m:(j + 1) * m] = AkB[i - j]
    T = _input_map(N, Nc, m, tail)
    Bbar = Bfull if Nc == N else Bfull @ T
    return PredictionMatrices(_readonly(Abar), _readonly(Bbar), _readonly(T), N, Nc, tail)


# --- the QP (5.12) ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CondensedQP:
    """QP data of (5.12): ``min 0.5 z'Hz + f(x)'z`` s.t. ``A_ineq z <= upper(x)``, ``lb <= z <= ub``.

    Built once per :class:`MPCProblem` by :func:`condense`; only :meth:`linear_term`
    and :meth:`upper` depend on the current state (and the reference).

    Attributes
    ----------
    problem : MPCProblem
        The configuration.
    prediction : PredictionMatrices
        ``Abar``, ``Bbar``, ``T`` of (5.7).
    H : (Nc m, Nc m) array
        ``2 (Bbar' Qbar Bbar + T' Rbar T)``, symmetric positive definite.
    F_x, F_r : (Nc m, n) arrays
        ``f = F_x x - F_r x_ref`` with ``F_x = 2 Bbar' Qbar Abar`` and
        ``F_r = 2 Bbar' Qbar (1_N (x) I_n)``.
    A_ineq : (N r, Nc m) array
        ``D^-1 Gbar Bbar`` (``Gbar = I_N (x) G``), the thesis's ``Lv`` with each
        row scaled to unit 2-norm (``D = diag(row_scale)``).
    E_ineq : (N r, n) array
        ``D^-1 Gbar Abar``.
    g_bar : (N r,) array
        ``D^-1 (1_N (x) g)``.
    row_scale : (N r,) array
        The 2-norm of each row of ``Gbar Bbar`` (1 for a row the inputs cannot
        affect). Scaling leaves the feasible set unchanged; it makes
        infeasibility detection and the tolerances of the solvers independent
        of the constraint units (PIQP missed infeasibility on unscaled
        ``|chi_2| <= 0.002`` rows, whose norms are about 0.01). Multipliers of
        the unscaled rows are ``y / row_scale``.
    lb, ub : (Nc m,) arrays
        Input bounds on the free moves (``+-inf`` where none).
    Qbar : (N n, N n) array
        ``blkdiag(Q, ..., Q, S)`` (5.9).
    """

    problem: MPCProblem
    prediction: PredictionMatrices
    H: NDArray[np.float64]
    F_x: NDArray[np.float64]
    F_r: NDArray[np.float64]
    A_ineq: NDArray[np.float64]
    E_ineq: NDArray[np.float64]
    g_bar: NDArray[np.float64]
    row_scale: NDArray[np.float64]
    lb: NDArray[np.float64]
    ub: NDArray[np.float64]
    Qbar: NDArray[np.float64]

    @property
    def n_variables(self) -> int:
        """Length of ``z``: ``Nc m``."""
        return self.H.shape[0]

    @property
    def n_constraints(self) -> int:
        """Rows of ``A_ineq``: ``N r``."""
        return self.A_ineq.shape[0]

    def _x(self, name: str, x: ArrayLike | None) -> NDArray[np.float64]:
        n = self.problem.n_states
        if x is None:
            return np.zeros(n)
        v = np.asarray(x, dtype=float)
        if v.shape != (n,):
            raise ValidationError(name, f"expected shape ({n},), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValidationError(name, "entries must be finite")
        return v

    def linear_term(self, x: ArrayLike, x_ref: ArrayLike | None = None) -> NDArray[np.float64]:
        """``f = 2 Bbar' Qbar (Abar x - Xr)``, shape ``(Nc m,)`` (5.12); ``x_ref`` defaults to 0."""
        f = self.F_x @ self._x("x", x)
        if x_ref is not None:
            f = f - self.F_r @ self._x("x_ref", x_ref)
        return f

    def upper(self, x: ArrayLike) -> NDArray[np.float64]:
        """Upper bounds of ``A_ineq z``: ``g_bar - E_ineq x``, shape ``(N r,)`` (the thesis's ``kv``)."""
        return self.g_bar - self.E_ineq @ self._x("x", x)

    def lower(self) -> NDArray[np.float64]:
        """Lower bounds of ``A_ineq z``: all ``-inf``, shape ``(N r,)``."""
        return np.full(self.n_constraints, -np.inf)

    def constant_term(self, x: ArrayLike, x_ref: ArrayLike | None = None) -> float:
        """``c = (Abar x - Xr)' Qbar (Abar x - Xr)``, so that ``J = 0.5 z'Hz + f'z + c``."""
        e = self.prediction.Abar @ self._x("x", x)
        if x_ref is not None:
            e = e - np.tile(self._x("x_ref", x_ref), self.problem.N)
        return float(e @ self.Qbar @ e)

    def cost(self, z: ArrayLike, x: ArrayLike, x_ref: ArrayLike | None = None) -> float:
        """Cost (5.4) of the moves ``z`` from ``x`` without the constant ``(x - x_ref)' Q (x - x_ref)``."""
        zz = np.asarray(z, dtype=float).reshape(-1)
        return float(0.5 * zz @ self.H @ zz + self.linear_term(x, x_ref) @ zz + self.constant_term(x, x_ref))

    def inputs(self, z: ArrayLike) -> NDArray[np.float64]:
        """Full input sequence, shape ``(N, m)``."""
        return self.prediction.inputs(z)

    def states(self, x: ArrayLike, z: ArrayLike) -> NDArray[np.float64]:
        """Predicted states including the current one, shape ``(N+1, n)``: rows ``x(k) .. x(k+N)``."""
        xx = self._x("x", x)
        return np.vstack([xx, self.prediction.predict(xx, z)])


def condense(problem: MPCProblem) -> CondensedQP:
    """Build the QP (5.12) of ``problem`` once (everything that does not depend on ``x``).

    Parameters
    ----------
    problem : MPCProblem

    Returns
    -------
    CondensedQP
    """
    if not isinstance(problem, MPCProblem):
        raise ValidationError("problem", f"expected an MPCProblem, got {type(problem).__name__}")
    p = problem
    N, Nc, n, m = int(p.N), int(p.Nc), p.n_states, p.n_inputs
    pm = prediction_matrices(p.A, p.B, N, Nc, p.tail)
    Qbar = np.zeros((N * n, N * n))
    for i in range(N):
        Qbar[i * n:(i + 1) * n, i * n:(i + 1) * n] = p.Q if i < N - 1 else p.S
    Rbar = np.kron(np.eye(N), p.R)
    BtQ = pm.Bbar.T @ Qbar
    H = 2.0 * (BtQ @ pm.Bbar + pm.T.T @ Rbar @ pm.T)
    H = 0.5 * (H + H.T)
    F_x = 2.0 * BtQ @ pm.Abar
    F_r = 2.0 * BtQ @ np.tile(np.eye(n), (N, 1))
    r = p.G.shape[0]
    Gbar = np.kron(np.eye(N), p.G) if r else np.zeros((0, N * n))
    A_ineq = Gbar @ pm.Bbar
    E_ineq = Gbar @ pm.Abar
    g_bar = np.tile(p.g, N) if r else np.zeros(0)
    row_scale = np.linalg.norm(A_ineq, axis=1) if r else np.zeros(0)
    row_scale[row_scale == 0.0] = 1.0
    A_ineq = A_ineq / row_scale[:, None]
    E_ineq = E_ineq / row_scale[:, None]
    g_bar = g_bar / row_scale
    lb = np.tile(p.u_min, Nc)
    ub = np.tile(p.u_max, Nc)
    return CondensedQP(p, pm, _readonly(H), _readonly(F_x), _readonly(F_r), _readonly(A_ineq.reshape(-1, Nc * m)),
                       _readonly(E_ineq.reshape(-1, n)), _readonly(g_bar), _readonly(row_scale), _readonly(lb), _readonly(ub), _readonly(Qbar))
