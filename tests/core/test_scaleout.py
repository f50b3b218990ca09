"""Scale-out: the same commands on a Dask cluster give the local results."""
from __future__ import annotations

from mfdi_core.cli import main
from mfdi_core.compression import EncodingMap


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


#: The paper's same-realisation references: no per-fault bounds to compute (resumption and
#: scale-out are about the runs; the bounds have their own tests in test_campaign).
_CAMPAIGN = ["campaign", "--faults", "3", "--methods", "mfei,ego", "--seed", "0",
             "--budget", "6", "--costs", "0.25,1", "--workers", "2", "--reference", "same"]


def _final(out) -> dict:
    from mfdi_core.fdi.campaign import load_runs

    runs = load_runs(out)
    keys = [(r["fault"], r["method"]) for r in runs]
    assert len(keys) == len(set(keys)), "a run was recorded twice"
    return {(r["fault"], r["method"]): (r["k_est"], r["delta"], r["evaluations"]) for r in runs}


def test_interrupted_campaign_resumes_to_the_uninterrupted_results(tmp_path, capsys):
    import os
    import signal
    import subprocess
    import sys
    import time

    reference = tmp_path / "whole"
    assert main(_CAMPAIGN + ["--out", str(reference)]) == 0
    want = _final(reference)
    assert len(want) == 6

    out = tmp_path / "interrupted"
    proc = subprocess.Popen([sys.executable, "-m", "mfdi_core.cli", *_CAMPAIGN, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    runs = out / "runs.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if runs.exists() and len(runs.read_text().splitlines()) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "campaign finished before it could be interrupted"
    os.killpg(proc.pid, signal.SIGKILL)  # the whole process group: parent and pool workers
    proc.wait(10)
    partial = _final(out)
    assert 2 <= len(partial) < 6
    assert main(_CAMPAIGN + ["--out", str(out)]) == 0  # the same command resumes
    assert _final(out) == want


def test_campaign_on_dask_equals_local_pool(tmp_path, dask_cluster, capsys):
    args = ["campaign", "--faults", "2", "--methods", "mfei", "--seed", "1", "--budget", "5",
            "--costs", "0.25,1", "--reference", "same"]
    assert main(args + ["--workers", "2", "--out", str(tmp_path / "local")]) == 0
    assert main(args + ["--scheduler", dask_cluster.scheduler_address,
                        "--out", str(tmp_path / "dask")]) == 0
    assert _final(tmp_path / "dask") == _final(tmp_path / "local")
