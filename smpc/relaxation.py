"""Algorithm 1 of the thesis (constraint relaxation) and its exit codes (Table 6.1).

Steps, exactly as in 6.4::

    -1  mu > 1 given
     0  px, pu <- the original probabilities
     1  solve P3;                                   feasible -> exit 0
     2  P3' = P3 without the terminal constraint;   feasible -> exit 1
     3  px <- min(1, mu px), pu <- min(1, mu pu);   if min(p) < 1 goto 4 else goto 5
     4  P3' with the relaxed p;                     feasible -> exit 2, else goto 3
     5  P3'' = mean-only constraints (delta = 0);   feasible -> exit 3
     6  P3''' = P3'' without state constraints;      feasible -> exit 4
     7  P3iv = P3''' without constraints on u(t+i), i > 0;  feasible -> exit 5
     8  P3v = P3iv without the constraint on u(t);  exit 6
     9  the plan of the problem that was feasible.

The stability constraint (6.33) is part of every problem and never removed.

Solver failures: a level is relaxed only when it is *infeasible*. The callback is expected to
retry a level whose solver failed (:class:`smpc.FallbackP4` does, along a chain of
solvers and an infeasibility certificate); a level still undecided after that (status ``ERROR`` /
``MAX_ITERATIONS``) is *unknown*: Algorithm 1 moves on as if it were infeasible (it has no plan),
and the result counts it (``unknown``), with the solver errors and retries of the step. When not
even P3v gives a plan the exit code is ``FAILED`` (7, beyond Table 6.1, the same number as the C
ladder's): the caller applies its documented fallback (``StochasticMPC``: the saturated LQ law).

Steps 3-4 test the probabilities ``p_k = min(1, mu^k p0)`` for k = 1, 2, ...
until the smallest reaches 1. Feasibility of P3' is monotone in p (a larger p
only loosens (6.15)), so the first feasible k can be found by search
(``search="bisection"``): one solve at the largest k decides whether any k is
feasible (otherwise step 5 follows at once, saving ``k_max - 1`` solves); if it
is, a galloping search from below (k = 1, 2, 4, ...) and a bisection find the
first feasible k in at most ``2 log2(k_max) + 1`` solves. The result is the
same as the sequential loop's (``search="sequential"``); the number of solves
is reported so the saving can be measured.

``search="guided"`` starts from the previous sample's answer (``previous``). Every
problem of the ladder is looser than the one before it: P3' is P3 without the
terminal constraint, a larger p only loosens (6.15), P3'' (mean-only) is P3' at
p = 1, and steps 6-8 drop constraints. So P3, P3' at k = 0 (step 2), 1, ..., k_max,
P3'', ..., P3v form one monotone family, and the exit code is the position of its
first feasible member. The guided search solves the previous answer's member
first; feasible, a galloping search towards the stricter members (one, two,
four, ... positions back) then a bisection find the first feasible one (two
solves when the answer has not moved: it and the member before it); infeasible,
the search gallops towards the looser members. The exit code and the
probabilities are the other searches'; a level is skipped only when a looser
one was proved infeasible (or a stricter one was feasible), so with a solver
whose verdicts are monotone the result is the same.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.sdp.p4 import Level, P4Solution
from smpc.validation import real_scalar

__all__ = ["ExitCode", "RelaxationResult", "algorithm1", "relaxed_probabilities"]


class ExitCode(enum.IntEnum):
    """Exit codes of Algorithm 1 (thesis Table 6.1)."""

    FEASIBLE = 0                    #: problem P3 feasible
    TERMINAL_REMOVED = 1            #: final-region constraint removed
    PROBABILITIES_RELAXED = 2       #: violation probabilities relaxed (p <- min(1, mu p), repeated)
    VARIANCE_REMOVED = 3            #: variance terms removed (mean-only constraints)
    STATE_CONSTRAINTS_REMOVED = 4   #: state constraints removed
    FUTURE_INPUTS_FREED = 5         #: constraints on u(t+i), i > 0, removed
    INPUT_CONSTRAINTS_REMOVED = 6   #: constraint on u(t) removed
    FAILED = 7                      #: no level gave a plan (beyond Table 6.1): the caller's fallback law


_RELAXED = {
    ExitCode.FEASIBLE: (),
    ExitCode.TERMINAL_REMOVED: ("terminal",),
    ExitCode.PROBABILITIES_RELAXED: ("terminal", "probabilities"),
    ExitCode.VARIANCE_REMOVED: ("terminal", "probabilities", "variance"),
    ExitCode.STATE_CONSTRAINTS_REMOVED: ("terminal", "probabilities", "variance", "state"),
    ExitCode.FUTURE_INPUTS_FREED: ("terminal", "probabilities", "variance", "state", "future_inputs"),
    ExitCode.INPUT_CONSTRAINTS_REMOVED: ("terminal", "probabilities", "variance", "state", "future_inputs", "current_input"),
    ExitCode.FAILED: ("terminal", "probabilities", "variance", "state", "future_inputs", "current_input"),
}


@dataclass(frozen=True)
class RelaxationResult:
    """Outcome of Algorithm 1 at one sample.

    Attributes
    ----------
    exit_code : ExitCode
    solution : P4Solution
        The plan of the problem that was feasible (or the last attempt when even P3v failed).
    px, pu : arrays
        Probabilities actually used by that problem (1 where the constraint is mean-only or removed).
    relaxed : tuple of str
        What was relaxed: ``terminal``, ``probabilities``, ``variance``, ``state``,
        ``future_inputs``, ``current_input``.
    solves : int
        Number of SDPs solved.
    log : tuple
        ``(level name, min probability, status value)`` per solve.
    solver_errors : int
        Failed solver attempts over the step (a primary's error and every failed retry).
    retries : int
        Fallback attempts over the step.
    unknown : int
        Levels left undecided after their retries (treated as infeasible).
    sdp_time_s : float
        Time of all the step's solves and retries [s].
    index : int, optional
        The relaxation index k of the P3' that answered (0: step 2, the original probabilities; k >= 1:
        steps 3-4); ``None`` for the other levels (read by ``search="guided"`` at the next sample).
    """

    exit_code: ExitCode
    solution: P4Solution
    px: NDArray[np.float64]
    pu: NDArray[np.float64]
    relaxed: tuple[str, ...]
    solves: int
    log: tuple[tuple[str, float, str], ...] = field(default_factory=tuple)
    solver_errors: int = 0
    retries: int = 0
    unknown: int = 0
    sdp_time_s: float = 0.0
    index: int | None = None


def relaxed_probabilities(p0: ArrayLike, mu: float, k: int) -> NDArray[np.float64]:
    """``min(1, mu^k p0)`` (step 3 applied k times)."""
    return np.minimum(1.0, np.asarray(p0, dtype=float) * mu**k)


def _k_max(px0: NDArray[np.float64], pu0: NDArray[np.float64], mu: float) -> int:
    """Number of relaxations before min(p) reaches 1 (step 3 then goes to step 5)."""
    allp = np.concatenate([px0, pu0])
    if allp.size == 0:
        return 0
    pmin = float(np.min(allp))
    if pmin >= 1.0:
        return 0
    k = 1
    while float(np.min(np.minimum(1.0, allp * mu**k))) < 1.0:
        k += 1
        if k > 10_000:  # pragma: no cover - mu validated > 1
            break
    return k  # at this k, min(p) == 1


def _chain(has_terminal: bool, skip_p3: bool, kmax: int) -> list[tuple[Level, int | None, ExitCode]]:
    """Algorithm 1's problems as one family, each looser than the one before: ``(level, relaxation index k
    (None: probabilities 1), exit code)`` from P3 to P3v."""
    chain: list[tuple[Level, int | None, ExitCode]] = [] if skip_p3 else [(Level.P3, 0, ExitCode.FEASIBLE)]
    if has_terminal:
        chain.append((Level.P3p, 0, ExitCode.TERMINAL_REMOVED))
    chain += [(Level.P3p, k, ExitCode.PROBABILITIES_RELAXED) for k in range(1, kmax + 1)]
    return chain + [(Level.P3pp, None, ExitCode.VARIANCE_REMOVED), (Level.P3ppp, None, ExitCode.STATE_CONSTRAINTS_REMOVED),
                    (Level.P3iv, None, ExitCode.FUTURE_INPUTS_FREED), (Level.P3v, None, ExitCode.INPUT_CONSTRAINTS_REMOVED)]


def _chain_hint(chain: list[tuple[Level, int | None, ExitCode]], previous: "RelaxationResult | None") -> int:
    """The position of the previous sample's answer in ``chain`` (0 without one)."""
    if previous is None:
        return 0
    if previous.exit_code is ExitCode.FAILED:
        return len(chain) - 1
    for i, (_, k, code) in enumerate(chain):
        if code is previous.exit_code and (code is not ExitCode.PROBABILITIES_RELAXED or k == previous.index):
            return i
    return 0


