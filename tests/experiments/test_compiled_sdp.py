"""The stochastic MPC through its C Algorithm 1 (experiments.compiled_sdp) as a Monte Carlo controller."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import experiments.studies  # noqa: F401  (registers the controller kinds smpc_sdp, smpc_sdp_c)
from experiments.chapter6 import smpc_sdp_c_controller
from smpc.errors import ValidationError
from smpc.montecarlo import run_study
from tests.smpc.montecarlo.helpers import arm_study

PARAMS = {"Q": [50.0, 1.0, 1.0, 1.0], "R": [100.0], "W": [4e-4], "N": 20, "p_xf": 0.6,
          "terminal_form": "facet", "first_stage": "linearised"}


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SMPC_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "bundles"))


def test_compiled_sdp_study_equals_the_python_structured_one(tmp_path: Path) -> None:
    # reason: the C code is the Python structured solver and Algorithm 1 transcribed (tests/rt/test_sdp_c.py:
    # plans within 1e-9); along the same seeded closed loops the exit codes agree exactly and the inputs to
    # rounding (1e-8 N m, far below the 0.124 bound), unless a level is unknown to the C solver (none here)
    ctrls = [{"name": "py", "kind": "smpc_sdp", "params": PARAMS}, {"name": "c", "kind": "smpc_sdp_c", "params": PARAMS}]
    study = arm_study(runs=3, steps=60, estimator="true_state", controllers=ctrls)
    res = run_study(study, tmp_path / "s", runner="serial", progress=False)
    with np.load(res.results_path) as z:
        assert np.array_equal(z["py/exit_code"], z["c/exit_code"])
        assert np.max(np.abs(z["py/u"] - z["c/u"])) <= 1e-8
        assert len(set(z["c/exit_code"].ravel().tolist())) >= 2  # more than one Algorithm 1 outcome is exercised
    assert res.summary["exit_code_counts"]["py"] == res.summary["exit_code_counts"]["c"]


def test_compiled_sdp_refuses_a_solver_it_does_not_implement() -> None:
    study = arm_study(runs=1, steps=5, estimator="true_state")
    from smpc.montecarlo.engine import build_plant, resolve_study

    model = build_plant(study, resolve_study(study).plant_target)
    with pytest.raises(ValidationError, match="^base"):
        smpc_sdp_c_controller({**PARAMS, "solver": "CLARABEL"}, model.system, study)
