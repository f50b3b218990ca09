"""GP and AR1 MF-GP: agreement with scikit-learn, one-level equivalence, gradients, posterior."""
import numpy as np
import pytest
from scipy.optimize import approx_fprime
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF
from sklearn.gaussian_process.kernels import ConstantKernel as C

from mfdi_core.bayes.gp import GaussianProcess
from mfdi_core.bayes.kernels import robust_cholesky
from mfdi_core.bayes.mfgp import AR1MFGP


def _data(n=15, d=3, seed=1):
    rng = np.random.default_rng(seed)
    x = rng.random((n, d))
    return x, np.sin(3 * x[:, 0]) + x[:, 1] ** 2 - 0.5 * x[:, -1], rng.random((6, d))


def _sklearn(gp, x, y):
    ell = gp.lengthscales
    var = float(np.exp(2 * gp.theta[x.shape[1]]))
    k = C(var, "fixed") * RBF(ell, "fixed")
    return GaussianProcessRegressor(k, alpha=gp.jitter, normalize_y=True, optimizer=None).fit(x, y)


def test_gp_matches_sklearn_at_fixed_hyperparameters():
    x, y, xt = _data()
    gp = GaussianProcess(seed=0).fit(x, y, theta=np.array([-0.5, 0.2, 0.8, 0.3]))
    sk = _sklearn(gp, x, y)
    mu, var = gp.predict(xt)
    mu_s, sd_s = sk.predict(xt, return_std=True)
    np.testing.assert_allclose(mu, mu_s, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(var, sd_s**2, rtol=1e-6, atol=1e-12)
    # log marginal likelihood in standardised units equals sklearn's
    assert gp.log_marginal_likelihood() == pytest.approx(sk.log_marginal_likelihood_value_,
                                                         rel=1e-8)


def test_gp_mle_is_at_least_as_good_as_sklearn_mle():
    x, y, _ = _data()
    gp = GaussianProcess(seed=0, n_restarts=4).fit(x, y)
    k = C(1.0, (1e-4, 1e4)) * RBF(np.ones(3), (5e-3, 1e2))
    sk = GaussianProcessRegressor(k, alpha=1e-8, normalize_y=True, n_restarts_optimizer=4,
                                  random_state=0).fit(x, y)
    assert gp.log_marginal_likelihood() >= sk.log_marginal_likelihood_value_ - 1e-3


def test_one_level_mfgp_equals_plain_gp():
    x, y, xt = _data()
    gp = GaussianProcess(seed=0).fit(x, y)
    mf = AR1MFGP(1, seed=0).fit(x, np.zeros(len(y), int), y, theta=gp.theta)
    for a, b in zip(gp.predict(xt), mf.predict(xt), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
    mf2 = AR1MFGP(1, seed=0).fit(x, np.zeros(len(y), int), y)
    gp2 = GaussianProcess(seed=0).fit(x, y)
    assert mf2.neg_log_marginal_likelihood(mf2.theta)[0] == pytest.approx(
        gp2.neg_log_marginal_likelihood(gp2.theta)[0], rel=1e-5)


@pytest.mark.parametrize("levels,fit_noise", [(1, False), (2, True), (3, False)])
def test_analytic_gradient_matches_finite_differences(levels, fit_noise):
    x, y, _ = _data(n=18)
    rng = np.random.default_rng(3)
    lev = rng.integers(0, levels, len(y))
    m = AR1MFGP(levels, fit_noise=fit_noise, seed=0).fit(x, lev, y + 0.3 * lev, optimize=False)
    th = m._random_start()
    if levels > 1:
        th[levels * 4: levels * 4 + levels - 1] = np.linspace(0.7, 1.4, levels - 1)
    f = lambda t: m.neg_log_marginal_likelihood(t)[0]  # noqa: E731
    num = approx_fprime(th, f, 1e-6)
    ana = m.neg_log_marginal_likelihood(th)[1]
    np.testing.assert_allclose(ana, num, rtol=1e-3, atol=1e-3 * np.max(np.abs(num)))


def test_ar1_recovers_scale_factor_and_predicts_hf_from_lf():
    rng = np.random.default_rng(0)
    xl = rng.random((30, 1))
    xh = xl[:6]
    f_lo = lambda x: np.sin(8 * x[:, 0])  # noqa: E731
    f_hi = lambda x: 2.0 * f_lo(x) + 0.3 * x[:, 0]  # noqa: E731
    x = np.vstack([xl, xh])
    lev = np.r_[np.zeros(30, int), np.ones(6, int)]
    m = AR1MFGP(2, seed=0).fit(x, lev, np.r_[f_lo(xl), f_hi(xh)])
    assert m.rho[0] == pytest.approx(2.0, rel=0.15)
    xt = np.linspace(0, 1, 50)[:, None]
    mu, _ = m.predict(xt, 1)
    assert np.max(np.abs(mu - f_hi(xt))) < 0.1
    # HF alone with 6 points is much worse
    gp = GaussianProcess(seed=0).fit(xh, f_hi(xh))
    assert np.max(np.abs(gp.predict(xt)[0] - f_hi(xt))) > 3 * np.max(np.abs(mu - f_hi(xt)))


def test_posterior_cross_covariance_is_consistent():
    x, y, xt = _data(n=20, d=2)
    lev = np.r_[np.zeros(12, int), np.ones(8, int)]
    theta = np.log([0.3, 0.3, 1.0, 0.5, 0.5, 0.3])
    m = AR1MFGP(2, seed=0).fit(x, lev, y, theta=np.r_[theta, 0.9])
    c = m.precompute(xt)
    np.testing.assert_allclose(np.diag(m.posterior_cov(xt, 0, xt, 1)), c.cov_top[0], rtol=1e-8,
                               atol=1e-12)
    np.testing.assert_allclose(np.diag(m.posterior_cov(xt, 1, xt, 1)), c.var[1], rtol=1e-8,
                               atol=1e-12)
    sigma, var_v = m.fantasy_cov(c, xt[:2], 0)
    np.testing.assert_allclose(sigma[1], m.posterior_cov(xt, 1, xt[:2], 0), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(var_v, c.var[0, :2], rtol=1e-8, atol=1e-12)
    # conditioning on a fantasy point equals the rank-1 update formula (θ fixed)
    y1 = np.array([0.4])
    new = m.condition(xt[:1], [0], y1)
    mu_new, var_new = new.predict(xt, 1)
    mu1 = c.mean[0, 0]
    s2 = var_v[0] + m.noise_variances[0] + m.jitter * m.y_scale**2
    np.testing.assert_allclose(mu_new, c.mean[1] + sigma[1][:, 0] * (y1[0] - mu1) / s2,
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(var_new, c.var[1] - sigma[1][:, 0] ** 2 / s2, rtol=1e-4,
                               atol=1e-8)


def test_jitter_policy_escalates_and_is_not_noise():
    a = np.ones((3, 3))  # rank one: needs jitter
    low, j = robust_cholesky(a, 0.0)
    assert j > 0 and np.allclose(low @ low.T, a + j * np.eye(3))
    x = np.array([[0.1], [0.1], [0.5]])  # duplicate point, noise-free
    m = AR1MFGP(1, seed=0).fit(x, np.zeros(3, int), np.array([1.0, 1.0, 0.0]))
    assert np.all(m.noise_variances == 0.0)
    with pytest.raises(np.linalg.LinAlgError):
        robust_cholesky(np.array([[1.0, 2.0], [2.0, -5.0]]))


def test_bad_input_raises():
    with pytest.raises(ValueError):
        AR1MFGP(0)
    with pytest.raises(ValueError):
        AR1MFGP(2).fit(np.zeros((2, 1)), [0, 2], [0.0, 1.0])
    with pytest.raises(ValueError):
        GaussianProcess().fit(np.zeros((2, 1)), [0.0, np.nan])
