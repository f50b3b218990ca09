"""The local stage: bounded Gauss–Newton on the residual *vector*, with a covariance.

The global stage (EGO / MFEI / NM-MFEI on δ) finds the basin; this stage finds the point. It
works on the whitened residual of every observed value,

    r(k) = Σ^{-1/2} (y − μ̂(k)),     μ̂(k) = mean of R HF runs at k (independent realisations),

not on δ = ||y − s||, with the Jacobian J of the *expected* signal: a single HF run is μ plus a
switching realisation that changes with any change of k (``spec/identifiability.md`` §1), so
J is regressed on runs of a folded-over two-level design around the centre
(:func:`mfdi_core.fdi.design.regression_jacobian`: every run informs every column,
3.5× less variance than central differences of the same runs). Each iteration solves the
bounded, box-trust-region Gauss–Newton subproblem (Nocedal & Wright, *Numerical Optimization*,
2006, §10.3 and §4; bounds by ``scipy.optimize.lsq_linear``), with J regressed on every design
run drawn within ``pool_radius`` of the centre and the normal matrix corrected for J's noise
(:func:`_gn_step`; the problem is ill-conditioned, so J noise would stall and shorten the
steps along its valleys)

    Δ = argmin_{c+Δ ∈ [0,1]^7, |Δ|∞ ≤ ρ} || Σ^{-1/2} (y − μ̂(c) − J Δ) ||²,

accepts c + Δ (or c + 2Δ, when J over-predicts the change along a curved valley) when the
measured χ² = ||r||² falls (else ρ ← ρ/4). When no step is left (every component below ``tol``
times its standard deviation, the scale of the Cramér–Rao bound, or no descent), it stops if
χ² is at the noise level, else refreshes J once at half the step. The estimate is the
linearised solution k̂ = c + Δ at the last centre, kept only if a fresh χ² there confirms it.
The Laplace approximation at k̂ gives its covariance (Kay 1993, eq. 3.30 at the MLE)

    Cov(k̂) ≈ (Jᵀ Σ⁻¹ J)⁻¹ · (1 + E / 3.84),   E = max(0, χ² − ν − 3√(2ν)),   ν = n − 7.

E is the residual energy the noise does not explain (beyond 3 sd of χ²_ν). A point where the
models explain the data has E = 0 and the Laplace interval; a fit in another basin, or with a
model-form error, leaves E > 0, and the truth may then lie wherever the fitted model's χ² stays
within that excess: the 95 % half-width grows from 1.96 sd to sqrt(3.84 + E) sd [A, a
conservative model-error rule; measured on the campaign, the Birge ratio max(1, χ²/ν) kept
22 % coverage where fits were off by 20–30 sd]. χ² against χ²_ν is the adequacy of the fit:
χ²/ν ≫ 1 says the estimate is not where the data came from.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.fdi.design import (
    DesignRuns,
    design_runs,
    design_size,
    projected_noise,
    regression_jacobian,
)
from mfdi_core.fdi.fit_coordinates import (
    PHASE,
    covariance_to_fault,
    model_in_fit_coordinates,
    to_fault,
    to_fit,
)
from mfdi_core.fdi.identifiability import (  # noqa: F401 - Realisations, expected re-exported
    NoiseModel,
    RealisationModel,
    Realisations,
    expected,
    fisher_information,
    value_channels,
)
from mfdi_core.fdi.noise_profile import NoiseProfile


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


#: Draws of the reference's sensor noise for :func:`measured_covariance`, and their seed.
SENSOR_DRAWS = 64
SENSOR_DRAW_SEED = 0x5E150


def laplace_covariance(J: np.ndarray, sd: np.ndarray, chi2: float, dof: int,
                       jacobian_noise_var: np.ndarray | None = None) -> np.ndarray:
    """(Jᵀ Σ⁻¹ J)⁻¹ · :func:`model_error_inflation` (module doc); pseudo-inverse for unreachable
    directions.

    ``jacobian_noise_var`` (n × 7) removes the bias a measured J adds to Jᵀ Σ⁻¹ J
    (:func:`mfdi_core.fdi.identifiability.fisher_information`).
    """
    F = fisher_information(J, sd, jacobian_noise_var)
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(F)
    return cov * model_error_inflation(chi2, dof)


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

    F the corrected normal matrix of :func:`_gn_step`; C_run over ``noise_rows`` = (deviations
    of replicate HF runs at the estimate from their mean, their dof)
    (:func:`mfdi_core.fdi.design.projected_noise`), ``a`` = ρ/M + 1/R the share of one run's
    noise in the residual (an independent reference over M manoeuvres against an R-run mean),
    C_sensor over draws of the reference's sensor noise (``sensor_noise`` rows); everything in
    the units of the reference, divided by ``sd``. Measured on the EMA (I + phases), the
    switching noise along the fault signatures is 5–120× what the per-sample noise model
    gives, so its Laplace interval (JᵀΣ⁻¹J)⁻¹ undercovers; this one assumes no shape, and the
    estimator's scatter over independent references follows it (``benchmarks/bound_check.py``).
    [A, this project]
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


def model_error_inflation(chi2: float, dof: int) -> float:
    """1 + E/3.84 with E = max(0, χ² − ν − 3√(2ν)), the unexplained residual energy (module
    doc); 1 at the noise level; ∞ for a non-finite χ²."""
    if not np.isfinite(chi2):
        return float("inf")
    nu = max(int(dof), 1)
    return 1.0 + max(0.0, float(chi2) - nu - 3.0 * np.sqrt(2.0 * nu)) / 3.84


def _gn_step(J: np.ndarray, r: np.ndarray, sd: np.ndarray, c: np.ndarray, rho: float,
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
    c = np.clip(np.asarray(start, float), 0.0, 1.0)
    evals = 0

    def mean_at(k: np.ndarray) -> np.ndarray:
        nonlocal evals
        evals += model_runs
        return expected(model, k[None], model_runs, reals)[0]

    def measure(k: np.ndarray, R: int, h: float) -> DesignRuns:
        """J's runs at k: 2·7·R of them (a central difference's cost), fold-over design."""
        nonlocal evals
        runs = design_runs(model, k, h, 2 * N_FAULTS * R, reals)
        evals += len(runs.K)
        return runs

    mu = mean_at(c)
    chi2 = float(np.sum(((y - mu) / sd) ** 2)) if np.all(np.isfinite(mu)) else np.inf
    rho = float(radius)
    path = [c.tolist()]
    stop = "max_iter" if max_iter > 0 else "covariance_only"
    if max_iter <= 0 and jacobian is None:
        final_jacobian_runs = max(final_jacobian_runs, jacobian_runs)
    J = None
    pool: DesignRuns | None = None  # every J run of the iterations
    last: DesignRuns | None = None  # the latest batch

    def pooled(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J at k (and its variance factors) from every run drawn within pool_radius of k;
        the latest batch alone when the centre moved on."""
        near = np.max(np.abs(pool.centre - k), axis=1) <= pool_radius + 1e-12
        if near.sum() > N_FAULTS + 1:
            return regression_jacobian(pool, k, pool_radius)
        return regression_jacobian(last, k)

    def chi2_of(m: np.ndarray) -> float:
        return float(np.sum(((y - m) / sd) ** 2)) if np.all(np.isfinite(m)) else np.inf

    noise_level = 1.0 + 4.0 * np.sqrt(2.0 / max(y.size - N_FAULTS, 1))
    h = float(step)
    refreshed = False
    it = 0
    # the polish's runs are kept back from the iterations when they are at most half of the
    # budget; a smaller budget goes to the iterations, the polish gets what they leave
    reserve = int(polish_iter) * (design_size(2 * N_FAULTS * final_jacobian_runs) + model_runs) \
        if jacobian is None else 0
    if 2 * reserve > max_evals:
        reserve = 0
    while it < max_iter:
        if evals + design_size(2 * N_FAULTS * jacobian_runs) + model_runs + reserve > max_evals:
            stop = "budget"
            break
        last = measure(c, jacobian_runs, h)
        if not np.all(np.isfinite(last.S)):
            stop = "failed_runs"
            break
        pool = last if pool is None else pool + last
        J, g = pooled(c)
        jv_it = None if switching_var is None else np.asarray(switching_var, float)[:, None] \
            * g[None, :]
        it += 1
        cov = laplace_covariance(J, sd, 0.0, y.size - N_FAULTS, jv_it)  # the bound's scale
        k_sd = np.sqrt(np.maximum(np.diag(cov), 1e-12))
        accepted = False
        while not accepted:
            delta = _gn_step(J, (y - mu) / sd, sd, c, rho, jv_it)
            if np.all(np.abs(delta) <= tol * k_sd):
                break
            trial = np.clip(c + delta, 0.0, 1.0)
            mu_t = mean_at(trial)
            chi2_t = chi2_of(mu_t)
            if chi2_t < chi2:
                accepted = True
                # J over-predicts the change along curved valleys: try the doubled step
                far = np.clip(c + 2.0 * delta, 0.0, 1.0)
                if evals + model_runs <= max_evals and not np.allclose(far, trial):
                    mu_f = mean_at(far)
                    chi2_f = chi2_of(mu_f)
                    if chi2_f < chi2_t:
                        trial, mu_t, chi2_t = far, mu_f, chi2_f
                grow = np.max(np.abs(trial - c)) >= 0.99 * rho
                c, mu, chi2 = trial, mu_t, chi2_t
                path.append(c.tolist())
                rho = min(2.0 * rho, 0.5) if grow else rho
            else:
                rho /= 4.0
                if rho < 0.5 * float(np.min(k_sd)) or evals + model_runs > max_evals:
                    break
        if not accepted:
            if chi2 / max(y.size - N_FAULTS, 1) <= noise_level:
                stop = "converged"
                break
            if refreshed:
                stop = "stalled"
                break
            # stalled above the noise level: a local J of half the step, fresh pool
            refreshed = True
            h = 0.5 * step
            pool = None
            rho = max(rho, 4.0 * float(np.max(k_sd)))
    # polish: plain Gauss–Newton steps with a J of the shorter polish_step, regressed on every
    # polish run (no χ² comparison: near the minimum its noise exceeds the decrease)
    polish: DesignRuns | None = None
    hp = float(polish_step) if polish_step else float(step)
    before = (c, mu, chi2)
    dof = y.size - N_FAULTS
    for _ in range(polish_iter if jacobian is None and final_jacobian_runs > 0 else 0):
        if evals + design_size(2 * N_FAULTS * final_jacobian_runs) + model_runs > max_evals \
                or not np.all(np.isfinite(mu)):
            break
        batch = measure(c, final_jacobian_runs, hp)
        if not np.all(np.isfinite(batch.S)):
            break
        polish = batch if polish is None else polish + batch
        Jp, gp = regression_jacobian(polish, c)
        jv_p = None if switching_var is None else np.asarray(switching_var, float)[:, None] \
            * gp[None, :]
        sd_p = np.sqrt(np.maximum(np.diag(laplace_covariance(Jp, sd, 0.0, dof, jv_p)), 0.0))
        c = np.clip(c + _gn_step(Jp, (y - mu) / sd, sd, c,
                                 max(4.0 * float(np.max(sd_p)), 1e-4), jv_p), 0.0, 1.0)
        mu = mean_at(c)
        chi2 = chi2_of(mu)
        path.append(c.tolist())
    if polish is not None and not chi2 <= before[2] + 4.0 * np.sqrt(2.0 * dof):
        c, mu, chi2 = before  # the polish went astray (not near a minimum): undo it
    # covariance and the linearised estimate at the final centre, with a better J
    g = None  # variance factors of the measured J's columns
    if polish is not None:
        Jf, g = regression_jacobian(polish, c)
    elif jacobian is not None:
        Jf = np.asarray(jacobian, float)
    elif final_jacobian_runs > 0 \
            and evals + design_size(2 * N_FAULTS * final_jacobian_runs) <= max_evals:
        last = measure(c, final_jacobian_runs, step)
        pool = last if pool is None else pool + last
        Jf, g = pooled(c)
    elif pool is not None:
        Jf, g = pooled(c)
    else:
        Jf = J
    if Jf is None or not np.all(np.isfinite(Jf)) or not np.all(np.isfinite(mu)):
        nan = np.full(N_FAULTS, np.nan)
        return LocalFit(k=c, cov=np.full((N_FAULTS, N_FAULTS), np.nan), k_std=nan,
                        chi2=float("nan"), dof=y.size - N_FAULTS, p_value=float("nan"),
                        evaluations=evals, iterations=it, stop_reason="failed_runs",
                        start=np.asarray(start, float), path=path)
    dof = y.size - N_FAULTS
    jv = jacobian_noise_var
    if jv is None and switching_var is not None and g is not None:
        jv = np.asarray(switching_var, float)[:, None] * g[None, :]
    cov0 = laplace_covariance(Jf, sd, 0.0, dof, jv)
    rho_f = max(4.0 * float(np.max(np.sqrt(np.maximum(np.diag(cov0), 0.0)))), 1e-4)
    delta = _gn_step(Jf, (y - mu) / sd, sd, c, rho_f, jv)
    if evals + model_runs > max_evals:  # no runs left to confirm the step: stay at c
        delta = np.zeros_like(delta)
    k_hat = np.clip(c + delta, 0.0, 1.0)
    # the reported χ² is measured (a fresh mean at the estimate), never the linear prediction
    chi2_hat = chi2_of(mean_at(k_hat)) if np.any(delta != 0) else chi2
    if not chi2_hat <= chi2 + 4.0 * np.sqrt(2.0 * dof):
        k_hat, chi2_hat = c, chi2
    cov = laplace_covariance(Jf, sd, chi2_hat, dof, jv) + solver_covariance(cov0, sd, jv)
    return LocalFit(k=k_hat, cov=cov, k_std=np.sqrt(np.maximum(np.diag(cov), 0.0)),
                    chi2=chi2_hat, dof=dof, p_value=float(stats.chi2.sf(chi2_hat, dof)),
                    evaluations=evals, iterations=it, stop_reason=stop,
                    start=np.asarray(start, float), path=path, jacobian=Jf,
                    jacobian_noise_var=jv)


