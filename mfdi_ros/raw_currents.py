"""The diagnosis node's raw currents: ``StatorCurrents`` chunks reassembled into the full-signal
values of each manoeuvre, for the full-signal local stage (plain Python, no rclpy).

Chunks are reassembled by :class:`mfdi_core.bags.stream.ManoeuvreAssembler` (a manoeuvre whose
chunks stop for ``assembly_timeout_s`` is dropped); a completed manoeuvre is corrected by the
unit's healthy baseline (when there is one) and reduced to the values of the full-signal
observation (:func:`mfdi_core.bags.stream.local_values`). The newest :data:`MAX_RAW` are kept;
:meth:`RawCurrents.values_for` waits for those of a diagnosis' rows.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from mfdi_core.bags.stream import (
    DroppedManoeuvre,
    ManoeuvreAssembler,
    catalogue_total,
    chunk_from_message,
    local_values,
)
from mfdi_ros.diagnosis_jobs import SkipLogger

#: Completed raw manoeuvres kept for the full-signal local stage (newest last).
MAX_RAW = 16
#: How long a diagnosis waits for the raw currents of its manoeuvre to complete [s].
RAW_WAIT_S = 2.0
#: The assembler's time-out: a manoeuvre whose chunks stop this long is dropped [s].
ASSEMBLY_TIMEOUT_S = 2.0


class RawCurrents:
    """Full-signal values of the latest completed raw manoeuvres, by manoeuvre id."""

    def __init__(self, observation: Any, baseline: Any = None, log: SkipLogger | None = None,
                 assembly_timeout_s: float = ASSEMBLY_TIMEOUT_S, keep: int = MAX_RAW) -> None:
        self.observation, self.baseline, self.log, self.keep_n = observation, baseline, log, keep
        self._assembler = ManoeuvreAssembler(timeout_s=assembly_timeout_s,
                                             resolve_total=catalogue_total)
        #: manoeuvre id -> full-signal values, oldest first
        self.values: dict[int, np.ndarray] = {}
        self._cv = threading.Condition()

    def add_message(self, msg: Any) -> None:
        """One ``StatorCurrents`` message (a malformed chunk is logged at DEBUG and ignored:
        the compression node reports bad chunks)."""
        try:
            done = self._assembler.add(chunk_from_message(msg))
        except ValueError as exc:
            self._debug(f"raw chunk of manoeuvre {msg.manoeuvre_id} ignored: {exc}")
            return
        self.keep(done)

    def expire(self) -> None:
        """Drop the manoeuvres whose chunks stopped arriving (a timer calls it)."""
        self.keep(self._assembler.expire())

    def keep(self, results: list) -> None:
        """Keep the full-signal values of completed manoeuvres (the newest ``keep_n``)."""
        for r in results:
            if isinstance(r, DroppedManoeuvre):
                continue
            try:
                if self.baseline is not None:
                    r = self.baseline.correct(r)
                values = local_values(r, self.observation)
            except ValueError as exc:
                self._debug(f"raw manoeuvre {r.manoeuvre_id} not usable for the full-signal "
                            f"local stage: {exc}")
                continue
            with self._cv:
                self.values[int(r.manoeuvre_id)] = values
                while len(self.values) > self.keep_n:
                    self.values.pop(next(iter(self.values)))
                self._cv.notify_all()

    def values_for(self, rows: tuple[int, ...], timeout_s: float,
                   stop: threading.Event | None = None) -> np.ndarray | None:
        """The full-signal values of ``rows`` (one row each), waiting up to ``timeout_s`` for
        them to complete; None when some did not (or ``stop`` was set)."""
        deadline = time.monotonic() + timeout_s
        with self._cv:
            while not all(r in self.values for r in rows):
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                self._cv.wait(min(left, 0.1))
            return np.array([self.values[r] for r in rows])

    def _debug(self, text: str) -> None:
        if self.log is not None:
            self.log.debug(text)
