"""The noise of reference minus model prediction, per observed value of the EMA's currents.

The reference a diagnosis sees is y = μ(k*) + ε: μ(k) the *expected* observed signal (the mean
over switching realisations, ``docs/identifiability.md`` §1) and ε the sum of the reference's
own switching realisation, the sensor noise and, when the model prediction is an average of R
HF runs, the model's residual switching noise. Per observed value [M, ``docs/identifiability.md``
§1, §7]

    σ² = (σ_sw² + σ_sensor²) / M + σ_sw² / R   (R = 0: a noise-free model, the 1/R term
                                                 vanishes; M fused references, their mean)

with σ_sw ≈ 0.066 A for I and ≈ 0.073 A for a phase current at 2 kHz, nearly white
(:class:`NoiseModel`). Below the compression (which weighs samples by it) and the diagnosis
(which whitens residuals by it).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Switching noise per 2 kHz sample of one HF realisation, by channel [M,
#: ``docs/identifiability.md`` §1 and §7].
SWITCHING_SD = {"current": 0.066, "phase": 0.073}
#: Sensor noise of the bench's current sensors [A, ``docs/identifiability.md`` §4: 0.02 A].
SENSOR_SD = 0.02
@dataclass(frozen=True)
class NoiseModel:
    """Per-value noise of reference minus model prediction (module doc, σ² formula).

    ``model_realisations`` R: the prediction is the mean of R HF runs (1 = a single run, as the
    paper's loop; 0 = a noise-free expected signal). ``reference_switching`` False describes a
    reference without its own switching realisation (the paper's same-realisation protocol).
    ``reference_manoeuvres`` M: the reference is the mean of M independent manoeuvres of one
    health state (the joint Gaussian likelihood of M references is that of their mean).
    ``baseline_share`` b: the reference was corrected by a unit's healthy baseline δ̂
    (``mfdi_core.fdi.baseline``), whose own noise adds b = 1/M_b + 1/R_b of one
    manoeuvre's switching and sensor variance (0: no correction).
    """

    switching_sd: float = SWITCHING_SD["current"]
    phase_switching_sd: float = SWITCHING_SD["phase"]
    sensor_sd: float = SENSOR_SD
    model_realisations: int = 1
    reference_switching: bool = True
    reference_manoeuvres: int = 1
    baseline_share: float = 0.0

    def reference_shares(self) -> tuple[float, float]:
        """(switching, sensor) share of one manoeuvre's variance in the reference:
        (ρ/M + b, 1/M + b), ρ = 1 with a reference realisation, M fused manoeuvres, b the
        healthy baseline's (``baseline_share``)."""
        m = max(int(self.reference_manoeuvres), 1)
        b = float(self.baseline_share)
        return (1.0 if self.reference_switching else 0.0) / m + b, 1.0 / m + b

    def value_sd(self, channels: Sequence[str] | int) -> np.ndarray:
        """σ of each observed value; ``channels`` names each value's channel (or a count of I)."""
        chans = ["current"] * channels if isinstance(channels, int) else list(channels)
        sw = np.array([self.switching_sd if c == "current" else self.phase_switching_sd
                       for c in chans], dtype=float)
        r = int(self.model_realisations)
        a_sw, a_sensor = self.reference_shares()
        ref = sw ** 2 * a_sw + self.sensor_sd ** 2 * a_sensor
        return np.sqrt(ref + (sw ** 2 / r if r > 0 else 0.0))

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON description."""
        return {"switching_sd": self.switching_sd, "phase_switching_sd": self.phase_switching_sd,
                "sensor_sd": self.sensor_sd, "model_realisations": self.model_realisations,
                "reference_switching": self.reference_switching,
                "reference_manoeuvres": self.reference_manoeuvres,
                "baseline_share": self.baseline_share}
