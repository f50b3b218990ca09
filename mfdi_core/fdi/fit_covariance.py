"""The covariance and the adequacy of a local fit's estimate k̂.

The Laplace approximation at k̂ gives its covariance (Kay, *Fundamentals of Statistical Signal
Processing I*, 1993, eq. 3.30 at the MLE)

    Cov(k̂) ≈ (Jᵀ Σ⁻¹ J)⁻¹ · (1 + E / 3.84),   E = max(0, χ² − ν − 3√(2ν)),   ν = n − 7.

E is the residual energy the noise does not explain (beyond 3 sd of χ²_ν). A point where the
models explain the data has E = 0 and the Laplace interval; a fit in another basin, or with a
model-form error, leaves E > 0, and the truth may then lie wherever the fitted model's χ² stays
within that excess: the 95 % half-width grows from 1.96 sd to sqrt(3.84 + E) sd [A, a
conservative model-error rule; measured on the campaign, the Birge ratio max(1, χ²/ν) kept
22 % coverage where fits were off by 20–30 sd]. χ² against χ²_ν is the adequacy of the fit
(:func:`measured_adequacy`): χ²/ν ≫ 1 says the estimate is not where the data came from; per
channel (:func:`channel_adequacy`) it says which signal the model fails.

Instead of the noise model, the covariance can be measured from the noise itself
(:func:`measured_covariance`, replicate runs at k̂), plus what the unit's model discrepancy
passes on (:func:`discrepancy_covariance`: the replicate runs have none) and what the measured
J passes on (:func:`solver_covariance`). With a full-signal observation Σ is the per-sample
noise profile's, or, with a model discrepancy correlated along the manoeuvre, the whole
residual covariance (:func:`residual_whitener`, :mod:`mfdi_core.fdi.correlated_noise`).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats

from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.fdi.correlated_noise import (
    ManoeuvreWhitener,
    SampleWhitener,
    projected_discrepancy,
)
from mfdi_core.fdi.design import projected_noise
from mfdi_core.fdi.discrepancy import (
    discrepancy_channel_acov,
    discrepancy_channel_var,
    discrepancy_measured_acov,
    discrepancy_value_var,
)
from mfdi_core.fdi.identifiability import NoiseModel, fisher_information
from mfdi_core.fdi.noise_profile import NoiseProfile

#: Draws of the reference's sensor noise for :func:`measured_covariance`, and their seed.
SENSOR_DRAWS = 64
SENSOR_DRAW_SEED = 0x5E150


def inverse_information(F: np.ndarray) -> np.ndarray:
    """F⁻¹, the pseudo-inverse for directions the information does not reach."""
    try:
        return np.linalg.inv(F)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(F)


def model_error_inflation(chi2: float, dof: int) -> float:
    """1 + E/3.84 with E = max(0, χ² − ν − 3√(2ν)), the unexplained residual energy (module
    doc); 1 at the noise level; ∞ for a non-finite χ²."""
    if not np.isfinite(chi2):
        return float("inf")
    nu = max(int(dof), 1)
    return 1.0 + max(0.0, float(chi2) - nu - 3.0 * np.sqrt(2.0 * nu)) / 3.84


def laplace_covariance(J: np.ndarray, sd: np.ndarray, chi2: float, dof: int,
                       jacobian_noise_var: np.ndarray | None = None) -> np.ndarray:
    """(Jᵀ Σ⁻¹ J)⁻¹ · :func:`model_error_inflation` (module doc); pseudo-inverse for unreachable
    directions.

    ``jacobian_noise_var`` (n × 7) removes the bias a measured J adds to Jᵀ Σ⁻¹ J
    (:func:`mfdi_core.fdi.identifiability.fisher_information`).
    """
    F = fisher_information(J, sd, jacobian_noise_var)
    return inverse_information(F) * model_error_inflation(chi2, dof)


def solver_covariance(cov0: np.ndarray, sd: np.ndarray, jacobian_noise_var: np.ndarray | None
                      ) -> np.ndarray:
    """What the estimate owes to the measured J, beyond the Laplace covariance F⁻¹:

        F⁻¹ D F⁻¹,     D = diag(Σ_j v_ji / σ_j²),

    the noise J = J₀ + N (Var N_ji = v_ji) passes on to the step F⁻¹ Jᵀ Σ⁻¹ r when r is about
    the reference's noise (Var(Nᵀ Σ⁻¹ r) ≈ D; first-order propagation of the errors in the
    variables, Fuller 1987, §1.2). Zero for a noise-free J. [A]
    """
    if jacobian_noise_var is None:
        return np.zeros_like(cov0)
    v = np.asarray(jacobian_noise_var, float)
    w = 1.0 / np.broadcast_to(np.asarray(sd, float), (v.shape[0],)) ** 2
    D = np.sum(v * w[:, None], axis=0)
    return cov0 @ np.diag(D) @ cov0


def reference_noise(noise: NoiseModel, model_runs: int, n: int
                    ) -> tuple[float, np.ndarray | None]:
    """What one run's noise and the sensor noise are in the residual y − μ̂ of a reference:

    a = ρ/M + b + 1/R (ρ = 1 for an independent reference realisation, M fused manoeuvres, b
    a healthy baseline's share, an R-run model mean; 1/R = 0 for R = 0, an exact model) and
    ``SENSOR_DRAWS`` draws of the reference's sensor noise (σ_s √(1/M + b) on each of n
    values; None without sensor noise), the inputs of :func:`measured_covariance`
    (:meth:`NoiseModel.reference_shares`)."""
    a_sw, a_sensor = noise.reference_shares()
    R = int(model_runs)
    sensor = float(getattr(noise, "sensor_sd", 0.0)) * np.sqrt(a_sensor)
    draws = sensor * np.random.default_rng(SENSOR_DRAW_SEED).normal(size=(SENSOR_DRAWS, n)) \
        if sensor > 0 else None
    return a_sw + (1.0 / R if R > 0 else 0.0), draws


def measured_covariance(J: np.ndarray, sd: np.ndarray, jacobian_noise_var: np.ndarray | None,
                        noise_rows: tuple[np.ndarray, int], run_noise_scale: float,
                        sensor_noise: np.ndarray | None) -> np.ndarray:
    """Cov(k̂) from the noise itself rather than from a noise model (the estimator's sandwich):

        Cov = a · C_run + C_sensor,   C_x = Cov(B x),   B = F⁻¹ Jᵀ Σ^{-1/2},

    F the corrected normal matrix of :func:`mfdi_core.fdi.gauss_newton.bounded_step`; C_run
    over ``noise_rows`` = (deviations of replicate HF runs at the estimate from their mean,
    their dof) (:func:`mfdi_core.fdi.design.projected_noise`), ``a`` = ρ/M + 1/R the share of
    one run's noise in the residual (an independent reference over M manoeuvres against an
    R-run mean), C_sensor over draws of the reference's sensor noise (``sensor_noise`` rows);
    everything in the units of the reference, divided by ``sd``. Measured on the EMA (I +
    phases), the switching noise along the fault signatures is 5–120× what the per-sample
    noise model gives, so its Laplace interval (JᵀΣ⁻¹J)⁻¹ undercovers; this one assumes no
    shape, and the estimator's scatter over independent references follows it
    (``benchmarks/bound_check.py``). [A, this project]
    """
    dev, dof = noise_rows
    w = 1.0 / np.broadcast_to(np.asarray(sd, float), (J.shape[0],))
    Jw = J * w[:, None]
    F = fisher_information(J, sd, jacobian_noise_var)
    cov = float(run_noise_scale) * projected_noise(Jw, np.asarray(dev, float) * w[None, :],
                                                   dof, F)
    if sensor_noise is not None and len(sensor_noise):
        cov = cov + projected_noise(Jw, np.asarray(sensor_noise, float) * w[None, :], None, F)
    return cov


def discrepancy_covariance(J: np.ndarray, sd: np.ndarray,
                           jacobian_noise_var: np.ndarray | None, noise: NoiseModel,
                           whitener: SampleWhitener | ManoeuvreWhitener | None = None,
                           kinds: Sequence[str] | None = None) -> np.ndarray:
    """What the unit's model discrepancy δ passes on to k̂, which replicate HF runs cannot
    measure (they have none):

        C_δ = G Cov(δ) Gᵀ,   G = F⁻¹ J_wᵀ diag(1/sd) Σ_w^{-1/2},
        Cov(δ) = ⊕_c Toeplitz(γ_c), or σ_δ,c² on the diagonal when white,

    J_w = ``J`` / ``sd`` the fit's (whitened) J, F its corrected normal matrix, Σ_w^{-1/2} the
    whitening of the fit's residual (``whitener``: L⁻¹ or W_t; none: the per-value ``sd``
    alone, and ``kinds``, the noise class of each value, give σ_δ² per value). γ_c is the
    correlation the fit weighs by or, when the fit weighs the discrepancy white, the one
    measured on the healthy baseline (``ModelDiscrepancy.measured_autocovariance``): the
    estimate keeps the white weights and its covariance is the one under δ as measured, the
    sandwich of a least-squares estimator whose weights ignore a correlation (White 1980;
    Newey & West 1987 along a time series). Added to :func:`measured_covariance` it is the
    sandwich covariance of the estimator under the whole residual covariance; zero without a
    discrepancy.
    """
    channels = getattr(noise, "discrepancy_var", ())
    if not channels or not any(v > 0 for _, v in channels):
        return np.zeros((J.shape[1], J.shape[1]))
    w = 1.0 / np.broadcast_to(np.asarray(sd, float), (J.shape[0],))
    F = fisher_information(J, sd, jacobian_noise_var)
    G = inverse_information(F) @ (J * w[:, None]).T * w[None, :]  # Δk per residual value
    if whitener is None:
        if kinds is None or len(kinds) != len(J):
            raise ValueError("a discrepancy covariance without a whitener needs the noise "
                             "class of every value")
        var = discrepancy_value_var(noise, list(kinds))
        return (G * var[None, :]) @ G.T
    gammas = discrepancy_measured_acov(noise, len(channels)) \
        or [np.array([v]) for _, v in channels]
    return projected_discrepancy(whitener.project(G), gammas)


def profile_whitener(profile: NoiseProfile, noise: NoiseModel, model_runs: int) -> np.ndarray:
    """The whitener of a reference minus a ``model_runs``-run mean under the measured noise
    ``profile`` and the reference's shares of ``noise`` (:meth:`NoiseProfile.whitener`), with
    the unit's model discrepancy σ_δ,c² on each channel's diagonal when ``noise`` carries one
    (:class:`~mfdi_core.fdi.discrepancy.DiscrepancyNoise`): W_t = (C_t + diag σ_δ²)^{-1/2}."""
    args = _profile_shares(noise, model_runs)
    extra = discrepancy_channel_var(noise, profile.n_channels)
    if not np.any(extra > 0):
        return profile.whitener(*args)
    C = profile.residual_cov(*args) + np.diag(extra)[None]
    lam, V = np.linalg.eigh(C)
    lam = np.maximum(lam, 1e-12 * np.max(lam))
    return np.einsum("tij,tj,tkj->tik", V, 1.0 / np.sqrt(lam), V)


def _profile_shares(noise: NoiseModel, model_runs: int) -> tuple:
    """The arguments of :meth:`NoiseProfile.residual_cov` for ``noise`` and an R-run mean."""
    return (model_runs, float(getattr(noise, "sensor_sd", 0.0)),
            int(getattr(noise, "reference_manoeuvres", 1)),
            bool(getattr(noise, "reference_switching", True)),
            float(getattr(noise, "baseline_share", 0.0)))


def residual_whitener(profile: NoiseProfile, noise: NoiseModel, model_runs: int
                      ) -> SampleWhitener | ManoeuvreWhitener:
    """The whitener of a reference minus a ``model_runs``-run mean: per sample
    (:func:`profile_whitener`, :class:`~mfdi_core.fdi.correlated_noise.SampleWhitener`) unless
    ``noise`` carries a model discrepancy correlated along the manoeuvre; then the Cholesky
    factor of Σ = P + ⊕_c Toeplitz(γ_c), P the profile's per-sample residual covariance
    (:class:`~mfdi_core.fdi.correlated_noise.ManoeuvreWhitener`, factored once)."""
    gammas = discrepancy_channel_acov(noise, profile.n_channels)
    if gammas is None:
        return SampleWhitener(profile, profile_whitener(profile, noise, model_runs))
    P = profile.residual_cov(*_profile_shares(noise, model_runs))
    return ManoeuvreWhitener.build(P, gammas, switching_cov=profile.cov)


def measured_adequacy(y: np.ndarray, runs: np.ndarray, channels: Sequence[str],
                      noise: NoiseModel, profile: NoiseProfile | None = None
                      ) -> dict[str, Any]:
    """χ² at k against the noise *measured* there: R replicate HF ``runs`` at k give μ̂ and the
    switching variance of each channel (their pooled sample variance), so a noise model off by
    a few percent for this fault does not decide the test.

        σ_j² = σ̂_sw,c(j)² (1/M + b + 1/R) + σ_sensor² (1/M + b),
        χ² = Σ_j (y_j − μ̂_j)² / σ_j²

    (b the healthy baseline's share, :meth:`NoiseModel.reference_shares`), plus the unit's
    model discrepancy σ_δ,c² when ``noise`` carries one. With a ``profile``,
    χ² = Σ_t ||W_t (y_t − μ̂_t)||², W_t its whitener for an R-run mean (the switching noise
    along the manoeuvre, channels correlated; with a model discrepancy correlated along the
    manoeuvre, χ² = rᵀ Σ⁻¹ r of :func:`residual_whitener`). ``value_chi2`` holds each value's
    term of χ² (with a profile, the squared whitened residual: W_t is the symmetric inverse
    square root, so its components keep their channels; with the correlated discrepancy, the
    terms of each channel's own χ² under its marginal covariance, which then need not sum to
    the joint χ²), which :func:`channel_adequacy` sums per channel.
    """
    S = np.asarray(runs, float)
    R = len(S)
    mu = S.mean(axis=0)
    var = S.var(axis=0, ddof=1)
    chans = np.array(channels)
    sw2 = np.empty_like(var)
    for c in np.unique(chans):
        sw2[chans == c] = var[chans == c].mean()
    a_sw, a_sensor = noise.reference_shares()
    sensor = float(getattr(noise, "sensor_sd", 0.0))
    sd2 = sw2 * (a_sw + 1.0 / R) + sensor ** 2 * a_sensor \
        + discrepancy_value_var(noise, list(channels))
    if profile is None:
        terms = (y - mu) ** 2 / sd2
        chi2 = float(np.sum(terms))
    else:  # the noise along the manoeuvre, channels correlated
        whitener = residual_whitener(profile, noise, R)
        terms = whitener.channel_terms(y - mu)
        chi2 = float(np.sum(terms)) if isinstance(whitener, SampleWhitener) \
            else whitener.chi2(y - mu)
    dof = y.size - N_FAULTS
    return {"chi2": chi2, "dof": dof, "chi2_ratio": chi2 / dof,
            "p_value": float(stats.chi2.sf(chi2, dof)),
            "switching_sd": {str(c): float(np.sqrt(sw2[chans == c][0]))
                             for c in np.unique(chans)},
            "runs": R, "value_chi2": np.asarray(terms, float)}


def channel_adequacy(value_chi2: np.ndarray, names: Sequence[str], n_fitted: int = N_FAULTS
                     ) -> dict[str, dict[str, float]]:
    """The adequacy of each channel (I, each phase) from the per-value terms of χ²
    (:func:`measured_adequacy`'s ``value_chi2``), in the order the channels come:

        χ²_c = Σ_{j ∈ c} term_j,   ν_c = n_c (n − p)/n,   χ²_c/ν_c and its p-value,

    ν_c the channel's share of the fit's degrees of freedom (p fitted faults over n values). A
    channel far above 1 is the signal the model does not explain.
    """
    terms = np.asarray(value_chi2, float)
    names = [str(c) for c in names]
    if terms.shape != (len(names),):
        raise ValueError(f"{terms.size} χ² terms for {len(names)} channel names")
    n = max(len(names), 1)
    out: dict[str, dict[str, float]] = {}
    for c in dict.fromkeys(names):
        sel = np.array([x == c for x in names])
        chi2 = float(np.sum(terms[sel]))
        n_c = int(sel.sum())
        dof = n_c * max(n - int(n_fitted), 1) / n
        out[c] = {"chi2": chi2, "values": n_c, "dof": dof, "chi2_ratio": chi2 / dof,
                  "p_value": float(stats.chi2.sf(chi2, dof))}
    return out
