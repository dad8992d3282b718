"""Study declaration: validation errors name the field; round trips; overrides; seeds; noise models."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import scipy.stats

from experiments.studies import get_study, study_names
from smpc.errors import ValidationError
from smpc.montecarlo import apply_overrides, load_study, run_seed, run_seeds, study_from_dict
from smpc.montecarlo.noise import draw_noise
from smpc.montecarlo.config import NoiseSpec

BASE = {
    "name": "t", "Ts": 0.1, "steps": 5,
    "plant": {"kind": "lti", "A": [[1.0]], "B": [[1.0]]},
    "initial_state": {"kind": "fixed", "mean": [0.0]},
    "process_noise": {"kind": "gaussian", "std": [1.0]},
    "constraints": [{"name": "c", "signal": "state", "index": 0, "upper": 1.0, "p": 0.1}],
    "controllers": [{"name": "k", "kind": "lqr", "params": {"Q": [1], "R": [1]}}],
}


def _with(path: str, value: object) -> dict:
    d = copy.deepcopy(BASE)
    node = d
    parts = path.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if p.isdigit() else node[p]
    last = parts[-1]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return d


@pytest.mark.parametrize("path,value,field", [
    ("Ts", -1.0, "Ts"),
    ("runs", 0, "runs"),
    ("process_noise.kind", "laplace", "process_noise.kind"),
    ("process_noise.varance", 1.0, "process_noise.varance"),
    ("initial_state.mean", KeyError, "initial_state.mean"),
    ("constraints.0.p", 1.5, "constraints[0].p"),
    ("constraints.0.signal", "speed", "constraints[0].signal"),
    ("constraints.0.upper", -math.inf, "constraints[0].upper"),
    ("controllers", [], "controllers"),
    ("name", "a b", "name"),
    ("estimator", {"kind": "kalman", "Qn": [1.0]}, "estimator.Rn"),
])
def test_validation_names_the_field(path: str, value: object, field: str) -> None:
    with pytest.raises(ValidationError) as e:
        study_from_dict(_with(path, value))
    assert e.value.field == field


def test_sizes_are_checked_against_the_plant(tmp_path) -> None:
    from smpc.montecarlo import run_study

    bad = _with("process_noise", {"kind": "gaussian", "std": [1.0, 2.0]})
    with pytest.raises(ValidationError) as e:
        run_study(study_from_dict(bad), tmp_path, progress=False)
    assert e.value.field == "process_noise.std"
    bad = _with("constraints.0.index", 3)
    with pytest.raises(ValidationError) as e:
        run_study(study_from_dict(bad), tmp_path, progress=False)
    assert e.value.field == "constraints[0].index"
    bad = _with("controllers", [{"name": "k", "kind": "nonesuch"}])
    with pytest.raises(ValidationError) as e:
        run_study(study_from_dict(bad), tmp_path, progress=False)
    assert e.value.field == "controllers[0].kind"


def test_round_trip_and_overrides() -> None:
    s = study_from_dict(BASE)
    assert study_from_dict(s.to_dict()).identity() == s.identity()
    d = apply_overrides(BASE, ["steps=7", "process_noise.std=[0.5]", "controllers[0].params.R=[10]"])
    s2 = study_from_dict(d)
    assert s2.steps == 7 and s2.process_noise.std == (0.5,) and s2.controllers[0].param_dict()["R"] == [10]
    assert s2.fingerprint() != s.fingerprint()
    assert s.with_runs(50).fingerprint() == s.fingerprint()  # runs do not change the identity (extension)


def test_shipped_studies_load() -> None:
    names = study_names()
    assert {"arm_lqr", "arm_mpc", "arm_nominal"} <= set(names)
    s = get_study("arm_nominal")
    assert [c.name for c in s.constraints] == ["chi1", "chi2", "chi4", "tau"]
    assert s.Ts == 0.02 and s.steps == 250 and s.process_noise.std == pytest.approx((0.02,))  # variance 4e-4
    assert all(c.p == 0.6 for c in s.constraints)


def test_seeds_are_spawned_children() -> None:
    # run_seed builds child i directly; it must equal SeedSequence(seed).spawn(R)[i] for any R > i
    kids = run_seeds(99, 5)
    for i, k in enumerate(kids):
        assert np.array_equal(k.generate_state(4), run_seed(99, i).generate_state(4))
    assert np.array_equal(run_seeds(99, 50)[3].generate_state(4), kids[3].generate_state(4))


def test_noise_models_have_the_declared_moments(tmp_path) -> None:
    rng = np.random.default_rng(0)
    n = 200_000
    g = draw_noise(NoiseSpec("gaussian", cov=((4.0, 1.0), (1.0, 1.0))), 2, n, rng)
    assert np.cov(g.T) == pytest.approx(np.array([[4.0, 1.0], [1.0, 1.0]]), abs=0.05)  # 5 sigma of the estimate
    u = draw_noise(NoiseSpec("uniform", bound=(0.3,)), 1, n, rng)
    assert np.abs(u).max() <= 0.3 and u.var() == pytest.approx(0.09 / 3, rel=0.02)  # var of U(-a, a) = a^2 / 3
    t = draw_noise(NoiseSpec("truncated_gaussian", std=(2.0,), bound=(1.0,)), 1, n, rng)
    a = 0.5
    var_ref = 4.0 * (1 - 2 * a * scipy.stats.norm.pdf(a) / (2 * scipy.stats.norm.cdf(a) - 1))  # truncated-normal variance
    assert np.abs(t).max() <= 1.0 and t.var() == pytest.approx(var_ref, rel=0.02)
    seq = np.arange(2 * 6 * 1, dtype=float).reshape(2, 6, 1)
    np.save(tmp_path / "w.npy", seq)
    r = draw_noise(NoiseSpec("replay", file="w.npy"), 1, 5, rng, run_index=3, base_dir=str(tmp_path))
    assert np.array_equal(r, seq[1, :5])  # run 3 replays sequence 3 mod 2 = 1


def test_load_study_from_toml(tmp_path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('name = "f"\nTs = 0.5\nduration = 2.0\n[plant]\nkind = "lti"\nA = [[0.5]]\nB = [[1.0]]\n'
                 '[initial_state]\nkind = "uniform"\nlow = [-1.0]\nhigh = [1.0]\n'
                 '[[controllers]]\nname = "z"\nkind = "constant"\n')
    s = load_study(p)
    assert s.steps == 4 and s.initial_state.kind == "uniform"
    p.write_text("name = \n")
    with pytest.raises(ValidationError) as e:
        load_study(p)
    assert e.value.field == "study"
