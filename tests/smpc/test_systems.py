"""LTISystem: validation, exact ZOH discretisation, integral augmentation, python-control interop."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
import scipy.signal
from scipy.integrate import solve_ivp

from smpc.errors import ValidationError
from smpc.systems import LTISystem, augment_integral, zoh_discretize


def _random_system(rng: np.random.Generator, n: int = 4, m: int = 2, q: int = 1) -> LTISystem:
    A = rng.normal(size=(n, n)) - 2 * np.eye(n)
    return LTISystem(A, rng.normal(size=(n, m)), rng.normal(size=(2, n)), None, rng.normal(size=(n, q)))


def test_shapes_are_checked_and_named() -> None:
    with pytest.raises(ValidationError, match=r"^B: expected 2 rows"):
        LTISystem(np.eye(2), np.ones((3, 1)))
    with pytest.raises(ValidationError, match=r"^A: expected a square"):
        LTISystem(np.ones((2, 3)), np.ones((2, 1)))
    with pytest.raises(ValidationError, match=r"^C: expected 2 columns"):
        LTISystem(np.eye(2), np.ones((2, 1)), np.ones((1, 3)))
    with pytest.raises(ValidationError, match=r"^F: expected 2 rows"):
        LTISystem(np.eye(2), np.ones((2, 1)), F=np.ones((1, 1)))
    with pytest.raises(ValidationError, match=r"^Ts: must be > 0"):
        LTISystem(np.eye(2), np.ones((2, 1)), Ts=0.0)
    with pytest.raises(ValidationError, match=r"^A: all entries must be finite"):
        LTISystem(np.array([[np.nan]]), np.ones((1, 1)))
    with pytest.raises(ValidationError, match=r"^state_names: expected 2 names"):
        LTISystem(np.eye(2), np.ones((2, 1)), state_names=("a",))


def test_matrices_are_read_only() -> None:
    s = LTISystem(np.eye(2), np.ones((2, 1)))
    with pytest.raises(ValueError):
        s.A[0, 0] = 5.0


def test_zoh_matches_scipy_cont2discrete(rng: np.random.Generator) -> None:
    """Independent implementation: scipy.signal.cont2discrete (method 'zoh'), to 1e-12."""
    s = _random_system(rng)
    Ts = 0.03
    d = s.discretize(Ts)
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((s.A, np.hstack([s.B, s.F]), s.C, np.zeros((2, 3))), Ts, method="zoh")
    assert np.max(np.abs(d.A - Ad)) < 1e-12
    assert np.max(np.abs(np.hstack([d.B, d.F]) - Bd)) < 1e-12
    assert d.Ts == Ts and d.is_discrete
    np.testing.assert_array_equal(d.C, s.C)


def test_zoh_double_integrator_closed_form() -> None:
    """x'' = u/J: Ad = [[1, T], [0, 1]], Bd = [T^2/(2J), T/J] exactly."""
    J, T = 0.026845, 0.02
    Ad, (Bd,) = zoh_discretize([[0, 1], [0, 0]], [[[0], [1 / J]]], T)
    np.testing.assert_allclose(Ad, [[1, T], [0, 1]], atol=1e-15)
    np.testing.assert_allclose(Bd[:, 0], [T**2 / (2 * J), T / J], rtol=1e-13)


def test_discretize_twice_is_refused() -> None:
    d = LTISystem(np.eye(1), np.ones((1, 1))).discretize(0.1)
    with pytest.raises(ValidationError, match="already discrete"):
        d.discretize(0.1)


def test_integral_augmentation_discrete_matches_ode(rng: np.random.Generator) -> None:
    """Exact ZOH of [x; z] with z' = r - C0 x against an adaptive ODE solution (1e-9)."""
    s = _random_system(rng, n=3, m=1, q=0)
    aug = augment_integral(s, 0)
    Ts = 0.05
    d = aug.discretize(Ts)
    x0 = rng.normal(size=4)
    u, r = 0.7, -0.3
    f = lambda t, x: aug.system.A @ x + aug.system.B[:, 0] * u + aug.ref_matrix[:, 0] * r  # noqa: E731
    sol = solve_ivp(f, (0, Ts), x0, rtol=1e-12, atol=1e-14)
    x1 = d.system.A @ x0 + d.system.B[:, 0] * u + d.ref_matrix[:, 0] * r
    np.testing.assert_allclose(x1, sol.y[:, -1], rtol=1e-9, atol=1e-11)
    assert aug.system.state_names[-1] == "int_e_y0"
    assert aug.system.n_outputs == s.n_outputs + 1


def test_integral_augmentation_checks_index(rng: np.random.Generator) -> None:
    s = _random_system(rng)
    with pytest.raises(ValidationError, match="^output_index"):
        augment_integral(s, 5)


def test_control_roundtrip(rng: np.random.Generator) -> None:
    control = pytest.importorskip("control")
    s = _random_system(rng).discretize(0.01)
    cs = s.to_control()
    assert isinstance(cs, control.StateSpace)
    back = LTISystem.from_control(cs)
    np.testing.assert_array_equal(back.A, s.A)
    np.testing.assert_array_equal(back.B, s.B)
    assert back.Ts == pytest.approx(0.01)
    # frequency response agrees between the two libraries at one point
    z = np.exp(1j * 3.0 * 0.01)
    G = s.C @ np.linalg.solve(z * np.eye(4) - s.A, s.B)
    np.testing.assert_allclose(cs(z), G, rtol=1e-10)


def test_smpc_does_not_import_python_control() -> None:
    """python-control is optional: importing the library must not pull it in."""
    code = "import sys, smpc, plants.flexible_arm.model; assert 'control' not in sys.modules, 'control imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
