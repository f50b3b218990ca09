"""Scale-out: the same commands on a Dask cluster give the local results (issue 8)."""
from __future__ import annotations

import pytest

from mfdi_core.cli import main
from mfdi_core.compression import EncodingMap


@pytest.fixture(scope="module")
def dask_cluster():
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=40)
    yield cluster
    cluster.close()


def test_build_map_on_dask_equals_local_pool(tmp_path, dask_cluster, capsys):
    common = ["build-map", "--manoeuvre", "default", "--samples", "12", "--seed", "0"]
    local, dask = tmp_path / "local.json", tmp_path / "dask.json"
    assert main(common + ["--workers", "2", "--out", str(local)]) == 0
    assert main(common + ["--scheduler", dask_cluster.scheduler_address,
                          "--out", str(dask)]) == 0
    a, b = EncodingMap.load(local), EncodingMap.load(dask)
    assert a.map_id == b.map_id
    assert list(a.sample_indices) == list(b.sample_indices)
    assert local.read_bytes() == dask.read_bytes()


def test_build_map_with_unreachable_scheduler_fails_fast(tmp_path, monkeypatch, capsys):
    from mfdi_core import parallel

    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT_S", 2.0)
    out = tmp_path / "never.json"
    rc = main(["build-map", "--samples", "4", "--out", str(out),
               "--scheduler", "tcp://127.0.0.1:9"])
    assert rc != 0
    assert "cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'" in capsys.readouterr().err
    assert not out.exists()
