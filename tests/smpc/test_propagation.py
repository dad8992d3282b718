"""smpc.propagation: (6.6), (6.7), (6.24) and the cost (6.8)-(6.10) against Monte Carlo and closed forms.

Statistical tolerances
----------------------
* Means: each component within 4 standard errors ``4 sqrt(X_kk / M)`` (two-sided normal tail
  6.3e-5 per comparison; the seeds are fixed, so the tests are deterministic anyway).
* Covariances: for a direction ``v``, ``(M - 1) v'S v / v'X v`` is exactly chi-square with
  ``M - 1`` degrees of freedom when the state is Gaussian (Gaussian noise, known or Gaussian
  initial state, linear feedback) -- the one-dimensional marginal of the Wishart law of the
  sample covariance ``S``. It is required to lie in the central ``1 - 1e-6`` chi-square interval
  for ``v`` in {e_i, e_i + e_j, e_i - e_j}, which determine the whole matrix. For uniform or
  Rademacher noise the state is a sum of platykurtic terms (excess kurtosis in [-2, 0)), so the
  sample variance varies *less* than under the Gaussian and the same interval is conservative.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy import stats

from plants.flexible_arm.model import arm_model
from smpc.errors import ValidationError
from smpc.lqr import dlqr
from smpc.propagation import (
    GaussianNoise,
    RademacherNoise,
    UniformNoise,
    constant_gain,
    expected_cost,
    propagate,
    simulate_ensemble,
)

M = 40_000          # Monte Carlo samples per ensemble
ALPHA = 1e-6        # two-sided level of each chi-square comparison
SEED = 20261213


def _directions(n: int) -> list[np.ndarray]:
    e = np.eye(n)
    out = [e[i] for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            out += [e[i] + e[j], e[i] - e[j]]
    return out


def _assert_mean(ens_mean: np.ndarray, xbar: np.ndarray, X: np.ndarray, n_samples: int) -> float:
    """Every component within 4 standard errors (tiny absolute slack where X_kk = 0). Returns max z."""
    se = np.sqrt(np.clip(np.einsum("...kk->...k", X), 0.0, None) / n_samples)
    slack = 1e-12 * (1.0 + np.abs(xbar))
    assert np.all(np.abs(ens_mean - xbar) <= 4.0 * se + slack)
    ok = se > 0
    return float(np.max(np.abs(ens_mean - xbar)[ok] / se[ok]))


def _assert_cov(S: np.ndarray, X: np.ndarray, n_samples: int, first: int = 1) -> int:
    """Chi-square test of S against X in every direction of _directions (time steps >= first)."""
    lo, hi = stats.chi2.ppf(ALPHA / 2, n_samples - 1), stats.chi2.ppf(1 - ALPHA / 2, n_samples - 1)
    n_checked = 0
    for i in range(first, X.shape[0]):
        scale = np.trace(X[i])
        for v in _directions(X.shape[-1]):
            sx = v @ X[i] @ v
            if sx <= 1e-14 * scale:
                continue
            stat = (n_samples - 1) * (v @ S[i] @ v) / sx
            assert lo <= stat <= hi, f"step {i}, v = {v}: chi2 statistic {stat:.1f} outside [{lo:.1f}, {hi:.1f}]"
            n_checked += 1
    return n_checked


# --------------------------------------------------------------------------------------------
# systems
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def random3():
    """A random stable 3-state, 2-input, 2-noise system with random time-varying gains (K(0) = 0)."""
    rng = np.random.default_rng(7)
    A = rng.standard_normal((3, 3))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((3, 2))
    F = rng.standard_normal((3, 2))
    L = rng.standard_normal((2, 2))
    W = L @ L.T + 0.1 * np.eye(2)
    N = 12
    K = 0.2 * rng.standard_normal((N, 2, 3))
    K[0] = 0.0
    ubar = rng.standard_normal((N, 2))
    x0 = rng.standard_normal(3)
    return dict(A=A, B=B, F=F, W=W, K=K, ubar=ubar, x0=x0)


@pytest.fixture(scope="module")
def arm():
    """The chapter 6 arm: Ts = 0.02, F = B, W = 4e-4, K_LQ from Q = diag(50,1,1,1), R = 100 (u = K x), N = 20.

    ubar is the LQ mean plan from -90 deg (ubar(i) = K_LQ xbar(i)); K(0) = 0, K(i) = K_LQ after.
    """
    sysd = arm_model().discrete(0.02)
    Q, R = np.diag([50.0, 1.0, 1.0, 1.0]), np.array([[100.0]])
    lq = dlqr(sysd.A, sysd.B, Q, R)
    N = 20
    x0 = np.array([-np.pi / 2, 0.0, 0.0, 0.0])
    xs = [x0]
    for _ in range(N):
        xs.append((sysd.A + sysd.B @ lq.K) @ xs[-1])
    ubar = np.array([lq.K @ x for x in xs[:-1]])
    return dict(A=sysd.A, B=sysd.B, F=sysd.F, W=np.array([[4e-4]]), K=constant_gain(lq.K, N), ubar=ubar, x0=x0,
                Q=Q, R=R, P=lq.P, K_LQ=lq.K)


def _prop(s):
    return propagate(s["A"], s["B"], s["F"], s["W"], s["x0"], s["ubar"], s["K"])


def _ens(s, prop, noise, seed=SEED, x0=None):
    return simulate_ensemble(s["A"], s["B"], s["F"], s["x0"] if x0 is None else x0, s["ubar"], s["K"], prop.xbar,
                             noise, M, np.random.default_rng(seed))


# --------------------------------------------------------------------------------------------
# Monte Carlo agreement
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("system", ["random3", "arm"])
def test_mean_and_covariance_match_gaussian_ensemble(system: str, request) -> None:
    """Gaussian noise, M = 40000: means within 4 SE; covariances pass the exact chi2(M-1) test (alpha 1e-6 each)."""
    s = request.getfixturevalue(system)
    prop = _prop(s)
    ens = _ens(s, prop, s["W"])
    zmax = _assert_mean(ens.mean(), prop.xbar, prop.X, M)
    assert zmax < 4.0
    n = _assert_cov(ens.covariance(), prop.X, M)
    assert n == prop.N * len(_directions(prop.xbar.shape[1]))  # no direction skipped
    # inputs: mean ubar, covariance U = K X K' (6.24); U(0) = 0 because K(0) = 0
    _assert_mean(ens.input_mean(), prop.ubar, prop.U, M)
    _assert_cov(ens.input_covariance(), prop.U, M, first=1)
    assert np.all(prop.U[0] == 0.0)


@pytest.mark.parametrize("noise_cls", [UniformNoise, RademacherNoise])
def test_propagation_holds_for_bounded_non_gaussian_noise(noise_cls, arm) -> None:
    """(6.6)-(6.7) need only zero mean and covariance W: uniform / Rademacher noise pass the same tests."""
    prop = _prop(arm)
    ens = _ens(arm, prop, noise_cls(arm["W"]), seed=SEED + 1)
    _assert_mean(ens.mean(), prop.xbar, prop.X, M)
    _assert_cov(ens.covariance(), prop.X, M)
    bound = np.sqrt(3.0) if noise_cls is UniformNoise else 1.0
    assert np.max(np.abs(ens.w)) <= bound * np.sqrt(4e-4) + 1e-15   # Assumption 1 (6.22): bounded noise


def test_nonzero_initial_covariance(random3) -> None:
    """x(0) ~ N(x0, X0) in the ensemble matches propagate(..., X0=X0), including step 0 itself."""
    rng = np.random.default_rng(11)
    L = rng.standard_normal((3, 3))
    X0 = 0.05 * L @ L.T
    s = dict(random3)
    prop = propagate(s["A"], s["B"], s["F"], s["W"], s["x0"], s["ubar"], s["K"], X0=X0)
    x0s = rng.multivariate_normal(s["x0"], X0, size=M)
    ens = _ens(s, prop, s["W"], x0=x0s)
    _assert_mean(ens.mean(), prop.xbar, prop.X, M)
    _assert_cov(ens.covariance(), prop.X, M, first=0)
    assert np.array_equal(prop.X[0], 0.5 * (X0 + X0.T))


def test_expected_cost_matches_ensemble(arm) -> None:
    """Mean realised cost (6.3) over M samples equals Jm (6.9) + Jv (6.10) within 4 standard errors."""
    prop = _prop(arm)
    ens = _ens(arm, prop, arm["W"], seed=SEED + 2)
    J = ens.cost(arm["Q"], arm["R"], arm["P"])
    c = prop.cost(arm["Q"], arm["R"], arm["P"])
    se = J.std(ddof=1) / np.sqrt(M)
    assert abs(J.mean() - c.total) <= 4.0 * se
    assert c.total == pytest.approx(c.Jm + c.Jv, rel=1e-15)
    assert c.Jv > 0 and c.Jv / c.Jm < 0.1   # noise adds a small, positive trace term here


def test_cost_split_closed_form(random3) -> None:
    """Jm is the deterministic cost of the mean plan and Jv the traces, each recomputed by a plain loop to 1e-12."""
    s = random3
    prop = _prop(s)
    rng = np.random.default_rng(3)
    Q = np.diag([1.0, 2.0, 3.0])
    R = np.diag([0.5, 4.0])
    L = rng.standard_normal((3, 3))
    S = L @ L.T + np.eye(3)
    Jm = sum(x @ Q @ x + u @ R @ u for x, u in zip(prop.xbar[:-1], prop.ubar)) + prop.xbar[-1] @ S @ prop.xbar[-1]
    Jv = sum(np.trace(Q @ X) + np.trace(K.T @ R @ K @ X) for X, K in zip(prop.X[:-1], prop.K)) + np.trace(S @ prop.X[-1])
    c = expected_cost(prop, Q, R, S)
    assert c.Jm == pytest.approx(Jm, rel=1e-12) and c.Jv == pytest.approx(Jv, rel=1e-12)
    # with W = 0 the plan is deterministic: no variance cost, and the ensemble is the mean exactly
    p0 = propagate(s["A"], s["B"], s["F"], np.zeros((2, 2)), s["x0"], s["ubar"], s["K"])
    assert expected_cost(p0, Q, R, S).Jv == 0.0
    e0 = simulate_ensemble(s["A"], s["B"], s["F"], s["x0"], s["ubar"], s["K"], p0.xbar, np.zeros((2, 2)), 4, 0)
    assert np.max(np.abs(e0.x - p0.xbar[:, None, :])) <= 1e-12 * (1 + np.max(np.abs(p0.xbar)))


# --------------------------------------------------------------------------------------------
# closed forms
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("system", ["random3", "arm"])
def test_covariance_converges_to_discrete_lyapunov(system: str, request) -> None:
    """Constant stabilising K: X(N) -> X_inf solving X = Acl X Acl' + F W F' (scipy) to 1e-9 relative; X_inf is a fixed point."""
    s = request.getfixturevalue(system)
    A, B, F, W = s["A"], s["B"], s["F"], s["W"]
    Kc = s["K_LQ"] if system == "arm" else dlqr(A, B, np.eye(3), np.eye(2)).K
    Acl = A + B @ Kc
    assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0
    X_inf = scipy.linalg.solve_discrete_lyapunov(Acl, F @ W @ F.T)
    N = 1500   # rho(Acl)^(2N) < 1e-50 for both systems
    m = B.shape[1]
    prop = propagate(A, B, F, W, np.zeros(A.shape[0]), np.zeros((N, m)), constant_gain(Kc, N))
    assert np.max(np.abs(prop.X[-1] - X_inf)) <= 1e-9 * np.max(np.abs(X_inf))
    fixed = propagate(A, B, F, W, np.zeros(A.shape[0]), np.zeros((5, m)),
                      constant_gain(Kc, 5, known_initial_state=False), X0=0.5 * (X_inf + X_inf.T))
    assert np.max(np.abs(fixed.X - X_inf)) <= 1e-10 * np.max(np.abs(X_inf))


def test_arm_covariance_rank_grows_one_per_step(arm) -> None:
    """F = B is one column, so X(i) has rank min(i, 4) (the LMIs' missing interior, issue 4): eigenvalue count above 1e-12 lmax."""
    prop = _prop(arm)
    ranks = [int(np.sum(np.linalg.eigvalsh(prop.X[i]) > 1e-12 * np.linalg.eigvalsh(prop.X[i]).max())) for i in range(1, 7)]
    assert ranks == [1, 2, 3, 4, 4, 4]
    assert np.array_equal(prop.X[0], np.zeros((4, 4)))


def test_mean_is_the_nominal_recursion(random3) -> None:
    """(6.6) does not depend on K or W: xbar equals the plain recursion A xbar + B ubar bit for bit."""
    s = random3
    prop = _prop(s)
    x = s["x0"].copy()
    for i in range(prop.N):
        x = s["A"] @ x + s["B"] @ s["ubar"][i]
        assert np.array_equal(prop.xbar[i + 1], x)


# --------------------------------------------------------------------------------------------
# noise samplers, conventions, validation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [GaussianNoise, UniformNoise, RademacherNoise])
def test_noise_samplers_have_covariance_W(cls) -> None:
    """A singular 2x2 W (rank 1) is reproduced: sample covariance within 5% entrywise (M = 200000), mean within 4 SE."""
    W = np.array([[2.0, 1.0], [1.0, 0.5]])
    w = cls(W)(np.random.default_rng(5), (200_000,))
    assert w.shape == (200_000, 2)
    assert np.all(np.abs(w.mean(axis=0)) <= 4 * np.sqrt(np.diag(W) / 200_000))
    assert np.allclose(np.cov(w.T), W, rtol=0.05, atol=0.05 * 0.5)


def test_constant_gain_zeroes_the_first_step() -> None:
    """constant_gain(K, 3) = [0, K, K] (K(t) = 0, section 6.2); known_initial_state=False repeats K."""
    K = np.array([[1.0, 2.0]])
    assert np.array_equal(constant_gain(K, 3), [np.zeros((1, 2)), K, K])
    assert np.array_equal(constant_gain(K, 2, known_initial_state=False), [K, K])


@pytest.mark.parametrize("change, field", [
    (dict(K=np.zeros((11, 2, 3))), "K"),
    (dict(ubar=np.zeros((12, 3))), "ubar"),
    (dict(W=-np.eye(2)), "W"),
    (dict(W=np.eye(3)), "W"),
    (dict(x0=np.zeros(4)), "x0"),
    (dict(F=np.zeros((2, 2))), "F"),
    (dict(X0=np.diag([1.0, -1.0, 1.0])), "X0"),
])
def test_propagate_validation_names_the_field(change: dict, field: str, random3) -> None:
    """Wrong shapes / non-PSD covariances raise ValidationError naming the argument."""
    args = dict(random3)
    args.update(change)
    with pytest.raises(ValidationError) as info:
        propagate(args["A"], args["B"], args["F"], args["W"], args["x0"], args["ubar"], args["K"], X0=args.get("X0"))
    assert info.value.field == field


def test_ensemble_validation(random3) -> None:
    """simulate_ensemble refuses a wrong xbar, x0 samples of the wrong count, and a sampler of the wrong shape."""
    s = random3
    prop = _prop(s)
    with pytest.raises(ValidationError) as info:
        simulate_ensemble(s["A"], s["B"], s["F"], s["x0"], s["ubar"], s["K"], prop.xbar[:5], s["W"], 10, 0)
    assert info.value.field == "xbar"
    with pytest.raises(ValidationError) as info:
        simulate_ensemble(s["A"], s["B"], s["F"], np.zeros((9, 3)), s["ubar"], s["K"], prop.xbar, s["W"], 10, 0)
    assert info.value.field == "x0"
    with pytest.raises(ValidationError) as info:
        simulate_ensemble(s["A"], s["B"], s["F"], s["x0"], s["ubar"], s["K"], prop.xbar,
                          lambda rng, size: np.zeros(size + (1,)), 10, 0)
    assert info.value.field == "noise"
