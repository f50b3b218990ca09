"""A unit calibrated from recorded data: the calibration applied to the healthy manoeuvres of bags.

:func:`calibrate_unit` fits a unit's identifiable parameters, starting from its design
(:func:`mfdi_core.fdi.unit.load_design`; nominal by default), to healthy manoeuvres of one
profile (:func:`mfdi_core.fdi.calibration.calibrate` on their full-signal values), measures its
healthy baseline (:func:`mfdi_core.fdi.baseline.estimate_baseline`) and builds the unit's
encoding map, and writes the unit's files. The manoeuvres come from bags through the manoeuvre
intake (:func:`mfdi_core.bags.manoeuvres.bag_manoeuvres`); the command line
(``mfdi calibrate --bag``) is :mod:`mfdi_core.bags.commands`.

A calibration can say no (:func:`refusals`). A unit file hides whatever its parameters absorb
in every later diagnosis, so a calibration is refused — nothing written, the reasons returned —

- when it has fewer than :data:`MIN_MANOEUVRES` (2) manoeuvres: with one, the noise its
  adequacy is judged against cannot be measured (no second manoeuvre of the same health state
  to scatter about; the assumed noise model decides instead) and no manoeuvre is left to check
  the calibration on. Measured on the bench unit (docs/calibration.md, "Refusals"): one
  healthy manoeuvre calibrates to χ²/ν 2.15–2.25 against the assumed noise, one with a 0.44
  short circuit to 2.58, one with faults up to 0.26 to 2.73 (ke0 −12 % and −8 %: the faults
  absorbed as a unit). Refused before any HF run;
- when its own adequacy fails: χ²/ν at the estimate above ``max_chi2_ratio`` (the parameters
  do not explain the runs, as when they are not healthy);
- when a manoeuvre is not explained by the calibration fitted without it: held-out χ²/n above
  ``max_held_out_ratio`` (:func:`mfdi_core.fdi.calibration.held_out_adequacy`, leave-one-out;
  2: what is left unexplained is larger than that manoeuvre's own noise);
- when the model at the estimate scatters more than the manoeuvres do: its switching noise
  σ̂_sw,c (the replicate HF runs at θ̂) above the measured scatter s_c of the manoeuvres about
  their mean (which is switching *plus* sensor noise) by more than
  :data:`MAX_SWITCHING_EXCESS`: the calibrated model switches unlike the unit recorded;
- or when a calibrated parameter ends at a bound of its deviation (±50 % of the design: the
  fit pushed it as far as it may to absorb something else, a fault or physics the model has
  not).

``force`` writes it anyway, the reasons first in the file's header and in the side-car
(``forced``).
"""
from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.bags.intake import observe
from mfdi_core.bags.stream import CompletedManoeuvre

#: Largest χ²/ν at the estimate a calibration may end with [A: the healthy bench unit's fit
#: ends near 1–2 (docs/bench.md), a faulted recording's at tens].
MAX_CHI2_RATIO = 3.0
#: Largest held-out χ²/n of a manoeuvre against the calibration fitted without it [A: 2 = its
#: noise plus an unexplained part as large as the noise; a healthy unit leaves 1 + (model
#: discrepancy / noise)², ≈ 1.3 on the bench unit's I (docs/calibration.md, "Refusals")].
MAX_HELD_OUT_RATIO = 2.0
#: Largest relative excess of the model's switching sd at the estimate over the measured scatter
#: of the manoeuvres [A: 10 %; measured ratio 0.65–0.85 on the healthy bench unit over the
#: seeds of the calibration's realisations tried, 1.60 on a four-manoeuvre seeded-fault set].
MAX_SWITCHING_EXCESS = 0.10
#: Fewest manoeuvres a calibration is accepted from: the noise is measured from their scatter
#: and each is checked against the calibration fitted to the others.
MIN_MANOEUVRES = 2
#: Fixed seconds per LF and HF evaluation of the zero-point diagnosis (reproducible; the
#: values ``benchmarks/discrepancy_ab.py`` uses).
ZERO_POINT_COSTS = (0.07, 0.6)
#: A calibrated deviation θ this close to a bound of it is "at the bound" (relative).
BOUND_TOLERANCE = 0.005


