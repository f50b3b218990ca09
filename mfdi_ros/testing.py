"""Helpers for tests and tools that drive mfdi nodes: spinning until a condition, collecting
messages, and a tiny stand-in encoding map for plumbing tests that are not about accuracy.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def spin_until(executor: Any, cond: Callable[[], bool], timeout_s: float = 10.0,
               step_s: float = 0.02) -> bool:
    """Spin ``executor`` until ``cond()`` is true or ``timeout_s`` passes; return ``cond()``."""
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=step_s)
    return bool(cond())


def wait_until(cond: Callable[[], bool], timeout_s: float = 10.0, step_s: float = 0.02) -> bool:
    """Poll ``cond()`` (e.g. while an executor spins in another thread)."""
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(step_s)
    return bool(cond())


class Collector:
    """Subscription callback that keeps every message (``.msgs``) in arrival order."""

    def __init__(self) -> None:
        self.msgs: list[Any] = []

    def __call__(self, msg: Any) -> None:
        self.msgs.append(msg)


def statuses(diag_msgs: list[Any]) -> dict[str, Any]:
    """Latest ``DiagnosticStatus`` per name over a list of ``DiagnosticArray`` messages."""
    out: dict[str, Any] = {}
    for arr in diag_msgs:
        for st in arr.status:
            out[st.name] = st
    return out


class StandInMap:
    """Duck-typed ``EncodingMap`` for plumbing tests: x̂ = evenly spaced samples of I.

    It enforces the same contract as the real map (manoeuvre key, sample rate, length, finite
    values → ``ValueError``) but has no DMD-SOM behind it.
    """

    def __init__(self, manoeuvre: str = "default@1", sample_rate_hz: float = 2000.0,
                 n_samples: int = 1200, n_points: int = 24, map_id: str = "standin-map") -> None:
        self.manoeuvre, self.sample_rate_hz, self.n_samples = manoeuvre, sample_rate_hz, n_samples
        self.map_id = map_id
        self.sample_indices = np.linspace(0, n_samples - 1, n_points).round().astype(np.int64)

    def transform(self, signal: Any, *, manoeuvre: Any = None,
                  sample_rate_hz: float | None = None) -> np.ndarray:
        key = getattr(manoeuvre, "key", manoeuvre)
        if key is not None and key != self.manoeuvre:
            raise ValueError(f"signal is from manoeuvre {key!r}, map built for {self.manoeuvre!r}")
        if sample_rate_hz is not None and float(sample_rate_hz) != self.sample_rate_hz:
            raise ValueError(f"signal sampled at {sample_rate_hz:g} Hz, map built for "
                             f"{self.sample_rate_hz:g} Hz")
        a = np.asarray(signal, dtype=np.float64)
        if a.shape != (self.n_samples,):
            raise ValueError(f"signal has shape {a.shape}, map expects ({self.n_samples},)")
        if not np.all(np.isfinite(a)):
            raise ValueError("signal contains NaN/inf")
        return a[self.sample_indices]


def activated(node: Any) -> Any:
    """A managed node brought to ``active`` in-process (:meth:`ManagedNode.bring_up`);
    ``RuntimeError`` with the node's reason when its configure or activate fails."""
    node.bring_up()
    return node
