"""The unit's zero of the fault laws: where k = 0 lies for the faults anchored on a unit value.

Two fault laws start from a value of the unit itself (:mod:`mfdi_core.ema.faults`):

    FS = FS0 (1 + a_f k1)  (and FD),        BL = BL0 + k2 (BLmax − BL0),

FS0, FD0 and BL0 within manufacturing and temperature tolerances. A healthy current hardly
tells them from the other load torques (the calibration leaves them at the design value when
they are not identifiable, docs/calibration.md), yet the diagnosis reads k1, k2 against them:
an error ε of FS0 multiplies every friction estimate by 1 + ε, an error of BL0 shifts every
backlash estimate by a constant. Measured on a bench unit (docs/bench.md §5): backlash read
+0.027–0.034 in every seeded-fault run and +0.019–0.027 on the healthy runs, against a
sd of 0.001.

The zero point z is what the diagnosis itself reads on the unit's healthy manoeuvres (k̂ of
their fused diagnosis, with its sd s): the model's k = z is the unit's k = 0. The unit's fault
vector is then a reparametrisation of the model's (the same FS and BL):

    friction, the unit's scale:     FS = FS0 (1 + a_f z1)(1 + a_f k1,unit),
                                    k1,unit = (k1 − z1) / (1 + a_f z1),
    backlash, the unit's free play plus the design's span:
                                    BL = BL0 + z2 (BLmax − BL0) + k2,unit (BLmax − BL0),
                                    k2,unit = k2 − z2,

and the zero point's own uncertainty passes on to every estimate (first order in z, exact in k):

    ∂k1,unit/∂z1 = −(1 + a_f k1) / (1 + a_f z1)²,    ∂k2,unit/∂z2 = −1,
    Var k_i,unit = (∂k_i,unit/∂k_i)² Var k̂_i + (∂k_i,unit/∂z_i)² s_i².

The two laws were chosen by measurement on the bench unit's seeded-fault runs (docs/bench.md
§5), as the physics reads them: a friction fault scales the unit's own friction (its errors
were +3–7 % of k1, a scale), worn parts add free play to the unit's own (the backlash error was
+0.03 whatever k2, a shift; with the span shrunk to BLmax − BL0 − z2 (BLmax − BL0) instead, it
would have fallen with k2). The friction term of the sd grows with the fault, the backlash term
is a constant: the intervals of those two faults can then not shrink below what the healthy
runs know of the unit's zero, however many manoeuvres a diagnosis fuses. The short circuits and
the eccentricity are anchored on no unit value (a healthy motor has no shorted turn), so their
zero is not moved. [A: this project]
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The faults whose k = 0 is a value of the unit (their index in the fault vector).
ANCHORED: dict[str, int] = {"friction": 0, "backlash": 1}
#: Two-sided 95 % normal quantile (as the diagnosis's intervals).
Z95 = 1.959963984540054


@dataclass(frozen=True)
class FaultZeroPoint:
    """z and its sd s of each anchored fault (:data:`ANCHORED`), in the model's k, and the
    friction law's a_f (module doc)."""

    zero: dict[str, float]
    sd: dict[str, float]
    friction_gain: float
    source: str = ""
    #: the healthy diagnosis's adequacy χ²/ν (it says whether z was read on an explained fit)
    chi2_ratio: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in self.zero:
            if name not in ANCHORED:
                raise ValueError(f"zero point of {name!r}: only {', '.join(ANCHORED)} have one")
            z, s = float(self.zero[name]), float(self.sd.get(name, np.nan))
            if not (0.0 <= z < 1.0) or not (np.isfinite(s) and s >= 0.0):
                raise ValueError(f"zero point of {name}: {z} ± {s} is not in [0, 1) with a "
                                 "finite sd")

    @classmethod
    def from_estimate(cls, k: Any, k_std: Any, friction_gain: float, source: str = "",
                      chi2_ratio: float | None = None) -> FaultZeroPoint:
        """The zero point read by a diagnosis of healthy manoeuvres (its k and sd)."""
        k, s = np.asarray(k, float), np.asarray(k_std, float)
        return cls(zero={n: float(np.clip(k[i], 0.0, 0.999)) for n, i in ANCHORED.items()},
                   sd={n: float(s[i]) for n, i in ANCHORED.items()},
                   friction_gain=float(friction_gain), source=source, chi2_ratio=chi2_ratio)

    def unit_k(self, k: Any) -> np.ndarray:
        """The unit's fault vector for the model's ``k`` (module doc; may be < 0 below the
        unit's zero)."""
        out = np.array(k, float)
        a = self.friction_gain
        if "friction" in self.zero:
            z = self.zero["friction"]
            out[0] = (out[0] - z) / (1.0 + a * z)
        if "backlash" in self.zero:
            out[1] = out[1] - self.zero["backlash"]
        return out

    def model_k(self, k_unit: Any) -> np.ndarray:
        """The model's k of the unit's ``k_unit`` (the inverse of :meth:`unit_k`), clipped to
        [0, 1]: where the model is run for a unit state, e.g. an implanted fault."""
        out = np.array(k_unit, float)
        if "friction" in self.zero:
            z = self.zero["friction"]
            out[0] = z + out[0] * (1.0 + self.friction_gain * z)
        if "backlash" in self.zero:
            out[1] = out[1] + self.zero["backlash"]
        return np.clip(out, 0.0, 1.0)

    def unit_sd(self, k: Any, k_std: Any) -> np.ndarray:
        """The sd of :meth:`unit_k` (module doc): the estimate's, scaled, and the zero's."""
        k, s = np.asarray(k, float), np.array(k_std, float)
        a = self.friction_gain
        if "friction" in self.zero:
            z, sz = self.zero["friction"], self.sd["friction"]
            d = 1.0 + a * z
            s[0] = np.hypot(s[0] / d, (1.0 + a * k[0]) / d ** 2 * sz)
        if "backlash" in self.zero:
            s[1] = np.hypot(s[1], self.sd["backlash"])
        return s

    def apply(self, result: Any) -> None:
        """Move a :class:`~mfdi_core.fdi.diagnoser.DiagnosisResult` with a local stage's sd to
        the unit's zero: k, sd and the 95 % interval of the anchored faults (the estimate
        clipped to [0, 1]; a lower bound the data set at 0 stays 0); the model's own k and sd are
        kept in ``result.model_k``, ``result.model_k_std``."""
        if result.k is None or result.k_std is None:
            return
        k_model = np.asarray(result.k, float)
        k_unit, sd_unit = self.unit_k(k_model), self.unit_sd(k_model, result.k_std)
        result.model_k, result.model_k_std = k_model.copy(), np.array(result.k_std, float)
        k, sd = np.array(k_model), np.array(result.k_std, float)
        low, high = np.array(result.k_low, float), np.array(result.k_high, float)
        for i in ANCHORED.values():
            k[i] = float(np.clip(k_unit[i], 0.0, 1.0))
            sd[i] = sd_unit[i]
            low[i] = 0.0 if low[i] <= 0.0 else float(np.clip(k_unit[i] - Z95 * sd[i], 0, 1))
            high[i] = float(np.clip(k_unit[i] + Z95 * sd[i], 0.0, 1.0))
        result.k, result.k_std, result.k_low, result.k_high = k, sd, low, high
        result.zero_point = self.to_dict()

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON (the side-car's ``zero_point``; what a diagnosis applied)."""
        return {"zero": dict(self.zero), "sd": dict(self.sd),
                "friction_gain": self.friction_gain, "source": self.source,
                "chi2_ratio": self.chi2_ratio, **self.extra}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FaultZeroPoint:
        """Inverse of :meth:`to_dict` (``KeyError``/``ValueError`` on a malformed entry)."""
        known = {"zero", "sd", "friction_gain", "source", "chi2_ratio"}
        return cls(zero={str(k): float(v) for k, v in d["zero"].items()},
                   sd={str(k): float(v) for k, v in d["sd"].items()},
                   friction_gain=float(d["friction_gain"]), source=str(d.get("source", "")),
                   chi2_ratio=None if d.get("chi2_ratio") is None else float(d["chi2_ratio"]),
                   extra={k: v for k, v in d.items() if k not in known})

    def summary(self) -> str:
        """One line: each anchored fault's zero ± sd."""
        return ", ".join(f"{n} {self.zero[n]:.4f} ± {self.sd[n]:.4f}" for n in self.zero) \
            + (f" ({self.source})" if self.source else "")

