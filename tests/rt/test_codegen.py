"""The generated C bundle: same answers as the Python TightenedSMPC (PIQP), fallback, -Werror build, safety."""

from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rt.binding import CController, compile_shared
from rt.build import BuildConfig, build_bundle, load_build_config, make_controller
from rt.codegen import CodegenOptions, generate_bundle
from smpc.constraints import ChanceConstraint
from smpc.errors import ValidationError
from smpc.kalman import steady_state_kalman
from smpc.systems import LTISystem
from smpc.tightened import EXIT_FALLBACK, TightenedConfig, TightenedSMPC

SAFE_NONFINITE, SAFE_STALE, SAFE_LATCHED, SAFE_CLAMPED = 1, 2, 8, 16


@pytest.fixture(scope="module")
def arm_bundle(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("arm_bundle")
    res = build_bundle(BuildConfig(), out, compile=False)
    lib = compile_shared(out)
    return res, CController(lib)


def _double_integrator_bundle(tmp: Path, relax: tuple[str, ...]):
    Ts = 0.1
    A = np.array([[1.0, Ts], [0.0, 1.0]])
    B = np.array([[0.5 * Ts ** 2], [Ts]])
    sys = LTISystem(A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1)), F=B, Ts=Ts)
    cons = (ChanceConstraint.box(0, -1.0, 1.0, 0.2, size=2) + ChanceConstraint.box(1, -0.5, 0.5, 0.2, size=2)
            + ChanceConstraint.box(0, -1.0, 1.0, 0.2, size=1, on="input"))
    ctrl = TightenedSMPC(sys, 1e-4, np.eye(2), 1.0, cons, TightenedConfig(N=10, relax=relax, p_xf=1.0))
    kf = steady_state_kalman(A, sys.C, B @ B.T * 1e-4 + 1e-9 * np.eye(2), [[1e-4]])
    generate_bundle(ctrl, kf, tmp, CodegenOptions(tau_max=1.0))
    return ctrl, CController(compile_shared(tmp))


def test_c_equals_python_piqp_on_200_arm_states(arm_bundle) -> None:
    """Same QP ladder, independent solvers (PIQP interior point vs the C dual active set): |du| <= 1e-6."""
    res, cc = arm_bundle
    ctrl = res.controller
    rng = np.random.default_rng(2024)
    worst = 0.0
    for _ in range(200):
        x = rng.normal(size=4) * [0.8, 1e-3, 0.5, 0.03]
        p, c = ctrl.step(x), cc.solve_state(x)
        assert p.exit_code == c.exit_code
        worst = max(worst, float(np.max(np.abs(p.u - c.u))))
        if p.plan is not None:
            worst = max(worst, float(np.max(np.abs(p.plan.ubar.ravel() - c.z))))
    assert worst <= 1e-6, worst


def test_c_equals_python_with_active_sets_and_infeasible_states(tmp_path: Path) -> None:
    """Double integrator, relax=(): feasible (interior and active) and infeasible states; infeasible -> code 7, saturated LQR."""
    ctrl, cc = _double_integrator_bundle(tmp_path, ())
    rng = np.random.default_rng(5)
    seen = {"free": 0, "active": 0, "infeasible": 0}
    for _ in range(200):
        x = rng.uniform([-1.1, -0.6], [1.1, 0.6])
        p, c = ctrl.step(x), cc.solve_state(x)
        assert p.exit_code == c.exit_code, x
        np.testing.assert_allclose(c.u, p.u, rtol=0, atol=1e-6)
        if c.exit_code == EXIT_FALLBACK:
            seen["infeasible"] += 1
            assert c.qp_status == 1  # SMPC_QP_INFEASIBLE
            np.testing.assert_allclose(c.u, np.clip(ctrl.K_lq @ x, -1.0, 1.0), rtol=0, atol=1e-12)
        else:
            np.testing.assert_allclose(c.z, p.plan.ubar.ravel(), rtol=0, atol=1e-6)
            seen["active" if c.iterations > 0 else "free"] += 1
    assert min(seen.values()) >= 5, seen  # every case is exercised


