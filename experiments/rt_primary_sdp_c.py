"""The chapter 6 SMPC on the C structured solver as the primary of :func:`rt.loop.run_loop` (issue 15).

:class:`Chapter6SDPC` is a picklable factory (as :class:`experiments.rt_primaries.Chapter6SDP`): in the
primary's child process it builds the chapter 6 :class:`smpc.stochastic.StochasticMPC`, generates
and compiles its C bundle (:mod:`rt.sdp_codegen`: the structured P4 solver and Algorithm 1 with the
stability memory) and returns :class:`CSDPController`, a Controller (``step``, ``reset``) whose step
is one ``smpc_sdp_step`` call through ctypes. ``smpc rt run --primary sdp-c``.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from experiments.rt_primaries import Chapter6SDP
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError

__all__ = ["CSDPController", "Chapter6SDPC"]


class CSDPController:
    """A Controller around :class:`rt.sdp_binding.CStructuredSDP` (Algorithm 1 in C).

    ``step`` returns the C command with ``status`` OPTIMAL for exit codes 0-6 (a certified plan),
    INFEASIBLE for 7 (no level gave a plan: the loop's fallback answers, as for the Python
    StochasticMPC) and ERROR for 8 (non-finite state); ``solve_time_s`` is the time inside C.
    """

    def __init__(self, c: Any, n_inputs: int, workdir: tempfile.TemporaryDirectory) -> None:
        self.c = c
        self.n_inputs = int(n_inputs)
        self._workdir = workdir  # the bundle's directory lives as long as the controller

    def reset(self) -> None:
        self.c.reset()

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        if ref is not None and np.any(np.asarray(ref, dtype=float) != 0):
            raise ValidationError("ref", "the C SMPC regulates to the origin")
        s = self.c.step(np.asarray(x, dtype=float).reshape(-1))
        status = SolverStatus.OPTIMAL if s.exit_code <= 6 else (SolverStatus.INFEASIBLE if s.exit_code == 7
                                                                else SolverStatus.ERROR)
        return StepResult(s.u, status, s.solve_s, s.exit_code, None,
                          {"solves": s.solves, "unknown_levels": s.unknown, "iterations": s.iterations})


@dataclass(frozen=True)
class Chapter6SDPC(Chapter6SDP):
    """Build the chapter 6 SMPC in C: the fields of :class:`Chapter6SDP` (``Ts`` [s], ``W`` [(N m)^2];
    ``warm_up``: one untimed step at ``[theta0, 0, 0, 0]``, then ``reset()``)."""

    def __call__(self) -> CSDPController:
        from experiments.chapter6 import Chapter6Config, build_controllers
        from rt.sdp_binding import CStructuredSDP
        from rt.sdp_codegen import compile_sdp_shared, generate_sdp_bundle

        smpc = build_controllers(Chapter6Config(Ts=float(self.Ts), W=float(self.W)))["smpc"]
        work = tempfile.TemporaryDirectory(prefix="smpc_sdp_c_")
        out = generate_sdp_bundle(smpc.problem.primary, Path(work.name), smpc)
        ctrl = CSDPController(CStructuredSDP(compile_sdp_shared(out)), smpc.n_inputs, work)
        if self.warm_up:
            ctrl.step(np.array([self.theta0, 0.0, 0.0, 0.0]))
            ctrl.reset()
        return ctrl
