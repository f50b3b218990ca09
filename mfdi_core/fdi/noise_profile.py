"""The switching noise as a manoeuvre carries it: time-varying, correlated between channels.

Measured on the HF model (16 realisations at one k, full signal I + phase A + phase B): the
switching sd of I varies 0.028–0.134 A along the default manoeuvre (high while slewing, low at
rest), the phase A and B deviations correlate at −0.6 (the three phase currents sum to zero),
and lags ≥ 1 sample are nearly uncorrelated (|ρ| < 0.07). A white, stationary noise model
(one σ per channel) therefore mis-weights the residual, and its Laplace covariance and
Cramér–Rao bound are wrong: χ² of one run against it scatters by 230 instead of √(2ν) = 85.
[measured, this project; ``docs/identifiability.md`` §1 calls the noise "nearly white", which
holds across time, not across channels or along the manoeuvre]

:class:`NoiseProfile` keeps, for a :class:`~mfdi_core.compression.channels.FullSignal` of c
channels × n_t samples (channel-major values), the c × c covariance C_t of the switching
deviations at every sample t, pooled over a window of ``window`` samples and over R runs:

    C_t = 1/(R − 1) Σ_r Σ_{s ∈ w(t)} e_rs e_rsᵀ / |w(t)|,   e_rs = S_rs − S̄_s.

The residual of a reference (one switching realisation, ``reference_switching``, plus white
sensor noise σ_s on every channel, M fused manoeuvres) against an R_m-run model mean then has

    Cov(y_t − μ̂_t) = C_t (ρ/M + 1/R_m) + σ_s² I / M,      ρ = 1 (independent reference) or 0,

and :meth:`NoiseProfile.whitener` returns L_t⁻¹ of its Cholesky factor, so that L_t⁻¹ (y_t − μ̂_t)
has unit covariance: generalised least squares (Kay 1993, §8.5 and eq. 3.31 for the Fisher
information Σ_t J_tᵀ Cov_t⁻¹ J_t of correlated Gaussian noise).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NoiseProfile:
    """Per-sample c × c switching covariance of a channel-major full signal (module doc)."""

    cov: np.ndarray  #: (n_t, c, c)

    @property
    def n_channels(self) -> int:
        return int(self.cov.shape[1])

    @property
    def n_samples(self) -> int:
        return int(self.cov.shape[0])

    @classmethod
    def measure(cls, runs: np.ndarray, n_channels: int, window: int = 50) -> NoiseProfile:
        """C_t from R ≥ 2 runs at one k (rows of ``runs``: c·n_t channel-major values)."""
        S = np.asarray(runs, float)
        if S.ndim != 2 or S.shape[0] < 2:
            raise ValueError(f"a noise profile needs ≥ 2 runs, got shape {S.shape}")
        c = int(n_channels)
        if S.shape[1] % c:
            raise ValueError(f"{S.shape[1]} values do not split into {c} channels")
        n_t = S.shape[1] // c
        E = (S - S.mean(axis=0)).reshape(S.shape[0], c, n_t)
        outer = np.einsum("rit,rjt->tij", E, E) / (S.shape[0] - 1)  # (n_t, c, c)
        w = max(1, min(int(window), n_t))
        kernel = np.ones(w) / w
        pooled = np.empty_like(outer)
        for i in range(c):
            for j in range(c):
                x = np.pad(outer[:, i, j], (w // 2, w - 1 - w // 2), mode="edge")
                pooled[:, i, j] = np.convolve(x, kernel, mode="valid")
        return cls(cov=pooled)

    def residual_cov(self, model_runs: int, sensor_sd: float = 0.0, manoeuvres: int = 1,
                     reference_switching: bool = True, baseline_share: float = 0.0
                     ) -> np.ndarray:
        """Cov(y_t − μ̂_t) per sample (module doc), shape (n_t, c, c); ``baseline_share`` b
        adds a healthy baseline's noise, b C_t + b σ_s² I
        (:attr:`~mfdi_core.fdi.identifiability.NoiseModel.baseline_share`)."""
        m = max(int(manoeuvres), 1)
        b = float(baseline_share)
        ref = (1.0 if reference_switching else 0.0) / m + b
        model = 1.0 / int(model_runs) if int(model_runs) > 0 else 0.0
        eye = np.eye(self.n_channels)[None]
        return self.cov * (ref + model) + (float(sensor_sd) ** 2 * (1.0 / m + b)) * eye

    def whitener(self, model_runs: int, sensor_sd: float = 0.0, manoeuvres: int = 1,
                 reference_switching: bool = True, baseline_share: float = 0.0
                 ) -> np.ndarray:
        """L_t⁻¹ with L_t L_tᵀ = :meth:`residual_cov` (eigenvalues floored at 1e-12 of the
        largest), shape (n_t, c, c)."""
        C = self.residual_cov(model_runs, sensor_sd, manoeuvres, reference_switching,
                              baseline_share)
        lam, V = np.linalg.eigh(C)
        lam = np.maximum(lam, 1e-12 * np.max(lam))
        # symmetric inverse square root: a valid whitener with the same channel order
        return np.einsum("tij,tj,tkj->tik", V, 1.0 / np.sqrt(lam), V)

    def apply(self, whitener: np.ndarray, values: np.ndarray) -> np.ndarray:
        """W_t v_t at every sample of channel-major ``values`` (…, c·n_t)."""
        v = np.asarray(values, float)
        shaped = v.reshape(*v.shape[:-1], self.n_channels, self.n_samples)
        out = np.einsum("tij,...jt->...it", whitener, shaped)
        return out.reshape(v.shape)

    def switching_var(self, whitener: np.ndarray) -> np.ndarray:
        """diag(W_t C_t W_tᵀ) per value: one run's switching variance after whitening
        (channel-major, for the errors-in-variables correction of a measured J)."""
        d = np.einsum("tij,tjk,tik->ti", whitener, self.cov, whitener)
        return d.T.reshape(-1)

    def fisher(self, J: np.ndarray, whitener: np.ndarray, realisations: int | None = None,
               spans: np.ndarray | None = None) -> np.ndarray:
        """F = Σ_t J_tᵀ Cov_t⁻¹ J_t = (W J)ᵀ (W J) (Kay eq. 3.31, correlated noise).

        With the ``realisations`` per side and column ``spans`` of a measured central-
        difference J, the noise J carries is taken out as in
        :func:`mfdi_core.fdi.identifiability.fisher_information` (whitened: one run's variance
        :meth:`switching_var`, 2/R of it per difference over the squared span).
        """
        from mfdi_core.fdi.identifiability import fisher_information

        Jw = self.apply(whitener, np.asarray(J, float).T).T
        if realisations is None or spans is None:
            return fisher_information(Jw, 1.0)
        v = (2.0 * self.switching_var(whitener) / int(realisations))[:, None] \
            / np.asarray(spans, float)[None, :] ** 2
        return fisher_information(Jw, 1.0, v)
