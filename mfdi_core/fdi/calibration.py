"""Unit calibration: the identifiable nominal parameters of one actuator from healthy runs.

A bench unit is not the nominal parameter set (``docs/identifiability.md`` §6); uncorrected, the
difference reads as faults. Given M healthy manoeuvres y_1 … y_M (k = 0) in an observation
(a :class:`FullSignal`; ``mfdi calibrate`` uses the full I: the phase currents' commutation
edges make χ² rugged in the parameters — measured on a synthetic unit, χ²/ν along the straight
line from a stalled estimate to the truth went 1.23, 1.13, 1.29, 1.06, 0.92 with the phases and
fell monotonically, 1.10 → 0.89, on I alone), the unit's
parameters are p_i = p_i⁰ (1 + θ_i), θ the relative deviations of a candidate set
(:data:`CANDIDATES`), and

    ȳ = (1/M) Σ_m y_m = μ(θ) + ε,    ε ~ N(0, Σ),    Σ = diag(s_c²/M + σ_sw,c²/R),

μ(θ) the expected HF signal at k = 0 (mean of R runs in fresh switching realisations,
:func:`~mfdi_core.fdi.identifiability.expected`), s_c² the reference noise of channel class c
(switching + sensor), *measured* as the pooled scatter of the M manoeuvres about their mean
when M ≥ 2 (:func:`measured_noise`; else the :class:`NoiseModel`), σ_sw the switching noise
of the R-run model mean.

1. **Which parameters** (:func:`~mfdi_core.fdi.parameter_selection.select_identifiable`).
   J = ∂μ/∂θ of every candidate at θ = 0 (central differences, step :data:`STEP`,
   :func:`central_jacobian`); backward elimination on the Cramér–Rao sd and correlations of θ
   (:mod:`mfdi_core.fdi.parameter_selection`). The dropped parameters stay nominal: the
   healthy current cannot tell them apart.
2. **Fit** (:class:`~mfdi_core.fdi.parameter_fit.ParameterFit`; not the local stage's bounded
   Gauss–Newton, :mod:`mfdi_core.fdi.gauss_newton` says why). Gauss–Newton /
   Levenberg–Marquardt on the whitened residual r(θ) = Σ^{-1/2} (ȳ − μ̂(θ)), from θ = 0,
   within the bounds:
   Δ = (F_c + λ diag F_c)⁻¹ Jᵀ Σ⁻¹ (ȳ − μ̂(c)), λ = 0, 0.1, 1, 10 until the measured
   χ² = ||r||² falls, with F_c the Fisher information without the J-noise term (a noisy J otherwise
   shortens the steps along the weak directions) and J pooled, runs-weighted, over every centre
   within one step (per parameter ``STEP_PER_SD`` Cramér–Rao sd, within [``MIN_STEP``, :data:`STEP`]
   of :mod:`~mfdi_core.fdi.parameter_fit`); stopped when every |Δ_i| is below its sd, after
   ``max_iter`` iterations, or when no step helps even with a J of twice the final runs. A last
   linearised step with the best J is kept if a fresh χ² confirms it. (``least_squares`` would
   difference the noisy μ̂ itself, or judge its trust region on noisy χ² ratios; the explicit
   iteration keeps the HF runs few and fixed.) Then a **score test** at θ̂ for every parameter left
   nominal: the χ² its column (J at nominal, orthogonalised against the kept ones) could remove,
   ((gᵀr)² / gᵀg, 1 expected when it is not needed); above :data:`SCORE_LIMIT`, the largest is added
   back (if its correlations stay below ``max_corr``) and the fit repeated, at most
   :data:`MAX_ADDED` times.
3. **Uncertainty** (Laplace, Kay 1993 eq. 3.30): Cov(θ̂) = (Jᵀ Σ⁻¹ J)⁻¹ · max(1, χ²/ν),
   ν = n − p, J re-measured at θ̂ with more runs; the Birge factor χ²/ν inflates the sd when
   the residual is not at the noise level (model-form error the kept parameters cannot absorb).
   sd(p_i) = p_i⁰ sd(θ_i).
4. **Adequacy** χ²/ν at θ̂ against the noise measured there (R_a runs give μ̂ and σ̂_sw,c², as
   :meth:`LocalStage.adequacy_at`), and the unit's **sensor noise** s_sensor,c² =
   max(0, s_c² − σ̂_sw,c²): what the diagnosis's noise model needs besides the switching.
5. **Held-out adequacy** (:func:`held_out_adequacy`, M ≥ 2): each manoeuvre y_m against the
   calibration fitted without it, θ̂₋ₘ = θ̂ + F⁻¹ Jᵀ W (ȳ₋ₘ − ȳ) (leave-one-out, linearised at
   θ̂: one Gauss–Newton step with the J measured there; the shift is of the order of θ's sd,
   where μ is linear), χ²/n_m = mean_j (y_mj − μ̂_j − (J Δθ_m)_j)² / (s_c² + σ̂_sw,c²/R_a).
   A healthy unit gives 1 + (its model discrepancy / its noise)² whatever M; a manoeuvre the
   others do not explain (a fault in one of them) stands out, where the mean's χ² dilutes it
   by 1/M. With M = 1 there is neither a measured noise nor a manoeuvre to check on
   (:func:`mfdi_core.bags.calibration.refusals` refuses it).

Files (:meth:`Calibration.write`): ``unit.yaml`` (every ``EMAParameters`` key, read by
:meth:`EMAParameters.from_yaml` unchanged; a comment header lists the calibrated parameters
with their sd and the ones left nominal), ``unit.calibration.json`` (the side-car: the same
as data, plus the noise estimates and the parameter hash), and — written by ``mfdi calibrate``
— ``unit.map.json``, the encoding map built with the unit's parameters (the unit's files:
:mod:`mfdi_core.fdi.unit`).
"""
from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash
from mfdi_core.fdi.fit_covariance import inverse_information
from mfdi_core.fdi.identifiability import (
    NoiseModel,
    Realisations,
    fisher_information,
    jacobian_noise_var,
    measured_noise,
    value_channels,
)
from mfdi_core.fdi.parameter_fit import CalibrationData, ParameterFit
from mfdi_core.fdi.parameter_model import CANDIDATES, usable_candidates
from mfdi_core.fdi.parameter_selection import (
    MAX_CORR,
    MAX_REL_SD,
    Selection,
    crlb_correlation,
)
from mfdi_core.fdi.unit import unit_files

