"""Bag commands that need no ROS: ``mfdi diagnose --bag``, and the ``bag info`` / ``bag from-csv``
sub-commands.

The ``mfdi bag`` command group has one home, :mod:`mfdi_ros.bag_commands` (it also holds
``record`` and ``replay``, which need rclpy at run time); it takes the argument definitions and
``run_*`` functions of ``info`` and ``from-csv`` from here. This module registers
``diagnose`` and ``calibrate`` (listed in ``mfdi_core.cli.CORE_COMMANDS``).

``mfdi calibrate --bag HEALTHY --out unit.yaml`` calibrates a unit on the healthy manoeuvres of
its bags (:mod:`mfdi_core.fdi.calibration`), measures its healthy baseline
(:mod:`mfdi_core.fdi.baseline`) and builds the unit's encoding map.

``mfdi diagnose --bag DIR`` works offline: it reads every manoeuvre of the bag's
``/ema/stator_currents`` topic, reassembles it with
:class:`mfdi_core.bags.stream.ManoeuvreAssembler`, compresses it with the default encoding map
and runs the :class:`mfdi_core.fdi.Diagnoser` with in-process models.
Bad manoeuvres are listed with their reasons; the good ones still get results.
Exit code: 0 all manoeuvres diagnosed, 1 some rejected (results printed for the rest), 2 error
or nothing diagnosable.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from mfdi_core.bags import bagfile
from mfdi_core.bags.stream import (
    CompletedManoeuvre,
    ManoeuvreAssembler,
    catalogue_total,
    local_values,
)
from mfdi_core.bayes.loop import METHODS
from mfdi_core.fdi.commands import parse_costs
from mfdi_core.fdi.diagnoser import LOCAL_OBSERVATIONS
from mfdi_core.interfaces import STATOR_CURRENTS

# --------------------------------------------------------------------------------------------
# manoeuvres of a bag


@dataclass
class BadManoeuvre:
    """A manoeuvre of a bag that cannot be diagnosed, and why."""

    manoeuvre_id: int
    manoeuvre: str
    reason: str


@dataclass
class BagManoeuvres:
    """Every manoeuvre found on ``/ema/stator_currents``: complete ones and bad ones."""

    complete: list[CompletedManoeuvre] = field(default_factory=list)
    bad: list[BadManoeuvre] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)   # messages not attributable to one
    n_chunks: int = 0


def bag_manoeuvres(path: str | Path, topic: str = STATOR_CURRENTS,
                   manoeuvre: str | None = None) -> BagManoeuvres:
    """Reassemble the manoeuvres of a bag (raises :class:`bagfile.BagError` for an unusable bag).

    ``manoeuvre``: profile of chunks that name none, unless the bag does
    (:func:`bagfile.bag_profile`)."""
    read = bagfile.read_stator_chunks(path, topic, manoeuvre=manoeuvre)
    out = BagManoeuvres(problems=list(read.problems), n_chunks=len(read.chunks))
    asm = ManoeuvreAssembler(timeout_s=1e12, max_pending=1 << 20,
                             resolve_total=catalogue_total)
    rejected: dict[int, list[str]] = {}
    keys: dict[int, str] = {}
    for chunk in read.chunks:
        mid = int(chunk.manoeuvre_id)
        keys.setdefault(mid, str(chunk.manoeuvre))
        try:
            done = asm.add(chunk, now=0.0)
        except ValueError as exc:
            rejected.setdefault(mid, []).append(f"chunk at sample {chunk.first_sample} "
                                                f"rejected: {exc}")
            continue
        for item in done:
            if isinstance(item, CompletedManoeuvre):
                out.complete.append(item)
            else:
                out.bad.append(BadManoeuvre(item.manoeuvre_id, item.manoeuvre, item.reason))
    for item in asm.expire(now=1e13):  # end of bag: whatever is still pending is incomplete
        total = item.total_samples
        have = (f"{item.received_samples} of {total} samples" if total
                else f"{item.received_samples} samples, total unknown")
        reasons = rejected.pop(item.manoeuvre_id, [])
        reason = "; ".join([f"incomplete at end of bag ({have})", *reasons[:3]])
        out.bad.append(BadManoeuvre(item.manoeuvre_id, item.manoeuvre, reason))
    complete_ids = {m.manoeuvre_id for m in out.complete}
    bad_ids = {b.manoeuvre_id for b in out.bad}
    for mid, reasons in rejected.items():
        if mid in complete_ids:  # e.g. a corrupt re-send of a chunk already held
            out.problems.append(f"manoeuvre {mid}: " + "; ".join(reasons[:3]))
        elif mid not in bad_ids:  # every chunk of it was rejected
            out.bad.append(BadManoeuvre(mid, keys.get(mid, ""), "; ".join(reasons[:3])))
    out.complete.sort(key=lambda m: m.manoeuvre_id)
    out.bad.sort(key=lambda b: b.manoeuvre_id)
    return out


# --------------------------------------------------------------------------------------------
# bag info


def _qos_text(q: Any) -> str:
    history = q.history.name.lower()
    depth = f" {q.depth}" if q.history.name == "KEEP_LAST" else ""
    return f"{q.reliability.name.lower()}/{q.durability.name.lower()}/{history}{depth}"


def bag_info(path: str | Path, manoeuvre: str | None = None) -> dict[str, Any]:
    """Summary of a bag: files, duration, topics (type, count, QoS) and manoeuvres found."""
    with bagfile.BagReader(path) as bag:
        topics = bag.topics()
        info: dict[str, Any] = {
            "path": str(bag.path),
            "files": [{"path": str(f), "bytes": f.stat().st_size} for f in bag.storage_files],
            "message_count": bag.message_count,
            "start_ns": bag.start_ns,
            "end_ns": bag.end_ns,
            "duration_s": (bag.end_ns - bag.start_ns) / 1e9 if bag.message_count else 0.0,
            "ros_distro": bag.reader.ros_distro,
            "custom_data": dict(getattr(bag.reader.storage.metadata, "custom", None) or {}),
            "topics": [{"name": t.name, "type": t.msgtype, "count": t.count,
                        "offered_qos": [_qos_text(q) for q in t.offered_qos],
                        "type_hash": t.type_hash, "decodable": t.decodable} for t in topics],
        }
    stator = [t for t in topics if t.name == STATOR_CURRENTS]
    if not stator:
        info["manoeuvres"] = None
        info["manoeuvres_note"] = f"no {STATOR_CURRENTS} topic"
        return info
    try:
        found = bag_manoeuvres(path, manoeuvre=manoeuvre)
    except bagfile.BagError as exc:
        info["manoeuvres"] = None
        info["manoeuvres_note"] = str(exc)
        return info
    mans = [{"manoeuvre_id": m.manoeuvre_id, "manoeuvre": m.manoeuvre,
             "samples": m.n_samples, "sample_rate_hz": m.sample_rate_hz,
             "duration_s": m.n_samples / m.sample_rate_hz, "chunks": m.n_chunks,
             "stamp_ns": m.stamp_ns, "status": "complete"} for m in found.complete]
    mans += [{"manoeuvre_id": b.manoeuvre_id, "manoeuvre": b.manoeuvre, "status": "bad",
              "reason": b.reason} for b in found.bad]
    info["manoeuvres"] = sorted(mans, key=lambda m: m["manoeuvre_id"])
    info["problems"] = found.problems
    return info


def print_info(info: dict[str, Any], out: TextIO | None = None) -> None:
    """Human-readable form of :func:`bag_info`."""
    out = sys.stdout if out is None else out
    size = sum(f["bytes"] for f in info["files"])
    w = out.write
    w(f"bag:        {info['path']}\n")
    w(f"files:      {', '.join(Path(f['path']).name for f in info['files'])} "
      f"({size / 1e6:.3f} MB)\n")
    w(f"duration:   {info['duration_s']:.6f} s\n")
    w(f"start:      {info['start_ns']} ns\n")
    w(f"messages:   {info['message_count']}\n")
    w("topics:\n")
    width = max([len(t["name"]) for t in info["topics"]] + [5])
    for t in info["topics"]:
        qos = ", ".join(t["offered_qos"]) or "no QoS recorded"
        flag = "" if t["decodable"] else "  [unknown type: cannot decode]"
        w(f"  {t['name']:<{width}}  {t['type']}  {t['count']} msgs  QoS {qos}{flag}\n")
    mans = info.get("manoeuvres")
    if mans is None:
        w(f"manoeuvres: none ({info.get('manoeuvres_note', '')})\n")
        return
    w(f"manoeuvres: {len(mans)} on {STATOR_CURRENTS}\n")
    for m in mans:
        if m["status"] == "complete":
            w(f"  id {m['manoeuvre_id']}: {m['manoeuvre'] or '(no key)'}, {m['samples']} samples "
              f"@ {m['sample_rate_hz']:g} Hz ({m['duration_s']:.3f} s), {m['chunks']} chunks, "
              "complete\n")
        else:
            w(f"  id {m['manoeuvre_id']}: {m['manoeuvre'] or '(no key)'}, BAD: {m['reason']}\n")
    for p in info.get("problems", []):
        w(f"  problem: {p}\n")


def add_info_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi bag info``."""
    p.add_argument("bag", metavar="DIR", help="bag directory (or a bare .mcap file)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--manoeuvre", type=bagfile.manoeuvre_option, default=None, metavar="NAME",
                   help="manoeuvre profile of chunks that name none, unless the bag does "
                   "(default: the default manoeuvre)")


