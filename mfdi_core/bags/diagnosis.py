"""Offline diagnosis of a bag: the :class:`mfdi_core.fdi.Diagnoser` applied to recorded manoeuvres.

:func:`diagnose_bag` reads every manoeuvre of the bag's ``/ema/stator_currents`` topic through
the manoeuvre intake (:func:`mfdi_core.bags.manoeuvres.read_manoeuvres`: reassembly, the unit's
healthy baseline, the encoding map's values and, for the local stage, the full signal's),
diagnoses each good one (or, fused, all good ones of one manoeuvre key together) with
in-process models, and lists the bad ones with their reasons; the good ones still get results.
No ROS. The command line (``mfdi diagnose --bag``) is :mod:`mfdi_core.bags.commands`.
"""
from __future__ import annotations

import sys
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mfdi_core.bags.intake import ReadyManoeuvre
from mfdi_core.bags.manoeuvres import BadManoeuvre, BagManoeuvres, read_manoeuvres


@dataclass
class BagDiagnosis:
    """Results of :func:`diagnose_bag`: one per good manoeuvre, plus the rejected ones."""

    bag: str
    results: list[dict[str, Any]] = field(default_factory=list)
    rejected: list[BadManoeuvre] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    #: the parameter file, map and sensor noise used (set by the command line)
    unit: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"bag": self.bag, "unit": self.unit, "results": self.results,
                "rejected": [{"manoeuvre_id": b.manoeuvre_id, "manoeuvre": b.manoeuvre,
                              "reason": b.reason} for b in self.rejected],
                "problems": self.problems}


#: Global-stage budget [HF-equivalent evaluations] of a diagnosis with measured costs: the
#: diagnosis node's (``config/mfdi.yaml``), with its decision time charged.
MEASURED_COST_BUDGET = 40.0


def make_diagnoser(encoding_map: Any, *, method: str = "nm-mfei", budget: float | None = None,
                   seed: int = 0, costs: Sequence[float] | None = None,
                   local_stage: Any = None, params: Any = None) -> Any:
    """The :class:`mfdi_core.fdi.Diagnoser` with in-process models for ``encoding_map``.

    ``costs`` (seconds per LF, HF evaluation) fixes the cost model (and ``budget`` defaults to
    the Diagnoser's); by default the Diagnoser measures wall time per call, which makes the run
    depend on the machine's load, and the diagnosis node's global stage is used:
    :data:`MEASURED_COST_BUDGET` HF-equivalents with the loop's decision time charged
    (``charge_decisions``, ``config/mfdi.yaml``). Uncharged, the LF runs look nearly free and
    the loop's own decisions take the time: measured on ``bags/short_circuit_b``, 267 LF
    evaluations and 316 of the diagnosis's 450 s outside the models (``docs/speed.md``).
    ``local_stage`` (:func:`mfdi_core.fdi.in_process_local_stage`) adds the local stage;
    ``params`` (``EMAParameters``, default nominal) the unit the models simulate.
    """
    from mfdi_core.fdi import Diagnoser, in_process_models

    kwargs: dict[str, Any] = {"method": method, "seed": seed, "local_stage": local_stage}
    if costs is None:
        kwargs["charge_decisions"] = True
        kwargs["budget"] = MEASURED_COST_BUDGET
    else:
        kwargs["costs"] = list(costs)
    if budget is not None:
        kwargs["budget"] = budget
    return Diagnoser(encoding_map, in_process_models(encoding_map, params), **kwargs)


def _observations(encoding_map: Any, local_observation: Any) -> dict[str, Any]:
    """The intake's observations: the map's values, and the local stage's full signal unless
    it works on the map's values (or there is no local stage)."""
    out = {"map": encoding_map}
    if local_observation is not None and local_observation is not encoding_map:
        out["local"] = local_observation
    return out


def _only(found: BagManoeuvres, manoeuvre_ids: Collection[int] | None) -> BagManoeuvres:
    """``found`` restricted to ``manoeuvre_ids`` (all of it for None)."""
    if manoeuvre_ids is None:
        return found
    wanted = {int(i) for i in manoeuvre_ids}
    return BagManoeuvres(ready=[r for r in found.ready if r.manoeuvre_id in wanted],
                         bad=[b for b in found.bad if b.manoeuvre_id in wanted],
                         problems=found.problems, n_chunks=found.n_chunks)


