"""The chapter 6 SMPC on the C structured solver as the primary of :func:`rt.loop.run_loop` (issue 15).

:class:`Chapter6SDPC` is a picklable factory (as :class:`experiments.rt_primaries.Chapter6SDP`): in the
primary's child process it builds the chapter 6 :class:`smpc.stochastic.StochasticMPC` and returns it
compiled, :class:`experiments.compiled_sdp.CompiledStochasticMPC` (the structured P4 solver and
Algorithm 1 with the stability memory in C, :mod:`rt.sdp_codegen`; the library cached by the hash of data
and sources), a Controller whose step is one ``smpc_sdp_ctrl_step`` call through ctypes: exit codes 0-6 are
OPTIMAL, 7 (no level gave a plan) INFEASIBLE so that the loop's fallback answers, as for the Python
StochasticMPC, 8 (non-finite state) ERROR. ``smpc rt run --primary sdp-c``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from experiments.compiled_sdp import CompiledStochasticMPC
from experiments.rt_primaries import Chapter6SDP

__all__ = ["Chapter6SDPC"]


@dataclass(frozen=True)
class Chapter6SDPC(Chapter6SDP):
    """Build the chapter 6 SMPC in C: the fields of :class:`Chapter6SDP` (``Ts`` [s], ``W`` [(N m)^2];
    ``warm_up``: one untimed step at ``[theta0, 0, 0, 0]``, then ``reset()``)."""

    def __call__(self) -> CompiledStochasticMPC:
        from experiments.chapter6 import Chapter6Config, build_controllers

        ctrl = CompiledStochasticMPC(build_controllers(Chapter6Config(Ts=float(self.Ts), W=float(self.W)))["smpc"])
        if self.warm_up:
            ctrl.step(np.array([self.theta0, 0.0, 0.0, 0.0]))
            ctrl.reset()
        return ctrl
