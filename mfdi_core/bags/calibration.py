"""A unit calibrated from recorded data: the calibration applied to the healthy manoeuvres of bags.

:func:`calibrate_unit` fits a unit's identifiable nominal parameters to healthy manoeuvres of
one profile (:func:`mfdi_core.fdi.calibration.calibrate` on their full-signal values), measures
its healthy baseline (:func:`mfdi_core.fdi.baseline.estimate_baseline`) and builds the unit's
encoding map, and writes the unit's files. The manoeuvres come from bags through the manoeuvre
intake (:func:`mfdi_core.bags.manoeuvres.bag_manoeuvres`); the command line
(``mfdi calibrate --bag``) is :mod:`mfdi_core.bags.commands`.
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.bags.intake import observe
from mfdi_core.bags.stream import CompletedManoeuvre


def _report(cal: Any, n_candidates: int) -> list[str]:
    """The report lines of a calibration: fit, each calibrated parameter, those left nominal."""
    msg = [f"calibrated {len(cal.names)} of {n_candidates} parameters from {cal.manoeuvres} "
           f"healthy manoeuvres ({cal.runs} HF runs, {cal.wall_s:.1f} s): chi2/nu "
           f"{cal.chi2_ratio:.3f} (nominal set {cal.chi2_start / max(cal.dof, 1):.3f}); "
           f"sensor noise {cal.sensor_noise:.4f} A"]
    for n, v, s, t, ts in zip(cal.names, cal.values().values(), cal.sd().values(), cal.theta,
                              cal.theta_sd, strict=True):
        msg.append(f"  {n:<11} {v:12.6g} ± {s:9.2g}   ({100 * t:+6.2f} % ± {100 * ts:.2f} %)")
    for n, why in cal.to_dict()["left_nominal"].items():
        msg.append(f"  {n:<11} nominal: {why}")
    if cal.baseline is not None:
        msg.append(f"  healthy baseline: {cal.baseline.summary()}")
    return msg


def _build_unit_map(profile: str, params: Any, yaml_path: Path, map_samples: int,
                    workers: int | None) -> str:
    """Build and save the unit's encoding map (``<stem>.map.json``); its report line."""
    from mfdi_core.compression import DEFAULT_N_POINTS, DEFAULT_SELECTOR, EncodingMap
    from mfdi_core.compression.database import build_database
    from mfdi_core.fdi.unit import unit_files

    t0 = time.perf_counter()
    db = build_database(profile, int(map_samples), 0, workers=workers, params=params)
    emap = EncodingMap(DEFAULT_SELECTOR, DEFAULT_N_POINTS).fit(db)
    path = unit_files(yaml_path)["map"]
    emap.save(path)
    return (f"-> {path} (map_id {emap.map_id}, {map_samples} HF runs, "
            f"{time.perf_counter() - t0:.1f} s)")


def calibrate_unit(manoeuvres: Sequence[CompletedManoeuvre], out: str | Path, *,
                   channels: str = "current", candidates: Sequence[str] | None = None,
                   sensor_noise: float = 0.02, max_rel_sd: float = 0.005, max_corr: float = 0.9,
                   baseline: bool = True, map_samples: int | None = 100,
                   workers: int | None = None, sources: Sequence[str] = ()
                   ) -> tuple[Any, list[str]]:
    """Calibrate a unit on healthy ``manoeuvres`` (one profile) and write its files:
    ``out`` (parameter YAML), its side-car (with the healthy baseline unless ``baseline`` is
    False or there is one manoeuvre) and, unless ``map_samples`` is None, its encoding map.
    Returns the :class:`~mfdi_core.fdi.calibration.Calibration` and the report lines."""
    from mfdi_core.compression.channels import FullSignal
    from mfdi_core.fdi.calibration import calibrate
    from mfdi_core.fdi.parameter_model import CANDIDATES

    mans = list(manoeuvres)
    if not mans:
        raise ValueError("no healthy manoeuvre to calibrate on")
    keys = sorted({m.manoeuvre for m in mans})
    if len(keys) != 1:
        raise ValueError(f"the manoeuvres are of several profiles ({', '.join(keys)}); "
                         "calibrate one profile at a time")
    obs = FullSignal.of(keys[0].split("@")[0], channels)
    Y = np.array([observe(obs, m) for m in mans])
    cands = CANDIDATES if candidates is None else tuple(candidates)
    cal = calibrate(Y, obs, candidates=cands, sensor_sd=sensor_noise, max_rel_sd=max_rel_sd,
                    max_corr=max_corr, workers=workers, sources=list(sources))
    if baseline and len(mans) >= 2:
        from mfdi_core.fdi.baseline import estimate_baseline

        cal.baseline = estimate_baseline(mans, cal.params, workers=workers)
    yaml_path, side = cal.write(out)
    msg = _report(cal, len(cands))
    msg.append(f"-> {yaml_path}, {side}")
    if map_samples is not None:
        msg.append(_build_unit_map(obs.manoeuvre.split("@")[0], cal.params, yaml_path,
                                   map_samples, workers))
    return cal, msg
