"""The command line of the bags room: ``mfdi diagnose --bag``, ``mfdi calibrate --bag`` and the
arguments and ``run_*`` functions of ``mfdi bag info`` / ``mfdi bag from-csv``.

Argument parsing and printing only; the work is done by :mod:`mfdi_core.bags.diagnosis`
(offline diagnosis of a bag), :mod:`mfdi_core.bags.calibration` (a unit calibrated from healthy
bags), :mod:`mfdi_core.bags.info` (a bag's summary) and :mod:`mfdi_core.bags.csvimport`.

The ``mfdi bag`` command group has one home, :mod:`mfdi_ros.bag_commands` (it also holds
``record`` and ``replay``, which need rclpy at run time); it takes the argument definitions and
``run_*`` functions of ``info`` and ``from-csv`` from here. This module registers
``diagnose`` and ``calibrate`` (listed in ``mfdi_core.cli.CORE_COMMANDS``).

``mfdi calibrate --bag HEALTHY --out unit.yaml`` calibrates a unit on the healthy manoeuvres of
its bags, measures its healthy baseline and builds the unit's encoding map.

``mfdi diagnose --bag DIR`` works offline: every manoeuvre of the bag's
``/ema/stator_currents`` topic is diagnosed by the :class:`mfdi_core.fdi.Diagnoser` with
in-process models (:func:`make_diagnoser`, looked up here when the command runs). Bad
manoeuvres are listed with their reasons; the good ones still get results.
Exit code: 0 all manoeuvres diagnosed, 1 some rejected (results printed for the rest), 2 error
or nothing diagnosable.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import Any

from mfdi_core.interfaces import STATOR_CURRENTS

# Importing this module is cheap (``mfdi --help`` and the ``mfdi bag`` group import it): what
# a command needs is imported when its parser is built in full or when it runs. The names it
# offers from the modules that do the work stay attributes of this module, each imported on
# first access (``bag_info``, ``diagnose_bag``, ...; ``make_diagnoser`` is looked up here when
# ``diagnose`` runs, so that a test can replace it).
_FROM: dict[str, str] = {
    "bag_info": "mfdi_core.bags.info", "print_info": "mfdi_core.bags.info",
    "bag_manoeuvres": "mfdi_core.bags.manoeuvres",
    "diagnose_bag": "mfdi_core.bags.diagnosis", "json_default": "mfdi_core.bags.diagnosis",
    "make_diagnoser": "mfdi_core.bags.diagnosis", "print_diagnosis": "mfdi_core.bags.diagnosis",
    "calibrate_unit": "mfdi_core.bags.calibration",
    "CalibrationRefusedError": "mfdi_core.bags.calibration",
    "MAX_CHI2_RATIO": "mfdi_core.bags.calibration",
    "MAX_HELD_OUT_RATIO": "mfdi_core.bags.calibration",
    "METHODS": "mfdi_core.bayes.loop", "parse_costs": "mfdi_core.fdi.commands",
    "LOCAL_OBSERVATIONS": "mfdi_core.fdi.diagnoser", "CANDIDATES": "mfdi_core.fdi.parameter_model",
}


def __getattr__(name: str) -> Any:
    """PEP 562: the names of ``_FROM``, imported on first access and kept."""
    if name not in _FROM:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_FROM[name]), name)
    globals()[name] = value
    return value


def manoeuvre_option(text: str) -> str:
    """``argparse`` type of ``--manoeuvre NAME``: the catalogue key of ``NAME`` (or its error)."""
    from mfdi_core.ema.manoeuvre import get_manoeuvre

    try:
        return get_manoeuvre(text).key
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None

# --------------------------------------------------------------------------------------------
# bag info


def add_info_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi bag info``."""
    p.add_argument("bag", metavar="DIR", help="bag directory (or a bare .mcap file)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--manoeuvre", type=manoeuvre_option, default=None, metavar="NAME",
                   help="manoeuvre profile of chunks that name none, unless the bag does "
                   "(default: the default manoeuvre)")


def run_info(args: argparse.Namespace) -> int:
    """``mfdi bag info``."""
    from mfdi_core.bags.info import bag_info, print_info

    info = bag_info(args.bag, manoeuvre=args.manoeuvre)
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        print_info(info)
    return 0


