"""``StatorCurrents`` in bags: mfdi's recordings of stator-current chunks, read and written.

The file format (rosbag2 MCAP: types, writer, reader) is :mod:`mfdi_core.bags.rosbag`; this
module is what mfdi records in it:

* :func:`read_stator_chunks` and :func:`write_chunks` convert between bags and
  :class:`mfdi_core.bags.stream.Chunk` (the core mirror of ``mfdi_msgs/StatorCurrents``;
  messages become chunks with :func:`mfdi_core.bags.stream.chunk_from_message`, the one
  conversion the nodes use too).
* Bags of the published contract (``StatorCurrents`` without the mfdi additions ``manoeuvre``
  and ``total_samples``) are first-class: their chunks get the manoeuvre profile the bag names
  (``custom_data`` ``mfdi.manoeuvre``), else the one the user names (``--manoeuvre``), else the
  default manoeuvre (:func:`bag_profile`); the assembler then completes a manoeuvre at that
  profile's length at the bag's rate. :class:`StatorConverter` re-encodes such messages as the
  installed (current) type for replay.

Topic names, types and QoS come from :mod:`mfdi_core.interfaces`.
"""
from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Connection
from rosbags.typesys.store import Typestore

from mfdi_core.bags.rosbag import BagError, BagReader, BagWriter, bag_qos, typestore
from mfdi_core.bags.stream import chunk_from_message, with_profile
from mfdi_core.interfaces import STATOR_CURRENTS, STATOR_CURRENTS_QOS, STATOR_CURRENTS_TYPE

#: ``custom_data`` key of a bag that names the manoeuvre profile of its recordings.
PROFILE_KEY = "mfdi.manoeuvre"

#: The StatorCurrents fields of the published contract (``docs/contracts.md`` §4.1), without
#: the mfdi additions ``manoeuvre`` and ``total_samples``.
CONTRACT_FIELDS: tuple[str, ...] = ("header", "manoeuvre_id", "first_sample", "sample_rate_hz",
                                    "phase_a", "phase_b", "phase_c", "equivalent_current",
                                    "position_command", "position")


# --------------------------------------------------------------------------------------------
# StatorCurrents <-> Chunk


def message_from_chunk(ts: Typestore, chunk: Any, frame_id: str = "") -> Any:
    """A rosbags ``StatorCurrents`` message object from a :class:`~mfdi_core.bags.stream.Chunk`."""
    types = ts.types
    msg_cls = types[STATOR_CURRENTS_TYPE]
    sec, nanosec = divmod(int(chunk.stamp_ns), 1_000_000_000)
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id)

    def f32(x: Any) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(x, dtype=np.float32))

    return msg_cls(header=header, manoeuvre_id=int(chunk.manoeuvre_id),
                   first_sample=int(chunk.first_sample),
                   sample_rate_hz=float(chunk.sample_rate_hz), manoeuvre=str(chunk.manoeuvre),
                   total_samples=int(chunk.total_samples), phase_a=f32(chunk.phase_a),
                   phase_b=f32(chunk.phase_b), phase_c=f32(chunk.phase_c),
                   equivalent_current=f32(chunk.equivalent_current),
                   position_command=f32(chunk.position_command), position=f32(chunk.position))


def write_chunks(path: str | os.PathLike[str], chunks: Iterable[Any], *,
                 topic: str = STATOR_CURRENTS,
                 custom_data: dict[str, str] | None = None) -> Path:
    """Write chunks as ``StatorCurrents`` messages, each logged at its header stamp."""
    with BagWriter(path, custom_data=custom_data) as bag:
        bag.add_topic(topic, STATOR_CURRENTS_TYPE, [bag_qos(STATOR_CURRENTS_QOS)])
        for chunk in chunks:
            bag.write(topic, int(chunk.stamp_ns), message_from_chunk(bag.ts, chunk))
    return Path(path)


def bag_profile(bag: BagReader, manoeuvre: str | None = None) -> tuple[str, str]:
    """``(key, source)``: the manoeuvre profile for chunks of ``bag`` that name none.

    The bag's ``custom_data`` ``mfdi.manoeuvre`` when present (the bag says), else
    ``manoeuvre`` (``--manoeuvre NAME``), else the default manoeuvre of the EMA model (the one
    the packaged encoding map is built for). A name is resolved to its catalogue key; an
    unknown ``manoeuvre`` raises :class:`BagError`, an unknown key stored in the bag is kept as
    it is (its manoeuvres then cannot be completed at a length and the encoding map refuses
    them, with the reason).
    """
    from mfdi_core.ema.manoeuvre import get_manoeuvre

    stored = bag.custom_data.get(PROFILE_KEY, "").strip()
    if stored:
        try:
            return get_manoeuvre(stored).key, f"bag custom_data {PROFILE_KEY}"
        except ValueError:
            return stored, f"bag custom_data {PROFILE_KEY} (not in the catalogue)"
    if manoeuvre:
        try:
            return get_manoeuvre(manoeuvre).key, "--manoeuvre"
        except ValueError as exc:
            raise BagError(f"--manoeuvre {manoeuvre}: {exc}") from None
    return get_manoeuvre("default").key, "default manoeuvre"


