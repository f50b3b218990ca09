"""Incremental conditioning (block Cholesky update), the loop's model schedule and the
batched acquisition search — same posterior at fixed θ as a fresh factorisation."""
import numpy as np
import pytest
from scipy.stats import norm

from mfdi_core.bayes.acquisition import effective_best, expected_improvement
from mfdi_core.bayes.benchfuncs import get_benchmark
from mfdi_core.bayes.loop import MFBO
from mfdi_core.bayes.mfgp import AR1MFGP
from mfdi_core.bayes.optimize import polish_levels


def _data(n, d, levels, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.random((n, d))
    lev = rng.integers(0, levels, n)
    y = np.sin(3 * x[:, 0]) + x[:, -1] ** 2 + 0.4 * lev * np.cos(2 * x[:, 0])
    return x, lev, y


@pytest.mark.parametrize("levels,fit_noise,block", [(2, True, 1), (2, False, 3), (3, True, 2)])
def test_update_equals_fresh_cholesky(levels, fit_noise, block):
    x, lev, y = _data(40, 3, levels)
    n0 = 25
    m = AR1MFGP(levels, fit_noise=fit_noise, seed=0).fit(x[:n0], lev[:n0], y[:n0], n_restarts=1)
    for i in range(n0, 40, block):
        m.update(x[i:i + block], lev[i:i + block], y[i:i + block])
    assert m.n_train == 40
    # reference: same θ, same output standardisation, factor computed from scratch
    ref = AR1MFGP(levels, fit_noise=fit_noise, seed=0).fit(x[:n0], lev[:n0], y[:n0],
                                                           theta=m.theta)
    ref = ref.condition(x[n0:], lev[n0:], y[n0:])
    assert ref.jitter == m.jitter
    np.testing.assert_allclose(m._chol, ref._chol, rtol=0, atol=1e-8)
    xt = np.random.default_rng(5).random((30, 3))
    ca, cb = m.precompute(xt), ref.precompute(xt)
    for a, b in ((ca.mean, cb.mean), (ca.var, cb.var), (ca.cov_top, cb.cov_top)):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-8)
    assert effective_best(m)[1] == pytest.approx(effective_best(ref)[1], rel=1e-7)


def test_update_keeps_theta_and_standardisation_and_refits_only_via_fit():
    x, lev, y = _data(30, 2, 2, seed=1)
    m = AR1MFGP(2, seed=0).fit(x[:20], lev[:20], y[:20], n_restarts=1)
    theta, means, scale = m.theta.copy(), m.level_means.copy(), m.y_scale
    m.update(x[20:], lev[20:], y[20:] + 5.0)
    np.testing.assert_array_equal(m.theta, theta)
    np.testing.assert_array_equal(m.level_means, means)
    assert m.y_scale == scale
    # the posterior moved towards the new (shifted) data
    mu, _ = m.predict(x[20:], 1)
    mu_old, _ = AR1MFGP(2, seed=0).fit(x[:20], lev[:20], y[:20], theta=theta).predict(x[20:], 1)
    assert np.mean(mu[lev[20:] == 1] - mu_old[lev[20:] == 1]) > 1.0


def test_update_of_a_duplicate_noise_free_point_falls_back_to_a_valid_factor():
    x, lev, y = _data(12, 1, 1, seed=2)
    m = AR1MFGP(1, seed=0).fit(x, lev, y, theta=np.log([0.3, 1.0]))
    m.update(x[:1], lev[:1], y[:1])          # exact duplicate: K_nn − CᵀC ≈ jitter
    kfull = m._joint_k(m._ell, m._var, m._rho, m._lev, m._u, m._lev, m._u)
    np.testing.assert_allclose(m._chol @ m._chol.T, kfull + m.jitter * np.eye(13), atol=1e-8)
    with pytest.raises(ValueError):
        m.update(np.zeros((1, 2)), [0], [0.0])
    with pytest.raises(ValueError):
        m.update(x[:1], [3], [0.0])


