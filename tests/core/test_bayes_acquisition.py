"""EI, MFEI factors, incumbent and NM-MFEI: formulas, limits, pitfalls (docs/mfbo.md §3.6)."""
import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C

from mfdi_core.bayes.acquisition import (
    NonMyopicMFEI,
    alpha1,
    alpha2,
    alpha3,
    effective_best,
    expected_improvement,
    gauss_hermite,
    mfei,
)
from mfdi_core.bayes.mfgp import AR1MFGP


def _mf_model(rho=0.9, seed=0):
    rng = np.random.default_rng(seed)
    xl, xh = rng.random((12, 2)), rng.random((5, 2))
    x = np.vstack([xl, xh])
    lev = np.r_[np.zeros(12, int), np.ones(5, int)]
    y = np.r_[np.sin(4 * xl[:, 0]) + xl[:, 1], 1.5 * np.sin(4 * xh[:, 0]) + xh[:, 1] - 1.0]
    theta = np.r_[np.log([0.4, 0.4, 1.0, 0.3, 0.3, 0.3]), rho]
    return AR1MFGP(2, seed=0).fit(x, lev, y, theta=theta), rng.random((40, 2))


def test_expected_improvement_matches_monte_carlo_and_limits():
    rng = np.random.default_rng(0)
    mu, var, best = 0.3, 0.49, 0.5
    z = mu + np.sqrt(var) * rng.standard_normal(400_000)
    assert expected_improvement(mu, var, best) == pytest.approx(np.mean(np.maximum(best - z, 0)),
                                                                rel=5e-3)
    # s -> 0: EI -> max(best - mu, 0)
    assert expected_improvement(0.2, 0.0, 0.5) == pytest.approx(0.3)
    assert expected_improvement(0.7, 0.0, 0.5) == 0.0
    assert np.all(expected_improvement(np.linspace(-3, 3, 50), 1.0, 0.0) >= 0)


def test_alpha1_alpha3_are_one_at_top_level_and_alpha1_bounded():
    m, xt = _mf_model()
    c = m.precompute(xt)
    np.testing.assert_array_equal(alpha1(c, 1), 1.0)
    assert alpha3([0.1, 1.0], 1) == 1.0
    assert alpha3([0.1, 1.0], 0) == pytest.approx(10.0)
    a = alpha1(c, 0)
    assert np.all((a >= 0) & (a <= 1)) and np.max(a) > 0.5
    # ρ -> 0 decouples the levels: α1 -> 0 for the lower level (docs/mfbo.md §3.6 item 2)
    m0, _ = _mf_model(rho=1e-6)
    assert np.max(alpha1(m0.precompute(xt), 0)) < 1e-3


def test_alpha1_is_the_posterior_correlation():
    m, xt = _mf_model()
    c = m.precompute(xt[:1])
    cov = np.array([[m.posterior_cov(xt[:1], a, xt[:1], b)[0, 0] for b in (0, 1)] for a in (0, 1)])
    assert alpha1(c, 0)[0] == pytest.approx(abs(cov[0, 1]) / np.sqrt(cov[0, 0] * cov[1, 1]),
                                            rel=1e-8)


def test_alpha2_limits():
    np.testing.assert_array_equal(alpha2(np.array([0.0, 1.0]), 0.0), 1.0)  # σ_ε = 0 ⇒ 1
    assert alpha2(np.array([0.0]), 0.1)[0] == 0.0                       # variance vanishes ⇒ 0
    assert alpha2(np.array([1e4]), 0.1)[0] > 0.99
    v = np.linspace(0, 1, 20)
    assert np.all(np.diff(alpha2(v, 0.2)) > 0)


def test_mfei_product_and_hf_incumbent():
    m, xt = _mf_model()
    c = m.precompute(xt)
    xs, y_best = effective_best(m)
    vals = mfei(c, y_best, np.array([0.1, 1.0]), np.zeros(2))
    ei = expected_improvement(c.mean[1], c.var[1], y_best)
    np.testing.assert_allclose(vals[1], ei)
    np.testing.assert_allclose(vals[0], ei * alpha1(c, 0) * 10.0)
    # pitfall 1: incumbent = μ_L(x**) over all sampled x with c = 1 — not the pooled min y
    cs = m.precompute(np.unique(m.train_x, axis=0))
    q = cs.mean[1] + np.sqrt(cs.var[1])
    assert y_best == pytest.approx(cs.mean[1, np.argmin(q)])
    # an LF level offset by -10: the pooled min comes from LF, y** stays on the HF scale
    rng = np.random.default_rng(2)
    xl, xh = rng.random((10, 1)), rng.random((4, 1))
    yl, yh = np.sin(6 * xl[:, 0]) - 10.0, np.sin(6 * xh[:, 0])
    m2 = AR1MFGP(2, seed=0).fit(np.vstack([xl, xh]), np.r_[np.zeros(10, int), np.ones(4, int)],
                                np.r_[yl, yh])
    _, yb2 = effective_best(m2)
    assert yb2 > np.min(yh) - 0.5 and yb2 > np.min(yl) + 5.0


