"""The rosbag2 MCAP file format without ROS: message types, an atomic writer, a checking reader.

A bag is a rosbag2 *directory*: ``metadata.yaml`` (version 9) plus one ``.mcap`` file with
MCAP profile ``ros2``, ``ros2msg`` schemas (full concatenated definitions) and CDR messages.
The independent pure-Python library ``rosbags`` does the encoding (it is not ROS runtime);
this module adds what mfdi needs on top, for any message type:

* :class:`BagWriter` writes to a hidden ``.<name>.partial-<pid>`` directory next to the target
  and renames it into place only when the bag is complete, so an interrupted or failed write
  never leaves a directory that looks like a finished bag.
* :class:`BagReader` opens a bag directory (or a bare ``.mcap`` file), checks the MCAP files
  for truncation first, decodes messages with the definitions *stored in the bag* (falling
  back to installed definitions), and turns every failure into one :class:`BagError` line that
  names the file and the problem.
* :func:`bag_qos` turns the plain-data QoS of :mod:`mfdi_core.interfaces` into rosbags records.

Types come from the rosbags Jazzy type store plus the ``mfdi_msgs`` definitions (the installed
``share/mfdi_msgs/msg/*.msg`` files, the same ones rosidl compiled, else ``msg_defs/`` of the
source tree), so type hashes match what rclpy publishes. What mfdi records in bags,
``StatorCurrents`` chunks, is :mod:`mfdi_core.bags.bagfile`.
"""
from __future__ import annotations

import os
import shutil
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinitionFormat,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mfdi_core.interfaces import QosSpec

MCAP_MAGIC = b"\x89MCAP0\r\n"

_ZERO = QosTime(sec=0, nsec=0)


class BagError(ValueError):
    """A bag (or a file in it) cannot be read or written; the message names file and problem."""


def bag_qos(spec: QosSpec) -> Qos:
    """A :class:`~mfdi_core.interfaces.QosSpec` as a rosbags ``Qos`` record (deadline, lifespan
    and lease left at 0 = unspecified, liveliness automatic)."""
    return Qos(history=QosHistory.KEEP_ALL if spec.keep_all else QosHistory.KEEP_LAST,
               depth=int(spec.depth),
               reliability=(QosReliability.RELIABLE if spec.reliable
                            else QosReliability.BEST_EFFORT),
               durability=(QosDurability.TRANSIENT_LOCAL if spec.transient_local
                           else QosDurability.VOLATILE),
               deadline=_ZERO, lifespan=_ZERO, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_ZERO, avoid_ros_namespace_conventions=False)


# --------------------------------------------------------------------------------------------
# types


def _definition_dirs() -> list[Path]:
    """Directories that may hold ``share/<pkg>/msg/*.msg`` (installed prefixes first)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def find_definition(msgtype: str) -> str | None:
    """Text of the ``.msg`` file of ``pkg/msg/Name`` from an installed prefix or the source tree."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        return None
    pkg, sub, name = parts
    candidates = [d / pkg / sub / f"{name}.msg" for d in _definition_dirs()]
    if pkg == "mfdi_msgs":
        candidates.append(Path(__file__).resolve().parents[1] / "msg_defs" / sub / f"{name}.msg")
    for path in candidates:
        if path.is_file():
            return path.read_text()
    return None


def _register_installed(ts: Typestore, msgtype: str, depth: int = 0) -> bool:
    """Register ``msgtype`` (and missing dependencies) from installed ``.msg`` files."""
    if msgtype in ts.types:
        return True
    text = find_definition(msgtype)
    if text is None or depth > 20:
        return False
    types = get_types_from_msg(text, msgtype)
    for _, fields in types.values():
        for _, spec in fields:
            for ref in _referenced_types(spec):
                if ref not in ts.types and ref not in types:
                    _register_installed(ts, ref, depth + 1)
    ts.register(types)
    return True


def _referenced_types(spec: Any) -> Iterator[str]:
    """Message type names referenced by a rosbags field spec (nested in arrays/sequences)."""
    if isinstance(spec, tuple):
        if len(spec) == 2 and getattr(spec[0], "name", "") == "NAME" and isinstance(spec[1], str):
            yield spec[1]
            return
        for item in spec:
            yield from _referenced_types(item)


