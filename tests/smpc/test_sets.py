"""smpc.sets: polytopes, maximal positively invariant sets, the terminal set (6.17) and its chance version (6.4)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.stats

from smpc.errors import SMPCError, ValidationError
from smpc.lqr import dlqr
from smpc.sets import (
    MPINotConvergedWarning,
    MPIResult,
    Polytope,
    cantelli_margins,
    input_constraint_polytope,
    maximal_positively_invariant_set,
    terminal_set,
    tighten_polytope,
)


def _rot(t: float) -> np.ndarray:
    return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])


def _lp_invariance_gap(P: Polytope, A: np.ndarray) -> float:
    """max_i (max_{x in P} H_i A x - h_i) / max(1, |h_i|): <= 0 iff A P is inside P (one LP per row)."""
    return max((P.support(P.H[i] @ A) - P.h[i]) / max(1.0, abs(P.h[i])) for i in range(P.n_constraints))


def _same_set(P: Polytope, Q: Polytope, tol: float = 1e-7) -> bool:
    """Mutual containment checked on vertices (bounded, full-dimensional sets)."""
    return bool(np.all(Q.contains(P.vertices(), tol)) and np.all(P.contains(Q.vertices(), tol)))


# ---------------------------------------------------------------------------------------------------- Polytope
def test_box_chebyshev_center_and_bounding_box() -> None:
    """Box [0,2] x [0,4]: the largest ball has radius 1 (half the narrow side), centre x1 = 1; LP to 1e-9."""
    P = Polytope.box([0.0, 0.0], [2.0, 4.0])
    ball = P.chebyshev_center()
    assert ball.radius == pytest.approx(1.0, abs=1e-9)
    assert ball.center[0] == pytest.approx(1.0, abs=1e-9)
    assert 1.0 - 1e-9 <= ball.center[1] <= 3.0 + 1e-9  # any centre with x2 in [1, 3] is optimal
    lo, hi = P.bounding_box()
    np.testing.assert_allclose(lo, [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(hi, [2.0, 4.0], atol=1e-9)
    assert P.is_bounded() and not P.is_empty()


def test_contains_uses_relative_tolerance_on_normalised_rows() -> None:
    """Row 1000 x <= 1 is the same half-space as x <= 1e-3: a point 1e-10 beyond is accepted at tol 1e-9, 1e-8 beyond is not."""
    P = Polytope(np.array([[1000.0]]), np.array([1.0]))
    assert P.contains([1e-3 + 1e-10])
    assert not P.contains([1e-3 + 1e-8])
    np.testing.assert_array_equal(P.contains(np.array([[0.0], [1.0]])), [True, False])


def test_is_empty_and_empty_chebyshev() -> None:
    """x <= -1 and x >= 1 cannot both hold (exact infeasibility); x <= 1, x >= -1 is the interval of radius 1."""
    empty = Polytope(np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]))
    assert empty.is_empty()
    with pytest.raises(SMPCError):
        empty.chebyshev_center()
    interval = Polytope(np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]))
    assert not interval.is_empty()
    assert interval.chebyshev_center().radius == pytest.approx(1.0, abs=1e-9)


def test_unbounded_chebyshev_radius_is_inf() -> None:
    """A half-plane contains balls of every radius."""
    assert math.isinf(Polytope(np.array([[1.0, 0.0]]), np.array([1.0])).chebyshev_center().radius)
    assert not Polytope(np.array([[1.0, 0.0]]), np.array([1.0])).is_bounded()


def test_remove_redundant_keeps_the_four_facets_of_a_square() -> None:
    """Square |x_i| <= 1 plus x1 + x2 <= 5 (implied: max is 2), a scaled duplicate 3 x1 <= 3 and x1 <= 2: 4 facets remain."""
    H = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [3, 0], [1, 0]], dtype=float)
    h = np.array([1, 1, 1, 1, 5, 3, 2], dtype=float)
    R = Polytope(H, h).remove_redundant()
    assert R.n_constraints == 4
    assert _same_set(R, Polytope.box([-1, -1], [1, 1]))
    np.testing.assert_allclose(np.linalg.norm(R.H, axis=1), 1.0, rtol=1e-12)  # rows normalised


def test_intersect_and_affine_preimage() -> None:
    """{x : A x in [-1,1]^2} with A = diag(2, 0.5) is [-0.5,0.5] x [-2,2]; intersecting with x1 >= 0 halves it."""
    P = Polytope.box([-1, -1], [1, 1]).affine_preimage(np.diag([2.0, 0.5]))
    lo, hi = P.bounding_box()
    np.testing.assert_allclose(lo, [-0.5, -2.0], atol=1e-9)
    np.testing.assert_allclose(hi, [0.5, 2.0], atol=1e-9)
    Q = P.intersect(Polytope(np.array([[-1.0, 0.0]]), np.array([0.0])))
    assert Q.bounding_box()[0][0] == pytest.approx(0.0, abs=1e-9)
    # with an offset: {x : x + b in box}
    S = Polytope.box([-1, -1], [1, 1]).affine_preimage(np.eye(2), [1.0, 0.0])
    np.testing.assert_allclose(S.bounding_box()[0], [-2.0, -1.0], atol=1e-9)


def test_vertices_of_a_triangle() -> None:
    """x >= 0, y >= 0, x + y <= 1 has vertices (0,0), (1,0), (0,1) (to 1e-9)."""
    P = Polytope(np.array([[-1, 0], [0, -1], [1, 1]], dtype=float), np.array([0, 0, 1], dtype=float))
    V = P.vertices()
    assert V.shape == (3, 2)
    for v in ([0, 0], [1, 0], [0, 1]):
        assert np.min(np.max(np.abs(V - np.array(v)), axis=1)) < 1e-9


@pytest.mark.parametrize("build, field", [
    (lambda: Polytope(np.array([1.0, 2.0]), np.array([1.0])), "H"),           # 1-D H
    (lambda: Polytope(np.eye(2), np.array([1.0])), "h"),                      # wrong length
    (lambda: Polytope(np.eye(2), np.array([1.0, np.inf])), "h"),              # infinite bound
    (lambda: Polytope(np.array([[np.nan, 0.0]]), np.array([1.0])), "H"),      # NaN
    (lambda: Polytope.box([1.0, 0.0], [0.0, 1.0]), "upper"),                  # lower > upper
    (lambda: maximal_positively_invariant_set(np.ones((2, 3)), Polytope.box([-1, -1], [1, 1])), "A"),
    (lambda: maximal_positively_invariant_set(np.eye(3) * 0.5, Polytope.box([-1, -1], [1, 1])), "X"),
    (lambda: maximal_positively_invariant_set(np.eye(2) * 0.5, Polytope.box([-1, -1], [1, 1]), max_iter=-1), "max_iter"),
    (lambda: maximal_positively_invariant_set(np.eye(1) * 0.5, Polytope(np.array([[1.0], [-1.0]]), np.array([-1.0, -1.0]))), "X"),
    (lambda: terminal_set(np.eye(1), np.eye(1), np.array([[0.5]]), None, -1, 1), "K"),  # A + BK = 1.5: unstable
    (lambda: terminal_set(np.eye(1), np.eye(1), np.array([[-0.5]]), None, [-1, -1], 1), "u_min"),
    (lambda: tighten_polytope(Polytope.box([-1], [1]), np.eye(1), 0.0), "p"),
    (lambda: tighten_polytope(Polytope.box([-1], [1]), -np.eye(1), 0.5), "X_cov"),
    (lambda: tighten_polytope(Polytope.box([-1], [1]), np.eye(1), 0.5, allocation="best"), "allocation"),
    (lambda: cantelli_margins(np.eye(2), np.eye(2), [0.5, 1.5]), "p"),
])
def test_validation_errors_name_the_field(build, field: str) -> None:
    """Every bad argument raises ValidationError whose .field (and message start) names it."""
    with pytest.raises(ValidationError) as exc:
        build()
    assert exc.value.field == field
    assert str(exc.value).startswith(field + ":")


# ---------------------------------------------------------------------------------------------------- MPI sets
@pytest.mark.parametrize("a", [0.5, -0.9, 0.99])
def test_mpi_scalar_symmetric_interval_is_x_itself(a: float) -> None:
    """x+ = a x, |a| < 1, |x| <= 1: A X is inside X, so O_inf = [-1, 1] and k* = 0 (exact, LP to 1e-9)."""
    res = maximal_positively_invariant_set(np.array([[a]]), Polytope.box([-1.0], [1.0]))
    assert res.converged and res.iterations == 0 and res.certificate.k_star == 0
    lo, hi = res.set.bounding_box()
    assert lo[0] == pytest.approx(-1.0, abs=1e-9) and hi[0] == pytest.approx(1.0, abs=1e-9)
    assert res.certificate.k_bound is not None and res.certificate.k_star <= res.certificate.k_bound


def test_mpi_scalar_asymmetric_interval_closed_form() -> None:
    """x+ = -0.9 x, X = [-1, 2]: -0.9 x in X gives x <= 1/0.9; 0.81 x in X is then implied. O_inf = [-1, 10/9], k* = 1."""
    res = maximal_positively_invariant_set(np.array([[-0.9]]), Polytope.box([-1.0], [2.0]))
    assert res.converged and res.iterations == 1
    lo, hi = res.set.bounding_box()
    assert lo[0] == pytest.approx(-1.0, abs=1e-9)
    assert hi[0] == pytest.approx(10.0 / 9.0, abs=1e-9)
    assert res.n_facets == 2


def test_mpi_jordan_block_closed_form() -> None:
    """A = [[0.5, 1], [0, 0.5]], box |x_i| <= 1. A^k = [[2^-k, k 2^(1-k)], [0, 2^-k]].

    Block 1 adds |0.5 x1 + x2| <= 1. Over O_1 the maximum of 0.25 x1 + x2 is 1 (at (0, 1)), exactly the bound,
    so block 2 is redundant (a degenerate tie handled by the tolerance) and O_inf = O_1: a hexagon with vertices
    (+-1, -+1), (+-1, +-0.5), (0, +-1). Certificate margins of block 2 are (0, 0.75, 0, 0.75) to 1e-9.
    """
    res = maximal_positively_invariant_set(np.array([[0.5, 1.0], [0.0, 0.5]]), Polytope.box([-1, -1], [1, 1]))
    assert res.converged and res.iterations == 1 and res.n_facets == 6
    expected = Polytope(np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [0.5, 1], [-0.5, -1]], dtype=float), np.ones(6))
    assert _same_set(res.set, expected, tol=1e-9)
    np.testing.assert_allclose(np.sort(res.certificate.margins), [0.0, 0.0, 0.75, 0.75], atol=1e-9)
    assert res.certificate.min_margin >= -1e-9


@pytest.fixture(scope="module")
def rot_case() -> tuple[np.ndarray, Polytope, MPIResult]:
    A = 0.95 * _rot(0.4)
    X = Polytope.box([-1.0, -2.0], [1.0, 2.0])
    return A, X, maximal_positively_invariant_set(A, X)


def test_mpi_rotation_contraction_invariance_vertices_and_lp(rot_case) -> None:
    """0.95 R(0.4) on [-1,1] x [-2,2]: O_inf is invariant (A v in O for every vertex v, and the LP gap <= 1e-9),
    lies in X, contains the origin in its interior, and k* <= the a-priori Lyapunov bound."""
    A, X, res = rot_case
    assert res.converged
    O = res.set
    V = O.vertices()
    assert np.all(O.contains(V @ A.T, tol=1e-9))
    assert _lp_invariance_gap(O, A) <= 1e-9
    assert np.all(X.contains(V, tol=1e-9))
    assert O.contains(np.zeros(2)) and O.chebyshev_center().radius > 0.1
    cert = res.certificate
    assert cert.k_star == res.iterations and cert.k_bound is not None and cert.k_star <= cert.k_bound
    assert 0.95 <= cert.contraction_rate < 1.0  # the Lyapunov rate cannot beat the spectral radius 0.95


def test_mpi_rotation_contraction_against_brute_force(rot_case, rng) -> None:
    """Maximality and invariance by simulation: of 20000 uniform points in a box around X, those in O_inf stay in X
    for 300 steps; those outside (by > 1e-6) leave X within k* steps, since x not in O_{k*} means A^j x not in X for
    some j <= k*. Zero exceptions allowed (the boundary layer of width 1e-6 is excluded)."""
    A, X, res = rot_case
    O, k = res.set, res.iterations
    pts = rng.uniform([-1.2, -2.4], [1.2, 2.4], size=(20000, 2))
    Hn = O.normalized()
    slack = np.max(pts @ Hn.H.T - Hn.h, axis=1)
    inside, outside = pts[slack < -1e-6], pts[slack > 1e-6]
    assert inside.shape[0] > 2000 and outside.shape[0] > 2000
    x = inside.copy()
    for _ in range(300):
        assert np.all(X.contains(x, tol=1e-9))
        x = x @ A.T
    left = np.zeros(outside.shape[0], dtype=bool)
    x = outside.copy()
    for _ in range(k + 1):
        left |= ~X.contains(x, tol=0.0)
        x = x @ A.T
    assert np.all(left)


def test_mpi_without_scaling_or_pruning_gives_the_same_set(rot_case) -> None:
    """The state scaling and the pruning of implied rows change the LPs, not the set (vertices to 1e-7)."""
    A, X, res = rot_case
    for kw in ({"scaling": None}, {"prune": False}, {"scaling": [3.0, 0.1]}):
        other = maximal_positively_invariant_set(A, X, **kw)
        assert other.iterations == res.iterations
        assert _same_set(other.set, res.set)


def test_mpi_non_convergence_is_flagged_and_warned(rot_case) -> None:
    """max_iter below k*: converged=False, a MPINotConvergedWarning, iterations = max_iter, the set is an outer
    approximation (contains every vertex of O_inf) and is not invariant (LP gap > 1e-6)."""
    A, X, res = rot_case
    assert res.iterations >= 3
    with pytest.warns(MPINotConvergedWarning, match="not converged"):
        short = maximal_positively_invariant_set(A, X, max_iter=1)
    assert not short.converged and short.is_outer_approximation and short.iterations == 1
    assert short.certificate.k_star is None and short.certificate.min_margin < 0
    assert np.all(short.set.contains(res.set.vertices(), tol=1e-9))
    assert _lp_invariance_gap(short.set, A) > 1e-6
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        quiet = maximal_positively_invariant_set(A, X, max_iter=0, warn=False)  # flag only, no warning
    assert not quiet.converged and quiet.iterations == 0
    assert _same_set(quiet.set, X)


def test_mpi_empty_when_origin_outside() -> None:
    """x+ = 0.5 x, X = [1, 2]: A^k x -> 0 leaves X, so O_inf is empty (O_1 = [1,2] ∩ [2,4] = {2}, O_2 = empty)."""
    res = maximal_positively_invariant_set(np.array([[0.5]]), Polytope.box([1.0], [2.0]))
    assert res.converged and res.set.is_empty()
    assert res.certificate.k_bound is None  # the contraction bound needs the origin inside X


# ---------------------------------------------------------------------------------------------------- terminal set on the arm
ARM_Q = np.diag([50.0, 1.0, 1.0, 1.0])
ARM_R = 100.0
ARM_X = Polytope.box([-math.pi, -0.0021, -np.inf, -0.02], [0.5236, 0.0021, np.inf, 0.02])
ARM_U = 0.124


@pytest.fixture(scope="module")
def arm_terminal():
    from plants.flexible_arm.model import arm_model

    sysd = arm_model().discrete(0.02)
    K = dlqr(sysd.A, sysd.B, ARM_Q, ARM_R).K
    res = terminal_set(sysd.A, sysd.B, K, ARM_X, -ARM_U, ARM_U)
    return sysd, K, res


def test_arm_terminal_set_counts(arm_terminal) -> None:
    """Section 6.6 example (Ts = 0.02, Q = diag(50,1,1,1), R = 100): k* = 13 and 49 facets, reproducible exactly
    (integers: the smallest certificate margin, 3.9e-3, and the smallest facet margin, 2e-6, are far above tol).
    The a-priori bound k_bound (253) is loose but must hold."""
    _, _, res = arm_terminal
    assert res.converged
    assert res.iterations == 13
    assert res.n_facets == 49
    assert res.certificate.min_margin > 1e-3
    assert res.certificate.k_bound is not None and res.iterations <= res.certificate.k_bound


def test_arm_terminal_set_is_invariant_and_admissible(arm_terminal) -> None:
    """(6.17): A_c Xf in Xf by LP (gap <= 1e-9 relative) and on all vertices; Xf in X; |K x| <= 0.124 on Xf (LP);
    the origin is an interior point."""
    sysd, K, res = arm_terminal
    Ac = sysd.A + sysd.B @ K
    Xf = res.set
    assert _lp_invariance_gap(Xf, Ac) <= 1e-9
    V = Xf.vertices()
    assert np.all(Xf.contains(V @ Ac.T, tol=1e-9))
    assert np.all(ARM_X.contains(V, tol=1e-9))
    assert Xf.support(K[0]) <= ARM_U * (1 + 1e-9) and Xf.support(-K[0]) <= ARM_U * (1 + 1e-9)
    assert Xf.contains(np.zeros(4)) and np.all(Xf.h > 0)


def test_arm_terminal_set_is_maximal(arm_terminal) -> None:
    """Vertices pushed out by 1 % (outside Xf, which is convex around the origin) violate a state or input bound
    within k* = 13 steps of u = K x: no admissible point is missing from Xf. Pulled in by 1 % they never do (500
    steps), so the check is not passing merely because boundary points fail a zero-tolerance test."""
    sysd, K, res = arm_terminal
    Ac = sysd.A + sysd.B @ K
    XU = ARM_X.intersect(input_constraint_polytope(K, -ARM_U, ARM_U))
    x = 0.99 * res.set.vertices()
    for _ in range(500):
        assert np.all(XU.contains(x, tol=0.0))
        x = x @ Ac.T
    x = 1.01 * res.set.vertices()
    left = np.zeros(x.shape[0], dtype=bool)
    for _ in range(res.iterations + 1):
        left |= ~XU.contains(x, tol=0.0)
        x = x @ Ac.T
    assert np.all(left)


def test_arm_non_convergence(arm_terminal) -> None:
    """max_iter = 5 < k* = 13 on the arm: flagged and warned, never silent."""
    sysd, K, _ = arm_terminal
    with pytest.warns(MPINotConvergedWarning):
        res = terminal_set(sysd.A, sysd.B, K, ARM_X, -ARM_U, ARM_U, max_iter=5)
    assert not res.converged and res.iterations == 5 and res.certificate.k_star is None


# ---------------------------------------------------------------------------------------------------- chance version (6.4)
def test_cantelli_margin_formula() -> None:
    """(6.14): row h = (1, 1), X = diag(1, 3): sqrt(h'Xh) = 2; p = 0.2 gives 2 * sqrt(4) = 4; p = 1 gives 0 (exact)."""
    m = cantelli_margins(np.array([[1.0, 1.0], [1.0, 1.0]]), np.diag([1.0, 3.0]), [0.2, 1.0])
    np.testing.assert_allclose(m, [4.0, 0.0], rtol=1e-14, atol=0)


def test_tighten_union_bound_back_offs() -> None:
    """Box |x_i| <= 1 (4 facets), X = diag(0.01, 0.04), p_xf = 0.2: p_i = 0.05, sqrt((1-p_i)/p_i) = sqrt(19), so the
    box shrinks to |x1| <= 1 - 0.1 sqrt(19), |x2| <= 1 - 0.2 sqrt(19) (to 1e-9)."""
    T = tighten_polytope(Polytope.box([-1, -1], [1, 1]), np.diag([0.01, 0.04]), 0.2)
    lo, hi = T.bounding_box()
    np.testing.assert_allclose(hi, [1 - 0.1 * math.sqrt(19), 1 - 0.2 * math.sqrt(19)], atol=1e-9)
    np.testing.assert_allclose(lo, -hi, atol=1e-9)
    per_row = tighten_polytope(Polytope.box([-1, -1], [1, 1]), np.diag([0.01, 0.04]), 0.2, allocation="per_face")
    np.testing.assert_allclose(per_row.bounding_box()[1], [1 - 0.1 * 2.0, 1 - 0.2 * 2.0], atol=1e-9)  # sqrt(0.8/0.2) = 2


def test_tighten_mean_only_p_one() -> None:
    """p_xf = 1 (Remark 1): no back-off, the set itself constrains the mean (same set to 1e-12)."""
    P = Polytope.box([-1, -2], [1, 2])
    T = tighten_polytope(P, np.eye(2), 1.0)
    assert _same_set(T, P, tol=1e-12)


def test_tighten_monte_carlo_gaussian(rng) -> None:
    """(6.4) by Monte Carlo: xbar at the worst point of the tightened set (a vertex, two facets active), x ~ N(xbar, X)
    with a correlated X; the 99 % Clopper-Pearson upper bound of P(x not in P) over 200000 samples is below p_xf."""
    p_xf = 0.3
    P = Polytope(np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1]], dtype=float), np.array([1, 1, 1, 1, 1.5]))
    Xc = np.array([[0.02, 0.012], [0.012, 0.03]])
    T = tighten_polytope(P, Xc, p_xf)
    assert not T.is_empty()
    V = T.vertices()
    n = 200_000
    worst_high = 0.0
    for xbar in V:
        x = rng.multivariate_normal(xbar, Xc, size=n)
        k = int(np.count_nonzero(~P.contains(x, tol=0.0)))
        ci = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=0.99, method="exact")
        worst_high = max(worst_high, ci.high)
    assert worst_high < p_xf
    # the Gaussian needs far less: conservatism of Cantelli + union bound (documented), here a factor > 5
    assert worst_high < p_xf / 5


