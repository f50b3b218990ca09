"""The executor abstraction: local pool and Dask give the serial results; failures are handled."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from mfdi_core import parallel
from mfdi_core.parallel import map_ordered


def _seeded_draw(seed: int) -> float:
    return float(np.random.default_rng(seed).normal())


def _die_once(arg: tuple[str, int]) -> int:
    """Kill the worker process the first time item 3 runs (marker file), else square."""
    marker, i = arg
    if i == 3 and not os.path.exists(marker):
        Path(marker).touch()
        os._exit(17)
    return i * i


def _fail(i: int) -> int:
    if i == 2:
        raise ValueError("bad item 2")
    return i


def test_local_pool_equals_serial_in_order_and_reports_each_result():
    seen = []
    serial = map_ordered(_seeded_draw, range(12), workers=1)
    pooled = map_ordered(_seeded_draw, range(12), workers=2,
                         on_result=lambda i, r: seen.append((i, r)))
    assert pooled == serial
    assert sorted(seen) == list(enumerate(serial))


def test_dead_local_worker_loses_no_finished_result_and_its_task_is_retried(tmp_path):
    marker = str(tmp_path / "died")
    got = {}
    out = map_ordered(_die_once, [(marker, i) for i in range(8)], workers=2,
                      on_result=lambda i, r: got.setdefault(i, r))
    assert out == [i * i for i in range(8)]
    assert os.path.exists(marker)  # the worker really died once
    assert got == {i: i * i for i in range(8)}


def test_task_exception_propagates_after_finished_results(tmp_path):
    with pytest.raises(ValueError, match="bad item 2"):
        map_ordered(_fail, range(4), workers=1)


def test_bad_worker_count_is_rejected():
    with pytest.raises(ValueError, match="workers must be >= 1"):
        map_ordered(_seeded_draw, range(3), workers=0)


def test_dask_cluster_gives_the_local_results(dask_cluster, monkeypatch):
    local = map_ordered(_seeded_draw, range(10), workers=2)
    assert map_ordered(_seeded_draw, range(10), scheduler=dask_cluster.scheduler_address) == local
    monkeypatch.setenv("MFDI_SCHEDULER", dask_cluster.scheduler_address)
    assert map_ordered(_seeded_draw, range(10)) == local


def test_dask_worker_death_is_rescheduled(dask_cluster, tmp_path):
    marker = str(tmp_path / "died")
    out = map_ordered(_die_once, [(marker, i) for i in range(6)],
                      scheduler=dask_cluster.scheduler_address)
    assert out == [i * i for i in range(6)]
    assert os.path.exists(marker)


def test_unreachable_scheduler_fails_fast_with_a_clear_message(monkeypatch):
    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT_S", 2.0)
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match=r"cannot reach the Dask scheduler at 'tcp://127\.0\.0\.1:9'"):
        map_ordered(_seeded_draw, range(3), scheduler="tcp://127.0.0.1:9")
    assert time.monotonic() - t0 < 10.0
