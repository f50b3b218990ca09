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

1. **Which parameters** (:func:`select_identifiable`). J = ∂μ/∂θ of every candidate at θ = 0
   (central differences, step :data:`STEP`, :func:`central_jacobian`); Fisher information
   F = Jᵀ Σ⁻¹ J with the J-noise correction (:func:`fisher_information`); Cramér–Rao sd of θ_i
   sqrt((F⁻¹)_ii) and correlations C_ij = (F⁻¹)_ij / (sd_i sd_j). Backward elimination: while
   some kept θ_i has sd > ``max_rel_sd`` or |C_ij| > ``max_corr``, drop the one of largest sd
   (of the most correlated pair, if that is the reason) and recompute on the rest. The dropped
   parameters stay nominal: the healthy current cannot tell them apart.
2. **Fit** (:func:`calibrate`). Gauss–Newton / Levenberg–Marquardt on the whitened residual
   r(θ) = Σ^{-1/2} (ȳ − μ̂(θ)), from θ = 0, within the bounds:
   Δ = (F_c + λ diag F_c)⁻¹ Jᵀ Σ⁻¹ (ȳ − μ̂(c)), λ = 0, 0.1, 1, 10 until the measured
   χ² = ||r||² falls, with F_c the Fisher information without the J-noise term (a noisy J
   otherwise shortens the steps along the weak directions) and J pooled, runs-weighted, over
   every centre within one step (per parameter :data:`STEP_PER_SD` Cramér–Rao sd, within
   [:data:`MIN_STEP`, :data:`STEP`]); stopped when every |Δ_i| is below its sd, after
   ``max_iter`` iterations, or when no step helps even with a J of twice the final runs. A last
   linearised step with the best J is kept if a fresh χ² confirms it. (``least_squares`` would
   difference the noisy μ̂ itself, or judge its trust region on noisy χ² ratios; the explicit
   iteration keeps the HF runs few and fixed.) Then a **score test** at θ̂ for every
   parameter left nominal: the χ² its column (J at nominal, orthogonalised against the kept
   ones) could remove, ((gᵀr)² / gᵀg, 1 expected when it is not needed); above
   :data:`SCORE_LIMIT`, the largest is added back (if its correlations stay below
   ``max_corr``) and the fit repeated, at most :data:`MAX_ADDED` times.
3. **Uncertainty** (Laplace, Kay 1993 eq. 3.30): Cov(θ̂) = (Jᵀ Σ⁻¹ J)⁻¹ · max(1, χ²/ν),
   ν = n − p, J re-measured at θ̂ with more runs; the Birge factor χ²/ν inflates the sd when
   the residual is not at the noise level (model-form error the kept parameters cannot absorb).
   sd(p_i) = p_i⁰ sd(θ_i).
4. **Adequacy** χ²/ν at θ̂ against the noise measured there (R_a runs give μ̂ and σ̂_sw,c², as
   :meth:`LocalStage.adequacy_at`), and the unit's **sensor noise** s_sensor,c² =
   max(0, s_c² − σ̂_sw,c²): what the diagnosis's noise model needs besides the switching.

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
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash
from mfdi_core.fdi.identifiability import (
    NoiseModel,
    Realisations,
    central_jacobian,
    expected,
    fisher_information,
    jacobian_noise_var,
    measured_noise,
    observe,
    value_channels,
)
from mfdi_core.fdi.unit import unit_files

#: Candidate parameters [A]: every electrical, mechanical and load parameter of §2 that a
#: manufacturing or temperature tolerance moves (not the controller gains, which are software,
#: nor the F-16 coefficients, nor numerics and fault-mapping constants).
CANDIDATES: tuple[str, ...] = ("r0", "l0", "ke0", "hyst_band", "jm", "cm", "fs0", "fd0", "kt",
                               "ct", "backlash0", "efficiency", "ju", "cu", "hinge_hq",
                               "c_h_alpha")