def _one_level(seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    x = rng.random((7, 1))
    y = np.sin(7 * x[:, 0]) + 0.3 * x[:, 0]
    theta = np.log([0.15, 1.0])
    m = AR1MFGP(1, noise_std=noise, seed=0).fit(x, np.zeros(7, int), y, theta=theta)
    return m, x, y, theta


def test_nm_mfei_one_level_noise_free_is_two_step_ei():
    """Oracle: condition an independent scikit-learn GP on each fantasy and maximise EI."""
    m, x, y, theta = _one_level()
    inner = np.linspace(0, 1, 101)[:, None]
    nodes, weights = gauss_hermite(8)
    u = NonMyopicMFEI(m, inner, np.ones(1), np.zeros(1), nodes, weights)
    x1 = np.array([[0.37], [0.81]])
    got = u(x1, 0)
    ell, var = np.exp(theta[0]), np.exp(2 * theta[1])
    kern = C(var, "fixed") * RBF(ell, "fixed")
    for b in range(2):
        sk = GaussianProcessRegressor(kern, alpha=m.jitter, optimizer=None).fit(
            x, (y - m.level_means[0]) / m.y_scale)
        mu1, sd1 = sk.predict(x1[b:b + 1], return_std=True)
        mu1 = m.level_means[0] + m.y_scale * mu1[0]
        sd1 = m.y_scale * sd1[0]
        first = expected_improvement(mu1, sd1**2, np.min(y))
        second = 0.0
        for w_i, om in zip(weights, nodes, strict=True):
            y1 = mu1 + sd1 * om
            xa, ya = np.vstack([x, x1[b:b + 1]]), np.r_[y, y1]
            g = GaussianProcessRegressor(kern, alpha=m.jitter, optimizer=None).fit(
                xa, (ya - m.level_means[0]) / m.y_scale)
            mu2, sd2 = g.predict(inner, return_std=True)
            mu2 = m.level_means[0] + m.y_scale * mu2
            sd2 = m.y_scale * sd2
            second += w_i * np.max(expected_improvement(mu2, sd2**2, np.min(ya)))
        assert got[b] == pytest.approx(first + second, rel=1e-4, abs=1e-7)


def test_fantasy_martingale_variance_and_quadrature():
    m, xt = _mf_model()
    nodes, weights = gauss_hermite(12)
    u = NonMyopicMFEI(m, xt, np.array([0.1, 1.0]), np.array([0.0, 0.0]), nodes, weights)
    x1 = xt[:3]
    for lv in (0, 1):
        f = u.fantasy(x1, lv)
        # (b) the mean of the fantasised means over ω equals the current mean
        np.testing.assert_allclose(f["mean"] @ weights, u.cache.mean[:, :, None] * np.ones(3),
                                   atol=1e-10)
        np.testing.assert_allclose(f["y"] @ weights, f["x1_cache"].mean[lv], atol=1e-10)
        # (c) σ_ε = 0: the fantasised variance at (x1, l1) vanishes
        np.testing.assert_allclose(f["var"][lv, np.arange(3), np.arange(3)], 0.0, atol=1e-6)
        # variance never grows
        assert np.all(f["var"] <= u.cache.var[:, :, None] + 1e-12)
    # (d) Gauss–Hermite agrees with plain Monte Carlo
    rng = np.random.default_rng(0)
    mc = NonMyopicMFEI(m, xt, np.array([0.1, 1.0]), np.zeros(2), rng.standard_normal(20000),
                       None)
    for lv in (0, 1):
        np.testing.assert_allclose(u(x1, lv), mc(x1, lv), rtol=2e-2)


def test_fantasy_mean_equals_current_mean_by_monte_carlo():
    m, xt = _mf_model()
    rng = np.random.default_rng(1)
    w = rng.standard_normal(40000)
    u = NonMyopicMFEI(m, xt, np.array([0.1, 1.0]), np.zeros(2), w, None)
    f = u.fantasy(xt[:2], 0)
    np.testing.assert_allclose(f["mean"].mean(axis=-1), u.cache.mean[:, :, None] * np.ones(2),
                               atol=3e-2 * np.std(m.train_y))


def test_noise_enters_alpha2_and_fantasy_but_jitter_does_not():
    m, _, _, _ = _one_level()
    assert np.all(m.noise_variances == 0) and m.jitter > 0
    mn, _, _, _ = _one_level(noise=0.05)
    assert mn.noise_variances[0] == pytest.approx(0.05**2)
    inner = np.linspace(0, 1, 21)[:, None]
    u = NonMyopicMFEI(mn, inner, np.ones(1), np.array([0.05]))
    f = u.fantasy(np.array([[0.5]]), 0)
    assert f["var"][0, 10, 0] > 1e-6  # noisy observation does not pin the variance to zero
