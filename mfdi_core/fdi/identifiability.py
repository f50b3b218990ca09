"""How much a signal can tell about k: noise model, Jacobian, Fisher information, Cramér–Rao.

The reference a diagnosis sees is y = μ(k*) + ε: μ(k) is the *expected* observed signal (the
mean over switching realisations, ``docs/identifiability.md`` §1) and ε the sum of the
reference's own switching realisation, the sensor noise and, when the model prediction is an
average of R HF runs, the model's residual switching noise. Per observed value [M,
``docs/identifiability.md`` §1, §7; :class:`~mfdi_core.ema.noise_model.NoiseModel`]

    σ² = (σ_sw² + σ_sensor²) / M + σ_sw² / R   (R = 0: a noise-free model, the 1/R term
                                                 vanishes; M fused references, their mean)

with σ_sw ≈ 0.066 A for I and ≈ 0.073 A for a phase current at 2 kHz, nearly white. For that
Gaussian model the Fisher information on the observed values is (Kay, *Fundamentals of
Statistical Signal Processing I*, 1993, eq. 3.31)

    F = Jᵀ Σ⁻¹ J,     J = ∂μ/∂k,     Σ = diag(σ²),

and no unbiased estimator of k_i has a standard deviation below sqrt((F⁻¹)_ii) (the CRLB,
Kay eq. 3.20); M independent manoeuvres of one health state add their information (sd ∝ 1/√M).
J must be the derivative of the *expected* signal: central differences with a step large
against the switching floor, each side the mean of R realisations (:func:`jacobian`); the
noise such a J still carries is taken out of F (:func:`fisher_information`). The noise model
and the observed model with its Jacobian live below the compression, which uses them too
(:mod:`mfdi_core.ema.noise_model`, :mod:`mfdi_core.ema.observed`); they are re-exported here.

What is observed of a run is set by an *observation*: the full monitored current, or the values
an encoding map keeps (:func:`observe`; a multi-channel map, or the full signal of some
channels, :class:`mfdi_core.compression.channels.FullSignal`, says which channel each value
comes from through ``value_channels``).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema.faults import FAULT_NAMES, validate_fault_vector
from mfdi_core.ema.noise_model import SENSOR_SD, SWITCHING_SD, NoiseModel
from mfdi_core.ema.observed import (
    JACOBIAN_STEP,
    ObservedModel,
    RealisationModel,
    Realisations,
    central_jacobian,
    expected,
    observe,
    observed_jacobian,
)

__all__ = ["JACOBIAN_STEP", "SENSOR_SD", "SWITCHING_SD", "Identifiability", "NoiseModel",
           "ObservedModel", "RealisationModel", "Realisations", "central_jacobian", "crlb_sd",
           "difference_spans", "expected", "fisher_information", "identifiability", "jacobian",
           "jacobian_noise_var", "measured_noise", "observe", "value_channels"]


def measured_noise(Y: np.ndarray, channels: Sequence[str]) -> dict[str, float]:
    """Reference noise sd per channel class from M ≥ 2 manoeuvres of one health state:
    s_c² = Σ_{m, j ∈ c} (y_mj − ȳ_j)² / (n_c (M − 1)), pooled over the class's values (model-free:
    switching plus sensor noise, plus whatever else differs between the manoeuvres)."""
    Y = np.atleast_2d(np.asarray(Y, float))
    if Y.shape[0] < 2:
        raise ValueError("the noise of the reference needs at least 2 manoeuvres")
    var = Y.var(axis=0, ddof=1)
    ch = np.asarray(list(channels))
    return {str(c): float(np.sqrt(var[ch == c].mean())) for c in np.unique(ch)}


def value_channels(encoding_map: Any | None, n_full: int | None = None) -> list[str]:
    """The channel of every observed value: the map's ``value_channels``, else all ``current``."""
    if encoding_map is None:
        if n_full is None:
            raise ValueError("n_full is needed for the full-signal observation")
        return ["current"] * int(n_full)
    chans = getattr(encoding_map, "value_channels", None)
    if chans is not None:
        return list(chans)
    return ["current"] * int(encoding_map.n_points)


def jacobian(k: object, step: float = JACOBIAN_STEP, realisations: int = 4,
             encoding_map: Any | None = None, params: Any = None,
             manoeuvre: str | None = None, workers: int | None = None) -> np.ndarray:
    """J = ∂μ/∂k (n × 7) of the map's values, or of the full current without a map
    (:func:`mfdi_core.ema.observed.observed_jacobian`: central differences of the
    realisation-averaged signal, each side the mean of ``realisations`` independent HF runs).
    """
    kk = validate_fault_vector(k)
    if not 0.0 < float(step) <= 0.25:
        raise ValueError(f"step must be in (0, 0.25], got {step!r}")
    obs: Any = FullSignal.of(manoeuvre or "default", ("current",)) if encoding_map is None \
        else encoding_map
    return observed_jacobian(kk, obs, step, realisations, params, manoeuvre, workers)