#: Relative central-difference step of J (5 %: large against the switching floor, small
#: against the curvature of μ in a parameter).
STEP = 0.05
#: Score test of a parameter left nominal, at the estimate: the χ² it would remove (1 expected
#: under "not needed"); above SCORE_LIMIT it is added back and the fit repeated, at most
#: MAX_ADDED times [A: 5 sd of a χ²_1 score, a few candidates tested].
SCORE_LIMIT = 25.0
MAX_ADDED = 3



@dataclass
class Calibration:
    """Outcome of :func:`calibrate` (JSON through :meth:`to_dict`, files through :meth:`write`)."""

    params: EMAParameters
    nominal: EMAParameters
    names: tuple[str, ...]
    theta: np.ndarray
    theta_sd: np.ndarray
    corr: np.ndarray
    selection: Selection
    chi2: float
    dof: int
    chi2_start: float
    reference_sd: dict[str, float]
    switching_sd: dict[str, float]
    sensor_sd: dict[str, float]
    manoeuvres: int
    runs: int
    wall_s: float
    iterations: int
    stop_reason: str
    sources: list[str] = field(default_factory=list)
    #: χ² (noise model of the fit) at the start and after every accepted step
    path: list[float] = field(default_factory=list)
    #: the healthy baseline at the calibrated parameters (:mod:`mfdi_core.fdi.baseline`)
    baseline: Any = None
    #: the unit's design the calibration started from (:class:`~mfdi_core.fdi.unit.UnitDesign`
    #: as JSON; None: the nominal set)
    design: dict[str, Any] | None = None
    #: why the calibration was refused (:func:`mfdi_core.bags.calibration.refusals`) when it was
    #: written anyway (``--force``); written first in the header and in the side-car
    forced: list[str] = field(default_factory=list)
    #: held-out adequacy χ²/n of each manoeuvre (step 5; empty when M = 1)
    held_out: list[float] = field(default_factory=list)
    #: the manoeuvres' ids, in the order of ``held_out`` (set by the caller that knows them)
    manoeuvre_ids: list[int] = field(default_factory=list)
    #: the unit's zero of the fault laws (:mod:`mfdi_core.fdi.zero_point`), set by the caller
    zero_point: Any = None

    @property
    def chi2_ratio(self) -> float:
        """χ²/ν at the estimate against the noise measured there (≈ 1: the data explained)."""
        return self.chi2 / max(self.dof, 1)

    #: observed values per channel class (weights of :attr:`sensor_noise`)
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def sensor_noise(self) -> float:
        """One sensor sd for the :class:`NoiseModel`: RMS over the observed values."""
        w = {c: self.counts.get(c, 1) for c in self.sensor_sd}
        return float(np.sqrt(sum(w[c] * self.sensor_sd[c] ** 2 for c in w) / sum(w.values())))

    def values(self) -> dict[str, float]:
        """Calibrated parameter → value."""
        return {n: float(getattr(self.params, n)) for n in self.names}

    def sd(self) -> dict[str, float]:
        """Calibrated parameter → absolute sd."""
        return {n: abs(float(getattr(self.nominal, n))) * float(s)
                for n, s in zip(self.names, self.theta_sd, strict=True)}

    def to_dict(self) -> dict[str, Any]:
        """The side-car content (plain JSON)."""
        nominal_kept = [n for n in self.selection.candidates if n not in self.names]
        return {
            "format": "mfdi-unit-calibration", "format_version": 1,
            "parameter_hash": parameter_hash(self.params),
            "nominal_parameter_hash": parameter_hash(self.nominal),
            "calibrated": {n: {"value": self.values()[n], "sd": self.sd()[n],
                               "nominal": float(getattr(self.nominal, n)),
                               "relative": float(t), "relative_sd": float(s)}
                           for n, t, s in zip(self.names, self.theta, self.theta_sd,
                                              strict=True)},
            "correlation": np.round(self.corr, 4).tolist(),
            "left_nominal": {n: self.selection.dropped.get(n, "") for n in nominal_kept},
            "selection": self.selection.to_dict(),
            "fit": {"chi2": self.chi2, "dof": self.dof, "chi2_ratio": self.chi2_ratio,
                    "p_value": float(stats.chi2.sf(self.chi2, self.dof)),
                    "chi2_ratio_nominal": self.chi2_start / max(self.dof, 1),
                    "iterations": self.iterations, "stop_reason": self.stop_reason,
                    "chi2_path": [float(v) for v in self.path],
                    "hf_runs": self.runs, "wall_s": self.wall_s,
                    "held_out_chi2_ratio": [float(v) for v in self.held_out],
                    "held_out_manoeuvre_ids": [int(i) for i in self.manoeuvre_ids]},
            "noise": {"reference_sd": self.reference_sd, "switching_sd": self.switching_sd,
                      "sensor_sd": self.sensor_sd, "sensor_noise": self.sensor_noise},
            "manoeuvres": self.manoeuvres, "sources": list(self.sources),
            "baseline": None if self.baseline is None else self.baseline.to_dict(),
            "design": self.design, "forced": list(self.forced),
            "zero_point": None if self.zero_point is None else self.zero_point.to_dict(),
        }

    def header(self) -> str:
        """The YAML comment header: what was calibrated, with sd, and what stayed nominal."""
        d = self.to_dict()
        lines = [f"# FORCED (--force): written although refused: {why}" for why in self.forced]
        lines += [f"# mfdi unit calibration ({time.strftime('%Y-%m-%d', time.gmtime())}): "
                  f"{self.manoeuvres} healthy manoeuvres of {', '.join(self.sources) or '-'}"]
        if self.design is not None:
            lines.append(f"# design {self.design['source']} (fixed): " + ", ".join(
                f"{n} = {v:g}" for n, v in self.design["fixed"].items()))
        lines.append("# calibrated (value +- sd, deviation from the design or nominal):")
        for n, c in d["calibrated"].items():
            lines.append(f"#   {n}: {c['value']:.6g} +- {c['sd']:.2g}  "
                         f"({100 * c['relative']:+.2f} % +- {100 * c['relative_sd']:.2f} %)")
        lines.append("# left at the design or nominal value (fixed, or not told apart by the "
                     "healthy current):")
        for n, why in d["left_nominal"].items():
            lines.append(f"#   {n}: {why}")
        f = d["fit"]
        lines.append(f"# fit: chi2/nu {f['chi2_ratio']:.3f} (nominal set "
                     f"{f['chi2_ratio_nominal']:.3f}), {f['hf_runs']} HF runs; sensor noise "
                     f"{self.sensor_noise:.4f} A")
        if self.baseline is not None:
            lines.append(f"# healthy baseline: {self.baseline.summary()}")
        if self.zero_point is not None:
            lines.append(f"# zero of the fault laws: {self.zero_point.summary()}")
        if self.held_out:
            lines.append("# held-out adequacy chi2/n per manoeuvre (leave-one-out): "
                         + ", ".join(f"{v:.3g}" for v in self.held_out))
        lines.append("# side-car: <this file's stem>.calibration.json; the unit's encoding map: "
                     "<stem>.map.json")
        return "\n".join(lines) + "\n"

    def write(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``path`` (the YAML) and its side-car; returns both paths."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(self.header() + self.params.to_yaml(), encoding="utf-8")
        side = unit_files(p)["calibration"]
        side.write_text(json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n",
                        encoding="utf-8")
        return p, side


def calibrate(Y: np.ndarray, observation: Any, *, base: EMAParameters | None = None,
              candidates: Sequence[str] = CANDIDATES, sensor_sd: float = 0.02,
              model_runs: int = 4, jacobian_runs: int = 4, final_jacobian_runs: int = 8,
              adequacy_runs: int = 8, max_iter: int = 4, step: float = STEP,
              max_rel_sd: float = MAX_REL_SD, max_corr: float = MAX_CORR,
              workers: int | None = None, seed: int = 0,
              sources: Sequence[str] = (), fixed: Sequence[str] = ()) -> Calibration:
    """Calibrate the unit behind the healthy manoeuvres ``Y`` (M × n, in ``observation``).

    Module doc, steps 1–4. ``sensor_sd`` is used only when M = 1 (no measured scatter).
    ``base`` is the unit's design (nominal by default); the candidates it ``fixed``, and those
    at 0 in it, stay as they are (:func:`~mfdi_core.fdi.parameter_model.usable_candidates`).
    HF runs: 2·p_c·``jacobian_runs`` (selection, p_c candidates) + per iteration
    2·p·``jacobian_runs`` + ``model_runs`` + 2·p·``final_jacobian_runs`` + ``adequacy_runs``.
    """
    t0 = time.perf_counter()
    Y = np.atleast_2d(np.asarray(Y, float))
    M, n = Y.shape
    if not np.all(np.isfinite(Y)):
        raise ValueError("the healthy manoeuvres contain NaN/inf values")
    chans = value_channels(observation)
    if len(chans) != n:
        raise ValueError(f"each manoeuvre has {n} values, the observation {len(chans)}")
    base = default_parameters() if base is None else base
    nm = NoiseModel(sensor_sd=float(sensor_sd))
    if M >= 2:
        ref_sd = measured_noise(Y, chans)
    else:
        ref_sd = {c: float(np.sqrt((nm.switching_sd if c == "current" else
                                    nm.phase_switching_sd) ** 2 + sensor_sd ** 2))
                  for c in set(chans)}
    data = CalibrationData(y=Y.mean(axis=0), chans=chans, manoeuvres=M, base=base,
                 observation=observation, workers=workers, noise=nm, sensor_sd=float(sensor_sd),
                 ref_sd=ref_sd, reals=Realisations(10_000 + 1_000_000 * int(seed)),
                 model_runs=model_runs, jacobian_runs=jacobian_runs,
                 final_jacobian_runs=final_jacobian_runs, adequacy_runs=adequacy_runs,
                 max_iter=max_iter, step=step, max_corr=max_corr)
    # 1. which parameters: J of every candidate at θ = 0
    usable, skipped = usable_candidates(base, candidates, fixed)
    if not usable:
        raise ValueError(f"no candidate parameter to calibrate: {skipped}")
    sel, full_runs = data.select(usable, max_rel_sd)
    sel.candidates = sel.candidates + tuple(skipped)
    sel.dropped.update(skipped)
    if not sel.kept:
        raise ValueError("no candidate parameter is identifiable from these manoeuvres "
                         f"(relative Cramér–Rao sd: {sel.rel_sd_all})")
    fit, chi2_start, fit_runs = _fit_with_score_test(data, sel)
    cal = _calibration(data, sel, fit, chi2_start=chi2_start, runs=full_runs + fit_runs,
                       wall_s=0.0, sources=sources)
    if M >= 2:
        cal.held_out = held_out_adequacy(Y, fit, data, cal.switching_sd)
    cal.wall_s = time.perf_counter() - t0
    return cal


def held_out_adequacy(Y: np.ndarray, fit: ParameterFit, data: CalibrationData,
                      switching_sd: dict[str, float]) -> list[float]:
    """Step 5: χ²/n of each manoeuvre y_m against the calibration fitted without it.

    θ̂₋ₘ − θ̂ = (Jᵀ W J)⁻¹ Jᵀ W (ȳ₋ₘ − ȳ), ȳ₋ₘ − ȳ = (ȳ − y_m)/(M − 1) (one Gauss–Newton step
    from θ̂, J pooled at θ̂, W = Σ⁻¹ of the fit; leave-one-out cross-validation, Stone 1974,
    linearised: exact where μ is linear over the shift, a few sd of θ), and
    χ²/n_m = mean_j r_mj² / (s_c,₋ₘ² + σ̂_sw,c²/R_a), r_m = y_m − μ̂(θ̂) − J (θ̂₋ₘ − θ̂),
    s_c,₋ₘ the noise of one manoeuvre measured on the *others* (:func:`measured_noise` of the
    M − 1; of all M when M = 2), R_a the replicate runs of μ̂ at θ̂. Measured without m, a faulted
    manoeuvre among healthy ones does not hide in a scatter it inflates itself: on a simulated
    unit (3 healthy manoeuvres and one with a 0.12 short circuit) the pooled scatter rose from
    0.071 to 0.111 A and the in-sample χ²/ν *fell* to 0.52.

    The step uses Jᵀ W J as it is, not the Fisher information with the J-noise term taken out
    (the fit's): that inverse amplifies J's own noise along the weak directions, and the
    "refit" then moves by noise — measured on the healthy bench unit (6 manoeuvres, 10
    parameters): χ²/n 1.34–2.81 with it against 1.19–1.49 with Jᵀ W J, which is what the plain
    residual y_m − μ̂ gives (1.18–1.48: with p = 10 of n = 1200 values a manoeuvre moves θ̂
    little)."""
    Y = np.atleast_2d(np.asarray(Y, float))
    M = Y.shape[0]
    if M < 2:
        raise ValueError("a held-out check needs at least 2 manoeuvres")
    J, _ = fit.pooled()
    sd = data.sd_fit
    F = fisher_information(J, sd)
    mu = fit.S.mean(axis=0)
    ch = data.chans
    ybar = Y.mean(axis=0)
    out = []
    for m, y_m in enumerate(Y):
        ref = measured_noise(np.delete(Y, m, axis=0), ch) if M >= 3 else data.ref_sd
        var = np.array([ref[c] ** 2 + switching_sd[c] ** 2 / fit.S.shape[0] for c in ch])
        g = J.T @ (((ybar - y_m) / (M - 1)) / sd ** 2)
        d = np.linalg.lstsq(F, g, rcond=None)[0]
        r = y_m - mu - J @ d
        out.append(float(np.mean(r ** 2 / var)))
    return out


def _fit_with_score_test(data: CalibrationData, sel: Selection) -> tuple[ParameterFit, float, int]:
    """Step 2 with the score test: fit the kept parameters, add back the parameter left
    nominal whose score is largest above :data:`SCORE_LIMIT` (if its correlations stay below
    ``max_corr``) and refit, at most :data:`MAX_ADDED` times. Returns the last fit, χ² at
    nominal and the HF runs of every fit."""
    chi2_start = None
    added: dict[str, float] = {}
    names = sel.kept
    c_init = np.zeros(len(names))
    runs = 0
    while True:
        fit = ParameterFit(data, sel, names, c_init)
        fit.iterate()
        fit.confirm()
        if chi2_start is None:
            chi2_start = fit.path[0]
        runs += fit.model.runs
        best, best_score = _best_score(data, fit, names)
        if best is None or len(added) >= MAX_ADDED:
            return fit, chi2_start, runs
        added[best] = best_score
        sel.dropped[best] += f"; added back: score Δχ² {best_score:.0f} > {SCORE_LIMIT:g} at θ̂"
        names = tuple(list(names) + [best])
        c_init = np.concatenate([fit.c, [0.0]])


def _best_score(data: CalibrationData, fit: ParameterFit, names: tuple[str, ...]
                ) -> tuple[str | None, float]:
    """Score test of every parameter left nominal at θ̂: the χ² it could remove, with J at
    nominal orthogonalised against the kept columns [A: a candidate above SCORE_LIMIT whose
    |C| stays below max_corr]; the best such parameter (None) and its score."""
    sd_fit, Jc, jv_c, cands = data.sd_fit, data.Jc, data.jv_c, data.cands
    r = (data.y - fit.S.mean(axis=0)) / sd_fit
    Q, _ = np.linalg.qr(fit.pooled()[0] / sd_fit[:, None])
    best, best_score = None, SCORE_LIMIT
    for j, nm_ in enumerate(cands):
        if nm_ in names:
            continue
        g = Jc[:, j] / sd_fit
        g = g - Q @ (Q.T @ g)
        gg = float(g @ g) - float(np.sum(jv_c[:, j] / sd_fit ** 2))
        if gg <= 0:
            continue
        score = float(g @ r) ** 2 / gg
        if score > best_score:
            ii = [cands.index(x) for x in names] + [j]
            _, corr_t = crlb_correlation(fisher_information(Jc[:, ii], sd_fit, jv_c[:, ii]))
            if np.max(np.abs(corr_t - np.eye(len(ii)))) <= data.max_corr:
                best, best_score = nm_, score
    return best, best_score


def _calibration(data: CalibrationData, sel: Selection, fit: ParameterFit, *, chi2_start: float,
                 runs: int, wall_s: float, sources: Sequence[str]) -> Calibration:
    """Steps 3–4 at θ̂: the switching noise measured by the replicate runs there, χ²/ν
    against it, the unit's sensor noise, and the Laplace covariance with the Birge factor."""
    y, chans, M, S, c = data.y, data.chans, data.manoeuvres, fit.S, fit.c
    var = S.var(axis=0, ddof=1)
    ch = np.asarray(chans)
    sw_hat = {cl: float(np.sqrt(var[ch == cl].mean())) for cl in np.unique(ch)}
    sd_a = data.noise_sd(data.adequacy_runs, sw_hat)
    chi2_hat = float(np.sum(((y - S.mean(axis=0)) / sd_a) ** 2))
    dof = y.size - len(fit.names)
    ref_sd = data.ref_sd
    sensor = {cl: float(np.sqrt(max(0.0, ref_sd[cl] ** 2 - sw_hat[cl] ** 2)))
              for cl in ref_sd} if M >= 2 else {cl: float(data.sensor_sd) for cl in ref_sd}
    span = np.clip(c + fit.h, fit.lo, fit.hi) - np.clip(c - fit.h, fit.lo, fit.hi)
    nm = data.noise
    nm_hat = replace(nm, switching_sd=sw_hat.get("current", nm.switching_sd),
                     phase_switching_sd=sw_hat.get("phase", nm.phase_switching_sd))
    Jf, runs_f = fit.pooled()
    jv = jacobian_noise_var(chans, runs_f, span, nm_hat)
    F = fisher_information(Jf, data.noise_sd(data.model_runs, sw_hat), jv)
    cov = inverse_information(F) * max(1.0, chi2_hat / max(dof, 1))
    s_theta = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(s_theta, s_theta)
    counts = {cl: int(np.sum(ch == cl)) for cl in np.unique(ch)}
    return Calibration(params=fit.model.params_at(c), nominal=data.base, names=fit.names,
                       theta=c, theta_sd=s_theta, corr=corr, selection=sel, chi2=chi2_hat,
                       dof=dof, chi2_start=chi2_start, reference_sd=ref_sd, switching_sd=sw_hat,
                       sensor_sd=sensor, manoeuvres=M, runs=runs, wall_s=wall_s,
                       iterations=fit.it, stop_reason=fit.stop, sources=list(sources),
                       counts=counts, path=fit.path)