class CalibrationRefusedError(ValueError):
    """A calibration whose adequacy fails or that leaves parameters at their bounds; nothing
    was written. ``reasons`` lists why, ``report`` the calibration's report lines."""

    def __init__(self, reasons: list[str], report: list[str]) -> None:
        super().__init__("calibration refused, nothing written: " + "; ".join(reasons)
                         + " (--force writes it anyway)")
        self.reasons = reasons
        self.report = report


def too_few_manoeuvres(n: int) -> str | None:
    """The refusal of a recording of ``n`` < :data:`MIN_MANOEUVRES` manoeuvres (module doc),
    None when there are enough."""
    if n >= MIN_MANOEUVRES:
        return None
    return (f"{n} manoeuvre{'s' if n != 1 else ''}: at least {MIN_MANOEUVRES} healthy manoeuvres "
            "of the profile are needed, to measure the noise the fit is judged against from "
            "their scatter and to check each against the calibration fitted to the others "
            "(with one, a fault the parameters can absorb passes unseen: record more "
            "manoeuvres of the healthy unit)")


def refusals(cal: Any, max_chi2_ratio: float = MAX_CHI2_RATIO,
             bound_tolerance: float = BOUND_TOLERANCE,
             max_held_out_ratio: float = MAX_HELD_OUT_RATIO) -> list[str]:
    """Why a calibration must not become a unit file (module doc); [] when it may."""
    from mfdi_core.fdi.parameter_model import deviation_bounds

    out = []
    few = too_few_manoeuvres(cal.manoeuvres)
    if few is not None:
        out.append(few)
    if not np.isfinite(cal.chi2_ratio) or cal.chi2_ratio > max_chi2_ratio:
        out.append(f"its adequacy fails: chi2/nu {cal.chi2_ratio:.3g} > {max_chi2_ratio:g} at "
                   "the estimate (the parameters do not explain these runs: are they healthy?)")
    if cal.manoeuvres >= MIN_MANOEUVRES:
        over = [f"{c}: model {cal.switching_sd[c]:.3g} A against measured {ref:.3g} A"
                for c, ref in cal.reference_sd.items()
                if cal.switching_sd.get(c, 0.0) > (1.0 + MAX_SWITCHING_EXCESS) * ref]
        if over:
            out.append("the model at the estimate scatters more than the manoeuvres do (its "
                       "switching noise alone above their measured scatter, which is switching "
                       f"plus sensor noise, by more than {100 * MAX_SWITCHING_EXCESS:.0f} %: "
                       f"{'; '.join(over)}): the calibrated model does not switch as the unit "
                       "recorded")
    held = np.asarray(getattr(cal, "held_out", []) or [], float)
    ids = list(getattr(cal, "manoeuvre_ids", []) or [])
    named = len(ids) == len(held) and len(set(ids)) == len(ids)
    labels = [f"id {i}" for i in ids] if named else [f"no. {i + 1}" for i in range(len(held))]
    bad = [f"{lab}: {v:.3g}" for lab, v in zip(labels, held, strict=True)
           if not np.isfinite(v) or v > max_held_out_ratio]
    if bad:
        what = ("no manoeuvre is explained by the parameters the others give: is the unit "
                "healthy?" if len(bad) == len(held) else "these are not explained as the "
                "others are: are they healthy, and recorded under the same conditions?")
        out.append(f"held-out adequacy fails: chi2/n > {max_held_out_ratio:g} on manoeuvre(s) "
                   f"{'; '.join(bad)} (of {len(held)}{'' if named else ', in recorded order'}) "
                   "against the "
                   "calibration fitted to the others (all: "
                   + ", ".join(f"{v:.3g}" for v in held) + f"; {what})")
    lo, hi = deviation_bounds(cal.nominal, cal.names)
    at = [f"{n} {100 * t:+.1f} %" for n, t, a, b in zip(cal.names, cal.theta, lo, hi,
                                                          strict=True)
          if t <= a + bound_tolerance or t >= b - bound_tolerance]
    if at:
        out.append(f"parameters at a bound of their deviation: {', '.join(at)} (the fit "
                   "absorbs something the unit's parameters are not: a fault or missing "
                   "physics)")
    return out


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
    if cal.held_out:
        msg.append("  held-out adequacy chi2/n per manoeuvre (fitted without it): "
                   + ", ".join(f"{v:.3g}" for v in cal.held_out))
    if cal.baseline is not None:
        msg.append(f"  healthy baseline: {cal.baseline.summary()}")
    if getattr(cal, "zero_point", None) is not None:
        msg.append(f"  zero of the fault laws: {cal.zero_point.summary()}")
    return msg