#: (The hinge moment is Hq (C_hα α + C_hδ δ): of Hq, C_hα, C_hδ only the two products act, so
#: hinge_hq and c_h_alpha span the load; c_h_delta would make the set exactly degenerate.)
#: Relative central-difference step of J (5 %: large against the switching floor, small
#: against the curvature of μ in a parameter).
STEP = 0.05
#: Bounds of a relative deviation θ_i (a unit more than 50 % off nominal is another design).
MAX_DEVIATION = 0.5
#: Selection thresholds [A]: relative Cramér–Rao sd (with the M manoeuvres of the data) and
#: correlation above which a parameter is not told apart from the others. Measured on a
#: synthetic unit (4 manoeuvres, I only, 15 candidates): at 2 % / 0.95, 10 were kept and the
#: fit wandered along the ill-conditioned directions (cu +50 %, χ²/ν 2.0 after 6 iterations);
#: at 0.5 % / 0.9, 4 were kept and χ²/ν reached 0.85. A tolerance of several percent is only
#: worth calibrating if the data pin it to a fraction of a percent.
MAX_REL_SD = 0.005
MAX_CORR = 0.9
#: Score test of a parameter left nominal, at the estimate: the χ² it would remove (1 expected
#: under "not needed"); above SCORE_LIMIT it is added back and the fit repeated, at most
#: MAX_ADDED times [A: 5 sd of a χ²_1 score, a few candidates tested].
SCORE_LIMIT = 25.0
MAX_ADDED = 3
#: The fit's central-difference step per parameter, in its Cramér–Rao sd, within
#: [MIN_STEP, STEP] (relative).
STEP_PER_SD = 300.0
MIN_STEP = 0.002


def deviation_bounds(base: EMAParameters, names: Sequence[str],
                     limit: float = MAX_DEVIATION) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of θ_i = p_i/p_i⁰ − 1: ±``limit``, cut where a parameter's allowed range ends."""
    meta = {f.name: f.metadata for f in fields(EMAParameters)}
    lo = np.full(len(names), -float(limit))
    hi = np.full(len(names), float(limit))
    for i, n in enumerate(names):
        if n not in meta:
            raise ValueError(f"unknown parameter {n!r}; candidates are EMAParameters fields "
                             f"such as {', '.join(CANDIDATES)}")
        v = float(getattr(base, n))
        if v == 0 or not np.isfinite(v):
            raise ValueError(f"parameter {n} = {v} of the base set: a relative deviation needs "
                             "a finite value other than 0")
        top = meta[n].get("hi")
        if top is not None and v > 0:  # stay inside the allowed range (e.g. efficiency <= 1)
            hi[i] = min(hi[i], float(top) / v - 1.0 - 1e-9)
    return lo, hi


def _simulate_observed(item: tuple) -> np.ndarray:
    """Worker: one HF run at (k, params, realisation), observed (top level, so it pickles)."""
    from mfdi_core.ema import simulate

    k, manoeuvre, params, realisation, observation = item
    r = simulate(k, "hf", manoeuvre, params=params, realisation=int(realisation))
    return observe(r, observation)


class ParameterModel:
    """``model(Θ (m, p), realisations (m,)) -> (m, n)``: the observed HF signal at k with the
    parameters ``base`` deviated by θ (relative) in ``names``: a
    :data:`~mfdi_core.fdi.identifiability.RealisationModel` in θ instead of k."""

    def __init__(self, observation: Any, names: Sequence[str],
                 base: EMAParameters | None = None, k: Sequence[float] | None = None,
                 workers: int | None = None) -> None:
        self.observation = observation
        self.names = tuple(names)
        self.base = default_parameters() if base is None else base
        self.k = np.zeros(7) if k is None else np.asarray(k, float)
        self.manoeuvre = observation.manoeuvre.split("@")[0]
        self.workers = workers
        self.runs = 0

    def params_at(self, theta: Sequence[float]) -> EMAParameters:
        """The parameter set at relative deviations θ."""
        th = np.asarray(theta, float).ravel()
        if th.size != len(self.names):
            raise ValueError(f"theta has {th.size} values for {len(self.names)} parameters")
        return replace(self.base, **{n: float(getattr(self.base, n)) * (1.0 + float(t))
                                     for n, t in zip(self.names, th, strict=True)})

    def __call__(self, Theta: np.ndarray, realisations: Sequence[int] | np.ndarray
                 ) -> np.ndarray:
        from mfdi_core.parallel import map_ordered

        Th = np.atleast_2d(np.asarray(Theta, float))
        items = [(self.k, self.manoeuvre, self.params_at(th), int(r), self.observation)
                 for th, r in zip(Th, np.asarray(realisations).ravel(), strict=True)]
        self.runs += len(items)
        return np.array(map_ordered(_simulate_observed, items, workers=self.workers))


