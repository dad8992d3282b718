"""ISS stability constraint of the stochastic MPC: constants (6.40), (6.41) and the bound (6.33).

At time t the mean cost of the new plan must satisfy (6.19)-(6.20), combined in (6.33)::

    Vm <= min( V(x(t-1)) - lmin(Q) |x(t-1)|^2 + |x(t-1)| C1' |F w(t-1)| + C2' |F w(t-1)|^2 ,
               lmax(P) |x(t)|^2 )

where ``V(x(t-1))`` is the optimal mean cost (6.18) of the previous step and
``F w(t-1) = x(t) - A x(t-1) - B u(t-1)`` the realised disturbance (perfect
state information). Constants (6.40), (6.41) with ``L_Ac(k) = |Ac^k|``,
``L_A(k) = |A^k|``, ``L_Qc = |Qc|``, ``L_P = |P|`` (induced 2-norms)::

    C1' = sum_{k=1}^{N-1} 2 L_Ac(k) L_Qc L_A(k-1)  +  2 L_Ac(N) L_P L_A(N-1)
    C2' = L_Qc sum_{k=1}^{N-1} L_A(k-1)^2          +  L_P L_A(N-1)^2

The thesis prints ``L_A(2(k-1))`` (the norm of ``A^{2(k-1)}``) in C2'; the
bound it is used for, ``(A^j F w)' Qc (A^j F w) <= |Qc| |A^j|^2 |F w|^2``,
needs ``|A^j|^2``, which is never smaller (submultiplicativity), so we use it:
the constraint is then at least as loose as printed and the Lemma 1 argument
holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.validation import as_matrix, positive_int, symmetric_psd

__all__ = ["ISSConstants", "iss_constants", "StabilityMemory", "stability_bound"]


@dataclass(frozen=True)
class ISSConstants:
    """Constants of (6.33): ``C1p`` (6.40), ``C2p`` (6.41), ``lmin_Q``, ``lmax_P``."""

    C1p: float
    C2p: float
    lmin_Q: float
    lmax_P: float


def iss_constants(A: ArrayLike, B: ArrayLike, K_lq: ArrayLike, Q: ArrayLike, R: ArrayLike, P: ArrayLike, N: int) -> ISSConstants:
    """Constants of the stability constraint for horizon ``N`` (thesis (6.40), (6.41)).

    Parameters
    ----------
    A, B : arrays (n, n), (n, m)
        Discrete model.
    K_lq : (m, n) array
        LQ gain, convention ``u = K x`` (``Ac = A + B K``).
    Q, R, P : arrays
        Stage weights and the terminal weight P of (6.16).
    N : int
        Prediction horizon.
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    B = as_matrix("B", B, rows=n)
    K = as_matrix("K_lq", K_lq, rows=B.shape[1], cols=n)
    Q = symmetric_psd("Q", Q, size=n)
    R = symmetric_psd("R", R, size=B.shape[1])
    P = symmetric_psd("P", P, size=n)
    N = positive_int("N", N)
    Ac = A + B @ K
    Qc = Q + K.T @ R @ K
    LQc = float(np.linalg.norm(Qc, 2))
    LP = float(np.linalg.norm(P, 2))
    LA = [float(np.linalg.norm(np.linalg.matrix_power(A, k), 2)) for k in range(N + 1)]
    LAc = [float(np.linalg.norm(np.linalg.matrix_power(Ac, k), 2)) for k in range(N + 1)]
    C1 = sum(2 * LAc[k] * LQc * LA[k - 1] for k in range(1, N)) + 2 * LAc[N] * LP * LA[N - 1]
    C2 = LQc * sum(LA[k - 1] ** 2 for k in range(1, N)) + LP * LA[N - 1] ** 2
    lmin = float(np.min(np.linalg.eigvalsh(Q)))
    if lmin <= 0:
        raise ValidationError("Q", "the ISS constraint needs a positive definite Q (lambda_min(Q) > 0)")
    return ISSConstants(C1, C2, lmin, float(np.max(np.linalg.eigvalsh(P))))


@dataclass(frozen=True)
class StabilityMemory:
    """What (6.33) carries from the previous step: the state, the command and the optimal mean cost."""

    x_prev: NDArray[np.float64]
    u_prev: NDArray[np.float64]
    V_prev: float


def stability_bound(c: ISSConstants, x: ArrayLike, memory: StabilityMemory | None, A: ArrayLike, B: ArrayLike) -> tuple[float, float]:
    """Right-hand side of (6.33) and ``|F w(t-1)|`` for the current state ``x``.

    At the first step (no memory) only (6.20), ``lmax(P) |x|^2``, applies.
    """
    x = np.asarray(x, dtype=float)
    cap = c.lmax_P * float(x @ x)
    if memory is None:
        return cap, 0.0
    Fw = x - np.asarray(A) @ memory.x_prev - np.asarray(B) @ memory.u_prev
    nfw = float(np.linalg.norm(Fw))
    nx = float(np.linalg.norm(memory.x_prev))
    decrease = memory.V_prev - c.lmin_Q * nx**2 + nx * c.C1p * nfw + c.C2p * nfw**2
    return min(decrease, cap), nfw
