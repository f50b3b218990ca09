"""The discrepancy δ between the reference and a model — one home: δ of the search, and the
unit's model-form discrepancy as noise (:class:`ModelDiscrepancy`).

Seed paper eq. 7 and §III.B::

    δ(k, x̂) = || ŷ(k*, x̂) − y_M(k, x̂) ||_2

evaluated only on the n informative samples x̂ of the encoding map (``EncodingMap.transform``).
The campaign metrics of the paper (eqs 22–23) live here as well: the relative inference error
``e(k_i) = |k_i* − k̃_i| / k_i* · 100`` and δ* = min δ.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.ema.noise_model import NoiseModel


def discrepancy(reference: np.ndarray, signals: np.ndarray) -> np.ndarray:
    """δ for one signal ``(n,)`` (returns a float array of shape ``()``) or a batch ``(m, n)``.

    Raises ``ValueError`` when the lengths differ or the reference is not finite; rows of
    ``signals`` that contain NaN/inf give NaN (the caller records them as failed evaluations).
    """
    ref = np.asarray(reference, float)
    if ref.ndim != 1 or ref.size == 0 or not np.all(np.isfinite(ref)):
        raise ValueError(f"reference must be a finite 1-D array, got shape {ref.shape}")
    sig = np.asarray(signals, float)
    if sig.shape[-1:] != ref.shape or sig.ndim not in (1, 2):
        raise ValueError(f"signals of shape {sig.shape} do not match the reference length "
                         f"{ref.size}")
    d = np.sqrt(np.sum((sig - ref) ** 2, axis=-1))
    return np.where(np.all(np.isfinite(sig), axis=-1), d, np.nan)


def relative_error(k_true: np.ndarray, k_est: np.ndarray) -> np.ndarray:
    """Paper eq. 22, per component, in percent: ``|k_i* − k̃_i| / k_i* · 100``.

    Components with ``k_i* == 0`` give ``inf`` unless the estimate is exact (then 0).
    """
    kt = np.asarray(k_true, float)
    ke = np.asarray(k_est, float)
    err = np.abs(kt - ke)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(kt != 0, err / np.abs(kt) * 100.0, np.where(err == 0, 0.0, np.inf))


# --------------------------------------------------------------------------------------------
# the model-form discrepancy as noise: what the unit's model leaves, in the noise model

#: The channels of a model discrepancy (the full signal's, in order).
DISCREPANCY_CHANNELS = ("current", "phase_a", "phase_b", "phase_c")
#: Whether a unit's discrepancy is taken as correlated along the manoeuvre by default (the
#: treatment ``mfdi diagnose --params`` and the diagnosis node apply). Measured on the bench
#: unit's seeded runs with its zero of the fault laws, from the same global stage
#: (docs/bench.md §5): white, friction 2.3 %, backlash 0.7 %, short circuits 9.7 %, coverage
#: 87.5 %, the truth explained to χ²/n 1.45 / 0.28 / 0.30 (I / A / B); correlated, the short
#: circuits 24 % (their B/C split hardly determined once I's low frequencies are discounted),
#: coverage 93.8 %, truth 1.15 / 0.31 / 0.36. (The zero point itself is read with the
#: correlated form: :func:`mfdi_core.bags.calibration.measure_zero_point`.) White weights keep
#: the measured correlation for the estimate's covariance (``measured_autocovariance``).
UNIT_CORRELATED = False


def channel_kind(name: str) -> str:
    """``current`` for I, ``phase`` for a phase current (the noise class of a channel)."""
    return "current" if name == "current" else "phase"


@dataclass(frozen=True)
class ModelDiscrepancy:
    """The unit's model-form discrepancy as noise: a variance per channel, σ_δ,c² [A²], and
    (when measured) its autocovariance along the manoeuvre γ_c(ℓ) [A²].

    Kennedy & O'Hagan (2001) write the data as y = η(θ̂) + δ + ε. Measured on the bench unit
    (docs/bench.md), δ estimated at k = 0 and *subtracted* does not transfer to a faulted
    state — the faults move the commutation instants the healthy δ sits on — while δ taken as
    noise of the size the healthy runs show does: each value's variance becomes

        σ_j² = σ_noise,j² + σ_δ,c(j)²,    σ_δ,c² = max(0, mean_j δ̂_c,j² − Var(δ̂_c)),

    δ̂_c the healthy baseline of channel c (its mean residual at the calibrated parameters,
    :mod:`mfdi_core.fdi.baseline`), Var(δ̂_c) its estimation noise. With ``autocovariance``
    the discrepancy is correlated along the manoeuvre: channel c's residual covariance gains
    Toeplitz(γ_c) (γ_c(0) = σ_δ,c²; :mod:`mfdi_core.fdi.correlated_noise`) instead of σ_δ,c² on
    its diagonal. σ_δ does not shrink with fused manoeuvres (it is the unit's, not a
    realisation's). [A: stationary per channel, channels independent; the truth adequacy of the
    seeded runs is its check.]
    """

    variance: dict[str, float]   #: channel -> σ_δ,c² [A²]
    source: str = ""
    #: channel -> γ_c(0 … L_c) [A²]; None: white (only the variance)
    autocovariance: dict[str, tuple[float, ...]] | None = None
    #: channel -> γ_c measured on the healthy baseline when the fit weighs the discrepancy as
    #: white (``autocovariance`` None): the fit keeps its white weights, the covariance of its
    #: estimate is taken under this correlation (:func:`~mfdi_core.fdi.fit_covariance.
    #: discrepancy_covariance`, the sandwich of a white-weighted estimator)
    measured_autocovariance: dict[str, tuple[float, ...]] | None = None

    @classmethod
    def from_baseline(cls, baseline: Any, correlated: bool | None = None) -> ModelDiscrepancy:
        """σ_δ,c² (and, ``correlated``, γ_c) of every channel from a
        :class:`~mfdi_core.fdi.baseline.HealthyBaseline` (``correlated`` None:
        :data:`UNIT_CORRELATED`)."""
        from mfdi_core.fdi.correlated_noise import discrepancy_autocovariance

        correlated = UNIT_CORRELATED if correlated is None else bool(correlated)
        out, acov = {}, {}
        for c in DISCREPANCY_CHANNELS:
            d = np.asarray(baseline.discrepancy[c], float)
            noise = float(baseline.variance[channel_kind(c)])
            out[c] = float(max(0.0, float(np.mean(d ** 2)) - noise))
            acov[c] = tuple(float(x) for x in discrepancy_autocovariance(d, noise))
        return cls(variance=out, source=f"healthy baseline of {baseline.manoeuvres} manoeuvres",
                   autocovariance=acov if correlated else None,
                   measured_autocovariance=None if correlated else acov)

    def white(self) -> ModelDiscrepancy:
        """The same discrepancy without its correlation along the manoeuvre (neither in the
        fit's weights nor in the estimate's covariance)."""
        return ModelDiscrepancy(variance=dict(self.variance), source=self.source)

    def correlated_only(self, channels: Sequence[str]) -> ModelDiscrepancy:
        """The same discrepancy, correlated along the manoeuvre only on ``channels`` (white on
        the others)."""
        acov = {c: g for c, g in (self.autocovariance or {}).items() if c in channels}
        return ModelDiscrepancy(variance=dict(self.variance), source=self.source,
                                autocovariance=acov or None)

    @property
    def correlated(self) -> bool:
        """Whether any channel's discrepancy is correlated along the manoeuvre."""
        return bool(self.autocovariance) and any(
            len(g) > 1 and any(x != 0.0 for x in g[1:]) for g in self.autocovariance.values())

    def sd(self) -> dict[str, float]:
        """σ_δ,c per channel [A]."""
        return {c: float(np.sqrt(v)) for c, v in self.variance.items()}

    def noise(self, base: Any, channels: Sequence[str]) -> DiscrepancyNoise:
        """``base`` (a :class:`~mfdi_core.ema.noise_model.NoiseModel`) with this discrepancy
        added, for an observation of ``channels`` (their order)."""
        fields_ = {f: getattr(base, f) for f in base.__dataclass_fields__}
        for f in ("discrepancy_var", "discrepancy_acov", "discrepancy_measured_acov"):
            fields_.pop(f, None)
        var = tuple((c, float(self.variance.get(c, 0.0))) for c in channels)
        acov = self._per_channel(self.autocovariance, channels) if self.correlated else ()
        measured = () if self.correlated else self._per_channel(
            self.measured_autocovariance, channels)
        return DiscrepancyNoise(**fields_, discrepancy_var=var, discrepancy_acov=acov,
                                discrepancy_measured_acov=measured)

    def _per_channel(self, acov: dict[str, tuple[float, ...]] | None, channels: Sequence[str]
                     ) -> tuple[tuple[str, tuple[float, ...]], ...]:
        """γ_c of ``channels`` in order (a channel without one: white, γ_c(0) = σ_δ,c²)."""
        if not acov:
            return ()
        return tuple((c, tuple(acov.get(c, (self.variance.get(c, 0.0),)))) for c in channels)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON (what a diagnosis applied)."""
        out: dict[str, Any] = {"treatment": "white variance per channel", "sd": self.sd(),
                               "source": self.source}
        if self.correlated:
            out["treatment"] = "correlated along the manoeuvre per channel (Toeplitz)"
            out["max_lag"] = {c: len(g) - 1 for c, g in self.autocovariance.items()}
            out["correlation"] = {c: [round(x / g[0], 3) for x in g] if g[0] > 0 else []
                                  for c, g in self.autocovariance.items()}
        elif self.measured_autocovariance:
            out["covariance"] = ("the estimate's, under the discrepancy's correlation along "
                                 "the manoeuvre measured on the healthy baseline")
            out["max_lag"] = {c: len(g) - 1 for c, g in self.measured_autocovariance.items()}
        return out


@dataclass(frozen=True)
class DiscrepancyNoise(NoiseModel):
    """A :class:`~mfdi_core.ema.noise_model.NoiseModel` plus the unit's model discrepancy
    σ_δ,c² (:class:`ModelDiscrepancy`), per channel of the observation, in order, and its
    autocovariance γ_c along the manoeuvre when it is correlated (else empty)."""

    discrepancy_var: tuple[tuple[str, float], ...] = ()
    discrepancy_acov: tuple[tuple[str, tuple[float, ...]], ...] = ()
    #: γ_c for the estimate's covariance only, the fit weighing the discrepancy white
    discrepancy_measured_acov: tuple[tuple[str, tuple[float, ...]], ...] = ()

    def channel_var(self) -> np.ndarray:
        """σ_δ² of each channel of the observation, in order."""
        return np.array([v for _, v in self.discrepancy_var], float)

    def channel_acov(self) -> list[np.ndarray] | None:
        """γ_c of each channel of the observation, in order (None when white)."""
        if not self.discrepancy_acov:
            return None
        return [np.asarray(g, float) for _, g in self.discrepancy_acov]

    def kind_var(self, kinds: Sequence[str]) -> np.ndarray:
        """σ_δ² per value of noise classes ``kinds`` (``current``/``phase``): the mean over
        the observation's channels of that class."""
        pooled: dict[str, list[float]] = {}
        for c, v in self.discrepancy_var:
            pooled.setdefault(channel_kind(c), []).append(v)
        mean = {k: float(np.mean(v)) for k, v in pooled.items()}
        return np.array([mean.get(k, 0.0) for k in kinds], float)

    def value_sd(self, channels: Sequence[str] | int) -> np.ndarray:
        """σ of each observed value: the noise model's with σ_δ² of its class added."""
        kinds = ["current"] * channels if isinstance(channels, int) else list(channels)
        return np.sqrt(super().value_sd(kinds) ** 2 + self.kind_var(kinds))

    def to_dict(self) -> dict[str, Any]:
        out = super().to_dict()
        out["discrepancy_sd"] = {c: float(np.sqrt(v)) for c, v in self.discrepancy_var}
        if self.discrepancy_acov:
            out["discrepancy_max_lag"] = {c: len(g) - 1 for c, g in self.discrepancy_acov}
        return out


