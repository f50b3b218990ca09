"""The switching-noise profile: time-varying, channel-correlated covariance and its whitener."""
from __future__ import annotations

import numpy as np
import pytest

from mfdi_core.fdi.identifiability import fisher_information
from mfdi_core.fdi.noise_profile import NoiseProfile

N_T, C = 400, 3


def _true_cov() -> np.ndarray:
    t = np.linspace(0.0, 1.0, N_T)
    s = 0.03 + 0.1 * np.exp(-((t - 0.4) / 0.1) ** 2)  # quiet, then slewing, then quiet
    corr = np.array([[1.0, -0.2, 0.1], [-0.2, 1.0, -0.6], [0.1, -0.6, 1.0]])
    return s[:, None, None] ** 2 * corr[None]


def _runs(cov: np.ndarray, R: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(cov)
    e = np.einsum("tij,rtj->rit", L, rng.standard_normal((R, N_T, C)))  # (R, c, n_t)
    return 1.0 + e.reshape(R, -1)  # channel-major values around a constant signal


def test_measure_recovers_a_time_varying_correlated_covariance():
    cov = _true_cov()
    prof = NoiseProfile.measure(_runs(cov, 40, 0), C, window=20)
    assert prof.cov.shape == (N_T, C, C)
    sd_true = np.sqrt(cov[:, 0, 0])
    sd = np.sqrt(prof.cov[:, 0, 0])
    assert np.median(np.abs(sd / sd_true - 1.0)) < 0.1
    rho = prof.cov[:, 1, 2] / np.sqrt(prof.cov[:, 1, 1] * prof.cov[:, 2, 2])
    assert np.median(rho) == pytest.approx(-0.6, abs=0.08)
    with pytest.raises(ValueError, match="2 runs"):
        NoiseProfile.measure(_runs(cov, 1, 0), C)
    with pytest.raises(ValueError, match="channels"):
        NoiseProfile.measure(_runs(cov, 4, 0)[:, :-1], C)


def test_whitened_residual_has_unit_covariance_and_fisher_is_gls():
    cov = _true_cov()
    prof = NoiseProfile(cov=cov)
    W = prof.whitener(model_runs=2, sensor_sd=0.02)
    # residual of a reference (one realisation + sensor noise) minus a 2-run model mean
    rng = np.random.default_rng(3)
    ref = _runs(cov, 2000, 1) + 0.02 * rng.standard_normal((2000, C * N_T))
    mean2 = 0.5 * (_runs(cov, 2000, 2) + _runs(cov, 2000, 4))
    z = prof.apply(W, ref - mean2)
    assert np.mean(z ** 2) == pytest.approx(1.0, abs=0.02)
    zc = z.reshape(2000, C, N_T)
    assert abs(np.mean(zc[:, 1] * zc[:, 2])) < 0.02  # channels decorrelated
    # F = Σ_t J_tᵀ Cov_t⁻¹ J_t, built sample by sample
    J = rng.normal(size=(C * N_T, 7))
    Cr = prof.residual_cov(2, 0.02)
    Jt = J.reshape(C, N_T, 7)
    F = sum(Jt[:, t].T @ np.linalg.solve(Cr[t], Jt[:, t]) for t in range(N_T))
    np.testing.assert_allclose(prof.fisher(J, W), F, rtol=1e-8)
    # the white model with the same average variance gives another (wrong) information
    white = fisher_information(J, np.sqrt(np.mean(Cr[:, [0, 1, 2], [0, 1, 2]])))
    assert not np.allclose(white, F, rtol=0.1)
    # J-noise correction only ever lowers the information
    Fc = prof.fisher(J, W, realisations=3, spans=np.full(7, 0.1))
    assert np.all(np.linalg.eigvalsh(F - Fc) >= -1e-6 * np.max(np.abs(F)))


def test_a_reference_corrected_by_a_healthy_baseline_is_white_with_its_share():
    """y − δ̂ − μ̂2, δ̂ = mean of 4 other references − mean of 16 model runs: whitened with the
    baseline's share b = 1/4 + 1/16 it has unit variance (without b it would be 1.2×)."""
    cov = _true_cov()
    prof = NoiseProfile(cov=cov)
    n, sensor = 1000, 0.02
    rng = np.random.default_rng(11)

    def refs(seed: int, m: int) -> np.ndarray:  # m references of n draws: run + sensor noise
        x = _runs(cov, n * m, seed) + sensor * rng.standard_normal((n * m, C * N_T))
        return x.reshape(n, m, -1)

    d_hat = refs(21, 4).mean(axis=1) - _runs(cov, n * 16, 22).reshape(n, 16, -1).mean(axis=1)
    resid = refs(23, 1)[:, 0] - d_hat - 0.5 * (_runs(cov, n, 24) + _runs(cov, n, 25))
    b = 1 / 4 + 1 / 16
    z = prof.apply(prof.whitener(2, sensor, baseline_share=b), resid)
    assert np.mean(z ** 2) == pytest.approx(1.0, abs=0.03)
    z0 = prof.apply(prof.whitener(2, sensor), resid)
    assert np.mean(z0 ** 2) > 1.15  # (1 + 1/2 + b) / (1 + 1/2) = 1.21
