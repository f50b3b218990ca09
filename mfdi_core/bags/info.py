"""A bag's summary: files, duration, topics (type, count, offered QoS) and the manoeuvres found.

:func:`bag_info` gathers it (the manoeuvres through
:func:`mfdi_core.bags.manoeuvres.bag_manoeuvres`), :func:`print_info` prints it for people;
``mfdi bag info`` (:mod:`mfdi_core.bags.commands`) prints either form.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, TextIO

from mfdi_core.bags import bagfile
from mfdi_core.bags.manoeuvres import bag_manoeuvres
from mfdi_core.interfaces import STATOR_CURRENTS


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