def _bisect(solve_i: Callable[[int], P4Solution], lo: int, hi: int, best: P4Solution) -> tuple[int, P4Solution]:
    """The first feasible position in ``(lo, hi]`` (``lo`` known infeasible, ``hi`` feasible with ``best``)."""
    while hi - lo > 1:
        mid = (lo + hi) // 2
        sol = solve_i(mid)
        if sol.feasible:
            hi, best = mid, sol
        else:
            lo = mid
    return hi, best


def _guided_search(solve_i: Callable[[int], P4Solution], n: int, hint: int) -> tuple[int | None, P4Solution]:
    """The first position in ``0..n-1`` of a family of ever looser problems whose solve is feasible, and its
    solution; ``(None, last solution)`` when none is. Starts at ``hint``: feasible, it gallops downwards
    (``hint - 1``, ``- 2``, ``- 4``, ...), infeasible, upwards; then a bisection."""
    lo, hi = -1, n  # lo: known infeasible, hi: known feasible (n: none known)
    first = min(max(hint, 0), n - 1)
    best = solve_i(first)
    step = 1
    if best.feasible:
        hi = first
        while hi - step > lo:
            sol = solve_i(hi - step)
            if not sol.feasible:
                lo = hi - step
                break
            hi, best = hi - step, sol
            step *= 2
    else:
        lo, last = first, best
        while lo < n - 1:
            t = min(lo + step, n - 1)
            sol = solve_i(t)
            if sol.feasible:
                hi, best = t, sol
                break
            lo, last = t, sol
            step *= 2
        if hi == n:
            return None, last
    return _bisect(solve_i, lo, hi, best)