# --------------------------------------------------------------------------------------------
# bag from-csv


def add_from_csv_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi bag from-csv``."""
    p.add_argument("csv", metavar="FILE", help="bench acquisition CSV (format: docs/bags.md)")
    p.add_argument("--sample-rate", type=float, required=True, metavar="HZ",
                   help="output sample rate, Hz (the encoding map's; the CSV may be sampled at "
                        "an integer multiple of it, rows are then box-averaged)")
    p.add_argument("--columns", action="append", metavar="ROLE=NAME[,...]",
                   help="map roles (time, phase_a, phase_b, phase_c, torque_sign, "
                        "equivalent_current, position_command, position, manoeuvre_id) to CSV "
                        "header names; default: the role names")
    p.add_argument("--manoeuvre", default=None, metavar="KEY",
                   help="manoeuvre key the bench ran (default: the default manoeuvre, "
                        "e.g. default@1)")
    p.add_argument("--chunk-size", type=int, default=50, help="samples per message (50)")
    p.add_argument("--time-offset-ns", type=int, default=0,
                   help="added to the time column to give message stamps (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output bag directory (new)")


def default_manoeuvre_key() -> str:
    """Key of the default diagnostic manoeuvre of the EMA model, e.g. ``default@1``."""
    from mfdi_core.ema.manoeuvre import get_manoeuvre

    return get_manoeuvre("default").key


def run_from_csv(args: argparse.Namespace) -> int:
    """``mfdi bag from-csv``."""
    from mfdi_core.bags import bagfile, csvimport

    columns = csvimport.parse_columns(args.columns)
    key = args.manoeuvre or default_manoeuvre_key()
    chunks = csvimport.csv_to_chunks(args.csv, args.sample_rate, columns=columns,
                                     manoeuvre=key, chunk_size=args.chunk_size,
                                     time_offset_ns=args.time_offset_ns)
    bagfile.write_chunks(args.out, chunks,
                       custom_data={"mfdi.source": f"csv:{Path(args.csv).name}",
                                    "mfdi.manoeuvre": key})
    n_man = len({c.manoeuvre_id for c in chunks})
    samples = sum(len(c) for c in chunks)
    print(f"wrote {args.out}: {len(chunks)} StatorCurrents messages, {n_man} manoeuvre(s), "
          f"{samples} samples @ {args.sample_rate:g} Hz, manoeuvre {key}")
    return 0


# --------------------------------------------------------------------------------------------
# diagnose --bag, calibrate --bag


def run_diagnose(args: argparse.Namespace) -> int:
    """``mfdi diagnose --bag DIR``."""
    from mfdi_core.bags.diagnosis import diagnose_bag, json_default, print_diagnosis
    from mfdi_core.fdi.unit import load_unit

    progress = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    unit = load_unit(args.params, args.map)
    sensor = args.sensor_noise
    if sensor is None:
        sensor = unit.sensor_sd if unit.sensor_sd is not None else 0.02
    factory = sys.modules[__name__].make_diagnoser  # this module's: a test may replace it
    diag = diagnose_bag(args.bag, method=args.method, budget=args.budget, seed=args.seed,
                        diagnoser_factory=factory, progress=progress,
                        history=args.history, costs=args.costs,
                        local=args.local, local_budget=args.local_budget,
                        sensor_noise=sensor, fuse=args.fuse,
                        manoeuvre=args.manoeuvre, encoding_map=unit.encoding_map,
                        manoeuvre_ids=args.ids,
                        params=unit.params,
                        baseline=unit.baseline if args.subtract_baseline else None,
                        discrepancy=None if args.no_baseline or args.subtract_baseline
                        else unit.discrepancy,
                        zero_point=None if args.no_zero_point or args.subtract_baseline
                        else unit.zero_point,
                        calibration_uncertainty=None if args.no_calibration_uncertainty
                        else unit.calibration_uncertainty)
    base = unit.baseline_summary(applied=args.subtract_baseline)
    if not (args.subtract_baseline or args.no_baseline) and unit.baseline is not None:
        base["why"] = "the model discrepancy is added to the noise instead (--subtract-baseline)"
    diag.unit = {"params": args.params, "map": unit.map_path, "sensor_noise": sensor,
                 "baseline": base,
                 "discrepancy": unit.discrepancy_summary(
                     applied=not (args.no_baseline or args.subtract_baseline)),
                 "zero_point": None if unit.zero_point is None or args.no_zero_point
                 or args.subtract_baseline else unit.zero_point.to_dict(),
                 "calibration_uncertainty": None if unit.calibration_uncertainty is None
                 or args.no_calibration_uncertainty
                 else unit.calibration_uncertainty.to_dict()}
    if args.json:
        print(json.dumps(diag.to_dict(), indent=2, default=json_default))
    else:
        print_diagnosis(diag)
    if not diag.results:
        reasons = "; ".join(f"manoeuvre {b.manoeuvre_id}: {b.reason}" for b in diag.rejected)
        print(f"mfdi diagnose: error: {args.bag}: no manoeuvre could be diagnosed"
              + (f" ({reasons})" if reasons else " (no manoeuvres on "
                 f"{STATOR_CURRENTS})"), file=sys.stderr)
        return 2
    return 1 if diag.rejected else 0


def run_calibrate(args: argparse.Namespace) -> int:
    """``mfdi calibrate``: healthy bags -> unit YAML, side-car and the unit's map."""
    from mfdi_core.bags.calibration import CalibrationRefusedError, calibrate_unit
    from mfdi_core.bags.manoeuvres import bag_manoeuvres

    mans = []
    for bag in args.bag:
        found = bag_manoeuvres(bag, manoeuvre=args.manoeuvre)
        for b in found.bad:
            print(f"{bag}: manoeuvre {b.manoeuvre_id} skipped: {b.reason}", file=sys.stderr)
        mans += [(bag, m) for m in found.complete
                 if args.ids is None or m.manoeuvre_id in args.ids]
    if not mans:
        raise ValueError(f"no complete manoeuvre in {', '.join(args.bag)}")
    cands = None if args.candidates is None else tuple(
        c.strip() for c in args.candidates.split(",") if c.strip())
    try:
        cal, msg = calibrate_unit(
            [m for _, m in mans], args.out, channels=args.channels, candidates=cands,
            sensor_noise=args.sensor_noise, max_rel_sd=args.max_rel_sd,
            max_corr=args.max_corr, baseline=not args.no_baseline,
            map_samples=None if args.no_map else args.map_samples, workers=args.workers,
            sources=list(dict.fromkeys(str(b) for b, _ in mans)), design=args.design,
            max_chi2_ratio=args.max_chi2_ratio, max_held_out_ratio=args.max_held_out_ratio,
            force=args.force, zero_point=not args.no_zero_point)
    except CalibrationRefusedError as exc:
        print("\n".join(exc.report), file=sys.stderr)
        print(f"mfdi calibrate: refused, {args.out} not written:", file=sys.stderr)
        for why in exc.reasons:
            print(f"  - {why}", file=sys.stderr)
        print("  (calibrate on healthy runs of the unit; --force writes the file anyway, "
              "marked as forced in its header)", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(cal.to_dict(), indent=2))
        print("\n".join(msg), file=sys.stderr)
    else:
        print("\n".join(msg))
    return 0