def run_info(args: argparse.Namespace) -> int:
    """``mfdi bag info``."""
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
    from mfdi_core.bags import csvimport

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
# diagnose --bag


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


def make_diagnoser(encoding_map: Any, *, method: str = "nm-mfei", budget: float | None = None,
                   seed: int = 0, costs: Sequence[float] | None = None,
                   local_stage: Any = None, params: Any = None) -> Any:
    """The :class:`mfdi_core.fdi.Diagnoser` with in-process models for ``encoding_map``.

    ``costs`` (seconds per LF, HF evaluation) fixes the cost model; by default the Diagnoser
    measures wall time per call, which makes the run depend on the machine's load.
    ``local_stage`` (:func:`mfdi_core.fdi.in_process_local_stage`) adds the local stage;
    ``params`` (``EMAParameters``, default nominal) the unit the models simulate.
    """
    from mfdi_core.fdi import Diagnoser, in_process_models

    kwargs: dict[str, Any] = {"method": method, "seed": seed, "local_stage": local_stage}
    if budget is not None:
        kwargs["budget"] = budget
    if costs is not None:
        kwargs["costs"] = list(costs)
    return Diagnoser(encoding_map, in_process_models(encoding_map, params), **kwargs)


def diagnose_bag(path: str | Path, *, method: str = "nm-mfei", budget: float | None = None,
                 seed: int = 0, encoding_map: Any = None,
                 diagnoser_factory: Callable[..., Any] | None = None,
                 progress: Callable[[str], None] | None = None,
                 history: bool = False, costs: Sequence[float] | None = None,
                 local: str = "full", local_budget: int = 800, sensor_noise: float = 0.02,
                 fuse: bool = False, manoeuvre: str | None = None,
                 params: Any = None, baseline: Any = None,
                 manoeuvre_ids: Collection[int] | None = None) -> BagDiagnosis:
    """Diagnose every manoeuvre of a bag offline (no ROS), one result per good manoeuvre.

    Results are ``DiagnosisResult.to_dict()`` plus the manoeuvre's id, key, stamp and sample
    count; the per-evaluation ``history``/``overhead`` are kept only with ``history=True``.
    ``local`` (:data:`mfdi_core.fdi.LOCAL_OBSERVATIONS`) adds the local stage (estimate with
    sd, 95 % interval, adequacy); ``fuse`` diagnoses all good manoeuvres of one manoeuvre key
    together (one health state, joint likelihood: one result listing ``manoeuvre_ids``).

    ``diagnoser_factory(encoding_map, method=, budget=, seed=, costs=, local_stage=)`` defaults
    to :func:`make_diagnoser`; it is built only if the bag has a complete manoeuvre.
    ``params`` (``EMAParameters``, default nominal): the unit's parameters for the models; the
    map must have been built with the same (:func:`mfdi_core.fdi.calibration.check_map_parameters`).
    ``baseline`` (:class:`~mfdi_core.fdi.baseline.HealthyBaseline`): the unit's healthy
    baseline, subtracted from every manoeuvre before both stages (one that does not fit it is
    rejected with the reason), its own noise added to the local stage's. ``manoeuvre_ids``:
    diagnose only these (default: every complete manoeuvre).
    """
    from mfdi_core.fdi import in_process_local_stage, local_observation

    found = bag_manoeuvres(path, manoeuvre=manoeuvre)
    if manoeuvre_ids is not None:
        wanted = {int(i) for i in manoeuvre_ids}
        found.complete = [m for m in found.complete if m.manoeuvre_id in wanted]
        found.bad = [b for b in found.bad if b.manoeuvre_id in wanted]
    out = BagDiagnosis(bag=str(path), rejected=list(found.bad), problems=list(found.problems))
    if not found.complete:
        return out
    if encoding_map is None:
        from mfdi_core.compression import load_default_map

        encoding_map = load_default_map()
    from mfdi_core.fdi.unit import check_map_parameters

    check_map_parameters(encoding_map, params)
    observation = local_observation(local, encoding_map)
    factory = make_diagnoser if diagnoser_factory is None else diagnoser_factory
    diagnoser = None
    ready: list[tuple[CompletedManoeuvre, np.ndarray, np.ndarray | None]] = []
    for man in found.complete:
        if baseline is not None:
            try:
                man = baseline.correct(man)
            except ValueError as exc:
                out.rejected.append(BadManoeuvre(man.manoeuvre_id, man.manoeuvre, str(exc)))
                continue
        try:
            values = encoding_map.transform(np.asarray(man.equivalent_current),
                                            manoeuvre=man.manoeuvre,
                                            sample_rate_hz=man.sample_rate_hz)
        except ValueError as exc:
            out.rejected.append(BadManoeuvre(man.manoeuvre_id, man.manoeuvre,
                                             f"encoding map refused it: {exc}"))
            continue
        extra = None
        if observation is not None and observation is not encoding_map:
            try:
                extra = local_values(man, observation)
            except ValueError as exc:
                out.rejected.append(BadManoeuvre(man.manoeuvre_id, man.manoeuvre, str(exc)))
                continue
        ready.append((man, values, extra))
    groups: list[list[tuple[CompletedManoeuvre, np.ndarray, np.ndarray | None]]]
    if fuse:
        keys = list(dict.fromkeys(m.manoeuvre for m, _, _ in ready))
        groups = [[g for g in ready if g[0].manoeuvre == key] for key in keys]
    else:
        groups = [[g] for g in ready]
    for group in groups:
        mans = [g[0] for g in group]
        ids = ", ".join(str(m.manoeuvre_id) for m in mans)
        if progress is not None:
            progress(f"diagnosing manoeuvre(s) {ids} ({mans[0].manoeuvre}, "
                     f"{mans[0].n_samples} samples)")
        if diagnoser is None:
            stage = None if observation is None else in_process_local_stage(
                observation, params=params, sensor_sd=sensor_noise,
                baseline_share=0.0 if baseline is None else baseline.share,
                max_evals=int(local_budget))
            extra_kw = {} if params is None else {"params": params}
            diagnoser = factory(encoding_map, method=method, budget=budget, seed=seed,
                                costs=costs, local_stage=stage, **extra_kw)
        values = np.array([g[1] for g in group])
        extra = None if group[0][2] is None else np.array([g[2] for g in group])
        result = diagnoser.diagnose(values if fuse else values[0],
                                    extra if fuse or extra is None else extra[0])
        man = mans[-1]
        entry = {"manoeuvre_id": man.manoeuvre_id, "manoeuvre": man.manoeuvre,
                 "stamp_ns": man.stamp_ns, "samples": man.n_samples,
                 "map_id": getattr(encoding_map, "map_id", "")}
        if fuse:
            entry["manoeuvre_ids"] = [m.manoeuvre_id for m in mans]
        entry.update(result.to_dict())
        if not history:
            entry.pop("history", None)
            entry.pop("overhead", None)
        out.results.append(entry)
    out.rejected.sort(key=lambda b: b.manoeuvre_id)
    return out