def typestore() -> Typestore:
    """A fresh Jazzy type store with the installed ``mfdi_msgs`` types registered."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    for name in ("StatorCurrents", "CompressedSignal", "FaultEstimate"):
        if not _register_installed(ts, f"mfdi_msgs/msg/{name}"):
            raise BagError(f"mfdi_msgs/msg/{name}: message definition not found (is mfdi_msgs "
                           "installed, or msg_defs/ present?)")
    return ts


def resolve_type(ts: Typestore, msgtype: str) -> None:
    """Make ``msgtype`` known to ``ts`` from installed definitions, or raise :class:`BagError`."""
    if not _register_installed(ts, msgtype):
        raise BagError(f"unknown message type {msgtype!r}: no definition installed")


# --------------------------------------------------------------------------------------------
# writing


@dataclass
class _Topic:
    connection: Connection
    count: int = 0


class BagWriter:
    """Write a rosbag2 v9 MCAP bag directory atomically.

    Use as a context manager (or call :meth:`open`, then :meth:`close` or :meth:`abort`). The
    bag is built in a hidden sibling directory and renamed to ``path`` by :meth:`close`; on an
    exception, :meth:`abort` removes it, so ``path`` either is a complete bag or does not exist.
    """

    def __init__(self, path: str | os.PathLike[str], *, ts: Typestore | None = None,
                 custom_data: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self.ts = ts if ts is not None else typestore()
        self.custom_data = dict(custom_data or {})
        self._tmp_parent: Path | None = None
        self._writer: Writer | None = None
        self._topics: dict[str, _Topic] = {}

    # context management -------------------------------------------------------------------
    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def open(self) -> None:
        """Create the hidden partial directory and start the MCAP file."""
        if self.path.exists():
            raise BagError(f"{self.path}: output already exists, not overwriting")
        parent = self.path.parent
        if not parent.is_dir():
            raise BagError(f"{parent}: output parent directory does not exist")
        self._tmp_parent = parent / f".{self.path.name}.partial-{os.getpid()}"
        if self._tmp_parent.exists():
            shutil.rmtree(self._tmp_parent)
        self._tmp_parent.mkdir()
        self._writer = Writer(self._tmp_parent / self.path.name, version=9,
                              storage_plugin=StoragePlugin.MCAP)
        for key, value in self.custom_data.items():
            self._writer.set_custom_data(key, value)
        self._writer.open()

    @property
    def topics(self) -> dict[str, int]:
        """Topics added so far with their message counts."""
        return {name: t.count for name, t in self._topics.items()}

    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = (), *,
                  msgdef: str | None = None, rihs01: str | None = None) -> None:
        """Declare a topic; its definition comes from ``msgdef``/``rihs01`` or the type store."""
        if self._writer is None:
            raise BagError(f"{self.path}: bag is not open")
        if topic in self._topics:
            raise BagError(f"{self.path}: topic {topic} added twice")
        if msgdef is None or rihs01 is None:
            resolve_type(self.ts, msgtype)
            msgdef = rihs01 = None
        conn = self._writer.add_connection(topic, msgtype, typestore=self.ts, msgdef=msgdef,
                                           rihs01=rihs01, offered_qos_profiles=list(offered_qos))
        self._topics[topic] = _Topic(conn)

    def write_raw(self, topic: str, t_ns: int, data: bytes | memoryview) -> None:
        """Append one CDR-serialized message received (or to be replayed) at ``t_ns``."""
        if self._writer is None:
            raise BagError(f"{self.path}: bag is not open")
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f"{self.path}: topic {topic} was not added")
        self._writer.write(entry.connection, int(t_ns), data)
        entry.count += 1

    def write(self, topic: str, t_ns: int, message: Any) -> None:
        """Serialize a rosbags message object to CDR and append it."""
        entry = self._topics.get(topic)
        if entry is None:
            raise BagError(f"{self.path}: topic {topic} was not added")
        self.write_raw(topic, t_ns, self.ts.serialize_cdr(message, entry.connection.msgtype))

    def close(self) -> Path:
        """Finish the MCAP file and metadata.yaml, then move the bag into place."""
        if self._writer is None or self._tmp_parent is None:
            raise BagError(f"{self.path}: bag is not open")
        writer, self._writer = self._writer, None
        try:
            writer.close()
            if self.path.exists():
                raise BagError(f"{self.path}: output appeared while writing, not overwriting")
            (self._tmp_parent / self.path.name).rename(self.path)
        except BaseException:
            shutil.rmtree(self._tmp_parent, ignore_errors=True)
            raise
        shutil.rmtree(self._tmp_parent, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Discard everything written; ``path`` is left untouched."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort()
            except Exception:  # noqa: BLE001 - cleanup must not mask the original error
                pass
        if self._tmp_parent is not None:
            shutil.rmtree(self._tmp_parent, ignore_errors=True)


# --------------------------------------------------------------------------------------------
# reading


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag as stored in its metadata and MCAP channels."""

    name: str
    msgtype: str
    count: int
    offered_qos: tuple[Qos, ...]
    type_hash: str
    decodable: bool