def _ids(text: str) -> set[int]:
    """``--ids 1,2,3`` → {1, 2, 3} (argparse type: a clear error for anything else)."""
    try:
        ids = {int(x) for x in text.split(",") if x.strip()}
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected manoeuvre ids like 1,2,3, got {text!r}"
                                         ) from None
    if not ids:
        raise argparse.ArgumentTypeError("no manoeuvre id given")
    return ids


def _add_calibrate(subparsers: argparse._SubParsersAction) -> None:
    """The ``mfdi calibrate`` command."""
    from mfdi_core.bags.calibration import MAX_CHI2_RATIO, MAX_HELD_OUT_RATIO
    from mfdi_core.fdi.parameter_model import CANDIDATES

    cal = subparsers.add_parser(
        "calibrate", help="calibrate a unit's nominal parameters from healthy manoeuvres",
        description="Estimate the identifiable nominal parameters of one unit (k = 0) from the "
        "healthy manoeuvres of one or more bags: Fisher-information selection of the "
        "parameters the healthy current tells apart, Gauss-Newton on the full I (--channels), "
        "a score test for those left nominal, Laplace sd inflated by chi2/nu "
        "(mfdi_core/fdi/calibration.py; docs/bags.md, 'Bench workflow'). "
        "Writes OUT (an EMAParameters YAML, header comments say what was calibrated and what "
        "stayed nominal), OUT's <stem>.calibration.json side-car, and <stem>.map.json, the "
        "encoding map built with the unit's parameters. Exit 0: written; 1: refused, nothing "
        "written (fewer than 2 manoeuvres; the fit's chi2/nu above --max-chi2-ratio; a "
        "manoeuvre not explained by the calibration fitted to the others, --max-held-out-ratio; "
        "or a parameter at a bound of its deviation: the runs are not explained by a healthy "
        "unit); 2: error.")
    cal.add_argument("--bag", action="append", required=True, metavar="DIR",
                     help="bag of healthy manoeuvres (repeatable)")
    cal.add_argument("--out", required=True, metavar="YAML", help="unit parameter file")
    cal.add_argument("--manoeuvre", type=manoeuvre_option, default=None, metavar="NAME",
                     help="manoeuvre profile of chunks that name none (default: the default)")
    cal.add_argument("--ids", type=_ids, default=None, metavar="N[,N]",
                     help="calibrate on these manoeuvre ids only (default: every complete one)")
    cal.add_argument("--design", default=None, metavar="YAML",
                     help="the unit's design: the values its data sheet states (kept fixed), "
                     "optional extra candidates under 'calibrate' (e.g. "
                     "config/units/bench_unit_design.yaml; default: the nominal set)")
    cal.add_argument("--candidates", default=None, metavar="P[,P]",
                     help="candidate parameters, less those the design fixes (default: "
                     + ",".join(CANDIDATES) + ")")
    cal.add_argument("--channels", default="current", metavar="C[,C]",
                     help="signals fitted: current (default: I is smooth in the parameters), "
                     "phase_a, phase_b, phase_c (their commutation edges make the fit rugged)")
    cal.add_argument("--max-rel-sd", type=float, default=0.005,
                     help="keep a parameter if its relative Cramér-Rao sd is below (0.005)")
    cal.add_argument("--max-corr", type=float, default=0.9,
                     help="... and its |correlation| with every kept one below (0.9)")
    cal.add_argument("--sensor-noise", type=float, default=0.02, metavar="A",
                     help="sensor noise sd, used only with a single manoeuvre (--force; else "
                     "measured)")
    cal.add_argument("--max-chi2-ratio", type=float, default=MAX_CHI2_RATIO,
                     help="refuse a calibration whose chi2/nu at the estimate is above "
                     f"({MAX_CHI2_RATIO:g})")
    cal.add_argument("--max-held-out-ratio", type=float, default=MAX_HELD_OUT_RATIO,
                     help="refuse a calibration when a manoeuvre's chi2/n against the "
                     "calibration fitted without it (leave-one-out) is above "
                     f"({MAX_HELD_OUT_RATIO:g})")
    cal.add_argument("--force", action="store_true",
                     help="write the unit even when the calibration is refused (the reasons "
                     "are recorded in its header and side-car)")
    cal.add_argument("--no-map", action="store_true", help="do not build <stem>.map.json")
    cal.add_argument("--no-baseline", action="store_true",
                     help="do not measure the unit's healthy baseline (the discrepancy its "
                     "calibrated parameters leave on I and the phases; applied by diagnose "
                     "--params when significant)")
    cal.add_argument("--no-zero-point", action="store_true",
                     help="do not measure the unit's zero of the fault laws (the friction and "
                     "backlash a fused diagnosis of the healthy manoeuvres reads; applied by "
                     "diagnose --params)")
    cal.add_argument("--map-samples", type=int, default=100,
                     help="HF runs of the unit's map database (100, as the shipped map)")
    cal.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    cal.add_argument("--json", action="store_true", help="print the side-car JSON")
    cal.set_defaults(func=run_calibrate)


