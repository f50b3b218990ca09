"""One executor abstraction for embarrassingly parallel work (databases, campaigns, batches).

``map_ordered(fn, items, workers=..., scheduler=...)`` returns ``[fn(item) for item in
items]`` in input order, computed

* in-process when ``workers == 1`` (also inside a pool child, so nested calls never fork);
* on a local process pool by default (``forkserver`` context: safe beside rclpy/Dask threads);
* on a Dask distributed cluster when a scheduler address is given (``scheduler=`` or the
  ``MFDI_SCHEDULER`` environment variable), e.g. ``tcp://10.0.0.5:8786``.

Results never depend on where or on how many workers a task runs: callers put per-task seeds
in ``items``, never per-worker state. ``on_result(index, result)`` is called in the caller's
process as each task finishes (any order), so long jobs can write results as they go and
resume after an interruption. A worker that dies loses only its running task, which is
retried: by Dask's own rescheduling (``retries``), and on the local pool by restarting the pool
for the unfinished tasks (up to ``retries`` times).

The local pool is started once per process and worker count and then reused (its start-up,
importing numpy/numba and loading the compiled models, costs about a second); it is shut down
at interpreter exit, or with :func:`shutdown_pool`.
"""
from __future__ import annotations

import atexit
import multiprocessing as mp
import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from mfdi_core.progress import Progress

T = TypeVar("T")
R = TypeVar("R")

SCHEDULER_ENV = "MFDI_SCHEDULER"
#: Seconds to wait for a Dask scheduler before giving up (fail fast, never hang).
CONNECT_TIMEOUT_S = 10.0


def default_workers() -> int:
    """Number of worker processes by default: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def resolve_scheduler(scheduler: str | None) -> str | None:
    """The scheduler address to use: the argument, else ``$MFDI_SCHEDULER``, else None."""
    value = scheduler if scheduler is not None else os.environ.get(SCHEDULER_ENV, "")
    value = value.strip()
    return value or None


def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Any:
    """Connect a Dask ``Client`` to ``scheduler``; a clear ``ConnectionError`` if unreachable."""
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - pinned in requirements.txt
        raise ConnectionError("Dask scale-out needs the 'distributed' package") from exc
    import dask

    try:
        with dask.config.set({"distributed.comm.timeouts.connect": f"{timeout_s}s"}):
            return Client(scheduler, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConnectionError(f"cannot reach the Dask scheduler at {scheduler!r} within "
                              f"{timeout_s:g} s ({type(exc).__name__}: {exc})") from exc


def map_ordered(fn: Callable[[T], R], items: Iterable[T], workers: int | None = None,
                chunksize: int = 1, *, scheduler: str | None = None,
                on_result: Callable[[int, R], None] | None = None,
                progress: str | None = None, retries: int = 2) -> list[R]:
    """Apply ``fn`` to every item in parallel and return the results in input order.

    ``chunksize`` is accepted for API compatibility; tasks are submitted one by one so that
    each finished result reaches ``on_result`` (and the progress report named ``progress``)
    at once. Exceptions raised by ``fn`` propagate (after the finished results were handed
    to ``on_result``).
    """
    del chunksize
    items = list(items)
    address = resolve_scheduler(scheduler)
    report = Progress(len(items), progress or "tasks", enabled=progress is not None)

    def finished(i: int, result: R) -> None:
        results[i] = result
        if on_result is not None:
            on_result(i, result)
        report.update()

    results: list[Any] = [None] * len(items)
    if address is not None:
        _map_dask(fn, items, address, finished, retries)
        return results
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if n == 1 or len(items) <= 1 or mp.parent_process() is not None:
        for i, item in enumerate(items):
            finished(i, fn(item))
        return results
    _map_local(fn, items, n, finished, retries)
    return results


_POOLS: dict[int, ProcessPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _pool(n: int) -> ProcessPoolExecutor:
    with _POOLS_LOCK:
        pool = _POOLS.get(n)
        if pool is None:
            pool = ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("forkserver"))
            _POOLS[n] = pool
        return pool


def shutdown_pool() -> None:
    """Stop the reusable local worker pools (they restart on the next parallel call)."""
    with _POOLS_LOCK:
        pools = list(_POOLS.values())
        _POOLS.clear()
    for pool in pools:
        pool.shutdown(wait=True, cancel_futures=True)


def _discard_pool(n: int) -> None:
    with _POOLS_LOCK:
        pool = _POOLS.pop(n, None)
    if pool is not None:
        pool.shutdown(wait=False, cancel_futures=True)


atexit.register(shutdown_pool)


def _map_local(fn: Callable, items: list, n: int, finished: Callable, retries: int) -> None:
    pending = dict(enumerate(items))
    attempts = 0
    while pending:
        try:
            pool = _pool(n)
            futures = {pool.submit(fn, item): i for i, item in pending.items()}
            try:
                while futures:
                    done, _ = wait(futures, return_when=FIRST_COMPLETED)
                    broken = None
                    for future in done:
                        i = futures.pop(future)
                        try:
                            result = future.result()
                        except BrokenProcessPool as exc:  # a worker died: retry its task
                            broken = exc
                            continue
                        del pending[i]
                        finished(i, result)
                    if broken is not None:
                        raise broken
            except BaseException:
                for future in futures:
                    future.cancel()
                raise
        except BrokenProcessPool:
            _discard_pool(n)
            attempts += 1
            if attempts > retries:
                raise RuntimeError(f"worker processes died {attempts} times; "
                                   f"{len(pending)} task(s) unfinished") from None


def _map_dask(fn: Callable, items: list, address: str, finished: Callable,
              retries: int) -> None:
    from distributed import as_completed

    client = connect(address, CONNECT_TIMEOUT_S)
    try:
        futures = [client.submit(fn, item, retries=retries, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures, loop=client.loop):
            finished(index[future.key], future.result())
    finally:
        client.close()
