"""The model discrepancy correlated along the manoeuvre (mfdi_core.fdi.correlated_noise).

Its autocovariance from a healthy baseline (recovers a known AR(1), stays positive definite),
the whitener of the full residual covariance Σ = P + ⊕ Toeplitz(γ_c) against a dense numpy
construction, the bounded Gauss–Newton on the whitened quantities giving the generalised
least-squares estimate and covariance, and the white / no-discrepancy paths as they were.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from mfdi_core.ema.noise_model import NoiseModel
from mfdi_core.fdi.baseline import HealthyBaseline
from mfdi_core.fdi.correlated_noise import (
    ManoeuvreWhitener,
    SampleWhitener,
    discrepancy_autocovariance,
    spectral_minimum,
    toeplitz_block,
)
from mfdi_core.fdi.discrepancy import ModelDiscrepancy
from mfdi_core.fdi.fit_covariance import (
    discrepancy_covariance,
    measured_adequacy,
    measured_covariance,
    profile_whitener,
    residual_whitener,
)
from mfdi_core.fdi.gauss_newton import local_fit
from mfdi_core.fdi.identifiability import Realisations
from mfdi_core.fdi.noise_profile import NoiseProfile

CH = ("current", "phase_a")


def _ar1(n: int, phi: float, var: float, rng: np.random.Generator) -> np.ndarray:
    """A stationary AR(1) path of marginal variance ``var``."""
    e = rng.normal(size=n) * np.sqrt(var * (1 - phi ** 2))
    x = np.empty(n)
    x[0] = rng.normal() * np.sqrt(var)
    for t in range(1, n):
        x[t] = phi * x[t - 1] + e[t]
    return x


def _ar1_gamma(phi: float, var: float, lags: int) -> np.ndarray:
    return var * phi ** np.arange(lags + 1)


def _dense_sigma(P: np.ndarray, gammas: list[np.ndarray]) -> np.ndarray:
    """Σ built element by element (the reference the whitener is checked against)."""
    n_t, c = P.shape[0], P.shape[1]
    S = np.zeros((c * n_t, c * n_t))
    lag = np.abs(np.arange(n_t)[:, None] - np.arange(n_t)[None, :])
    for i in range(c):
        g = np.zeros(n_t)
        g[: len(gammas[i])] = gammas[i]
        S[i * n_t:(i + 1) * n_t, i * n_t:(i + 1) * n_t] += g[lag]
        for j in range(c):
            for t in range(n_t):
                S[i * n_t + t, j * n_t + t] += P[t, i, j]
    return S


def _sample_cov(n_t: int) -> np.ndarray:
    """A per-sample 2 × 2 noise that varies along the manoeuvre, channels correlated −0.5."""
    s = 0.05 + 0.04 * np.sin(np.linspace(0, 3 * np.pi, n_t)) ** 2
    C = np.empty((n_t, 2, 2))
    C[:, 0, 0], C[:, 1, 1] = s ** 2, (1.2 * s) ** 2
    C[:, 0, 1] = C[:, 1, 0] = -0.5 * s * 1.2 * s
    return C


def test_the_autocovariance_recovers_an_ar1_discrepancy_over_its_estimation_noise():
    rng = np.random.default_rng(3)
    n, phi, var, noise = 20_000, 0.6, 0.04 ** 2, 0.03 ** 2
    delta = _ar1(n, phi, var, rng) + rng.normal(size=n) * np.sqrt(noise)  # δ̂ = δ + its noise
    g = discrepancy_autocovariance(delta, noise)
    assert len(g) - 1 >= 4                       # φ⁴ = 0.13 is far above the band 2/√n
    assert abs(g[0] - var) < 0.08 * var, g[0]    # the estimation noise is taken out at lag 0
    rho = g / g[0]
    np.testing.assert_allclose(rho[1:4], phi ** np.arange(1, 4), atol=0.05)
    # white δ̂ of the noise's own size: no discrepancy
    assert np.all(discrepancy_autocovariance(rng.normal(size=n) * 0.01, 0.02 ** 2) == 0.0)


def test_the_autocovariance_stays_positive_definite_when_truncation_would_break_it():
    rng = np.random.default_rng(5)
    n = 1200
    # a discrepancy with a strong negative correlation at a long lag: truncated at that lag
    # its spectrum goes negative, and the estimate lifts lag 0 to keep it definite
    base = rng.normal(size=n + 12)
    delta = 0.05 * (base[12:] - 0.9 * base[:-12])
    for max_lag in (None, 12, 40):
        g = discrepancy_autocovariance(delta, 0.0, max_lag=max_lag)
        assert spectral_minimum(g) >= -1e-12 * g[0]
        lam = np.linalg.eigvalsh(toeplitz_block(g, n))
        assert lam.min() >= -1e-10 * lam.max(), (max_lag, lam.min())
    with pytest.raises(ValueError, match="finite 1-D"):
        discrepancy_autocovariance(np.array([np.nan, 1.0, 2.0]), 0.0)


def test_the_manoeuvre_whitener_is_the_cholesky_of_the_dense_covariance():
    n_t = 150
    P = _sample_cov(n_t)
    gammas = [_ar1_gamma(0.7, 0.03 ** 2, 20), _ar1_gamma(0.3, 0.1 ** 2, 3)]
    W = ManoeuvreWhitener.build(P, gammas, switching_cov=P)
    S = _dense_sigma(P, gammas)
    L = np.linalg.cholesky(S)
    r = np.random.default_rng(0).normal(size=(3, 2 * n_t))
    np.testing.assert_allclose(W.apply(r), np.linalg.solve(L, r.T).T, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(W.chi2(r[0]), r[0] @ np.linalg.solve(S, r[0]), rtol=1e-9)
    # each channel's terms: its marginal χ² under its own block of Σ
    terms = W.channel_terms(r[0])
    for i in range(2):
        blk = S[i * n_t:(i + 1) * n_t, i * n_t:(i + 1) * n_t]
        ri = r[0, i * n_t:(i + 1) * n_t]
        np.testing.assert_allclose(terms[i * n_t:(i + 1) * n_t].sum(),
                                   ri @ np.linalg.solve(blk, ri), rtol=1e-9)
    # one run's switching variance after whitening: diag(L⁻¹ C_sw L⁻ᵀ), C_sw block-diagonal
    Csw = _dense_sigma(P, [np.zeros(1), np.zeros(1)])
    Li = np.linalg.inv(L)
    np.testing.assert_allclose(W.switching_var(), np.diag(Li @ Csw @ Li.T), rtol=1e-8)
    with pytest.raises(ValueError, match="positive definite"):
        ManoeuvreWhitener.build(-P, [np.zeros(1), np.zeros(1)])
    with pytest.raises(ValueError, match="1 autocovariances for 2 channels"):
        ManoeuvreWhitener.build(P, gammas[:1])
    with pytest.raises(ValueError, match="no switching covariance"):
        ManoeuvreWhitener.build(P, gammas).switching_var()


def _linear_problem(n_t: int = 200):
    """A linear 7-parameter model of two channels with smooth signatures."""
    t = np.linspace(0, 1, n_t)
    cols = [np.concatenate([np.sin((i + 1) * np.pi * t), 0.5 * np.cos((i + 1) * 2.3 * t)])
            for i in range(7)]
    J = 0.3 * np.array(cols).T
    m0 = np.concatenate([np.sin(9 * t), np.cos(7 * t)])

    def model(K: np.ndarray, realisations: np.ndarray) -> np.ndarray:
        return m0[None] + np.atleast_2d(K) @ J.T

    return J, m0, model


def test_whitened_gauss_newton_gives_the_gls_estimate_and_its_covariance():
    n_t = 200
    J, m0, model = _linear_problem(n_t)
    P = _sample_cov(n_t)
    gammas = [_ar1_gamma(0.8, 0.04 ** 2, 40), _ar1_gamma(0.5, 0.06 ** 2, 10)]
    S = _dense_sigma(P, gammas)
    k_true = np.array([0.3, 0.45, 0.5, 0.6, 0.4, 0.55, 0.5])
    e = np.linalg.cholesky(S) @ np.random.default_rng(11).normal(size=2 * n_t)
    y = model(k_true[None], None)[0] + e
    W = ManoeuvreWhitener.build(P, gammas)
    fit = local_fit(lambda K, r: W.apply(model(K, r)), W.apply(y), np.ones(y.size),
                    np.full(7, 0.5), reals=Realisations(0), model_runs=1, jacobian_runs=1,
                    final_jacobian_runs=1, max_iter=8, max_evals=2000)
    Si = np.linalg.inv(S)
    F = J.T @ Si @ J
    k_gls = np.linalg.solve(F, J.T @ Si @ (y - m0))   # the direct dense GLS solve
    assert np.all((k_gls > 0) & (k_gls < 1))
    np.testing.assert_allclose(fit.k, k_gls, atol=1e-7)
    np.testing.assert_allclose(fit.cov, np.linalg.inv(F), rtol=1e-6)
    r = y - model(fit.k[None], None)[0]
    np.testing.assert_allclose(fit.chi2, r @ Si @ r, rtol=1e-6)


def test_gls_intervals_cover_where_white_ones_do_not():
    """Over independent noise draws the GLS estimator scatters as its covariance says; least
    squares that ignores the correlation along the manoeuvre reports too small a variance."""
    n_t = 200
    J, _, _ = _linear_problem(n_t)
    P = _sample_cov(n_t)
    gammas = [_ar1_gamma(0.9, 0.05 ** 2, 60), _ar1_gamma(0.9, 0.05 ** 2, 60)]
    S = _dense_sigma(P, gammas)
    corr = ManoeuvreWhitener.build(P, gammas)
    white = ManoeuvreWhitener.build(P, [g[:1] for g in gammas])
    L = np.linalg.cholesky(S)
    E = (L @ np.random.default_rng(2).normal(size=(2 * n_t, 400))).T
    for W, honest in ((corr, True), (white, False)):
        Jw = W.apply(J.T).T
        B = np.linalg.solve(Jw.T @ Jw, Jw.T)          # k̂ − k = B L⁻¹ e
        est = W.apply(E) @ B.T
        reported = np.diag(np.linalg.inv(Jw.T @ Jw))
        ratio = est.var(axis=0, ddof=1) / reported
        if honest:   # var ratio of 400 draws: within ±30 % (≈ 4 sd of its sampling noise)
            assert np.all(np.abs(ratio - 1) < 0.3), ratio
        else:
            assert np.median(ratio) > 2.0, ratio


def test_residual_whitener_is_todays_without_a_correlated_discrepancy():
    rng = np.random.default_rng(4)
    n_t = 120
    runs = (rng.normal(size=(8, 2, n_t)) * np.array([0.07, 0.08])[None, :, None]
            ).reshape(8, -1)
    profile = NoiseProfile.measure(runs, 2, window=20)
    plain = NoiseModel(sensor_sd=0.02)
    y = rng.normal(size=2 * n_t) * 0.1
    # no discrepancy, and a white one: the per-sample whitener of before, bit for bit
    white = ModelDiscrepancy({"current": 0.03 ** 2, "phase_a": 0.2 ** 2}).noise(plain, CH)
    for noise in (plain, white):
        W = residual_whitener(profile, noise, 2)
        assert isinstance(W, SampleWhitener)
        assert np.array_equal(W.apply(y), profile.apply(profile_whitener(profile, noise, 2), y))
        assert np.array_equal(W.switching_var(), profile.switching_var(
            profile_whitener(profile, noise, 2)))
    # a correlated one whose lags are all 0 is the white one (same χ², another factor)
    flat = ModelDiscrepancy({"current": 0.03 ** 2, "phase_a": 0.2 ** 2},
                            autocovariance={"current": (0.03 ** 2, 0.0),
                                            "phase_a": (0.2 ** 2, 0.0)})
    assert not flat.correlated
    assert isinstance(residual_whitener(profile, flat.noise(plain, CH), 2), SampleWhitener)
    ar = ModelDiscrepancy({"current": 0.03 ** 2, "phase_a": 0.2 ** 2},
                          autocovariance={"current": tuple(_ar1_gamma(0.6, 0.03 ** 2, 8)),
                                          "phase_a": (0.2 ** 2, 0.0)})
    zero_lag = ManoeuvreWhitener.build(profile.residual_cov(2, 0.02), [
        np.array([0.03 ** 2]), np.array([0.2 ** 2])])
    np.testing.assert_allclose(zero_lag.chi2(y),
                               SampleWhitener(profile, profile_whitener(profile, white, 2))
                               .chi2(y), rtol=1e-9)
    W = residual_whitener(profile, ar.noise(plain, CH), 2)
    assert isinstance(W, ManoeuvreWhitener)
    S = _dense_sigma(profile.residual_cov(2, 0.02), [_ar1_gamma(0.6, 0.03 ** 2, 8),
                                                     np.array([0.2 ** 2])])
    np.testing.assert_allclose(W.chi2(y), y @ np.linalg.solve(S, y), rtol=1e-9)


def test_the_adequacy_with_a_correlated_discrepancy_is_chi2_at_the_noise_level():
    """A reference whose discrepancy is AR(1) along the manoeuvre: χ²/ν ≈ 1 with the
    correlated treatment, and each channel's own χ²/ν ≈ 1 too."""
    rng = np.random.default_rng(8)
    n_t, R = 800, 8
    sw = np.array([0.07, 0.08])
    runs = (rng.normal(size=(R, 2, n_t)) * sw[None, :, None]).reshape(R, -1)
    mu = runs.mean(axis=0)
    profile = NoiseProfile.measure(runs, 2, window=50)
    gam = [_ar1_gamma(0.8, 0.05 ** 2, 40), _ar1_gamma(0.4, 0.15 ** 2, 8)]
    disc = np.concatenate([_ar1(n_t, 0.8, 0.05 ** 2, rng), _ar1(n_t, 0.4, 0.15 ** 2, rng)])
    own = (rng.normal(size=(2, n_t)) * np.sqrt(sw ** 2 + 0.02 ** 2)[:, None]).ravel()
    y = mu + own + disc
    md = ModelDiscrepancy({"current": gam[0][0], "phase_a": gam[1][0]},
                          autocovariance={c: tuple(g) for c, g in zip(CH, gam, strict=True)})
    noise = md.noise(NoiseModel(sensor_sd=0.02), CH)
    kinds = ["current"] * n_t + ["phase"] * n_t
    res = measured_adequacy(y, runs, kinds, noise, profile)
    assert 0.85 < res["chi2_ratio"] < 1.2, res["chi2_ratio"]
    for i in range(2):
        part = res["value_chi2"][i * n_t:(i + 1) * n_t].sum() / n_t
        assert 0.8 < part < 1.25, (i, part)


