"""Batched runner in JAX for fixed-computation loops: a saturated linear law with an optional steady-state Kalman filter.

The same recursion as :func:`smpc.montecarlo.loop.simulate_run` on a linear plant::

    y_k      = C x_k + v_k
    x(k|k-1) = xhat0_prior (k = 0)  |  A x(k-1|k-1) + B u_{k-1}
    x(k|k)   = x(k|k-1) + L (y_k - C x(k|k-1))        (kalman; true_state: x_k)
    u_k      = clip(K (x(k|k) - ref) + u0, u_min, u_max)
    x_{k+1}  = A x_k + B u_k + F w_k

``jax.lax.scan`` over time, ``jax.vmap`` over runs, ``jax.jit`` once per array
shape (the matrices are arguments, not constants, so one compilation serves every
study of the same sizes), in float64 (``jax_enable_x64``) so that the
trajectories equal the numpy loop's to rounding (1e-10 is tested). The random
inputs are drawn by :func:`smpc.montecarlo.noise.draw_run_inputs` exactly as for
the plain loop.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from smpc.montecarlo.registry import LinearFeedback

if TYPE_CHECKING:  # jax is imported where it runs (the first batched loop), not with this module
    from jax import Array

    _Carry = tuple[Array, Array, Array, Array]  # the scan's carry: x, x posterior, previous input, first step

__all__ = ["jax_available", "batched_linear_loop", "collect_linear_loop", "dispatch_linear_loop"]


def jax_available() -> bool:
    """True when ``jax`` imports."""
    try:
        import jax  # noqa: F401
    except ImportError:  # pragma: no cover - jax is a core dependency
        return False
    return True


@functools.lru_cache(maxsize=None)
def _compiled(kalman: bool) -> Any:
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)

    def one_run(x0: Array, W: Array, V: Array, A: Array, B: Array, C: Array, F: Array, K: Array, u0: Array,
                umin: Array, umax: Array, ref: Array, L: Array, xprior0: Array) -> tuple[Array, Array, Array, Array]:
        def body(carry: _Carry, wv: tuple[Array, Array]) -> tuple[_Carry, tuple[Array, Array, Array, Array]]:
            x, xpost, u_prev, first = carry
            w, v = wv
            y = C @ x + v
            if kalman:
                xprior = jnp.where(first, xprior0, A @ xpost + B @ u_prev)
                xin = xprior + L @ (y - C @ xprior)
            else:
                xin = x
            u = jnp.clip(K @ (xin - ref) + u0, umin, umax)
            x_next = A @ x + B @ u + F @ w
            return (x_next, xin, u, jnp.asarray(False)), (x, u, xin, y)

        carry0 = (x0, jnp.zeros_like(xprior0), jnp.zeros(B.shape[1], dtype=x0.dtype), jnp.asarray(True))
        (xK, _, _, _), (X, U, XH, Y) = jax.lax.scan(body, carry0, (W, V))
        return jnp.concatenate([X, xK[None]], axis=0), U, XH, Y

    batched = jax.vmap(one_run, in_axes=(0, 0, 0) + (None,) * 11)
    return jax.jit(batched)


def dispatch_linear_loop(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64],
                         F: NDArray[np.float64], law: LinearFeedback, X0: NDArray[np.float64], W: NDArray[np.float64],
                         V: NDArray[np.float64], *, ref: NDArray[np.float64] | None = None,
                         L: NDArray[np.float64] | None = None,
                         xprior0: NDArray[np.float64] | None = None) -> tuple[Any, Any, Any, Any]:
    """Start the simulation of :func:`batched_linear_loop` and return at once (JAX's asynchronous
    dispatch): the device arrays ``(X, U, XH, Y)``, still being computed, for :func:`collect_linear_loop`.
    The caller may do other work meanwhile (the engine draws the next group's inputs); the
    computation and its result are those of :func:`batched_linear_loop`."""
    import jax.numpy as jnp

    fn = _compiled(L is not None)
    n = A.shape[0]
    p = C.shape[0]
    args = [jnp.asarray(a, dtype=jnp.float64) for a in (X0, W, V, A, B, C, F, law.K, law.u0, law.u_min, law.u_max)]
    args.append(jnp.asarray(np.zeros(n) if ref is None else ref, dtype=jnp.float64))
    args.append(jnp.asarray(np.zeros((n, p)) if L is None else L, dtype=jnp.float64))
    args.append(jnp.asarray(np.zeros(n) if xprior0 is None else xprior0, dtype=jnp.float64))
    return fn(*args)


def collect_linear_loop(pending: tuple[Any, Any, Any, Any]) -> dict[str, NDArray[np.float64]]:
    """Wait for a :func:`dispatch_linear_loop` and return its arrays as numpy (see :func:`batched_linear_loop`)."""
    X, U, XH, Y = pending
    X.block_until_ready()
    return {"x": np.asarray(X), "u": np.asarray(U), "x_hat": np.asarray(XH), "y": np.asarray(Y)}


def batched_linear_loop(A: NDArray[np.float64], B: NDArray[np.float64], C: NDArray[np.float64], F: NDArray[np.float64],
                        law: LinearFeedback, X0: NDArray[np.float64], W: NDArray[np.float64], V: NDArray[np.float64], *,
                        ref: NDArray[np.float64] | None = None, L: NDArray[np.float64] | None = None,
                        xprior0: NDArray[np.float64] | None = None) -> dict[str, NDArray[np.float64]]:
    """Simulate R runs at once.

    Parameters
    ----------
    A, B, C, F : arrays
        Discrete model (n x n, n x m, p x n, n x q).
    law : LinearFeedback
    X0 : (R, n) array
        Initial states.
    W : (R, K, q) array
        Process noise.
    V : (R, K, p) array
        Measurement noise.
    ref : (n,) array, optional
        Target state (zeros).
    L : (n, p) array, optional
        Steady-state Kalman filter gain; ``None`` feeds the true state back.
    xprior0 : (n,) array, optional
        Filter prior of the first measurement (zeros).

    Returns
    -------
    dict
        ``x`` (R, K+1, n), ``u`` (R, K, m), ``x_hat`` (R, K, n), ``y`` (R, K, p) as numpy arrays.
    """
    return collect_linear_loop(dispatch_linear_loop(A, B, C, F, law, X0, W, V, ref=ref, L=L, xprior0=xprior0))
