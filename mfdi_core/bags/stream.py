"""Chunked streaming of one diagnostic manoeuvre, and its reassembly (pure Python, no ROS).

The actuator (simulator, bench, bag) sends a manoeuvre as a sequence of chunks, each mirroring
one ``mfdi_msgs/StatorCurrents`` message (:func:`chunk_from_message` converts a message, from
rclpy or rosbags alike). :func:`chunk_signal` cuts a simulation (or plain arrays) into
:class:`Chunk` objects; :class:`ManoeuvreAssembler` puts them back together,
ordering by ``first_sample``, ignoring exact duplicates, tolerating out-of-order arrival, and
rejecting malformed chunks with a :class:`ValueError` that says why, without losing any other
manoeuvre. A manoeuvre whose chunks stop arriving is dropped after ``timeout_s`` and reported as
a :class:`DroppedManoeuvre` with the reason.

Completion: a manoeuvre is complete once its samples ``0 .. total_samples-1`` are all covered.
If a chunk carries ``total_samples == 0`` (unknown: producers of the published contract, which
has no ``total_samples``), the assembler asks ``resolve_total`` (:func:`catalogue_total`: the
length of the chunk's manoeuvre profile at the chunk's sample rate) and, failing that,
completes a gap-free manoeuvre when a chunk of a newer manoeuvre arrives. Chunks without a
manoeuvre key get one from :func:`with_profile` (the bag's profile, ``--manoeuvre`` or the
default manoeuvre) before they reach the assembler.
"""
from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

#: Array fields of a chunk, in message order.
ARRAY_FIELDS: tuple[str, ...] = ("phase_a", "phase_b", "phase_c", "equivalent_current",
                                 "position_command", "position")


