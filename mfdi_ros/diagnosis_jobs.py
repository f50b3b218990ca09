"""The diagnosis node's job queue and fusion window (plain Python, no rclpy: testable alone).

Load beyond the diagnosis rate (bags replayed faster than real time, a fast manoeuvre
schedule): manoeuvres that arrive while a diagnosis runs wait in a bounded FIFO queue of
``depth`` complete manoeuvres. When a manoeuvre arrives and the queue is full, the *oldest
waiting* one is skipped (newest first: the health state reported is always the most recent one
that could be diagnosed), never the one in progress. With ``fuse > 1`` a skipped manoeuvre is
not lost: each queued :class:`Job` carries the latest ``fuse`` accepted signals (the fusion
window), so the next diagnosis fuses the backlog of one health state; ``skipped_fused`` counts
the skipped manoeuvres that entered a later fused diagnosis.

Every skip is counted, logged at DEBUG, and summed up in a WARN line at most every
``skip_log_period_s``. The counters always satisfy ``received = rejected + diagnosed + failed +
skipped + queued + in_progress``, and each outcome is counted once, by :meth:`DiagnosisJobs.done`.
Memory stays flat: the queue, the window and the record of recently skipped ids are bounded.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

#: Bounds of ``depth`` and ``fuse`` (the queue and the window never hold more).
MAX_QUEUE_DEPTH = 64
MAX_FUSE = 64


class SkipLogger(Protocol):
    """Where skips are logged (an rclpy logger, a :class:`logging.Logger`)."""

    def debug(self, message: str) -> Any: ...

    def warning(self, message: str) -> Any: ...


@dataclass(frozen=True)
class Job:
    """One diagnosis to run: the newest manoeuvre and the values to diagnose (its own row, or
    the fused window as rows, oldest first), with the manoeuvre id of each row."""

    manoeuvre_id: int
    values: np.ndarray
    rows: tuple[int, ...]


class _Silent:
    def debug(self, message: str) -> None:
        pass

    def warning(self, message: str) -> None:
        pass


class DiagnosisJobs:
    """Bounded newest-first queue of diagnosis jobs with a fusion window and load counters.

    Thread-safe: the subscription thread calls :meth:`put` / :meth:`reject`, the worker
    :meth:`take` and :meth:`done`, the diagnostics timer :meth:`counters` / :meth:`log_skips`.
    ``depth``, ``fuse`` and ``skip_log_period_s`` may be changed at run time (``set_*``;
    :meth:`set_depth` applies a lower depth at once by skipping the oldest waiting ones).
    """

    def __init__(self, depth: int = 1, fuse: int = 1, skip_log_period_s: float = 10.0,
                 log: SkipLogger | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.depth, self.fuse = _bounded("depth", depth, MAX_QUEUE_DEPTH), \
            _bounded("fuse", fuse, MAX_FUSE)
        self.skip_log_period_s = float(skip_log_period_s)
        self.log = log or _Silent()
        self.clock = clock
        self._cv = threading.Condition()
        self._queue: deque[Job] = deque()
        self._window: deque[tuple[int, np.ndarray]] = deque(maxlen=MAX_FUSE)
        self._skipped_recent: deque[int] = deque(maxlen=MAX_FUSE)
        self.busy: int | None = None
        self.received = self.rejected = self.diagnosed = self.failed = 0
        self.skipped = self.skipped_fused = 0
        self.last_skipped_id: int | None = None
        #: clock time of the last skip (-inf-like before the first)
        self.last_skip_t = -1e18
        self._logged_t = -1e18
        self._unlogged = 0

    # -- input -----------------------------------------------------------------------------
    def reject(self) -> None:
        """Count a received input that was refused."""
        with self._cv:
            self.received += 1
            self.rejected += 1

    def put(self, manoeuvre_id: int, values: np.ndarray) -> Job:
        """Accept one manoeuvre's values: it enters the fusion window and its job the queue,
        skipping the oldest waiting jobs beyond ``depth``; the job."""
        mid = int(manoeuvre_id)
        with self._cv:
            self.received += 1
            self._window.append((mid, values))
            while len(self._window) > self.fuse:
                self._window.popleft()
            rows = tuple(i for i, _ in self._window)
            job_values = values if self.fuse == 1 else np.array([v for _, v in self._window])
            self._make_room(self.depth - 1, mid)
            job = Job(mid, job_values, rows)
            self._queue.append(job)
            self._cv.notify()
            return job

    def set_depth(self, depth: int) -> None:
        """A new queue depth; a lower one skips (and counts) the oldest waiting jobs now."""
        with self._cv:
            self.depth = _bounded("depth", depth, MAX_QUEUE_DEPTH)
            self._make_room(self.depth)

    def set_fuse(self, fuse: int) -> None:
        """A new fusion window length (from the next accepted manoeuvre on)."""
        with self._cv:
            self.fuse = _bounded("fuse", fuse, MAX_FUSE)

    def set_skip_log_period(self, period_s: float) -> None:
        """A new least time between two WARN lines about skips [s]."""
        with self._cv:
            self.skip_log_period_s = float(period_s)

    def drop_waiting(self) -> int:
        """Skip every waiting job (the node was deactivated); return how many."""
        with self._cv:
            n = len(self._queue)
            self._make_room(0)
            return n

    def _make_room(self, keep: int, arriving: int | None = None) -> None:
        """Skip the oldest waiting jobs until at most ``keep`` wait (lock held)."""
        while len(self._queue) > max(0, keep):
            old = self._queue.popleft().manoeuvre_id
            self.skipped += 1
            self.last_skipped_id = old
            self._skipped_recent.append(old)
            self.last_skip_t = self.clock()
            self._unlogged += 1
            why = (f"manoeuvre {arriving} arrived" if arriving is not None
                   else "queue_depth was lowered")
            self.log.debug(f"manoeuvre {old} skipped ({why}, queue full)")
        self._log_skips()

    def log_skips(self) -> None:
        """The WARN line of the skips not logged yet, at most every ``skip_log_period_s`` (the
        diagnostics timer calls it too, so that the last skips of a burst are logged)."""
        with self._cv:
            self._log_skips()

    def _log_skips(self) -> None:
        now = self.clock()
        if self._unlogged and now - self._logged_t >= self.skip_log_period_s:
            self.log.warning(
                f"{self._unlogged} manoeuvre(s) skipped since the last report, the last "
                f"{self.last_skipped_id} (queue full, queue_depth {self.depth}: the diagnosis "
                f"is slower than the manoeuvre rate); {self.skipped} skipped of "
                f"{self.received} received")
            self._logged_t, self._unlogged = now, 0

    # -- the worker ------------------------------------------------------------------------
    def take(self, stop: threading.Event, poll_s: float = 0.5) -> Job | None:
        """The oldest waiting job, now in progress, waiting for one; None once ``stop`` is set
        (:meth:`wake` makes a waiting worker see it at once)."""
        with self._cv:
            while not self._queue and not stop.is_set():
                self._cv.wait(poll_s)
            if stop.is_set():
                return None
            job = self._queue.popleft()
            self.busy = job.manoeuvre_id
            fused = [i for i in job.rows if i != job.manoeuvre_id and i in self._skipped_recent]
            for i in fused:
                self._skipped_recent.remove(i)
            self.skipped_fused += len(fused)
            return job

    def done(self, ok: bool, job: Job | None = None) -> None:
        """Count one diagnosis, ``ok`` (published) or failed: the job taken by :meth:`take`,
        or ``None`` for one run outside the queue."""
        with self._cv:
            if ok:
                self.diagnosed += 1
            else:
                self.failed += 1
            if job is not None:
                self.busy = None

    def wake(self) -> None:
        """Wake a worker waiting in :meth:`take` (to see its stop event)."""
        with self._cv:
            self._cv.notify_all()

    # -- snapshots -------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        """A consistent snapshot of the load counters (``received = rejected + diagnosed +
        failed + skipped + queued + in_progress``)."""
        with self._cv:
            return {"received": self.received, "rejected": self.rejected,
                    "diagnosed": self.diagnosed, "failed": self.failed,
                    "in_progress": int(self.busy is not None), "queued": len(self._queue),
                    "skipped": self.skipped, "skipped_fused": self.skipped_fused,
                    "last_skipped_id": self.last_skipped_id,
                    "queued_ids": [j.manoeuvre_id for j in self._queue],
                    "busy_id": self.busy}

    def window_ids(self) -> list[int]:
        """The manoeuvre ids of the fusion window, oldest first."""
        with self._cv:
            return [i for i, _ in self._window]


def _bounded(name: str, value: int, most: int) -> int:
    v = int(value)
    if not 1 <= v <= most:
        raise ValueError(f"{name} must be in [1, {most}], got {value}")
    return v
