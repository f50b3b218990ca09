"""Bounded Gauss–Newton on the whitened residual vector of a realisation-averaged model.

The local fit (:func:`mfdi_core.fdi.local_stage.local_fit`) works on the residual of every
observed value,

    r(k) = Σ^{-1/2} (y − μ̂(k)),     μ̂(k) = mean of R HF runs at k (independent realisations),

with the Jacobian J of the *expected* signal: a single HF run is μ plus a switching realisation
that changes with any change of k (``docs/identifiability.md`` §1), so J is regressed on runs
of a folded-over two-level design around the centre
(:func:`mfdi_core.fdi.design.regression_jacobian`: every run informs every column, 3.5× less
variance than central differences of the same runs). Each iteration solves the bounded,
box-trust-region Gauss–Newton subproblem (Nocedal & Wright, *Numerical Optimization*, 2006,
§10.3 and §4; bounds by ``scipy.optimize.lsq_linear``), with J regressed on every design run
drawn within ``pool_radius`` of the centre and the normal matrix corrected for J's noise
(:func:`bounded_step`; the problem is ill-conditioned, so J noise would stall and shorten the
steps along its valleys)

    Δ = argmin_{c+Δ ∈ [0,1]^7, |Δ|∞ ≤ ρ} || Σ^{-1/2} (y − μ̂(c) − J Δ) ||²,

accepts c + Δ (or c + 2Δ, when J over-predicts the change along a curved valley) when the
measured χ² = ||r||² falls (else ρ ← ρ/4) (:meth:`GaussNewton.iterate`). When no step is left
(every component below ``tol`` times its standard deviation, the scale of the Cramér–Rao
bound, or no descent), it stops if χ² is at the noise level, else refreshes J once at half the
step. Plain steps with a J of a shorter step may follow (:meth:`GaussNewton.polish`). The
estimate is the linearised solution k̂ = c + Δ at the last centre, kept only if a fresh χ²
there confirms it (:meth:`GaussNewton.finish`), with the covariance of
:mod:`mfdi_core.fdi.fit_covariance`.

The unit calibration (:mod:`mfdi_core.fdi.calibration`) has its own bounded Gauss–Newton, not
this one, because the differences are not parameters of one iteration: it fits 2–8 relative
parameter deviations θ (not the 7 fault coordinates in [0, 1]) with a central-difference J
pooled over centres within one step of a per-parameter width (not a fold-over design
regression over a radius), damps a failed step by Levenberg–Marquardt (λ = 0.1, 1, 10 on the
diagonal, the box clipped afterwards) instead of shrinking a box trust region, has no doubled
step and no polish, and confirms its last step with ``adequacy_runs`` replicate runs whose
scatter also measures the unit's noise. Running either through the other's rule would change
its estimates.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.fdi.design import DesignRuns, design_runs, design_size, regression_jacobian
from mfdi_core.fdi.fit_covariance import laplace_covariance, solver_covariance
from mfdi_core.fdi.identifiability import (
    RealisationModel,
    Realisations,
    expected,
    fisher_information,
)


def bounded_step(J: np.ndarray, r: np.ndarray, sd: np.ndarray, c: np.ndarray, rho: float,
                 jacobian_noise_var: np.ndarray | None = None) -> np.ndarray:
    """The bounded Gauss–Newton step argmin ½ΔᵀFΔ − bᵀΔ, c + Δ ∈ [0, 1]^d, |Δ|∞ ≤ ρ, with
    b = Jᵀ Σ^{-1/2} r and F = JᵀΣ⁻¹J.

    With the noise variance of a measured J, F is the corrected normal matrix of
    :func:`fisher_information` (JᵀΣ⁻¹J less E[NᵀΣ⁻¹N]): the plain one is inflated by J's noise
    in the weak directions, which shrinks the step there (errors-in-variables attenuation,
    Fuller 1987, §1.1.1; measured on the EMA: a short-circuit error of 9 sd fell only to 4.7
    in one step). Solved as the bounded least-squares problem ||LᵀΔ − L⁻¹b||², F = LLᵀ.
    """
    lo = np.maximum(-c, -rho)
    hi = np.minimum(1.0 - c, rho)
    W = J / sd[:, None]
    if jacobian_noise_var is None:
        A, rhs = W, r
    else:
        F = fisher_information(J, sd, jacobian_noise_var)
        L = np.linalg.cholesky(F + 1e-12 * np.trace(F) * np.eye(len(F)))
        A, rhs = L.T, np.linalg.solve(L, W.T @ r)
    sol = optimize.lsq_linear(A, rhs, bounds=(lo, hi + 1e-15), method="bvls")
    return np.asarray(sol.x, float)


def design_noise_var(switching_var: np.ndarray | None, g: np.ndarray | None
                     ) -> np.ndarray | None:
    """Per-value noise variance of a regressed J's columns, σ_sw,j² g_i (None when either is
    unknown; :func:`mfdi_core.fdi.design.regression_jacobian` gives g)."""
    if switching_var is None or g is None:
        return None
    return np.asarray(switching_var, float)[:, None] * g[None, :]


def _sd_of(cov: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


class GaussNewton:
    """The state of one bounded Gauss–Newton fit (module doc): centre c, its R-run mean μ̂ and
    χ², the J runs drawn so far, the HF runs spent against ``max_evals``, the accepted path."""

    def __init__(self, model: RealisationModel, y: np.ndarray, sd: np.ndarray,
                 start: np.ndarray, reals: Realisations, model_runs: int, max_evals: int,
                 switching_var: np.ndarray | None = None) -> None:
        self.model, self.y, self.sd, self.reals = model, y, sd, reals
        self.model_runs, self.max_evals = model_runs, max_evals
        self.switching_var = switching_var
        self.dof = y.size - N_FAULTS
        self.evals = 0
        self.iterations = 0
        self.c = np.clip(np.asarray(start, float), 0.0, 1.0)
        self.mu = self.mean_at(self.c)
        self.chi2 = self.chi2_of(self.mu)
        self.path = [self.c.tolist()]
        self.J: np.ndarray | None = None
        self.pool: DesignRuns | None = None  # every J run of the iterations
        self.last: DesignRuns | None = None  # the latest batch
        self.polish_runs: DesignRuns | None = None  # every J run of the polish

    def affords(self, runs: int) -> bool:
        """Whether ``runs`` more HF runs stay within ``max_evals``."""
        return self.evals + runs <= self.max_evals

    def mean_at(self, k: np.ndarray) -> np.ndarray:
        """μ̂(k), a ``model_runs``-run mean in fresh realisations."""
        self.evals += self.model_runs
        return expected(self.model, k[None], self.model_runs, self.reals)[0]

    def chi2_of(self, m: np.ndarray) -> float:
        """||Σ^{-1/2}(y − m)||², ∞ for a failed run."""
        return float(np.sum(((self.y - m) / self.sd) ** 2)) if np.all(np.isfinite(m)) \
            else np.inf

    def measure(self, k: np.ndarray, R: int, h: float) -> DesignRuns:
        """J's runs at k: 2·7·R of them (a central difference's cost), fold-over design."""
        runs = design_runs(self.model, k, h, 2 * N_FAULTS * R, self.reals)
        self.evals += len(runs.K)
        return runs

    def pooled(self, k: np.ndarray, pool_radius: float) -> tuple[np.ndarray, np.ndarray]:
        """J at k (and its variance factors) from every run drawn within pool_radius of k;
        the latest batch alone when the centre moved on."""
        near = np.max(np.abs(self.pool.centre - k), axis=1) <= pool_radius + 1e-12
        if near.sum() > N_FAULTS + 1:
            return regression_jacobian(self.pool, k, pool_radius)
        return regression_jacobian(self.last, k)

    def _add(self, batch: DesignRuns) -> None:
        self.last = batch
        self.pool = batch if self.pool is None else self.pool + batch

    def iterate(self, *, jacobian_runs: int, step: float, radius: float, max_iter: int,
                tol: float, pool_radius: float, reserve: int) -> str:
        """The trust-region iterations (module doc), ``reserve`` runs kept back for what
        follows; returns why they stopped."""
        stop = "max_iter" if max_iter > 0 else "covariance_only"
        noise_level = 1.0 + 4.0 * np.sqrt(2.0 / max(self.dof, 1))
        rho, h, refreshed = float(radius), float(step), False
        while self.iterations < max_iter:
            if not self.affords(design_size(2 * N_FAULTS * jacobian_runs) + self.model_runs
                                + reserve):
                return "budget"
            batch = self.measure(self.c, jacobian_runs, h)
            if not np.all(np.isfinite(batch.S)):
                return "failed_runs"
            self._add(batch)
            self.J, g = self.pooled(self.c, pool_radius)
            jv = design_noise_var(self.switching_var, g)
            self.iterations += 1
            k_sd = np.sqrt(np.maximum(np.diag(laplace_covariance(self.J, self.sd, 0.0,
                                                                 self.dof, jv)), 1e-12))
            accepted, rho = self._trust_region(jv, k_sd, rho, tol)
            if accepted:
                continue
            if self.chi2 / max(self.dof, 1) <= noise_level:
                return "converged"
            if refreshed:
                return "stalled"
            # stalled above the noise level: a local J of half the step, fresh pool
            refreshed, h, self.pool = True, 0.5 * step, None
            rho = max(rho, 4.0 * float(np.max(k_sd)))
        return stop

    def _trust_region(self, jv: np.ndarray | None, k_sd: np.ndarray, rho: float, tol: float
                      ) -> tuple[bool, float]:
        """Steps from c within |Δ|∞ ≤ ρ until χ² falls (ρ/4 after each failure); returns
        whether one was accepted and the new ρ."""
        while True:
            delta = bounded_step(self.J, (self.y - self.mu) / self.sd, self.sd, self.c, rho, jv)
            if np.all(np.abs(delta) <= tol * k_sd):
                return False, rho
            trial = np.clip(self.c + delta, 0.0, 1.0)
            mu_t = self.mean_at(trial)
            chi2_t = self.chi2_of(mu_t)
            if chi2_t < self.chi2:
                # J over-predicts the change along curved valleys: try the doubled step
                far = np.clip(self.c + 2.0 * delta, 0.0, 1.0)
                if self.affords(self.model_runs) and not np.allclose(far, trial):
                    mu_f = self.mean_at(far)
                    chi2_f = self.chi2_of(mu_f)
                    if chi2_f < chi2_t:
                        trial, mu_t, chi2_t = far, mu_f, chi2_f
                grow = np.max(np.abs(trial - self.c)) >= 0.99 * rho
                self.c, self.mu, self.chi2 = trial, mu_t, chi2_t
                self.path.append(self.c.tolist())
                return True, (min(2.0 * rho, 0.5) if grow else rho)
            rho /= 4.0
            if rho < 0.5 * float(np.min(k_sd)) or not self.affords(self.model_runs):
                return False, rho

    def polish(self, steps: int, jacobian_runs: int, step: float) -> None:
        """``steps`` plain Gauss–Newton steps with a J of the shorter ``step``, regressed on
        every polish run (no χ² comparison: near the minimum its noise exceeds the decrease);
        undone when χ² rose beyond 4√(2ν) (not near a minimum)."""
        before = (self.c, self.mu, self.chi2)
        for _ in range(steps):
            if not self.affords(design_size(2 * N_FAULTS * jacobian_runs) + self.model_runs) \
                    or not np.all(np.isfinite(self.mu)):
                break
            batch = self.measure(self.c, jacobian_runs, step)
            if not np.all(np.isfinite(batch.S)):
                break
            self.polish_runs = batch if self.polish_runs is None else self.polish_runs + batch
            Jp, gp = regression_jacobian(self.polish_runs, self.c)
            jv = design_noise_var(self.switching_var, gp)
            sd_p = _sd_of(laplace_covariance(Jp, self.sd, 0.0, self.dof, jv))
            self.c = np.clip(self.c + bounded_step(Jp, (self.y - self.mu) / self.sd, self.sd,
                                                   self.c, max(4.0 * float(np.max(sd_p)), 1e-4),
                                                   jv), 0.0, 1.0)
            self.mu = self.mean_at(self.c)
            self.chi2 = self.chi2_of(self.mu)
            self.path.append(self.c.tolist())
        if self.polish_runs is not None \
                and not self.chi2 <= before[2] + 4.0 * np.sqrt(2.0 * self.dof):
            self.c, self.mu, self.chi2 = before  # the polish went astray: undo it

    def final_jacobian(self, jacobian: np.ndarray | None, jacobian_runs: int, step: float,
                       pool_radius: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        """J at the final centre and its columns' variance factors (None when unknown): the
        polish's, the given ``jacobian``, a fresh ``jacobian_runs`` batch pooled with the
        iterations' runs, those runs alone, or the last iteration's J."""
        if self.polish_runs is not None:
            return regression_jacobian(self.polish_runs, self.c)
        if jacobian is not None:
            return np.asarray(jacobian, float), None
        if jacobian_runs > 0 and self.affords(design_size(2 * N_FAULTS * jacobian_runs)):
            self._add(self.measure(self.c, jacobian_runs, step))
            return self.pooled(self.c, pool_radius)
        if self.pool is not None:
            return self.pooled(self.c, pool_radius)
        return self.J, None

    def finish(self, Jf: np.ndarray, jv: np.ndarray | None
               ) -> tuple[np.ndarray, float, np.ndarray]:
        """The linearised estimate k̂ = c + Δ (kept if a fresh χ² confirms it), its measured χ²
        and its covariance (Laplace with the model-error inflation, plus the solver's share)."""
        cov0 = laplace_covariance(Jf, self.sd, 0.0, self.dof, jv)
        rho_f = max(4.0 * float(np.max(_sd_of(cov0))), 1e-4)
        delta = bounded_step(Jf, (self.y - self.mu) / self.sd, self.sd, self.c, rho_f, jv)
        if not self.affords(self.model_runs):  # no runs left to confirm the step: stay at c
            delta = np.zeros_like(delta)
        k_hat = np.clip(self.c + delta, 0.0, 1.0)
        # the reported χ² is measured (a fresh mean at the estimate), never the linear prediction
        chi2_hat = self.chi2_of(self.mean_at(k_hat)) if np.any(delta != 0) else self.chi2
        if not chi2_hat <= self.chi2 + 4.0 * np.sqrt(2.0 * self.dof):
            k_hat, chi2_hat = self.c, self.chi2
        cov = laplace_covariance(Jf, self.sd, chi2_hat, self.dof, jv) \
            + solver_covariance(cov0, self.sd, jv)
        return k_hat, chi2_hat, cov


@dataclass
class LocalFit:
    """Outcome of :func:`local_fit`: k̂, its covariance and the adequacy of the fit."""

    k: np.ndarray
    cov: np.ndarray
    k_std: np.ndarray
    chi2: float
    dof: int
    p_value: float
    evaluations: int
    iterations: int
    stop_reason: str
    start: np.ndarray
    path: list[list[float]] = field(default_factory=list)
    adequacy: dict | None = None
    #: Faults whose "absent" hypothesis (k_i = 0) the data do not reject (lower bound 0).
    zero_compatible: list[int] = field(default_factory=list)
    #: J at the estimate (in the coordinates the fit iterated in) and its noise variance.
    jacobian: np.ndarray | None = field(default=None, repr=False)
    jacobian_noise_var: np.ndarray | None = field(default=None, repr=False)

    @property
    def chi2_ratio(self) -> float:
        """χ²/ν: ≈ 1 when the noise model explains the residual."""
        return self.chi2 / max(self.dof, 1)


def local_fit(model: RealisationModel, reference: np.ndarray, sd: np.ndarray,
              start: np.ndarray, *, reals: Realisations, model_runs: int = 2,
              jacobian_runs: int = 2, final_jacobian_runs: int = 4, step: float = 0.03,
              radius: float = 0.15, max_iter: int = 8, max_evals: int = 400,
              tol: float = 1.0, jacobian: np.ndarray | None = None,
              pool_radius: float = 0.02, switching_var: np.ndarray | None = None,
              jacobian_noise_var: np.ndarray | None = None, polish_iter: int = 0,
              polish_step: float | None = None) -> LocalFit:
    """Bounded Gauss–Newton from ``start`` on the HF ``model`` (see module doc).

    ``sd`` is the per-value noise of reference minus a ``model_runs``-run mean
    (``NoiseModel(model_realisations=model_runs).value_sd``). ``max_iter = 0`` only measures
    the covariance and adequacy at ``start`` (and takes the linearised step from it). Runs per
    iteration: ≈ 14·``jacobian_runs`` design runs for J (:func:`design_runs`, blocks of 16) plus
    ``model_runs`` per tried centre; the final
    covariance uses ``final_jacobian_runs``, or ``jacobian`` when given (a J already measured
    at the final centre, e.g. shared by many references of one start; its noise variance
    ``jacobian_noise_var``, if known). ``switching_var`` (σ_sw² per value) lets the final
    covariance take the noise of the measured J out (errors-in-variables correction).
    ``polish_iter`` plain Gauss–Newton steps then follow, each with a fresh
    ``final_jacobian_runs`` J at ``polish_step`` pooled with the previous ones (the expected
    signal curves on the scale of ``step``: measured on the campaign, a J at step 0.05 leaves
    short-circuit estimates 5–13 sd from the truth that 0.025 removes in 2–3 steps; the
    final covariance uses the pooled polish J).
    """
    y = np.asarray(reference, float).ravel()
    sd = np.broadcast_to(np.asarray(sd, float), y.shape)
    gn = GaussNewton(model, y, sd, start, reals, model_runs, max_evals, switching_var)
    if max_iter <= 0 and jacobian is None:
        final_jacobian_runs = max(final_jacobian_runs, jacobian_runs)
    # the polish's runs are kept back from the iterations when they are at most half of the
    # budget; a smaller budget goes to the iterations, the polish gets what they leave
    reserve = int(polish_iter) * (design_size(2 * N_FAULTS * final_jacobian_runs) + model_runs) \
        if jacobian is None else 0
    if 2 * reserve > max_evals:
        reserve = 0
    stop = gn.iterate(jacobian_runs=jacobian_runs, step=step, radius=radius, max_iter=max_iter,
                      tol=tol, pool_radius=pool_radius, reserve=reserve)
    if jacobian is None and final_jacobian_runs > 0:
        gn.polish(int(polish_iter), final_jacobian_runs,
                  float(polish_step) if polish_step else float(step))
    # covariance and the linearised estimate at the final centre, with a better J
    Jf, g = gn.final_jacobian(jacobian, final_jacobian_runs, step, pool_radius)
    if Jf is None or not np.all(np.isfinite(Jf)) or not np.all(np.isfinite(gn.mu)):
        nan = np.full(N_FAULTS, np.nan)
        return LocalFit(k=gn.c, cov=np.full((N_FAULTS, N_FAULTS), np.nan), k_std=nan,
                        chi2=float("nan"), dof=gn.dof, p_value=float("nan"),
                        evaluations=gn.evals, iterations=gn.iterations,
                        stop_reason="failed_runs", start=np.asarray(start, float), path=gn.path)
    jv = jacobian_noise_var if jacobian_noise_var is not None \
        else design_noise_var(switching_var, g)
    k_hat, chi2_hat, cov = gn.finish(Jf, jv)
    return LocalFit(k=k_hat, cov=cov, k_std=_sd_of(cov), chi2=chi2_hat, dof=gn.dof,
                    p_value=float(stats.chi2.sf(chi2_hat, gn.dof)), evaluations=gn.evals,
                    iterations=gn.iterations, stop_reason=stop,
                    start=np.asarray(start, float), path=gn.path, jacobian=Jf,
                    jacobian_noise_var=jv)
