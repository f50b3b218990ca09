"""The unit's healthy baseline: the model-form discrepancy its calibrated parameters leave.

Calibrated parameters explain a bench unit's healthy current only as far as the model's form
allows. Measured on ``bags/bench_unit`` at the calibrated set of ``config/units/bench_unit.yaml``:
χ²/ν 1.7–2.6 on I and 47–88 on the phase currents, whose commutation edges time the rotor angle
(θe = p N θu: 1 mrad at the surface is 1 rad electrical), and the diagnosis read that residual
as short circuits and eccentricity. Kennedy & O'Hagan (*Bayesian calibration of computer
models*, J. R. Stat. Soc. B 63(3):425–464, 2001) write such data as

    y = η(θ̂) + δ + ε,

δ the discrepancy between the model at its best parameters and the physical system. On a health
monitor δ at k = 0 is the unit's *healthy baseline*, measured once from the M healthy manoeuvres
of the calibration against an R-run model mean at the unit's parameters,

    δ̂ = ȳ_healthy − μ̂(θ̂, k = 0),   Var(δ̂_j) = s_c²/M + σ_sw,c²/R,

(s_c the reference noise of channel class c measured from the M manoeuvres' scatter, σ_sw,c the
switching sd of the model runs) and subtracted from every later manoeuvre of that profile before
its diagnosis, y' = y − δ̂. δ̂ is itself an estimate: the diagnosis's noise model adds its
variance, share b = 1/M + 1/R of one manoeuvre's noise
(:attr:`~mfdi_core.fdi.identifiability.NoiseModel.baseline_share`; for the sensor part the 1/R
is conservative). Assumption [A]: δ does not change with k over the incipient faults a monitor
is for (first order in k); a fault then shows as a departure from the unit's own healthy
baseline, and what the models cannot explain beyond it still fails the adequacy test.

The baseline is *applied* only when it is significant: χ²(δ̂) = Σ_j δ̂_j² / Var(δ̂_j) against
χ²_n with p < :data:`SIGNIFICANCE_P` (the adequacy threshold of the diagnosis). A unit whose
parameters explain its healthy runs keeps ``applied = False``: subtracting δ̂ would only add
noise. The baseline covers every channel (I and the three phases) of one profile, whatever the
calibration fitted, so both the map stage (I) and the full-signal local stage read it.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import stats

from mfdi_core.compression.channels import CHANNELS, FullSignal

#: p-value below which the discrepancy is significant and applied (the diagnosis's adequacy
#: WARN threshold, ``thresholds.adequacy_p_value``).
SIGNIFICANCE_P = 1e-3
#: HF runs of the model mean μ̂ (1/R = 1/64 of one manoeuvre's noise in δ̂; ≈ 3 s on 2 cores).
MODEL_RUNS = 64
#: Realisation block of the baseline's model runs (apart from the calibration's fit runs).
REALISATION_BASE = 500_000
#: Decimals the side-car stores δ̂ with (0.1 µA: far below the ADC step and the noise).
DECIMALS = 7


@dataclass
class HealthyBaseline:
    """δ̂ of one unit on one profile (module doc); :meth:`correct` applies it to a manoeuvre."""

    manoeuvre: str                      # profile key, e.g. "default"
    sample_rate_hz: float
    discrepancy: dict[str, np.ndarray]  # channel -> δ̂ (n_samples,), every channel of CHANNELS
    variance: dict[str, float]          # channel class -> Var(δ̂_j)
    manoeuvres: int                     # M
    model_runs: int                     # R
    chi2: dict[str, float] = field(default_factory=dict)  # channel class -> χ²(δ̂)
    dof: dict[str, int] = field(default_factory=dict)
    applied: bool = False
    parameter_hash: str = ""

    @property
    def n_samples(self) -> int:
        return int(next(iter(self.discrepancy.values())).shape[0])

    @property
    def share(self) -> float:
        """b = 1/M + 1/R: δ̂'s variance in units of one manoeuvre's noise (module doc)."""
        return 1.0 / self.manoeuvres + 1.0 / self.model_runs

    @property
    def p_value(self) -> float:
        """p of χ²(δ̂) over every channel (small: the parameters leave a discrepancy)."""
        return float(stats.chi2.sf(sum(self.chi2.values()), sum(self.dof.values())))

    def chi2_ratio(self) -> dict[str, float]:
        """χ²(δ̂)/n per channel class (≈ 1: δ̂ is noise)."""
        return {c: self.chi2[c] / max(self.dof[c], 1) for c in self.chi2}

    def summary(self) -> str:
        """One line: applied or not, χ²(δ̂)/n per channel class, p, M and R."""
        ratios = ", ".join(f"{c} {v:.2f}" for c, v in self.chi2_ratio().items())
        what = "applied" if self.applied else f"not applied (p >= {SIGNIFICANCE_P:g})"
        return (f"{what}: chi2/n of the discrepancy {ratios} (p = {self.p_value:.3g}), "
                f"{self.manoeuvres} manoeuvres against {self.model_runs} HF runs")

    def correct(self, man: Any) -> Any:
        """The manoeuvre minus δ̂ (``CompletedManoeuvre``-like: ``equivalent_current``,
        ``phase_currents`` (n, 3), ``manoeuvre``, ``sample_rate_hz``); a copy, the input is
        untouched. ``ValueError`` when it is not of the baseline's profile, rate or length."""
        key = str(man.manoeuvre).split("@")[0]
        if key != self.manoeuvre or not np.isclose(float(man.sample_rate_hz),
                                                   self.sample_rate_hz, rtol=1e-9, atol=0):
            raise ValueError(f"the unit's healthy baseline is of manoeuvre {self.manoeuvre!r} at "
                             f"{self.sample_rate_hz:g} Hz, this manoeuvre is {man.manoeuvre!r} "
                             f"at {float(man.sample_rate_hz):g} Hz (calibrate on this profile, "
                             "or --no-baseline)")
        if man.n_samples != self.n_samples:
            raise ValueError(f"the unit's healthy baseline has {self.n_samples} samples, this "
                             f"manoeuvre {man.n_samples}")
        d = self.discrepancy
        phases = np.asarray(man.phase_currents, float) - np.column_stack(
            [d["phase_a"], d["phase_b"], d["phase_c"]])
        return replace(man, equivalent_current=np.asarray(man.equivalent_current, float)
                       - d["current"], phase_currents=phases)

    def to_dict(self, discrepancy: bool = True) -> dict[str, Any]:
        """Plain JSON (the side-car's ``baseline`` entry; without δ̂ itself for a report)."""
        out = {"manoeuvre": self.manoeuvre, "sample_rate_hz": self.sample_rate_hz,
               "manoeuvres": self.manoeuvres, "model_runs": self.model_runs,
               "applied": self.applied, "significance_p": SIGNIFICANCE_P,
               "p_value": self.p_value, "chi2": self.chi2, "dof": self.dof,
               "chi2_ratio": self.chi2_ratio(), "variance": self.variance,
               "parameter_hash": self.parameter_hash}
        if discrepancy:
            out["discrepancy"] = {c: np.round(v, DECIMALS).tolist()
                                  for c, v in self.discrepancy.items()}
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HealthyBaseline:
        """Inverse of :meth:`to_dict`; ``ValueError`` naming what is missing or malformed."""
        try:
            disc = {c: np.asarray(d["discrepancy"][c], float) for c in CHANNELS}
            lengths = {v.shape for v in disc.values()}
            if len(lengths) != 1 or len(next(iter(lengths))) != 1:
                raise ValueError(f"discrepancy channels of unequal length or shape {lengths}")
            return cls(manoeuvre=str(d["manoeuvre"]), sample_rate_hz=float(d["sample_rate_hz"]),
                       discrepancy=disc, variance={str(k): float(v)
                                                   for k, v in d["variance"].items()},
                       manoeuvres=int(d["manoeuvres"]), model_runs=int(d["model_runs"]),
                       chi2={str(k): float(v) for k, v in d["chi2"].items()},
                       dof={str(k): int(v) for k, v in d["dof"].items()},
                       applied=bool(d["applied"]), parameter_hash=str(d["parameter_hash"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"healthy baseline: missing or malformed entry {exc}") from None


def estimate_baseline(manoeuvres: Sequence[Any], params: Any, *, model_runs: int = MODEL_RUNS,
                      workers: int | None = None) -> HealthyBaseline:
    """δ̂ of the healthy ``manoeuvres`` (``CompletedManoeuvre``s of one profile, M ≥ 2; their
    ``signal_values(observation)`` give the full-signal values) against
    the HF model at k = 0 with ``params`` (``EMAParameters``; None = nominal) (module doc);
    ``applied`` when significant."""
    from mfdi_core.ema.params import default_parameters, parameter_hash
    from mfdi_core.fdi.identifiability import ObservedModel, measured_noise, value_channels

    params = default_parameters() if params is None else params

    mans = list(manoeuvres)
    if len(mans) < 2:
        raise ValueError("the healthy baseline needs at least 2 manoeuvres (their scatter is "
                         "its noise)")
    keys = {str(m.manoeuvre).split("@")[0] for m in mans}
    if len(keys) != 1:
        raise ValueError(f"the healthy manoeuvres are of several profiles ({', '.join(keys)})")
    obs = FullSignal.of(keys.pop(), CHANNELS)
    Y = np.array([m.signal_values(obs) for m in mans])
    M, R = len(mans), int(model_runs)
    chans = np.asarray(value_channels(obs))
    ref = measured_noise(Y, list(chans))
    S = ObservedModel(obs, "hf", params, workers=workers)(np.zeros((R, 7)),
                                                          REALISATION_BASE + np.arange(R))
    d = Y.mean(axis=0) - S.mean(axis=0)
    var_run = S.var(axis=0, ddof=1)
    variance, chi2, dof = {}, {}, {}
    for c in np.unique(chans):
        sel = chans == c
        variance[str(c)] = float(ref[c] ** 2 / M + var_run[sel].mean() / R)
        chi2[str(c)] = float(np.sum(d[sel] ** 2) / variance[str(c)])
        dof[str(c)] = int(sel.sum())
    n = obs.n_samples
    out = HealthyBaseline(
        manoeuvre=obs.manoeuvre.split("@")[0], sample_rate_hz=float(mans[0].sample_rate_hz),
        discrepancy={ch: d[i * n:(i + 1) * n].copy() for i, ch in enumerate(CHANNELS)},
        variance=variance, manoeuvres=M, model_runs=R, chi2=chi2, dof=dof,
        parameter_hash=parameter_hash(params))
    out.applied = out.p_value < SIGNIFICANCE_P
    return out