def test_loop_model_schedule_updates_between_refits_and_matches_a_fresh_factor():
    b = get_benchmark("currin")
    opt = MFBO(b.levels, b.bounds, method="mfei", budget=14.0, costs=b.costs, seed=0,
               n_random=200)
    r = opt.run()
    steps = [o["model"] for o in r.overhead]
    assert steps[0] == "full" and "update" in steps and "warm" in steps
    # refits only on the schedule: a warm refit needs refit_growth more data than the last fit
    ns = [o["n"] for o in r.overhead]
    last = None
    for n, s in zip(ns, steps, strict=True):
        if s in ("warm", "full") and last is not None:
            assert s == "full" or n - last >= max(1.0, opt.refit_growth * last)
        if s in ("warm", "full"):
            last = n
    m = opt.model
    assert m.n_train == len(opt.y)
    ref = AR1MFGP(2, seed=0)
    ref.__dict__.update(m.__dict__)
    ref.refactorise()
    xt = np.random.default_rng(0).random((20, 2))
    np.testing.assert_allclose(m.predict(xt)[0], ref.predict(xt)[0], rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(m.predict(xt)[1], ref.predict(xt)[1], rtol=1e-6, atol=1e-10)


def test_refit_schedule_parameters_are_validated():
    b = get_benchmark("forrester")
    with pytest.raises(ValueError, match="restart_growth"):
        MFBO(b.levels, b.bounds, restart_growth=0.5)
    # refit_growth = 0: θ re-estimated at every iteration (the behaviour before the refit schedule)
    r = MFBO(b.levels, b.bounds, method="mfei", budget=6.0, costs=b.costs, seed=0,
             refit_growth=0.0).run()
    assert all(o["model"] in ("warm", "full") for o in r.overhead)


def test_expected_improvement_equals_the_scipy_stats_formula():
    rng = np.random.default_rng(0)
    mu, var = rng.normal(size=500), rng.random(500) * 2
    s = np.sqrt(var)
    u = (0.1 - mu) / s
    ref = (0.1 - mu) * norm.cdf(u) + s * norm.pdf(u)
    np.testing.assert_allclose(expected_improvement(mu, var, 0.1), ref, rtol=1e-12, atol=1e-15)


def test_polish_levels_improves_every_level_from_one_shared_screening():
    rng = np.random.default_rng(0)
    centres = np.array([[0.2, 0.7], [0.8, 0.3]])

    def fn_all(x):
        return np.stack([np.exp(-np.sum((x - c) ** 2, axis=1) / 0.02) for c in centres])

    xs = rng.random((40, 2))
    fs = fn_all(xs)
    out = polish_levels(fn_all, xs, fs, rng, n_polish=2, rounds=4, n_local=64)
    for lv, (x, f) in enumerate(out):
        assert f >= fs[lv].max()
        assert f == pytest.approx(fn_all(x[None])[lv, 0])
        assert np.linalg.norm(x - centres[lv]) < 0.05


def test_nm_mfei_incumbent_pruning_is_exact():
    from mfdi_core.bayes.acquisition import NonMyopicMFEI, gauss_hermite

    x, lev, y = _data(60, 2, 2, seed=3)
    m = AR1MFGP(2, seed=0).fit(x, lev, y, n_restarts=1)
    inner = np.random.default_rng(1).random((50, 2))
    nodes, weights = gauss_hermite(10)
    a = NonMyopicMFEI(m, inner, np.array([0.1, 1.0]), np.zeros(2), nodes, weights)
    b = NonMyopicMFEI(m, inner, np.array([0.1, 1.0]), np.zeros(2), nodes, weights, prune=False)
    assert len(a.sampled) < len(b.sampled)          # the bound removes points here
    x1 = np.random.default_rng(2).random((25, 2))
    for lv in (0, 1):
        np.testing.assert_allclose(a(x1, lv), b(x1, lv), rtol=1e-12, atol=1e-15)


def test_sampled_posterior_is_updated_not_recomputed_and_equals_a_fresh_one():
    x, lev, y = _data(40, 3, 2, seed=4)
    m = AR1MFGP(2, fit_noise=True, seed=0).fit(x[:25], lev[:25], y[:25], n_restarts=1)
    m.sampled_posterior()
    for i in range(25, 40, 2):
        m.update(x[i:i + 2], lev[i:i + 2], y[i:i + 2])
    m.update(x[:1], [1 - lev[0]], [y[0] + 0.1])       # same x at the other level: no new point
    xs, cache = m.sampled_posterior()
    assert m._sampled[0] == m.version                  # kept current by update()
    assert len(xs) == 40 and {tuple(r) for r in xs} == {tuple(r) for r in x}
    fresh = m.precompute(xs)
    for a, b in ((cache.mean, fresh.mean), (cache.var, fresh.var),
                 (cache.cov_top, fresh.cov_top), (cache.v, fresh.v)):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-8)
