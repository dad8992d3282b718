"""Solver faults at every layer of the SMPC: P4, the fallback chain, Algorithm 1, the controller.

A small 2-state system keeps each SDP at a few milliseconds. The faults are injected by replacing
Clarabel's solver class with fakes: one that panics (a BaseException, as pyo3's PanicException),
one that returns NaN as "Solved", one that hangs past the time limit.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from smpc.constraints import ChanceConstraint
from smpc.controllers import SolverStatus
from smpc.lqr import dlqr
from smpc.relaxation import ExitCode
from smpc.sdp.fallback import FallbackP4, is_unknown
from smpc.sdp.p4 import Level, P4Data, P4Problem
from smpc.stochastic import SMPCConfig, StochasticMPC
from smpc.systems import LTISystem

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
Q = np.eye(2)
R = np.array([[0.1]])
BX = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
XMAX = np.array([2.0, 2.0, 1.0, 1.0])
CU = np.array([[1.0], [-1.0]])
UMAX = np.array([1.0, 1.0])


def _data(**kw) -> P4Data:  # noqa: ANN003
    P = dlqr(A, B, Q, R).P
    kw.setdefault("stability", False)
    return P4Data(A, B, B, np.array([[0.01]]), Q, R, P, kw.pop("N", 8), BX, XMAX, CU, UMAX, **kw)


class FakePanic(BaseException):
    pass


class _Fake:
    mode = "panic"

    def __init__(self, *args, **kwargs) -> None:  # noqa: ANN002, ANN003
        self.n = args[1].size

    def is_data_update_allowed(self) -> bool:
        return False

    def solve(self):  # noqa: ANN201
        if _Fake.mode == "panic":
            raise FakePanic("Eigval error: Eigen(1)")
        if _Fake.mode == "hang":
            time.sleep(3.0)
        return type("Sol", (), {"iterations": 3, "status": "Solved", "x": np.full(self.n, np.nan)})()


@pytest.fixture
def fake_clarabel(monkeypatch: pytest.MonkeyPatch):  # noqa: ANN201
    import clarabel

    monkeypatch.setattr(clarabel, "DefaultSolver", _Fake)
    return _Fake


X0 = np.array([1.0, 0.0])
PX, PU = np.full(4, 0.8), np.full(2, 0.8)


def test_a_panicking_solver_is_an_error_status(fake_clarabel) -> None:  # noqa: ANN001
    fake_clarabel.mode = "panic"
    sol = P4Problem(_data()).solve(Level.P3p, X0, PX, PU)
    assert sol.status is SolverStatus.ERROR and not sol.feasible
    assert "FakePanic: Eigval error" in sol.raw_status and "FakePanic" in sol.info["error"]


def test_a_nan_answer_is_an_error_status(fake_clarabel) -> None:  # noqa: ANN001
    fake_clarabel.mode = "nan"
    sol = P4Problem(_data()).solve(Level.P3p, X0, PX, PU)
    assert sol.status is SolverStatus.ERROR and sol.ubar is None
    assert "non-finite plan" in sol.raw_status


def test_a_hanging_solver_is_cut_at_the_time_limit(fake_clarabel) -> None:  # noqa: ANN001
    fake_clarabel.mode = "hang"
    prob = P4Problem(_data(), time_limit_s=0.3)
    prob.level(Level.P3p)  # compile outside the timed call
    t0 = time.perf_counter()
    sol = prob.solve(Level.P3p, X0, PX, PU)
    assert sol.status is SolverStatus.MAX_ITERATIONS and "timed out" in sol.raw_status
    assert time.perf_counter() - t0 < 2.5  # 0.3 s limit; the fake sleeps 3 s


def test_a_non_finite_state_is_a_status_not_nan() -> None:
    sol = P4Problem(_data()).solve(Level.P3p, np.array([np.nan, 0.0]), PX, PU)
    assert sol.status is SolverStatus.ERROR and sol.ubar is None and "non-finite state" in sol.raw_status


def test_the_chain_answers_a_level_the_primary_cannot(fake_clarabel, monkeypatch: pytest.MonkeyPatch) -> None:  # noqa: ANN001
    """Primary Clarabel panics; the next entry (SCS through cvxpy, a different solver) answers, and the
    plan equals a healthy Clarabel's to SCS's accuracy; the step records who answered."""
    import clarabel

    healthy = P4Problem(_data(), interface="cvxpy")  # cvxpy's own Clarabel call is not the faked class
    fake_clarabel.mode = "panic"
    fb = FallbackP4(P4Problem(_data()), ("certificate", "scs"))
    sol = fb.solve(Level.P3p, X0, PX, PU)
    assert sol.feasible and sol.info["answered_by"] == "scs"
    assert sol.info["solver_errors"] == 1 and sol.info["retries"] == 2  # the primary failed; the certificate proved nothing
    monkeypatch.undo()
    assert clarabel.DefaultSolver is not _Fake
    ref = healthy.solve(Level.P3p, X0, PX, PU)
    assert ref.status is SolverStatus.OPTIMAL
    assert abs(sol.ubar[0, 0] - ref.ubar[0, 0]) < 1e-3  # SCS at eps 1e-7 on a 2-state problem


def test_the_certificate_proves_what_the_primary_could_not(fake_clarabel) -> None:  # noqa: ANN001
    """From x = (10, 0), far outside |x1| <= 2, every level with state constraints is infeasible at
    the first step: the relaxation certificate proves it while Clarabel panics."""
    fake_clarabel.mode = "panic"
    fb = FallbackP4(P4Problem(_data()))
    sol = fb.solve(Level.P3p, np.array([10.0, 0.0]), PX, PU)
    assert sol.status is SolverStatus.INFEASIBLE and sol.info["answered_by"] == "certificate"
    assert sol.info["certificate"] == "farkas"


def test_levels_left_unknown_are_counted_and_the_controller_applies_the_saturated_lq_law(fake_clarabel) -> None:  # noqa: ANN001
    """Every solver panics: Algorithm 1 walks down to P3v, every level unknown, exit code 7
    (FAILED), and the controller's input is clip(K_LQ x) on the input box, finite."""
    fake_clarabel.mode = "panic"
    sysd = LTISystem(A, B, np.eye(2), F=B, Ts=0.1)
    cons = ChanceConstraint.box(0, -2.0, 2.0, 0.8, size=2) + ChanceConstraint.box(0, -1.0, 1.0, 0.8, size=1, on="input")
    c = StochasticMPC(sysd, [[0.01]], Q, R, cons, SMPCConfig(N=6, terminal="none", solver="CLARABEL", fallback_chain=("certificate",)))
    x = np.array([1.5, -0.3])
    r = c.step(x)
    assert r.exit_code == int(ExitCode.FAILED) == 7
    assert r.info["fallback"] == "saturated_lqr" and r.info["unknown_levels"] == r.info["solves"] >= 4
    assert r.info["solver_errors"] >= r.info["solves"]
    np.testing.assert_allclose(r.u, np.clip(c.K_lq @ x, -1.0, 1.0), rtol=0, atol=1e-12)


