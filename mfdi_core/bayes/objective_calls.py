"""Calling the objectives: one batch per level, optional time-out, every failure a value.

An objective maps an ``(n, d)`` array of points to ``n`` values, or to an :class:`EvalOutcome`
(values plus a per-row error). A failed evaluation — an exception, a time-out, a wrong number
of values, a non-numeric or non-finite value — is returned as NaN with its reason; only
:class:`FatalObjectiveError` propagates (retrying is pointless). Time-outs [A]: the call runs on
a one-thread executor; a call that overruns keeps its thread and later calls get a fresh one.
"""
from __future__ import annotations

import concurrent.futures as cf
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


class FatalObjectiveError(Exception):
    """Raised by an objective when retrying is pointless (e.g. model/map mismatch); not caught."""


@dataclass
class EvalOutcome:
    """What an objective may return instead of a bare array: values plus per-row errors."""

    values: np.ndarray
    errors: list[str | None]


class _CallTimeoutError(Exception):
    """The objective did not return within the time-out."""


class ObjectiveCalls:
    """The objectives of one run, low → high fidelity, called with an optional time-out."""

    def __init__(self, objectives: Sequence[Callable[[np.ndarray], Any]],
                 timeout_s: float | None = None) -> None:
        self.objectives = list(objectives)
        self.timeout_s = timeout_s
        self._executor: cf.ThreadPoolExecutor | None = None

    def __call__(self, level: int, x: np.ndarray) -> tuple[np.ndarray, list[str | None], float]:
        """Evaluate level ``level`` at the rows of ``x``: (values, errors, wall time in s)."""
        n = x.shape[0]
        t = time.perf_counter()
        try:
            out = self._invoke(self.objectives[level], x)
        except FatalObjectiveError:
            raise
        except _CallTimeoutError:
            return np.full(n, np.nan), [f"timeout after {self.timeout_s:g} s"] * n, \
                time.perf_counter() - t
        except Exception as exc:  # noqa: BLE001 - any model failure is a failed evaluation
            dt = time.perf_counter() - t
            return np.full(n, np.nan), [f"{type(exc).__name__}: {exc}"] * n, dt
        dt = time.perf_counter() - t
        vals, errs = _checked(out, n)
        return vals, errs, dt

    def _invoke(self, fn: Callable[[np.ndarray], Any], x: np.ndarray) -> Any:
        if self.timeout_s is None:
            return fn(x)
        if self._executor is None:
            self._executor = cf.ThreadPoolExecutor(max_workers=1)
        fut = self._executor.submit(fn, x)
        try:
            return fut.result(timeout=self.timeout_s)
        except cf.TimeoutError:
            # the stuck call keeps its thread; later calls use a fresh one
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None
            raise _CallTimeoutError from None

    def close(self) -> None:
        """Release the time-out thread (a stuck call is abandoned, not waited for)."""
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)


def _checked(out: Any, n: int) -> tuple[np.ndarray, list[str | None]]:
    """Values and per-row errors of an objective's return value for ``n`` points."""
    if isinstance(out, EvalOutcome):
        vals, errs = np.asarray(out.values, float).ravel(), list(out.errors)
    else:
        try:
            vals = np.asarray(out, float).ravel()
        except (TypeError, ValueError):
            return np.full(n, np.nan), ["objective returned a non-numeric result"] * n
        errs = [None] * len(vals)
    if vals.shape != (n,) or len(errs) != n:
        return np.full(n, np.nan), [f"objective returned {vals.size} values for {n} points"] * n
    errs = [e if e is not None else (None if np.isfinite(v) else "non-finite value")
            for v, e in zip(vals, errs, strict=True)]
    return np.where([e is None for e in errs], vals, np.nan), errs
