"""The unit calibration's fit: its data and the bounded, damped Gauss–Newton in θ.

:class:`CalibrationData` holds what every step of :func:`mfdi_core.fdi.calibration.calibrate`
works with (the mean of the healthy manoeuvres, the reference noise, the candidates' J at
θ = 0); :class:`ParameterFit` is step 2 of that module's doc for one set of parameters:
Gauss–Newton / Levenberg–Marquardt on r(θ) = Σ^{-1/2} (ȳ − μ̂(θ)) within the bounds, J pooled
over the centres within one step, a last linearised step kept if a fresh χ² confirms it. It is
not the local stage's bounded Gauss–Newton (:mod:`mfdi_core.fdi.gauss_newton` says why).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.ema.params import EMAParameters
from mfdi_core.fdi.identifiability import (
    NoiseModel,
    Realisations,
    central_jacobian,
    expected,
    fisher_information,
    jacobian_noise_var,
)
from mfdi_core.fdi.parameter_model import ParameterModel, deviation_bounds
from mfdi_core.fdi.parameter_selection import Selection, crlb_correlation, select_identifiable

#: The fit's central-difference step per parameter, in its Cramér–Rao sd, within
#: [MIN_STEP, STEP] (relative).
STEP_PER_SD = 300.0
MIN_STEP = 0.002


def _per_value(sd_by_class: dict[str, float], channels: Sequence[str]) -> np.ndarray:
    return np.array([sd_by_class[c] for c in channels], float)


@dataclass
class CalibrationData:
    """What every step of :func:`calibrate` works with: the mean ȳ of the M manoeuvres, each
    value's channel, the reference noise per channel (measured, or the noise model's), the
    realisations handed out, the settings; after :meth:`select`, the candidates' J at θ = 0
    and the noise of the fit's R-run mean."""

    y: np.ndarray
    chans: list[str]
    manoeuvres: int
    base: EMAParameters
    observation: Any
    workers: int | None
    noise: NoiseModel
    sensor_sd: float
    ref_sd: dict[str, float]
    reals: Realisations
    model_runs: int
    jacobian_runs: int
    final_jacobian_runs: int
    adequacy_runs: int
    max_iter: int
    step: float
    max_corr: float
    cands: tuple[str, ...] = ()
    lo_c: np.ndarray | None = None
    hi_c: np.ndarray | None = None
    Jc: np.ndarray | None = None
    jv_c: np.ndarray | None = None
    sd_fit: np.ndarray | None = None

    def switching_model(self) -> dict[str, float]:
        """The noise model's switching sd per channel class."""
        nm = self.noise
        return {c: (nm.switching_sd if c == "current" else nm.phase_switching_sd)
                for c in set(self.chans)}

    def noise_sd(self, R: int, sw: dict[str, float]) -> np.ndarray:
        """Per-value sd of ȳ minus an R-run mean: sqrt(s_c²/M + σ_sw,c²/R)."""
        M = self.manoeuvres
        return np.sqrt(_per_value({c: self.ref_sd[c] ** 2 / M + sw[c] ** 2 / R
                                   for c in self.ref_sd}, self.chans))

    def select(self, cands: tuple[str, ...], max_rel_sd: float) -> tuple[Selection, int]:
        """Step 1: J of every candidate at θ = 0 and :func:`select_identifiable`; returns the
        selection and the HF runs spent."""
        self.cands = cands
        full = ParameterModel(self.observation, cands, self.base, workers=self.workers)
        self.lo_c, self.hi_c = deviation_bounds(self.base, cands)
        self.Jc = central_jacobian(full, np.zeros(len(cands)), self.step, self.jacobian_runs,
                                   self.reals, bounds=(self.lo_c, self.hi_c))
        span_c = np.clip(self.step, self.lo_c, self.hi_c) \
            - np.clip(-self.step, self.lo_c, self.hi_c)
        self.sd_fit = self.noise_sd(self.model_runs, self.switching_model())
        self.jv_c = jacobian_noise_var(self.chans, self.jacobian_runs, span_c, self.noise)
        sel = select_identifiable(self.Jc, self.sd_fit, cands, jacobian_noise=self.jv_c,
                                  max_rel_sd=max_rel_sd, max_corr=self.max_corr)
        return sel, full.runs


