"""Two-stage optimal informative compression (Di Fiore, Berri, Mainini §III.A), offline part.

* :class:`FaultDatabase`, :func:`build_database` — HF signals over scaled-LHS incipient faults.
* :class:`EncodingMap` — DMD (stage 1) + SOM (stage 2) selection of the informative samples
  ``x̂``, with the baselines ``qdeim`` and ``uniform``; ``transform(signal) -> y(x̂)``.
* :class:`ChannelMap` — a multi-channel map (I plus phase currents, each compressed), with the
  Fisher-information (D-optimal) selector ``fisher`` (:mod:`.fisher`) trained on Jacobians of the
  expected signal (:class:`JacobianSet`, :func:`build_jacobians`), or the selectors above per
  channel; :func:`load_map` reads either kind of map file.
* :func:`load_default_map` — the map shipped for the default manoeuvre
  (rebuilt by ``mfdi build-map --manoeuvre default --samples 100 --seed 0 --out PATH``).
"""
from __future__ import annotations

from importlib import resources

from mfdi_core.compression.channel_map import CHANNEL_SELECTORS, ChannelMap, load_map
from mfdi_core.compression.channels import CHANNELS, FullSignal, build_channel_databases
from mfdi_core.compression.database import FaultDatabase, build_database
from mfdi_core.compression.encoder import (
    DEFAULT_N_POINTS,
    DEFAULT_SELECTOR,
    SELECTORS,
    EncodingMap,
    fault_sensitivity,
)
from mfdi_core.compression.fisher import greedy_d_optimal
from mfdi_core.compression.jacobians import JacobianSet, build_jacobians

#: File name of the shipped default map inside ``mfdi_core/data``.
DEFAULT_MAP_FILE = "encoding_map_default.json"


def default_map_path() -> str:
    """Path of the shipped default map (``mfdi_core/data/encoding_map_default.json``)."""
    return str(resources.files("mfdi_core").joinpath("data", DEFAULT_MAP_FILE))


def load_default_map() -> EncodingMap:
    """The encoding map shipped for the default manoeuvre (DMD–SOM, 100 HF samples, seed 0)."""
    return EncodingMap.load(default_map_path())


__all__ = ["FaultDatabase", "build_database", "EncodingMap", "load_default_map",
           "default_map_path", "fault_sensitivity", "SELECTORS", "DEFAULT_SELECTOR",
           "DEFAULT_N_POINTS", "DEFAULT_MAP_FILE", "ChannelMap", "load_map", "CHANNEL_SELECTORS",
           "CHANNELS", "FullSignal", "build_channel_databases", "greedy_d_optimal",
           "JacobianSet", "build_jacobians"]