@dataclass
class StatorRead:
    """What :func:`read_stator_chunks` found: good chunks and per-message problems.

    ``profile`` is the manoeuvre key given to chunks that named none (``profile_source``: where
    it came from, :func:`bag_profile`); ``contract`` is ``"mfdi"`` when the bag's definition has
    the mfdi additions, ``"published"`` when it is the published contract without them.
    """

    chunks: list[Any] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    profile: str = ""
    profile_source: str = ""
    contract: str = "mfdi"


def read_stator_chunks(path: str | os.PathLike[str], topic: str = STATOR_CURRENTS,
                       manoeuvre: str | None = None) -> StatorRead:
    """All ``StatorCurrents`` chunks of a bag in log-time order.

    Chunks whose message names no manoeuvre (the published contract has no ``manoeuvre``
    field) get the profile of :func:`bag_profile` (``manoeuvre`` = ``--manoeuvre NAME``);
    ``total_samples`` stays as recorded (0 = unknown: the assembler resolves it from that
    profile at the bag's rate).

    Raises :class:`BagError` if the bag cannot be opened, has no ``topic``, or the topic's type
    is not ``StatorCurrents``/undecodable. A message that fails to deserialize is skipped and
    reported in ``problems`` (good data around it is still returned).
    """
    out = StatorRead()
    with BagReader(path) as bag:
        infos = {t.name: t for t in bag.topics()}
        info = infos.get(topic)
        if info is None:
            have = ", ".join(sorted(infos)) or "none"
            raise BagError(f"{bag.path}: no {topic} topic in the bag (topics: {have})")
        reason = bag.undecodable_reason(info.msgtype)
        if reason is not None:
            raise BagError(f"{bag.path}: topic {topic} ({info.msgtype}): {reason}")
        if info.msgtype != STATOR_CURRENTS_TYPE:
            raise BagError(f"{bag.path}: topic {topic} has type {info.msgtype}, expected "
                           f"{STATOR_CURRENTS_TYPE}")
        names = set(bag.field_names(info.msgtype))
        if names and not {"manoeuvre", "total_samples"} & names:
            out.contract = "published"
        out.profile, out.profile_source = bag_profile(bag, manoeuvre)
        for index, (conn, _t, data) in enumerate(bag.raw_messages([topic])):
            try:
                chunk = chunk_from_message(bag.decode(conn, data))
            except BagError as exc:
                out.problems.append(f"message {index}: {exc}")
                continue
            out.chunks.append(with_profile(chunk, out.profile))
    return out


# --------------------------------------------------------------------------------------------
# published contract -> installed type (replay)


class StatorConverter:
    """Re-encode ``StatorCurrents`` messages of a bag's own definition as the installed type.

    For bags of the published contract (no ``manoeuvre``/``total_samples``): each message is
    decoded with the bag's stored definition, ``manoeuvre`` is filled with ``profile`` and
    ``total_samples`` with that profile's length at the message's rate
    (:func:`mfdi_core.bags.stream.with_profile`), and the message is serialized with
    ``installed`` (a :func:`~mfdi_core.bags.rosbag.typestore`; None: a new one). Stamps, ids,
    frame id and samples are unchanged (float32 round trip). :meth:`missing_fields` says
    what a bag's definition lacks of the published contract (nothing: it can be converted).
    """

    def __init__(self, bag: BagReader, installed: Typestore | None, profile: str) -> None:
        self.bag = bag
        self.installed = typestore() if installed is None else installed
        self.profile = profile

    @staticmethod
    def missing_fields(bag: BagReader, msgtype: str) -> list[str]:
        """Fields of the published contract absent from the bag's ``msgtype`` definition."""
        have = set(bag.field_names(msgtype))
        return [name for name in CONTRACT_FIELDS if name not in have]

    def __call__(self, conn: Connection, data: bytes | memoryview) -> bytes:
        """CDR bytes of the installed type for one raw message of ``conn``."""
        msg = self.bag.decode(conn, bytes(data))
        chunk = with_profile(chunk_from_message(msg), self.profile, fill_total=True)
        out = message_from_chunk(self.installed, chunk,
                                 frame_id=str(getattr(msg.header, "frame_id", "")))
        return bytes(self.installed.serialize_cdr(out, STATOR_CURRENTS_TYPE))
