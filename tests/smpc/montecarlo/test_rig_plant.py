"""A continuous plant (the virtual rig) in the plain loop: without effects it is the linear arm model."""

from __future__ import annotations

import numpy as np

from smpc.montecarlo import run_study, study_from_dict
from tests.smpc.montecarlo.helpers import arm_study


def _with_plant(plant: dict) -> object:
    d = arm_study(runs=3, steps=40).to_dict()
    d["plant"] = plant
    d["controllers"][0]["kind"] = "tests.smpc.montecarlo.helpers:failing_lqr"  # plain loop, never fails
    d["controllers"][0]["params"]["fail_run"] = -1
    d.pop("duration")
    d["steps"] = 40
    return study_from_dict(d)


def test_rig_without_effects_equals_linear_model(tmp_path) -> None:
    # reference: the rig integrates the same continuous model exactly (ZOH) when no effect is on, and
    # with noise-free, unquantised sensors measures the true outputs; so the closed loops must agree
    # to rounding (1e-9 rad on the hub angle over 40 steps)
    lin = run_study(_with_plant({"kind": "experiments.studies:flexible_arm_plant", "n_modes": 1}), tmp_path / "lin",
                    progress=False)
    rig = run_study(_with_plant({"kind": "experiments.studies:virtual_rig_plant", "quantize": False}), tmp_path / "rig",
                    progress=False)
    with np.load(lin.results_path) as a, np.load(rig.results_path) as b:
        assert not b["lqr/failed"].any()
        assert np.max(np.abs(a["lqr/x"] - b["lqr/x"])) <= 1e-9
        assert np.max(np.abs(a["lqr/u"] - b["lqr/u"])) <= 1e-9


def test_rig_with_friction_runs_and_differs(tmp_path) -> None:
    s = _with_plant({"kind": "experiments.studies:virtual_rig_plant", "effects": ["friction"], "quantize": False})
    out = run_study(s, tmp_path / "fric", progress=False)
    lin = run_study(_with_plant({"kind": "experiments.studies:flexible_arm_plant", "n_modes": 1}), tmp_path / "lin",
                    progress=False)
    assert out.summary["failed_runs"]["lqr"] == []
    with np.load(out.results_path) as z, np.load(lin.results_path) as l:
        x, xl = z["lqr/x"], l["lqr/x"]
    # the hub still moves towards the target, but friction (tau_c = 0.0055 N m, stick/slip) changes the
    # trajectory by far more than rounding (> 1e-4 rad)
    assert np.all(x[:, -1, 0] > x[:, 0, 0] + 0.1)
    assert np.max(np.abs(x[:, :, 0] - xl[:, :, 0])) > 1e-4
