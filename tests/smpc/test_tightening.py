"""smpc.tightening: Cantelli (6.14), its linearisation (6.15), Remark 1, checked by Monte Carlo and algebra.

Monte Carlo checks of the inequality itself: samples with mean on the tightened boundary and the
given covariance; ``k`` of ``n`` violate ``b'x >= xmax``. The claim ``P <= p`` is accepted when the
exact (Clopper-Pearson) lower confidence limit at level 0.999 is ``<= p``, i.e. the data are
consistent with ``P <= p``; a true ``P > p`` by more than a few standard errors would fail. Where the
true probability is known in closed form (Gaussian, uniform, Rademacher, Cantelli's extremal
two-point law) the test also checks that it lies in the interval, which shows how conservative the
bound is (e.g. Gaussian at p = 0.6: 0.207) and that it is attained by the extremal law.

Distributions that put an atom exactly on ``xmax`` (two-point laws) are counted with the event
``b'x >= xmax - 1e-9 |scale|`` so rounding cannot hide the atom; the enlarged event only makes the
``<= p`` check harder.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from plants.flexible_arm.model import arm_model
from smpc.constraints import ChanceConstraint, stack_constraints
from smpc.errors import ValidationError
from smpc.lqr import dlqr
from smpc.propagation import UniformNoise, constant_gain, propagate, simulate_ensemble
from smpc.tightening import (
    cantelli_factor,
    constraint_residuals,
    directional_variance,
    exact_margin,
    linearisation_point,
    linearised_margin,
    linearised_tightening,
    tightened_bound,
    tightened_bound_exact,
    tightened_bound_linearised,
    tightened_bounds,
)

LEVEL = 0.999
N_MC = 200_000
PS = [0.05, 0.2, 0.5, 0.6, 0.9]


def _ci(k: int, n: int):
    return stats.binomtest(k, n).proportion_ci(confidence_level=LEVEL, method="exact")


# unit-variance, zero-mean standardised laws z; y = ybar + sigma z
def _z(kind: str, p: float, rng: np.random.Generator, n: int) -> np.ndarray:
    c = math.sqrt((1 - p) / p)
    if kind == "gaussian":
        return rng.standard_normal(n)
    if kind == "uniform":
        return rng.uniform(-math.sqrt(3), math.sqrt(3), n)
    if kind == "rademacher":
        return rng.choice([-1.0, 1.0], n)
    if kind == "extremal":   # Cantelli's extremal law at alpha = c sigma: +c w.p. p, -1/c w.p. 1 - p
        return np.where(rng.random(n) < p, c, -1.0 / c)
    raise AssertionError(kind)


def _true_probability(kind: str, p: float) -> float:
    """P(z >= sqrt((1-p)/p)) in closed form for each standardised law."""
    c = math.sqrt((1 - p) / p)
    return {"gaussian": float(stats.norm.sf(c)),
            "uniform": max(0.0, (math.sqrt(3) - c) / (2 * math.sqrt(3))),
            "rademacher": 0.5 if c <= 1.0 + 1e-12 else 0.0,
            "extremal": p}[kind]


@pytest.mark.parametrize("kind", ["gaussian", "uniform", "rademacher", "extremal"])
@pytest.mark.parametrize("p", PS)
def test_cantelli_bound_holds_scalar(kind: str, p: float) -> None:
    """Mean on the exact bound (6.14): CP lower limit <= p; the known true probability lies in the 0.999 CP interval."""
    rng = np.random.default_rng(int(1e6 * p) + len(kind))
    xmax, sigma = 0.0021, 7e-4            # the arm's deflection bound and a typical predicted std
    ybar = tightened_bound_exact([1.0], xmax, p, [[sigma**2]])
    assert ybar == pytest.approx(xmax - sigma * math.sqrt((1 - p) / p), rel=1e-14)
    y = ybar + sigma * _z(kind, p, rng, N_MC)
    k = int(np.sum(y >= xmax - 1e-9 * xmax))
    ci = _ci(k, N_MC)
    assert ci.low <= p
    truth = _true_probability(kind, p)
    assert ci.low <= truth <= ci.high
    if kind == "extremal" or (kind == "rademacher" and p == 0.5):
        assert abs(k / N_MC - p) < 0.005           # the bound is attained: Cantelli is tight


@pytest.mark.parametrize("kind", ["gaussian", "uniform", "rademacher", "extremal"])
@pytest.mark.parametrize("rank", [3, 1])
def test_cantelli_bound_holds_vector(kind: str, rank: int) -> None:
    """x in R^3 with mean on the bound and covariance X (full rank or rank 1): CP lower limit <= p = 0.6; extremal ~ p."""
    p = 0.6
    rng = np.random.default_rng(100 * rank + len(kind))
    L = rng.standard_normal((3, rank))
    X = L @ L.T
    b = np.array([0.3, -1.2, 0.7])
    xmax = 1.5
    s = b @ X @ b
    xbar = rng.standard_normal(3)
    xbar += (tightened_bound_exact(b, xmax, p, X) - b @ xbar) / (b @ b) * b   # b'xbar on (6.14)
    if kind == "extremal":
        # along X b the law of b'x is the extremal two-point one; the rest is Gaussian with covariance X - Xbb'X/s
        y = math.sqrt(s) * _z(kind, p, rng, N_MC)
        Rm = X - np.outer(X @ b, X @ b) / s
        lam, V = np.linalg.eigh(Rm)
        rest = rng.standard_normal((N_MC, 3)) @ (V * np.sqrt(np.clip(lam, 0, None))).T
        # project out b exactly: (I - X b b'/s) keeps the covariance Rm (Rm b = 0) and removes the
        # sqrt(rounding) ~ 1e-8 component along b that the eigen square root leaves
        rest -= np.outer(rest @ b, X @ b) / s
        x = xbar + np.outer(y, X @ b / s) + rest
    else:
        z = np.stack([_z(kind, p, rng, N_MC) for _ in range(rank)], axis=1)
        x = xbar + z @ L.T
    emp_cov = np.cov(x.T)
    assert np.allclose(emp_cov, X, atol=0.03 * np.abs(X).max())   # the samples do have covariance X
    k = int(np.sum(x @ b >= xmax - 1e-9 * xmax))
    ci = _ci(k, N_MC)
    assert ci.low <= p
    if kind == "extremal":
        assert ci.low <= p <= ci.high


@pytest.mark.parametrize("p", [0.6, 0.1])
def test_tightening_on_the_arm_with_bounded_noise(p: float) -> None:
    """End to end: arm (Ts 0.02, F = B, W = 4e-4, K_LQ), uniform bounded noise, deflection constraints with xmax chosen
    so that (6.14) is active at every step 1..20 (and, separately, (6.15) at eps = 0.2): empirical P <= p at every step."""
    sysd = arm_model().discrete(0.02)
    K = dlqr(sysd.A, sysd.B, np.diag([50.0, 1, 1, 1]), 100.0).K
    N, M = 20, 40_000
    x0 = np.array([-np.pi / 2, 0.0, 0.0, 0.0])
    ubar = np.full((N, 1), 0.05)
    Ks = constant_gain(K, N)
    prop = propagate(sysd.A, sysd.B, sysd.F, 4e-4, x0, ubar, Ks)
    ens = simulate_ensemble(sysd.A, sysd.B, sysd.F, x0, ubar, Ks, prop.xbar, UniformNoise(4e-4), M, 42)
    eps, kq = 0.2, (1 - p) / p
    for b in (np.array([0.0, 1.0, 0, 0]), np.array([0.0, -1.0, 0, 0])):
        s = prop.state_variance(b)[1:]
        mean = prop.xbar[1:] @ b
        y = ens.x[1:] @ b                                            # (N, M) samples of b'x(i)
        # exact: xmax_i = mean_i + sqrt(s_i) c puts b'xbar(i) on the bound of (6.14)
        xmax = mean + np.sqrt(s) * math.sqrt(kq)
        assert np.allclose([tightened_bound_exact(b, xmax[i], p, prop.X[i + 1]) for i in range(N)], mean, rtol=0, atol=1e-15)
        # linearised: xmax_i solving (1 - eps/2) xmax^2 - mean xmax - kq s/(2 eps) = 0 puts b'xbar(i) on (6.15)
        a2, a1, a0 = 1 - eps / 2, -mean, -kq * s / (2 * eps)
        xlin = (-a1 + np.sqrt(a1 * a1 - 4 * a2 * a0)) / (2 * a2)
        assert np.allclose([tightened_bound_linearised(b, xlin[i], p, prop.X[i + 1], eps) for i in range(N)], mean,
                           rtol=0, atol=1e-12)
        assert np.all(xlin >= xmax)                                  # (6.15) backs off more than (6.14)
        for bounds in (xmax, xlin):
            k = np.sum(y >= bounds[:, None], axis=1)
            # the CP lower limit increases with k: checking the worst step checks them all
            assert _ci(int(k.max()), M).low <= p
            assert k.max() / M < p


# --------------------------------------------------------------------------------------------
# linearised vs exact
# --------------------------------------------------------------------------------------------
def test_linearised_never_exceeds_exact_on_a_grid() -> None:
    """Grid over X (random PSD 3x3, 20 of them, scaled 1e-6..1e2), p, eps, xmax > 0: lin <= exact, and the gap equals
    (delta0 - sqrt(k s))^2 / (2 delta0) to 1e-9 relative (the AM-GM identity that proves it)."""
    rng = np.random.default_rng(2024)
    b = np.array([1.0, -0.5, 2.0])
    n_checked = 0
    for scale in np.logspace(-6, 2, 20):
        L = rng.standard_normal((3, rng.integers(1, 4)))
        X = scale * L @ L.T
        s = b @ X @ b
        for p in [0.01, 0.1, 0.3, 0.6, 0.9, 0.999]:
            for eps in [0.01, 0.1, 0.2, 0.5, 1.0]:
                for xmax in [1e-3, 0.0021, 0.5236, math.pi, 50.0]:
                    ex = tightened_bound_exact(b, xmax, p, X)
                    li = tightened_bound_linearised(b, xmax, p, X, eps)
                    d0, kq = eps * xmax, (1 - p) / p
                    gap = (d0 - math.sqrt(kq * s)) ** 2 / (2 * d0)
                    assert li <= ex + 1e-12 * abs(ex)
                    assert (ex - li) == pytest.approx(gap, rel=1e-9, abs=1e-12 * (abs(xmax) + gap))
                    n_checked += 1
    assert n_checked == 20 * 6 * 5 * 5


@settings(max_examples=300, deadline=None)
@given(s=st.floats(0.0, 1e6), p=st.floats(1e-6, 1.0), d0=st.floats(1e-6, 1e3))
def test_linearised_margin_majorises_exact_margin(s: float, p: float, d0: float) -> None:
    """For every variance s >= 0, p in (0, 1], delta0 > 0: linearised margin >= exact margin (to rounding)."""
    lin = linearised_margin(s, p, d0)
    ex = exact_margin(s, p)
    assert lin >= ex - 1e-12 * max(1.0, ex)


@pytest.mark.parametrize("p, eps, xmax", [(0.6, 0.2, 0.0021), (0.1, 0.5, 1.0), (0.9, 1.0, 3.0)])
def test_linearisation_is_tight_at_the_tangent_variance(p: float, eps: float, xmax: float) -> None:
    """At s* = (eps xmax)^2 p/(1-p) both bounds equal xmax (1 - eps) to 1e-12; off it the linearised one is strictly lower."""
    s_star = (eps * xmax) ** 2 * p / (1 - p)
    X = np.array([[s_star]])
    assert tightened_bound_exact([1.0], xmax, p, X) == pytest.approx(xmax * (1 - eps), rel=1e-12)
    assert tightened_bound_linearised([1.0], xmax, p, X, eps) == pytest.approx(xmax * (1 - eps), rel=1e-12)
    for f in (0.0, 0.25, 4.0):
        Xf = np.array([[f * s_star]])
        assert tightened_bound_linearised([1.0], xmax, p, Xf, eps) < tightened_bound_exact([1.0], xmax, p, Xf)


def test_formulas_match_the_thesis() -> None:
    """(6.14) and (6.15) exactly as printed, on an arm-like X and the deflection direction, to 1e-15 relative."""
    X = np.diag([1e-4, 5e-7, 1e-3, 1e-3])
    b, xmax, p, eps = np.array([0.0, 1.0, 0.0, 0.0]), 0.0021, 0.6, 0.2
    s = b @ X @ b
    assert tightened_bound_exact(b, xmax, p, X) == pytest.approx(xmax - math.sqrt(s) * math.sqrt((1 - p) / p), rel=1e-15)
    assert tightened_bound_linearised(b, xmax, p, X, eps) == pytest.approx(
        (1 - 0.5 * eps) * xmax - (1 - p) / (2 * eps * xmax * p) * s, rel=1e-15)
    # X = 0: exact leaves xmax, linearised still backs off eps xmax / 2 (a deterministic margin of 10% of 0.0021 / 2)
    Z = np.zeros((4, 4))
    assert tightened_bound_exact(b, xmax, p, Z) == xmax
    assert tightened_bound_linearised(b, xmax, p, Z, eps) == pytest.approx(0.9 * xmax, rel=1e-15)


# --------------------------------------------------------------------------------------------
# p = 1 (Remark 1), xmax <= 0
# --------------------------------------------------------------------------------------------
def test_p_one_is_the_mean_constraint() -> None:
    """p = 1: exact, linearised and "mean" all give xmax whatever X (Remark 1); just below 1 (6.15) tends to (1 - eps/2) xmax."""
    X = np.diag([4.0, 1.0])
    b = np.array([1.0, 1.0])
    for method in ("exact", "linearised", "mean"):
        assert tightened_bound(b, 2.0, 1.0, X, method, eps=0.2) == 2.0
    assert tightened_bound(b, 2.0, 0.3, X, "mean") == 2.0
    assert cantelli_factor(1.0) == 0.0
    assert tightened_bound_linearised(b, 2.0, 1 - 1e-12, X, 0.2) == pytest.approx(1.8, abs=1e-9)   # the discontinuity
    assert tightened_bound_exact(b, 2.0, 1 - 1e-12, X) == pytest.approx(2.0, abs=1e-5)            # continuous
    lt = linearised_tightening([ChanceConstraint.upper(b, 2.0, 1.0)], on="state", dimension=2, eps=0.2)
    assert lt.cov_coefficients[0] == 0.0 and lt.rhs[0] == 2.0
    # bound <= 0 is fine at p = 1 (no linearisation point needed)
    assert tightened_bound_linearised(b, -1.0, 1.0, X, 0.2) == -1.0


def test_negative_bound_needs_an_explicit_linearisation_point() -> None:
    """xmax < 0: (6.15) at delta0 = eps xmax would give a bound ABOVE xmax and above (6.14) (anti-conservative);
    it is refused (field 'bound'), and any delta0 > 0 gives a valid bound <= the exact one."""
    b, p, eps = np.array([1.0]), 0.6, 0.2
    X = np.array([[0.01]])
    xmax = -0.5
    raw = (1 - 0.5 * eps) * xmax - (1 - p) / (2 * eps * xmax * p) * 0.01       # the printed formula, blindly
    exact = tightened_bound_exact(b, xmax, p, X)
    assert raw > xmax > exact                                                   # loosens instead of tightening
    for bad in (-0.5, 0.0):
        with pytest.raises(ValidationError) as info:
            tightened_bound_linearised(b, bad, p, X, eps)
        assert info.value.field == "bound"
    ok = tightened_bound_linearised(b, xmax, p, X, delta0=0.1)
    assert ok <= exact and ok == pytest.approx(xmax - 0.05 - (1 - p) / (2 * 0.1 * p) * 0.01, rel=1e-15)
    # the raw formula puts the mean above xmax: with Gaussian noise of std 0.1, P(y >= xmax) = Phi((raw - xmax)/0.1) = 0.747 > p
    rng = np.random.default_rng(9)
    y = raw + 0.1 * rng.standard_normal(N_MC)
    ci = _ci(int(np.sum(y >= xmax)), N_MC)
    assert ci.low > p
    assert ci.low <= stats.norm.cdf((raw - xmax) / 0.1) <= ci.high


# --------------------------------------------------------------------------------------------
# vectorised forms and the SDP's affine data
# --------------------------------------------------------------------------------------------
THESIS_CONSTRAINTS = (ChanceConstraint.box(0, -math.pi, 0.5236, 0.6, size=4)
                      + ChanceConstraint.box(1, -0.0021, 0.0021, 0.6, size=4)
                      + ChanceConstraint.box(3, -0.02, 0.02, 0.6, size=4)
                      + ChanceConstraint.box(0, -0.124, 0.124, 0.6, size=1, on="input"))


@pytest.fixture(scope="module")
def arm_prop():
    sysd = arm_model().discrete(0.02)
    K = dlqr(sysd.A, sysd.B, np.diag([50.0, 1, 1, 1]), 100.0).K
    return propagate(sysd.A, sysd.B, sysd.F, 4e-4, [-np.pi / 2, 0, 0, 0], np.zeros((20, 1)), constant_gain(K, 20))


@pytest.mark.parametrize("method", ["exact", "linearised", "mean"])
def test_vectorised_bounds_equal_the_scalar_function(method: str, arm_prop) -> None:
    """tightened_bounds over (21, 4, 4) X and the thesis's 6 state constraints equals a loop of tightened_bound (1e-15)."""
    out = tightened_bounds(THESIS_CONSTRAINTS, arm_prop.X, method, on="state", eps=0.2)
    states = [c for c in THESIS_CONSTRAINTS if c.on == "state"]
    assert out.shape == (21, 6)
    for i in range(21):
        for j, c in enumerate(states):
            ref = tightened_bound(c.direction, c.bound, c.probability, arm_prop.X[i], method, eps=0.2)
            assert out[i, j] == pytest.approx(ref, rel=1e-15, abs=1e-18)
    ou = tightened_bounds(THESIS_CONSTRAINTS, arm_prop.U, method, on="input", eps=0.2)
    assert ou.shape == (20, 2)
    if method != "mean":
        assert np.all(ou[0] == (0.124 if method == "exact" else 0.9 * 0.124))   # U(0) = 0 since K(0) = 0


