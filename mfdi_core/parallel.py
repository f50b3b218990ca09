"""One executor abstraction for embarrassingly parallel work (databases, campaigns, batches).

``map_ordered(fn, items, workers=...)`` returns ``[fn(item) for item in items]`` in input order,
run in a local process pool by default. Results do not depend on the number of workers:
callers pass per-task seeds in ``items``, never per-worker state. ``workers=1`` runs in-process
(no pool), which is also what a pool child uses, so nested calls never fork again.
"""
from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    """Number of worker processes by default: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def _context() -> Any:
    # forkserver: safe when the parent has started threads (rclpy, Dask) and cheaper than spawn.
    return mp.get_context("forkserver")


def map_ordered(fn: Callable[[T], R], items: Iterable[T], workers: int | None = None,
                chunksize: int = 1) -> list[R]:
    """Apply ``fn`` to every item, in parallel on ``workers`` processes; keep input order."""
    items = list(items)
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if n == 1 or len(items) <= 1 or mp.parent_process() is not None:
        return [fn(item) for item in items]
    with ProcessPoolExecutor(max_workers=min(n, len(items)), mp_context=_context()) as pool:
        return list(pool.map(fn, items, chunksize=chunksize))
