"""Fixtures shared by the core tests."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def dask_cluster():
    """A 2-worker Dask ``LocalCluster`` (separate processes), for the scale-out tests."""
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=40)
    yield cluster
    cluster.close()
