"""The C structured solver's state is per instance (rt/sdp_binding.py, the capsules of smpc_sdp.h and
smpc_sdp_ctrl.h): two controllers of different problems, compiled into one library and loaded once,
stepped in turn give bit for bit what each gives alone; a shared warm start or stability memory would
change the iterates (iterations, u's last bits) or the bound (6.33)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rt.binding import BuildError, compile_sources
from rt.sdp_binding import CStructuredSDP
from rt.sdp_codegen import SDP_DATA_NAME, SDP_SOURCES, generate_sdp_bundle, sdp_arrays
from smpc.errors import ValidationError

STEPS = 40


@pytest.fixture(scope="module")
def two_problems(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    """One library with the chapter 6 problem (``smpc_sdp_data``) and a second one of the same sizes
    (``smpc_sdp_data_b``: another noise variance W and other probabilities), and the manoeuvre's states."""
    from experiments.chapter6 import Chapter6Config, build_controllers

    cfg = Chapter6Config()
    a = build_controllers(cfg)["smpc"]
    b = build_controllers(Chapter6Config(W=1e-4, p=0.8, p_xf=0.7))["smpc"]
    out = tmp_path_factory.mktemp("sdp_two")
    generate_sdp_bundle(a.problem.primary, out, a)
    hdr, src = sdp_arrays(b.problem.primary, b, data_name="smpc_sdp_data_b")
    assert hdr == (out / "sdp_data.h").read_text(), "the second problem must have the first one's sizes"
    (out / "sdp_data_b.c").write_text(src)
    lib = compile_sources(out, (*SDP_SOURCES, "sdp_data_b.c"), out / "libsmpc_sdp_two.so")
    sysd = a.system
    rng = np.random.default_rng(3)
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    states = []
    for _ in range(STEPS):  # the states of the closed loop of problem A's Python controller, seeded noise
        states.append(x.copy())
        u = a.step(x).u
        x = sysd.A @ x + sysd.B[:, 0] * u[0] + sysd.F[:, 0] * rng.normal(0.0, math.sqrt(cfg.W))
    return lib, states


def _record(step) -> tuple:  # noqa: ANN001
    """Every output of one step, floats as their bytes (bit-for-bit comparison)."""
    f = np.array([*step.u, step.bound, step.mean_cost, step.pmin]).tobytes()
    return (f, step.exit_code, step.level, step.solves, step.unknown, step.iterations, step.evaluations, step.log)


def _alone(lib, data: str, states) -> list[tuple]:  # noqa: ANN001
    c = CStructuredSDP(lib, data)
    try:
        return [_record(c.step(x)) for x in states]
    finally:
        c.close()


def test_two_problems_in_one_library_step_as_each_alone(two_problems) -> None:  # noqa: ANN001
    lib, states = two_problems
    alone_a = _alone(lib, SDP_DATA_NAME, states)
    alone_b = _alone(lib, "smpc_sdp_data_b", states)
    # the problems differ (else the test could not tell them apart): other commands at most states
    assert sum(ra[0] != rb[0] for ra, rb in zip(alone_a, alone_b)) >= STEPS // 2
    ca, cb = CStructuredSDP(lib, SDP_DATA_NAME), CStructuredSDP(lib, "smpc_sdp_data_b")
    ca2 = CStructuredSDP(lib)  # a second instance of problem A, driven through the states backwards
    assert ca.lib is cb.lib is ca2.lib  # one loaded library: the instances share its code, not its state
    alone_a2 = _alone(lib, SDP_DATA_NAME, states[::-1])
    got_a, got_b, got_a2 = [], [], []
    for k, x in enumerate(states):
        got_a.append(_record(ca.step(x)))
        got_a2.append(_record(ca2.step(states[-1 - k])))
        got_b.append(_record(cb.step(x)))
    assert got_a == alone_a
    assert got_b == alone_b
    assert got_a2 == alone_a2
    # the control: one instance stepped through both sequences in turn (what shared state would do)
    # answers the first sequence otherwise than alone
    shared = CStructuredSDP(lib)
    got_shared = []
    for k, x in enumerate(states):
        got_shared.append(_record(shared.step(x)))
        shared.step(states[-1 - k])
    assert got_shared != alone_a


def test_level_solves_of_two_instances_do_not_share_warm_starts(two_problems) -> None:  # noqa: ANN001
    """smpc_sdp_solve on solver capsules: another instance's solves (of the other problem, at other
    states) between one instance's leave its answers (status, iterations, plan and multiplier bits) as
    they are alone; the same solves on one instance change them (the warm starts are the state)."""
    lib, states = two_problems
    probe = CStructuredSDP(lib)
    px, pu = np.full(probe.nbx, 0.6), np.full(probe.ncu, 0.6)
    xs = [np.asarray(x) * 0.02 for x in states[:12]]  # scaled states near the origin: P3' solvable

    def solve(c, x):  # noqa: ANN001, ANN202
        r = c.solve_level(1, x, px, pu, 1e6)
        return r.status, r.iterations, r.u.tobytes(), r.lam.tobytes()

    first = CStructuredSDP(lib)
    alone = [solve(first, x) for x in xs]
    assert sum(s == "solved" and it > 0 for s, it, _, _ in alone) >= 6  # warm starts are stored and used
    first, other, shared = CStructuredSDP(lib), CStructuredSDP(lib, "smpc_sdp_data_b"), CStructuredSDP(lib)
    mixed, control = [], []
    for x, y in zip(xs, xs[::-1]):
        mixed.append(solve(first, x))
        solve(other, y)
        control.append(solve(shared, x))
        solve(shared, y)
    assert mixed == alone
    assert control != alone


def test_an_unknown_problem_or_a_closed_instance_is_refused(two_problems) -> None:  # noqa: ANN001
    lib, states = two_problems
    with pytest.raises(ValidationError, match="data"):
        CStructuredSDP(lib, "no_such_problem")
    c = CStructuredSDP(lib)
    c.close()
    with pytest.raises(BuildError, match="closed"):
        c.step(states[0])
