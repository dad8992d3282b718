"""Condensed prediction (5.7) and QP data (5.12): checks against step-by-step simulation."""

from __future__ import annotations

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.qp.condensed import MPCProblem, box_constraints, condense, prediction_matrices


def random_system(rng: np.random.Generator, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """A random (A, B) with spectral radius about 1 (neither exploding nor vanishing over the horizon)."""
    A = rng.standard_normal((n, n))
    A = A / max(abs(np.linalg.eigvals(A))) * rng.uniform(0.8, 1.05)
    B = rng.standard_normal((n, m))
    return A, B


def simulate(A: np.ndarray, B: np.ndarray, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """x(k+1) = A x(k) + B u(k), returning x(1..N) as rows."""
    xs = []
    x = x0
    for u in U:
        x = A @ x + B @ u
        xs.append(x)
    return np.array(xs)


def full_inputs(z: np.ndarray, N: int, Nc: int, tail: str) -> np.ndarray:
    """The documented tail convention, written out independently of the library."""
    U = [z[i] for i in range(Nc)]
    for _ in range(Nc, N):
        U.append(z[Nc - 1] if tail == "hold" else np.zeros_like(z[0]))
    return np.array(U)


@pytest.mark.parametrize("tail", ["hold", "zero"])
def test_prediction_matches_simulation(rng: np.random.Generator, tail: str) -> None:
    for trial in range(25):
        n, m = int(rng.integers(1, 7)), int(rng.integers(1, 4))
        N = int(rng.integers(1, 30))
        Nc = int(rng.integers(1, N + 1))
        A, B = random_system(rng, n, m)
        pm = prediction_matrices(A, B, N, Nc, tail)  # type: ignore[arg-type]
        x0 = rng.standard_normal(n)
        z = rng.standard_normal((Nc, m))
        X_sim = simulate(A, B, x0, full_inputs(z, N, Nc, tail))
        X = pm.predict(x0, z)
        scale = max(1.0, float(np.max(np.abs(X_sim))))
        assert np.max(np.abs(X - X_sim)) <= 1e-12 * scale, (
            f"trial {trial}: condensed prediction (5.7) must equal step-by-step simulation (n={n}, m={m}, N={N}, Nc={Nc})")
        assert np.allclose(pm.inputs(z), full_inputs(z, N, Nc, tail), rtol=0, atol=0), (
            "inputs after Nc must follow the documented tail convention exactly")


def test_prediction_shapes_and_thesis_blocks(rng: np.random.Generator) -> None:
    A, B = random_system(rng, 3, 2)
    pm = prediction_matrices(A, B, 5)
    assert pm.Abar.shape == (15, 3) and pm.Bbar.shape == (15, 10), "Abar is (N n, n), Bbar is (N n, N m) when Nc = N"
    assert np.allclose(pm.Abar[6:9], A @ A @ A), "block row 3 of Abar must be A^3 (5.7)"
    assert np.allclose(pm.Bbar[9:12, 2:4], A @ A @ B), "block (4, 2) of Bbar must be A^(4-2-1) B = A^2 B (5.7)"
    assert np.all(pm.Bbar[0:3, 2:] == 0), "Bbar is block lower triangular: x(k+1) does not depend on u(k+1..)"
    assert not pm.Abar.flags.writeable, "prediction matrices are read-only"


def _problem(rng: np.random.Generator, **kw: object) -> MPCProblem:
    n, m = 4, 2
    A, B = random_system(rng, n, m)
    M = rng.standard_normal((n, n))
    base = dict(A=A, B=B, Q=M @ M.T, R=np.diag([2.0, 3.0]), N=8, S=np.eye(n) * 5.0, Nc=5)
    base.update(kw)
    return MPCProblem(**base)  # type: ignore[arg-type]


def test_qp_cost_equals_direct_cost(rng: np.random.Generator) -> None:
    p = _problem(rng)
    qp = condense(p)
    n, m, N, Nc = 4, 2, 8, 5
    for _ in range(10):
        x0, xr = rng.standard_normal(n), rng.standard_normal(n)
        z = rng.standard_normal((Nc, m))
        U = full_inputs(z, N, Nc, "hold")
        X = simulate(p.A, p.B, x0, U)
        direct = sum((X[i] - xr) @ p.Q @ (X[i] - xr) for i in range(N - 1)) + (X[-1] - xr) @ p.S @ (X[-1] - xr)
        direct += sum(u @ p.R @ u for u in U)
        assert np.isclose(qp.cost(z.ravel(), x0, xr), direct, rtol=1e-11, atol=1e-11), (
            "0.5 z'Hz + f'z + c must equal (5.4) summed along the simulated trajectory (Q on x1..x_{N-1}, S on x_N, R on all N inputs)")
    assert np.allclose(qp.H, qp.H.T) and np.linalg.eigvalsh(qp.H).min() > 0, "H = 2(B'QB + R) is symmetric positive definite"


def test_linear_term_is_affine_and_hessian_constant(rng: np.random.Generator) -> None:
    p = _problem(rng)
    qp = condense(p)
    x1, x2, r = rng.standard_normal(4), rng.standard_normal(4), rng.standard_normal(4)
    f = qp.linear_term
    assert np.allclose(f(x1 + 2 * x2, r), f(x1, r) + 2 * f(x2, None)), "f is affine in x: f(x, r) = F_x x - F_r r"
    assert np.allclose(f(x1, r), 2 * qp.prediction.Bbar.T @ qp.Qbar @ (qp.prediction.Abar @ x1 - np.tile(r, 8))), (
        "f = 2 Bbar' Qbar (Abar x - Xr), (5.12)")
    z = rng.standard_normal(10)
    # gradient of the cost w.r.t. z must be H z + f (finite-difference check of the H/f pair)
    g = qp.H @ z + f(x1, r)
    eps = 1e-6
    fd = np.array([(qp.cost(z + eps * e, x1, r) - qp.cost(z - eps * e, x1, r)) / (2 * eps) for e in np.eye(10)])
    assert np.allclose(fd, g, rtol=1e-6, atol=1e-6 * np.abs(g).max()), "H z + f must be the gradient of (5.4) in z"


def test_state_constraint_rows_match_prediction(rng: np.random.Generator) -> None:
    G, g = box_constraints([-1.0, -np.inf, -2.0, -np.inf], [1.0, 0.5, np.inf, np.inf])
    p = _problem(rng, G=G, g=g, u_min=-1.0, u_max=[1.0, 2.0])
    qp = condense(p)
    assert qp.n_constraints == 8 * 4, "one row per finite bound (4 here) per predicted step i = 1..N"
    x0 = rng.standard_normal(4)
    z = rng.standard_normal(10)
    X = qp.prediction.predict(x0, z)
    slack_lib = (qp.upper(x0) - qp.A_ineq @ z) * qp.row_scale
    slack_direct = (g[None, :] - X @ G.T).ravel()
    assert np.allclose(slack_lib, slack_direct, atol=1e-12), (
        "A_ineq z <= upper(x) must be G x(k+i) <= g for i = 1..N (rows scaled by row_scale)")
    assert np.allclose(np.linalg.norm(qp.A_ineq, axis=1), 1.0), "constraint rows are scaled to unit norm"
    assert np.array_equal(qp.lb, np.tile([-1.0, -1.0], 5)) and np.array_equal(qp.ub, np.tile([1.0, 2.0], 5)), (
        "input bounds apply to each of the Nc free moves (the held tail repeats the last one)")


def test_box_constraints_helper() -> None:
    G, g = box_constraints([-np.inf, -0.002], [np.inf, 0.002])
    assert np.array_equal(G, [[0.0, 1.0], [0.0, -1.0]]) and np.array_equal(g, [0.002, 0.002]), (
        "|chi2| <= 0.002 gives the rows +e2' x <= 0.002 and -e2' x <= 0.002")
    with pytest.raises(ValidationError) as e:
        box_constraints([1.0], [0.0])
    assert e.value.field == "lower", "crossed bounds are reported on 'lower'"


@pytest.mark.parametrize("kw, field", [
    (dict(Nc=9), "Nc"),
    (dict(Nc=0), "Nc"),
    (dict(N=0), "N"),
    (dict(R=np.zeros((2, 2))), "R"),
    (dict(Q=-np.eye(4)), "Q"),
    (dict(S=np.ones((3, 3))), "S"),
    (dict(B=np.ones((3, 2))), "B"),
    (dict(u_min=[1.0, 1.0], u_max=[0.0, 2.0]), "u_min"),
    (dict(u_max=[1.0, 2.0, 3.0]), "u_max"),
    (dict(G=np.ones((2, 4))), "g"),
    (dict(G=np.ones((2, 3)), g=np.ones(2)), "G"),
    (dict(G=np.ones((2, 4)), g=np.ones(3)), "g"),
    (dict(tail="last"), "tail"),
    (dict(tail="zero", u_min=0.1, u_max=1.0), "tail"),
])
def test_validation_names_the_field(rng: np.random.Generator, kw: dict, field: str) -> None:
    with pytest.raises(ValidationError) as e:
        _problem(rng, **kw)
    assert e.value.field == field, f"the error must name {field!r}, got {e.value.field!r}: {e.value}"
    assert str(e.value).startswith(field), "the message starts with the field name"


def test_prediction_input_shape_is_checked(rng: np.random.Generator) -> None:
    A, B = random_system(rng, 2, 1)
    pm = prediction_matrices(A, B, 6, 3)
    with pytest.raises(ValidationError) as e:
        pm.predict(np.zeros(2), np.zeros(6))
    assert e.value.field == "U", "predict takes the Nc free moves, not the full N-step sequence"
    with pytest.raises(ValidationError) as e:
        prediction_matrices(A, B, 4, 5)
    assert e.value.field == "Nc", "Nc > N is refused naming 'Nc'"