def test_a_unit_discrepancy_is_white_by_default_and_correlated_on_request():
    rng = np.random.default_rng(9)
    n = 1200
    disc = {"current": _ar1(n, 0.6, 0.05 ** 2, rng) + rng.normal(size=n) * 0.03,
            "phase_a": rng.normal(size=n) * 0.2, "phase_b": rng.normal(size=n) * 0.2,
            "phase_c": rng.normal(size=n) * 0.03}
    base = HealthyBaseline(manoeuvre="default", sample_rate_hz=2000.0, discrepancy=disc,
                           variance={"current": 0.03 ** 2, "phase": 0.03 ** 2}, manoeuvres=6,
                           model_runs=64, applied=True)
    md = ModelDiscrepancy.from_baseline(base, correlated=True)
    assert md.correlated and len(md.autocovariance["current"]) > 2
    assert md.to_dict()["treatment"].startswith("correlated")
    summary = json.loads(json.dumps(md.to_dict()))   # plain JSON for the diagnosis's output
    assert summary["max_lag"]["current"] == len(md.autocovariance["current"]) - 1
    assert summary["correlation"]["current"][0] == 1.0
    white = ModelDiscrepancy.from_baseline(base)
    assert white == ModelDiscrepancy.from_baseline(base, correlated=False)
    assert white.white() == md.white() and not white.correlated
    assert white.noise(NoiseModel(), CH).discrepancy_acov == ()
    assert md.noise(NoiseModel(), CH).discrepancy_var == white.noise(NoiseModel(), CH) \
        .discrepancy_var
    # white weights, the measured correlation kept for the estimate's covariance only
    assert white.measured_autocovariance == md.autocovariance
    assert md.measured_autocovariance is None
    assert dict(white.noise(NoiseModel(), CH).discrepancy_measured_acov)["current"] \
        == md.autocovariance["current"]
    assert md.white().noise(NoiseModel(), CH).discrepancy_measured_acov == ()
    assert "covariance" in white.to_dict() and "covariance" not in md.white().to_dict()