def test_tighten_monte_carlo_worst_case_for_cantelli(rng) -> None:
    """One facet, p = 0.25, the two-point error that makes Cantelli tight: e = +s a w.p. p, -s / a otherwise,
    a = sqrt((1-p)/p). With xbar on the tightened bound the error lands exactly on b; shifted inward by 1e-9 the
    violation frequency is 0, shifted outward by 1e-9 it is p (CP interval containing 0.25): the back-off is sharp."""
    p, s = 0.25, 0.1
    a = math.sqrt((1 - p) / p)
    P = Polytope(np.array([[1.0]]), np.array([1.0]))
    T = tighten_polytope(P, np.array([[s * s]]), p)
    b_t = T.h[0] / T.H[0, 0]
    assert b_t == pytest.approx(1.0 - s * a, abs=1e-12)
    n = 100_000
    e = np.where(rng.uniform(size=n) < p, s * a, -s / a)
    assert np.mean(e) == pytest.approx(0.0, abs=5e-3) and np.var(e) == pytest.approx(s * s, rel=3e-2)
    assert np.count_nonzero(~P.contains((b_t - 1e-9 + e)[:, None], tol=0.0)) == 0
    k = int(np.count_nonzero(~P.contains((b_t + 1e-9 + e)[:, None], tol=0.0)))
    ci = scipy.stats.binomtest(k, n).proportion_ci(confidence_level=0.99, method="exact")
    assert ci.low <= p <= ci.high


