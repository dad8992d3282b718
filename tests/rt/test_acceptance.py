"""Acceptance-scale checks of the compiled QP (issue 6): 10^4 states against PIQP, and 10^4 fuzzed inputs."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rt.binding import CController, compile_shared
from rt.build import BuildConfig, build_bundle
from smpc.tightened import EXIT_FALLBACK
from tests.rt.test_codegen import _double_integrator_bundle

TAU_MAX = 0.124  # the arm bundle's clamp (CodegenOptions default)
#: smpc_qp.h status codes and the documented exit codes (smpc_ctrl.h)
QP_STATUSES = {0, 1, 2, 3}
EXIT_CODES = {0, 1, 3, 4, 7, 8}


def test_c_equals_piqp_on_10000_states_free_active_infeasible(tmp_path: Path) -> None:
    """Double integrator, relax=() (one level): 10^4 uniform states over 110 % of the state box.

    Reference: the Python TightenedSMPC with PIQP (interior point, tolerances 1e-12) on the same
    QP. Agreement within 1e-7 in u and in the whole plan z (the C dual active set is exact up to
    its 1e-9 feasibility tolerance; PIQP's tight settings agree with an exact solution to ~1e-9,
    smpc/qp/backends.py). Each class is counted and must be represented: unconstrained optimum
    (0 active-set iterations), active constraints, infeasible (the documented fallback: exit code
    7, QP status SMPC_QP_INFEASIBLE, u = clip(K_lq x, -1, 1) to 1e-12).
    """
    ctrl, cc = _double_integrator_bundle(tmp_path, ())
    rng = np.random.default_rng(20260601)
    X = rng.uniform([-1.1, -0.6], [1.1, 0.6], size=(10_000, 2))
    seen = {"free": 0, "active": 0, "infeasible": 0}
    worst_u = worst_z = 0.0
    for x in X:
        p, c = ctrl.step(x), cc.solve_state(x)
        assert p.exit_code == c.exit_code, (x, p.exit_code, c.exit_code)
        worst_u = max(worst_u, float(np.max(np.abs(c.u - p.u))))
        if c.exit_code == EXIT_FALLBACK:
            seen["infeasible"] += 1
            assert c.qp_status == 1 and c.level == -1  # SMPC_QP_INFEASIBLE, no level solved
            np.testing.assert_allclose(c.u, np.clip(ctrl.K_lq @ x, -1.0, 1.0), rtol=0, atol=1e-12)
        else:
            assert c.qp_status == 0
            worst_z = max(worst_z, float(np.max(np.abs(c.z - p.plan.ubar.ravel()))))
            seen["active" if c.iterations > 0 else "free"] += 1
    assert worst_u <= 1e-7 and worst_z <= 1e-7, (worst_u, worst_z)
    assert sum(seen.values()) == 10_000
    # every class represented, each by at least 1 % of the states
    assert min(seen.values()) >= 100, seen


@pytest.fixture(scope="module")
def arm_c(tmp_path_factory: pytest.TempPathFactory) -> CController:
    out = tmp_path_factory.mktemp("fuzz_bundle")
    build_bundle(BuildConfig(), out, compile=False)
    return CController(compile_shared(out))


_SPECIAL = [math.nan, -math.nan, math.inf, -math.inf, 1e300, -1e300, 1.7976931348623157e308, -1.7976931348623157e308,
            5e-324, -5e-324, 2.2250738585072014e-308, 1e-300, 0.0, -0.0, 1.0, -1.0, -math.pi / 2, 1e-3, 1e6]
_SLOTS = 4 + 3 * 2  # a state, then up to 3 measurements


def _decode(raw: bytes, sel: bytes) -> tuple[list[float], list[tuple[list[float], bool]]]:
    """Values from two byte strings (one hypothesis draw each: 10^4 examples stay within ~15 s of CPU).

    Per slot ``i`` the selector byte picks: 0 a special value (NaN, +-inf, +-1e300, +-DBL_MAX,
    subnormals, DBL_MIN, zeros, ...); 1 the raw IEEE-754 bits ``raw[8i:8i+8]`` (any double,
    NaN payloads included); 2 an ordinary value in [-2, 2]; 3 ``+-10^e``, ``e`` in [-323, 308].
    The last selector byte gives the number of measurements (1-3) and their ``fresh`` bits.
    """
    vals = []
    for i in range(_SLOTS):
        b, chunk = sel[i], raw[8 * i:8 * i + 8]
        mode = b % 4
        if mode == 0:
            v = _SPECIAL[(b // 4) % len(_SPECIAL)]
        elif mode == 1:
            v = struct.unpack("<d", chunk)[0]
        elif mode == 2:
            v = int.from_bytes(chunk[:2], "little") / 65535.0 * 4.0 - 2.0
        else:
            e = -323 + int.from_bytes(chunk[:2], "little") % 632
            v = (-1.0 if chunk[2] & 1 else 1.0) * 10.0 ** e
        vals.append(v)
    last = sel[_SLOTS]
    n = 1 + last % 3
    ys = [(vals[4 + 2 * j:6 + 2 * j], bool(last >> (2 + j) & 1)) for j in range(n)]
    return vals[:4], ys


@pytest.fixture(scope="module")
def arm_c(tmp_path_factory: pytest.TempPathFactory) -> CController:
    out = tmp_path_factory.mktemp("fuzz_bundle")
    build_bundle(BuildConfig(), out, compile=False)
    return CController(compile_shared(out))


def test_decoder_covers_the_special_classes() -> None:
    """The decoder reaches NaN, inf, huge, subnormal and zero values (the classes the fuzz test is for)."""
    rng = np.random.default_rng(0)
    seen: list[float] = []
    for _ in range(500):
        x, ys = _decode(rng.bytes(8 * _SLOTS), rng.bytes(_SLOTS + 1))
        seen += x + [v for y, _ in ys for v in y]
    a = np.array(seen)
    fin = a[np.isfinite(a)]
    assert np.isnan(a).sum() >= 20 and np.isinf(a).sum() >= 20
    assert np.sum(np.abs(fin) >= 1e300) >= 20 and np.sum((fin != 0) & (np.abs(fin) < 2.2250738585072014e-308)) >= 20
    assert np.sum(fin == 0.0) >= 20 and np.sum(np.abs(fin) <= 2.0) >= 500


@settings(max_examples=10_000, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(raw=st.binary(min_size=8 * _SLOTS, max_size=8 * _SLOTS), sel=st.binary(min_size=_SLOTS + 1, max_size=_SLOTS + 1))
def test_fuzz_c_controller_never_nonfinite_or_out_of_bounds(arm_c: CController, raw: bytes, sel: bytes) -> None:
    """10^4 cases of NaN, +-inf, 1e300, DBL_MAX, subnormals, zeros and ordinary values (:func:`_decode`),
    as a state (solve_state) and as a measurement sequence (step, from reset): the command is always
    finite and |u| <= tau_max, the codes are documented ones, and the library never crashes (a
    crash would end the pytest process). Derandomized: the same 10^4 cases on every run."""
    x, ys = _decode(raw, sel)
    r = arm_c.solve_state(x)
    assert np.all(np.isfinite(r.u)) and np.all(np.abs(r.u) <= TAU_MAX), (x, r)
    assert r.exit_code in EXIT_CODES and r.qp_status in QP_STATUSES
    if not np.all(np.isfinite(x)):
        assert r.exit_code == 8 and np.all(r.u == 0.0)  # non-finite state: the safe output
    arm_c.reset()
    for y, fresh in ys:
        s = arm_c.step(y, fresh=fresh)
        assert np.all(np.isfinite(s.u)) and np.all(np.abs(s.u) <= TAU_MAX), (y, fresh, s)
        assert s.exit_code in EXIT_CODES
        if s.exit_code == 8:
            assert np.all(s.u == 0.0)
