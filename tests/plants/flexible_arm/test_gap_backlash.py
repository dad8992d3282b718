"""The two-body backlash candidate (a play behind a large reflected inertia, compliant damped contact)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.gap_benchmark import ExperimentConfig, make_experiment
from plants.flexible_arm.gap_effects import ArmCandidateLibrary, gap_data_from_log

CFG = ExperimentConfig(duration_s=1.0)


def _setup() -> tuple:
    d = gap_data_from_log(make_experiment("multisine", [], 5, CFG), "ms")
    fam = ArmCandidateLibrary().family(("backlash",))
    return d, fam


def test_two_body_scan_equals_the_numpy_loop() -> None:
    # reason: the jitted scan runs the numpy loop's operations in the same order in float64 (1e-9 of the scale)
    d, fam = _setup()
    th = np.array([math.radians(0.4), math.log10(2e-4), 90.0, 0.3])
    assert fam.n_states(th) == fam.n_states(np.array([1e-3, -5.85, 150.0, 0.3])) + 2  # shaft angle and rate
    assert not fam.is_linear(th)
    starts = np.array([0, 150, 300])
    rng = np.random.default_rng(2)
    x0 = rng.normal(size=(3, fam.n_states(th))) * fam.state_scale(th)
    Yj, Xj = fam.simulate_segments(th, d, starts, 120, x0, return_state=True)
    Ys, Xs = fam.simulate_segments(th, d, starts, 120, x0, return_state=True, stepped=True)
    assert np.max(np.abs(Yj - Ys)) <= 1e-9 * np.max(np.abs(Ys))
    assert np.max(np.abs(Xj - Xs)) <= 1e-9 * max(1.0, np.max(np.abs(Xs)))


def test_closed_play_with_a_stiff_contact_is_the_rigid_hub() -> None:
    # reason (independent check): with no play (1e-5 rad) and a stiff, well-damped contact the shaft rides on
    # the fork, and J_m carved out of J0 comes back as the shaft's inertia: the outputs equal the base model's
    # (no backlash, whole J0) up to the contact's compliance and the one-mode truncation (J_m = 3.5 % of J0:
    # measured 0.8 % of the hub-angle and 0.6 % of the deflection range; at J_m = 35 % of J0 the truncated
    # fork differs by 3-8 %, see plants/flexible_arm/gap_backlash.py), bounded here at 2 %
    d, fam = _setup()
    base = ArmCandidateLibrary().family(())
    th = np.array([1e-5, math.log10(2e-5), 250.0, 0.7])
    starts = np.array([0])
    x0 = np.zeros((1, fam.n_states(th)))
    Y2 = fam.simulate_segments(th, d, starts, d.K, x0)
    Yb = base.simulate_segments(base.initial, d, starts, d.K, np.zeros((1, base.n_states(base.initial))))
    for c in (0, 1):
        amp = np.max(np.abs(Yb[0, :, c]))
        assert np.max(np.abs(Y2[0, :, c] - Yb[0, :, c])) <= 0.02 * amp, c
