"""A P4 level whose solver failed is "unknown", not "infeasible": retry it along a fallback chain.

Algorithm 1 relaxes a level only when it is infeasible. A solver error (a panic, ``NumericalError``,
a time-out, a non-finite plan) says nothing about feasibility, so :class:`FallbackP4` hands such a
level to the next entry of a chain, and only when every entry fails does the level stay unknown
(Algorithm 1 then relaxes further, and the step records it).

Entries (:data:`FALLBACKS`; the default chain was chosen by measurement on the levels where the
shipped chapter 6 study's Clarabel failed, 119 levels of the seed-3 study, 4 runs: 118
``NumericalError``, 1 panic; all of them near the edge of feasibility):

``"certificate"``
    :mod:`smpc.sdp.certify`: an LP / QP relaxation that can only prove infeasibility, checked by
    our own arithmetic; proved 117 of the 119 infeasible (115 Farkas, 2 by the stability bound),
    12 ms median.
``"clarabel_equilibrated"``
    Clarabel with Ruiz equilibration on (the shipped study switches it off, which saves a third of
    the iterations on ordinary levels): answered 90 of the 119 (all infeasible), 65 ms median.
``"clarabel_plain"``
    Clarabel with equilibration off (the counterpart when the primary has it on; in the default
    chain, so that either primary setting has the other one as its retry).
``"reduced"``
    The ``"reduced"`` formulation with the primary's solver settings: answered 10 of 119.
``"scs"``
    SCS through cvxpy (first-order; answered all 119 but 5 s median each, 27 of them only
    "inaccurate"): not in the default chain, for studies that prefer an answer to time.

An entry identical to the primary (e.g. ``"clarabel_equilibrated"`` when the primary has
equilibration on) is skipped.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Sequence

from numpy.typing import ArrayLike

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.sdp.p4 import Level, P4Problem, P4Solution

__all__ = ["DEFAULT_CHAIN", "FALLBACKS", "FallbackP4", "is_unknown"]

FALLBACKS = ("certificate", "clarabel_equilibrated", "clarabel_plain", "reduced", "scs")
DEFAULT_CHAIN = ("certificate", "clarabel_equilibrated", "clarabel_plain")

#: statuses that say nothing about feasibility
_UNKNOWN = (SolverStatus.ERROR, SolverStatus.MAX_ITERATIONS)
_UNKNOWN_VALUES = frozenset(s.value for s in _UNKNOWN)


def is_unknown(sol: P4Solution) -> bool:
    """True when the answer decides nothing: an error or a cap, or an 'inaccurate' status without a plan."""
    return sol.status in _UNKNOWN or (sol.status is SolverStatus.INACCURATE and sol.ubar is None)


def _decisive(sol: P4Solution) -> bool:
    return sol.feasible or sol.status is SolverStatus.INFEASIBLE


class FallbackP4:
    """A :class:`P4Problem` (the primary) with a fallback chain for the levels it cannot decide.

    Parameters
    ----------
    primary : P4Problem
    chain : sequence of str
        Entries of :data:`FALLBACKS`, tried in order after a primary failure.
    precheck : bool
        Try the relaxation certificate *before* the primary: a level it proves infeasible is not
        handed to the SDP solver at all (the verdict the solver would give, or fail to give, near
        the edge of feasibility; the certificate never calls a feasible level infeasible).

    ``solve`` has the primary's signature and returns a :class:`P4Solution` whose ``info`` holds
    ``answered_by`` (``"primary"``, ``"precheck"``, an entry name, or ``"none"``), ``solver_errors``
    (failed solver attempts at this level, primary included; a certificate that proves nothing is
    not one), ``retries`` (fallback attempts), ``attempts`` (``(name, status, raw_status)`` per
    attempt) and ``chain_time_s`` (all of it, the precheck included).
    """

    def __init__(self, primary: P4Problem, chain: Sequence[str] = DEFAULT_CHAIN, *, precheck: bool = False) -> None:
        chain = tuple(chain)
        for c in chain:
            if c not in FALLBACKS:
                raise ValidationError("fallback_chain", f"unknown entry {c!r}; expected entries of {FALLBACKS}")
        self.primary = primary
        self.data = primary.data
        eq = primary.solver_options.get("equilibrate_enable", True)
        skip = {("clarabel_equilibrated", True), ("clarabel_plain", False)}
        self.chain = tuple(c for c in chain if not (primary.solver == "CLARABEL" and primary.data.formulation != "thesis"
                                                     and (c, eq) in skip))
        self._built: dict[str, P4Problem] = {}
        self.precheck = bool(precheck)

    def _problem(self, name: str) -> P4Problem:
        if name not in self._built:
            p = self.primary
            opts = dict(p.solver_options) if p.solver == "CLARABEL" else {}
            if name == "clarabel_equilibrated":
                self._built[name] = P4Problem(p.data, solver_options={**opts, "equilibrate_enable": True},
                                              time_limit_s=p.time_limit_s)
            elif name == "clarabel_plain":
                self._built[name] = P4Problem(p.data, solver_options={**opts, "equilibrate_enable": False},
                                              time_limit_s=p.time_limit_s)
            elif name == "reduced":
                data = dataclasses.replace(p.data, formulation="reduced")
                self._built[name] = P4Problem(data, solver=p.solver, solver_options=p.solver_options,
                                              time_limit_s=p.time_limit_s)
            else:  # scs
                self._built[name] = P4Problem(p.data, solver="SCS", time_limit_s=p.time_limit_s,
                                              solver_options={"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iters": 20000})
        return self._built[name]

    def solve(self, level: Level, x: ArrayLike, px: ArrayLike, pu: ArrayLike,
              stability_bound: float = math.inf) -> P4Solution:
        """Solve ``level`` with the primary, then the chain while the answer is unknown."""
        pre_time = 0.0
        if self.precheck:
            pre = self._attempt("certificate", level, x, px, pu, stability_bound)
            if pre.status is SolverStatus.INFEASIBLE:
                info = {**pre.info, "answered_by": "precheck", "solver_errors": 0, "retries": 0,
                        "attempts": (("precheck", pre.status.value, pre.raw_status),), "chain_time_s": pre.solve_time_s}
                return dataclasses.replace(pre, info=info)
            pre_time = pre.solve_time_s
        sol = self.primary.solve(level, x, px, pu, stability_bound)
        attempts: list[tuple[str, str, str]] = [("primary", sol.status.value, sol.raw_status)]
        answered = "primary" if _decisive(sol) else "none"
        spent = pre_time + sol.solve_time_s
        if answered == "none":
            for name in self.chain:
                if name == "certificate" and self.precheck:  # tried already
                    continue
                alt = self._attempt(name, level, x, px, pu, stability_bound)
                attempts.append((name, alt.status.value, alt.raw_status))
                spent += alt.solve_time_s
                if _decisive(alt):
                    sol, answered = alt, name
                    break
        # a certificate that proves nothing is no solver error (it can only ever prove infeasibility)
        errors = sum(1 for name, st, _ in attempts if st in _UNKNOWN_VALUES and name != "certificate")
        info = dict(sol.info)
        info.update(answered_by=answered, solver_errors=errors, retries=len(attempts) - 1, attempts=tuple(attempts),
                    chain_time_s=spent)
        return dataclasses.replace(sol, info=info)

    def _attempt(self, name: str, level: Level, x: ArrayLike, px: ArrayLike, pu: ArrayLike,
                 bound: float) -> P4Solution:
        if name != "certificate":
            return self._problem(name).solve(level, x, px, pu, bound)
        t0 = time.perf_counter()
        cert = self.primary.certify_infeasible(level, x, px, pu, bound)
        dt = time.perf_counter() - t0
        status = SolverStatus.INFEASIBLE if cert.proved else SolverStatus.ERROR
        raw = f"certificate {cert.kind}: {cert.message}" if cert.proved else f"certificate: {cert.message}"
        return P4Solution(status, None, None, None, None, None, math.nan, math.nan, dt, raw,
                          {"certificate": cert.kind, "certificate_margin": cert.margin})

    # the primary's other attributes (levels, kappas, scaling) are read through
    def __getattr__(self, name: str) -> Any:
        return getattr(self.primary, name)
