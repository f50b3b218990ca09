"""What the unit calibration's own uncertainty adds to a diagnosis's covariance.

A diagnosis takes the unit's parameters θ as exact, but they are estimates: the calibrated ones
with the covariance their fit measured (the side-car's relative sd and correlation), and the
candidates the calibration left at their design value because the healthy runs could not pin
them (each known from those runs to its relative Cramér–Rao sd, the calibration's selection;
taken independent). To first order the fault estimate moves with them (the implicit-function
theorem on the fit's normal equations; Seber & Wild, *Nonlinear Regression*, 1989, §2.1; the
"consider" covariance of parameters held fixed in an estimator, Tapley, Schutz & Born,
*Statistical Orbit Determination*, 2004, §6.4):

    k̂(θ) ≈ k̂(θ̂) + G (θ − θ̂),     G = −F⁻¹ J_kᵀ W J_θ,     Cov(k̂) += G Cov_θ Gᵀ,

θ the relative deviations p = p̂ + θ p⁰ (p⁰ the nominal value, as the side-car gives them),
J_k, F and W the fit's Jacobian, normal matrix and whitening at k̂, J_θ = ∂μ/∂θ at k̂ by central
differences of R-run means at ±h p⁰ with common realisations. A measured J_θ carries switching
noise N (per-value variance s² = 2 σ_sw²/(R (2h)²) on each column at most), which adds
E[B N Cov_θ Nᵀ Bᵀ] = tr(Cov_θ) B diag(s²) Bᵀ (B = F⁻¹ J_kᵀ W^{1/2}); its diagonal is taken out
of the variances (floored at 0), the correlations kept: C ← D C D, D = diag(√(1 − noise_i /
C_ii)), positive semi-definite as C is. [A: Cov_θ of the left-out candidates = their
Cramér–Rao sd]

Measured on the bench unit's seeded runs with the same global stage (docs/bench.md §4c):
coverage of the 95 % intervals 87.5 → 97.9 % with the same estimates, median sd of k1–k5
0.019 → 0.023; 2 × 17 × 6 = 204 HF runs a diagnosis.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.fdi.identifiability import fisher_information

#: Relative step h of a parameter's central difference (of its nominal value).
REL_STEP = 0.03
#: HF runs per side of a difference.
RUNS = 6


@dataclass(frozen=True)
class CalibrationUncertainty:
    """Cov_θ of a unit's parameters in relative deviations (module doc): the calibrated ones
    (first ``calibrated`` names, their fit's covariance), then the left-out candidates (their
    Cramér–Rao variance, independent)."""

    names: tuple[str, ...]
    nominal: tuple[float, ...]   #: p⁰ of each name (θ = (p − p̂)/p⁰)
    covariance: np.ndarray       #: Cov_θ (len(names) square)
    calibrated: int              #: how many of ``names`` were calibrated

    @classmethod
    def from_side_car(cls, side: Mapping[str, Any], params: Any
                      ) -> CalibrationUncertainty | None:
        """From a calibration side-car (its ``calibrated``, ``correlation``, ``selection`` and
        ``left_nominal``); None when it holds no calibrated parameter. ``params`` gives the
        nominal value of a left-out candidate (the unit's value is its design value)."""
        cal = side.get("calibrated") or {}
        sel = side.get("selection") or {}
        names = [n for n in sel.get("kept", []) if n in cal]
        names += [n for n, why in (sel.get("dropped") or {}).items()
                  if "added back" in str(why) and n in cal and n not in names]
        if not names:
            return None
        sd = np.array([float(cal[n]["relative_sd"]) for n in names])
        corr = np.asarray(side.get("correlation") or np.eye(len(names)), float)
        if corr.shape != (len(names), len(names)):
            raise ValueError(f"the side-car's correlation is {corr.shape}, for {len(names)} "
                             f"calibrated parameters")
        crlb = sel.get("rel_crlb_sd_all") or {}
        left = [n for n in (side.get("left_nominal") or {}) if n in crlb]
        var_left = np.array([float(crlb[n]) ** 2 for n in left])
        cov = np.zeros((len(names) + len(left),) * 2)
        cov[:len(names), :len(names)] = sd[:, None] * corr * sd[None, :]
        cov[len(names):, len(names):] = np.diag(var_left)
        nominal = [float(cal[n]["nominal"]) for n in names] + [
            float(getattr(params, n)) for n in left]
        return cls(names=tuple(names + left), nominal=tuple(nominal), covariance=cov,
                   calibrated=len(names))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON (what a diagnosis's covariance took in)."""
        sd = np.sqrt(np.diag(self.covariance))
        return {"calibrated": dict(zip(self.names[:self.calibrated],
                                       sd[:self.calibrated].round(5).tolist(), strict=True)),
                "left_at_design": dict(zip(self.names[self.calibrated:],
                                           sd[self.calibrated:].round(5).tolist(), strict=True)),
                "relative_sd": "the side-car's (calibrated) and Cramér–Rao (left at design)"}


@dataclass
class CalibrationShare:
    """The calibration's share in a diagnosis's covariance: its ``uncertainty``, the unit's
    ``params`` and ``model_at(params)``, the stage's observed HF model at other parameters."""

    uncertainty: CalibrationUncertainty
    params: Any
    model_at: Callable[[Any], Callable[[np.ndarray, np.ndarray], np.ndarray]]
    runs: int = RUNS
    step: float = REL_STEP

    @property
    def hf_runs(self) -> int:
        """HF runs of one :meth:`sensitivity`."""
        return 2 * len(self.uncertainty.names) * int(self.runs)

    def sensitivity(self, k: np.ndarray, realisations: np.ndarray,
                    transform: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """J_θ (n × len(names)) of the ``transform``-ed model output at fault vector ``k``: central
        differences of means over ``realisations`` (common to every side)."""
        K = np.repeat(np.asarray(k, float)[None], len(realisations), axis=0)
        cols = []
        for name, p0 in zip(self.uncertainty.names, self.uncertainty.nominal, strict=True):
            sides = []
            for sign in (1.0, -1.0):
                p = dataclasses.replace(self.params, **{
                    name: float(getattr(self.params, name)) + sign * self.step * p0})
                sides.append(transform(np.asarray(self.model_at(p)(K, realisations), float))
                             .mean(axis=0))
            cols.append((sides[0] - sides[1]) / (2.0 * self.step))
        return np.array(cols).T

    def covariance(self, J: np.ndarray, sd: np.ndarray, jacobian_noise_var: np.ndarray | None,
                   J_theta: np.ndarray, switching_var: np.ndarray | None) -> np.ndarray:
        """G Cov_θ Gᵀ less J_θ's own noise (module doc), in the coordinates of ``J`` (the fit's
        J_k, whitened, with its per-value ``sd``); ``J_theta`` in the same whitening,
        ``switching_var`` one run's whitened switching variance per value."""
        return propagated_covariance(J, sd, jacobian_noise_var, J_theta,
                                     self.uncertainty.covariance, switching_var,
                                     self.runs, self.step)


def propagated_covariance(J: np.ndarray, sd: np.ndarray, jacobian_noise_var: np.ndarray | None,
                          J_theta: np.ndarray, cov_theta: np.ndarray,
                          switching_var: np.ndarray | None, runs: int, step: float
                          ) -> np.ndarray:
    """G Cov_θ Gᵀ with the variance tr(Cov_θ) diag(B diag(s²) Bᵀ) of J_θ's noise taken out of its
    diagonal (module doc)."""
    from mfdi_core.fdi.fit_covariance import inverse_information

    w = 1.0 / np.broadcast_to(np.asarray(sd, float), (J.shape[0],))
    B = inverse_information(fisher_information(J, sd, jacobian_noise_var)) @ (J * w[:, None]).T
    G = -B @ (np.asarray(J_theta, float) * w[:, None])
    C = G @ np.asarray(cov_theta, float) @ G.T
    C = 0.5 * (C + C.T)
    if switching_var is None:
        return C
    s2 = 2.0 * np.asarray(switching_var, float) * w ** 2 / (runs * (2.0 * step) ** 2)
    noise = float(np.trace(cov_theta)) * np.einsum("ij,j,ij->i", B, s2, B)
    var = np.diag(C)
    scale = np.sqrt(np.divide(np.maximum(var - noise, 0.0), var, out=np.zeros_like(var),
                              where=var > 0))
    return C * scale[:, None] * scale[None, :]


def _observed_model(observation: Any, workers: int | None, params: Any) -> Any:
    from mfdi_core.ema.observed import ObservedModel

    return ObservedModel(observation, "hf", params, workers=workers)


def in_process_share(uncertainty: CalibrationUncertainty, params: Any, observation: Any,
                     workers: int | None = None) -> CalibrationShare:
    """The share of ``uncertainty`` with the in-process HF model (:func:`mfdi_core.ema.
    simulate`) through ``observation``, as :func:`mfdi_core.fdi.in_process_local_stage`'s
    (``params`` None: the nominal set)."""
    from functools import partial

    from mfdi_core.ema.params import default_parameters

    return CalibrationShare(uncertainty, default_parameters() if params is None else params,
                            partial(_observed_model, observation, workers))