class ParameterFit:
    """Step 2 for one set of parameters: the bounded, damped Gauss–Newton of the module doc
    (not :mod:`mfdi_core.fdi.gauss_newton`'s: its docstring says why), from ``c_init``."""

    def __init__(self, data: CalibrationData, sel: Selection, names: tuple[str, ...],
                 c_init: np.ndarray) -> None:
        self.data, self.names = data, names
        idx = [data.cands.index(nm_) for nm_ in names]
        self.model = ParameterModel(data.observation, names, data.base, workers=data.workers)
        self.lo, self.hi = data.lo_c[idx], data.hi_c[idx]
        # the fit's J: a step per parameter of STEP_PER_SD Cramér–Rao sd, at most STEP (a 5 %
        # secant of a parameter known to 0.005 % spans a curved stretch of μ; the J noise of a
        # column relative to its signal is ≈ √(2n/R) σ_sw sd_i / (σ · span_i), ≈ 10 % at 300 sd)
        rel = sel.rel_sd_kept
        self.h = np.clip(STEP_PER_SD * np.array([rel.get(nm_, data.step / STEP_PER_SD)
                                                 for nm_ in names]), MIN_STEP, data.step)
        self.c = np.asarray(c_init, float)
        self.mu = expected(self.model, self.c[None], data.model_runs, data.reals)[0]
        self.chi2 = float(np.sum(((data.y - self.mu) / data.sd_fit) ** 2))
        self.path = [self.chi2]
        # J pooled over every centre within one step of the current one (runs-weighted): the
        # weak parameters' columns are noise-dominated at a few runs per side, and μ is close to
        # linear in them over a step
        self.pool: list[tuple[np.ndarray, np.ndarray, int]] = []
        self.it, self.stop = 0, "max_iter"
        self.S: np.ndarray | None = None

    def measure_j(self, runs: int) -> None:
        """A central-difference J at c from ``runs``-run means, added to the pool."""
        self.pool.append((self.c.copy(), central_jacobian(self.model, self.c, self.h, runs,
                                                          self.data.reals,
                                                          bounds=(self.lo, self.hi)),
                          int(runs)))

    def pooled(self) -> tuple[np.ndarray, int]:
        """The runs-weighted mean of the pool's J's within one step of c, and their runs."""
        near = [(Jp, r) for cp, Jp, r in self.pool if np.max(np.abs(cp - self.c) / self.h) <= 1.0]
        near = near or [(self.pool[-1][1], self.pool[-1][2])]
        R = sum(r for _, r in near)
        return sum(Jp * r for Jp, r in near) / R, R

    def damped_step(self, lam: float) -> np.ndarray:
        """Gauss–Newton / Levenberg–Marquardt normal equations with the J-noise term taken out
        of JᵀΣ⁻¹J (as in the Fisher information): a noisy J otherwise shortens every step along
        the weak directions (errors-in-variables attenuation); clipped to the bounds."""
        d_ = self.data
        J, runs = self.pooled()
        span = np.clip(self.c + self.h, self.lo, self.hi) - np.clip(self.c - self.h, self.lo,
                                                                    self.hi)
        Fc = fisher_information(J, d_.sd_fit, jacobian_noise_var(d_.chans, runs, span, d_.noise))
        g = J.T @ ((d_.y - self.mu) / d_.sd_fit ** 2)
        A = Fc + lam * np.diag(np.diag(Fc))
        try:
            d = np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            d = np.linalg.lstsq(A, g, rcond=None)[0]
        return np.clip(self.c + d, self.lo, self.hi) - self.c

    def iterate(self) -> None:
        """From θ = c_init: a step whose measured χ² falls (λ = 0, 0.1, 1, 10), a fresh J at
        each new centre (more runs after a failed step), until every |Δ_i| is below its sd,
        no step helps even with a J of twice the final runs, or ``max_iter``."""
        d_ = self.data
        self.measure_j(d_.jacobian_runs)
        while self.it < d_.max_iter:
            self.it += 1
            s_theta, _ = crlb_correlation(fisher_information(self.pooled()[0], d_.sd_fit))
            delta = self.damped_step(0.0)
            if np.all(np.abs(delta) <= s_theta):
                self.stop = "converged"
                return
            accepted = False
            for lam in (0.0, 0.1, 1.0, 10.0):
                trial = np.clip(self.c + (delta if lam == 0.0 else self.damped_step(lam)),
                                self.lo, self.hi)
                mu_t = expected(self.model, trial[None], d_.model_runs, d_.reals)[0]
                chi2_t = float(np.sum(((d_.y - mu_t) / d_.sd_fit) ** 2))
                if chi2_t < self.chi2:
                    self.c, self.mu, self.chi2 = trial, mu_t, chi2_t
                    self.path.append(self.chi2)
                    accepted = True
                    break
            if not accepted and self.pooled()[1] >= 2 * d_.final_jacobian_runs:
                self.stop = "stalled"
                return
            if self.it < d_.max_iter:  # a fresh J here (more runs if the last step failed)
                self.measure_j(d_.jacobian_runs if accepted else d_.final_jacobian_runs)

    def confirm(self) -> None:
        """The linearised estimate from the last centre with a well-measured J, kept if a
        fresh χ² (``adequacy_runs`` runs, both points) confirms it; ``S`` the replicate runs
        at the estimate (3.–4.: adequacy, sensor noise, covariance)."""
        d_, R = self.data, self.data.adequacy_runs
        self.measure_j(d_.final_jacobian_runs)
        S = np.asarray(self.model(np.repeat(self.c[None], R, axis=0), d_.reals.take(R)), float)
        last = np.clip(self.c + self.damped_step(0.0), self.lo, self.hi)
        if np.any(last != self.c):
            S_l = np.asarray(self.model(np.repeat(last[None], R, axis=0), d_.reals.take(R)),
                             float)
            sd_l = d_.noise_sd(R, d_.switching_model())
            if np.sum(((d_.y - S_l.mean(0)) / sd_l) ** 2) \
                    < np.sum(((d_.y - S.mean(0)) / sd_l) ** 2):
                self.c, S = last, S_l
                self.path.append(float(np.sum(((d_.y - S.mean(0)) / d_.sd_fit) ** 2)))
        self.S = S