def _groups(ready: list[ReadyManoeuvre], fuse: bool) -> list[list[ReadyManoeuvre]]:
    """One diagnosis per manoeuvre, or (``fuse``) one per manoeuvre key, in order."""
    if not fuse:
        return [[r] for r in ready]
    keys = list(dict.fromkeys(r.manoeuvre.manoeuvre for r in ready))
    return [[r for r in ready if r.manoeuvre.manoeuvre == key] for key in keys]


def _entry(group: list[ReadyManoeuvre], result: Any, encoding_map: Any, fuse: bool,
           history: bool) -> dict[str, Any]:
    """One result of :class:`BagDiagnosis`: the (last) manoeuvre and the diagnosis."""
    man = group[-1].manoeuvre
    entry = {"manoeuvre_id": man.manoeuvre_id, "manoeuvre": man.manoeuvre,
             "stamp_ns": man.stamp_ns, "samples": man.n_samples,
             "map_id": getattr(encoding_map, "map_id", "")}
    if fuse:
        entry["manoeuvre_ids"] = [r.manoeuvre_id for r in group]
    entry.update(result.to_dict())
    if not history:
        entry.pop("history", None)
        entry.pop("overhead", None)
    return entry


def diagnose_bag(path: str | Path, *, method: str = "nm-mfei", budget: float | None = None,
                 seed: int = 0, encoding_map: Any = None,
                 diagnoser_factory: Callable[..., Any] | None = None,
                 progress: Callable[[str], None] | None = None,
                 history: bool = False, costs: Sequence[float] | None = None,
                 local: str = "full", local_budget: int = 800, sensor_noise: float = 0.02,
                 fuse: bool = False, manoeuvre: str | None = None,
                 params: Any = None, baseline: Any = None,
                 manoeuvre_ids: Collection[int] | None = None,
                 discrepancy: Any = None, zero_point: Any = None,
                 calibration_uncertainty: Any = None) -> BagDiagnosis:
    """Diagnose every manoeuvre of a bag offline (no ROS), one result per good manoeuvre.

    Results are ``DiagnosisResult.to_dict()`` plus the manoeuvre's id, key, stamp and sample
    count; the per-evaluation ``history``/``overhead`` are kept only with ``history=True``.
    ``local`` (:data:`mfdi_core.fdi.LOCAL_OBSERVATIONS`) adds the local stage (estimate with
    sd, 95 % interval, adequacy); ``fuse`` diagnoses all good manoeuvres of one manoeuvre key
    together (one health state, joint likelihood: one result listing ``manoeuvre_ids``).

    ``diagnoser_factory(encoding_map, method=, budget=, seed=, costs=, local_stage=)`` defaults
    to :func:`make_diagnoser`; it is built only if the bag has a complete manoeuvre.
    ``params`` (``EMAParameters``, default nominal): the unit's parameters for the models; the
    map must have been built with the same (:func:`mfdi_core.fdi.unit.check_map_parameters`).
    ``baseline`` (:class:`~mfdi_core.fdi.baseline.HealthyBaseline`): the unit's healthy
    baseline, subtracted from every manoeuvre before both stages (one that does not fit it is
    rejected with the reason), its own noise added to the local stage's. ``discrepancy``
    (:class:`~mfdi_core.fdi.discrepancy.ModelDiscrepancy`): the unit's model discrepancy, added
    to the local stage's noise model; ``zero_point``
    (:class:`~mfdi_core.fdi.zero_point.FaultZeroPoint`) the unit's zero of the fault laws,
    applied to its answers; ``calibration_uncertainty`` (:class:`~mfdi_core.fdi.
    calibration_uncertainty.CalibrationUncertainty`) the unit calibration's, added to each
    answer's covariance. ``manoeuvre_ids``: diagnose only these (default: every complete
    manoeuvre).
    """
    from mfdi_core.fdi import in_process_local_stage, local_observation

    if encoding_map is None:
        from mfdi_core.compression import load_default_map

        encoding_map = load_default_map()
    observation = local_observation(local, encoding_map)
    found = _only(read_manoeuvres(path, _observations(encoding_map, observation),
                                  baseline=baseline, manoeuvre=manoeuvre), manoeuvre_ids)
    out = BagDiagnosis(bag=str(path), rejected=list(found.bad), problems=list(found.problems))
    if not found.completed_ids():
        return out
    from mfdi_core.fdi.unit import check_map_parameters

    check_map_parameters(encoding_map, params)
    factory = make_diagnoser if diagnoser_factory is None else diagnoser_factory
    diagnoser = None
    for group in _groups(found.ready, fuse):
        first = group[0].manoeuvre
        if progress is not None:
            ids = ", ".join(str(r.manoeuvre_id) for r in group)
            progress(f"diagnosing manoeuvre(s) {ids} ({first.manoeuvre}, "
                     f"{first.n_samples} samples)")
        if diagnoser is None:
            share = None
            if calibration_uncertainty is not None and observation is not None:
                from mfdi_core.fdi.calibration_uncertainty import in_process_share

                share = in_process_share(calibration_uncertainty, params, observation)
            stage = None if observation is None else in_process_local_stage(
                observation, params=params, sensor_sd=sensor_noise,
                baseline_share=0.0 if baseline is None else baseline.share,
                discrepancy=discrepancy, max_evals=int(local_budget), zero_point=zero_point,
                calibration=share)
            extra_kw = {} if params is None else {"params": params}
            diagnoser = factory(encoding_map, method=method, budget=budget, seed=seed,
                                costs=costs, local_stage=stage, **extra_kw)
        values = np.array([r.values["map"] for r in group])
        extra = np.array([r.values["local"] for r in group]) if "local" in group[0].values \
            else None
        result = diagnoser.diagnose(values if fuse else values[0],
                                    extra if fuse or extra is None else extra[0])
        out.results.append(_entry(group, result, encoding_map, fuse, history))
    return out


