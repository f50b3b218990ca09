"""The Diagnoser facade: multifidelity Bayesian fault identification on compressed signals.

Seed paper §III.B, eq. 7: k̃ = argmin_{k ∈ [0,1]^7} δ(k), δ(k) = ||ŷ(k*) − y_M(k)|| on the
informative samples x̂ of an encoding map, solved with :class:`mfdi_core.bayes.loop.MFBO`
(AR1 MF-GP + MFEI / NM-MFEI, or the single-fidelity EGO baseline).

The only coupling to the models is a sequence of callables ordered low → high fidelity::

    model(K: np.ndarray (n, 7)) -> np.ndarray (n, len(x̂))     # compressed signals

so the same loop runs on in-process simulators (:func:`in_process_models`), ROS model services
or a cluster. Bad model output is a *failed evaluation* (recorded in the history with its reason,
the loop continues): NaN/inf values, an exception, a time-out (``timeout_s``), or the wrong
number of values. One exception [A]: if the **first** call of a level already returns signals of
the wrong length, the map and model do not belong together and :meth:`Diagnoser.diagnose`
raises ``ValueError`` (nothing useful could come out of the run).

The estimate [``docs/identifiability.md`` §5]: the global stage ends with the plug-in rule (the
sampled point of least posterior mean, Picheny et al. 2013), not the luckiest observation; a
:class:`~mfdi_core.fdi.local_stage.LocalStage`, when given, then fits the residual vector from
that point and its short-circuit permutations with a χ² stop rule, and gives every fault a
standard deviation and a 95 % interval (Laplace approximation, widened by the residual the
noise does not explain) and the fit its adequacy (χ²/ν and p-value against the switching noise
measured at the estimate), in all and per channel (``adequacy["channels"]``: I and each phase,
so a user sees which signal the model fails). M references of one health state (rows of a 2-D
reference) are fused by their mean, whose noise the local stage divides by M.

Defaults [A] for the EMA problem: the simulator output chatters (hysteresis switching), so δ
jumps by ~0.5 A for any change of k however small; the GP therefore estimates a nugget by MLE
(``fit_noise=True``), which then acts as σ_ε in α2 and in the fantasies.
"""
from __future__ import annotations

import copy
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mfdi_core.bayes.loop import (
    METHODS,
    MFBO,
    EvalOutcome,
    FatalObjectiveError,
    OptimizationResult,
)
from mfdi_core.ema.faults import FAULT_NAMES, N_FAULTS
from mfdi_core.fdi.discrepancy import discrepancy
from mfdi_core.fdi.fit_coordinates import PHASE
from mfdi_core.fdi.fit_covariance import channel_adequacy
from mfdi_core.fdi.local_stage import LocalFit, LocalStage

#: Two-sided 95 % normal quantile for the reported intervals.
Z95 = 1.959963984540054

ModelFn = Callable[[np.ndarray], np.ndarray]


def fault_names() -> tuple[str, ...]:
    """``mfdi_core.ema.FAULT_NAMES`` (the fault vector's one home)."""
    return tuple(FAULT_NAMES)


