"""Algorithm 1: each exit code 0-6 reached by a problem built to need exactly that relaxation;
bisection and the sequential loop agree; the stability constraint is never removed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.relaxation import ExitCode, algorithm1, relaxed_probabilities
from smpc.sdp.p4 import Level, P4Data, P4Problem

# scalar random walk x+ = x + u + w, |u| <= 0.05, chance constraint x <= 1 (and x >= -10),
# terminal set |x| <= 0.2 with p_xf = 1 (mean-only), N = 3
A = np.array([[1.0]])
B = np.array([[1.0]])
BX = np.array([[1.0], [-1.0]])
XMAX = np.array([1.0, 10.0])
CU = np.array([[1.0], [-1.0]])
UMAX = np.array([0.05, 0.05])
HF = np.array([[1.0], [-1.0]])
HFV = np.array([0.2, 0.2])


def _problem(W: float, *, stability: bool = False, p_xf: float = 1.0) -> P4Problem:
    data = P4Data(A, B, B, np.array([[W]]), np.eye(1), np.eye(1), np.array([[2.0]]), 3, BX, XMAX, CU, UMAX,
                  HF, HFV, p_xf=p_xf, eps=0.2, stability=stability)
    return P4Problem(data)


def _run(prob: P4Problem, x0: float, p0: float, *, bound: float = math.inf, search: str = "bisection"):  # noqa: ANN202
    solve = lambda level, px, pu: prob.solve(level, np.array([x0]), px, pu, bound)  # noqa: E731
    return algorithm1(solve, np.full(2, p0), np.full(2, p0), mu=1.1, has_terminal=True, search=search)


@pytest.fixture(scope="module")
def noisy() -> P4Problem:
    return _problem(0.01)


def test_code0_everything_feasible(noisy: P4Problem) -> None:
    r = _run(noisy, 0.0, 0.6)
    assert r.exit_code is ExitCode.FEASIBLE and r.solves == 1 and r.relaxed == ()


def test_code1_terminal_unreachable(noisy: P4Problem) -> None:
    """From 0.6 the mean can move 3 x 0.05 only: |xbar(3)| <= 0.18 is out of reach."""
    r = _run(noisy, 0.6, 0.6)
    assert r.exit_code is ExitCode.TERMINAL_REMOVED and r.relaxed == ("terminal",)


def test_code2_probabilities_relaxed_and_bisection_matches_sequential(noisy: P4Problem) -> None:
    """From 0.9 the tightened bounds at p = 0.3 (e.g. xbar(1) <= 1 - 0.1 sqrt(0.7/0.3) = 0.847 < 0.85)
    cannot be met; some relaxation p_k = 0.3 * 1.1^k < 1 can. Bisection finds the same first k."""
    seq = _run(noisy, 0.9, 0.3, search="sequential")
    bis = _run(noisy, 0.9, 0.3, search="bisection")
    assert seq.exit_code is bis.exit_code is ExitCode.PROBABILITIES_RELAXED
    np.testing.assert_allclose(bis.px, seq.px)
    k = int(round(math.log(seq.px[0] / 0.3) / math.log(1.1)))
    np.testing.assert_allclose(seq.px, relaxed_probabilities(np.full(2, 0.3), 1.1, k))
    # the definition of "first feasible k": P3' fails at p_{k-1} and succeeds at p_k
    assert k >= 1
    prev = relaxed_probabilities(np.full(2, 0.3), 1.1, k - 1)
    assert not noisy.solve(Level.P3p, np.array([0.9]), prev, prev).feasible
    assert noisy.solve(Level.P3p, np.array([0.9]), seq.px, seq.pu).feasible
    np.testing.assert_allclose(bis.solution.ubar, seq.solution.ubar, atol=1e-7)
    kmax = 12  # 0.3 * 1.1^12 = 0.94 < 1 <= 0.3 * 1.1^13
    assert bis.solves <= 2 + 2 * math.ceil(math.log2(kmax)) + 1


def test_code3_variance_removed(noisy: P4Problem) -> None:
    """From 1.04: xbar(1) >= 0.99 fits the mean bound 1 but no p < 1 (0.966: bound 0.981)."""
    r = _run(noisy, 1.04, 0.6)
    assert r.exit_code is ExitCode.VARIANCE_REMOVED
    np.testing.assert_array_equal(r.px, 1.0)
    # one solve at the largest relaxation rules out all five (0.66 ... 0.966): 4 solves instead of 8
    seq = _run(noisy, 1.04, 0.6, search="sequential")
    assert seq.exit_code is ExitCode.VARIANCE_REMOVED
    assert (r.solves, seq.solves) == (4, 8)


def test_code4_state_constraints_removed(noisy: P4Problem) -> None:
    """From 1.1 even the mean violates x <= 1 at i = 1 (xbar(1) >= 1.05)."""
    r = _run(noisy, 1.1, 0.6)
    assert r.exit_code is ExitCode.STATE_CONSTRAINTS_REMOVED


def _thresholds() -> tuple[float, float, float]:
    """Minimal mean costs with all input bounds, with the bound on u(t) only, and with none (W = 0)."""
    prob = _problem(0.0)
    x = np.array([0.5])
    c = [prob.solve(lev, x, np.ones(2), np.ones(2)).mean_cost for lev in (Level.P3ppp, Level.P3iv, Level.P3v)]
    return c[0], c[1], c[2]


def test_codes5_and_6_through_the_stability_constraint() -> None:
    """With a stability bound between the minimal mean costs of the levels, Algorithm 1 must drop
    exactly the input constraints on u(t+i), i > 0 (code 5) or also on u(t) (code 6); the stability
    constraint is kept: the plan's mean cost respects the bound."""
    c_all, c_now, c_none = _thresholds()
    assert c_none < c_now < c_all
    prob = _problem(0.0, stability=True)
    x0 = 0.5
    x_cost = x0 * x0  # the known state's stage cost is part of the mean cost
    b5 = 0.5 * (c_now + c_all)
    r5 = _run(prob, x0, 0.6, bound=b5)
    assert r5.exit_code is ExitCode.FUTURE_INPUTS_FREED
    assert r5.solution.mean_cost <= b5 * (1 + 1e-6)
    b6 = 0.5 * (c_none + c_now)
    r6 = _run(prob, x0, 0.6, bound=b6)
    assert r6.exit_code is ExitCode.INPUT_CONSTRAINTS_REMOVED
    assert r6.solution.mean_cost <= b6 * (1 + 1e-6)
    assert abs(r6.solution.ubar[0, 0]) > 0.05  # u(t) really outside its bound
    assert x_cost < b6