def _print_diagnosis(diag: BagDiagnosis, out: TextIO | None = None) -> None:
    out = sys.stdout if out is None else out
    w = out.write
    w(f"bag {diag.bag}: {len(diag.results)} manoeuvre(s) diagnosed, {len(diag.rejected)} "
      "rejected\n")
    if diag.unit and diag.unit.get("params"):
        base = diag.unit.get("baseline") or {}
        what = ("subtracted" if base.get("applied") else
                f"not used ({base.get('why', 'none')})")
        w(f"unit {diag.unit['params']} (map {diag.unit['map']}, sensor noise "
          f"{float(diag.unit['sensor_noise']):.4f} A); healthy baseline {what}\n")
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


def run_diagnose(args: argparse.Namespace) -> int:
    """``mfdi diagnose --bag DIR``."""
    from mfdi_core.fdi.unit import load_unit

    progress = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    unit = load_unit(args.params, args.map)
    sensor = args.sensor_noise
    if sensor is None:
        sensor = unit.sensor_sd if unit.sensor_sd is not None else 0.02
    diag = diagnose_bag(args.bag, method=args.method, budget=args.budget, seed=args.seed,
                        progress=progress, history=args.history, costs=args.costs,
                        local=args.local, local_budget=args.local_budget,
                        sensor_noise=sensor, fuse=args.fuse,
                        manoeuvre=args.manoeuvre, encoding_map=unit.encoding_map,
                        params=unit.params,
                        baseline=None if args.no_baseline else unit.baseline)
    diag.unit = {"params": args.params, "map": unit.map_path, "sensor_noise": sensor,
                 "baseline": unit.baseline_summary(applied=not args.no_baseline)}
    if args.json:
        print(json.dumps(diag.to_dict(), indent=2, default=_json_default))
    else:
        _print_diagnosis(diag)
    if not diag.results:
        reasons = "; ".join(f"manoeuvre {b.manoeuvre_id}: {b.reason}" for b in diag.rejected)
        print(f"mfdi diagnose: error: {args.bag}: no manoeuvre could be diagnosed"
              + (f" ({reasons})" if reasons else " (no manoeuvres on "
                 f"{STATOR_CURRENTS})"), file=sys.stderr)
        return 2
    return 1 if diag.rejected else 0


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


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
    import time

    from mfdi_core.compression import DEFAULT_N_POINTS, DEFAULT_SELECTOR, EncodingMap
    from mfdi_core.compression.channels import FullSignal
    from mfdi_core.compression.database import build_database
    from mfdi_core.fdi.calibration import CANDIDATES, calibrate
    from mfdi_core.fdi.unit import unit_files

    mans = list(manoeuvres)
    if not mans:
        raise ValueError("no healthy manoeuvre to calibrate on")
    keys = sorted({m.manoeuvre for m in mans})
    if len(keys) != 1:
        raise ValueError(f"the manoeuvres are of several profiles ({', '.join(keys)}); "
                         "calibrate one profile at a time")
    obs = FullSignal.of(keys[0].split("@")[0], channels)
    Y = np.array([local_values(m, obs) for m in mans])
    cands = CANDIDATES if candidates is None else tuple(candidates)
    cal = calibrate(Y, obs, candidates=cands, sensor_sd=sensor_noise, max_rel_sd=max_rel_sd,
                    max_corr=max_corr, workers=workers, sources=list(sources))
    if baseline and len(mans) >= 2:
        from mfdi_core.fdi.baseline import estimate_baseline

        cal.baseline = estimate_baseline(mans, cal.params, workers=workers)
    yaml_path, side = cal.write(out)
    msg = [f"calibrated {len(cal.names)} of {len(cands)} parameters from {cal.manoeuvres} "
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
    msg.append(f"-> {yaml_path}, {side}")
    if map_samples is not None:
        t0 = time.perf_counter()
        db = build_database(obs.manoeuvre.split("@")[0], int(map_samples), 0,
                            workers=workers, params=cal.params)
        emap = EncodingMap(DEFAULT_SELECTOR, DEFAULT_N_POINTS).fit(db)
        path = unit_files(yaml_path)["map"]
        emap.save(path)
        msg.append(f"-> {path} (map_id {emap.map_id}, {map_samples} HF runs, "
                   f"{time.perf_counter() - t0:.1f} s)")
    return cal, msg


def run_calibrate(args: argparse.Namespace) -> int:
    """``mfdi calibrate``: healthy bags -> unit YAML, side-car and the unit's map."""
    mans = []
    for bag in args.bag:
        found = bag_manoeuvres(bag, manoeuvre=args.manoeuvre)
        for b in found.bad:
            print(f"{bag}: manoeuvre {b.manoeuvre_id} skipped: {b.reason}", file=sys.stderr)
        mans += [(bag, m) for m in found.complete]
    if not mans:
        raise ValueError(f"no complete manoeuvre in {', '.join(args.bag)}")
    cands = None if args.candidates is None else tuple(
        c.strip() for c in args.candidates.split(",") if c.strip())
    cal, msg = calibrate_unit(
        [m for _, m in mans], args.out, channels=args.channels, candidates=cands,
        sensor_noise=args.sensor_noise, max_rel_sd=args.max_rel_sd, max_corr=args.max_corr,
        baseline=not args.no_baseline, map_samples=None if args.no_map else args.map_samples,
        workers=args.workers, sources=list(dict.fromkeys(str(b) for b, _ in mans)))
    if args.json:
        print(json.dumps(cal.to_dict(), indent=2))
        print("\n".join(msg), file=sys.stderr)
    else:
        print("\n".join(msg))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``diagnose`` and ``calibrate`` to the ``mfdi`` command line.

    If another module registered a ``diagnose`` command first, this one is not added (argparse
    would refuse the duplicate and break the whole command line); a warning says so.
    """
    cal = subparsers.add_parser(
        "calibrate", help="calibrate a unit's nominal parameters from healthy manoeuvres",
        description="Estimate the identifiable nominal parameters of one unit (k = 0) from the "
        "healthy manoeuvres of one or more bags: Fisher-information selection of the "
        "parameters the healthy current tells apart, Gauss-Newton on the full I (--channels), "
        "a score test for those left nominal, Laplace sd inflated by chi2/nu "
        "(mfdi_core/fdi/calibration.py; docs/bags.md, 'Bench workflow'). "
        "Writes OUT (an EMAParameters YAML, header comments say what was calibrated and what "
        "stayed nominal), OUT's <stem>.calibration.json side-car, and <stem>.map.json, the "
        "encoding map built with the unit's parameters.")
    cal.add_argument("--bag", action="append", required=True, metavar="DIR",
                     help="bag of healthy manoeuvres (repeatable)")
    cal.add_argument("--out", required=True, metavar="YAML", help="unit parameter file")
    cal.add_argument("--manoeuvre", type=bagfile.manoeuvre_option, default=None, metavar="NAME",
                     help="manoeuvre profile of chunks that name none (default: the default)")
    cal.add_argument("--candidates", default=None, metavar="P[,P]",
                     help="candidate parameters (default: "
                     "r0,l0,ke0,hyst_band,jm,cm,fs0,fd0,kt,ct,backlash0,efficiency,ju,cu,"
                     "hinge_hq,c_h_alpha)")
    cal.add_argument("--channels", default="current", metavar="C[,C]",
                     help="signals fitted: current (default: I is smooth in the parameters), "
                     "phase_a, phase_b, phase_c (their commutation edges make the fit rugged)")
    cal.add_argument("--max-rel-sd", type=float, default=0.005,
                     help="keep a parameter if its relative Cramér-Rao sd is below (0.005)")
    cal.add_argument("--max-corr", type=float, default=0.9,
                     help="... and its |correlation| with every kept one below (0.9)")
    cal.add_argument("--sensor-noise", type=float, default=0.02, metavar="A",
                     help="sensor noise sd, used only with a single manoeuvre (else measured)")
    cal.add_argument("--no-map", action="store_true", help="do not build <stem>.map.json")
    cal.add_argument("--no-baseline", action="store_true",
                     help="do not measure the unit's healthy baseline (the discrepancy its "
                     "calibrated parameters leave on I and the phases; applied by diagnose "
                     "--params when significant)")
    cal.add_argument("--map-samples", type=int, default=100,
                     help="HF runs of the unit's map database (100, as the shipped map)")
    cal.add_argument("--workers", type=int, default=None, help="processes (default: all CPUs)")
    cal.add_argument("--json", action="store_true", help="print the side-car JSON")
    cal.set_defaults(func=run_calibrate)
    if "diagnose" in subparsers.choices:
        print("mfdi: warning: 'diagnose' is already registered by another module; "
              "'mfdi diagnose --bag' is unavailable (use mfdi_core.bags.commands.diagnose_bag)",
              file=sys.stderr)
        return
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
                   help="evaluation budget (default: the Diagnoser's)")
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
    p.add_argument("--no-baseline", action="store_true",
                   help="with --params: do not subtract the unit's healthy baseline (the "
                   "discrepancy its calibration measured), even when it is significant")
    p.add_argument("--fuse", action="store_true",
                   help="diagnose all manoeuvres of one manoeuvre key together (one health "
                   "state: joint likelihood, one result)")
    p.add_argument("--manoeuvre", type=bagfile.manoeuvre_option, default=None, metavar="NAME",
                   help="manoeuvre profile of chunks that name none, unless the bag does "
                   "(default: the default manoeuvre)")
    p.add_argument("--json", action="store_true", help="print results as JSON")
    p.add_argument("--history", action="store_true",
                   help="include every evaluation (history) in the JSON")
    p.set_defaults(func=run_diagnose)