@dataclass
class DiagnosisResult:
    """Outcome of one diagnosis (JSON-able through :meth:`to_dict`): the global search's
    :class:`~mfdi_core.bayes.loop.OptimizationResult` (``search``, in fault coordinates: its
    x is k, its value δ) and what the diagnosis adds — the fault names, the estimate ``k`` (the
    local stage's when it ran, else the search's), the whole diagnosis's wall time, and the
    local stage's sd, interval and adequacy.

    The search's fields read through under the diagnosis's names (``discrepancy`` = δ of the
    search's point, ``refined_k`` / ``refined_discrepancy`` its Nelder–Mead refinement,
    ``history`` with k, δ and best δ for x, value and best value); ``spent`` and
    ``model_cost_s`` add the local stage's HF runs and model time to the search's.
    """

    search: OptimizationResult
    names: tuple[str, ...]
    k: np.ndarray | None
    elapsed_s: float
    map_id: str | None = None
    global_k: np.ndarray | None = None
    k_std: np.ndarray | None = None
    #: 95 % interval per fault, in [0, 1]; for the eccentricity phase k7 an arc
    #: k ± min(1.96 sd, 0.5) that may leave [0, 1) (read modulo 1)
    k_low: np.ndarray | None = None
    k_high: np.ndarray | None = None
    adequacy: dict[str, Any] | None = None
    local_evaluations: int = 0
    #: model time of the local stage's HF runs [s]
    local_model_s: float = 0.0
    local_stop: str | None = None
    manoeuvres: int = 1
    #: the model's k and sd before the unit's zero point (mfdi_core.fdi.zero_point), and it
    model_k: np.ndarray | None = None
    model_k_std: np.ndarray | None = None
    zero_point: dict[str, Any] | None = None

    @property
    def discrepancy(self) -> float | None:
        """δ at the search's point."""
        return self.search.value

    @property
    def method(self) -> str:
        return self.search.method

    @property
    def history(self) -> list[dict[str, Any]]:
        """The search's evaluations, with k, δ and best δ for x, value and best value."""
        out = []
        for h in self.search.history:
            h = dict(h)
            h["k"] = h.pop("x")
            h["delta"] = h.pop("value")
            h["best_delta"] = h.pop("best_value")
            out.append(h)
        return out

    @property
    def evaluations(self) -> list[int]:
        return self.search.evaluations

    @property
    def failed_evaluations(self) -> list[int]:
        return self.search.failed_evaluations

    @property
    def model_cost_s(self) -> float:
        """Model time of the search and of the local stage [s]."""
        return self.search.model_cost_s + self.local_model_s

    @property
    def converged(self) -> bool:
        return self.search.converged

    @property
    def stop_reason(self) -> str:
        return self.search.stop_reason

    @property
    def budget(self) -> float:
        return self.search.budget

    @property
    def spent(self) -> float:
        """HF-equivalent cost of the search plus the local stage's HF runs."""
        return float(self.search.spent) + float(self.local_evaluations)

    @property
    def costs(self) -> list[float]:
        return self.search.costs

    @property
    def iterations(self) -> int:
        return self.search.iterations

    @property
    def refined_k(self) -> np.ndarray | None:
        return self.search.refined_x

    @property
    def refined_discrepancy(self) -> float | None:
        return self.search.refined_value

    @property
    def refine_evaluations(self) -> int:
        return self.search.refine_evaluations

    @property
    def overhead(self) -> list[dict[str, Any]]:
        return self.search.overhead

    #: the keys of :meth:`to_dict`, in order
    FIELDS = ("k", "discrepancy", "method", "history", "evaluations", "failed_evaluations",
              "model_cost_s", "elapsed_s", "converged", "stop_reason", "names", "budget",
              "spent", "costs", "iterations", "map_id", "refined_k", "refined_discrepancy",
              "refine_evaluations", "overhead", "global_k", "k_std", "k_low", "k_high",
              "adequacy", "local_evaluations", "local_stop", "manoeuvres", "model_k",
              "model_k_std", "zero_point")

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON dictionary (arrays → lists, non-finite floats → None)."""
        d = {key: copy.deepcopy(getattr(self, key)) for key in self.FIELDS}
        for key in ("k", "refined_k", "global_k", "k_std", "k_low", "k_high", "model_k",
                    "model_k_std"):
            v = getattr(self, key)
            d[key] = None if v is None else [float(x) if np.isfinite(x) else None for x in v]
        d["names"] = list(self.names)
        d["costs"] = [None if not np.isfinite(c) else float(c) for c in self.costs]
        return d


class _Objective:
    """Wraps a compressed-signal model into δ(K) with the failure rules of the module doc."""

    def __init__(self, model: ModelFn, reference: np.ndarray, level: int) -> None:
        self.model = model
        self.reference = reference
        self.level = level
        self.calls = 0

    def __call__(self, K: np.ndarray) -> EvalOutcome:
        n = K.shape[0]
        first = self.calls == 0
        self.calls += 1
        out = self.model(np.array(K, dtype=float))
        try:
            sig = np.asarray(out, dtype=float)
        except (TypeError, ValueError):
            return EvalOutcome(np.full(n, np.nan), ["model returned a non-numeric result"] * n)
        m = self.reference.size
        if sig.ndim == 1 and n == 1:
            sig = sig[None, :]
        if sig.ndim != 2 or sig.shape != (n, m):
            msg = (f"model {self.level} returned signals of shape {sig.shape}, expected "
                   f"({n}, {m}) (the encoding map has {m} informative samples)")
            if first and sig.ndim == 2 and sig.shape[0] == n:
                raise ModelMismatchError(msg)
            return EvalOutcome(np.full(n, np.nan), [msg] * n)
        d = discrepancy(self.reference, sig)
        errs = [None if np.isfinite(v) else "model returned NaN/inf values" for v in d]
        return EvalOutcome(d, errs)


class ModelMismatchError(ValueError, FatalObjectiveError):
    """A model's signals do not have the encoding map's length (raised, never recorded)."""


class Diagnoser:
    """Identify the fault vector k ∈ [0,1]^7 from a reference compressed signal.

    Parameters
    ----------
    encoding_map:
        The :class:`~mfdi_core.compression.EncodingMap` the reference and the models use
        (only ``n_points``/``sample_indices`` and ``map_id`` are read here).
    models:
        Callables ordered low → high fidelity, ``model(K (n, 7)) -> (n, len(x̂))``.
    method:
        ``"nm-mfei"`` (default), ``"mfei"`` or ``"ego"`` (HF only: the last model).
    budget:
        HF-equivalent evaluations (λ_l measured as wall time per model call unless ``costs``).
    seed:
        Seeds the initial LHS designs and the acquisition search.
    local_stage:
        A :class:`~mfdi_core.fdi.local_stage.LocalStage` run after the global stage (None: the
        paper's scheme alone, no uncertainty).
    options:
        Passed to :class:`~mfdi_core.bayes.loop.MFBO` (``n_init``, ``q``, ``target``,
        ``acq_tol``, ``refine_evals``, ``timeout_s``, ``max_wall_s``, ``max_iter``, ...).
    """

    def __init__(self, encoding_map: Any, models: Sequence[ModelFn], method: str = "nm-mfei",
                 budget: float = 60.0, seed: int = 0, costs: Sequence[float] | None = None,
                 fit_noise: bool = True, local_stage: LocalStage | None = None,
                 **options: Any) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
        try:
            b = float(budget)
        except (TypeError, ValueError):
            raise ValueError(f"budget must be a positive number, got {budget!r}") from None
        if not (np.isfinite(b) and b > 0):
            raise ValueError(f"budget must be a positive number, got {budget!r}")
        models = list(models)
        if not models or not all(callable(m) for m in models):
            raise ValueError("models must be a non-empty sequence of callables (low -> high)")
        if method != "ego" and len(models) < 2:
            raise ValueError(f"method {method!r} needs >= 2 models (low -> high fidelity)")
        n = _map_length(encoding_map)
        self.encoding_map = encoding_map
        self.n_values = n
        self.models = models
        self.method = method
        self.budget = b
        self.seed = int(seed)
        self.costs = costs
        self.fit_noise = bool(fit_noise)
        self.local_stage = local_stage
        self.options = options
        self.names = fault_names()

    def diagnose(self, reference_values: np.ndarray,
                 local_reference: np.ndarray | None = None) -> DiagnosisResult:
        """Identify k from ``ŷ(k*)`` (length len(x̂)), or from M rows of one health state.

        ``local_reference`` is the reference in the local stage's observation (default: the
        map values, when the stage observes through the map); rows again mean M manoeuvres.
        """
        ref, m = _references(reference_values, self.n_values, "reference")
        local_ref = reference_values if local_reference is None else local_reference
        if self.local_stage is not None:  # refuse a bad local reference before any work
            _, m_local = _references(local_ref, _map_length(self.local_stage.observation),
                                     "local reference")
            if m_local != m:
                raise ValueError(f"{m} references but {m_local} local references")
        objectives = [_Objective(mdl, ref, i) for i, mdl in enumerate(self.models)]
        opt = MFBO(objectives, np.tile([[0.0, 1.0]], (N_FAULTS, 1)), method=self.method,
                   budget=self.budget, costs=self.costs, seed=self.seed,
                   fit_noise=self.fit_noise, **self.options)
        t0 = time.perf_counter()
        try:
            res = opt.run()
        except ModelMismatchError as exc:
            raise ValueError(f"encoding map / model mismatch: {exc}") from None
        out = _to_diagnosis(res, self.names, getattr(self.encoding_map, "map_id", None),
                            time.perf_counter() - t0)
        out.manoeuvres = m
        out.global_k = None if res.x is None else np.asarray(res.x, float)
        if self.local_stage is not None and res.x is not None:
            self._local(out, res, local_ref, m)
        out.elapsed_s = time.perf_counter() - t0
        return out

    def _local(self, out: DiagnosisResult, res: OptimizationResult, local_ref: np.ndarray,
               m: int) -> None:
        from dataclasses import replace

        stage = self.local_stage
        assert stage is not None
        n_local = _map_length(stage.observation)
        y, m_local = _references(local_ref, n_local, "local reference")
        if m_local != m:
            raise ValueError(f"{m} references but {m_local} local references")
        # M fused references: σ²/M of their own; a model mean of 2M runs keeps its share of the
        # residual noise what it is for one manoeuvre (1/3), so the sd can fall as 1/√M
        stage = replace(stage, noise=replace(stage.noise, reference_manoeuvres=m),
                        model_runs=stage.model_runs * m)
        cands = [np.asarray(x, float) for x in (res.posterior_x, res.x) if x is not None]
        model_s0 = float(getattr(stage.model, "model_s", 0.0))
        try:
            fit, fits, spent = stage.run(y, cands, seed=self.seed)
        except ValueError as exc:  # e.g. a budget too small for a fit: keep the global result
            out.local_stop = f"not run: {exc}"
            return
        _apply_fit(out, fit, fits, spent, value_channel_names(stage.observation))
        if stage.zero_point is not None:
            stage.zero_point.apply(out)
        out.local_model_s = float(getattr(stage.model, "model_s", 0.0)) - model_s0


def _references(values: np.ndarray, n: int, what: str) -> tuple[np.ndarray, int]:
    """The mean of M reference rows (or the one reference) and M; clear errors otherwise."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != n:
        raise ValueError(f"{what} has shape {np.shape(values)}, but the encoding map has "
                         f"{n} informative samples (pass {n} values, or M rows of {n})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} values contain NaN/inf")
    return arr.mean(axis=0), int(arr.shape[0])


