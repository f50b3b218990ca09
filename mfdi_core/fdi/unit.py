"""A unit's files: its parameters, its encoding map, its calibration side-car, and their checks.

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

from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash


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
    measured with this parameter set and is significant (:mod:`mfdi_core.fdi.baseline`).
    """
    from mfdi_core.compression import default_map_path, load_map

    params = None if params_path is None else EMAParameters.from_yaml(params_path)
    sensor, baseline, note = None, None, "no unit (nominal parameters)"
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
                    baseline, note = _side_car_baseline(doc, parameter_hash(params))
                except ValueError as exc:
                    raise ValueError(f"{files['calibration']}: {exc}") from None
    path = str(default_map_path() if map_path is None else map_path)
    emap = load_map(path)
    check_map_parameters(emap, params, f"map {path}",
                         "the nominal parameters" if params_path is None
                         else f"parameters {params_path}")
    return Unit(params=params, encoding_map=emap, sensor_sd=sensor, map_path=path,
                baseline=baseline, baseline_note=note)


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
