"""Many runs on the machine: rows cut into blocks of lanes, the blocks spread over the workers.

:func:`simulate_rows` simulates rows of fault vectors, each with its own switching realisation
and, if need be, its own parameter set, and returns them in order. Rows that share a parameter
set run ``LANES`` at a time in lock step (:func:`mfdi_core.ema.simulate_batch` on one worker:
one batched kernel call per group of lanes), and the groups go to the process pool of
:mod:`mfdi_core.parallel` — workers × lanes, so that every core runs full vectors of lanes.

The cut (:func:`run_blocks`): consecutive rows of one parameter set form a block of at most
``LANES`` rows. A batched call costs about two scalar runs whatever its number of rows (the
empty lanes repeat a run), and a group of fewer than ``MIN_BATCH_RUNS`` rows runs one by one
(``mfdi_core.ema.hf``); so when there are fewer blocks than workers, such a small block is cut
into single rows (two rows on two workers take one run's time, not two). Larger blocks are
never cut: two halves of a block of lanes cost as much each as the whole block.

Every row's result is that of ``simulate(K[j], fidelity, manoeuvre, params_j,
realisation=r_j, diagnostics=False)`` (each lane equals the scalar run within rounding), so the
cut and the worker count never change a result.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mfdi_core.ema import kernels_batch
from mfdi_core.ema.hf import MIN_BATCH_RUNS
from mfdi_core.ema.params import EMAParameters
from mfdi_core.ema.simulation import SimulationResult, simulate_batch
from mfdi_core.parallel import default_workers, map_ordered

#: Rows of one lock-step group (the batched kernel's vector width).
LANES = kernels_batch.LANES


def run_blocks(groups: Sequence[int], workers: int, lanes: int = LANES,
               min_batch: int = MIN_BATCH_RUNS) -> list[tuple[int, int]]:
    """``(start, stop)`` row ranges of the pool items for consecutive groups of rows that share
    a parameter set (``groups``: their sizes, in order).

    Each group is cut into blocks of ``lanes`` rows (the last one shorter); while there are
    fewer blocks than ``workers``, a block of 2 to ``min_batch`` − 1 rows (which would run one
    row after the other) is cut into single rows.
    """
    if workers < 1 or lanes < 1:
        raise ValueError(f"workers and lanes must be >= 1, got {workers}, {lanes}")
    blocks: list[tuple[int, int]] = []
    start = 0
    for size in groups:
        if size < 0:
            raise ValueError(f"a group size must be >= 0, got {size}")
        blocks += [(s, min(s + lanes, start + size)) for s in range(start, start + size, lanes)]
        start += size
    for i in range(len(blocks) - 1, -1, -1):
        a, b = blocks[i]
        if len(blocks) >= workers:
            break
        if 2 <= b - a < min_batch:
            blocks[i:i + 1] = [(j, j + 1) for j in range(a, b)]
    return blocks


def _simulate_block(item: tuple) -> list[SimulationResult]:
    """Worker: one block of rows sharing a parameter set, in lock step (top level: pickles)."""
    K, fidelity, manoeuvre, params, reals = item
    return simulate_batch(K, fidelity, manoeuvre, params=params, workers=1, realisations=reals)


def _parameter_groups(params: EMAParameters | Sequence[EMAParameters] | None, n: int
                      ) -> tuple[list[EMAParameters | None], list[int]]:
    """The parameter set of each run of consecutive equal rows, and the runs' lengths."""
    if params is None or isinstance(params, EMAParameters):
        return [params], [n]
    rows = list(params)
    if len(rows) != n:
        raise ValueError(f"params must be one parameter set or one per row: got {len(rows)} "
                         f"for {n} rows")
    sets: list[EMAParameters | None] = []
    sizes: list[int] = []
    for p in rows:
        if sets and (p is sets[-1] or p == sets[-1]):
            sizes[-1] += 1
        else:
            sets.append(p)
            sizes.append(1)
    return sets, sizes


def simulate_rows(K: Any, realisations: Any = 0, fidelity: str = "hf",
                  manoeuvre: str | Any = "default",
                  params: EMAParameters | Sequence[EMAParameters] | None = None,
                  workers: int | None = None) -> list[SimulationResult]:
    """Simulate every row of ``K`` (n, 7) with its realisation (one integer or n) and its
    parameter set (one, None = nominal, or n), ``LANES`` rows at a time, on ``workers``
    processes (default: all CPUs); results in row order, without the run-wide diagnostics.
    """
    KK = np.atleast_2d(np.asarray(K, dtype=np.float64))
    n = KK.shape[0]
    reals = np.broadcast_to(np.asarray(realisations, dtype=np.int64), (n,))
    sets, sizes = _parameter_groups(params, n)
    w = default_workers() if workers is None else int(workers)
    blocks = run_blocks(sizes, max(w, 1))
    owner = np.repeat(np.arange(len(sets)), sizes)
    items = [(KK[a:b], fidelity, manoeuvre, sets[owner[a]], reals[a:b].tolist())
             for a, b in blocks]
    return [res for block in map_ordered(_simulate_block, items, workers=w) for res in block]
