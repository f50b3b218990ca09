"""The manoeuvres of a bag: its ``StatorCurrents`` chunks through the manoeuvre intake.

:func:`read_manoeuvres` reads every chunk of a bag's ``/ema/stator_currents`` topic
(:func:`mfdi_core.bags.bagfile.read_stator_chunks`) into one
:class:`~mfdi_core.bags.intake.ManoeuvreIntake` (no time-out: a bag is read whole, and what is
still incomplete at its end is bad) and sorts what comes out into the good manoeuvres, with
the values of the observations asked for, and the bad ones with their reasons. A rejected
chunk is named in the reason of its manoeuvre when that stays incomplete, and listed as a
problem when the manoeuvre completed anyway (e.g. a corrupt re-send of a chunk already held).
:func:`bag_manoeuvres` is the same without observations or baseline: the reassembled
manoeuvres as recorded.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mfdi_core.bags import bagfile
from mfdi_core.bags.intake import (
    CHUNK,
    DROPPED,
    INCOMPLETE,
    ManoeuvreIntake,
    ReadyManoeuvre,
    Rejection,
)
from mfdi_core.bags.stream import CompletedManoeuvre
from mfdi_core.interfaces import STATOR_CURRENTS

#: How a bag's reason for a manoeuvre an observation refused begins, by observation name.
REFUSED_BY = {"map": "encoding map refused it: "}
#: Chunk rejections quoted in one manoeuvre's reason.
MAX_QUOTED = 3


@dataclass
class BadManoeuvre:
    """A manoeuvre of a bag that cannot be diagnosed, and why.

    ``step`` is the intake's (:class:`~mfdi_core.bags.intake.Rejection`): ``"chunk"`` when
    every chunk of it was rejected, ``"dropped"``, ``"incomplete"``, ``"baseline"`` or the
    name of the observation that refused the complete manoeuvre.
    """

    manoeuvre_id: int
    manoeuvre: str
    reason: str
    step: str = ""


@dataclass
class BagManoeuvres:
    """Every manoeuvre found on ``/ema/stator_currents``: good ones and bad ones."""

    ready: list[ReadyManoeuvre] = field(default_factory=list)
    bad: list[BadManoeuvre] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)   # messages not attributable to one
    n_chunks: int = 0

    @property
    def complete(self) -> list[CompletedManoeuvre]:
        """The good manoeuvres (after the baseline, when one was given)."""
        return [r.manoeuvre for r in self.ready]

    def completed_ids(self) -> set[int]:
        """Ids of the manoeuvres that were reassembled whole (good, or refused afterwards)."""
        assembled = {r.manoeuvre_id for r in self.ready}
        return assembled | {b.manoeuvre_id for b in self.bad
                            if b.step not in (CHUNK, DROPPED, INCOMPLETE)}


def _incomplete_reason(item: Rejection, chunk_reasons: list[str]) -> str:
    total = item.total_samples
    have = (f"{item.received_samples} of {total} samples" if total
            else f"{item.received_samples} samples, total unknown")
    return "; ".join([f"incomplete at end of bag ({have})", *chunk_reasons[:MAX_QUOTED]])


def read_manoeuvres(path: str | Path, observations: Mapping[str, Any] | None = None, *,
                    baseline: Any = None, topic: str = STATOR_CURRENTS,
                    manoeuvre: str | None = None) -> BagManoeuvres:
    """The manoeuvres of a bag through the intake (module doc); raises
    :class:`bagfile.BagError` for an unusable bag.

    ``observations`` and ``baseline`` are those of
    :class:`~mfdi_core.bags.intake.ManoeuvreIntake`; ``manoeuvre``: profile of chunks that
    name none, unless the bag does (:func:`bagfile.bag_profile`)."""
    read = bagfile.read_stator_chunks(path, topic, manoeuvre=manoeuvre)
    out = BagManoeuvres(problems=list(read.problems), n_chunks=len(read.chunks))
    intake = ManoeuvreIntake(observations, baseline=baseline, timeout_s=math.inf,
                             max_pending=1 << 20)
    rejected: dict[int, list[str]] = {}   # manoeuvre id -> its rejected chunks
    keys: dict[int, str] = {}
    for chunk in read.chunks:
        keys.setdefault(int(chunk.manoeuvre_id), str(chunk.manoeuvre))
        for item in intake.add(chunk, now=0.0):
            if isinstance(item, ReadyManoeuvre):
                out.ready.append(item)
            elif item.step == CHUNK:
                rejected.setdefault(item.manoeuvre_id, []).append(
                    f"chunk at sample {item.first_sample} rejected: {item.reason}")
            else:
                reason = REFUSED_BY.get(item.step, "") + item.reason
                out.bad.append(BadManoeuvre(item.manoeuvre_id, item.manoeuvre, reason,
                                            item.step))
    for item in intake.finish():  # end of bag: whatever is still pending is incomplete
        reason = _incomplete_reason(item, rejected.pop(item.manoeuvre_id, []))
        out.bad.append(BadManoeuvre(item.manoeuvre_id, item.manoeuvre, reason, INCOMPLETE))
    completed = out.completed_ids()
    bad_ids = {b.manoeuvre_id for b in out.bad}
    for mid, reasons in rejected.items():
        if mid in completed:  # e.g. a corrupt re-send of a chunk already held
            out.problems.append(f"manoeuvre {mid}: " + "; ".join(reasons[:MAX_QUOTED]))
        elif mid not in bad_ids:  # every chunk of it was rejected
            out.bad.append(BadManoeuvre(mid, keys.get(mid, ""),
                                        "; ".join(reasons[:MAX_QUOTED]), CHUNK))
    out.ready.sort(key=lambda r: r.manoeuvre_id)
    out.bad.sort(key=lambda b: b.manoeuvre_id)
    return out


def bag_manoeuvres(path: str | Path, topic: str = STATOR_CURRENTS,
                   manoeuvre: str | None = None) -> BagManoeuvres:
    """The reassembled manoeuvres of a bag as recorded (:func:`read_manoeuvres` without
    observations or baseline); raises :class:`bagfile.BagError` for an unusable bag."""
    return read_manoeuvres(path, topic=topic, manoeuvre=manoeuvre)