def _check_mcap_file(path: Path) -> None:
    """Raise :class:`BagError` if an MCAP file is missing, empty, truncated or not MCAP."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            head = f.read(8)
            if size < 2 * len(MCAP_MAGIC):
                raise BagError(f"{path}: truncated MCAP file ({size} bytes)")
            f.seek(-8, os.SEEK_END)
            tail = f.read(8)
    except FileNotFoundError:
        raise BagError(f"{path}: MCAP file listed in metadata.yaml is missing") from None
    except OSError as exc:
        raise BagError(f"{path}: cannot read ({exc.strerror})") from None
    if head != MCAP_MAGIC:
        raise BagError(f"{path}: not an MCAP file (bad start magic)")
    if tail != MCAP_MAGIC:
        raise BagError(f"{path}: truncated or corrupt MCAP file (no end magic; "
                       "was the recorder killed?)")


def _mcap_files(path: Path) -> list[Path]:
    """The storage files a bag directory's metadata.yaml lists (for the truncation check)."""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    meta = path / "metadata.yaml"
    try:
        doc = YAML(typ="safe").load(meta.read_text())
        info = doc["rosbag2_bagfile_information"]
        files = [path / Path(p).name for p in info["relative_file_paths"]]
        storage = info.get("storage_identifier")
    except (YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{meta}: not a rosbag2 metadata file ({exc.__class__.__name__}: "
                       f"{exc})") from None
    except OSError as exc:
        raise BagError(f"{meta}: cannot read ({exc.strerror})") from None
    if storage != "mcap":
        raise BagError(f"{meta}: storage_identifier is {storage!r}, mfdi reads only 'mcap'")
    return files


class BagReader:
    """Open a rosbag2 MCAP bag directory (or a bare ``.mcap`` file) for reading.

    Message types are decoded with the definitions stored in the bag itself, registered into a
    private type store, so bags from other producers (with their own version of a type) read
    correctly; types without a stored definition fall back to installed definitions.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        self._reader: Reader | None = None
        self._undecodable: dict[str, str] = {}
        self.storage_files: list[Path] = []

    def __enter__(self) -> BagReader:
        self.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def open(self) -> None:
        """Validate the files and open them; raise :class:`BagError` with file and problem."""
        p = self.path
        if not p.exists():
            raise BagError(f"{p}: bag not found (no such directory or file)")
        if p.is_dir():
            if (p / "metadata.yaml").is_file():
                self.storage_files = _mcap_files(p)
            else:
                mcaps = sorted(p.glob("*.mcap"))
                if len(mcaps) != 1:
                    raise BagError(f"{p}: not a bag directory (no metadata.yaml"
                                   f"{'' if mcaps else ' and no .mcap file'})")
                p = mcaps[0]  # a directory with one bare MCAP file and no metadata
                self.storage_files = [p]
        else:
            self.storage_files = [p]
        for f in self.storage_files:
            _check_mcap_file(f)
        try:
            reader = Reader(p)
            reader.open()
        except BagError:
            raise
        except Exception as exc:  # rosbags raises ReaderError, KeyError, struct errors, ...
            where = self.storage_files[0] if len(self.storage_files) == 1 else self.path
            raise BagError(f"{where}: cannot open bag ({exc})") from None
        self._reader = reader
        self._register_types()

    def _register_types(self) -> None:
        assert self._reader is not None
        for conn in self._reader.connections:
            if conn.msgtype in self.ts.types or conn.msgtype in self._undecodable:
                continue
            try:
                if conn.msgdef.format == MessageDefinitionFormat.MSG and conn.msgdef.data:
                    self.ts.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
                elif not _register_installed(self.ts, conn.msgtype):
                    self._undecodable[conn.msgtype] = ("unknown message type: the bag stores no "
                                                       "definition and none is installed")
            except Exception as exc:  # unparsable or conflicting stored definition
                self._undecodable[conn.msgtype] = f"unusable message definition ({exc})"

    def close(self) -> None:
        """Close the underlying files."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    @property
    def reader(self) -> Reader:
        """The open rosbags reader."""
        if self._reader is None:
            raise BagError(f"{self.path}: bag is not open")
        return self._reader

    @property
    def start_ns(self) -> int:
        """Time stamp (receive time) of the first message, ns."""
        return self.reader.start_time if self.reader.message_count else 0

    @property
    def end_ns(self) -> int:
        """Time stamp of the last message, ns."""
        return self.reader.end_time - 1 if self.reader.message_count else 0

    @property
    def message_count(self) -> int:
        """Messages in the bag."""
        return self.reader.message_count

    @property
    def custom_data(self) -> dict[str, str]:
        """``custom_data`` of ``metadata.yaml`` (empty for a bare ``.mcap`` or none stored)."""
        meta = getattr(self.reader.storage, "metadata", None)
        return {str(k): str(v) for k, v in (getattr(meta, "custom", None) or {}).items()}

    def field_names(self, msgtype: str) -> list[str]:
        """Field names of ``msgtype`` as the bag defines it (empty when it cannot be decoded)."""
        if msgtype in self._undecodable or msgtype not in self.ts.fielddefs:
            return []
        return [name for name, _ in self.ts.fielddefs[msgtype][1]]

    def topics(self) -> list[TopicInfo]:
        """Every topic, with type, count, offered QoS and whether mfdi can decode it."""
        out: dict[str, TopicInfo] = {}
        for conn in self.reader.connections:
            ext = conn.ext
            qos_list = tuple(ext.offered_qos_profiles) if isinstance(ext, ConnectionExtRosbag2) \
                else ()
            prev = out.get(conn.topic)
            count = conn.msgcount + (prev.count if prev else 0)
            out[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, qos_list, conn.digest,
                                        conn.msgtype not in self._undecodable)
        return list(out.values())

    def connections(self, topics: Iterable[str] | None = None) -> list[Connection]:
        """The bag's connections, optionally only those of ``topics``."""
        conns = list(self.reader.connections)
        if topics is not None:
            wanted = set(topics)
            conns = [c for c in conns if c.topic in wanted]
        return conns

    def raw_messages(self, topics: Iterable[str] | None = None
                     ) -> Iterator[tuple[Connection, int, bytes]]:
        """``(connection, log_time_ns, cdr_bytes)`` in time order, without decoding."""
        conns = self.connections(topics)
        if not conns:
            return
        try:
            yield from self.reader.messages(connections=conns)
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{self.storage_files[0] if self.storage_files else self.path}: "
                           f"corrupt MCAP data ({exc})") from None

    def decode(self, conn: Connection, data: bytes) -> Any:
        """Deserialize one message of ``conn``; raise :class:`BagError` if that is impossible."""
        reason = self._undecodable.get(conn.msgtype)
        if reason is not None:
            raise BagError(f"{self.path}: topic {conn.topic} ({conn.msgtype}): {reason}")
        try:
            return self.ts.deserialize_cdr(data, conn.msgtype)
        except Exception as exc:
            raise BagError(f"{self.path}: topic {conn.topic}: cannot deserialize "
                           f"{conn.msgtype} message ({exc.__class__.__name__}: {exc})") from None

    def undecodable_reason(self, msgtype: str) -> str | None:
        """Why messages of ``msgtype`` cannot be decoded, or ``None`` if they can."""
        return self._undecodable.get(msgtype)