def test_nonfinite_and_stale_measurements_reach_the_safe_state(arm_bundle) -> None:
    """NaN or missing measurements: open-loop prediction, then after max_bad (3) the latched zero torque."""
    res, cc = arm_bundle
    cc.reset()
    y0 = np.array([-math.pi / 2, 0.0])
    first = cc.step(y0)
    assert abs(first.u[0]) <= 0.124 + 1e-15 and first.exit_code in (3, 4)
    a = cc.step([math.nan, 0.0])
    assert a.safety & SAFE_NONFINITE and np.all(np.isfinite(a.u)) and not cc.latched
    b = cc.step(y0, fresh=False)
    assert b.safety & SAFE_STALE and not cc.latched
    c = cc.step([math.inf, -math.inf])
    assert c.exit_code == 8 and c.safety & SAFE_LATCHED and c.u[0] == 0.0 and cc.latched
    assert cc.step(y0).u[0] == 0.0  # latched until reset
    cc.reset()
    assert cc.step(y0).exit_code in (3, 4)
    huge = cc.solve_state([1e300, -1e300, 1e300, 1e300])
    assert np.all(np.isfinite(huge.u)) and abs(huge.u[0]) <= 0.124


def test_absurd_finite_states_skip_the_solver_and_get_the_saturated_lqr_law(arm_bundle) -> None:
    """A finite state whose unconstrained plan or right-hand side exceeds 1e100 in magnitude is not
    solved (QP status NONFINITE at every level, smpc_qp.h), so the scan's arithmetic never overflows;
    the ladder answers with its documented fallback: exit code 7 and u = clip(K_lq x) on the input
    box (1e-12), within tau_max. A state just inside the range is solved as usual."""
    res, cc = arm_bundle
    ctrl = res.controller
    for x in ([1e120, 0.0, 0.0, 0.0], [0.0, -1e101, 0.0, 0.0], [3e150, -2e140, 1e130, -1e200]):
        c = cc.solve_state(x)
        assert (c.exit_code, c.qp_status, c.level) == (EXIT_FALLBACK, 3, -1), (x, c)
        want = np.clip(ctrl.K_lq @ np.asarray(x), ctrl.u_lo, ctrl.u_hi)
        np.testing.assert_allclose(c.u, want, rtol=0, atol=1e-12)
        assert abs(c.u[0]) <= 0.124
    ok = cc.solve_state([-math.pi / 2, 0.0, 0.0, 0.0])
    assert ok.qp_status == 0 and ok.exit_code in (3, 4)


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_makefile_builds_with_werror(tmp_path: Path) -> None:
    """`make` builds smpc_rt and libsmpc_ctrl.so with -O2 -Wall -Wextra -Werror; the C bench runs."""
    build_bundle(BuildConfig(), tmp_path, compile=False)
    mk = (tmp_path / "Makefile").read_text()
    assert "-O2 -Wall -Wextra -Werror" in mk
    proc = subprocess.run(["make", "-C", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "smpc_rt").is_file() and (tmp_path / "libsmpc_ctrl.so").is_file()
    out = subprocess.run([str(tmp_path / "smpc_rt"), "--bench", "2000"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and '"solves": 2000' in out.stdout


def test_build_config_errors_name_fields(tmp_path: Path) -> None:
    cases = {"[problem]\nW = -1.0\n": "problem.W", "[problem]\nfoo = 1\n": "problem.foo", "[bogus]\n": "bogus",
             "[codegen]\ntau_max = 0\n": "codegen.tau_max", "[kalman]\nRn = [1.0]\n": "kalman.Rn"}
    for text, field in cases.items():
        p = tmp_path / "c.toml"
        p.write_text(text)
        with pytest.raises(ValidationError) as info:
            cfg = load_build_config(p)
            build_bundle(cfg, tmp_path / "b", compile=False)
        assert info.value.field == field, (text, str(info.value))


def test_cli_build_through_register(tmp_path: Path) -> None:
    import argparse

    from smpc_cli.rt import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    cfg = tmp_path / "rt.toml"
    cfg.write_text("[problem]\nW = 4e-4\n[codegen]\nmax_iter = 300\n")
    args = parser.parse_args(["rt", "build", "--config", str(cfg), "--out", str(tmp_path / "bundle"), "--no-compile"])
    assert args.func(args) == 0
    hdr = (tmp_path / "bundle" / "problem_data.h").read_text()
    assert "#define SMPC_QP_ITER_CAP 300" in hdr and "#define SMPC_NV 20" in hdr


def test_exported_example_is_the_chapter6_study() -> None:
    # reason: rt keeps its own copy of the 6.6 example (rt does not import experiments); it must equal the
    # flagship study's configuration field by field, and give the same chance constraints
    from dataclasses import fields

    from experiments.chapter6 import Chapter6Config, chapter6_constraints
    from rt.build import CHAPTER6_EXAMPLE, BuildConfig, make_controller

    c6 = Chapter6Config()
    names = {f.name for f in fields(c6)}
    for k, v in CHAPTER6_EXAMPLE.items():
        assert k in names and getattr(c6, k) == v, k
    ctrl, _ = make_controller(BuildConfig())
    a, b = ctrl.constraints, chapter6_constraints(c6)
    assert len(a) == len(b)
    for ca, cb in zip(a, b):
        assert np.array_equal(ca.direction, cb.direction) and ca.bound == cb.bound and ca.probability == cb.probability


def test_c_warm_shift_is_the_python_shift_map(arm_bundle) -> None:
    """smpc_warm_shift moves each row through SMPC_SHIFT = rt.codegen.shift_map and drops the -1s."""
    from rt.codegen import shift_map

    res, cc = arm_bundle
    shift = shift_map(res.controller)
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(0, cc.nv + 1))
        rows = rng.choice(cc.nc, size=n, replace=False).astype(np.int32)
        w = cc.new_warm(1)[0]
        w[0] = n
        w[1:1 + n] = rows
        cc.lib.smpc_warm_shift(w.ctypes.data_as(ctypes.POINTER(ctypes.c_int)))
        want = [int(shift[r]) for r in rows if shift[r] >= 0]
        assert int(w[0]) == len(want)
        assert w[1:1 + len(want)].tolist() == want


def test_rig_step_warm_start_gives_the_cold_answer_with_fewer_iterations(arm_bundle) -> None:
    """smpc_ctrl_step starts from the last sample's shifted active set: along a closed-loop run its
    command equals the cold ladder's at the same estimate (strictly convex QPs: round-off), and on
    the chapter 6 manoeuvre (from -90 deg, many active rows for the first second) the total
    iteration count falls (the point of the warm start)."""
    res, cc = arm_bundle
    ctrl = res.controller
    sysd = ctrl.system
    A, B, C = np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C)
    rng = np.random.default_rng(11)
    cc.reset()
    x = np.array([-math.pi / 2, 0.0, 0.0, 0.0])
    cold = CController(Path(res.out) / "libsmpc_ctrl.so")
    warm_its = cold_its = 0
    worst = 0.0
    for _ in range(150):
        y = C @ x + rng.normal(size=C.shape[0]) * 1e-3
        st = cc.step(y)
        ref = cold.solve_state(st.xhat)
        assert st.exit_code == ref.exit_code
        worst = max(worst, float(np.max(np.abs(st.u - ref.u))))
        warm_its += st.iterations
        cold_its += ref.iterations
        x = A @ x + B @ st.u + rng.normal(size=4) * [1e-5, 1e-6, 1e-4, 1e-5]
    assert worst <= 1e-9, worst
    assert warm_its < 0.7 * cold_its, (warm_its, cold_its)


def test_farkas_certificates_skip_only_infeasible_levels(arm_bundle) -> None:
    """The certificate cache changes no answer: on 1500 random arm states (a quarter of them
    with the mean-only level infeasible), a controller with the cache and one without give the
    same level, exit code and command bit for bit (a certified level would have failed; the
    level that solves is solved by the same code from the same data). Certificates are stored
    and prove most of the infeasible levels, never more levels than the solver finds infeasible."""
    res, _ = arm_bundle
    lib = compile_shared(res.out)
    on, off = CController(lib), CController(lib)
    assert on.certificates() is True
    off.certificates(False)
    for c in (on, off):  # the runtime cache alone (tests/rt/test_certificates.py: the offline ones)
        assert c.offline_certificates(False) is False
    rng = np.random.default_rng(77)
    X = rng.normal(size=(1500, 4)) * [0.8, 1e-3, 0.5, 0.03]
    failed_levels = certified = 0
    for x in X:
        a, b = on.solve_state(x), off.solve_state(x)
        assert (a.level, a.exit_code, a.qp_status) == (b.level, b.exit_code, b.qp_status)
        assert np.array_equal(a.u, b.u) and np.array_equal(a.z, b.z)
        assert b.certified == 0
        tried = [lv for lv in range(on.nlevels) if lv < (b.level if b.level >= 0 else on.nlevels)]
        failed = sum(1 for lv in tried if not res.controller.qp.never_feasible[lv])
        assert a.certified <= failed
        failed_levels += failed
        certified += a.certified
    assert failed_levels > 200
    assert certified >= 0.8 * failed_levels, (certified, failed_levels)
    assert 0 < sum(on.certificate_count(lv) for lv in range(on.nlevels)) <= 8 * on.nlevels
    # reset forgets them; off stays off
    on.certificates(reset=True)
    assert sum(on.certificate_count(lv) for lv in range(on.nlevels)) == 0
    assert off.certificates() is False


def test_scan_layout_pairs_each_row_with_its_exact_negative() -> None:
    """The slack-scan layout (rt/codegen.py): every row of the arm's QP sits at exactly one scan
    position (SMPC_ROW_POS is one-to-one and points back to the row); a pair's second row is the
    exact negative of its first (one product serves both slacks); the arm's two-sided bounds pair
    up: 80 dense pairs of 163 dense rows (3 terminal rows have no partner) and 23 singleton pairs
    of 46 (the input box and the first step's state bounds)."""
    from rt.codegen import _scan_layout

    ctrl, _ = make_controller(BuildConfig())
    A = np.asarray(ctrl.qp.A)
    lay = {k: v for k, (v, _) in _scan_layout(A).items()}
    first, second = lay["SMPC_DENSE_ROW"], lay["SMPC_DENSE_ROWB"]
    sfirst, ssecond = lay["SMPC_SING_ROW"], lay["SMPC_SING_ROWB"]
    nsv = sfirst.size
    ndp = -(-first.size // 8) * 8  # vectors padded to whole blocks
    assert (first.size, int(np.sum(second >= 0))) == (83, 80)
    assert (nsv, int(np.sum(ssecond >= 0))) == (23, 23)
    rows = np.concatenate([first, second[second >= 0], sfirst, ssecond[ssecond >= 0]])
    assert np.array_equal(np.sort(rows), np.arange(A.shape[0]))  # each row once
    for j, (r, r2) in enumerate(zip(first, second[:first.size])):
        assert lay["SMPC_ROW_POS"][r] == j
        if r2 >= 0:
            assert lay["SMPC_ROW_POS"][r2] == ndp + j and np.array_equal(A[r2], -A[r])
    for j, (r, r2) in enumerate(zip(sfirst, ssecond)):
        assert lay["SMPC_ROW_POS"][r] == -1 - j
        if r2 >= 0:
            assert lay["SMPC_ROW_POS"][r2] == -1 - (nsv + j) and np.array_equal(A[r2], -A[r])
    # the blocks hold the first rows, 8 per block, column k at [8 k + r]
    DB = lay["SMPC_DB"].reshape(-1, A.shape[1], 8)
    for j, r in enumerate(first):
        np.testing.assert_array_equal(DB[j // 8, :, j % 8], A[r])
