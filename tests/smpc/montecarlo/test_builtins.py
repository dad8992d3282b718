"""The generic ``lti`` plant kind: the disturbance matrix defaults to the identity, not to B."""

import numpy as np

from smpc.montecarlo.builtins import lti_plant
from smpc.montecarlo.study_toml import study_from_dict

MATRICES = {"A": [[1.0, 0.1], [0.35, 0.85]], "B": [[0.0], [0.1]]}
STUDY = {
    "name": "t", "Ts": 0.1, "steps": 3,
    "plant": {"kind": "lti", **MATRICES},
    "initial_state": {"kind": "fixed", "mean": [0.0, 0.0]},
    "process_noise": {"kind": "gaussian", "std": [1.0, 1.0]},
    "constraints": [{"name": "c", "signal": "state", "index": 0, "upper": 1.0, "p": 0.1}],
    "controllers": [{"name": "k", "kind": "lqr", "params": {"Q": [1, 1], "R": [1]}}],
}


def test_lti_without_F_puts_the_noise_on_every_state():
    study = study_from_dict(STUDY)
    model = lti_plant(dict(MATRICES), study)
    # two states, one input: w enters both states (x+ = A x + B u + w), so F is the 2 x 2 identity, not B (2 x 1)
    assert np.array_equal(model.system.F, np.eye(2)) and model.system.n_disturbances == 2


def test_lti_keeps_an_explicit_F():
    params = dict(MATRICES, F=[[0.0], [0.1]])
    model = lti_plant(params, study_from_dict(dict(STUDY, process_noise={"kind": "gaussian", "std": [1.0]})))
    assert np.array_equal(model.system.F, [[0.0], [0.1]])  # F = B as given (the arm's convention)
