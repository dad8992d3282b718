"""Offline Farkas certificates of the ladder levels (rt/certificates.py) and their use in the C ladder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from rt.binding import CController, compile_shared
from rt.build import BuildConfig, build_bundle, make_controller
from rt.certificates import learn_certificates
from rt.codegen import CodegenOptions
from smpc.errors import ValidationError

#: the bench's random arm states (experiments.benchmarks.rt_bench.DEFAULT_SCALE)
SCALE = np.array([0.8, 1e-3, 0.5, 0.03])


@pytest.fixture(scope="module")
def arm_qp():
    ctrl, _ = make_controller(BuildConfig())
    return ctrl.qp


def _feasible(A: np.ndarray, b: np.ndarray) -> bool:
    """Independent check: HiGHS phase 1 on A z <= b."""
    r = linprog(np.zeros(A.shape[1]), A_ub=A, b_ub=b, bounds=(None, None), method="highs")
    assert r.status in (0, 2), r.message
    return r.status == 0


def test_offline_certificates_are_rays_that_prove_only_infeasible_states(arm_qp) -> None:
    """Every certificate is a Farkas ray of its level (y >= 0 on the level's rows only, A'y = 0 to
    1e-9 of sum y|A|); on 400 random states (seed 3) every state one proves infeasible is infeasible by
    an independent LP (HiGHS), and they prove at least 95 % of the states the LP finds infeasible
    (measured: all but a few; the runtime cache covers the rest)."""
    certs = learn_certificates(arm_qp)
    A, E = np.asarray(arm_qp.A), np.asarray(arm_qp.E)
    X = np.random.default_rng(3).normal(size=(400, 4)) * SCALE
    checked = 0
    for (code, mask, mean_only), never, c in zip(arm_qp.levels, arm_qp.never_feasible, certs):
        if never or code == 4:  # skipped levels, and the input-only level (feasible everywhere)
            assert c.count == 0, (code, c.count)
            continue
        assert 1 <= c.count <= 32, c.count
        assert np.all(c.Y >= 0) and np.all(c.Y[:, ~mask] == 0)
        np.testing.assert_allclose(c.Y.sum(axis=1), 1.0, rtol=1e-12)
        assert np.all(np.abs(c.Y @ A) <= 1e-9 * (c.Y @ np.abs(A)) + 1e-300)
        b0 = np.asarray(arm_qp.b0_mean if mean_only else arm_qp.b0)
        proved = c.proves(X)
        infeasible = np.array([not _feasible(A[mask], (b0 + E @ x)[mask]) for x in X])
        assert not np.any(proved & ~infeasible), np.flatnonzero(proved & ~infeasible)
        assert infeasible.sum() >= 40, infeasible.sum()  # the random states do reach the boundary
        assert proved.sum() >= 0.95 * infeasible.sum(), (proved.sum(), infeasible.sum())
        checked += 1
    assert checked == 1  # the arm's ladder: level 3 is the only one tried that can fail


def test_compiled_offline_certificates_skip_solves_and_change_no_answer(tmp_path: Path) -> None:
    """The C ladder with the offline certificates on and off: bit-identical commands, plans and exit
    codes on 600 random states; with them on, the counts match bundle.json and they prove at least
    95 % of the level-3 solves that fail (every exit-4 state's level 3 is infeasible; the Python test
    above measures the same coverage against an independent LP), and never a level that solves."""
    out = tmp_path / "b"
    build_bundle(BuildConfig(), out, compile=False)
    cc = CController(compile_shared(out))
    cc.certificates(False, reset=True)  # the runtime cache off: only the offline ones act
    info = json.loads((out / "bundle.json").read_text())["offline_certificates"]
    assert [cc.offline_certificate_count(lv) for lv in range(cc.nlevels)] == [d["count"] for d in info]
    assert cc.offline_certificate_count(cc.nlevels) == -1
    X = np.random.default_rng(11).normal(size=(600, 4)) * SCALE
    runs = {}
    for on in (True, False):
        assert cc.offline_certificates(on) is on
        runs[on] = [cc.solve_state(x) for x in X]
    failed = sum(s.exit_code == 4 for s in runs[False])  # level 3 infeasible, level 4 solved
    assert failed >= 100, failed  # the random states do reach the boundary (about 30 %)
    proved = sum(s.certified for s in runs[True])
    assert 0.95 * failed <= proved <= failed, (proved, failed)
    assert all(s.certified == 0 for s in runs[True] if s.exit_code == 3)
    assert sum(s.certified for s in runs[False]) == 0
    for a, b in zip(runs[True], runs[False]):
        assert a.exit_code == b.exit_code and np.array_equal(a.u, b.u) and np.array_equal(a.z, b.z)
    # fewer iterations where a level was proved infeasible
    assert sum(s.iterations for s in runs[True]) < sum(s.iterations for s in runs[False])


def test_no_offline_certificates_when_switched_off(arm_qp) -> None:
    assert all(c.count == 0 for c in learn_certificates(arm_qp, max_per_level=0))
    assert all(c.count == 0 for c in learn_certificates(arm_qp, rays=0))


@pytest.mark.parametrize("field, value", [("offline_certificates", -1), ("offline_certificates", 257),
                                          ("certificate_rays", 1.5), ("certificate_seed", "0")])
def test_codegen_options_name_the_bad_certificate_field(field: str, value: object) -> None:
    with pytest.raises(ValidationError) as err:
        CodegenOptions(**{field: value})
    assert err.value.field == field