def test_linearised_tightening_is_affine_in_the_covariance(arm_prop) -> None:
    """lhs(xbar, a X1 + (1-a) X2) = a lhs(X1) + (1-a) lhs(X2) to 1e-15; tr(W_j X) = coef_j b_j'X b_j; residual sign = bound test."""
    lt = linearised_tightening(THESIS_CONSTRAINTS, on="state", dimension=4, eps=0.2)
    X1, X2, xb = arm_prop.X[5], arm_prop.X[20], arm_prop.xbar[7]
    a = 0.3
    mix = lt.lhs(xb, a * X1 + (1 - a) * X2)
    assert np.allclose(mix, a * lt.lhs(xb, X1) + (1 - a) * lt.lhs(xb, X2), rtol=1e-14, atol=1e-15)
    Wj = lt.cov_weights()
    assert np.allclose(np.einsum("rjk,kj->r", Wj, X1), lt.cov_coefficients * directional_variance(lt.directions, X1), rtol=1e-14)
    assert np.all(lt.cov_coefficients >= 0)
    # (6.15) coefficients: (1-p)/(2 eps xmax p) and rhs (1 - eps/2) xmax
    st_ = stack_constraints(THESIS_CONSTRAINTS, "state", 4)
    assert np.allclose(lt.cov_coefficients, 0.4 / (2 * 0.2 * st_.bounds * 0.6), rtol=1e-15)
    assert np.allclose(lt.rhs, 0.9 * st_.bounds, rtol=1e-15)
    res = lt.residuals(arm_prop.xbar, arm_prop.X)
    ref = constraint_residuals(THESIS_CONSTRAINTS, arm_prop.xbar, arm_prop.X, "linearised", on="state", eps=0.2)
    assert np.allclose(res, ref, rtol=1e-12, atol=1e-15)
    lm = linearised_tightening(THESIS_CONSTRAINTS, on="state", dimension=4, mean_only=True)
    assert np.all(lm.cov_coefficients == 0) and np.array_equal(lm.rhs, st_.bounds)


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("call, field", [
    (lambda: tightened_bound_exact([1.0], 1.0, 0.0, [[1.0]]), "probability"),
    (lambda: tightened_bound_exact([1.0], 1.0, 1.5, [[1.0]]), "probability"),
    (lambda: tightened_bound_linearised([1.0], 1.0, 0.5, [[1.0]], 0.0), "eps"),
    (lambda: tightened_bound_linearised([1.0], 1.0, 0.5, [[1.0]], 1.5), "eps"),
    (lambda: tightened_bound_linearised([1.0], 1.0, 0.5, [[1.0]]), "eps"),
    (lambda: tightened_bound_linearised([1.0], 1.0, 0.5, [[1.0]], delta0=-1.0), "delta0"),
    (lambda: tightened_bound([1.0], 1.0, 0.5, [[1.0]], "cubic"), "method"),
    (lambda: tightened_bound([1.0, 0.0], 1.0, 0.5, [[1.0]]), "directions"),
    (lambda: tightened_bound([1.0], np.inf, 0.5, [[1.0]]), "bound"),
    (lambda: tightened_bound([1.0], 1.0, 0.5, [1.0]), "cov"),
    (lambda: exact_margin(-1.0, 0.5), "variance"),
    (lambda: linearisation_point(-2.0, 0.2), "bound"),
    (lambda: tightened_bounds(THESIS_CONSTRAINTS, np.zeros((4, 4)), "linearised", on="state"), "eps"),
])
def test_validation_names_the_field(call, field: str) -> None:
    """Each bad argument raises ValidationError with .field naming it."""
    with pytest.raises(ValidationError) as info:
        call()
    assert info.value.field == field


def test_vectorised_linearised_names_the_offending_constraint() -> None:
    """A state lower bound x >= 0.1 (stored bound -0.1 < 0) under (6.15) fails on 'bound' naming the constraint."""
    cs = [ChanceConstraint.lower([1.0, 0.0], 0.1, 0.5)]
    with pytest.raises(ValidationError, match=r"bound: constraint 'x\[0\] >= 0.1'"):
        tightened_bounds(cs, np.eye(2), "linearised", on="state", eps=0.2)
    out = tightened_bounds(cs, np.eye(2), "linearised", on="state", delta0=0.5)
    assert out[0] == pytest.approx(-0.1 - 0.25 - 0.5 / (2 * 0.5 * 0.5) * 1.0, rel=1e-15)
