"""A unit's files: its design, its parameters, its encoding map, its calibration side-car.

A unit's **design** (:class:`UnitDesign`, :func:`load_design`) is what is known about it before
any calibration: a flat parameter YAML of the values its data sheet states (they differ from
the nominal set and stay fixed) and, under the reserved key ``calibrate``, optional extra
candidates — a list of names, or a mapping name → start value for a value known only
roughly. The calibration starts from the design and fits the identifiable ones of its
candidates: the default candidate set minus the fixed keys, plus the extras.

A unit is one actuator as built. Its files sit beside its parameter YAML ``unit.yaml``
(:func:`unit_files`): ``unit.calibration.json``, the side-car :func:`mfdi_core.fdi.calibration.
calibrate` writes (calibrated parameters with their sd, noise estimates, parameter hash, the
healthy baseline), and ``unit.map.json``, the encoding map built with the unit's parameters.
:func:`load_unit` reads what a diagnosis needs of them — parameters, map, sensor noise and
healthy baseline — and refuses a map built with other parameters (:func:`check_map_parameters`,
which the nodes also apply to the maps they are given).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mfdi_core.ema.params import (
    EMAParameters,
    default_parameters,
    parameter_hash,
    read_parameter_mapping,
    unknown_key_message,
)

#: The reserved key of a design file that lists extra calibration candidates.
CALIBRATE_KEY = "calibrate"


@dataclass(frozen=True)
class UnitDesign:
    """What is known about a unit before calibration (module doc): the base parameter set
    (nominal + the design's values + the start values), the keys the design fixes, and the
    calibration's candidates."""

    params: EMAParameters
    fixed: dict[str, float | int]
    candidates: tuple[str, ...]
    source: str = "nominal"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON (the calibration side-car's ``design``)."""
        return {"source": self.source, "fixed": dict(self.fixed),
                "candidates": list(self.candidates),
                "parameter_hash": parameter_hash(self.params)}


def load_design(path: str | Path | None = None, candidates: Any = None) -> UnitDesign:
    """The design of a unit from its file (module doc), or the nominal set for None.

    ``candidates`` (names) replaces the default candidate set (the design's fixed keys are
    still taken out, its extras still added). Every bad key is reported by
    :meth:`EMAParameters.from_dict`; a ``calibrate`` entry naming a fixed key, an unknown
    name or a bad start value raises ``ValueError`` naming it.
    """
    from mfdi_core.fdi.parameter_model import CANDIDATES

    default = tuple(CANDIDATES if candidates is None else candidates)
    if path is None:
        return UnitDesign(default_parameters(), {}, default)
    data = dict(read_parameter_mapping(path))
    extra = data.pop(CALIBRATE_KEY, None) or []
    source = str(path)
    fixed = EMAParameters.from_dict(data, source=source)
    if isinstance(extra, dict):
        starts = dict(extra)
    elif isinstance(extra, list) and all(isinstance(x, str) for x in extra):
        starts = {}
        extra_names = list(extra)
    else:
        raise ValueError(f"{source}: {CALIBRATE_KEY}: a list of parameter names or a mapping "
                         f"name → start value, got {extra!r}")
    if isinstance(extra, dict):
        extra_names = [str(k) for k in starts]
    meta = {f: None for f in EMAParameters.field_names()}
    unknown = [unknown_key_message(n, meta) for n in extra_names if n not in meta]
    if unknown:
        raise ValueError(f"{source}: {CALIBRATE_KEY}: " + "; ".join(unknown))
    both = sorted(set(extra_names) & set(data))
    if both:
        raise ValueError(f"{source}: {', '.join(both)}: both fixed (a value) and under "
                         f"{CALIBRATE_KEY} (a candidate); keep one")
    base = EMAParameters.from_dict(starts, source=f"{source}: {CALIBRATE_KEY}", base=fixed)
    names = [n for n in default if n not in data] + [n for n in extra_names if n not in default]
    return UnitDesign(base, {str(k): getattr(fixed, str(k)) for k in data}, tuple(names),
                      source)


def unit_files(params_path: str | Path) -> dict[str, Path]:
    """The files of a unit beside its YAML ``unit.yaml``: ``calibration`` (the side-car
    ``unit.calibration.json``) and ``map`` (``unit.map.json``, its encoding map)."""
    p = Path(params_path)
    return {"params": p, "calibration": p.with_name(p.stem + ".calibration.json"),
            "map": p.with_name(p.stem + ".map.json")}


def check_map_parameters(encoding_map: Any, params: EMAParameters | None,
                         map_name: str = "the encoding map",
                         params_name: str = "the nominal parameters") -> None:
    """Refuse (``ValueError``, one line) a map built with other parameters than the models'."""
    want = parameter_hash(default_parameters() if params is None else params)
    have = getattr(encoding_map, "params_hash", None)
    if have is not None and have != want:
        raise ValueError(f"parameter mismatch: {map_name} was built with parameter hash "
                         f"{str(have)[:12]}, the models use {params_name} (hash {want[:12]}); "
                         "build the map with the same parameters (mfdi build-map --params "
                         "FILE, or mfdi calibrate, which writes <stem>.map.json)")


@dataclass
class Unit:
    """A unit's parameters, its encoding map and its sensor noise (:func:`load_unit`)."""

    params: EMAParameters | None
    encoding_map: Any
    sensor_sd: float | None
    map_path: str
    #: the side-car's healthy baseline, when it is significant and of this parameter set
    baseline: Any = None
    #: why there is none (no side-car, none measured, not significant, other parameters)
    baseline_note: str = "no unit (nominal parameters)"
    #: the unit's model discrepancy as noise (:class:`~mfdi_core.fdi.discrepancy.
    #: ModelDiscrepancy`, from the same healthy baseline), what a diagnosis applies by default
    discrepancy: Any = None
    #: the unit's zero of the fault laws (:class:`~mfdi_core.fdi.zero_point.FaultZeroPoint`,
    #: measured by the calibration on its healthy manoeuvres), what a diagnosis applies
    zero_point: Any = None
    #: the calibration's own uncertainty (:class:`~mfdi_core.fdi.calibration_uncertainty.
    #: CalibrationUncertainty`, from the side-car), what a diagnosis's covariance takes in
    calibration_uncertainty: Any = None

    def discrepancy_summary(self, applied: bool = True) -> dict[str, Any]:
        """What the diagnosis did with the model discrepancy (for its JSON)."""
        if self.discrepancy is None:
            return {"applied": False, "why": self.baseline_note}
        d = self.discrepancy.to_dict()
        d["applied"] = bool(applied)
        return d

    def baseline_summary(self, applied: bool = True) -> dict[str, Any]:
        """What the diagnosis did with the baseline (for its JSON)."""
        if self.baseline is None:
            return {"applied": False, "why": self.baseline_note}
        d = self.baseline.to_dict(discrepancy=False)
        d["applied"] = bool(applied)
        if not applied:
            d["why"] = "--no-baseline"
        return d


def load_unit(params_path: str | Path | None = None, map_path: str | Path | None = None
              ) -> Unit:
    """Parameters, map and sensor noise for a diagnosis; refuses a parameter/map mismatch.

    No ``params_path``: the nominal set (and the shipped map unless ``map_path``). With it:
    the map is ``map_path`` or, by default, ``<stem>.map.json`` beside the YAML; the sensor
    noise is the side-car's (``<stem>.calibration.json``) when it describes this very
    parameter set, else None (the caller's default); so is its healthy baseline, when it was
    measured with this parameter set and is significant (:mod:`mfdi_core.fdi.baseline`), and
    the model discrepancy it gives (:class:`~mfdi_core.fdi.discrepancy.ModelDiscrepancy`), its
    zero of the fault laws and its calibration's uncertainty.
    """
    from mfdi_core.compression import default_map_path, load_map

    params = None if params_path is None else EMAParameters.from_yaml(params_path)
    sensor, baseline, zero, note = None, None, None, "no unit (nominal parameters)"
    uncertainty = None
    if params_path is not None:
        files = unit_files(params_path)
        if map_path is None:
            map_path = files["map"]
            if not Path(map_path).exists():
                raise FileNotFoundError(
                    f"{map_path}: no encoding map for the unit {params_path} (mfdi calibrate "
                    f"writes it; or mfdi build-map --params {params_path} --out {map_path}; "
                    "or pass --map)")
        note = f"no side-car {files['calibration']}"
        if files["calibration"].exists():
            doc = json.loads(files["calibration"].read_text(encoding="utf-8"))
            note = "the side-car describes another parameter set"
            if doc.get("parameter_hash") == parameter_hash(params):
                sensor = float(doc["noise"]["sensor_noise"])
                try:
                    zero = _side_car_zero_point(doc)
                    baseline, note = _side_car_baseline(doc, parameter_hash(params))
                    uncertainty = _side_car_uncertainty(doc, params)
                except ValueError as exc:
                    raise ValueError(f"{files['calibration']}: {exc}") from None
    path = str(default_map_path() if map_path is None else map_path)
    emap = load_map(path)
    check_map_parameters(emap, params, f"map {path}",
                         "the nominal parameters" if params_path is None
                         else f"parameters {params_path}")
    from mfdi_core.fdi.discrepancy import ModelDiscrepancy

    return Unit(params=params, encoding_map=emap, sensor_sd=sensor, map_path=path,
                baseline=baseline, baseline_note=note,
                discrepancy=None if baseline is None else ModelDiscrepancy.from_baseline(
                    baseline), zero_point=zero, calibration_uncertainty=uncertainty)


def _side_car_zero_point(doc: dict[str, Any]) -> Any:
    """The side-car's zero of the fault laws (None when the calibration measured none)."""
    from mfdi_core.fdi.zero_point import FaultZeroPoint

    entry = doc.get("zero_point")
    if not entry:
        return None
    try:
        return FaultZeroPoint.from_dict(entry)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"zero_point: missing or malformed entry {exc}") from None


def _side_car_uncertainty(doc: dict[str, Any], params: EMAParameters) -> Any:
    """The calibration's uncertainty in the side-car (None when it calibrated nothing)."""
    from mfdi_core.fdi.calibration_uncertainty import CalibrationUncertainty

    try:
        return CalibrationUncertainty.from_side_car(doc, params)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"calibrated: missing or malformed entry {exc}") from None


def _side_car_baseline(doc: dict[str, Any], params_hash: str) -> tuple[Any, str]:
    """The side-car's healthy baseline if it applies (else None) and why not."""
    from mfdi_core.fdi.baseline import HealthyBaseline

    entry = doc.get("baseline")
    if not entry:
        return None, "the calibration measured no healthy baseline"
    base = HealthyBaseline.from_dict(entry)
    if base.parameter_hash != params_hash:
        return None, "the healthy baseline was measured with other parameters"
    if not base.applied:
        return None, f"the healthy baseline is not significant: {base.summary()}"
    return base, ""