def value_channel_names(observation: Any) -> list[str]:
    """The channel (``current``, ``phase_a`` …) of every value of an observation: a full
    signal's channels sample by sample, a channel map's sources, else all ``current`` (a map
    of I)."""
    if hasattr(observation, "channels") and hasattr(observation, "n_samples"):
        return [c for c in observation.channels for _ in range(int(observation.n_samples))]
    sources = getattr(observation, "value_sources", None)
    if sources is not None:
        return [str(c) for c, _ in sources]
    return ["current"] * _map_length(observation)


def _apply_fit(out: DiagnosisResult, fit: LocalFit, fits: list[LocalFit], spent: int,
               names: Sequence[str] | None = None) -> None:
    """Put the local stage's estimate, sd, 95 % interval and adequacy into the result; the
    adequacy per channel (:func:`~mfdi_core.fdi.fit_covariance.channel_adequacy`) when the
    values' channel ``names`` are given and the noise was measured."""
    out.k = np.asarray(fit.k, float)
    out.k_std = np.asarray(fit.k_std, float)
    out.k_low = np.clip(out.k - Z95 * out.k_std, 0.0, 1.0)
    out.k_low[list(fit.zero_compatible)] = 0.0  # the data do not reject "absent"
    out.k_high = np.clip(out.k + Z95 * out.k_std, 0.0, 1.0)
    half = min(Z95 * float(out.k_std[PHASE]), 0.5)  # the phase's interval is an arc, mod 1
    out.k_low[PHASE], out.k_high[PHASE] = out.k[PHASE] - half, out.k[PHASE] + half
    measured = fit.adequacy or {}
    out.adequacy = {"chi2": measured.get("chi2", fit.chi2), "dof": fit.dof,
                    "chi2_ratio": measured.get("chi2_ratio", fit.chi2_ratio),
                    "p_value": measured.get("p_value", fit.p_value),
                    "noise": "measured" if measured else "model",
                    "switching_sd": measured.get("switching_sd"),
                    "model_chi2_ratio": fit.chi2_ratio, "fits": len(fits),
                    "zero_compatible": [out.names[i] for i in fit.zero_compatible],
                    "fit_chi2_ratios": [(f.adequacy or {}).get("chi2_ratio", f.chi2_ratio)
                                        for f in fits]}
    terms = measured.get("value_chi2")
    if terms is not None and names is not None and len(names) == len(terms):
        out.adequacy["channels"] = channel_adequacy(terms, names)
    out.local_evaluations = int(spent)
    out.local_stop = fit.stop_reason