def test_unknown_is_not_infeasible() -> None:
    from smpc.sdp.p4 import P4Solution

    mk = lambda st: P4Solution(st, None, None, None, None, None, math.nan, math.nan, 0.0, "")  # noqa: E731
    assert is_unknown(mk(SolverStatus.ERROR)) and is_unknown(mk(SolverStatus.MAX_ITERATIONS))
    assert not is_unknown(mk(SolverStatus.INFEASIBLE))


def test_the_certificate_never_calls_a_feasible_level_infeasible() -> None:
    """Random states and probabilities on the 2-state problem, stability constraint on: wherever
    Clarabel solves a level to OPTIMAL the certificate proves nothing; where it proves infeasibility,
    Clarabel (equilibrated) does not find a plan. Both outcomes occur in the sample."""
    rng = np.random.default_rng(7)
    prob = P4Problem(_data(stability=True, N=6))
    proved = solved = 0
    for _ in range(60):
        x = rng.uniform(-1.0, 1.0, 2) * np.array([2.6, 1.1])
        p = rng.uniform(0.55, 0.95)
        level = Level.P3p if rng.random() < 0.7 else Level.P3pp
        bound = float(rng.choice([math.inf, 4.0 * (x @ x) + 1.0, 0.5 * (x @ x)]))
        sol = prob.solve(level, x, np.full(4, p), np.full(2, p), bound)
        cert = prob.certify_infeasible(level, x, np.full(4, p), np.full(2, p), bound)
        if sol.status is SolverStatus.OPTIMAL:
            solved += 1
            assert not cert.proved, (x, p, level, bound, cert)
        if cert.proved:
            proved += 1
            assert not sol.feasible
    assert proved >= 5 and solved >= 5, (proved, solved)
