"""Problem P4's description: the data (:class:`P4Data`), the levels of Algorithm 1 (:class:`Level`) and a
level's solution (:class:`P4Solution`).

What the problem is, apart from how it is scaled (:mod:`smpc.sdp.scaled`) and solved (the
structured solver :mod:`smpc.sdp.structured`, the cvxpy levels :mod:`smpc.sdp.cvxpy_levels`); the
formulation and the levels are described in :mod:`smpc.sdp.p4`, which composes them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.validation import as_matrix, positive_int, real_scalar, symmetric_psd

__all__ = ["FIRST_STAGE_FORMS", "TERMINAL_FORMS", "Level", "P4Data", "P4Solution"]

TERMINAL_FORMS = ("union", "facet", "mean")
#: forms of the chance constraints whose covariance is data (i = 1 states, i = 0 input): (6.14) or (6.15)
FIRST_STAGE_FORMS = ("exact", "linearised")


class Level(enum.Enum):
    """Constraint structure of the problems solved by Algorithm 1."""

    P3 = 0
    P3p = 1
    P3pp = 3
    P3ppp = 4
    P3iv = 5
    P3v = 6


@dataclass(frozen=True, eq=False)
class P4Data:
    """Problem data of P4 (unscaled, SI units of the model).

    Parameters
    ----------
    A, B, F : arrays (n, n), (n, m), (n, q)
        Discrete model ``x+ = A x + B u + F w``.
    W : (q, q) array
        Noise covariance (``W = 0`` allowed: deterministic case).
    Q, R, S : arrays
        Stage weights and terminal weight (S = P of (6.16) for the ISS result).
    N : int
        Horizon.
    Bx, xmax : (r, n), (r,)
        State chance constraints ``P(Bx[j] x(i) >= xmax[j]) <= px[j]``, i = 1..N.
    Cu, umax : (s, m), (s,)
        Input chance constraints ``P(Cu[j] u(i) >= umax[j]) <= pu[j]``, i = 0..N-1.
    Hf, hf : (f, n), (f,), optional
        Terminal set ``{x : Hf x <= hf}`` (rows with ``hf > 0``: the origin inside).
    p_xf : float
        Terminal probability (6.4).
    eps : float
        Linearisation knob of (6.15), ``0 < eps <= 1``.
    stability : bool
        Include the stability constraint (6.33).
    formulation : {"joint", "equality", "reduced", "thesis"}
        How the covariance LMIs are written (same optimum; see the module notes).
    eta : float
        Regularisation of the process noise in scaled coordinates: ``F W F' + eta I``
        at every step (so ``X(i) >= eta I``).
    x_scale, u_scale : arrays, optional
        Scales ``Tx``, ``Tu`` (default: from the constraint bounds and the
        steady-state covariance).
    feedback_horizon : int, optional
        Optimise the gains ``K(1..Nk)`` only and use ``K_LQ`` for ``K(Nk+1..N-1)``
        (``None``: all gains free, Problem P4 as in the thesis). The covariance after
        ``Nk`` then follows (6.7) as an affine expression, without LMIs: a restriction
        of P4 (every plan it finds is feasible for P4, its optimum is no better),
        several times faster for small ``Nk``.
    terminal_form : {"union", "facet", "mean"}
        Form of the terminal chance constraint (6.4) (module notes); ``"union"`` by default
        (conservative; studies choose, the chapter 6 study records its choice).
    first_stage : {"exact", "linearised"}
        Form of the chance constraints whose covariance is data (the states at i = 1, the input
        at i = 0): exact (6.14) or linearised (6.15) (module notes).
    state_error_cov : (n, n) array, optional
        ``P_e``: covariance of an error ``e`` orthogonal to the planned state, so that the constrained
        state is ``x(i) = xhat(i) + e(i)`` with ``Cov(x(i)) = X(i) + P_e`` at every ``i >= 1`` (the
        output-feedback SMPC, :mod:`smpc.output_feedback`: ``xhat`` the Kalman estimate, ``P_e`` its
        error covariance). It enters only the right sides of the state and terminal chance rows,
        ``rx - kx diag(Bx P_e Bx')``, the variance of (6.14) at ``i = 1``, and
        ``rf - kf diag(Hf P_e Hf')`` (:meth:`P4Problem.kappas`, :meth:`P4Problem.terminal_rows`): data,
        the structure of P4 is unchanged. ``None`` (default): perfect state information, as in the thesis.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    F: NDArray[np.float64]
    W: NDArray[np.float64]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    S: NDArray[np.float64]
    N: int
    Bx: NDArray[np.float64]
    xmax: NDArray[np.float64]
    Cu: NDArray[np.float64]
    umax: NDArray[np.float64]
    Hf: NDArray[np.float64] | None = None
    hf: NDArray[np.float64] | None = None
    p_xf: float = 0.6
    eps: float = 0.2
    stability: bool = True
    formulation: str = "joint"
    eta: float = 1e-6
    x_scale: NDArray[np.float64] | None = None
    u_scale: NDArray[np.float64] | None = None
    feedback_horizon: int | None = None
    terminal_form: str = "union"
    first_stage: str = "exact"
    state_error_cov: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.terminal_form not in TERMINAL_FORMS:
            raise ValidationError("terminal_form", f"expected one of {TERMINAL_FORMS}, got {self.terminal_form!r}")
        if self.first_stage not in FIRST_STAGE_FORMS:
            raise ValidationError("first_stage", f"expected one of {FIRST_STAGE_FORMS}, got {self.first_stage!r}")
        A = as_matrix("A", self.A)
        n = A.shape[0]
        B = as_matrix("B", self.B, rows=n)
        m = B.shape[1]
        F = as_matrix("F", self.F, rows=n)
        q = F.shape[1]
        W = symmetric_psd("W", self.W, size=q)
        Q = symmetric_psd("Q", self.Q, size=n)
        R = symmetric_psd("R", self.R, size=m, definite=True)
        S = symmetric_psd("S", self.S, size=n)
        N = positive_int("N", self.N, minimum=2)
        Bx = as_matrix("Bx", np.reshape(self.Bx, (-1, n)), cols=n)
        xmax = np.asarray(self.xmax, dtype=float).reshape(-1)
        if xmax.shape != (Bx.shape[0],):
            raise ValidationError("xmax", f"expected {Bx.shape[0]} bounds (one per row of Bx), got {xmax.size}")
        Cu = as_matrix("Cu", np.reshape(self.Cu, (-1, m)), cols=m)
        umax = np.asarray(self.umax, dtype=float).reshape(-1)
        if umax.shape != (Cu.shape[0],):
            raise ValidationError("umax", f"expected {Cu.shape[0]} bounds (one per row of Cu), got {umax.size}")
        for name, v in (("xmax", xmax), ("umax", umax)):
            if np.any(v <= 0) or not np.all(np.isfinite(v)):
                raise ValidationError(name, "the linearised tightening (6.15) needs finite bounds > 0 (write a lower "
                                            "bound x >= -a as P(-x >= a))")
        eps = real_scalar("eps", self.eps, positive=True, high=1.0)
        p_xf = real_scalar("p_xf", self.p_xf, positive=True, high=1.0)
        if self.formulation not in ("reduced", "thesis", "joint", "equality"):
            raise ValidationError("formulation", f"expected 'joint', 'equality', 'reduced' or 'thesis', got {self.formulation!r}")
        real_scalar("eta", self.eta, nonnegative=True)
        if self.feedback_horizon is not None:
            fh = positive_int("feedback_horizon", self.feedback_horizon)
            if fh > N - 1:
                raise ValidationError("feedback_horizon", f"must be <= N - 1 = {N - 1}, got {fh}")
        set_ = object.__setattr__
        if self.state_error_cov is not None:
            set_(self, "state_error_cov", symmetric_psd("state_error_cov", self.state_error_cov, size=n))
        checked = dict(A=A, B=B, F=F, W=W, Q=Q, R=R, S=S, N=N, Bx=Bx, xmax=xmax, Cu=Cu, umax=umax, eps=eps, p_xf=p_xf)
        for key, value in checked.items():
            set_(self, key, value)
        if (self.Hf is None) != (self.hf is None):
            raise ValidationError("Hf", "give both Hf and hf, or neither")
        if self.Hf is not None:
            Hf = as_matrix("Hf", self.Hf, cols=n)
            hf = np.asarray(self.hf, dtype=float).reshape(-1)
            if hf.shape != (Hf.shape[0],):
                raise ValidationError("hf", f"expected {Hf.shape[0]} values, got {hf.size}")
            if np.any(hf <= 0):
                raise ValidationError("hf", "the terminal set must contain the origin in its interior (hf > 0)")
            set_(self, "Hf", Hf)
            set_(self, "hf", hf)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]


@dataclass(frozen=True)
class P4Solution:
    """Solution of one P4 level (unscaled).

    Attributes
    ----------
    status : SolverStatus
    ubar : (N, m) array
    K : (N, m, n) array
        ``K(0) = 0``, ``K(i) = G(i) X(i)^-1``.
    xbar : (N+1, n) array
    X : (N+1, n, n) array
    U : (N, m, m) array
    objective : float
        The cost (6.8) of the plan (mean + variance, unscaled).
    mean_cost : float
        ``Jm`` (6.9): the ``V(x(t))`` of (6.18).
    solve_time_s : float
        Wall time of the solve (cvxpy + solver).
    raw_status : str
    """

    status: SolverStatus
    ubar: NDArray[np.float64] | None
    K: NDArray[np.float64] | None
    xbar: NDArray[np.float64] | None
    X: NDArray[np.float64] | None
    U: NDArray[np.float64] | None
    objective: float
    mean_cost: float
    solve_time_s: float
    raw_status: str
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """An answer with a plan (optimal or inaccurate)."""
        return self.status in (SolverStatus.OPTIMAL, SolverStatus.INACCURATE) and self.ubar is not None