def print_diagnosis(diag: BagDiagnosis, out: TextIO | None = None) -> None:
    """Human-readable form of :func:`diagnose_bag`'s results."""
    out = sys.stdout if out is None else out
    w = out.write
    w(f"bag {diag.bag}: {len(diag.results)} manoeuvre(s) diagnosed, {len(diag.rejected)} "
      "rejected\n")
    if diag.unit and diag.unit.get("params"):
        base = diag.unit.get("baseline") or {}
        disc = diag.unit.get("discrepancy") or {}
        what = ("subtracted" if base.get("applied") else
                f"not subtracted ({base.get('why', 'none')})")
        sd = ", ".join(f"{c} {v:.3f} A" for c, v in (disc.get("sd") or {}).items())
        noise = f"added to the noise (sd {sd})" if disc.get("applied") else \
            f"not used ({disc.get('why', 'none')})"
        zero = diag.unit.get("zero_point")
        zero = "; friction and backlash against the unit's zero (" + ", ".join(
            f"{n} {zero['zero'][n]:.4f} ± {zero['sd'][n]:.4f}"
            for n in ("friction", "backlash") if n in zero["zero"]) + ")" \
            if zero else ""
        cal = diag.unit.get("calibration_uncertainty")
        cal = f"; the calibration's uncertainty in the sd ({len(cal['calibrated'])} " \
            f"calibrated, {len(cal['left_at_design'])} left at design)" if cal else ""
        w(f"unit {diag.unit['params']} (map {diag.unit['map']}, sensor noise "
          f"{float(diag.unit['sensor_noise']):.4f} A); healthy baseline {what}; model "
          f"discrepancy {noise}{zero}{cal}\n")
    for r in diag.results:
        k = r.get("k", [])
        names = r.get("names", [])
        w(f"manoeuvre {r['manoeuvre_id']} ({r['manoeuvre']}): method {r.get('method')}, "
          f"discrepancy {float(r.get('discrepancy', float('nan'))):.4g}, evaluations "
          f"{r.get('evaluations')}, elapsed {float(r.get('elapsed_s', 0.0)):.2f} s\n")
        sd = r.get("k_std") or [None] * len(k)
        lo = r.get("k_low") or [None] * len(k)
        hi = r.get("k_high") or [None] * len(k)
        for name, value, s_, a, b in zip(names, k, sd, lo, hi, strict=False):
            extra = "" if s_ is None else f" ± {float(s_):.4f}  95 % [{a:.3f}, {b:.3f}]"
            w(f"    {name:<20} {float(value):.3f}{extra}\n")
        adequacy = r.get("adequacy")
        if adequacy:
            w(f"    adequacy: chi2/nu {adequacy['chi2_ratio']:.3f} (p = "
              f"{adequacy['p_value']:.3g}, noise {adequacy.get('noise', 'model')})\n")
    for b in diag.rejected:
        w(f"manoeuvre {b.manoeuvre_id} ({b.manoeuvre or 'no key'}): REJECTED: {b.reason}\n")
    for p in diag.problems:
        w(f"problem: {p}\n")


def json_default(obj: Any) -> Any:
    """``json.dumps`` ``default`` for numpy arrays and scalars in the results."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")