def _bisection_search(solve_k: Callable[[int], P4Solution], kmax: int) -> tuple[int, P4Solution] | None:
    """Steps 3-4 by bisection: the first feasible ``k`` in ``1..kmax`` (k = 0 known infeasible), or ``None``."""
    top = solve_k(kmax)
    if not top.feasible:
        return None
    # galloping search from below (k = 1, 2, 4, ...) then bisection: the first feasible k
    lo, hi, best = 0, kmax, top  # lo: known infeasible (k = 0 was tested in steps 1-2)
    step = 1
    while lo + step < hi:
        s = solve_k(lo + step)
        if s.feasible:
            hi, best = lo + step, s
            break
        lo += step
        step *= 2
    return _bisect(solve_k, lo, hi, best)


def algorithm1(
    solve: Callable[[Level, NDArray[np.float64], NDArray[np.float64]], P4Solution],
    px0: ArrayLike,
    pu0: ArrayLike,
    *,
    mu: float,
    has_terminal: bool,
    search: str = "bisection",
    p3_infeasible: bool = False,
    previous: RelaxationResult | None = None,
) -> RelaxationResult:
    """Run Algorithm 1 with a solver callback ``solve(level, px, pu) -> P4Solution``.

    Parameters
    ----------
    solve : callable
        Solves one problem of the family at the current state (the stability bound fixed inside).
    px0, pu0 : arrays
        Original probabilities of the state and input chance constraints (step 0).
    mu : float
        Multiplicative relaxation parameter (> 1, step -1).
    has_terminal : bool
        Whether P3 has a terminal constraint (without one, P3 and P3' coincide and step 2 is skipped).
    search : {"bisection", "sequential", "guided"}
        How steps 2-4 look for the first feasible relaxation (same result; see the module notes).
    p3_infeasible : bool
        P3 is known to be infeasible for every state (decided once, e.g. by
        :meth:`smpc.stochastic.StochasticMPC.terminal_never_feasible`): step 1 is
        skipped (logged as ``P3 skipped``), the result is the same.
    previous : RelaxationResult, optional
        The previous sample's result (``search="guided"`` starts from its answer; ignored otherwise).
    """
    mu = real_scalar("mu", mu, low=1.0)
    if mu <= 1.0:
        raise ValidationError("mu", f"must be > 1, got {mu}")
    if search not in ("bisection", "sequential", "guided"):
        raise ValidationError("search", f"expected 'bisection', 'sequential' or 'guided', got {search!r}")
    px0 = np.asarray(px0, dtype=float).reshape(-1)
    pu0 = np.asarray(pu0, dtype=float).reshape(-1)
    log: list[tuple[str, float, str]] = []
    n_solves = 0
    tally = {"errors": 0, "retries": 0, "unknown": 0, "time": 0.0}

    def run(level: Level, px: NDArray[np.float64], pu: NDArray[np.float64]) -> P4Solution:
        nonlocal n_solves
        n_solves += 1
        sol = solve(level, px, pu)
        pm = float(np.min(np.concatenate([px, pu]))) if (px.size + pu.size) else 1.0
        log.append((level.name, pm, sol.status.value))
        unknown = sol.status in (SolverStatus.ERROR, SolverStatus.MAX_ITERATIONS)
        tally["errors"] += int(sol.info.get("solver_errors", int(unknown)))
        tally["retries"] += int(sol.info.get("retries", 0))
        tally["unknown"] += int(unknown)
        tally["time"] += float(sol.info.get("chain_time_s", sol.solve_time_s))
        return sol

    def done(code: ExitCode, sol: P4Solution, px: NDArray[np.float64], pu: NDArray[np.float64],
             index: int | None = None) -> RelaxationResult:
        if code is ExitCode.INPUT_CONSTRAINTS_REMOVED and not sol.feasible:
            code = ExitCode.FAILED
        return RelaxationResult(code, sol, px, pu, _RELAXED[code], n_solves, tuple(log), int(tally["errors"]),
                                int(tally["retries"]), int(tally["unknown"]), float(tally["time"]), index)

    ones_x, ones_u = np.ones_like(px0), np.ones_like(pu0)
    skip_p3 = p3_infeasible and has_terminal
    if skip_p3:
        log.append(("P3 skipped", float(np.min(np.concatenate([px0, pu0]))) if (px0.size + pu0.size) else 1.0, "infeasible"))
    kmax = _k_max(px0, pu0, mu) - 1  # largest k with min(p) < 1
    pk = lambda k: (relaxed_probabilities(px0, mu, k), relaxed_probabilities(pu0, mu, k))  # noqa: E731
    if search == "guided":  # every level as one monotone family, from the previous sample's answer
        chain = _chain(has_terminal, skip_p3, kmax)
        probs = lambda k: (ones_x, ones_u) if k is None else ((px0, pu0) if k == 0 else pk(k))  # noqa: E731
        at, sol = _guided_search(lambda i: run(chain[i][0], *probs(chain[i][1])), len(chain), _chain_hint(chain, previous))
        if at is None:
            return done(ExitCode.INPUT_CONSTRAINTS_REMOVED, sol, ones_x, ones_u)  # -> FAILED
        _, k, code = chain[at]
        px, pu = probs(k)
        return done(code, sol, px, pu, index=None if code is ExitCode.FEASIBLE else k)
    # step 1
    if not skip_p3:
        sol = run(Level.P3, px0, pu0)
        if sol.feasible:
            return done(ExitCode.FEASIBLE, sol, px0, pu0)
    # step 2
    if has_terminal:
        sol = run(Level.P3p, px0, pu0)
        if sol.feasible:
            return done(ExitCode.TERMINAL_REMOVED, sol, px0, pu0, index=0)
    # steps 3-4
    if kmax >= 1:
        if search == "sequential":
            for k in range(1, kmax + 1):
                sol = run(Level.P3p, *pk(k))
                if sol.feasible:
                    return done(ExitCode.PROBABILITIES_RELAXED, sol, *pk(k), index=k)
        else:
            found = _bisection_search(lambda k: run(Level.P3p, *pk(k)), kmax)
            if found is not None:
                return done(ExitCode.PROBABILITIES_RELAXED, found[1], *pk(found[0]), index=found[0])
    # steps 5-8
    for level, code in ((Level.P3pp, ExitCode.VARIANCE_REMOVED), (Level.P3ppp, ExitCode.STATE_CONSTRAINTS_REMOVED),
                        (Level.P3iv, ExitCode.FUTURE_INPUTS_FREED), (Level.P3v, ExitCode.INPUT_CONSTRAINTS_REMOVED)):
        sol = run(level, ones_x, ones_u)
        if sol.feasible or level is Level.P3v:
            return done(code, sol, ones_x, ones_u)
    raise AssertionError("unreachable")  # pragma: no cover
