"""What the nodes load from their ``map_path`` and ``unit_path`` parameters (no rclpy).

The compression, diagnosis and model-server nodes name their encoding map by a file path
(``map_path``, ``""`` = the packaged default map) and, for a calibrated unit, its parameter YAML
(``unit_path``, written by ``mfdi calibrate``). :func:`load_node_map` reads the first,
:func:`load_node_unit` both: the unit's map (``<stem>.map.json`` unless ``map_path``), its
calibrated sensor noise and, by the graph's baseline policy (``subtract_baseline``, as ``mfdi
diagnose``'s flag), either its healthy baseline to subtract or its model discrepancy to add to
the noise, its zero of the fault laws and its calibration's uncertainty (a :class:`NodeUnit`);
:func:`unit_parameters` the unit's parameter set and its
hash, the unit's identity across the graph. Reading a map file of either kind without the node
defaults is :func:`mfdi_core.compression.load_map`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any


def load_node_map(map_path: str) -> Any:
    """The encoding map at a node's ``map_path``, or the packaged default map for ``""``."""
    from mfdi_core.compression import EncodingMap, load_default_map

    return EncodingMap.load(map_path) if map_path else load_default_map()


@dataclass(frozen=True)
class NodeUnit:
    """What a node takes from its ``map_path`` and ``unit_path`` (:func:`load_node_unit`)."""

    map: Any
    baseline: Any = None             #: the healthy baseline to subtract, or None
    sensor_sd: float | None = None   #: the calibrated sensor noise, or None
    discrepancy: Any = None          #: the model discrepancy to add to the noise, or None
    zero_point: Any = None           #: the unit's zero of the fault laws, or None
    #: the calibration's uncertainty for the answers' covariance, or None
    calibration_uncertainty: Any = None
    params: Any = None               #: the unit's ``EMAParameters`` (None: nominal)


def load_node_unit(map_path: str, unit_path: str, subtract_baseline: bool = False) -> NodeUnit:
    """The :class:`NodeUnit` of a node's ``map_path``, ``unit_path`` and ``subtract_baseline``:
    without a unit, :func:`load_node_map`; with one (``mfdi calibrate``'s YAML), its map unless
    ``map_path`` and the parameter check of :func:`mfdi_core.fdi.unit.load_unit`. When the
    calibration found a significant healthy baseline, the policy of ``mfdi diagnose``
    (docs/bench.md §4): by default it is *not* subtracted and its size, the unit's model
    discrepancy (:class:`~mfdi_core.fdi.discrepancy.ModelDiscrepancy`), is added to the local
    stage's noise, friction and backlash are read against the unit's zero (§4b) and the
    calibration's uncertainty enters the covariance (§4c); ``subtract_baseline`` subtracts it
    instead (and adds no discrepancy and no zero: the zero was read on the manoeuvres as
    recorded)."""
    if not unit_path:
        return NodeUnit(load_node_map(map_path))
    from mfdi_core.fdi.unit import load_unit

    unit = load_unit(unit_path, map_path or None)
    if subtract_baseline:
        return NodeUnit(unit.encoding_map, unit.baseline, unit.sensor_sd,
                        calibration_uncertainty=unit.calibration_uncertainty,
                        params=unit.params)
    return NodeUnit(unit.encoding_map, None, unit.sensor_sd, unit.discrepancy, unit.zero_point,
                    unit.calibration_uncertainty, unit.params)


def unit_parameters(unit_path: str) -> tuple[Any, str]:
    """(the unit's ``EMAParameters`` or None for ``""``, its :func:`parameter_hash`): the
    identity a node states in ``CompressedSignal.parameter_hash`` and checks on input. Without
    a unit it is the hash of the nominal set."""
    from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash

    params = EMAParameters.from_yaml(unit_path) if unit_path else None
    return params, parameter_hash(default_parameters() if params is None else params)
