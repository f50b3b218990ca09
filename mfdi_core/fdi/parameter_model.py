"""The HF model as a function of a unit's relative parameter deviations θ.

A unit's parameters are p_i = p_i⁰ (1 + θ_i), θ the relative deviations of a candidate set
(:data:`CANDIDATES`) from a base set (nominal by default), each within ±:data:`MAX_DEVIATION`
and the parameter's allowed range (:func:`deviation_bounds`). :class:`ParameterModel` simulates
and observes HF runs at given θ and switching realisations: the
:data:`~mfdi_core.fdi.identifiability.RealisationModel` of the unit calibration
(:mod:`mfdi_core.fdi.calibration`), in θ instead of k.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields, replace
from typing import Any

import numpy as np

from mfdi_core.ema.params import EMAParameters, default_parameters
from mfdi_core.fdi.identifiability import observe

#: Candidate parameters [A]: every electrical, mechanical and load parameter of §2 that a
#: manufacturing or temperature tolerance moves, the sensor and controller timing (the LVDT's
#: lag, the position loop's derivative filter; the hysteresis band), and the drive (DC-link
#: voltage, device forward drop) — not the controller gains, which are software, nor the F-16
#: coefficients, nor numerics and fault-mapping constants. The comparator update period is a
#: design value (a whole number of HF steps, not a continuous deviation): a unit file states it.
#: A candidate whose base value is 0 (the ideal drive's device drop) has no relative deviation
#: and is left out (:func:`usable_candidates`); a design file that states a value fixes it.
CANDIDATES: tuple[str, ...] = ("r0", "l0", "ke0", "hyst_band", "jm", "cm", "fs0", "fd0", "kt",
                               "ct", "backlash0", "efficiency", "ju", "cu", "hinge_hq",
                               "c_h_alpha", "tau_lvdt", "tau_d", "vdc", "device_drop")
#: (The hinge moment is Hq (C_hα α + C_hδ δ): of Hq, C_hα, C_hδ only the two products act, so
#: hinge_hq and c_h_alpha span the load; c_h_delta would make the set exactly degenerate.)
#: Bounds of a relative deviation θ_i (a unit more than 50 % off nominal is another design).
MAX_DEVIATION = 0.5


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


def usable_candidates(base: EMAParameters, names: Sequence[str],
                      fixed: Sequence[str] = ()) -> tuple[tuple[str, ...], dict[str, str]]:
    """The ``names`` a relative deviation can calibrate from ``base``, and why the others not:
    fixed by the unit's design, or 0 / not finite in ``base`` (p = p⁰ (1 + θ) needs p⁰ ≠ 0).
    An unknown name raises ``ValueError``."""
    known = set(EMAParameters.field_names())
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"unknown parameter {bad[0]!r}; candidates are EMAParameters fields "
                         f"such as {', '.join(CANDIDATES)}")
    keep: list[str] = []
    skipped: dict[str, str] = {}
    for n in dict.fromkeys(names):
        v = float(getattr(base, n))
        if n in fixed:
            skipped[n] = "fixed by the unit's design"
        elif v == 0 or not np.isfinite(v):
            skipped[n] = (f"{v:g} in the base set: a relative deviation needs another value "
                          "(state it in the unit's design to use it)")
        else:
            keep.append(n)
    return tuple(keep), skipped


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
        """One batch: consecutive rows of equal θ (the replicates of one point) share their
        parameter set and run ``LANES`` at a time in lock step
        (:func:`mfdi_core.ema.run_blocks.simulate_rows`)."""
        from mfdi_core.ema.run_blocks import simulate_rows

        Th = np.atleast_2d(np.asarray(Theta, float))
        reals = np.asarray(realisations, dtype=np.int64).ravel()
        if reals.size != Th.shape[0]:
            raise ValueError(f"realisations must be one per row: got {reals.size} for "
                             f"{Th.shape[0]} rows")
        sets: list[EMAParameters] = []
        for i, th in enumerate(Th):  # one object per distinct θ in a row (cheap equality)
            same = i > 0 and np.array_equal(th, Th[i - 1])
            sets.append(sets[-1] if same else self.params_at(th))
        runs = simulate_rows(np.tile(self.k, (len(Th), 1)), reals, "hf", self.manoeuvre,
                             params=sets, workers=self.workers)
        self.runs += len(runs)
        return np.array([observe(r, self.observation) for r in runs])