def permuted_starts(k: np.ndarray) -> list[np.ndarray]:
    """k and the other orderings of its short-circuit triple (k3, k4, k5): 6 starts.

    I is nearly symmetric in the three phases, so the global stage often lands in the basin of
    another phase's short circuit (``spec/identifiability.md`` §5, §7); the permutations are
    the candidate basins. Duplicates (equal components) are dropped.
    """
    from itertools import permutations

    out: list[np.ndarray] = []
    for perm in permutations((2, 3, 4)):
        p = np.array(k, float)
        p[[2, 3, 4]] = np.asarray(k, float)[list(perm)]
        if not any(np.allclose(p, q) for q in out):
            out.append(p)
    return out


@dataclass
class LocalStage:
    """The local stage of a diagnosis: screened starts, coarse fits, fine fits, a χ² rule.

    ``model`` is an HF :data:`RealisationModel` on the ``observation`` the stage compares (a
    map, or a :class:`~mfdi_core.compression.channels.FullSignal`); ``noise`` the
    :class:`~mfdi_core.fdi.identifiability.NoiseModel` of the reference (its
    ``model_realisations`` is set to ``model_runs``). [A, measured on the EMA]

    1. Screen: every start (the global estimate and its short-circuit permutations) by χ² of
       one ``model_runs`` mean.
    2. Coarse fits from the ``coarse_fits`` best: ``coarse_iter`` Gauss–Newton iterations with
       a cheap J (one run per side at ``coarse_step``). They pin friction and backlash; if the
       best is above ``accept_ratio``, ``screen_points`` scaled-LHS short-circuit/eccentricity
       candidates with its friction and backlash are screened by one run each, and coarse fits
       run from the best of those too. The coarse stage spends at most ``coarse_share`` of
       ``max_evals``.
    3. Fine fits (:func:`local_fit`, pooled realisation-averaged J) from the coarse results in
       order of χ², until one has χ²/ν ≤ ``accept_ratio`` against the noise measured at its
       estimate (:meth:`adequacy_at`, ``adequacy_runs`` HF runs), ``max_fits`` fits, or
       ``max_evals`` HF runs.

    The answer is the fine fit of least χ²/ν. A candidate whose residual the test rejects is not
    the answer (spec §5: search on or restart); if none passes, the result says so through its
    adequacy.

    With ``profile_runs`` > 0 and a full-signal observation, the fine fits, the adequacy and the
    absent-fault check weigh the residual by the switching noise measured along the manoeuvre
    (:class:`~mfdi_core.fdi.noise_profile.NoiseProfile`: per-sample channel covariance from
    ``profile_runs`` HF runs at the coarse estimate, generalised least squares); else by the
    noise model's one σ per channel.

    With ``covariance_from_runs`` (default) the answer's covariance is measured from
    ``final_runs`` replicate HF runs at it (:func:`measured_covariance`, the same runs give its
    adequacy), not taken from the noise model: the switching noise along the fault signatures
    is several times what the per-sample model gives.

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
        model = self._fit_model()
        starts: list[np.ndarray] = []
        for c in candidates:
            for p in permuted_starts(self._to_fit(np.clip(c, 0.0, 1.0))):
                if not any(np.allclose(p, q) for q in starts):
                    starts.append(p)
        mu = expected(model, np.array(starts), self.model_runs, reals)
        spent = len(starts) * self.model_runs
        chi2 = np.sum(((y - mu) / sd) ** 2, axis=1)
        chi2 = np.where(np.isfinite(chi2), chi2, np.inf)
        fits: list[LocalFit] = []
        order = [starts[i] for i in np.argsort(chi2)]
        # coarse fits (cheap J: one run per side, long step) decide the basin ...
        coarse_budget = int(self.coarse_share * self.max_evals) - spent
        coarse, used = self._coarse(model, y, sd, order[: self.coarse_fits], reals,
                                    coarse_budget)
        spent += used
        coarse_budget -= used
        if self.screen_points > 0 and coarse and coarse_budget > self.screen_points + 20:
            lead = min(coarse, key=lambda f: f.chi2)
            if lead.chi2_ratio > self.accept_ratio:
                cand, used = self._screen(y, sd, lead.k, seed, reals)
                spent += used
                more, used = self._coarse(model, y, sd, cand, reals,
                                          coarse_budget - self.screen_points)
                spent += used
                coarse += more
        queue = [f.k for f in sorted(coarse, key=lambda f: f.chi2)] or order
        fine = _Residual(self.model, y, sd, self.switching_var(), None)  # in fault coordinates
        if self.profile_runs > 1 and self._profiled():
            fine, used = self._profile_residual(y, to_fault(queue[0])
                                                if self.cartesian_eccentricity else queue[0],
                                                reals)
            spent += used
        fine_model = model_in_fit_coordinates(fine.model) if self.cartesian_eccentricity \
            else fine.model
        # ... fine fits (pooled, realisation-averaged J) find the point, with a χ² stop rule
        # the runs of the answer's polish, adequacy and absent-fault check are kept back:
        # every answer is polished and says how well it explains the data and which faults
        # it cannot tell from absent
        polish_runs = self._polish_runs()
        final_n = self._final_runs()
        boundary = N_FAULTS * max(int(self.boundary_runs), 0)
        need = design_size(2 * N_FAULTS * self.final_jacobian_runs) + self.model_runs
        left = self.max_evals - spent
        if left - final_n - boundary - polish_runs < need:  # a small budget: fits first
            polish_runs = 0
        if left - final_n - boundary < need:
            final_n = min(final_n, int(self.adequacy_runs) if self.adequacy_runs > 1 else 0)
        if left - final_n - boundary < need:
            boundary = 0  # the absent-fault check then runs only if runs are left
        closing = final_n + boundary
        while queue and len(fits) < self.max_fits:
            left = self.max_evals - spent - closing - polish_runs
            if left < design_size(2 * N_FAULTS * self.final_jacobian_runs) + self.model_runs:
                break
            fit = local_fit(fine_model, fine.y, fine.sd, queue.pop(0), reals=reals,
                            model_runs=self.model_runs, jacobian_runs=self.jacobian_runs,
                            final_jacobian_runs=self.final_jacobian_runs, step=self.step,
                            max_iter=self.max_iter, max_evals=left,
                            switching_var=fine.switching_var)
            self._to_fault_coordinates(fit)
            spent += fit.evaluations
            fits.append(fit)
            if self.adequacy_runs > 1 and spent + self.adequacy_runs <= self.max_evals \
                    and np.all(np.isfinite(fit.k)):
                fit.adequacy = self.adequacy_at(y, fit.k, reals, fine.profile)
                spent += self.adequacy_runs
            if _ratio(fit) <= self.accept_ratio:
                break
        if not fits:
            raise ValueError("local stage: max_evals too small for a fit "
                             f"(max_evals={self.max_evals}; a fine fit needs at least "
                             f"{2 * N_FAULTS * self.final_jacobian_runs + self.model_runs} HF "
                             "runs after the coarse stage's share)")
        best = min(fits, key=_ratio)
        polished = self._polish(fine, fine_model, best, reals, self.max_evals - spent - closing) \
            if polish_runs and np.all(np.isfinite(best.k)) else best
        if polished is not best:
            spent += polished.evaluations
            fits[next(i for i, f in enumerate(fits) if f is best)] = polished
            best = polished
        R_final = final_n
        final = None
        if R_final > 1 and spent + R_final <= self.max_evals and np.all(np.isfinite(best.k)):
            final = self._runs_at(best.k, reals, R_final)  # replicates at the answer
            best.adequacy = self.adequacy_at(y, best.k, reals, fine.profile, final)
            spent += R_final
        if best.adequacy and np.isfinite(best.adequacy["chi2"]):
            inflation = model_error_inflation(best.adequacy["chi2"], best.dof)
            # a 7 × 7 covariance from fewer than 2·7 replicates would be rank-poor: Laplace then
            if final is not None and len(final) > 2 * N_FAULTS and self.covariance_from_runs \
                    and best.jacobian is not None:
                best.cov = self._covariance_from_runs(best, final, fine, inflation)
            else:  # the Laplace covariance's inflation from the χ² measured at k̂
                best.cov = best.cov * inflation / model_error_inflation(best.chi2, best.dof)
            best.k_std = np.sqrt(np.maximum(np.diag(best.cov), 0.0))
        if self.boundary_runs > 0:
            spent += self._boundary_check(fine, best, reals, self.max_evals - spent)
        return best, fits, spent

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
                              inflation: float) -> np.ndarray:
        """:func:`measured_covariance` of the answer from the replicate ``runs`` at it (in the
        fine residual's whitening and the fit's coordinates, then fault coordinates), times the
        model-error ``inflation``, plus what the measured J passes on
        (:func:`solver_covariance`)."""
        share, draws = reference_noise(self.noise, self.model_runs, runs.shape[1])
        dev = runs - runs.mean(axis=0)
        if fine.profile is not None and fine.whitener is not None:
            dev = fine.profile.apply(fine.whitener, dev)
            draws = None if draws is None else fine.profile.apply(fine.whitener, draws)
        J, jv = fit.jacobian, fit.jacobian_noise_var
        cov = measured_covariance(J, fine.sd, jv, (dev, len(runs) - 1), share, draws) \
            * inflation
        cov = cov + solver_covariance(laplace_covariance(J, fine.sd, 0.0, fit.dof, jv),
                                      fine.sd, jv)
        return covariance_to_fault(self._to_fit(fit.k), cov) if self.cartesian_eccentricity \
            else cov

    def _polish_runs(self) -> int:
        """HF runs of :meth:`_polish`: a mean at the start, ``polish_iter`` design-run J's and
        means, the confirming mean."""
        if self.polish_iter <= 0 or self.final_jacobian_runs <= 0:
            return 0
        return 2 * self.model_runs + int(self.polish_iter) * (
            design_size(2 * N_FAULTS * self.final_jacobian_runs) + self.model_runs)

    def _polish(self, fine: _Residual, fine_model: RealisationModel, fit: LocalFit,
                reals: Realisations, budget: int) -> LocalFit:
        """``polish_iter`` plain Gauss–Newton steps from the chosen fit (:func:`local_fit` with
        ``max_iter = 0``; its J at ``polish_step``, regressed on every polish run), in fault
        coordinates, with the fit's history; the fit itself when the runs are not there.

        The iterations stop on χ² comparisons whose noise (≈ 2√(n/R)) exceeds the decrease
        within a few sd of the minimum; measured on the campaign, unpolished fits end 5–13 sd
        from the truth in the short circuits at a χ² at the noise level.
        """
        if budget < self._polish_runs():
            return fit
        pol = local_fit(fine_model, fine.y, fine.sd, self._to_fit(fit.k), reals=reals,
                        model_runs=self.model_runs, final_jacobian_runs=self.final_jacobian_runs,
                        step=self.step, max_iter=0, max_evals=budget,
                        switching_var=fine.switching_var, polish_iter=self.polish_iter,
                        polish_step=self.polish_step)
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
        by ``profile_runs`` runs, W_t = L_t⁻¹ for a ``model_runs`` mean; returns it and the
        runs spent."""
        R = int(self.profile_runs)
        S = np.asarray(self.model(np.repeat(np.asarray(k, float)[None], R, axis=0),
                                  reals.take(R)), float)
        profile = NoiseProfile.measure(S, len(self.observation.channels), self.profile_window)
        W = self._whitener(profile, self.model_runs)

        def whitened(K: np.ndarray, realisations: np.ndarray) -> np.ndarray:
            return profile.apply(W, self.model(K, realisations))

        return _Residual(whitened, profile.apply(W, y), np.ones(y.size),
                         profile.switching_var(W), profile, W), R

    def _whitener(self, profile: NoiseProfile, model_runs: int) -> np.ndarray:
        return profile.whitener(model_runs, float(getattr(self.noise, "sensor_sd", 0.0)),
                                int(getattr(self.noise, "reference_manoeuvres", 1)),
                                bool(getattr(self.noise, "reference_switching", True)),
                                float(getattr(self.noise, "baseline_share", 0.0)))

    def _fit_model(self) -> RealisationModel:
        """The model as the fits see it (in fit coordinates, or k itself)."""
        return model_in_fit_coordinates(self.model) if self.cartesian_eccentricity \
            else self.model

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
        """χ² at k against the noise *measured* there: ``adequacy_runs`` HF runs give μ̂ and
        the switching variance of each channel (their pooled sample variance), so a noise
        model off by a few percent for this fault does not decide the test.

            σ_j² = σ̂_sw,c(j)² (1/M + b + 1/R_a) + σ_sensor² (1/M + b),
            χ² = Σ_j (y_j − μ̂_j)² / σ_j²

        (b the healthy baseline's share, :meth:`NoiseModel.reference_shares`).

        With a ``profile``, χ² = Σ_t ||W_t (y_t − μ̂_t)||², W_t its whitener for an R_a-run
        mean (the switching noise along the manoeuvre, channels correlated). ``runs``: replicate
        runs at k already made (instead of ``adequacy_runs`` new ones).
        """
        S = self._runs_at(k, reals, int(self.adequacy_runs)) if runs is None \
            else np.asarray(runs, float)
        R = len(S)
        mu = S.mean(axis=0)
        var = S.var(axis=0, ddof=1)
        chans = np.array(value_channels(self.observation))
        sw2 = np.empty_like(var)
        for c in np.unique(chans):
            sw2[chans == c] = var[chans == c].mean()
        a_sw, a_sensor = self.noise.reference_shares()
        sensor = float(getattr(self.noise, "sensor_sd", 0.0))
        sd2 = sw2 * (a_sw + 1.0 / R) + sensor ** 2 * a_sensor
        if profile is None:
            chi2 = float(np.sum((y - mu) ** 2 / sd2))
        else:  # the noise along the manoeuvre, channels correlated
            chi2 = float(np.sum(profile.apply(self._whitener(profile, R), y - mu) ** 2))
        dof = y.size - N_FAULTS
        return {"chi2": chi2, "dof": dof, "chi2_ratio": chi2 / dof,
                "p_value": float(stats.chi2.sf(chi2, dof)),
                "switching_sd": {str(c): float(np.sqrt(sw2[chans == c][0]))
                                 for c in np.unique(chans)},
                "runs": R}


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
    whitener: np.ndarray | None = None


def _ratio(fit: LocalFit) -> float:
    """The fit's χ²/ν: against the measured noise when known, else the noise model."""
    r = fit.adequacy["chi2_ratio"] if fit.adequacy else fit.chi2_ratio
    return float(r) if np.isfinite(r) else np.inf
