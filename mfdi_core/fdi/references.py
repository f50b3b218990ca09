"""What a campaign diagnoses and what it measures against: references, bounds, a peer estimator.

``docs/identifiability.md`` §4 (honest campaign) [A]:

* :func:`make_reference` — the reference of fault k*: the HF run at k* with a switching
  realisation no model call uses (``REFERENCE_REALISATION + fault``) plus seeded sensor noise
  (``independent``, default), or the deterministic HF run itself (``same``: the seed paper's
  protocol, where δ(k*) = 0 and the search hunts a needle; labelled as such);
* :func:`crlb_for` — the Cramér–Rao sd of every fault for the signal a diagnosis uses (its
  observation, its model averaging, its number of manoeuvres) under the per-sample noise
  model; :func:`measured_bound` — the same bound under the noise as measured from HF runs
  along the fault signatures (what the campaign reports as the bound);
* :func:`least_squares_peer` — the standard engineering estimator of the same table:
  ``scipy.optimize.least_squares`` (bounded trust-region reflective) on the HF residual vector,
  started from an LF least-squares fit of the monitored current, at a fixed HF budget.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.ema.faults import N_FAULTS
from mfdi_core.fdi.identifiability import (
    NoiseModel,
    difference_spans,
    fisher_information,
    jacobian,
    jacobian_noise_var,
    observe,
    value_channels,
)

#: Realisations of references start here; model calls use 0 (the Diagnoser's deterministic
#: runs) or the local stage's counters (1 000 + 10⁶·seed …), which never reach it.
REFERENCE_REALISATION = 900_000_000
REFERENCE_KINDS = ("independent", "same")


@dataclass
class Reference:
    """A reference of one fault: map values and the values of every other observation."""

    k_true: np.ndarray
    values: dict[str, np.ndarray]
    kind: str
    sensor_sd: float
    realisation: int


def make_reference(k_true: np.ndarray, observations: dict[str, Any], kind: str = "independent",
                   sensor_sd: float = 0.02, fault: int = 0, params: Any = None,
                   manoeuvre: str = "default") -> Reference:
    """One HF run at k* observed through every ``observations[name]`` (module doc)."""
    from mfdi_core.ema import simulate

    if kind not in REFERENCE_KINDS:
        raise ValueError(f"reference must be one of {', '.join(REFERENCE_KINDS)}, got {kind!r}")
    indep = kind == "independent"
    r = REFERENCE_REALISATION + int(fault) if indep else 0
    noise = float(sensor_sd) if indep else 0.0
    run = simulate(np.asarray(k_true, float), "hf", manoeuvre, params=params, realisation=r,
                   noise_std=noise, seed=REFERENCE_REALISATION + int(fault))
    vals = {name: observe(run, obs) for name, obs in observations.items()}
    return Reference(k_true=np.asarray(k_true, float), values=vals, kind=kind,
                     sensor_sd=noise, realisation=r)


def crlb_for(k_true: np.ndarray, observation: Any, noise: NoiseModel,
             realisations: int = 6, step: float = 0.05, params: Any = None,
             workers: int | None = None, profile_runs: int = 16) -> np.ndarray:
    """Cramér–Rao sd at k* for ``observation`` under ``noise`` (identifiability tools).

    For a full signal (channels × samples) the noise is the one measured along the manoeuvre
    (:class:`~mfdi_core.fdi.noise_profile.NoiseProfile` from ``profile_runs`` HF runs at k*,
    channels correlated), the same weighting the local stage uses; else the noise model's one
    σ per channel.
    """
    from mfdi_core.fdi.identifiability import ObservedModel, crlb_sd
    from mfdi_core.fdi.noise_profile import NoiseProfile

    J = jacobian(k_true, step=step, realisations=realisations, encoding_map=observation,
                 params=params, workers=workers)
    spans = difference_spans(k_true, step)
    m = max(int(noise.reference_manoeuvres), 1)
    if profile_runs > 1 and hasattr(observation, "channels") \
            and hasattr(observation, "n_samples"):
        model = ObservedModel(observation, "hf", params, workers=workers)
        K = np.repeat(np.asarray(k_true, float)[None], int(profile_runs), axis=0)
        runs = model(K, REFERENCE_REALISATION - 1_000 - np.arange(int(profile_runs)))
        profile = NoiseProfile.measure(runs, len(observation.channels))
        W = profile.whitener(noise.model_realisations, noise.sensor_sd, 1,
                             noise.reference_switching, noise.baseline_share)
        return crlb_sd(profile.fisher(J, W, realisations, spans), m)
    chans = value_channels(observation, J.shape[0])
    sd = noise.value_sd(chans)
    v = jacobian_noise_var(chans, realisations, spans, noise)
    return crlb_sd(fisher_information(J, sd, v), max(int(noise.reference_manoeuvres), 1))


def measured_bound(k_true: np.ndarray, observation: Any, noise: NoiseModel, *,
                   params: Any = None, workers: int | None = None, runs: int = 160,
                   step: float = 0.01, profile_runs: int = 16, replicate_runs: int = 40
                   ) -> np.ndarray:
    """The bound at k* under the noise as the HF model makes it, not as a noise model says.

    ``runs`` HF runs of a folded-over design at ±``step`` around k* give J (regression), and
    ``replicate_runs`` runs at k* the covariance of the switching noise projected on the fault
    signatures; with the sensor noise and the reference's share of both, the covariance of the
    linear estimator B r (:func:`mfdi_core.fdi.fit_covariance.measured_covariance`):

        Cov = a · Cov(B e_run) + Cov(B e_sensor),   a = ρ/M + 1/R,

    which is the Cramér–Rao bound (JᵀΣ⁻¹J)⁻¹ when the noise beyond the per-sample model is
    fault-like (Σ = v I + J Σ_k Jᵀ; :func:`mfdi_core.fdi.design.projected_noise`) and an upper
    bound for it otherwise. Full signals are whitened by a noise profile from
    ``profile_runs`` runs at k*, as the local stage does; the design is in the local stage's fit
    coordinates (eccentricity Cartesian) and the covariance returns to fault coordinates by the
    delta method. Realisations below the references'.
    Returns the sd of every fault (7).
    """
    from mfdi_core.fdi.design import design_runs, regression_jacobian
    from mfdi_core.fdi.fit_coordinates import covariance_to_fault, model_in_fit_coordinates, to_fit
    from mfdi_core.fdi.fit_covariance import measured_covariance, reference_noise
    from mfdi_core.fdi.identifiability import ObservedModel, Realisations
    from mfdi_core.fdi.noise_profile import NoiseProfile

    k = np.asarray(k_true, float)
    u = to_fit(k)  # eccentricity as a Cartesian pair, as the local stage fits it
    model = ObservedModel(observation, "hf", params, workers=workers)
    m = max(int(noise.reference_manoeuvres), 1)
    R = int(noise.model_realisations)
    reals = Realisations(REFERENCE_REALISATION - 10_000_000)
    profiled = profile_runs > 1 and hasattr(observation, "channels") \
        and hasattr(observation, "n_samples")
    if profiled:
        K = np.repeat(k[None], int(profile_runs), axis=0)
        profile = NoiseProfile.measure(model(K, reals.take(int(profile_runs))),
                                       len(observation.channels))
        W = profile.whitener(R, noise.sensor_sd, m, noise.reference_switching,
                             noise.baseline_share)  # R = 0: exact

        def whitened(KK: np.ndarray, rr: np.ndarray) -> np.ndarray:
            return profile.apply(W, model(KK, rr))

        design = design_runs(model_in_fit_coordinates(whitened), u, step, runs, reals)
        sd = np.ones(design.S.shape[1])
        sw = profile.switching_var(W)
        share, draws = reference_noise(noise, R, design.S.shape[1])
        draws = None if draws is None else profile.apply(W, draws)
    else:
        design = design_runs(model_in_fit_coordinates(model), u, step, runs, reals)
        chans = value_channels(observation, design.S.shape[1])
        sd = noise.value_sd(chans)
        sw = np.array([noise.switching_sd ** 2 if c == "current"
                       else noise.phase_switching_sd ** 2 for c in chans])
        share, draws = reference_noise(noise, R, design.S.shape[1])
    J, g = regression_jacobian(design, u)
    # the noise from replicate runs at k* (a design's own residuals keep the signal's
    # nonlinear terms; :mod:`mfdi_core.fdi.design`)
    n_rep = max(int(replicate_runs), 2)
    S = np.asarray(model_in_fit_coordinates(whitened if profiled else model)(
        np.repeat(u[None], n_rep, axis=0), reals.take(n_rep)), float)
    cov = measured_covariance(J, sd, sw[:, None] * g[None, :], (S - S.mean(axis=0), n_rep - 1),
                              share, draws)
    return np.sqrt(np.maximum(np.diag(covariance_to_fault(u, cov)), 0.0))


@dataclass
class PeerResult:
    """Outcome of :func:`least_squares_peer`."""

    k: np.ndarray
    k_std: np.ndarray
    lf_k: np.ndarray
    hf_runs: int
    lf_runs: int
    chi2_ratio: float


class _BudgetSpentError(Exception):
    pass


def least_squares_peer(reference: np.ndarray, observation: Any, sd: np.ndarray,
                       hf_budget: int, lf_reference: np.ndarray | None = None,
                       params: Any = None, diff_step: float = 0.02) -> PeerResult:
    """Bounded TRF (``scipy.optimize.least_squares``) on the HF residual, from an LF start.

    The LF start fits the full monitored current (``lf_reference``, 1200 values) with the LF
    model from k = 0.1·1 (LF calls are cheap and not counted in the HF budget). The HF stage
    uses the deterministic HF run (realisation 0) as the model, as an engineer would, with
    two-point differences of relative step ``diff_step``; every HF run (Jacobian ones too)
    counts towards ``hf_budget``, and the best point seen when it is spent is the answer. Its
    sd is the Gauss–Newton covariance (JᵀJ)⁻¹ of the whitened residual at the answer.
    """
    from scipy.optimize import least_squares

    from mfdi_core.ema import simulate

    y = np.asarray(reference, float)
    man = observation.manoeuvre.split("@")[0]
    lf_runs = 0
    k0 = np.full(N_FAULTS, 0.1)
    if lf_reference is not None:
        def lf_res(k: np.ndarray) -> np.ndarray:
            nonlocal lf_runs
            lf_runs += 1
            run = simulate(np.clip(k, 0.0, 1.0), "lf", man, params=params)
            return (run.current - lf_reference) / 0.1

        k0 = least_squares(lf_res, k0, bounds=(0.0, 1.0), diff_step=diff_step,
                           max_nfev=80).x
    best: dict[str, Any] = {"cost": np.inf, "k": k0, "n": 0}

    def hf_res(k: np.ndarray) -> np.ndarray:
        if best["n"] >= hf_budget:
            raise _BudgetSpentError
        best["n"] += 1
        run = simulate(np.clip(k, 0.0, 1.0), "hf", man, params=params)
        r = (observe(run, observation) - y) / sd
        c = float(r @ r)
        if c < best["cost"]:
            best.update(cost=c, k=np.clip(k, 0.0, 1.0).copy())
        return r

    try:
        sol = least_squares(hf_res, k0, bounds=(0.0, 1.0), diff_step=diff_step,
                            max_nfev=hf_budget)
        J = sol.jac
        k_hat = np.clip(sol.x, 0.0, 1.0) if 2 * sol.cost <= best["cost"] else best["k"]
    except _BudgetSpentError:
        J = None
        k_hat = best["k"]
    k_std = np.full(N_FAULTS, np.nan)
    if J is not None:
        try:
            k_std = np.sqrt(np.maximum(np.diag(np.linalg.inv(J.T @ J)), 0.0))
        except np.linalg.LinAlgError:
            pass
    return PeerResult(k=k_hat, k_std=k_std, lf_k=k0, hf_runs=int(best["n"]),
                      lf_runs=lf_runs, chi2_ratio=best["cost"] / max(y.size - N_FAULTS, 1))
