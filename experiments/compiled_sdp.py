"""The stochastic MPC (P4 + Algorithm 1) through the C structured solver, as a controller for studies.

:class:`CompiledStochasticMPC` wraps a :class:`smpc.stochastic.StochasticMPC`: its structured
solver's data and its Algorithm 1 (levels, probabilities, stability memory (6.33)) are exported with
:func:`rt.sdp_codegen.generate_sdp_bundle` and compiled (the sources the rig's ``--primary sdp-c``
runs), and each step is one ``smpc_sdp_ctrl_step`` call through ctypes on the controller's own C instance
(:class:`rt.sdp_binding.CStructuredSDP`: any number of them coexist in one process).
Libraries are cached as :func:`experiments.compiled_qp.cached_library` does for the QP.

It equals the Python structured path to round-off (tests/rt/test_sdp_c.py: exit codes identical on
2860 closed-loop steps, plans within 1e-9) with one documented difference: a level the C solver can
neither solve nor prove infeasible ("unknown") is relaxed, where the Python controller hands it to
Clarabel. Exit codes 0-6 -> ``OPTIMAL``; 7 (no level gave a plan: the saturated LQ law acts) ->
``INFEASIBLE``; 8 (the state was not finite: zero input) -> ``ERROR``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from experiments.compiled_qp import cached_library
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.stochastic import StochasticMPC

__all__ = ["CompiledStochasticMPC"]


def _build(ctrl: StochasticMPC) -> Path:
    """Export, compile (or reuse from the cache) and return ``libsmpc_sdp.so`` for ``ctrl``."""
    import json

    from rt.sdp_codegen import SDP_SOURCES, SDP_TEMPLATE_FILES, compile_sdp_shared, generate_sdp_bundle

    def generate(tmp: Path) -> str:
        generate_sdp_bundle(ctrl.problem.primary, tmp, ctrl)
        return str(json.loads((tmp / "sdp_bundle.json").read_text())["sdp_data_sha256"])

    sources = sorted(set(SDP_SOURCES) | {f for f in SDP_TEMPLATE_FILES if f.endswith(".h")})
    return cached_library(generate, sources, compile_sdp_shared, "libsmpc_sdp.so", {"kind": "sdp"})


class CompiledStochasticMPC:
    """``base`` (a StochasticMPC with ``solver="structured"``) answered by its C Algorithm 1.

    A :class:`smpc.controllers.Controller`: ``Ts``, ``n_inputs``, ``reset()``, ``step(x, ref)``;
    ``solve_time_s`` is the time inside C (``smpc_sdp_ctrl_step``'s own clock); ``info``: ``solves``,
    ``unknown_levels``, ``iterations``, ``level``.
    """

    def __init__(self, base: StochasticMPC) -> None:
        from rt.sdp_binding import CStructuredSDP

        if not isinstance(base, StochasticMPC):
            raise ValidationError("base", f"expected a StochasticMPC, got {type(base).__name__}")
        if base.config.solver.lower() != "structured":
            raise ValidationError("base", f"expected solver='structured' (what the C code implements), got {base.config.solver!r}")
        self.base = base
        self.Ts = base.Ts
        self.n_inputs = base.n_inputs
        self.c = CStructuredSDP(_build(base))

    def reset(self) -> None:
        self.c.reset()

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        if ref is not None and np.any(np.asarray(ref, dtype=float) != 0):
            raise ValidationError("ref", "the stochastic MPC regulates to the origin (ref must be 0)")
        s = self.c.step(np.asarray(x, dtype=float).reshape(-1))
        status = SolverStatus.OPTIMAL if s.exit_code <= 6 else (SolverStatus.INFEASIBLE if s.exit_code == 7
                                                                else SolverStatus.ERROR)
        return StepResult(np.asarray(s.u, dtype=float), status, float(s.solve_s), int(s.exit_code), None,
                          {"solves": int(s.solves), "unknown_levels": int(s.unknown), "iterations": int(s.iterations),
                           "level": int(s.level)})