def test_bad_arguments(noisy: P4Problem) -> None:
    with pytest.raises(ValidationError, match="^mu"):
        algorithm1(lambda *a: None, [0.5], [0.5], mu=1.0, has_terminal=False)  # type: ignore[arg-type, return-value]
    with pytest.raises(ValidationError, match="^search"):
        algorithm1(lambda *a: None, [0.5], [0.5], mu=1.1, has_terminal=False, search="magic")  # type: ignore[arg-type, return-value]


LOOSER = (Level.P3pp, Level.P3ppp, Level.P3iv, Level.P3v)


def _oracle(first_k: int | None, p0: float = 0.6, mu: float = 1.1):  # noqa: ANN202
    """A monotone family: P3 infeasible, P3' feasible from the relaxation index ``first_k`` on (None: never),
    P3'' and below feasible; records the solves."""
    from types import SimpleNamespace

    from smpc.controllers import SolverStatus

    calls: list[tuple[str, float]] = []

    def solve(level: Level, px: np.ndarray, pu: np.ndarray) -> SimpleNamespace:
        calls.append((level.name, float(px[0])))
        k = int(round(math.log(px[0] / p0) / math.log(mu))) if px[0] < 1 else 10**6
        ok = (level is Level.P3p and first_k is not None and k >= first_k) or level in LOOSER
        return SimpleNamespace(feasible=ok, status=SolverStatus.OPTIMAL if ok else SolverStatus.INFEASIBLE, info={},
                               solve_time_s=0.0)

    return solve, calls


@pytest.mark.parametrize("has_terminal", [True, False])
def test_guided_search_gives_the_sequential_answer_from_any_previous_answer(has_terminal: bool) -> None:
    """p0 = 0.6, mu = 1.1: relaxation indices k = 0..5 (0.6 * 1.1^5 = 0.97 < 1). For every first feasible index
    (or none) now and every previous sample's answer, the guided search gives the sequential loop's exit code and
    probabilities; with the answer unchanged it needs two solves."""
    answers: list[int | None] = [0, 1, 2, 3, 4, 5, None]
    if not has_terminal:
        answers = answers[1:]  # k = 0 is P3 itself
    kw = dict(mu=1.1, has_terminal=has_terminal)
    previous = {a: algorithm1(_oracle(a)[0], [0.6], [0.6], search="sequential", **kw) for a in answers}
    previous["P3"] = algorithm1(lambda lv, px, pu: _oracle(0)[0](Level.P3p, px, pu), [0.6], [0.6], **kw)
    assert previous["P3"].exit_code is ExitCode.FEASIBLE
    for now in answers:
        ref = algorithm1(_oracle(now)[0], [0.6], [0.6], search="sequential", **kw)
        for before, prev in list(previous.items()) + [("none", None)]:
            solve, calls = _oracle(now)
            got = algorithm1(solve, [0.6], [0.6], search="guided", previous=prev, **kw)
            assert got.exit_code is ref.exit_code, (now, before)
            np.testing.assert_array_equal(got.px, ref.px)
            assert got.index == ref.index
            if before == now:  # the answer's member and the one before it
                assert len(calls) <= 2, (now, calls)


def test_guided_search_reaches_the_lower_levels_and_failure_as_the_sequential_loop() -> None:
    """A ladder feasible only from P3'', P3''', P3iv, P3v or never (exit codes 3-7): the guided search gives the
    sequential loop's exit code from every previous answer."""
    from types import SimpleNamespace

    from smpc.controllers import SolverStatus

    order = [Level.P3pp, Level.P3ppp, Level.P3iv, Level.P3v]

    def oracle(first: Level | None):  # noqa: ANN202
        def solve(level: Level, px: np.ndarray, pu: np.ndarray) -> SimpleNamespace:
            ok = first is not None and level in order and order.index(level) >= order.index(first)
            return SimpleNamespace(feasible=ok, status=SolverStatus.OPTIMAL if ok else SolverStatus.INFEASIBLE,
                                   info={}, solve_time_s=0.0)
        return solve

    kw = dict(mu=1.1, has_terminal=True)
    firsts: list[Level | None] = [*order, None]
    refs = {f: algorithm1(oracle(f), [0.6], [0.6], search="sequential", **kw) for f in firsts}
    assert [r.exit_code for r in refs.values()] == [ExitCode(c) for c in (3, 4, 5, 6, 7)]
    for f in firsts:
        for prev in [None, *refs.values()]:
            got = algorithm1(oracle(f), [0.6], [0.6], search="guided", previous=prev, **kw)
            assert got.exit_code is refs[f].exit_code
            np.testing.assert_array_equal(got.px, refs[f].px)