def fisher_information(J: np.ndarray, sd: np.ndarray | float,
                       jacobian_noise_var: np.ndarray | None = None) -> np.ndarray:
    """F = Jᵀ diag(1/σ²) J (Kay eq. 3.31 for independent Gaussian noise).

    A measured J carries switching noise of its own, which adds E[Nᵀ W N] = diag(Σ_j v_ji/σ_j²)
    to Jᵀ W J (the errors-in-variables bias, Fuller, *Measurement Error Models*, 1987, §1.2)
    and so makes the bound look tighter than it is in the weak directions. Given the per-value
    noise variance ``jacobian_noise_var`` of each column (n × 7, :func:`jacobian_noise_var`),
    that term is subtracted (eigenvalues kept ≥ 1 % of their measured value).
    """
    JJ = np.asarray(J, float)
    w = 1.0 / np.broadcast_to(np.asarray(sd, float), (JJ.shape[0],)) ** 2
    F = JJ.T @ (JJ * w[:, None])
    if jacobian_noise_var is None:
        return F
    v = np.broadcast_to(np.asarray(jacobian_noise_var, float), JJ.shape)
    Fc = F - np.diag(np.sum(v * w[:, None], axis=0))
    lam, V = np.linalg.eigh(0.5 * (Fc + Fc.T))
    lam0 = np.linalg.eigvalsh(0.5 * (F + F.T))
    lam = np.maximum(lam, 0.01 * np.maximum(lam0, 0.0))
    return (V * lam) @ V.T


def jacobian_noise_var(channels: Sequence[str], realisations: int, spans: np.ndarray,
                       noise: NoiseModel | None = None) -> np.ndarray:
    """Per-value variance of a central-difference J whose sides are R-run means (n × 7).

    Each side averages ``realisations`` independent runs, so one difference has variance
    2 σ_sw² / R over the squared span (hi − lo) of its column.
    """
    nm = NoiseModel() if noise is None else noise
    sw2 = np.array([nm.switching_sd ** 2 if c == "current" else nm.phase_switching_sd ** 2
                    for c in channels])
    return (2.0 * sw2 / int(realisations))[:, None] / np.asarray(spans, float)[None, :] ** 2


def difference_spans(k: object, step: float = JACOBIAN_STEP) -> np.ndarray:
    """hi − lo of every column of :func:`jacobian` at k (2·step, less at a bound)."""
    kk = validate_fault_vector(k)
    return np.clip(kk + step, 0.0, 1.0) - np.clip(kk - step, 0.0, 1.0)


def crlb_sd(F: np.ndarray, manoeuvres: int = 1) -> np.ndarray:
    """sqrt(diag(F⁻¹)) / √M: the smallest sd of an unbiased estimator of each k_i (Kay 3.20).

    Directions the information does not reach (a singular F) give ``inf``.
    """
    FF = np.asarray(F, float) * int(manoeuvres)
    w, V = np.linalg.eigh(0.5 * (FF + FF.T))
    tol = 1e-12 * max(float(w.max()), 1e-300)
    good = w > tol
    var = (V[:, good] ** 2 / w[good]).sum(axis=1)
    unreached = (V[:, ~good] ** 2).sum(axis=1) > 1e-9
    var = np.where(unreached, np.inf, var)
    return np.sqrt(var)


@dataclass
class Identifiability:
    """The bound at one k for one observation (JSON through :meth:`to_dict`)."""

    k: np.ndarray
    names: tuple[str, ...]
    crlb_sd: np.ndarray
    sigma: np.ndarray
    jacobian: np.ndarray
    fisher: np.ndarray
    manoeuvres: int
    noise: NoiseModel
    n_values: int

    def to_dict(self, with_jacobian: bool = False) -> dict[str, Any]:
        """Plain JSON: ``names``, ``crlb_sd`` (absolute), ``sigma`` (per value), the settings."""
        d: dict[str, Any] = {
            "k": self.k.tolist(), "names": list(self.names),
            "crlb_sd": [float(x) if np.isfinite(x) else None for x in self.crlb_sd],
            "sigma": self.sigma.tolist(), "manoeuvres": self.manoeuvres,
            "n_values": self.n_values, "noise": self.noise.to_dict()}
        if with_jacobian:
            d["jacobian"] = self.jacobian.tolist()
            d["fisher"] = self.fisher.tolist()
        return d


def identifiability(k: object, encoding_map: Any | None = None, manoeuvres: int = 1,
                    noise: NoiseModel | None = None, step: float = JACOBIAN_STEP,
                    realisations: int = 8, params: Any = None, manoeuvre: str | None = None,
                    workers: int | None = None) -> Identifiability:
    """Cramér–Rao bound per fault at ``k`` for the map's values (or the full current)."""
    kk = validate_fault_vector(k)
    noise = NoiseModel() if noise is None else noise
    if int(manoeuvres) < 1:
        raise ValueError(f"manoeuvres must be >= 1, got {manoeuvres!r}")
    J = jacobian(kk, step, realisations, encoding_map, params, manoeuvre, workers)
    chans = value_channels(encoding_map, J.shape[0])
    sd = noise.value_sd(chans)
    F = fisher_information(J, sd, jacobian_noise_var(chans, realisations,
                                                     difference_spans(kk, step), noise))
    return Identifiability(k=kk, names=tuple(FAULT_NAMES), crlb_sd=crlb_sd(F, manoeuvres),
                           sigma=sd, jacobian=J, fisher=F, manoeuvres=int(manoeuvres),
                           noise=noise, n_values=J.shape[0])
