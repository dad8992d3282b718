"""The ``jax`` runner: :mod:`smpc.montecarlo.jax_runner` for fixed-computation controllers (a saturated
linear law, e.g. LQR, with a steady-state Kalman filter or the true state) on a linear plant.

Runs are simulated in batches of the study's fixed group size (default :func:`jax_chunk`, recorded in
study.json); run ``i`` is always in batch ``i // chunk``, padded, so that resumed or extended studies
are bit-identical; batches are pipelined (one computes while the next one's inputs are drawn) and
each batch's runs are stored as it ends.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any, Iterator

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.montecarlo.builtins import linear_feedback_of
from smpc.montecarlo.loop import ClosedLoop, RunRecord
from smpc.montecarlo.runners.base import RunContext
from smpc.montecarlo.tasks import filter_gain, fixed_groups, loop_sizes, padded_inputs

if TYPE_CHECKING:
    from smpc.montecarlo.resolved import ResolvedStudy

__all__ = ["JAX_CHUNK", "JAX_CHUNK_MAX", "JaxRunner", "jax_batches", "jax_chunk"]

JAX_CHUNK = 256  #: smallest default runs per JAX batch (see :func:`jax_chunk`)
JAX_CHUNK_MAX = 2048  #: largest default runs per JAX batch
_NA = list(SolverStatus).index(SolverStatus.NOT_APPLICABLE)


def jax_chunk(runs: int) -> int:
    """Default JAX batch size of a new study: XLA's time per step falls with the batch (on 2 cores,
    arm LQR + Kalman: 3.8e6 steps/s at 256 runs, 6.8e6 at 2048), and four batches or more let the
    engine draw one batch's inputs while the previous one runs. 256 up to 1024 runs, then
    ``runs / 4`` up to 2048. Fixed when the study is created (study.json ``chunk_sizes``)."""
    return int(min(JAX_CHUNK_MAX, max(JAX_CHUNK, math.ceil(runs / 4))))


def jax_batches(resolved: ResolvedStudy, loop: ClosedLoop, todo: list[int],
                chunk: int) -> Iterator[tuple[int, list[int], dict[str, NDArray[np.float64]], float]]:
    """The JAX runner's batches of ``todo``, pipelined: ``(group, run indices, arrays, seconds per step)``.

    Batch ``g`` is dispatched (JAX returns at once and computes on its own threads); while it runs,
    the caller handles batch ``g - 1`` (the runner stores it) and batch ``g + 1``'s inputs are drawn.
    XLA's results depend (at rounding level) on the batch size, not on the other rows' values: run
    ``i`` is always computed in batch ``i // chunk``, at row ``i % chunk``, of a batch padded to
    ``chunk`` rows, so a resumed or extended study reproduces an uninterrupted one bit for bit.
    """
    from smpc.montecarlo.jax_runner import collect_linear_loop, dispatch_linear_loop

    study = resolved.study
    s = loop.model.system
    n, _, p, q = loop_sizes(loop, study)
    law = linear_feedback_of(loop.controller)
    assert law is not None
    L, xprior0 = filter_gain(loop)
    A, B, C, F = (np.asarray(M) for M in (s.A, s.B, s.C, s.F))

    def collect(g: int, idx: list[int], pending: Any, t0: float) -> tuple[int, list[int], dict[str, Any], float]:
        out = collect_linear_loop(pending)
        return g, idx, out, (time.perf_counter() - t0) / (len(idx) * study.steps)

    prev: tuple[int, list[int], Any, float] | None = None
    for g, idx in fixed_groups(todo, chunk):
        X0, W, V = padded_inputs(study, g, idx, chunk, n, q, p)
        t0 = time.perf_counter()
        pending = dispatch_linear_loop(A, B, C, F, law, X0, W, V, ref=loop.reference, L=L, xprior0=xprior0)
        if prev is not None:
            yield collect(*prev)
        prev = (g, list(idx), pending, t0)
    if prev is not None:
        yield collect(*prev)


class JaxRunner:
    """Batched, pipelined JAX simulation of fixed linear laws (module notes; a
    :class:`~smpc.montecarlo.runners.base.Runner`)."""

    name = "jax"
    pooled = False
    requirement = ("is not a fixed linear law on a linear plant with a steady-state filter or the true state: "
                   "it cannot run batched in JAX")

    def accepts(self, loop: ClosedLoop) -> bool:
        return (loop.model.plant is None and linear_feedback_of(loop.controller) is not None
                and (loop.feedback == "true_state" or (loop.feedback == "estimate" and loop.estimator is not None)))

    def default_chunk(self, runs: int, workers: int) -> int | None:
        return jax_chunk(runs)

    def run(self, ctx: RunContext, todo: dict[str, list[int]]) -> None:
        chunk = int(ctx.chunks[self.name])
        K = ctx.resolved.study.steps
        for name, idx_all in todo.items():
            loop = ctx.loops[name]
            C = np.asarray(loop.model.system.C)
            for g, idx, out, per_step in jax_batches(ctx.resolved, loop, idx_all, chunk):
                YT = out["x"] @ C.T
                recs = []
                for i in idx:
                    j = i - g * chunk
                    recs.append(RunRecord(i, out["x"][j], out["u"][j], out["x_hat"][j], out["y"][j], YT[j],
                                          np.full(K, _NA, dtype=np.int8), np.full(K, -1, dtype=np.int8),
                                          np.full(K, per_step), False, "").arrays())
                ctx.store.write_runs(name, recs)
                ctx.bar.update(len(idx))