def test_the_measured_covariance_plus_the_projected_discrepancy_is_the_gls_covariance():
    """Replicate runs carry the switching noise but no discrepancy: their sandwich covariance
    plus G Cov(δ) Gᵀ is (JᵀΣ⁻¹J)⁻¹ of the whole residual covariance Σ = a C + Toeplitz(γ)."""
    n_t, a, R = 100, 1.5, 4000
    J, _, _ = _linear_problem(n_t)
    C = _sample_cov(n_t)
    gammas = [_ar1_gamma(0.8, 0.05 ** 2, 30), _ar1_gamma(0.5, 0.1 ** 2, 10)]
    W = ManoeuvreWhitener.build(a * C, gammas)
    md = ModelDiscrepancy({c: g[0] for c, g in zip(CH, gammas, strict=True)},
                          autocovariance={c: tuple(g) for c, g in zip(CH, gammas, strict=True)})
    noise = md.noise(NoiseModel(sensor_sd=0.0), CH)
    L = np.linalg.cholesky(_dense_sigma(C, [np.zeros(1), np.zeros(1)]))
    runs = (L @ np.random.default_rng(12).normal(size=(2 * n_t, R))).T
    dev = W.apply(runs - runs.mean(axis=0))
    Jw = W.apply(J.T).T
    ones = np.ones(2 * n_t)
    cov = measured_covariance(Jw, ones, None, (dev, R - 1), a, None) \
        + discrepancy_covariance(Jw, ones, None, noise, W)
    S = _dense_sigma(a * C, gammas)
    want = np.linalg.inv(J.T @ np.linalg.solve(S, J))
    np.testing.assert_allclose(np.diag(cov), np.diag(want), rtol=0.1)
    assert np.all(np.diag(discrepancy_covariance(Jw, ones, None, noise, W)) > 0)
    # without a discrepancy it adds nothing; the white per-value form needs each value's class
    assert not np.any(discrepancy_covariance(Jw, ones, None, NoiseModel(), W))
    white = md.white().noise(NoiseModel(), CH)
    kinds = ["current"] * n_t + ["phase"] * n_t
    sd = np.sqrt(np.repeat([gammas[0][0], gammas[1][0]], n_t) + 0.05 ** 2)
    per_value = discrepancy_covariance(J, sd, None, white, None, kinds)
    G = np.linalg.solve(J.T @ (J / sd[:, None] ** 2), (J / sd[:, None] ** 2).T)
    np.testing.assert_allclose(per_value, G @ np.diag(np.repeat([gammas[0][0], gammas[1][0]],
                                                                n_t)) @ G.T, rtol=1e-9)
    with pytest.raises(ValueError, match="noise class"):
        discrepancy_covariance(J, sd, None, white, None, None)


