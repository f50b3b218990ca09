"""One manoeuvre intake: ``StatorCurrents`` chunks in; complete manoeuvres with their values, or
rejections with their reasons, out (pure Python, no ROS).

Every consumer of recorded or live stator currents (the compression node, the diagnosis node's
full-signal local stage, ``mfdi diagnose --bag``, ``mfdi calibrate``, the demo's probe) does the
same steps, here once:

1. chunk → :class:`~mfdi_core.bags.stream.ManoeuvreAssembler` (ordering, duplicates,
   completion at ``total_samples`` or the catalogue length of the manoeuvre's profile); a
   malformed chunk is a ``"chunk"`` :class:`Rejection` and the manoeuvre goes on;
2. a manoeuvre whose chunks stop for longer than the one time-out ``timeout_s`` (or evicted
   beyond ``max_pending``) is a ``"dropped"`` rejection; at the end of a recording
   :meth:`ManoeuvreIntake.finish` gives the still incomplete ones as ``"incomplete"``;
3. a complete manoeuvre minus the unit's healthy baseline δ̂, ``y' = y − δ̂``
   (:class:`~mfdi_core.fdi.baseline.HealthyBaseline`, when given; a manoeuvre of another
   profile, rate or length is a ``"baseline"`` rejection);
4. the values of every observation the consumer names: an encoding map (anything with
   ``transform``) gives ``ŷ = y'(x̂)``, the map's informative samples of the equivalent current
   I; a full-signal observation (:class:`~mfdi_core.compression.channels.FullSignal`) every
   sample of its channels (:meth:`~mfdi_core.bags.stream.CompletedManoeuvre.signal_values`).
   An observation that refuses the manoeuvre rejects it, the step named after the observation;
   the observations are taken in the order given, the first refusal ends the manoeuvre.

Out comes a :class:`ReadyManoeuvre` (the corrected manoeuvre and one value vector per
observation) or a :class:`Rejection` (id, profile, step, reason), in arrival order.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mfdi_core.bags.stream import (
    Chunk,
    CompletedManoeuvre,
    DroppedManoeuvre,
    ManoeuvreAssembler,
    catalogue_total,
    chunk_from_message,
)

#: Steps a manoeuvre can be rejected at (besides the name of an observation that refuses it).
CHUNK, DROPPED, INCOMPLETE, BASELINE = "chunk", "dropped", "incomplete", "baseline"


@dataclass
class ReadyManoeuvre:
    """A complete manoeuvre (after the unit's baseline, if any) and its observations' values."""

    manoeuvre: CompletedManoeuvre
    values: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def manoeuvre_id(self) -> int:
        return int(self.manoeuvre.manoeuvre_id)


@dataclass
class Rejection:
    """A chunk or a manoeuvre the intake could not use, and why.

    ``step``: :data:`CHUNK` (one malformed or inconsistent chunk; ``first_sample`` says which;
    the manoeuvre itself may still complete), :data:`DROPPED` (time-out or eviction),
    :data:`INCOMPLETE` (still missing samples at :meth:`ManoeuvreIntake.finish`),
    :data:`BASELINE`, or the name of the observation that refused the manoeuvre. ``reason`` is
    the refusal's own text; consumers add their context.
    """

    manoeuvre_id: int
    manoeuvre: str
    step: str
    reason: str
    first_sample: int | None = None
    received_samples: int = 0
    total_samples: int = 0


def observe(observation: Any, man: CompletedManoeuvre) -> np.ndarray:
    """Values of ``man`` in ``observation`` (module doc, step 4); ``ValueError`` if refused."""
    if hasattr(observation, "transform"):  # an encoding map: its samples of I
        return np.asarray(observation.transform(np.asarray(man.equivalent_current),
                                                manoeuvre=man.manoeuvre,
                                                sample_rate_hz=man.sample_rate_hz),
                          dtype=np.float64)
    return man.signal_values(observation)


class ManoeuvreIntake:
    """Chunks in, :class:`ReadyManoeuvre` / :class:`Rejection` out (module doc).

    Parameters
    ----------
    observations:
        ``name -> observation`` whose values every complete manoeuvre gets (empty: the
        reassembled manoeuvre alone).
    baseline:
        The unit's :class:`~mfdi_core.fdi.baseline.HealthyBaseline` (``correct(man)``), or None.
    timeout_s:
        A manoeuvre with no new chunk for this long is dropped by :meth:`expire` (settable).
    max_pending:
        Manoeuvres assembled at once; the oldest is dropped beyond it.
    resolve_total:
        Length of a manoeuvre whose chunks carry ``total_samples == 0`` (default: the
        catalogue length of its profile, :func:`~mfdi_core.bags.stream.catalogue_total`).
    clock:
        Monotonic time (s) of :meth:`add` and :meth:`expire` without ``now``.
    """

    def __init__(self, observations: Mapping[str, Any] | None = None, *, baseline: Any = None,
                 timeout_s: float = 2.0, max_pending: int = 8,
                 resolve_total: Callable[[str, float], int | None] | None = catalogue_total,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.observations = dict(observations or {})
        self.baseline = baseline
        self.assembler = ManoeuvreAssembler(timeout_s, resolve_total=resolve_total,
                                            max_pending=max_pending, clock=clock)

    @property
    def timeout_s(self) -> float:
        """The time-out of an incomplete manoeuvre, s."""
        return self.assembler.timeout_s

    @timeout_s.setter
    def timeout_s(self, value: float) -> None:
        if not (float(value) > 0):
            raise ValueError(f"timeout_s must be > 0, got {value}")
        self.assembler.timeout_s = float(value)

    @property
    def stats(self) -> dict[str, int]:
        """The assembler's chunk and manoeuvre counts (chunks, duplicates, rejected, ...)."""
        return self.assembler.stats

    @property
    def pending_ids(self) -> list[int]:
        """Ids of the manoeuvres being assembled."""
        return self.assembler.pending_ids

    def add(self, chunk: Chunk, now: float | None = None) -> list[ReadyManoeuvre | Rejection]:
        """Take one chunk; return what it completed, dropped or why it was rejected."""
        try:
            done = self.assembler.add(chunk, now=now)
        except ValueError as exc:
            return [Rejection(int(chunk.manoeuvre_id), str(chunk.manoeuvre), CHUNK, str(exc),
                              first_sample=int(chunk.first_sample))]
        return [self._finish(item) for item in done]

    def add_message(self, msg: Any, now: float | None = None) -> list[ReadyManoeuvre | Rejection]:
        """:meth:`add` of a ``StatorCurrents`` message (rclpy or rosbags)."""
        return self.add(chunk_from_message(msg), now=now)

    def expire(self, now: float | None = None) -> list[Rejection]:
        """The manoeuvres with no chunk for longer than ``timeout_s``, as rejections."""
        return [self._dropped(item, DROPPED) for item in self.assembler.expire(now=now)]

    def finish(self) -> list[Rejection]:
        """End of the recording: every manoeuvre still incomplete, as an :data:`INCOMPLETE`
        rejection (``received_samples``/``total_samples`` say how far it got)."""
        return [self._dropped(item, INCOMPLETE)
                for item in self.assembler.drop_pending("incomplete at the end of the data")]

    # -- internals -------------------------------------------------------------------------
    @staticmethod
    def _dropped(item: DroppedManoeuvre, step: str) -> Rejection:
        return Rejection(item.manoeuvre_id, item.manoeuvre, step, item.reason,
                         received_samples=item.received_samples,
                         total_samples=item.total_samples)

    def _finish(self, item: CompletedManoeuvre | DroppedManoeuvre
                ) -> ReadyManoeuvre | Rejection:
        if isinstance(item, DroppedManoeuvre):
            return self._dropped(item, DROPPED)
        man = item
        if self.baseline is not None:
            try:
                man = self.baseline.correct(man)
            except ValueError as exc:
                return Rejection(man.manoeuvre_id, man.manoeuvre, BASELINE, str(exc),
                                 received_samples=man.n_samples, total_samples=man.n_samples)
        values: dict[str, np.ndarray] = {}
        for name, observation in self.observations.items():
            try:
                values[name] = observe(observation, man)
            except ValueError as exc:
                return Rejection(man.manoeuvre_id, man.manoeuvre, name, str(exc),
                                 received_samples=man.n_samples, total_samples=man.n_samples)
        return ReadyManoeuvre(man, values)