def test_arm_terminal_chance_constraint_is_empty_under_lq_covariance(arm_terminal) -> None:
    """Documented finding: with the covariance of 20 steps of torque noise (variance 4e-4) under u = K_LQ x, the
    deflection-rate std (0.032) exceeds its bound (0.02), so the tightened Xf is empty for p_xf = 0.6 (union and even
    per-facet), and non-empty for the mean-only p_xf = 1."""
    sysd, K, res = arm_terminal
    Ac = sysd.A + sysd.B @ K
    Xc = np.zeros((4, 4))
    for _ in range(20):
        Xc = Ac @ Xc @ Ac.T + 4e-4 * sysd.F @ sysd.F.T
    assert math.sqrt(Xc[3, 3]) == pytest.approx(0.0322, abs=5e-4)
    assert tighten_polytope(res.set, Xc, 0.6).is_empty()
    assert tighten_polytope(res.set, Xc, 0.6, allocation="per_face").is_empty()
    assert not tighten_polytope(res.set, Xc, 1.0).is_empty()


def test_lp_max_agrees_with_scipy_linprog_on_random_lps() -> None:
    # reason: the module's LPs go to HiGHS through highspy directly; scipy's linprog(method="highs") is an
    # independent wrapper of the same solver: statuses must agree and optimal values to 1e-8 (relative),
    # over feasible, infeasible and unbounded instances
    import math

    from scipy.optimize import linprog

    from smpc.sets.lp import HIGHS_OPTIONS, lp_max

    rng = np.random.default_rng(12)
    seen = set()
    for t in range(300):
        n, m = int(rng.integers(2, 6)), int(rng.integers(1, 30))
        H = rng.normal(size=(m, n))
        h = rng.normal(size=m) + (1.0 if t % 3 else -1.0)
        c = rng.normal(size=n)
        ours = lp_max(c, H, h)
        ref = linprog(-c, A_ub=H, b_ub=h, bounds=[(None, None)] * n, method="highs", options=HIGHS_OPTIONS)
        status = {0: "optimal", 2: "infeasible", 3: "unbounded"}[ref.status]
        seen.add(status)
        assert ours.status == status, t
        if status == "optimal":
            assert math.isclose(ours.value, -ref.fun, rel_tol=1e-8, abs_tol=1e-8)
            assert np.all(H @ ours.x <= h + 1e-8 * np.maximum(1, np.abs(h)))
    assert seen == {"optimal", "infeasible", "unbounded"}
