"""The local stage of a diagnosis: from the global stage's basin to the point, with a covariance.

The global stage (EGO / MFEI / NM-MFEI on δ) finds the basin; this stage finds the point. It
orchestrates the steps, each in its own module:

- the bounded Gauss–Newton fit on the whitened residual vector, its trust-region iterations
  and its polish (:mod:`mfdi_core.fdi.gauss_newton`, :func:`local_fit`);
- the covariance of the estimate (Laplace with a model-error inflation, or measured from
  replicate runs) and the adequacy of the fit, χ² against the noise measured at the estimate
  (:mod:`mfdi_core.fdi.fit_covariance`);
- the HF-run budget of one run and what the answer keeps back of it
  (:mod:`mfdi_core.fdi.run_budget`);
- the stage itself (:class:`LocalStage`): screened starts, coarse fits, fine fits, a χ² rule,
  the answer's polish, replicate runs and absent-fault check.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.fdi.correlated_noise import ManoeuvreWhitener, SampleWhitener
from mfdi_core.fdi.design import design_size
from mfdi_core.fdi.fit_coordinates import (
    PHASE,
    covariance_to_fault,
    model_in_fit_coordinates,
    permuted_starts,
    to_fault,
    to_fit,
)
from mfdi_core.fdi.fit_covariance import (  # noqa: F401 - measured_covariance re-exported
    discrepancy_covariance,
    laplace_covariance,
    measured_adequacy,
    measured_covariance,
    model_error_inflation,
    reference_noise,
    residual_whitener,
    solver_covariance,
)
from mfdi_core.fdi.gauss_newton import LocalFit, local_fit
from mfdi_core.fdi.identifiability import (
    NoiseModel,
    RealisationModel,
    Realisations,
    expected,
    value_channels,
)
from mfdi_core.fdi.noise_profile import NoiseProfile
from mfdi_core.fdi.run_budget import RunBudget

__all__ = ["LocalFit", "LocalStage", "local_fit", "permuted_starts"]


@dataclass
class LocalStage:
    """The local stage of a diagnosis: screened starts, coarse fits, fine fits, a χ² rule.

    ``model`` is an HF :data:`RealisationModel` on the ``observation`` the stage compares (a
    map, or a :class:`~mfdi_core.compression.channels.FullSignal`); ``noise`` the
    :class:`~mfdi_core.fdi.identifiability.NoiseModel` of the reference (its
    ``model_realisations`` is set to ``model_runs``). [A, measured on the EMA]

    1. Screen: every start (the global estimate and its short-circuit permutations) by χ² of
       one ``model_runs`` mean.
    2. Coarse fits (:meth:`_coarse_stage`) from the ``coarse_fits`` best: ``coarse_iter``
       Gauss–Newton iterations with a cheap J (one run per side at ``coarse_step``). They pin
       friction and backlash; if the best is above ``accept_ratio``, ``screen_points``
       scaled-LHS short-circuit/eccentricity candidates with its friction and backlash are
       screened by one run each, and coarse fits run from the best of those too. The coarse
       stage spends at most ``coarse_share`` of ``max_evals``.
    3. Fine fits (:meth:`_fine_fits`, :func:`local_fit`, pooled realisation-averaged J) from
       the coarse results in order of χ², until one has χ²/ν ≤ ``accept_ratio`` against the
       noise measured at its estimate (:meth:`adequacy_at`, ``adequacy_runs`` HF runs),
       ``max_fits`` fits, or ``max_evals`` HF runs.

    The answer is the fine fit of least χ²/ν. A candidate whose residual the test rejects is not
    the answer (``docs/identifiability.md`` §5: search on or restart); if none passes, the
    result says so through its adequacy. The answer's closing steps (:meth:`_close`): its
    polish, the replicate runs at it and the absent-fault check, with runs kept back for them
    (:class:`~mfdi_core.fdi.run_budget.RunBudget`).

    With ``profile_runs`` > 0 and a full-signal observation, the fine fits, the adequacy and the
    absent-fault check weigh the residual by the switching noise measured along the manoeuvre
    (:class:`~mfdi_core.fdi.noise_profile.NoiseProfile`: per-sample channel covariance from
    ``profile_runs`` HF runs at the coarse estimate, generalised least squares); else by the
    noise model's one σ per channel.

    With ``covariance_from_runs`` (default) the answer's covariance is measured from
    ``final_runs`` replicate HF runs at it (:func:`measured_covariance`, the same runs give its
    adequacy): the switching noise along the fault signatures is several times the model's.

    With ``cartesian_eccentricity`` (default) every fit iterates in the coordinates of
    :mod:`mfdi_core.fdi.fit_coordinates` (eccentricity as (k6 cos 2πk7, k6 sin 2πk7)) and its
    estimate and covariance are returned in fault coordinates.
    """

    model: RealisationModel
    observation: object
    noise: NoiseModel
    model_runs: int = 2
    jacobian_runs: int = 3
    final_jacobian_runs: int = 6
    step: float = 0.05
    polish_iter: int = 2
    polish_step: float = 0.01
    max_iter: int = 8
    max_fits: int = 2
    coarse_fits: int = 3
    coarse_step: float = 0.08
    coarse_iter: int = 4
    coarse_share: float = 0.5
    max_evals: int = 800
    accept_ratio: float = 1.1
    adequacy_runs: int = 6
    boundary_runs: int = 4
    screen_points: int = 48
    first_realisation: int = 1_000
    cartesian_eccentricity: bool = True
    profile_runs: int = 8
    profile_window: int = 50
    covariance_from_runs: bool = True
    final_runs: int = 24
    zero_point: object = None  #: :class:`~mfdi_core.fdi.zero_point.FaultZeroPoint` or None
    #: :class:`~mfdi_core.fdi.calibration_uncertainty.CalibrationShare` or None: the unit
    #: calibration's uncertainty in the answer's covariance (with ``covariance_from_runs``)
    calibration: object = None

    def sd(self) -> np.ndarray:
        """Per-value noise sd of reference minus a ``model_runs`` mean."""
        from dataclasses import replace

        noise = replace(self.noise, model_realisations=self.model_runs)
        return noise.value_sd(value_channels(self.observation))

    def switching_var(self) -> np.ndarray | None:
        """σ_sw² of every value (for the J-noise correction of the covariance)."""
        sw = getattr(self.noise, "switching_sd", None)
        if sw is None:
            return None
        return np.array([sw ** 2 if ch == "current" else self.noise.phase_switching_sd ** 2
                         for ch in value_channels(self.observation)])

    def run(self, reference: np.ndarray, candidates: list[np.ndarray], seed: int = 0
            ) -> tuple[LocalFit, list[LocalFit], int]:
        """Fits from the candidates (each expanded by :func:`permuted_starts`).

        Returns (best fit, every fit, HF runs spent).
        """
        y = np.asarray(reference, float).ravel()
        sd = self.sd()
        reals = Realisations(self.first_realisation + 1_000_000 * int(seed))
        budget = RunBudget(int(self.max_evals))
        order = self._ordered_starts(y, sd, candidates, reals, budget)
        # coarse fits (cheap J: one run per side, long step) decide the basin ...
        queue = self._coarse_stage(y, sd, order, reals, seed, budget)
        fine = _Residual(self.model, y, sd, self.switching_var(), None)  # in fault coordinates
        if self.profile_runs > 1 and self._profiled():
            fine, used = self._profile_residual(y, to_fault(queue[0])
                                                if self.cartesian_eccentricity else queue[0],
                                                reals)
            budget.spend(used)
        # ... fine fits (pooled, realisation-averaged J) find the point, with a χ² stop rule;
        # the runs of the answer's polish, adequacy and absent-fault check are kept back:
        # every answer is polished and says how well it explains the data and which faults
        # it cannot tell from absent
        budget.keep_back(self._polish_runs(), self._final_runs(),
                         N_FAULTS * max(int(self.boundary_runs), 0), self._fine_fit_runs(),
                         int(self.adequacy_runs) if self.adequacy_runs > 1 else 0)
        fits = self._fine_fits(y, fine, queue, reals, budget)
        best = self._close(y, fine, fits, reals, budget)
        return best, fits, budget.spent

    def _ordered_starts(self, y: np.ndarray, sd: np.ndarray, candidates: list[np.ndarray],
                        reals: Realisations, budget: RunBudget) -> list[np.ndarray]:
        """Every candidate's short-circuit permutations (fit coordinates), ordered by χ² of
        one ``model_runs`` mean each."""
        starts: list[np.ndarray] = []
        for c in candidates:
            for p in permuted_starts(self._to_fit(np.clip(c, 0.0, 1.0))):
                if not any(np.allclose(p, q) for q in starts):
                    starts.append(p)
        mu = expected(self._fit_model(), np.array(starts), self.model_runs, reals)
        budget.spend(len(starts) * self.model_runs)
        chi2 = np.sum(((y - mu) / sd) ** 2, axis=1)
        chi2 = np.where(np.isfinite(chi2), chi2, np.inf)
        return [starts[i] for i in np.argsort(chi2)]

    def _coarse_stage(self, y: np.ndarray, sd: np.ndarray, order: list[np.ndarray],
                      reals: Realisations, seed: int, budget: RunBudget) -> list[np.ndarray]:
        """Coarse fits from the ``coarse_fits`` best starts and, when the best is above
        ``accept_ratio``, from screened LHS candidates, within ``coarse_share`` of the total;
        returns the fine fits' starts in order of χ² (the starts themselves without any)."""
        model = self._fit_model()
        coarse_budget = int(self.coarse_share * budget.total) - budget.spent
        coarse, used = self._coarse(model, y, sd, order[: self.coarse_fits], reals,
                                    coarse_budget)
        budget.spend(used)
        coarse_budget -= used
        if self.screen_points > 0 and coarse and coarse_budget > self.screen_points + 20:
            lead = min(coarse, key=lambda f: f.chi2)
            if lead.chi2_ratio > self.accept_ratio:
                cand, used = self._screen(y, sd, lead.k, seed, reals)
                budget.spend(used)
                more, used = self._coarse(model, y, sd, cand, reals,
                                          coarse_budget - self.screen_points)
                budget.spend(used)
                coarse += more
        return [f.k for f in sorted(coarse, key=lambda f: f.chi2)] or order

    def _fine_fit_runs(self) -> int:
        """The fewest runs a fine fit needs: one final J and one mean."""
        return design_size(2 * N_FAULTS * self.final_jacobian_runs) + self.model_runs

    def _fine_fits(self, y: np.ndarray, fine: _Residual, queue: list[np.ndarray],
                   reals: Realisations, budget: RunBudget) -> list[LocalFit]:
        """Fine fits from the queue until one has χ²/ν ≤ ``accept_ratio`` (against the noise
        measured at its estimate), ``max_fits`` fits, or the runs the budget leaves them."""
        fits: list[LocalFit] = []
        fine_model = self._in_fit_coordinates(fine.model)
        while queue and len(fits) < self.max_fits:
            left = budget.for_fits()
            if left < self._fine_fit_runs():
                break
            fit = local_fit(fine_model, fine.y, fine.sd, queue.pop(0), reals=reals,
                            model_runs=self.model_runs, jacobian_runs=self.jacobian_runs,
                            final_jacobian_runs=self.final_jacobian_runs, step=self.step,
                            max_iter=self.max_iter, max_evals=left,
                            switching_var=fine.switching_var)
            self._to_fault_coordinates(fit)
            budget.spend(fit.evaluations)
            fits.append(fit)
            if self.adequacy_runs > 1 and budget.affords(self.adequacy_runs) \
                    and np.all(np.isfinite(fit.k)):
                fit.adequacy = self.adequacy_at(y, fit.k, reals, fine.profile)
                budget.spend(self.adequacy_runs)
            if _ratio(fit) <= self.accept_ratio:
                break
        if not fits:
            raise ValueError("local stage: max_evals too small for a fit "
                             f"(max_evals={self.max_evals}; a fine fit needs at least "
                             f"{2 * N_FAULTS * self.final_jacobian_runs + self.model_runs} HF "
                             "runs after the coarse stage's share)")
        return fits

    def _close(self, y: np.ndarray, fine: _Residual, fits: list[LocalFit],
               reals: Realisations, budget: RunBudget) -> LocalFit:
        """The answer, the fit of least χ²/ν: polished, its adequacy and covariance from
        replicate runs at it, its absent-fault check, as the budget allows."""
        best = min(fits, key=_ratio)
        if budget.polish and np.all(np.isfinite(best.k)):
            polished = self._polish(fine, best, reals, budget.for_polish())
            if polished is not best:
                budget.spend(polished.evaluations)
                fits[next(i for i, f in enumerate(fits) if f is best)] = polished
                best = polished
        final = None
        if budget.final > 1 and budget.affords(budget.final) and np.all(np.isfinite(best.k)):
            final = self._runs_at(best.k, reals, budget.final)  # replicates at the answer
            best.adequacy = self.adequacy_at(y, best.k, reals, fine.profile, final)
            budget.spend(budget.final)
        if best.adequacy and np.isfinite(best.adequacy["chi2"]):
            inflation = model_error_inflation(best.adequacy["chi2"], best.dof)
            # a 7 × 7 covariance from fewer than 2·7 replicates would be rank-poor: Laplace then
            if final is not None and len(final) > 2 * N_FAULTS and self.covariance_from_runs \
                    and best.jacobian is not None:
                best.cov = self._covariance_from_runs(best, final, fine, inflation, reals)
            else:  # the Laplace covariance's inflation from the χ² measured at k̂
                best.cov = best.cov * inflation / model_error_inflation(best.chi2, best.dof)
            best.k_std = np.sqrt(np.maximum(np.diag(best.cov), 0.0))
        if self.boundary_runs > 0:
            budget.spend(self._boundary_check(fine, best, reals, budget.left))
        return best

    def _final_runs(self) -> int:
        """Replicate runs at the answer: its adequacy and, with ``covariance_from_runs``, its
        covariance (``final_runs``; ``adequacy_runs`` without)."""
        if self.adequacy_runs <= 1:
            return 0
        return max(int(self.final_runs), int(self.adequacy_runs)) if self.covariance_from_runs \
            else int(self.adequacy_runs)

    def _runs_at(self, k: np.ndarray, reals: Realisations, R: int) -> np.ndarray:
        """R HF runs at k (fault coordinates), fresh realisations, as the stage observes."""
        return np.asarray(self.model(np.repeat(np.asarray(k, float)[None], R, axis=0),
                                     reals.take(R)), float)

    def _covariance_from_runs(self, fit: LocalFit, runs: np.ndarray, fine: _Residual,
                              inflation: float, reals: Realisations) -> np.ndarray:
        """:func:`measured_covariance` of the answer from the replicate ``runs`` at it (in the
        fine residual's whitening and the fit's coordinates, then fault coordinates) plus what
        the unit's model discrepancy passes on (:func:`discrepancy_covariance`, zero without
        one), times the model-error ``inflation``, plus what the measured J passes on
        (:func:`solver_covariance`) and the unit calibration's uncertainty (``calibration``)."""
        share, draws = reference_noise(self.noise, self.model_runs, runs.shape[1])
        dev = runs - runs.mean(axis=0)
        if fine.profile is not None and fine.whitener is not None:
            dev = fine.whitener.apply(dev)
            draws = None if draws is None else fine.whitener.apply(draws)
        J, jv = fit.jacobian, fit.jacobian_noise_var
        disc = discrepancy_covariance(J, fine.sd, jv, self.noise, fine.whitener,
                                      value_channels(self.observation))
        cov = (measured_covariance(J, fine.sd, jv, (dev, len(runs) - 1), share, draws)
               + disc) * inflation
        cov = cov + solver_covariance(laplace_covariance(J, fine.sd, 0.0, fit.dof, jv),
                                      fine.sd, jv)
        if self.calibration is not None:
            white = fine.whitener.apply if fine.whitener is not None else np.asarray
            Jt = self.calibration.sensitivity(fit.k, reals.take(self.calibration.runs), white)
            cov = cov + self.calibration.covariance(J, fine.sd, jv, Jt, fine.switching_var)
        return covariance_to_fault(self._to_fit(fit.k), cov) if self.cartesian_eccentricity \
            else cov

    def _polish_runs(self) -> int:
        """HF runs of :meth:`_polish`: a mean at the start, ``polish_iter`` design-run J's and
        means, the confirming mean."""
        if self.polish_iter <= 0 or self.final_jacobian_runs <= 0:
            return 0
        return 2 * self.model_runs + int(self.polish_iter) * (
            design_size(2 * N_FAULTS * self.final_jacobian_runs) + self.model_runs)

    def _polish(self, fine: _Residual, fit: LocalFit, reals: Realisations, budget: int
                ) -> LocalFit:
        """``polish_iter`` plain Gauss–Newton steps from the chosen fit (:func:`local_fit` with
        ``max_iter = 0``; its J at ``polish_step``, regressed on every polish run), in fault
        coordinates, with the fit's history; the fit itself when the runs are not there.

        The iterations stop on χ² comparisons whose noise (≈ 2√(n/R)) exceeds the decrease
        within a few sd of the minimum; measured on the campaign, unpolished fits end 5–13 sd
        from the truth in the short circuits at a χ² at the noise level.
        """
        if budget < self._polish_runs():
            return fit
        pol = local_fit(self._in_fit_coordinates(fine.model), fine.y, fine.sd,
                        self._to_fit(fit.k), reals=reals, model_runs=self.model_runs,
                        final_jacobian_runs=self.final_jacobian_runs, step=self.step,
                        max_iter=0, max_evals=budget, switching_var=fine.switching_var,
                        polish_iter=self.polish_iter, polish_step=self.polish_step)
        self._to_fault_coordinates(pol)
        if not np.all(np.isfinite(pol.k)):
            return fit
        pol.stop_reason, pol.iterations = fit.stop_reason, fit.iterations
        pol.start, pol.path = fit.start, fit.path + pol.path[1:]
        return pol

    def _profiled(self) -> bool:
        """A channel-major full signal (the layout :class:`NoiseProfile` reads)."""
        return hasattr(self.observation, "channels") and hasattr(self.observation, "n_samples")

    def _profile_residual(self, y: np.ndarray, k: np.ndarray, reals: Realisations
                          ) -> tuple[_Residual, int]:
        """The whitened residual of the fine stage: profile measured at k (fault coordinates)
        by ``profile_runs`` runs, whitener for a ``model_runs`` mean (:func:`residual_whitener`,
        factored once here); returns it and the runs spent."""
        R = int(self.profile_runs)
        S = np.asarray(self.model(np.repeat(np.asarray(k, float)[None], R, axis=0),
                                  reals.take(R)), float)
        profile = NoiseProfile.measure(S, len(self.observation.channels), self.profile_window)
        W = residual_whitener(profile, self.noise, self.model_runs)

        def whitened(K: np.ndarray, realisations: np.ndarray) -> np.ndarray:
            return W.apply(self.model(K, realisations))

        return _Residual(whitened, W.apply(y), np.ones(y.size), W.switching_var(), profile,
                         W), R

    def _fit_model(self) -> RealisationModel:
        """The model as the fits see it (in fit coordinates, or k itself)."""
        return self._in_fit_coordinates(self.model)

    def _in_fit_coordinates(self, model: RealisationModel) -> RealisationModel:
        return model_in_fit_coordinates(model) if self.cartesian_eccentricity else model

    def _to_fit(self, k: np.ndarray) -> np.ndarray:
        return to_fit(k) if self.cartesian_eccentricity else np.asarray(k, float)

    def _to_fault_coordinates(self, fit: LocalFit) -> None:
        """k̂, its covariance (delta method), start and path of a fit made in fit coordinates."""
        if not self.cartesian_eccentricity:
            return
        u = np.asarray(fit.k, float)
        fit.k = to_fault(u)
        fit.cov = covariance_to_fault(u, fit.cov)
        fit.k_std = np.sqrt(np.maximum(np.diag(fit.cov), 0.0))
        fit.start = to_fault(fit.start)
        fit.path = to_fault(np.asarray(fit.path, float)).tolist() if fit.path else fit.path

    def _boundary_check(self, fine: _Residual, fit: LocalFit, reals: Realisations,
                        budget: int | None = None) -> int:
        """Which faults the data cannot tell from absent: the Laplace interval of a fault
        near 0 is not to be trusted where J vanishes at the bound (a one-sided, non-Gaussian
        likelihood). For each fault whose 95 % lower bound is above 0, χ² at k̂ with k_i = 0
        (the other components as they are) is compared with χ² at k̂, both means of
        ``boundary_runs`` fresh runs; the absent hypothesis stands if

            χ²(k_i = 0) − χ²(k̂) < 3.84 + E + 2√2·σ_Δ      (E: module doc),
            σ_Δ² = 4 Σ_j r_j² σ_sw,j² / (R σ_j⁴)     (the runs' own noise in the difference)

        and then the fault's lower bound is 0. Returns the HF runs spent (none, and no check,
        when they exceed ``budget``).
        """
        R = int(self.boundary_runs)
        lo = fit.k - 1.959963984540054 * fit.k_std
        # k7 = 0 is a phase, not an absent fault: only the amplitudes k1–k6 are tested
        todo = [i for i in range(N_FAULTS)
                if i != PHASE and np.isfinite(lo[i]) and lo[i] > 0.0]
        if not todo or (budget is not None and (len(todo) + 1) * R > budget):
            return 0
        pts = [fit.k.copy()]
        for i in todo:
            p = fit.k.copy()
            p[i] = 0.0
            pts.append(p)
        y, sd = fine.y, fine.sd
        mu = expected(fine.model, np.array(pts), R, reals)
        chi2 = np.sum(((y - mu) / sd) ** 2, axis=1)
        sw = fine.switching_var
        sw = np.full(y.size, float(np.mean(sd ** 2)) / 2) if sw is None else sw
        r = y - mu[0]
        sigma = 2.0 * np.sqrt(np.sum(r ** 2 * sw / R / sd ** 4))
        limit = 3.84 * model_error_inflation(chi2[0], y.size - N_FAULTS) \
            + 2.0 * np.sqrt(2.0) * sigma
        fit.zero_compatible = [i for i, c in zip(todo, chi2[1:], strict=True)
                               if not c - chi2[0] >= limit]
        return len(pts) * R

    def adequacy_at(self, y: np.ndarray, k: np.ndarray, reals: Realisations,
                    profile: NoiseProfile | None = None, runs: np.ndarray | None = None
                    ) -> dict:
        """χ² at k against the noise measured there by ``adequacy_runs`` fresh HF runs, or by
        the replicate ``runs`` at k already made (:func:`measured_adequacy`; with a
        ``profile``, the switching noise along the manoeuvre, channels correlated)."""
        S = self._runs_at(k, reals, int(self.adequacy_runs)) if runs is None \
            else np.asarray(runs, float)
        return measured_adequacy(y, S, value_channels(self.observation), self.noise, profile)

    def _coarse(self, model: RealisationModel, y: np.ndarray, sd: np.ndarray,
                starts: list[np.ndarray], reals: Realisations, budget: int
                ) -> tuple[list[LocalFit], int]:
        """Cheap fits from each start (J from one run per side at a long step, no final J),
        within ``budget`` HF runs; returns the fits and the runs spent."""
        out: list[LocalFit] = []
        used = 0
        for k in starts:
            each = min(self.coarse_iter * (2 * N_FAULTS + 4), budget - used)
            if each < 2 * N_FAULTS + 4:
                break
            fit = local_fit(model, y, sd, k, reals=reals, model_runs=1,
                            jacobian_runs=1, final_jacobian_runs=0, step=self.coarse_step,
                            max_iter=self.coarse_iter, max_evals=each, tol=2.0,
                            pool_radius=0.0)
            used += fit.evaluations
            if np.isfinite(fit.chi2):
                out.append(fit)
        return out, used

    def _screen(self, y: np.ndarray, sd: np.ndarray, k: np.ndarray, seed: int,
                reals: Realisations) -> tuple[list[np.ndarray], int]:
        """Restart candidates: k's friction and backlash, LHS short circuits and eccentricity,
        ordered by χ² of one run each (the best ``max_fits`` kept)."""
        from mfdi_core.sampling import scaled_lhs

        pts = scaled_lhs(self.screen_points, seed=10_007 + int(seed))
        pts[:, :2] = np.clip(k[:2], 0.0, 1.0)
        S = np.asarray(self.model(pts, reals.take(len(pts))), float)
        chi2 = np.sum(((y - S) / sd) ** 2, axis=1)
        chi2 = np.where(np.isfinite(chi2), chi2, np.inf)
        return [self._to_fit(pts[i]) for i in np.argsort(chi2)[: self.coarse_fits]], len(pts)


@dataclass
class _Residual:
    """What a fine fit sees: the model (in fault coordinates) and the reference, whitened or
    not, per-value sd, one run's switching variance per value, and the noise profile when there
    is one."""

    model: RealisationModel
    y: np.ndarray
    sd: np.ndarray
    switching_var: np.ndarray | None
    profile: NoiseProfile | None
    whitener: SampleWhitener | ManoeuvreWhitener | None = None


def _ratio(fit: LocalFit) -> float:
    """The fit's χ²/ν: against the measured noise when known, else the noise model."""
    r = fit.adequacy["chi2_ratio"] if fit.adequacy else fit.chi2_ratio
    return float(r) if np.isfinite(r) else np.inf
