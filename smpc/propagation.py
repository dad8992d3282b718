"""Mean and covariance propagation (6.6), (6.7), the expected cost (6.8)-(6.10), and a Monte Carlo ensemble.

Model (6.1) and control law (6.5)::

    x(k+1) = A x(k) + B u(k) + F w(k),        w zero-mean white, E[w w'] = W
    u(k)   = ubar(k) + K(k) (x(k) - xbar(k))

with the gains in the project's ``u = K x`` convention (closed loop ``A + B K``, as in
:mod:`smpc.lqr` and chapter 6). Then, for ``i = 0..N-1`` (``i`` counts from the current time
``t``)::

    xbar(i+1) = A xbar(i) + B ubar(i)                                   (6.6)
    X(i+1)    = (A + B K(i)) X(i) (A + B K(i))' + F W F'                (6.7)
    U(i)      = K(i) X(i) K(i)'                                          (6.24)

from ``xbar(0) = x`` and ``X(0) = X0`` (the thesis's ``X(t) = 0``: the state is measured, which is
also why ``K(t)`` has no effect and is set to zero there). These are exact for any zero-mean
white noise with covariance ``W``, Gaussian or not; :func:`simulate_ensemble` is the Monte Carlo
ground truth that the tests compare them against.

Array conventions: sequences are time-major, ``ubar (N, m)``, ``K (N, m, n)``, ``xbar (N+1, n)``,
``X (N+1, n, n)``, ``U (N, m, m)``; an ensemble's samples are ``(time, sample, component)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.validation import as_matrix, positive_int, symmetric_psd

__all__ = [
    "Propagation",
    "ExpectedCost",
    "propagate",
    "constant_gain",
    "expected_cost",
    "NoiseSampler",
    "GaussianNoise",
    "UniformNoise",
    "RademacherNoise",
    "Ensemble",
    "simulate_ensemble",
]


# --------------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------------
def _ro(a: ArrayLike) -> NDArray[np.float64]:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def _as_weight(name: str, value: ArrayLike, size: int, *, definite: bool = False) -> NDArray[np.float64]:
    """A symmetric PSD ``size x size`` matrix; a plain number stands for ``1 x 1``."""
    if np.ndim(value) == 0 and not isinstance(value, bool):
        try:
            value = np.array([[float(value)]])  # type: ignore[arg-type]
        except (TypeError, ValueError):
            pass
    return symmetric_psd(name, value, size=size, definite=definite)


def _check_model(A: ArrayLike, B: ArrayLike, F: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    A = as_matrix("A", A)
    if A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise ValidationError("A", f"expected a nonempty square matrix, got shape {A.shape}")
    n = A.shape[0]
    B = as_matrix("B", B, rows=n)
    if B.shape[1] == 0:
        raise ValidationError("B", "the system needs at least one input")
    F = as_matrix("F", F, rows=n)
    return A, B, F


def _vector(name: str, value: ArrayLike, size: int) -> NDArray[np.float64]:
    try:
        v = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a real vector, got {type(value).__name__}") from exc
    if v.ndim == 2 and 1 in v.shape:
        v = v.reshape(-1)
    if v.shape != (size,):
        raise ValidationError(name, f"expected a vector of {size} entries, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValidationError(name, "all entries must be finite")
    return v


def _check_sequences(ubar: ArrayLike, K: ArrayLike, n: int, m: int) -> tuple[NDArray, NDArray]:
    try:
        u = np.array(ubar, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError("ubar", f"expected a real (N, m) array, got {type(ubar).__name__}") from exc
    if u.ndim == 1 and m == 1:
        u = u[:, None]
    if u.ndim != 2 or u.shape[1] != m or u.shape[0] == 0:
        raise ValidationError("ubar", f"expected shape (N, {m}) with N >= 1, got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValidationError("ubar", "all entries must be finite")
    N = u.shape[0]
    try:
        Kk = np.array(K, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError("K", f"expected a real (N, m, n) array, got {type(K).__name__}") from exc
    if Kk.shape != (N, m, n):
        raise ValidationError("K", f"expected shape (N, m, n) = ({N}, {m}, {n}) (one gain per step of ubar), "
                                   f"got {Kk.shape}; use constant_gain(K, N) for a fixed gain")
    if not np.all(np.isfinite(Kk)):
        raise ValidationError("K", "all entries must be finite")
    return u, Kk


def constant_gain(K: ArrayLike, N: int, *, known_initial_state: bool = True) -> NDArray[np.float64]:
    """The gain sequence ``(N, m, n)`` that repeats ``K (m, n)``.

    With ``known_initial_state`` (default), ``K(0) = 0`` as in the thesis (section 6.2: at
    ``k = t`` the state is measured, ``x(t) = xbar(t)``, so ``K(t)`` is set to zero).
    """
    K = as_matrix("K", K)
    N = positive_int("N", N)
    seq = np.repeat(K[None, :, :], N, axis=0)
    if known_initial_state:
        seq[0] = 0.0
    return _ro(seq)


# --------------------------------------------------------------------------------------------
# propagation and cost
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ExpectedCost:
    """The expected cost (6.3) split as (6.8): ``J = Jm + Jv``.

    Attributes
    ----------
    Jm : float
        Mean part (6.9): ``sum_{i<N} xbar'Q xbar + ubar'R ubar + xbar(N)'S xbar(N)``.
    Jv : float
        Variance part (6.10): ``sum_{i<N} tr(Q X(i)) + tr(K'RK X(i)) + tr(S X(N))``
        (``tr(K'RK X) = tr(R U)`` with ``U = K X K'``).
    total : float
        ``Jm + Jv``.
    """

    Jm: float
    Jv: float
    total: float


@dataclass(frozen=True, eq=False)
class Propagation:
    """Predicted mean and covariance of states and inputs under (6.5), from :func:`propagate`.

    Attributes
    ----------
    xbar : (N+1, n) array
        State mean (6.6), ``xbar[0] = x``.
    X : (N+1, n, n) array
        State covariance (6.7), ``X[0] = X0`` (zero when the state is measured).
    ubar : (N, m) array
        Input mean (the open-loop part of (6.5)).
    K : (N, m, n) array
        Feedback gains (``u = ubar + K (x - xbar)``).
    U : (N, m, m) array
        Input covariance (6.24), ``U[i] = K[i] X[i] K[i]'``.
    """

    xbar: NDArray[np.float64]
    X: NDArray[np.float64]
    ubar: NDArray[np.float64]
    K: NDArray[np.float64]
    U: NDArray[np.float64]

    @property
    def N(self) -> int:
        """Horizon (number of inputs)."""
        return int(self.ubar.shape[0])

    def state_variance(self, direction: ArrayLike) -> NDArray[np.float64]:
        """``b' X(i) b`` for ``i = 0..N``: the variance of ``b'x(i)`` entering (6.13)-(6.15)."""
        b = _vector("direction", direction, self.xbar.shape[1])
        return np.einsum("j,ijk,k->i", b, self.X, b)

    def input_variance(self, direction: ArrayLike) -> NDArray[np.float64]:
        """``c' U(i) c`` for ``i = 0..N-1``."""
        c = _vector("direction", direction, self.ubar.shape[1])
        return np.einsum("j,ijk,k->i", c, self.U, c)

    def cost(self, Q: ArrayLike, R: ArrayLike, S: ArrayLike) -> ExpectedCost:
        """Expected cost (6.3) = (6.9) + (6.10); see :func:`expected_cost`."""
        return expected_cost(self, Q, R, S)


def propagate(A: ArrayLike, B: ArrayLike, F: ArrayLike, W: ArrayLike, x0: ArrayLike, ubar: ArrayLike,
              K: ArrayLike, X0: ArrayLike | None = None) -> Propagation:
    """Mean (6.6) and covariance (6.7) of the state under the law (6.5) for given ``ubar`` and ``K``.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    F : (n, q) array
        Disturbance input matrix of (6.1).
    W : (q, q) array
        Noise covariance (a plain number when ``q = 1``), symmetric PSD.
    x0 : (n,) array
        Current (measured) state, ``xbar(0)``.
    ubar : (N, m) array
        Mean inputs (a 1-D array when ``m = 1``).
    K : (N, m, n) array
        Gains of (6.5), ``u = ubar + K (x - xbar)``; see :func:`constant_gain`.
    X0 : (n, n) array, optional
        Initial covariance; zero (the thesis's ``X(t) = 0``) when omitted.

    Returns
    -------
    Propagation
        Read-only arrays; each ``X[i]`` is symmetrised.

    Raises
    ------
    ValidationError
        Naming ``A``, ``B``, ``F``, ``W``, ``x0``, ``ubar``, ``K`` or ``X0``.
    """
    A, B, F = _check_model(A, B, F)
    n, m, q = A.shape[0], B.shape[1], F.shape[1]
    W = _as_weight("W", W, q)
    x = _vector("x0", x0, n)
    u, Kk = _check_sequences(ubar, K, n, m)
    N = u.shape[0]
    X = np.zeros((n, n)) if X0 is None else np.array(symmetric_psd("X0", X0, size=n))
    FWF = F @ W @ F.T
    xbar = np.empty((N + 1, n))
    Xs = np.empty((N + 1, n, n))
    U = np.empty((N, m, m))
    xbar[0], Xs[0] = x, X
    for i in range(N):
        Acl = A + B @ Kk[i]
        U[i] = Kk[i] @ Xs[i] @ Kk[i].T
        U[i] = 0.5 * (U[i] + U[i].T)
        xbar[i + 1] = A @ xbar[i] + B @ u[i]
        Xn = Acl @ Xs[i] @ Acl.T + FWF
        Xs[i + 1] = 0.5 * (Xn + Xn.T)
    return Propagation(_ro(xbar), _ro(Xs), _ro(u), _ro(Kk), _ro(U))


def expected_cost(prop: Propagation, Q: ArrayLike, R: ArrayLike, S: ArrayLike) -> ExpectedCost:
    """Expected cost (6.3) of a propagated plan: ``Jm`` (6.9) plus ``Jv`` (6.10).

    ``E[x'Qx] = xbar'Q xbar + tr(Q X)`` and, under (6.5), ``E[u'Ru] = ubar'R ubar + tr(R K X K')``,
    so (6.3) splits exactly into the mean part (6.9) and the trace part (6.10).

    Parameters
    ----------
    prop : Propagation
    Q : (n, n) array
        State weight, symmetric PSD.
    R : (m, m) array
        Input weight, symmetric PSD (a plain number when ``m = 1``).
    S : (n, n) array
        Terminal weight, symmetric PSD (``S = P`` of (6.16) in the thesis).
    """
    n, m = prop.xbar.shape[1], prop.ubar.shape[1]
    Q = _as_weight("Q", Q, n)
    R = _as_weight("R", R, m)
    S = _as_weight("S", S, n)
    xb, ub = prop.xbar, prop.ubar
    Jm = float(np.einsum("ij,jk,ik->", xb[:-1], Q, xb[:-1]) + np.einsum("ij,jk,ik->", ub, R, ub)
               + xb[-1] @ S @ xb[-1])
    Jv = float(np.einsum("jk,ikj->", Q, prop.X[:-1]) + np.einsum("jk,ikj->", R, prop.U)
               + np.trace(S @ prop.X[-1]))
    return ExpectedCost(Jm, Jv, Jm + Jv)


# --------------------------------------------------------------------------------------------
# noise samplers
# --------------------------------------------------------------------------------------------
@runtime_checkable
class NoiseSampler(Protocol):
    """Zero-mean white noise with covariance ``W``: ``sampler(rng, size) -> array of shape size + (q,)``."""

    W: NDArray[np.float64]

    def __call__(self, rng: np.random.Generator, size: tuple[int, ...]) -> NDArray[np.float64]: ...


def _psd_sqrt(W: NDArray) -> NDArray:
    """``L`` with ``L L' = W`` for a symmetric PSD (possibly singular) ``W``."""
    lam, V = np.linalg.eigh(W)
    return V * np.sqrt(np.clip(lam, 0.0, None))


@dataclass(frozen=True, eq=False)
class _LinearNoise:
    """``w = L z`` with ``z`` i.i.d. zero-mean, unit-variance entries and ``L L' = W``."""

    W: NDArray[np.float64]

    def __post_init__(self) -> None:
        W = _as_weight("W", self.W, np.atleast_2d(np.asarray(self.W, dtype=float)).shape[0])
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "_L", _psd_sqrt(np.asarray(W)))

    @property
    def q(self) -> int:
        return int(self.W.shape[0])

    def _z(self, rng: np.random.Generator, size: tuple[int, ...]) -> NDArray:  # pragma: no cover - abstract
        """Unit-variance samples of the shape ``size``; each concrete sampler defines it."""
        raise TypeError(f"{type(self).__name__} is abstract: use GaussianNoise, UniformNoise or RademacherNoise")

    def __call__(self, rng: np.random.Generator, size: tuple[int, ...]) -> NDArray[np.float64]:
        z = self._z(rng, tuple(size) + (self.q,))
        return z @ self._L.T  # type: ignore[attr-defined]


class GaussianNoise(_LinearNoise):
    """Gaussian ``N(0, W)`` noise (unbounded)."""

    def _z(self, rng: np.random.Generator, size: tuple[int, ...]) -> NDArray:
        return rng.standard_normal(size)


class UniformNoise(_LinearNoise):
    """Bounded noise ``w = L z``, ``z_j`` i.i.d. uniform on ``[-sqrt(3), sqrt(3)]`` (unit variance).

    Bounded as Assumption 1 (6.22) requires: ``|w|_inf <= sqrt(3) max_i sum_j |L_ij|``.
    """

    def _z(self, rng: np.random.Generator, size: tuple[int, ...]) -> NDArray:
        return rng.uniform(-np.sqrt(3.0), np.sqrt(3.0), size)


class RademacherNoise(_LinearNoise):
    """Bounded two-point noise ``w = L z``, ``z_j = +-1`` with probability 1/2 each (unit variance).

    For ``q = 1`` this is Cantelli's extremal distribution at ``p = 1/2`` (the bound (6.14) is
    attained).
    """

    def _z(self, rng: np.random.Generator, size: tuple[int, ...]) -> NDArray:
        return rng.choice(np.array([-1.0, 1.0]), size=size)


# --------------------------------------------------------------------------------------------
# Monte Carlo ensemble
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Ensemble:
    """Closed-loop realisations of (6.1) under (6.5), from :func:`simulate_ensemble`.

    Attributes
    ----------
    x : (N+1, S, n) array
        States, time-major (``x[i]`` holds the ``S`` samples of ``x(i)``).
    u : (N, S, m) array
        Applied inputs ``ubar(i) + K(i) (x(i) - xbar(i))``.
    w : (N, S, q) array
        Noise realisations.
    """

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    w: NDArray[np.float64]

    @property
    def n_samples(self) -> int:
        return int(self.x.shape[1])

    def mean(self) -> NDArray[np.float64]:
        """Empirical state mean ``(N+1, n)``."""
        return self.x.mean(axis=1)

    def covariance(self, ddof: int = 1) -> NDArray[np.float64]:
        """Empirical state covariance ``(N+1, n, n)`` about the empirical mean."""
        d = self.x - self.x.mean(axis=1, keepdims=True)
        return np.einsum("isj,isk->ijk", d, d) / (self.n_samples - ddof)

    def input_mean(self) -> NDArray[np.float64]:
        """Empirical input mean ``(N, m)``."""
        return self.u.mean(axis=1)

    def input_covariance(self, ddof: int = 1) -> NDArray[np.float64]:
        """Empirical input covariance ``(N, m, m)``."""
        d = self.u - self.u.mean(axis=1, keepdims=True)
        return np.einsum("isj,isk->ijk", d, d) / (self.n_samples - ddof)

    def cost(self, Q: ArrayLike, R: ArrayLike, S: ArrayLike) -> NDArray[np.float64]:
        """Realised cost of each sample, the quantity whose mean is (6.3): ``(S,)``."""
        n, m = self.x.shape[2], self.u.shape[2]
        Q = _as_weight("Q", Q, n)
        R = _as_weight("R", R, m)
        Sm = _as_weight("S", S, n)
        xs, xN = self.x[:-1], self.x[-1]
        return (np.einsum("isj,jk,isk->s", xs, Q, xs) + np.einsum("isj,jk,isk->s", self.u, R, self.u)
                + np.einsum("sj,jk,sk->s", xN, Sm, xN))


def simulate_ensemble(A: ArrayLike, B: ArrayLike, F: ArrayLike, x0: ArrayLike, ubar: ArrayLike, K: ArrayLike,
                      xbar: ArrayLike, noise: ArrayLike | NoiseSampler | Callable, n_samples: int,
                      rng: np.random.Generator | int | None = None) -> Ensemble:
    """Simulate (6.1) with the law (6.5) for many noise realisations at once (vectorised over samples).

    Parameters
    ----------
    A, B, F : arrays
        Model (6.1).
    x0 : (n,) or (S, n) array
        Initial state: one known state for every sample, or one per sample (to check a
        propagation started from ``X0 != 0``).
    ubar : (N, m) array
    K : (N, m, n) array
    xbar : (N+1, n) or (N, n) array
        The mean trajectory used in the feedback ``u = ubar + K (x - xbar)``, normally
        ``propagate(...).xbar``.
    noise : (q, q) array, float or NoiseSampler
        A covariance ``W`` (Gaussian noise) or a sampler ``noise(rng, size) -> size + (q,)``
        such as :class:`UniformNoise` or :class:`RademacherNoise`.
    n_samples : int
        Number ``S`` of realisations (ignored in favour of ``x0.shape[0]`` being equal to it when
        ``x0`` is ``(S, n)``; a mismatch is an error).
    rng : numpy Generator, int or None
        Random source (or its seed).

    Returns
    -------
    Ensemble
    """
    A, B, F = _check_model(A, B, F)
    n, m, q = A.shape[0], B.shape[1], F.shape[1]
    u, Kk = _check_sequences(ubar, K, n, m)
    N = u.shape[0]
    S = positive_int("n_samples", n_samples, minimum=2)
    xb = np.array(xbar, dtype=float)
    if xb.ndim != 2 or xb.shape[1] != n or xb.shape[0] not in (N, N + 1):
        raise ValidationError("xbar", f"expected shape ({N + 1}, {n}) or ({N}, {n}), got {xb.shape}")
    x0a = np.array(x0, dtype=float)
    if x0a.ndim == 1:
        x0a = np.broadcast_to(_vector("x0", x0a, n), (S, n))
    elif x0a.shape != (S, n):
        raise ValidationError("x0", f"expected shape ({n},) or (n_samples, n) = ({S}, {n}), got {x0a.shape}")
    if not np.all(np.isfinite(x0a)):
        raise ValidationError("x0", "all entries must be finite")
    if isinstance(noise, NoiseSampler) or (callable(noise) and not isinstance(noise, np.ndarray)):
        sampler = noise
    else:
        sampler = GaussianNoise(_as_weight("noise", noise, q))
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    w = np.asarray(sampler(gen, (N, S)), dtype=float)
    if w.shape != (N, S, q):
        raise ValidationError("noise", f"the sampler returned shape {w.shape}, expected {(N, S, q)}")
    x = np.empty((N + 1, S, n))
    us = np.empty((N, S, m))
    x[0] = x0a
    for i in range(N):
        us[i] = u[i] + (x[i] - xb[i]) @ Kk[i].T
        x[i + 1] = x[i] @ A.T + us[i] @ B.T + w[i] @ F.T
    return Ensemble(_ro(x), _ro(us), _ro(w))
