"""The diagnosis node's raw currents: the full-signal values of each manoeuvre, by id, for the
full-signal local stage (plain Python, no rclpy).

``StatorCurrents`` chunks go through the one manoeuvre intake,
:class:`mfdi_core.bags.intake.ManoeuvreIntake` (reassembly, the unit's healthy baseline, the
values of the full-signal observation; a manoeuvre whose chunks stop for ``timeout_s`` is
dropped). The newest :data:`MAX_RAW` complete manoeuvres are kept, and
:meth:`RawCurrents.values_for` waits, at most the same ``timeout_s``, for those of a diagnosis'
rows: the compression node publishes a manoeuvre's ``CompressedSignal`` once it has its last
chunk, so its raw currents complete here within a chunk time-out or not at all.
"""
from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from mfdi_core.bags.intake import ManoeuvreIntake, ReadyManoeuvre, Rejection
from mfdi_core.bags.stream import CompletedManoeuvre, chunk_signal
from mfdi_ros.diagnosis_jobs import SkipLogger

#: Completed raw manoeuvres kept for the full-signal local stage (newest last).
MAX_RAW = 16
#: The intake's time-out [s]: a manoeuvre whose chunks stop this long is dropped, and a
#: diagnosis waits at most this long for the raw currents of its manoeuvre to complete.
RAW_TIMEOUT_S = 2.0
#: The name of the full-signal observation in the intake.
FULL = "full"


class RawCurrents:
    """Full-signal values of the latest complete raw manoeuvres, by manoeuvre id."""

    def __init__(self, observation: Any, baseline: Any = None, log: SkipLogger | None = None,
                 timeout_s: float = RAW_TIMEOUT_S, keep: int = MAX_RAW) -> None:
        self.intake = ManoeuvreIntake({FULL: observation}, baseline=baseline,
                                      timeout_s=timeout_s)
        self.log, self.keep_n = log, int(keep)
        #: manoeuvre id -> full-signal values, oldest first
        self.values: dict[int, np.ndarray] = {}
        self._cv = threading.Condition()

    def add_message(self, msg: Any) -> None:
        """One ``StatorCurrents`` message."""
        self._keep(self.intake.add_message(msg))

    def add_manoeuvre(self, man: CompletedManoeuvre) -> None:
        """A manoeuvre reassembled elsewhere (e.g. read from a recording), through the same
        intake as one chunk (baseline, full-signal values)."""
        self._keep(self.intake.add(chunk_signal(
            man, max(1, man.n_samples), manoeuvre_id=man.manoeuvre_id,
            sample_rate_hz=man.sample_rate_hz, manoeuvre=man.manoeuvre,
            start_ns=man.stamp_ns)[0]))

    def expire(self) -> None:
        """Drop the manoeuvres whose chunks stopped arriving (a timer calls it)."""
        self._keep(self.intake.expire())

    def _keep(self, results: list[ReadyManoeuvre | Rejection]) -> None:
        """Keep the values of complete manoeuvres (the newest ``keep_n``); a rejection is
        logged at DEBUG (the compression node reports bad chunks and drops)."""
        for r in results:
            if isinstance(r, Rejection):
                self._debug(f"raw manoeuvre {r.manoeuvre_id} not usable for the full-signal "
                            f"local stage ({r.step}): {r.reason}")
                continue
            with self._cv:
                self.values[r.manoeuvre_id] = r.values[FULL]
                while len(self.values) > self.keep_n:
                    self.values.pop(next(iter(self.values)))
                self._cv.notify_all()

    def values_for(self, rows: tuple[int, ...], stop: threading.Event | None = None
                   ) -> np.ndarray | None:
        """The full-signal values of ``rows`` (one row each), waiting up to the intake's
        ``timeout_s`` for them to complete; None when some did not (or ``stop`` was set)."""
        deadline = time.monotonic() + self.intake.timeout_s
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
