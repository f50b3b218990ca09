"""The model discrepancy correlated along the manoeuvre: its autocovariance, and the whitener of a
residual whose noise covariance it is part of.

The unit's model-form discrepancy δ_c of channel c (:class:`~mfdi_core.fdi.discrepancy.
ModelDiscrepancy`) is not white: measured on the bench unit's healthy baseline δ̂ (1200
samples at 2 kHz), I keeps a correlation of 0.54 / 0.30 / 0.27 at lags 1 / 2 / 3 and −0.1 to
−0.15 at lags 10–15, the phases 0.2–0.4 at lag 1. Taken as a stationary Gaussian process per
channel, its autocovariance is estimated from δ̂ (Brockwell & Davis, *Time Series: Theory and
Methods*, 1991, §7.2, the biased estimator, whose Toeplitz matrix is positive semi-definite)

    γ̂_c(ℓ) = 1/n Σ_t δ̂_c,t δ̂_c,t+ℓ,          ℓ = 1 … L_c,
    γ_c(0) = max(0, γ̂_c(0) − Var δ̂_c)            (the white σ_δ,c² less δ̂'s estimation noise),

truncated at the lag L_c after which ``CUTOFF_RUN`` consecutive lags lie inside the estimate's
white-noise band 2 γ̂_c(0)/√n (Bartlett's formula, ibid. §7.2; searched up to
``MAX_LAG``), not demeaned (as σ_δ,c² is not: a mean offset is part of δ). The truncated
sequence is kept positive definite by its spectrum: with S(ω) = γ(0) + 2 Σ_ℓ γ(ℓ) cos ωℓ on a
fine grid, γ(0) is raised by max(0, −min S) (a sequence with S ≥ 0 has a positive
semi-definite Toeplitz matrix of every order, Herglotz's theorem, ibid. §4.3). δ̂'s estimation
noise is taken white along the manoeuvre (the model's switching noise is nearly uncorrelated
at lags ≥ 1, :mod:`mfdi_core.fdi.noise_profile`), so it enters only lag 0.

The residual r = y − μ̂ of a diagnosis (channel-major, c channels × n_t samples) then has the
covariance

    Σ = P + ⊕_c T_c,      P = the per-sample c × c noise C_t at every t (channels coupled at
                          one sample, :class:`~mfdi_core.fdi.noise_profile.NoiseProfile`),
                          T_c = Toeplitz(γ_c(0), …, γ_c(L_c), 0, …) (n_t × n_t),

and :class:`ManoeuvreWhitener` whitens with its Cholesky factor, Σ = L Lᵀ: L⁻¹ r has unit
covariance, (L⁻¹J)ᵀ(L⁻¹J) = JᵀΣ⁻¹J is the Fisher information, and least squares on the
whitened quantities is generalised least squares (Kay, *Fundamentals of Statistical Signal
Processing I*, 1993, §8.5 and eq. 3.31).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

#: Largest lag the cutoff search looks at (50 ms at 2 kHz).
MAX_LAG = 100
#: Consecutive lags inside the white-noise band that end the autocovariance.
CUTOFF_RUN = 5
#: Points of the spectral grid of the positive-definiteness check.
SPECTRAL_POINTS = 4096


def cutoff_lag(raw: np.ndarray, n: int, run: int = CUTOFF_RUN) -> int:
    """L: the last lag before ``run`` consecutive lags with |γ̂(ℓ)| ≤ 2 γ̂(0)/√n (module doc);
    0 when the first ``run`` lags are all inside the band."""
    band = 2.0 * float(raw[0]) / np.sqrt(max(int(n), 1))
    inside = np.abs(np.asarray(raw, float)[1:]) <= band
    for start in range(len(inside) - run + 1):
        if np.all(inside[start: start + run]):
            return int(start)
    return int(len(inside))


def spectral_minimum(gamma: np.ndarray, points: int = SPECTRAL_POINTS) -> float:
    """min over ω of S(ω) = γ(0) + 2 Σ_ℓ γ(ℓ) cos ωℓ (module doc)."""
    g = np.asarray(gamma, float)
    spec = np.fft.rfft(np.concatenate([g, np.zeros(2 * points - 2 * len(g) + 1),
                                       g[:0:-1]]))
    return float(np.min(spec.real))


def discrepancy_autocovariance(delta: np.ndarray, noise_var: float,
                               max_lag: int | None = None) -> np.ndarray:
    """γ(0 … L) of a channel's discrepancy from its healthy baseline ``delta`` (δ̂) and δ̂'s
    estimation-noise variance ``noise_var`` (module doc). ``max_lag`` fixes L instead of the
    cutoff rule. All zeros (length 1) when δ̂ is within its noise."""
    d = np.asarray(delta, float)
    if d.ndim != 1 or d.size < 2 or not np.all(np.isfinite(d)):
        raise ValueError(f"a discrepancy autocovariance needs a finite 1-D δ̂, got {d.shape}")
    n = d.size
    top = min(MAX_LAG if max_lag is None else int(max_lag), n - 1)
    raw = np.array([float(np.dot(d[: n - k], d[k:])) / n for k in range(top + 1)])
    g0 = raw[0] - float(noise_var)
    if g0 <= 0.0:
        return np.zeros(1)
    L = cutoff_lag(raw, n) if max_lag is None else top
    gamma = raw[: L + 1].copy()
    gamma[0] = g0
    low = spectral_minimum(gamma)
    if low < 0.0:  # truncation (and the noise removed at lag 0) left a negative spectrum
        gamma[0] += -low * (1.0 + 1e-9)
    return gamma


def toeplitz_block(gamma: np.ndarray, n: int) -> np.ndarray:
    """T = Toeplitz(γ(0), …, γ(L), 0, …) of order n."""
    col = np.zeros(int(n))
    g = np.asarray(gamma, float)[: int(n)]
    col[: g.size] = g
    return linalg.toeplitz(col)


def manoeuvre_covariance(sample_cov: np.ndarray, gammas: Sequence[np.ndarray]) -> np.ndarray:
    """Σ = P + ⊕_c T_c (module doc) of a channel-major residual: ``sample_cov`` (n_t, c, c) the
    per-sample noise, ``gammas`` one autocovariance per channel."""
    C = np.asarray(sample_cov, float)
    n_t, c = C.shape[0], C.shape[1]
    if len(gammas) != c:
        raise ValueError(f"{len(gammas)} autocovariances for {c} channels")
    S = np.zeros((c * n_t, c * n_t))
    t = np.arange(n_t)
    for i in range(c):
        for j in range(c):
            S[i * n_t + t, j * n_t + t] = C[:, i, j]
        S[i * n_t:(i + 1) * n_t, i * n_t:(i + 1) * n_t] += toeplitz_block(gammas[i], n_t)
    return S


@dataclass
class ManoeuvreWhitener:
    """L⁻¹ of Σ = L Lᵀ (module doc) for a channel-major residual of ``n_channels`` channels;
    ``switching_cov`` (n_t, c, c) is one HF run's switching covariance per sample, for
    :meth:`switching_var`."""

    factor: np.ndarray                      #: L, lower triangular (n, n)
    n_channels: int
    marginal: list[np.ndarray]              #: each channel's own Cholesky factor L_cc
    switching_cov: np.ndarray | None = None
    _inverse: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def build(cls, sample_cov: np.ndarray, gammas: Sequence[np.ndarray],
              switching_cov: np.ndarray | None = None) -> ManoeuvreWhitener:
        """Factor Σ once (``scipy.linalg.cholesky``); raises ``ValueError`` if Σ is not
        positive definite."""
        S = manoeuvre_covariance(sample_cov, gammas)
        n_t, c = int(np.asarray(sample_cov).shape[0]), len(gammas)
        try:
            L = linalg.cholesky(S, lower=True, check_finite=True)
            marg = [linalg.cholesky(S[i * n_t:(i + 1) * n_t, i * n_t:(i + 1) * n_t],
                                    lower=True) for i in range(c)]
        except linalg.LinAlgError as exc:
            raise ValueError(f"the residual covariance is not positive definite: {exc}") \
                from None
        return cls(factor=L, n_channels=c, marginal=marg, switching_cov=switching_cov)

    @property
    def n_samples(self) -> int:
        return int(self.factor.shape[0] // self.n_channels)

    def apply(self, values: np.ndarray) -> np.ndarray:
        """L⁻¹ v of channel-major ``values`` (…, n)."""
        v = np.asarray(values, float)
        flat = v.reshape(-1, v.shape[-1])
        out = linalg.solve_triangular(self.factor, flat.T, lower=True, check_finite=False).T
        return out.reshape(v.shape)

    def chi2(self, residual: np.ndarray) -> float:
        """rᵀ Σ⁻¹ r = ||L⁻¹ r||²."""
        return float(np.sum(self.apply(residual) ** 2))

    def channel_terms(self, residual: np.ndarray) -> np.ndarray:
        """Per value (channel-major) the terms of each channel's own χ², (L_cc⁻¹ r_c)²: a
        channel judged by its marginal covariance (P_cc + T_c), whatever the others do."""
        r = np.asarray(residual, float).reshape(self.n_channels, -1)
        return np.concatenate([linalg.solve_triangular(Lc, rc, lower=True) ** 2
                               for Lc, rc in zip(self.marginal, r, strict=True)])

    def project(self, B: np.ndarray) -> np.ndarray:
        """B L⁻¹ of a map B of whitened values (rows of ``B``): the same map on raw values."""
        return linalg.solve_triangular(self.factor, np.asarray(B, float).T, lower=True,
                                       trans="T", check_finite=False).T

    def inverse(self) -> np.ndarray:
        """L⁻¹ (computed once, LAPACK ``trtri``)."""
        if self._inverse is None:
            inv, info = linalg.lapack.dtrtri(self.factor, lower=1)
            if info != 0:
                raise ValueError(f"the whitener's factor is singular (trtri info {info})")
            self._inverse = np.tril(inv)
        return self._inverse

    def switching_var(self) -> np.ndarray:
        """diag(L⁻¹ C_sw L⁻ᵀ) per value: one run's switching variance after whitening (for the
        errors-in-variables correction of a measured J), C_sw the per-sample ``switching_cov``."""
        if self.switching_cov is None:
            raise ValueError("no switching covariance to whiten")
        A = self.inverse()
        c, n_t = self.n_channels, self.n_samples
        Ar = A.reshape(A.shape[0], c, n_t)
        AC = np.einsum("njt,tji->nit", Ar, np.asarray(self.switching_cov, float))
        return np.einsum("nit,nit->n", AC, Ar)


@dataclass(frozen=True)
class SampleWhitener:
    """The per-sample whitener W_t of a :class:`~mfdi_core.fdi.noise_profile.NoiseProfile`
    (no correlation along the manoeuvre) behind the interface of :class:`ManoeuvreWhitener`."""

    profile: object
    matrix: np.ndarray  #: W_t, (n_t, c, c)

    def apply(self, values: np.ndarray) -> np.ndarray:
        return self.profile.apply(self.matrix, values)

    def chi2(self, residual: np.ndarray) -> float:
        return float(np.sum(self.apply(residual) ** 2))

    def channel_terms(self, residual: np.ndarray) -> np.ndarray:
        """The squared whitened residual (W_t is the symmetric inverse square root, so its
        components keep their channels)."""
        return self.apply(residual) ** 2

    def switching_var(self) -> np.ndarray:
        return self.profile.switching_var(self.matrix)

    def project(self, B: np.ndarray) -> np.ndarray:
        """B W of a map B of whitened values (W_t symmetric: W applied to B's rows)."""
        return self.apply(B)


def projected_discrepancy(G: np.ndarray, gammas: Sequence[np.ndarray]) -> np.ndarray:
    """Cov(G δ) = Σ_c G_c T_c G_cᵀ of a discrepancy correlated along the manoeuvre per channel
    (T_c = Toeplitz(γ_c); a single γ_c(0) is a white one), G a map of channel-major raw values
    (rows)."""
    G = np.asarray(G, float)
    c = len(gammas)
    n_t = G.shape[1] // c
    out = np.zeros((G.shape[0], G.shape[0]))
    for i, g in enumerate(gammas):
        Gi = G[:, i * n_t:(i + 1) * n_t]
        if len(g) == 1:
            out += float(g[0]) * (Gi @ Gi.T)
        else:
            out += Gi @ toeplitz_block(g, n_t) @ Gi.T
    return out