def _map_length(encoding_map: Any) -> int:
    for attr in ("n_points", "sample_indices"):
        try:
            v = getattr(encoding_map, attr)
        except (AttributeError, ValueError):
            continue
        n = int(v) if attr == "n_points" else int(len(v))
        if n > 0:
            return n
    raise ValueError("encoding_map must be a fitted EncodingMap (needs n_points or "
                     "sample_indices)")


def _to_diagnosis(res: OptimizationResult, names: tuple[str, ...], map_id: str | None,
                  elapsed: float) -> DiagnosisResult:
    return DiagnosisResult(search=res, names=names, k=res.x, elapsed_s=elapsed, map_id=map_id)


class InProcessModel:
    """Picklable compressed-signal model: ``simulate`` each row, then ``encoding_map.transform``."""

    def __init__(self, encoding_map: Any, fidelity: str, params: Any = None,
                 manoeuvre: str | None = None) -> None:
        self.encoding_map = encoding_map
        self.fidelity = fidelity
        self.params = params
        self.manoeuvre = manoeuvre

    def __call__(self, K: np.ndarray) -> np.ndarray:
        """The deterministic run of every row, in this process; a batch of HF rows runs
        ``LANES`` at a time in lock step (:func:`mfdi_core.ema.run_blocks.simulate_rows`)."""
        from mfdi_core.ema.run_blocks import simulate_rows

        K = np.clip(np.atleast_2d(np.asarray(K, float)), 0.0, 1.0)
        out = np.empty((K.shape[0], self.encoding_map.n_points))
        runs = simulate_rows(K, 0, self.fidelity, self.manoeuvre, params=self.params,
                             workers=1)
        for i, r in enumerate(runs):
            out[i] = self.encoding_map.transform(r.current, manoeuvre=r.manoeuvre)
        return out


