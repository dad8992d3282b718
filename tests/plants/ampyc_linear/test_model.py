"""The ampyc segway plant: matrices from the formula, constraints, and (when ampyc is installed) ampyc's own numbers."""

import math

import numpy as np
import pytest

from plants.ampyc_linear import NOTEBOOK, SegwayParameters, segway_constraints, segway_system, segway_weights
from smpc.errors import ValidationError


def test_matrices_match_the_euler_formula():
    sysd = segway_system()
    # A21 = dt (g/l - k) = 0.1 (9.81/1.3 - 4) = 0.354615...; A22 = 1 - dt c = 0.85 (hand computation)
    assert sysd.A[1, 0] == pytest.approx(0.1 * (9.81 / 1.3 - 4.0), abs=1e-15)
    assert sysd.A[1, 1] == pytest.approx(0.85, abs=1e-15)
    assert np.array_equal(sysd.B, [[0.0], [0.1]])
    # F = I: the noise enters both states, there are two disturbances and one input (F != B)
    assert np.array_equal(sysd.F, np.eye(2)) and sysd.n_inputs == 1 and sysd.n_disturbances == 2
    assert sysd.Ts == pytest.approx(0.1, abs=0)
    # open loop unstable: the upright pendulum (largest |eigenvalue| > 1, here 1.1397 by the 2x2 formula)
    tr, det = np.trace(sysd.A), np.linalg.det(sysd.A)
    lam = (tr + math.sqrt(tr * tr - 4 * det)) / 2
    assert max(abs(np.linalg.eigvals(sysd.A))) == pytest.approx(lam, rel=1e-12) and lam > 1.0


def test_constraints_are_the_notebook_bounds():
    cons = segway_constraints(probability=0.1)
    assert [c.on for c in cons] == ["state"] * 4 + ["input"] * 2
    # bounds in radians: 30 deg = 0.5236 rad, 45 deg/s = 0.7854 rad/s; input 5
    assert [c.bound for c in cons] == pytest.approx([math.pi / 6] * 2 + [math.pi / 4] * 2 + [5.0] * 2, rel=1e-15)
    assert all(c.probability == 0.1 for c in cons)
    Q, R = segway_weights()
    assert np.array_equal(Q, np.eye(2)) and np.array_equal(R, [[10.0]])
    assert NOTEBOOK.x0 == pytest.approx(np.deg2rad([20.0, 30.0]), rel=1e-15)


def test_bad_parameters_name_the_field():
    with pytest.raises(ValidationError, match="^l"):
        SegwayParameters(l=0.0)
    with pytest.raises(ValidationError, match="^probability"):
        segway_constraints(probability=0.0)


def test_same_numbers_as_ampyc():
    ampyc_params = pytest.importorskip("ampyc.params")
    ap = ampyc_params.SMPCParams()
    sysd = segway_system()
    # our plant is the peer's own: every matrix, bound and weight equal to ampyc's SMPCParams (to rounding)
    assert np.allclose(sysd.A, ap.sys.A, rtol=0, atol=1e-15) and np.allclose(sysd.B, ap.sys.B, rtol=0, atol=1e-15)
    assert np.allclose(NOTEBOOK.W, ap.sys.covariance, rtol=0, atol=1e-18)
    cons = segway_constraints()
    Ax = np.array([c.direction for c in cons[:4]])
    bx = np.array([c.bound for c in cons[:4]])
    assert np.allclose(Ax, ap.sys.A_x, atol=0) and np.allclose(bx, ap.sys.b_x.ravel(), rtol=1e-15, atol=0)
    assert np.allclose([c.bound for c in cons[4:]], ap.sys.b_u.ravel(), atol=0)
    assert np.allclose(segway_weights()[1], ap.ctrl.R, atol=0) and ap.ctrl.N == NOTEBOOK.horizon
    assert np.allclose(NOTEBOOK.x0, ap.sim.x_0.ravel(), rtol=1e-15, atol=0) and ap.sim.num_steps == NOTEBOOK.steps
