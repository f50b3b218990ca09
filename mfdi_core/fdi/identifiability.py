"""How much a signal can tell about k: noise model, Jacobian, Fisher information, Cramér–Rao.

The reference a diagnosis sees is y = μ(k*) + ε: μ(k) is the *expected* observed signal (the
mean over switching realisations, ``spec/identifiability.md`` §1) and ε the sum of the
reference's own switching realisation, the sensor noise and, when the model prediction is an
average of R HF runs, the model's residual switching noise. Per observed value [M, spec §1, §7]

    σ² = (σ_sw² + σ_sensor²) / M + σ_sw² / R   (R = 0: a noise-free model, the 1/R term
                                                 vanishes; M fused references, their mean)

with σ_sw ≈ 0.066 A for I and ≈ 0.073 A for a phase current at 2 kHz, nearly white. For that
Gaussian model the Fisher information on the observed values is (Kay, *Fundamentals of
Statistical Signal Processing I*, 1993, eq. 3.31)

    F = Jᵀ Σ⁻¹ J,     J = ∂μ/∂k,     Σ = diag(σ²),

and no unbiased estimator of k_i has a standard deviation below sqrt((F⁻¹)_ii) (the CRLB,
Kay eq. 3.20); M independent manoeuvres of one health state add their information (sd ∝ 1/√M).
J must be the derivative of the *expected* signal: central differences with a step large
against the switching floor, each side the mean of R realisations (:func:`jacobian`); the
noise such a J still carries is taken out of F (:func:`fisher_information`).

What is observed of a run is set by an *observation*: the full monitored current, or the values
an encoding map keeps (:func:`observe`; a multi-channel map, or the full signal of some
channels, :class:`mfdi_core.compression.channels.FullSignal`, says which channel each value
comes from through ``value_channels``).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema.faults import FAULT_NAMES, validate_fault_vector

#: Switching noise per 2 kHz sample of one HF realisation [M, spec §1 and §7], by channel.
SWITCHING_SD = {"current": 0.066, "phase": 0.073}
#: Sensor noise of the bench's current sensors [A, spec §4: 0.02 A].
SENSOR_SD = 0.02
#: Central-difference step for J: large against the switching floor (spec §3 used 0.03). The
#: J-noise correction of F needs many realisations where the information is small: for the
#: 40-point map the friction bound at k0 measured 0.025 (4 per side, step 0.03), 0.027 (8,
#: 0.05), 0.0098 (16, 0.05) — use 16+ there; the full signal is stable from 6.
JACOBIAN_STEP = 0.05


@dataclass(frozen=True)
class NoiseModel:
    """Per-value noise of reference minus model prediction (module doc, σ² formula).

    ``model_realisations`` R: the prediction is the mean of R HF runs (1 = a single run, as the
    paper's loop; 0 = a noise-free expected signal). ``reference_switching`` False describes a
    reference without its own switching realisation (the paper's same-realisation protocol).
    ``reference_manoeuvres`` M: the reference is the mean of M independent manoeuvres of one
    health state (the joint Gaussian likelihood of M references is that of their mean).
    ``baseline_share`` b: the reference was corrected by a unit's healthy baseline δ̂
    (:mod:`mfdi_core.fdi.baseline`), whose own noise adds b = 1/M_b + 1/R_b of one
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


def measured_noise(Y: np.ndarray, channels: Sequence[str]) -> dict[str, float]:
    """Reference noise sd per channel class from M ≥ 2 manoeuvres of one health state:
    s_c² = Σ_{m, j ∈ c} (y_mj − ȳ_j)² / (n_c (M − 1)), pooled over the class's values (model-free:
    switching plus sensor noise, plus whatever else differs between the manoeuvres)."""
    Y = np.atleast_2d(np.asarray(Y, float))
    if Y.shape[0] < 2:
        raise ValueError("the noise of the reference needs at least 2 manoeuvres")
    var = Y.var(axis=0, ddof=1)
    ch = np.asarray(list(channels))
    return {str(c): float(np.sqrt(var[ch == c].mean())) for c in np.unique(ch)}


def value_channels(encoding_map: Any | None, n_full: int | None = None) -> list[str]:
    """The channel of every observed value: the map's ``value_channels``, else all ``current``."""
    if encoding_map is None:
        if n_full is None:
            raise ValueError("n_full is needed for the full-signal observation")
        return ["current"] * int(n_full)
    chans = getattr(encoding_map, "value_channels", None)
    if chans is not None:
        return list(chans)
    return ["current"] * int(encoding_map.n_points)


def observe(result: Any, encoding_map: Any | None = None) -> np.ndarray:
    """What the diagnosis observes of a simulation: the map's values, or the full current.

    A map with an ``observe(result)`` method (multi-channel) decides itself; a DMD–SOM map of I
    keeps ``transform(result.current)``.
    """
    if encoding_map is None:
        return np.asarray(result.current, dtype=float)
    custom = getattr(encoding_map, "observe", None)
    if custom is not None:
        return np.asarray(custom(result), dtype=float)
    return np.asarray(encoding_map.transform(result.current, manoeuvre=result.manoeuvre),
                      dtype=float)


class ObservedModel:
    """``model(K (m, 7), realisations (m,)) -> (m, n)``: simulate each row, then observe it.

    The model the local stage and the campaigns call: every row its own switching
    realisation (:func:`mfdi_core.ema.simulate`), observed through a map or a
    :class:`~mfdi_core.compression.channels.FullSignal`. Picklable; ``workers`` as
    :func:`mfdi_core.ema.simulate_batch`.
    """

    def __init__(self, observation: Any, fidelity: str = "hf", params: Any = None,
                 manoeuvre: str | None = None, workers: int | None = None) -> None:
        self.observation = observation
        self.fidelity = fidelity
        self.params = params
        self.manoeuvre = manoeuvre if manoeuvre is not None else \
            observation.manoeuvre.split("@")[0]
        self.workers = workers
        self.runs = 0
        self.model_s = 0.0

    def __call__(self, K: np.ndarray, realisations: Sequence[int] | np.ndarray) -> np.ndarray:
        from mfdi_core.ema import simulate_batch

        K = np.clip(np.atleast_2d(np.asarray(K, float)), 0.0, 1.0)
        runs = simulate_batch(K, self.fidelity, self.manoeuvre, params=self.params,
                              workers=self.workers, realisations=np.asarray(realisations))
        self.runs += len(runs)
        self.model_s += float(sum(r.wall_time_s for r in runs))
        return np.array([observe(r, self.observation) for r in runs])


#: ``model(K (m, 7), realisations (m,)) -> (m, n)`` observed HF signals (NaN rows: failed runs).
RealisationModel = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Realisations:
    """Hands out switching-realisation numbers no other run of this diagnosis used."""

    def __init__(self, first: int) -> None:
        self.next = int(first)

    def take(self, n: int) -> np.ndarray:
        """``n`` fresh realisation numbers."""
        out = np.arange(self.next, self.next + int(n))
        self.next += int(n)
        return out


def expected(model: RealisationModel, K: np.ndarray, R: int, reals: Realisations
             ) -> np.ndarray:
    """μ̂ of every row of K: the mean of R runs with fresh realisations, shape (m, n)."""
    K = np.atleast_2d(np.asarray(K, float))
    rows = np.repeat(K, R, axis=0)
    S = np.asarray(model(rows, reals.take(len(rows))), float)
    return S.reshape(len(K), R, -1).mean(axis=1)


def central_jacobian(model: RealisationModel, c: np.ndarray, step: float, R: int,
                     reals: Realisations, bounds: tuple[object, object] = (0.0, 1.0)
                     ) -> np.ndarray:
    """J = ∂μ/∂c at c (n × len(c)): central differences of R-run means (one-sided at a bound).

    ``c`` is a fault vector (7, bounds [0, 1]) or any other input of ``model``, e.g. the
    relative parameter deviations of :mod:`mfdi_core.fdi.calibration` with their own bounds.
    """
    c = np.asarray(c, float)
    d = c.size
    lo = np.clip(c - step, *bounds)
    hi = np.clip(c + step, *bounds)
    plus = np.tile(c, (d, 1))
    minus = plus.copy()
    idx = np.arange(d)
    plus[idx, idx] = hi
    minus[idx, idx] = lo
    mu = expected(model, np.vstack([plus, minus]), R, reals)
    return ((mu[:d] - mu[d:]) / (hi - lo)[:, None]).T


def jacobian(k: object, step: float = JACOBIAN_STEP, realisations: int = 4,
             encoding_map: Any | None = None, params: Any = None,
             manoeuvre: str | None = None, workers: int | None = None) -> np.ndarray:
    """J = ∂μ/∂k (n × 7) by central differences of the realisation-averaged signal.

    Each side of a difference is the mean of ``realisations`` independent HF runs (the two
    sides use different realisations, so their switching noise does not cancel by accident).
    At a bound the difference is one-sided over the same total step.
    """
    kk = validate_fault_vector(k)
    h = float(step)
    if not 0.0 < h <= 0.25:
        raise ValueError(f"step must be in (0, 0.25], got {step!r}")
    if encoding_map is None:
        obs: Any = FullSignal.of(manoeuvre or "default", ("current",))
    else:
        obs = encoding_map
    model = ObservedModel(obs, "hf", params, manoeuvre=manoeuvre, workers=workers)
    return central_jacobian(model, kk, h, int(realisations), Realisations(1))


def fisher_information(J: np.ndarray, sd: np.ndarray | float,
                       jacobian_noise_var: np.ndarray | None = None) -> np.ndarray:
    """F = Jᵀ diag(1/σ²) J (Kay eq. 3.31 for independent Gaussian noise).

    A measured J carries switching noise of its own, which adds E[Nᵀ W N] = diag(Σ_j v_ji/σ_j²)
    to Jᵀ W J (the errors-in-variables bias, Fuller, *Measurement Error Models*, 1987, §1.2)
    and so makes the bound look tighter than it is in the weak directions. Given the per-value
    noise variance ``jacobian_noise_var`` of each column (n × 7, :func:`jacobian_noise_var`),
    that term is subtracted (eigenvalues kept ≥ 1 % of their measured value).
    """
    JJ = np.asarray(J, float)
    w = 1.0 / np.broadcast_to(np.asarray(sd, float), (JJ.shape[0],)) ** 2
    F = JJ.T @ (JJ * w[:, None])
    if jacobian_noise_var is None:
        return F
    v = np.broadcast_to(np.asarray(jacobian_noise_var, float), JJ.shape)
    Fc = F - np.diag(np.sum(v * w[:, None], axis=0))
    lam, V = np.linalg.eigh(0.5 * (Fc + Fc.T))
    lam0 = np.linalg.eigvalsh(0.5 * (F + F.T))
    lam = np.maximum(lam, 0.01 * np.maximum(lam0, 0.0))
    return (V * lam) @ V.T


def jacobian_noise_var(channels: Sequence[str], realisations: int, spans: np.ndarray,
                       noise: NoiseModel | None = None) -> np.ndarray:
    """Per-value variance of a central-difference J whose sides are R-run means (n × 7).

    Each side averages ``realisations`` independent runs, so one difference has variance
    2 σ_sw² / R over the squared span (hi − lo) of its column.
    """
    nm = NoiseModel() if noise is None else noise
    sw2 = np.array([nm.switching_sd ** 2 if c == "current" else nm.phase_switching_sd ** 2
                    for c in channels])
    return (2.0 * sw2 / int(realisations))[:, None] / np.asarray(spans, float)[None, :] ** 2


def difference_spans(k: object, step: float = JACOBIAN_STEP) -> np.ndarray:
    """hi − lo of every column of :func:`jacobian` at k (2·step, less at a bound)."""
    kk = validate_fault_vector(k)
    return np.clip(kk + step, 0.0, 1.0) - np.clip(kk - step, 0.0, 1.0)


def crlb_sd(F: np.ndarray, manoeuvres: int = 1) -> np.ndarray:
    """sqrt(diag(F⁻¹)) / √M: the smallest sd of an unbiased estimator of each k_i (Kay 3.20).

    Directions the information does not reach (a singular F) give ``inf``.
    """
    FF = np.asarray(F, float) * int(manoeuvres)
    w, V = np.linalg.eigh(0.5 * (FF + FF.T))
    tol = 1e-12 * max(float(w.max()), 1e-300)
    good = w > tol
    var = (V[:, good] ** 2 / w[good]).sum(axis=1)
    unreached = (V[:, ~good] ** 2).sum(axis=1) > 1e-9
    var = np.where(unreached, np.inf, var)
    return np.sqrt(var)


@dataclass
class Identifiability:
    """The bound at one k for one observation (JSON through :meth:`to_dict`)."""

    k: np.ndarray
    names: tuple[str, ...]
    crlb_sd: np.ndarray
    sigma: np.ndarray
    jacobian: np.ndarray
    fisher: np.ndarray
    manoeuvres: int
    noise: NoiseModel
    n_values: int

    def to_dict(self, with_jacobian: bool = False) -> dict[str, Any]:
        """Plain JSON: ``names``, ``crlb_sd`` (absolute), ``sigma`` (per value), the settings."""
        d: dict[str, Any] = {
            "k": self.k.tolist(), "names": list(self.names),
            "crlb_sd": [float(x) if np.isfinite(x) else None for x in self.crlb_sd],
            "sigma": self.sigma.tolist(), "manoeuvres": self.manoeuvres,
            "n_values": self.n_values, "noise": self.noise.to_dict()}
        if with_jacobian:
            d["jacobian"] = self.jacobian.tolist()
            d["fisher"] = self.fisher.tolist()
        return d


def identifiability(k: object, encoding_map: Any | None = None, manoeuvres: int = 1,
                    noise: NoiseModel | None = None, step: float = JACOBIAN_STEP,
                    realisations: int = 8, params: Any = None, manoeuvre: str | None = None,
                    workers: int | None = None) -> Identifiability:
    """Cramér–Rao bound per fault at ``k`` for the map's values (or the full current)."""
    kk = validate_fault_vector(k)
    noise = NoiseModel() if noise is None else noise
    if int(manoeuvres) < 1:
        raise ValueError(f"manoeuvres must be >= 1, got {manoeuvres!r}")
    J = jacobian(kk, step, realisations, encoding_map, params, manoeuvre, workers)
    chans = value_channels(encoding_map, J.shape[0])
    sd = noise.value_sd(chans)
    F = fisher_information(J, sd, jacobian_noise_var(chans, realisations,
                                                     difference_spans(kk, step), noise))
    return Identifiability(k=kk, names=tuple(FAULT_NAMES), crlb_sd=crlb_sd(F, manoeuvres),
                           sigma=sd, jacobian=J, fisher=F, manoeuvres=int(manoeuvres),
                           noise=noise, n_values=J.shape[0])