def _build_unit_map(profile: str, params: Any, map_samples: int, workers: int | None
                    ) -> tuple[Any, str]:
    """The unit's encoding map (fitted on a database of ``map_samples`` HF runs with its
    parameters) and its report line's start."""
    from mfdi_core.compression import DEFAULT_N_POINTS, DEFAULT_SELECTOR, EncodingMap
    from mfdi_core.compression.database import build_database

    t0 = time.perf_counter()
    db = build_database(profile, int(map_samples), 0, workers=workers, params=params)
    emap = EncodingMap(DEFAULT_SELECTOR, DEFAULT_N_POINTS).fit(db)
    return emap, (f"(map_id {emap.map_id}, {map_samples} HF runs, "
                  f"{time.perf_counter() - t0:.1f} s)")


def measure_zero_point(mans: Sequence[CompletedManoeuvre], params: Any, sensor_sd: float,
                       baseline: Any, encoding_map: Any, workers: int | None = None,
                       correlated: bool = True) -> Any:
    """The unit's zero of the fault laws (:mod:`mfdi_core.fdi.zero_point`): the fused
    diagnosis of the healthy manoeuvres ``mans`` with the calibrated unit — its ``params``,
    ``encoding_map``, ``sensor_sd`` and the model discrepancy of its healthy ``baseline`` (when
    applied), the local stage on I and the phases as ``mfdi diagnose`` — whose friction and
    backlash estimates, with their sd, are where the unit's k = 0 lies in the model's k. The
    discrepancy is taken correlated along the manoeuvre (``correlated``, the default): a
    systematic error along the manoeuvre projects onto the smooth friction and backlash
    signatures, which the white form does not see (on the bench unit it reads backlash
    0.0142 ± 0.0006 where the seeded runs read +0.027 to +0.034 high; correlated 0.027 ± 0.006–
    0.012; docs/bench.md §4b). Fixed costs (:data:`ZERO_POINT_COSTS`): the same calibration
    gives the same zero point on any machine."""
    from mfdi_core.bags.diagnosis import make_diagnoser
    from mfdi_core.fdi import in_process_local_stage, local_observation
    from mfdi_core.fdi.discrepancy import ModelDiscrepancy
    from mfdi_core.fdi.zero_point import FaultZeroPoint

    disc = ModelDiscrepancy.from_baseline(baseline, correlated=correlated) \
        if baseline is not None and baseline.applied else None
    obs = local_observation("full", encoding_map)
    stage = in_process_local_stage(obs, params=params, workers=workers,
                                   sensor_sd=sensor_sd, discrepancy=disc)
    diag = make_diagnoser(encoding_map, costs=ZERO_POINT_COSTS, local_stage=stage,
                          params=params)
    res = diag.diagnose(np.array([observe(encoding_map, m) for m in mans]),
                        np.array([observe(obs, m) for m in mans]))
    if res.k_std is None:
        raise ValueError(f"the zero-point diagnosis has no local stage: {res.local_stop}")
    ids = ", ".join(str(m.manoeuvre_id) for m in mans)
    return FaultZeroPoint.from_estimate(
        res.k, res.k_std, params.friction_gain,
        source=f"fused diagnosis of the calibration's {len(mans)} healthy manoeuvres ({ids})",
        chi2_ratio=None if res.adequacy is None else float(res.adequacy["chi2_ratio"]))