def in_process_models(encoding_map: Any, params: Any = None, manoeuvre: str | None = None
                      ) -> list[InProcessModel]:
    """``[lf, hf]`` compressed-signal models on :func:`mfdi_core.ema.simulate`.

    ``manoeuvre`` defaults to the map's; a different one raises ``ValueError`` (the map refuses
    signals of another manoeuvre, ``docs/contracts.md``, contract 3).
    """
    from mfdi_core.ema import get_manoeuvre

    key = encoding_map.manoeuvre
    if manoeuvre is None:
        man = key.split("@")[0]
    else:
        man = manoeuvre
        if get_manoeuvre(man).key != key:
            raise ValueError(f"manoeuvre {manoeuvre!r} ({get_manoeuvre(man).key}) does not match "
                             f"the encoding map's {key!r}")
    return [InProcessModel(encoding_map, "lf", params, man),
            InProcessModel(encoding_map, "hf", params, man)]


#: What a local stage can compare: I + phases A, B (full 2 kHz), I alone, the map's values;
#: ``none`` runs the paper's global scheme alone.
LOCAL_OBSERVATIONS = ("full", "current", "map", "none")


def local_observation(kind: str, encoding_map: Any) -> Any | None:
    """The observation of a local stage of ``kind`` (:data:`LOCAL_OBSERVATIONS`) for a map."""
    from mfdi_core.compression.channels import FullSignal

    if kind not in LOCAL_OBSERVATIONS:
        raise ValueError(f"local observation must be one of {', '.join(LOCAL_OBSERVATIONS)}, "
                         f"got {kind!r}")
    man = encoding_map.manoeuvre.split("@")[0]
    return {"full": lambda: FullSignal.of(man), "map": lambda: encoding_map,
            "current": lambda: FullSignal.of(man, ("current",)),
            "none": lambda: None}[kind]()


def in_process_local_stage(observation: Any, params: Any = None, workers: int | None = None,
                           sensor_sd: float | None = None, baseline_share: float = 0.0,
                           discrepancy: Any = None, **settings: Any) -> LocalStage:
    """A :class:`LocalStage` on :func:`mfdi_core.ema.simulate` (HF) through ``observation``.

    ``observation`` is the encoding map (the local stage then compares the map's values) or a
    :class:`~mfdi_core.compression.channels.FullSignal` (full I, or I plus phases).
    ``sensor_sd`` defaults to the noise model's 0.02 A; ``baseline_share`` is that of a
    healthy baseline the references were corrected by (:mod:`mfdi_core.fdi.baseline`);
    ``discrepancy`` (:class:`~mfdi_core.fdi.discrepancy.ModelDiscrepancy`) adds the unit's
    model discrepancy to the noise model; ``settings`` go to :class:`LocalStage`.
    """
    from mfdi_core.fdi.identifiability import NoiseModel, ObservedModel

    noise = NoiseModel(baseline_share=float(baseline_share)) if sensor_sd is None else \
        NoiseModel(sensor_sd=float(sensor_sd), baseline_share=float(baseline_share))
    if discrepancy is not None:
        noise = discrepancy.noise(noise, list(dict.fromkeys(value_channel_names(observation))))
    return LocalStage(model=ObservedModel(observation, "hf", params, workers=workers),
                      observation=observation, noise=noise, **settings)