def discrepancy_value_var(noise: Any, kinds: Sequence[str]) -> np.ndarray:
    """σ_δ² per value for a noise model (0 without a discrepancy)."""
    if isinstance(noise, DiscrepancyNoise):
        return noise.kind_var(kinds)
    return np.zeros(len(kinds))


def discrepancy_channel_var(noise: Any, n_channels: int) -> np.ndarray:
    """σ_δ² per channel of a channel-major observation (0 without a discrepancy)."""
    if isinstance(noise, DiscrepancyNoise) and len(noise.discrepancy_var) == n_channels:
        return noise.channel_var()
    return np.zeros(n_channels)


def discrepancy_channel_acov(noise: Any, n_channels: int) -> list[np.ndarray] | None:
    """γ_c per channel of a channel-major observation when its discrepancy is correlated along
    the manoeuvre (None otherwise: white or no discrepancy)."""
    if isinstance(noise, DiscrepancyNoise) and len(noise.discrepancy_acov) == n_channels:
        return noise.channel_acov()
    return None


def discrepancy_measured_acov(noise: Any, n_channels: int) -> list[np.ndarray] | None:
    """γ_c per channel of a channel-major observation for the estimate's covariance: the
    correlation the fit weighs by, else the one measured for a white-weighted fit (None: white
    or no discrepancy)."""
    weighed = discrepancy_channel_acov(noise, n_channels)
    if weighed is not None:
        return weighed
    if isinstance(noise, DiscrepancyNoise) and len(noise.discrepancy_measured_acov) \
            == n_channels:
        return [np.asarray(g, float) for _, g in noise.discrepancy_measured_acov]
    return None