def calibrate_unit(manoeuvres: Sequence[CompletedManoeuvre], out: str | Path, *,
                   channels: str = "current", candidates: Sequence[str] | None = None,
                   sensor_noise: float = 0.02, max_rel_sd: float = 0.005, max_corr: float = 0.9,
                   baseline: bool = True, map_samples: int | None = 100,
                   workers: int | None = None, sources: Sequence[str] = (),
                   design: str | Path | None = None, max_chi2_ratio: float = MAX_CHI2_RATIO,
                   max_held_out_ratio: float = MAX_HELD_OUT_RATIO,
                   force: bool = False, zero_point: bool = True) -> tuple[Any, list[str]]:
    """Calibrate a unit on healthy ``manoeuvres`` (one profile), starting from its ``design``
    file (nominal by default), and write its files: ``out`` (parameter YAML), its side-car
    (with the healthy baseline unless ``baseline`` is False or there is one manoeuvre) and,
    unless ``map_samples`` is None, its encoding map; with a map and a baseline, and unless
    ``zero_point`` is False, the unit's zero of the fault laws (:func:`measure_zero_point`)
    goes into the side-car. Returns the
    :class:`~mfdi_core.fdi.calibration.Calibration` and the report lines.

    Raises :class:`CalibrationRefusedError` (nothing written) when :func:`refusals` finds a
    reason, unless ``force``; a recording of too few manoeuvres (:func:`too_few_manoeuvres`)
    before any HF run."""
    from mfdi_core.compression.channels import FullSignal
    from mfdi_core.fdi.calibration import calibrate
    from mfdi_core.fdi.unit import load_design

    mans = list(manoeuvres)
    if not mans:
        raise ValueError("no healthy manoeuvre to calibrate on")
    keys = sorted({m.manoeuvre for m in mans})
    if len(keys) != 1:
        raise ValueError(f"the manoeuvres are of several profiles ({', '.join(keys)}); "
                         "calibrate one profile at a time")
    few = too_few_manoeuvres(len(mans))
    if few is not None and not force:
        raise CalibrationRefusedError([few], [f"{len(mans)} manoeuvre(s) of {keys[0]}: not "
                                              "calibrated"])
    unit = load_design(design, candidates)
    obs = FullSignal.of(keys[0].split("@")[0], channels)
    Y = np.array([observe(obs, m) for m in mans])
    cal = calibrate(Y, obs, base=unit.params, candidates=unit.candidates,
                    fixed=tuple(unit.fixed), sensor_sd=sensor_noise, max_rel_sd=max_rel_sd,
                    max_corr=max_corr, workers=workers, sources=list(sources))
    cal.design = None if design is None else unit.to_dict()
    cal.manoeuvre_ids = [int(m.manoeuvre_id) for m in mans]
    n_cands = len(cal.selection.candidates)
    reasons = refusals(cal, max_chi2_ratio, max_held_out_ratio=max_held_out_ratio)
    if reasons and not force:
        raise CalibrationRefusedError(reasons, _report(cal, n_cands))
    cal.forced = reasons
    if baseline and len(mans) >= 2:
        from mfdi_core.fdi.baseline import estimate_baseline

        cal.baseline = estimate_baseline(mans, cal.params, workers=workers)
    emap, map_note = (None, "") if map_samples is None else _build_unit_map(
        obs.manoeuvre.split("@")[0], cal.params, map_samples, workers)
    if zero_point and emap is not None and cal.baseline is not None:
        cal.zero_point = measure_zero_point(mans, cal.params, cal.sensor_noise, cal.baseline,
                                            emap, workers)
    yaml_path, side = cal.write(out)
    msg = _report(cal, n_cands)
    if cal.zero_point is None:
        cause = "--no-zero-point" if not zero_point else "no map (--no-map)" if emap is None \
            else "no healthy baseline"
        msg.append(f"  zero of the fault laws: not measured ({cause}): friction and backlash "
                   "are read against the model's k = 0")
    msg += [f"FORCED: written although refused: {why}" for why in reasons]
    msg.append(f"-> {yaml_path}, {side}")
    if emap is not None:
        from mfdi_core.fdi.unit import unit_files

        path = unit_files(yaml_path)["map"]
        emap.save(path)
        msg.append(f"-> {path} {map_note}")
    return cal, msg