def _add_diagnose(subparsers: argparse._SubParsersAction) -> None:
    """The ``mfdi diagnose --bag`` command."""
    from mfdi_core.bayes.loop import METHODS
    from mfdi_core.fdi.commands import parse_costs
    from mfdi_core.fdi.diagnoser import LOCAL_OBSERVATIONS

    p = subparsers.add_parser(
        "diagnose", help="diagnose the manoeuvres of a bag offline (no ROS nodes)",
        description="Read each manoeuvre on /ema/stator_currents of a rosbag2 MCAP bag, "
        "compress it with the default encoding map and identify its fault vector with the "
        "multifidelity Diagnoser and in-process models. Exit 0: all diagnosed; 1: some "
        "manoeuvres rejected (listed with reasons); 2: error.")
    p.add_argument("--bag", required=True, metavar="DIR", help="bag directory (or .mcap file)")
    p.add_argument("--method", choices=METHODS, default="nm-mfei",
                   help="acquisition strategy (default nm-mfei)")
    p.add_argument("--budget", type=float, default=None,
                   help="global-stage budget in HF-equivalent evaluations (default: the "
                   "diagnosis node's 40 with the loop's decision time charged; with --costs "
                   "the Diagnoser's 60)")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--costs", type=parse_costs, default=None, metavar="LF,HF",
                   help="fixed seconds per LF and HF evaluation, for runs reproducible on any "
                        "machine (default: measured wall time)")
    p.add_argument("--local", choices=LOCAL_OBSERVATIONS, default="full",
                   help="local stage on the full I + phases (default), full I, the map's "
                   "values, or none (the paper's scheme alone: no sd, no adequacy)")
    p.add_argument("--local-budget", type=int, default=800, help="HF runs of the local stage")
    p.add_argument("--sensor-noise", type=float, default=None, metavar="A",
                   help="current-sensor noise sd of the recording [A] (default: the unit's "
                   "calibrated one with --params, else 0.02)")
    p.add_argument("--params", default=None, metavar="YAML",
                   help="the unit's EMA parameter file (mfdi calibrate); its map is "
                   "<stem>.map.json beside it unless --map (default: nominal, shipped map)")
    p.add_argument("--map", default=None, metavar="JSON",
                   help="encoding map (default: the shipped one, or the unit's); a map built "
                   "with other parameters than the models' is refused")
    p.add_argument("--subtract-baseline", action="store_true",
                   help="with --params: subtract the unit's healthy baseline (k = 0) from each "
                   "manoeuvre instead of adding its model discrepancy to the noise (docs/"
                   "bench.md: on the seeded runs it does not transfer to a faulted state)")
    p.add_argument("--no-baseline", action="store_true",
                   help="with --params: use neither the unit's model discrepancy nor its "
                   "healthy baseline (the "
                   "discrepancy its calibration measured), even when it is significant")
    p.add_argument("--no-zero-point", action="store_true",
                   help="with --params: report friction and backlash against the model's "
                   "k = 0, not the unit's zero its calibration measured on its healthy runs "
                   "(also with --subtract-baseline: the zero was read without subtraction)")
    p.add_argument("--no-calibration-uncertainty", action="store_true",
                   help="with --params: leave the uncertainty of the unit's calibration out of "
                   "the sd (by default its calibrated parameters' covariance and the "
                   "Cramér–Rao sd of the candidates it left at design pass on to k; 204 HF "
                   "runs a manoeuvre)")
    p.add_argument("--ids", type=_ids, default=None, metavar="N[,N]",
                   help="diagnose these manoeuvre ids only (default: every complete one)")
    p.add_argument("--fuse", action="store_true",
                   help="diagnose all manoeuvres of one manoeuvre key together (one health "
                   "state: joint likelihood, one result)")
    p.add_argument("--manoeuvre", type=manoeuvre_option, default=None, metavar="NAME",
                   help="manoeuvre profile of chunks that name none, unless the bag does "
                   "(default: the default manoeuvre)")
    p.add_argument("--json", action="store_true", help="print results as JSON")
    p.add_argument("--history", action="store_true",
                   help="include every evaluation (history) in the JSON")
    p.set_defaults(func=run_diagnose)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``diagnose`` and ``calibrate`` to the ``mfdi`` command line.

    If another module registered a ``diagnose`` command first, this one is not added (argparse
    would refuse the duplicate and break the whole command line); a warning says so.
    """
    _add_calibrate(subparsers)
    if "diagnose" in subparsers.choices:
        print("mfdi: warning: 'diagnose' is already registered by another module; "
              "'mfdi diagnose --bag' is unavailable (use mfdi_core.bags.diagnosis.diagnose_bag)",
              file=sys.stderr)
        return
    _add_diagnose(subparsers)