def test_a_white_weighted_fit_has_the_sandwich_covariance_under_the_measured_correlation():
    """The fit weighs a correlated discrepancy as white; the covariance it reports is then that
    of its estimator under the correlation as measured, G Σ_δ Gᵀ (G the white-weighted least-
    squares map): checked against the spread of that estimator over simulated AR(1) δ. The
    white covariance alone understates it several times for smooth signatures."""
    n_t, draws = 100, 3000
    J, _, _ = _linear_problem(n_t)
    P = _sample_cov(n_t)
    gammas = [_ar1_gamma(0.8, 0.05 ** 2, 40), _ar1_gamma(0.4, 0.1 ** 2, 12)]
    md = ModelDiscrepancy({c: g[0] for c, g in zip(CH, gammas, strict=True)},
                          measured_autocovariance={c: tuple(g) for c, g in
                                                   zip(CH, gammas, strict=True)})
    noise = md.noise(NoiseModel(sensor_sd=0.0), CH)
    assert not md.correlated and noise.discrepancy_acov == ()
    # the white fit's whitener: per sample, the discrepancy's variance on the diagonal
    white_S = _dense_sigma(P, [g[:1] for g in gammas])
    W = ManoeuvreWhitener.build(P, [g[:1] for g in gammas])
    Jw = W.apply(J.T).T
    ones = np.ones(2 * n_t)
    sandwich = discrepancy_covariance(Jw, ones, None, noise, W)
    # the estimator k̂ = (Jᵀ S⁻¹ J)⁻¹ Jᵀ S⁻¹ δ under δ drawn with the measured correlation
    rng = np.random.default_rng(21)
    Ld = np.linalg.cholesky(_dense_sigma(np.zeros_like(P), gammas) + 1e-12 * np.eye(2 * n_t))
    delta = (Ld @ rng.normal(size=(2 * n_t, draws))).T
    Gmap = np.linalg.solve(J.T @ np.linalg.solve(white_S, J), np.linalg.solve(white_S, J).T)
    spread = np.cov((delta @ Gmap.T).T)
    np.testing.assert_allclose(np.diag(sandwich), np.diag(spread), rtol=0.12)
    white = discrepancy_covariance(Jw, ones, None, md.white().noise(NoiseModel(), CH), W)
    assert np.all(np.diag(sandwich) > 2 * np.diag(white))
