"""Progress reporting for long work (fault databases, campaigns).

On a terminal: a single self-overwriting bar on stderr. Elsewhere (CI logs, files): plain
lines, at most one every ``interval_s`` seconds plus the final one, so logs stay short.
"""
from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Count finished tasks out of ``total`` and report them; ``enabled=False`` is silent."""

    def __init__(self, total: int, desc: str = "tasks", *, stream: TextIO | None = None,
                 interval_s: float = 10.0, enabled: bool = True, done: int = 0) -> None:
        self.total, self.desc, self.done = int(total), desc, int(done)
        self.stream = sys.stderr if stream is None else stream
        self.interval_s, self.enabled = interval_s, enabled and total > 0
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._t0 = time.monotonic()
        self._last = -float("inf")

    def update(self, n: int = 1) -> None:
        """Record ``n`` more finished tasks and report if due."""
        self.done += n
        if not self.enabled:
            return
        now = time.monotonic()
        final = self.done >= self.total
        if self._tty:
            width = 30
            filled = int(width * self.done / self.total)
            self.stream.write(f"\r{self.desc}: [{'#' * filled}{'.' * (width - filled)}] "
                              f"{self.done}/{self.total} {now - self._t0:6.1f}s")
            if final:
                self.stream.write("\n")
            self.stream.flush()
        elif final or now - self._last >= self.interval_s:
            self._last = now
            self.stream.write(f"{self.desc}: {self.done}/{self.total} done "
                              f"({now - self._t0:.1f} s)\n")
            self.stream.flush()
