"""The JAX scan of the arm's gap family's stepped segments, the path taken where numba is missing.

:func:`stepped_segments_jax` runs the recurrence of :func:`plants.flexible_arm.gap_segments.stepped_segments_numpy`
(friction with a rigid stick, softening) as one ``jax.lax.scan``, in float64 with the same operations in the
same order; the numba kernels (:mod:`plants.flexible_arm.gap_kernels`) replaced it as the default
(``experiments/benchmarks/bench_gap_kernels.py`` measures both).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.gap_segment_config import SegmentConfig
from plants.flexible_arm.gap_slip import V_STICK, stick_or_slip, stick_start

__all__ = ["jax_ok", "stepped_kernel", "stepped_segments_jax"]


@functools.lru_cache(maxsize=1)
def jax_ok() -> bool:
    """JAX importable (a core dependency; the numpy recurrence is used otherwise)."""
    try:
        import jax

        jax.config.update("jax_enable_x64", True)
    except ImportError:  # pragma: no cover - jax is a core dependency
        return False
    return True


@functools.lru_cache(maxsize=None)
def stepped_kernel(nsub: int, has_fric: bool, has_soft: bool) -> Any:
    """The jitted scan of :func:`plants.flexible_arm.gap_segments.stepped_segments_numpy` (one compilation per
    shape and flags)."""
    import jax
    import jax.numpy as jnp

    def run(X0: Any, AdT: Any, Cm: Any, forced: Any, Ed: Any, vel: Any, Bd: Any, fr: Any, sp: Any  # jax arrays
            ) -> tuple[Any, Any]:
        b = vel @ Bd
        tau_c, tau_s, v_s = fr[0], fr[1], fr[2]
        eps, wref, g1, w1sq, shp, knee = sp[0], sp[1], sp[2], sp[3], sp[4], sp[5]

        def body(carry: tuple[Any, Any, Any], Fi: Any) -> tuple[tuple[Any, Any, Any], Any]:
            X, v, stuck = carry
            y = X @ Cm
            for j in range(nsub):
                Xn = X @ AdT + Fi[j]
                if has_soft:
                    d1 = 0.5 * (X[:, 1] + Xn[:, 1])
                    r2 = ((g1 * d1 / wref) ** 2) ** shp
                    Xn = Xn + (w1sq * d1 * eps * r2 / (1.0 + r2 ** knee) ** (1.0 / knee))[:, None] * Ed[None, :]
                if has_fric:
                    v_star = Xn @ vel
                    hold = v_star / b
                    _, sc, sgn_prev = stick_start(jnp, v, v_star, b, tau_c, stuck)
                    tf, stick = stick_or_slip(jnp, v, v_star, b, hold, sc, sgn_prev, tau_c, tau_s, v_s)
                    Xn = Xn - tf[:, None] * Bd[None, :]
                    v = v_star - b * tf
                    stuck = stick
                X = Xn
            return (X, v, stuck), y

        v0 = X0 @ vel
        (XL, _, _), Y = jax.lax.scan(body, (X0, v0, jnp.abs(v0) < V_STICK), forced)
        return jnp.swapaxes(Y, 0, 1), XL

    return jax.jit(run)


def stepped_segments_jax(c: SegmentConfig, Ad: NDArray[np.float64], Bd: NDArray[np.float64], F: NDArray[np.float64],
                         Ed: NDArray[np.float64] | None, fric: Any, soft: Any, starts: NDArray[np.int64],
                         length: int, X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`plants.flexible_arm.gap_segments.stepped_segments_numpy` as one ``jax.lax.scan`` (float64; same
    operations in the same order); ``F`` (nsub, K, n):
    :meth:`plants.flexible_arm.gap_family.ArmGapFamily._forced_increments`."""
    import jax.numpy as jnp

    n, nsub = c.n, F.shape[0]
    idx = starts[:, None] + np.arange(length)[None, :]  # (B, L)
    forced = np.ascontiguousarray(F[:, idx].transpose(2, 0, 1, 3))  # (L, nsub, B, n)
    fr = np.array(fric[:3] if fric is not None else (0.0, 0.0, 0.0), dtype=float)
    sp = np.array((*soft[:4], *soft[5:7]) if soft is not None else (0.0, 1.0, 0.0, 0.0, 1.0, 1.0), dtype=float)
    kern = stepped_kernel(int(nsub), fric is not None, soft is not None)
    Y, XL = kern(jnp.asarray(X), jnp.asarray(Ad.T), jnp.asarray(np.column_stack([c.th_row, c.wg_row])),
                 jnp.asarray(forced), jnp.asarray(Ed if Ed is not None else np.zeros(n)), jnp.asarray(c.vel_row),
                 jnp.asarray(Bd), jnp.asarray(fr), jnp.asarray(sp))
    return np.array(Y), np.array(XL)