def _per_value(sd_by_class: dict[str, float], channels: Sequence[str]) -> np.ndarray:
    return np.array([sd_by_class[c] for c in channels], float)


@dataclass
class Selection:
    """Outcome of :func:`select_identifiable`: kept and dropped parameters with the reasons."""

    candidates: tuple[str, ...]
    kept: tuple[str, ...]
    dropped: dict[str, str]
    rel_sd_all: dict[str, float]
    rel_sd_kept: dict[str, float]
    corr_kept: np.ndarray
    max_rel_sd: float
    max_corr: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON."""
        return {"candidates": list(self.candidates), "kept": list(self.kept),
                "dropped": dict(self.dropped), "rel_crlb_sd_all": self.rel_sd_all,
                "rel_crlb_sd_kept": self.rel_sd_kept,
                "corr_kept": np.round(self.corr_kept, 4).tolist(),
                "max_rel_sd": self.max_rel_sd, "max_corr": self.max_corr}


def _crlb(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(F)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    corr = np.where(np.isfinite(corr), corr, 1.0)
    return sd, corr


def select_identifiable(J: np.ndarray, sd: np.ndarray, names: Sequence[str], *,
                        jacobian_noise: np.ndarray | None = None,
                        max_rel_sd: float = MAX_REL_SD, max_corr: float = MAX_CORR
                        ) -> Selection:
    """Backward elimination on the Cramér–Rao sd and correlations of θ (module doc, step 1).

    ``J`` (n × p) is ∂μ/∂θ, ``sd`` the per-value noise of the data the fit will see (so the
    bound includes the M manoeuvres), ``jacobian_noise`` the per-value variance of J's columns.
    """
    names = tuple(names)
    JJ = np.asarray(J, float)
    jv = None if jacobian_noise is None else np.asarray(jacobian_noise, float)
    keep = list(range(len(names)))
    dropped: dict[str, str] = {}

    def bound(idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        F = fisher_information(JJ[:, idx], sd, None if jv is None else jv[:, idx])
        return _crlb(F)

    sd_all, _ = bound(keep)
    while keep:
        s, corr = bound(keep)
        off = np.abs(corr - np.eye(len(keep)))
        worst = int(np.argmax(s))
        if s[worst] > max_rel_sd:
            dropped[names[keep[worst]]] = (f"relative Cramér–Rao sd {s[worst]:.3g} > "
                                           f"{max_rel_sd:g} with the others kept")
        elif len(keep) > 1 and off.max() > max_corr:
            i, j = np.unravel_index(int(np.argmax(off)), off.shape)
            worst = int(i if s[i] >= s[j] else j)
            other = int(j if worst == i else i)
            dropped[names[keep[worst]]] = (f"correlation {corr[i, j]:+.3f} with "
                                           f"{names[keep[other]]} (|C| > {max_corr:g})")
        else:
            break
        keep.pop(worst)
    s, corr = bound(keep) if keep else (np.zeros(0), np.zeros((0, 0)))
    return Selection(candidates=names, kept=tuple(names[i] for i in keep), dropped=dropped,
                     rel_sd_all={n: float(v) for n, v in zip(names, sd_all, strict=True)},
                     rel_sd_kept={names[i]: float(v) for i, v in zip(keep, s, strict=True)},
                     corr_kept=corr, max_rel_sd=float(max_rel_sd), max_corr=float(max_corr))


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
                    "hf_runs": self.runs, "wall_s": self.wall_s},
            "noise": {"reference_sd": self.reference_sd, "switching_sd": self.switching_sd,
                      "sensor_sd": self.sensor_sd, "sensor_noise": self.sensor_noise},
            "manoeuvres": self.manoeuvres, "sources": list(self.sources),
            "baseline": None if self.baseline is None else self.baseline.to_dict(),
        }

    def header(self) -> str:
        """The YAML comment header: what was calibrated, with sd, and what stayed nominal."""
        d = self.to_dict()
        lines = [f"# mfdi unit calibration ({time.strftime('%Y-%m-%d', time.gmtime())}): "
                 f"{self.manoeuvres} healthy manoeuvres of {', '.join(self.sources) or '-'}",
                 "# calibrated (value +- sd, deviation from nominal):"]
        for n, c in d["calibrated"].items():
            lines.append(f"#   {n}: {c['value']:.6g} +- {c['sd']:.2g}  "
                         f"({100 * c['relative']:+.2f} % +- {100 * c['relative_sd']:.2f} %)")
        lines.append("# left nominal (the healthy current does not tell them apart):")
        for n, why in d["left_nominal"].items():
            lines.append(f"#   {n}: {why}")
        f = d["fit"]
        lines.append(f"# fit: chi2/nu {f['chi2_ratio']:.3f} (nominal set "
                     f"{f['chi2_ratio_nominal']:.3f}), {f['hf_runs']} HF runs; sensor noise "
                     f"{self.sensor_noise:.4f} A")
        if self.baseline is not None:
            lines.append(f"# healthy baseline: {self.baseline.summary()}")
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
              sources: Sequence[str] = ()) -> Calibration:
    """Calibrate the unit behind the healthy manoeuvres ``Y`` (M × n, in ``observation``).

    Module doc, steps 1–4. ``sensor_sd`` is used only when M = 1 (no measured scatter).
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
    y = Y.mean(axis=0)
    nm = NoiseModel(sensor_sd=float(sensor_sd))
    if M >= 2:
        ref_sd = measured_noise(Y, chans)
    else:
        ref_sd = {c: float(np.sqrt((nm.switching_sd if c == "current" else
                                    nm.phase_switching_sd) ** 2 + sensor_sd ** 2))
                  for c in set(chans)}
    sw_model = {c: (nm.switching_sd if c == "current" else nm.phase_switching_sd)
                for c in set(chans)}

    def noise_sd(R: int, sw: dict[str, float]) -> np.ndarray:
        return np.sqrt(_per_value({c: ref_sd[c] ** 2 / M + sw[c] ** 2 / R for c in ref_sd},
                                  chans))

    reals = Realisations(10_000 + 1_000_000 * int(seed))
    # 1. which parameters: J of every candidate at θ = 0
    cands = tuple(candidates)
    full = ParameterModel(observation, cands, base, workers=workers)
    lo_c, hi_c = deviation_bounds(base, cands)
    Jc = central_jacobian(full, np.zeros(len(cands)), step, jacobian_runs, reals,
                          bounds=(lo_c, hi_c))
    span_c = np.clip(step, lo_c, hi_c) - np.clip(-step, lo_c, hi_c)
    sd_fit = noise_sd(model_runs, sw_model)
    jv_c = jacobian_noise_var(chans, jacobian_runs, span_c, nm)
    sel = select_identifiable(Jc, sd_fit, cands, jacobian_noise=jv_c, max_rel_sd=max_rel_sd,
                              max_corr=max_corr)
    def _fit(names: tuple[str, ...], c_init: np.ndarray) -> dict[str, Any]:
        idx = [cands.index(nm_) for nm_ in names]
        model = ParameterModel(observation, names, base, workers=workers)
        lo, hi = lo_c[idx], hi_c[idx]
        # the fit's J: a step per parameter of STEP_PER_SD Cramér–Rao sd, at most STEP (a 5 %
        # secant of a parameter known to 0.005 % spans a curved stretch of μ; the J noise of a
        # column relative to its signal is ≈ √(2n/R) σ_sw sd_i / (σ · span_i), ≈ 10 % at 300 sd)
        rel = sel.rel_sd_kept
        h = np.clip(STEP_PER_SD * np.array([rel.get(nm_, step / STEP_PER_SD) for nm_ in names]),
                    MIN_STEP, step)
        # 2. bounded Gauss–Newton from θ = 0 (the selection's J, restricted, is the first J)
        c = np.asarray(c_init, float)
        mu = expected(model, c[None], model_runs, reals)[0]
        chi2 = float(np.sum(((y - mu) / sd_fit) ** 2))
        path = [chi2]
        # J pooled over every centre within one step of the current one (runs-weighted): the
        # weak parameters' columns are noise-dominated at a few runs per side, and μ is close to
        # linear in them over a step
        pool: list[tuple[np.ndarray, np.ndarray, int]] = []

        def measure_j(runs: int) -> None:
            pool.append((c.copy(), central_jacobian(model, c, h, runs, reals, bounds=(lo, hi)),
                         int(runs)))

        def pooled() -> tuple[np.ndarray, int]:
            near = [(Jp, r) for cp, Jp, r in pool if np.max(np.abs(cp - c) / h) <= 1.0]
            near = near or [(pool[-1][1], pool[-1][2])]
            R = sum(r for _, r in near)
            return sum(Jp * r for Jp, r in near) / R, R

        def damped_step(lam: float) -> np.ndarray:
            # Gauss–Newton / Levenberg–Marquardt normal equations with the J-noise term taken
            # out of JᵀΣ⁻¹J (as in the Fisher information): a noisy J otherwise shortens every
            # step along the weak directions (errors-in-variables attenuation)
            J, runs = pooled()
            span = np.clip(c + h, lo, hi) - np.clip(c - h, lo, hi)
            Fc = fisher_information(J, sd_fit, jacobian_noise_var(chans, runs, span, nm))
            g = J.T @ ((y - mu) / sd_fit ** 2)
            A = Fc + lam * np.diag(np.diag(Fc))
            try:
                d = np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                d = np.linalg.lstsq(A, g, rcond=None)[0]
            return np.clip(c + d, lo, hi) - c

        stop, it = "max_iter", 0
        measure_j(jacobian_runs)
        while it < max_iter:
            it += 1
            s_theta, _ = _crlb(fisher_information(pooled()[0], sd_fit))
            delta = damped_step(0.0)
            if np.all(np.abs(delta) <= s_theta):
                stop = "converged"
                break
            accepted = False
            for lam in (0.0, 0.1, 1.0, 10.0):
                trial = np.clip(c + (delta if lam == 0.0 else damped_step(lam)), lo, hi)
                mu_t = expected(model, trial[None], model_runs, reals)[0]
                chi2_t = float(np.sum(((y - mu_t) / sd_fit) ** 2))
                if chi2_t < chi2:
                    c, mu, chi2 = trial, mu_t, chi2_t
                    path.append(chi2)
                    accepted = True
                    break
            if not accepted and pooled()[1] >= 2 * final_jacobian_runs:
                stop = "stalled"
                break
            if it < max_iter:  # a fresh J here (more runs if the last step failed)
                measure_j(jacobian_runs if accepted else final_jacobian_runs)
        # the linearised estimate from the last centre with a well-measured J, kept if a fresh
        # χ² (``adequacy_runs`` runs, both points) confirms it; then 3.–4.: adequacy against the
        # noise measured at θ̂, sensor noise, covariance
        measure_j(final_jacobian_runs)
        S = np.asarray(model(np.repeat(c[None], adequacy_runs, axis=0),
                             reals.take(adequacy_runs)), float)
        last = np.clip(c + damped_step(0.0), lo, hi)
        if np.any(last != c):
            S_l = np.asarray(model(np.repeat(last[None], adequacy_runs, axis=0),
                                   reals.take(adequacy_runs)), float)
            sd_l = noise_sd(adequacy_runs, sw_model)
            if np.sum(((y - S_l.mean(0)) / sd_l) ** 2) < np.sum(((y - S.mean(0)) / sd_l) ** 2):
                c, S = last, S_l
                path.append(float(np.sum(((y - S.mean(0)) / sd_fit) ** 2)))
        J, runs = pooled()
        return {"model": model, "c": c, "S": S, "path": path, "it": it,
                "stop": stop, "h": h, "lo": lo, "hi": hi, "J": J, "runs": runs}

    if not sel.kept:
        raise ValueError("no candidate parameter is identifiable from these manoeuvres "
                         f"(relative Cramér–Rao sd: {sel.rel_sd_all})")
    chi2_start = None
    added: dict[str, float] = {}
    names = sel.kept
    c_init = np.zeros(len(names))
    runs_before = 0
    while True:
        st = _fit(names, c_init)
        if chi2_start is None:
            chi2_start = st["path"][0]
        runs_before += st["model"].runs
        # score test of every parameter left nominal at θ̂: the χ² it could remove, with J at
        # nominal (Jc) orthogonalised against the kept columns [A: added back if > SCORE_LIMIT
        # and |C| stays below max_corr; then refit]
        r = (y - st["S"].mean(axis=0)) / sd_fit
        W = st["J"] / sd_fit[:, None]
        Q, _ = np.linalg.qr(W)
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
                _, corr_t = _crlb(fisher_information(Jc[:, ii], sd_fit, jv_c[:, ii]))
                if np.max(np.abs(corr_t - np.eye(len(ii)))) <= max_corr:
                    best, best_score = nm_, score
        if best is None or len(added) >= MAX_ADDED:
            break
        added[best] = best_score
        sel.dropped[best] += f"; added back: score Δχ² {best_score:.0f} > {SCORE_LIMIT:g} at θ̂"
        names = tuple(list(names) + [best])
        c_init = np.concatenate([st["c"], [0.0]])
    model, c, S, path, it, stop = (st["model"], st["c"], st["S"], st["path"], st["it"],
                                   st["stop"])
    h, lo, hi = st["h"], st["lo"], st["hi"]
    Jf, runs_f = st["J"], st["runs"]
    var = S.var(axis=0, ddof=1)
    ch = np.asarray(chans)
    sw_hat = {cl: float(np.sqrt(var[ch == cl].mean())) for cl in np.unique(ch)}
    sd_a = noise_sd(adequacy_runs, sw_hat)
    chi2_hat = float(np.sum(((y - S.mean(axis=0)) / sd_a) ** 2))
    dof = n - len(names)
    sensor = {cl: float(np.sqrt(max(0.0, ref_sd[cl] ** 2 - sw_hat[cl] ** 2)))
              for cl in ref_sd} if M >= 2 else {cl: float(sensor_sd) for cl in ref_sd}
    span = np.clip(c + h, lo, hi) - np.clip(c - h, lo, hi)
    nm_hat = replace(nm, switching_sd=sw_hat.get("current", nm.switching_sd),
                     phase_switching_sd=sw_hat.get("phase", nm.phase_switching_sd))
    jv = jacobian_noise_var(chans, runs_f, span, nm_hat)
    sd_cov = noise_sd(model_runs, sw_hat)
    F = fisher_information(Jf, sd_cov, jv)
    try:
        cov = np.linalg.inv(F)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(F)
    cov = cov * max(1.0, chi2_hat / max(dof, 1))
    s_theta = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(s_theta, s_theta)
    counts = {cl: int(np.sum(ch == cl)) for cl in np.unique(ch)}
    return Calibration(params=model.params_at(c), nominal=base, names=names, theta=c,
                       theta_sd=s_theta, corr=corr, selection=sel, chi2=chi2_hat, dof=dof,
                       chi2_start=chi2_start, reference_sd=ref_sd, switching_sd=sw_hat,
                       sensor_sd=sensor, manoeuvres=M, runs=full.runs + runs_before,
                       wall_s=time.perf_counter() - t0, iterations=it, stop_reason=stop,
                       sources=list(sources), counts=counts,
                       path=path)