@dataclass
class Chunk:
    """One chunk of samples; the fields mirror ``mfdi_msgs/msg/StatorCurrents``."""

    manoeuvre_id: int
    first_sample: int
    sample_rate_hz: float
    manoeuvre: str
    total_samples: int
    phase_a: np.ndarray
    phase_b: np.ndarray
    phase_c: np.ndarray
    equivalent_current: np.ndarray
    position_command: np.ndarray
    position: np.ndarray
    stamp_ns: int = 0

    def __len__(self) -> int:
        return int(np.asarray(self.phase_a).shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The six sample arrays by field name."""
        return {name: getattr(self, name) for name in ARRAY_FIELDS}


def chunk_from_message(msg: Any) -> Chunk:
    """A :class:`Chunk` from a ``StatorCurrents`` message object (arrays as float64).

    Duck-typed: an rclpy ``mfdi_msgs.msg.StatorCurrents`` and a message decoded by rosbags
    both work (``header.stamp.sec/nanosec``, the scalar fields and the six array fields of
    :data:`ARRAY_FIELDS`). Messages of the original interface, without the mfdi additions
    ``manoeuvre`` and ``total_samples``, get ``""`` and ``0`` (unknown) for them.
    """
    stamp = msg.header.stamp
    arrays = {name: np.asarray(getattr(msg, name), dtype=np.float64) for name in ARRAY_FIELDS}
    return Chunk(manoeuvre_id=int(msg.manoeuvre_id), first_sample=int(msg.first_sample),
                 sample_rate_hz=float(msg.sample_rate_hz),
                 manoeuvre=str(getattr(msg, "manoeuvre", "")),
                 total_samples=int(getattr(msg, "total_samples", 0)),
                 stamp_ns=int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), **arrays)


@dataclass
class CompletedManoeuvre:
    """A reassembled manoeuvre: every sample ``0 .. n_samples-1`` present, in order."""

    manoeuvre_id: int
    manoeuvre: str
    sample_rate_hz: float
    phase_currents: np.ndarray          # (n, 3): phases A, B, C
    equivalent_current: np.ndarray      # (n,): the monitored signal I
    position_command: np.ndarray
    position: np.ndarray
    stamp_ns: int                       # stamp of sample 0
    n_chunks: int = 0
    duplicates: int = 0

    @property
    def n_samples(self) -> int:
        return int(self.equivalent_current.shape[0])

    def signal_values(self, observation: Any) -> np.ndarray:
        """The manoeuvre in a full-signal observation: every sample of each of its channels.

        ``observation`` is a :class:`~mfdi_core.compression.channels.FullSignal` (``channels``
        among ``current``, ``phase_a``, ``phase_b``, ``phase_c``; ``n_samples``); the values
        are the channels' samples concatenated in its channel order. Raises ``ValueError`` when
        the recording does not have the observation's sample count.
        """
        columns = {"current": self.equivalent_current, "phase_a": self.phase_currents[:, 0],
                   "phase_b": self.phase_currents[:, 1], "phase_c": self.phase_currents[:, 2]}
        if self.n_samples != observation.n_samples:
            raise ValueError(f"the local stage needs {observation.n_samples} samples at the "
                             f"model's rate, the manoeuvre has {self.n_samples} at "
                             f"{self.sample_rate_hz:g} Hz (use --local map)")
        return np.concatenate([np.asarray(columns[c], float) for c in observation.channels])


@dataclass
class DroppedManoeuvre:
    """A manoeuvre given up on (missing chunks past the timeout, or evicted), with the reason."""

    manoeuvre_id: int
    manoeuvre: str
    reason: str
    received_samples: int = 0
    total_samples: int = 0


def _get(src: Any, name: str, default: Any = None) -> Any:
    if isinstance(src, Mapping):
        return src.get(name, default)
    return getattr(src, name, default)


def chunk_signal(sim_result_or_arrays: Any, chunk_size: int = 50, *, manoeuvre_id: int = 1,
                 sample_rate_hz: float | None = None, manoeuvre: str | None = None,
                 start_ns: int = 0) -> list[Chunk]:
    """Cut one manoeuvre into chunks of ``chunk_size`` samples (the last one may be shorter).

    ``sim_result_or_arrays`` is an ``mfdi_core.ema`` ``SimulationResult`` or any object or
    mapping with ``current`` (or ``equivalent_current``), ``phase_currents`` (n, 3) (or
    ``phase_a``/``phase_b``/``phase_c``; absent or ``None`` gives zeros, as for an LF
    simulation, which has no phase currents), ``position_command``, ``position``, optionally
    ``t`` and ``manoeuvre``. The sample rate is ``sample_rate_hz`` if given, else derived from
    ``t``. Chunk stamps are ``start_ns`` plus the time of their first sample.
    """
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    src = sim_result_or_arrays
    current = _get(src, "current")
    if current is None:
        current = _get(src, "equivalent_current")
    if current is None:
        raise ValueError("no 'current' / 'equivalent_current' array in the signal")
    current = np.asarray(current, dtype=np.float64).ravel()
    n = current.shape[0]
    phases = _get(src, "phase_currents")
    if phases is not None:
        phases = np.asarray(phases, dtype=np.float64)
        if phases.shape != (n, 3):
            raise ValueError(f"phase_currents must be ({n}, 3), got {phases.shape}")
    else:
        cols = [_get(src, f"phase_{p}") for p in "abc"]
        if all(c is None for c in cols):
            # e.g. an LF simulation, which has no phase currents: send zeros
            phases = np.zeros((n, 3))
        elif any(c is None for c in cols):
            raise ValueError("phase currents incomplete (need phase_a, phase_b and phase_c)")
        else:
            phases = np.column_stack([np.asarray(c, dtype=np.float64).ravel() for c in cols])
    pos_cmd = np.asarray(_get(src, "position_command"), dtype=np.float64).ravel()
    pos = np.asarray(_get(src, "position"), dtype=np.float64).ravel()
    for name, arr in (("phase_currents", phases), ("position_command", pos_cmd),
                      ("position", pos)):
        if arr.shape[0] != n:
            raise ValueError(f"{name} has {arr.shape[0]} samples, current has {n}")
    if sample_rate_hz is None:
        t = _get(src, "t")
        if t is None or len(t) < 2:
            raise ValueError("sample_rate_hz not given and no time vector 't' to derive it")
        t = np.asarray(t, dtype=np.float64)
        # rounded, so that float noise in t does not make equal rates compare unequal
        sample_rate_hz = round(float(1.0 / np.median(np.diff(t))), 6)
    rate = float(sample_rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"sample_rate_hz must be finite and > 0, got {sample_rate_hz}")
    key = manoeuvre if manoeuvre is not None else (_get(src, "manoeuvre") or "")
    key = getattr(key, "key", key)  # a Manoeuvre object or its key
    chunks: list[Chunk] = []
    for first in range(0, n, int(chunk_size)):
        sl = slice(first, min(first + int(chunk_size), n))
        chunks.append(Chunk(
            manoeuvre_id=int(manoeuvre_id), first_sample=first, sample_rate_hz=rate,
            manoeuvre=str(key), total_samples=n,
            phase_a=phases[sl, 0].copy(), phase_b=phases[sl, 1].copy(),
            phase_c=phases[sl, 2].copy(), equivalent_current=current[sl].copy(),
            position_command=pos_cmd[sl].copy(), position=pos[sl].copy(),
            stamp_ns=int(start_ns) + int(round(first * 1e9 / rate))))
    return chunks


def validate_chunk(chunk: Chunk) -> None:
    """Raise ``ValueError`` saying why, if ``chunk`` is malformed on its own."""
    if int(chunk.manoeuvre_id) <= 0:
        raise ValueError("manoeuvre_id 0 means 'no manoeuvre'; chunk not assembled")
    rate = float(chunk.sample_rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"sample_rate_hz must be finite and > 0, got {chunk.sample_rate_hz}")
    lengths = {name: int(np.asarray(arr).shape[0]) for name, arr in chunk.arrays().items()}
    if len(set(lengths.values())) != 1:
        raise ValueError("unequal array lengths: "
                         + ", ".join(f"{k}={v}" for k, v in lengths.items()))
    n = next(iter(lengths.values()))
    if n == 0:
        raise ValueError("empty chunk (no samples)")
    for name, arr in chunk.arrays().items():
        a = np.asarray(arr, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            bad = int(np.count_nonzero(~np.isfinite(a)))
            raise ValueError(f"non-finite values (NaN/inf) in {name}: {bad} of {n}")
    total = int(chunk.total_samples)
    if total and int(chunk.first_sample) + n > total:
        raise ValueError(f"samples {chunk.first_sample}..{int(chunk.first_sample) + n - 1} "
                         f"beyond total_samples={total}")


@dataclass
class _Pending:
    manoeuvre_id: int
    manoeuvre: str
    sample_rate_hz: float
    total_samples: int
    last_update: float
    chunks: dict[int, Chunk] = field(default_factory=dict)
    duplicates: int = 0

    def received(self) -> int:
        return _covered(self.chunks)


def catalogue_total(key: str, sample_rate_hz: float) -> int | None:
    """Samples of catalogue manoeuvre ``key`` at ``sample_rate_hz``: its duration × the rate.

    The standard ``resolve_total`` of :class:`ManoeuvreAssembler`, for chunks with
    ``total_samples == 0``. ``None`` when duration × rate is not a whole number of samples (no
    length to complete at); an unknown key (or ``""``) raises ``ValueError``.
    """
    from mfdi_core.ema.manoeuvre import get_manoeuvre

    man = get_manoeuvre(key)
    rate = float(sample_rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        return None
    n = man.duration_s * rate
    if n < 1 or abs(n - round(n)) > 1e-6 * n:
        return None
    return int(round(n))


def with_profile(chunk: Chunk, key: str, *, fill_total: bool = False) -> Chunk:
    """``chunk`` with manoeuvre key ``key`` where the producer gave none (``""``).

    Producers of the published contract (no ``manoeuvre``, no ``total_samples`` field) give
    chunks with ``manoeuvre == ""`` and ``total_samples == 0``. A chunk that names its
    manoeuvre keeps it. With ``fill_total``, an unknown ``total_samples`` becomes
    :func:`catalogue_total` of the (filled) key at the chunk's rate (left 0 when that cannot be
    resolved), as a message of the current type must carry it. Returns a new chunk (arrays
    shared) or ``chunk`` itself when nothing changes.
    """
    changes: dict[str, Any] = {}
    name = str(chunk.manoeuvre) or str(key)
    if name != chunk.manoeuvre:
        changes["manoeuvre"] = name
    if fill_total and int(chunk.total_samples) == 0 and name:
        try:
            total = catalogue_total(name, float(chunk.sample_rate_hz))
        except (KeyError, ValueError):
            total = None
        if total:
            changes["total_samples"] = int(total)
    return replace(chunk, **changes) if changes else chunk


def _covered(chunks: Mapping[int, Chunk]) -> int:
    """Number of distinct samples covered by the chunks."""
    total, end = 0, 0
    for first in sorted(chunks):
        stop = first + len(chunks[first])
        if stop > end:
            total += stop - max(first, end)
            end = stop
    return total


def _contiguous_end(chunks: Mapping[int, Chunk]) -> int:
    """End of the gap-free run of samples starting at 0 (0 if sample 0 is missing)."""
    end = 0
    for first in sorted(chunks):
        if first > end:
            break
        end = max(end, first + len(chunks[first]))
    return end


class ManoeuvreAssembler:
    """Reassemble manoeuvres from chunks; see the module docstring for the rules.

    Parameters
    ----------
    timeout_s:
        A manoeuvre with no new chunk for this long is dropped by :meth:`expire`.
    resolve_total:
        ``(manoeuvre_key, sample_rate_hz) -> n_samples | None`` for chunks with
        ``total_samples == 0``.
    max_pending:
        At most this many manoeuvres are assembled at once; the oldest is dropped beyond it.
    clock:
        Monotonic time source (seconds) used when ``add``/``expire`` get no ``now``.
    """

    def __init__(self, timeout_s: float = 2.0, *,
                 resolve_total: Callable[[str, float], int | None] | None = None,
                 max_pending: int = 8, max_finished: int = 1024,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.resolve_total = resolve_total
        self.max_pending = int(max_pending)
        self.max_finished = int(max_finished)
        self.clock = clock
        self._pending: OrderedDict[int, _Pending] = OrderedDict()
        self._finished: OrderedDict[int, None] = OrderedDict()  # completed or dropped ids
        self.stats = {"chunks": 0, "duplicates": 0, "rejected": 0, "completed": 0,
                      "dropped": 0, "late": 0}

    @property
    def pending_ids(self) -> list[int]:
        """Ids of the manoeuvres being assembled."""
        return list(self._pending)

    def _finish(self, mid: int) -> None:
        self._pending.pop(mid, None)
        self._finished[mid] = None
        while len(self._finished) > self.max_finished:
            self._finished.popitem(last=False)

    def _total_for(self, chunk: Chunk) -> int:
        total = int(chunk.total_samples)
        if total == 0 and self.resolve_total is not None:
            try:
                total = int(self.resolve_total(chunk.manoeuvre, float(chunk.sample_rate_hz)) or 0)
            except (KeyError, ValueError):
                total = 0
        return total

    def add(self, chunk: Chunk, now: float | None = None
            ) -> list[CompletedManoeuvre | DroppedManoeuvre]:
        """Add one chunk; return the manoeuvres this completed (or dropped, when evicted).

        Raises ``ValueError`` (with the reason) for a malformed chunk or one inconsistent with
        the chunks already received for its manoeuvre; the assembler state is unchanged then.
        """
        now = self.clock() if now is None else float(now)
        try:
            validate_chunk(chunk)
        except ValueError:
            self.stats["rejected"] += 1
            raise
        mid = int(chunk.manoeuvre_id)
        self.stats["chunks"] += 1
        if mid in self._finished:
            self.stats["late"] += 1
            return []
        out: list[CompletedManoeuvre | DroppedManoeuvre] = []
        pend = self._pending.get(mid)
        if pend is None:
            pend = _Pending(mid, str(chunk.manoeuvre), float(chunk.sample_rate_hz),
                            self._total_for(chunk), now)
        else:
            self._check_consistent(pend, chunk)
        first = int(chunk.first_sample)
        known = pend.chunks.get(first)
        if known is not None and len(known) == len(chunk):
            if not self._same(known, chunk, 0, 0, len(chunk)):
                self.stats["rejected"] += 1
                raise ValueError(f"duplicate chunk at first_sample={first} of manoeuvre {mid} "
                                 "carries different samples")
            pend.duplicates += 1
            self.stats["duplicates"] += 1
            pend.last_update = now
            return out
        self._check_overlaps(pend, chunk)
        # accepted: from here on the state changes
        if mid not in self._pending:
            # a new manoeuvre: unknown-length older ones that are gap-free are now complete
            for other in list(self._pending.values()):
                if other.total_samples == 0 and other.manoeuvre_id < mid:
                    end = _contiguous_end(other.chunks)
                    if end > 0 and end == other.received():
                        out.append(self._complete(other, end))
            self._pending[mid] = pend
            while len(self._pending) > self.max_pending:
                old = next(iter(self._pending.values()))
                out.append(self._drop(old, f"evicted: more than {self.max_pending} "
                                           "manoeuvres pending"))
        if known is None or len(chunk) > len(known):
            pend.chunks[first] = chunk  # a longer chunk at the same start supersedes
        else:
            pend.duplicates += 1  # a shorter re-send of samples already held
            self.stats["duplicates"] += 1
        pend.last_update = now
        if pend.total_samples and _contiguous_end(pend.chunks) >= pend.total_samples:
            out.append(self._complete(pend, pend.total_samples))
        return out

    def expire(self, now: float | None = None) -> list[DroppedManoeuvre]:
        """Drop the manoeuvres with no new chunk for longer than ``timeout_s``."""
        now = self.clock() if now is None else float(now)
        out: list[DroppedManoeuvre] = []
        for pend in list(self._pending.values()):
            idle = now - pend.last_update
            if idle > self.timeout_s:
                total = pend.total_samples
                missing = (f"{total - pend.received()} of {total} samples missing" if total
                           else f"total unknown, {pend.received()} samples received")
                out.append(self._drop(pend, f"timeout: no chunk for {idle:.2f} s "
                                            f"(> {self.timeout_s:g} s); {missing}"))
        return out

    def drop_pending(self, reason: str) -> list[DroppedManoeuvre]:
        """Drop every manoeuvre still being assembled (the end of a recording), with ``reason``."""
        return [self._drop(pend, reason) for pend in list(self._pending.values())]

    # -- internals -------------------------------------------------------------------------
    @staticmethod
    def _check_consistent(pend: _Pending, chunk: Chunk) -> None:
        mid = pend.manoeuvre_id
        if str(chunk.manoeuvre) != pend.manoeuvre:
            raise ValueError(f"chunk of manoeuvre {mid} says manoeuvre '{chunk.manoeuvre}', "
                             f"earlier chunks said '{pend.manoeuvre}'")
        if float(chunk.sample_rate_hz) != pend.sample_rate_hz:
            raise ValueError(f"chunk of manoeuvre {mid} has sample_rate_hz "
                             f"{chunk.sample_rate_hz}, earlier chunks {pend.sample_rate_hz}")
        total = int(chunk.total_samples)
        if total and pend.total_samples and total != pend.total_samples:
            raise ValueError(f"chunk of manoeuvre {mid} has total_samples {total}, "
                             f"earlier chunks {pend.total_samples}")

    @staticmethod
    def _same(a: Chunk, b: Chunk, ia: int, ib: int, n: int) -> bool:
        for name in ARRAY_FIELDS:
            xa = np.asarray(getattr(a, name), dtype=np.float64)[ia:ia + n]
            xb = np.asarray(getattr(b, name), dtype=np.float64)[ib:ib + n]
            if not np.array_equal(xa, xb):
                return False
        return True

    def _check_overlaps(self, pend: _Pending, chunk: Chunk) -> None:
        first, stop = int(chunk.first_sample), int(chunk.first_sample) + len(chunk)
        for ofirst, other in pend.chunks.items():
            ostop = ofirst + len(other)
            lo, hi = max(first, ofirst), min(stop, ostop)
            if lo < hi and not self._same(chunk, other, lo - first, lo - ofirst, hi - lo):
                self.stats["rejected"] += 1
                raise ValueError(f"chunk at first_sample={first} of manoeuvre "
                                 f"{pend.manoeuvre_id} overlaps samples {lo}..{hi - 1} with "
                                 "different values")

    def _complete(self, pend: _Pending, n: int) -> CompletedManoeuvre:
        cols = {name: np.empty(n, dtype=np.float64) for name in ARRAY_FIELDS}
        for first in sorted(pend.chunks):
            c = pend.chunks[first]
            stop = min(first + len(c), n)
            if stop <= first:
                continue
            for name in ARRAY_FIELDS:
                cols[name][first:stop] = np.asarray(getattr(c, name),
                                                    dtype=np.float64)[:stop - first]
        c0 = pend.chunks[0]
        self._finish(pend.manoeuvre_id)
        self.stats["completed"] += 1
        return CompletedManoeuvre(
            manoeuvre_id=pend.manoeuvre_id, manoeuvre=pend.manoeuvre,
            sample_rate_hz=pend.sample_rate_hz,
            phase_currents=np.column_stack([cols["phase_a"], cols["phase_b"], cols["phase_c"]]),
            equivalent_current=cols["equivalent_current"],
            position_command=cols["position_command"], position=cols["position"],
            stamp_ns=int(c0.stamp_ns), n_chunks=len(pend.chunks), duplicates=pend.duplicates)

    def _drop(self, pend: _Pending, reason: str) -> DroppedManoeuvre:
        self._finish(pend.manoeuvre_id)
        self.stats["dropped"] += 1
        return DroppedManoeuvre(manoeuvre_id=pend.manoeuvre_id, manoeuvre=pend.manoeuvre,
                                reason=reason, received_samples=pend.received(),
                                total_samples=pend.total_samples)


def local_values(man: CompletedManoeuvre, observation: Any) -> np.ndarray:
    """:meth:`CompletedManoeuvre.signal_values` of ``man`` (its full-signal values)."""
    return man.signal_values(observation)
