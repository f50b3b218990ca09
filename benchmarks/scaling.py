"""Scaling on this machine: fault-database throughput and Diagnoser wall time vs q.

Prints one JSON object with two sections:

* ``database``: HF fault-database throughput (simulations/s) of
  :func:`mfdi_core.compression.build_database` for ``--simulations`` runs (24) on the local
  ``forkserver`` pool and on a Dask ``distributed.LocalCluster``, each with 1 and 2 workers.
  Every configuration is warmed up first (pool/worker start-up and model compilation are not
  counted), and the databases are checked to be identical.
* ``diagnoser``: wall time of one diagnosis (friction fault k1 = 0.3, HF reference) with
  ``q`` = 1, 2, 4 when the LF and HF models are each served by two ``model_server``
  processes with their own service names (``/mfdi/model/<fid>_<i>/evaluate``), started on a
  reserved ROS domain with discovery limited to localhost. The diagnosis node runs in this
  process with ``pools.*`` set to the two names, a fixed budget and fixed ``costs`` so that
  runs are comparable. Reported: evaluations per fidelity, model time, wall time, δ* and
  the error of k against the truth, and the requests each server handled. Two scenarios: the
  HF model as is (~0.05 s per fault vector, so the loop's own GP work dominates) and an HF
  model emulated at ``--hf-cost`` 0.5 s per fault vector (``model_server`` parameter
  ``emulated_cost_s``), where keeping two servers busy matters.

    python benchmarks/scaling.py                       # both sections
    python benchmarks/scaling.py --skip-database       # diagnoser only
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

import numpy as np

from mfdi_core.ema.simulation import FIDELITIES

K_TRUE = [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


# --------------------------------------------------------------------------- database
def _timed_build(n: int, seed: int, **kw: Any) -> tuple[float, Any]:
    from mfdi_core.compression import build_database

    t0 = time.perf_counter()
    db = build_database("default", n_samples=n, seed=seed, fidelity="hf", **kw)
    return time.perf_counter() - t0, db


def database_section(n: int, workers: list[int]) -> dict[str, Any]:
    """Throughput of ``build_database`` on the local pool and on a Dask LocalCluster."""
    from distributed import LocalCluster

    from mfdi_core.parallel import shutdown_pool

    rows: list[dict[str, Any]] = []
    reference = None
    for w in workers:
        _timed_build(8 * w, seed=99, workers=w)  # warm-up: every worker starts, compiles
        dt, db = _timed_build(n, seed=0, workers=w)
        reference = db if reference is None else reference
        rows.append({"executor": "local_pool", "workers": w, "simulations": n,
                     "wall_s": round(dt, 3), "simulations_per_s": round(n / dt, 3),
                     "identical_to_first": bool(np.array_equal(db.Y, reference.Y))})
    shutdown_pool()
    for w in workers:
        with LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=40) as cluster:
            address = cluster.scheduler_address
            _timed_build(8 * w, seed=99, scheduler=address)  # warm-up, every worker
            dt, db = _timed_build(n, seed=0, scheduler=address)
        rows.append({"executor": "dask_localcluster", "workers": w, "simulations": n,
                     "wall_s": round(dt, 3), "simulations_per_s": round(n / dt, 3),
                     "identical_to_first": bool(np.array_equal(db.Y, reference.Y))})
    for r in rows:
        base = next(x for x in rows if x["executor"] == r["executor"] and x["workers"] == 1)
        r["speedup_vs_1_worker"] = round(r["simulations_per_s"] / base["simulations_per_s"], 3)
    return {"fidelity": "hf", "simulations": n, "cpus": os.cpu_count(), "runs": rows}


# --------------------------------------------------------------------------- diagnoser
def _service(fid: str, i: int) -> str:
    return f"/mfdi/model/{fid}_{i}/evaluate"


def _start_servers(env: dict[str, str], n_servers: int, hf_cost_s: float
                   ) -> list[subprocess.Popen]:
    procs = []
    for fid in FIDELITIES:
        cost = hf_cost_s if fid == "hf" else 0.0
        for i in range(1, n_servers + 1):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "mfdi_ros.model_server", "--ros-args",
                 "-r", f"__node:=mfdi_model_{fid}_{i}", "-p", f"fidelity:={fid}",
                 "-p", f"service_name:={_service(fid, i)}",
                 "-p", f"emulated_cost_s:={float(cost)}"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
    return procs


def _stop(procs: list[subprocess.Popen]) -> list[int | None]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(10))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait(5))
    return codes


def diagnoser_section(qs: list[int], n_servers: int, budget: float, costs: list[float],
                      seed: int, hf_cost_s: float = 0.0) -> dict[str, Any]:
    """Wall time of one diagnosis per ``q`` with ``n_servers`` model servers per fidelity.

    ``hf_cost_s`` > 0 makes every HF server take at least that long per fault vector
    (``model_server`` parameter ``emulated_cost_s``), standing in for a costlier HF model.
    """
    import rclpy
    from domain_coordinator import domain_id
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from mfdi_core.compression import load_default_map
    from mfdi_core.ema import simulate
    from mfdi_ros.diagnosis import DiagnosisNode

    emap = load_default_map()
    sim = simulate(K_TRUE, fidelity="hf")
    ref = np.asarray(emap.transform(sim.current, manoeuvre=sim.manoeuvre,
                                    sample_rate_hz=emap.sample_rate_hz))
    pools = {fid: [_service(fid, i) for i in range(1, n_servers + 1)] for fid in FIDELITIES}
    runs: list[dict[str, Any]] = []
    with domain_id() as did:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1")
        env.pop("ROS_LOCALHOST_ONLY", None)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        procs = _start_servers(env, n_servers, hf_cost_s)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=int(did))
        ex = MultiThreadedExecutor(num_threads=4, context=ctx)
        nodes: list[Any] = []
        th = threading.Thread(target=ex.spin, daemon=True)
        th.start()
        try:
            for q in qs:
                dn = DiagnosisNode(encoding_map=emap, context=ctx,
                                   node_name=f"diag_q{q}_{int(hf_cost_s * 1000)}",
                                   parameter_overrides=[
                                       Parameter("budget", value=float(budget)),
                                       Parameter("q", value=int(q)),
                                       Parameter("seed", value=int(seed)),
                                       Parameter("costs", value=[float(c) for c in costs]),
                                       Parameter("pools.lf", value=pools["lf"]),
                                       Parameter("pools.hf", value=pools["hf"])])
                nodes.append(dn)
                ex.add_node(dn)
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline and not all(
                        len(m.ready_servers()) == n_servers for m in dn.models):
                    time.sleep(0.1)
                if not all(len(m.ready_servers()) == n_servers for m in dn.models):
                    raise RuntimeError("model servers not discovered within 60 s")
                dn.models[0]([[0.0] * 7] * n_servers)  # warm up every connection
                dn.models[1]([[0.0] * 7] * n_servers)
                before = {s.name: s.requests for m in dn.models for s in m.servers}
                t0 = time.perf_counter()
                res = dn.diagnose(q, ref)
                wall = time.perf_counter() - t0
                if res is None:
                    runs.append({"q": q, "error": dn.last_error, "wall_s": round(wall, 2)})
                    continue
                k = np.asarray(res.k, dtype=float)
                err = np.abs(k - np.asarray(K_TRUE))
                runs.append({
                    "q": q, "wall_s": round(wall, 2),
                    "evaluations": [int(v) for v in res.evaluations],
                    "failed_evaluations": [int(v) for v in res.failed_evaluations],
                    "iterations": int(res.iterations),
                    "model_time_s": round(float(res.model_cost_s), 2),
                    "overhead_s": round(wall - float(res.model_cost_s), 2),
                    "delta": float(f"{float(res.discrepancy):.5g}"),
                    "k": [round(float(v), 4) for v in k],
                    "k_error_max": round(float(err[:6].max()), 4),
                    "k1_error": round(float(err[0]), 4),
                    "stop_reason": str(res.stop_reason),
                    "requests_per_server": {s.name: s.requests - before[s.name]
                                            for m in dn.models for s in m.servers},
                })
                print(f"hf_cost_s={hf_cost_s:g} q={q}: {wall:.1f} s", file=sys.stderr,
                      flush=True)
        finally:
            ex.shutdown()
            th.join(timeout=5)
            for dn in nodes:
                dn.close()
                dn.destroy_node()
            rclpy.try_shutdown(context=ctx)
            codes = _stop(procs)
    return {"hf_model": (f"emulated: >= {hf_cost_s:g} s per fault vector" if hf_cost_s > 0
                         else "as is (in-process HF simulation, ~0.05 s per fault vector)"),
            "server_exit_codes": codes, "runs": runs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--simulations", type=int, default=24)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--q", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--servers", type=int, default=2, help="model servers per fidelity")
    ap.add_argument("--budget", type=float, default=40.0, help="HF-equivalent evaluations")
    ap.add_argument("--hf-cost", type=float, nargs="+", default=[0.0, 0.5],
                    help="HF seconds per fault vector to emulate (0 = the model as is)")
    ap.add_argument("--costs", type=float, nargs=2, default=[0.1, 1.0],
                    help="fixed relative LF, HF cost per evaluation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-database", action="store_true")
    ap.add_argument("--skip-diagnoser", action="store_true")
    a = ap.parse_args(argv)
    out: dict[str, Any] = {"benchmark": "scaling", "cpus": os.cpu_count()}
    if not a.skip_database:
        out["database"] = database_section(a.simulations, a.workers)
    if not a.skip_diagnoser:
        out["diagnoser"] = {
            "model_servers_per_fidelity": a.servers, "method": "nm-mfei", "budget": a.budget,
            "costs": list(a.costs), "seed": a.seed, "k_true": K_TRUE,
            "scenarios": [diagnoser_section(a.q, a.servers, a.budget, list(a.costs), a.seed,
                                            c) for c in a.hf_cost]}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
