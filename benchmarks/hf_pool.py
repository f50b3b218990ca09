"""What one HF run costs the local stage, in process and through the ROS model servers.

    .venv/bin/python benchmarks/hf_pool.py [--sizes 1,2,8,48] [--repeats 3]
        [--out benchmarks/results/hf_pool.json]

The full-signal local stage (800 HF runs by default) is the floor of a diagnosis' wall time, so
this measures the wall time per HF run of a batch of n runs (each with its own switching
realisation, observed as the local stage does: I and two phases of the default map's
manoeuvre, ``full:current+phase_a+phase_b``) on

* ``in_process_1`` / ``in_process_2``: :class:`~mfdi_core.fdi.identifiability.ObservedModel`
  with 1 and 2 worker processes (``mfdi diagnose``, the campaigns);
* ``servers_1`` / ``servers_2``: 1 and 2 ``model_server`` nodes (HF, as in
  ``config/graph.yaml``) behind one :class:`~mfdi_ros.model_client.ServiceModel` pool, the
  diagnosis node's client, on a reserved ROS domain limited to localhost; per call also the
  client's latency minus the servers' own ``elapsed_s`` (the call's overhead: request,
  transport, response, wake-up of the waiting thread).

Then the floor of the default local stage on 2 servers: its measured mix of batch sizes (the
``--profile`` run: one full-signal local stage from near a scaled-LHS fault, in process, the
size of every model call recorded) times the per-run wall time of each size. Prints JSON and
writes it to ``--out``.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

#: The fault every batch runs at (a scaled-LHS-like mix of friction, backlash, SC, eccentricity).
K_RUN = np.array([0.12, 0.5, 0.29, 0.0, 0.0, 0.04, 0.55])


def _per_run(model: Any, n: int, repeats: int, first: int) -> float:
    """Wall time per run of ``repeats`` batches of n runs, fresh realisations each."""
    t0 = time.perf_counter()
    for r in range(repeats):
        model(np.tile(K_RUN, (n, 1)), np.arange(first + r * n, first + (r + 1) * n))
    return (time.perf_counter() - t0) / (repeats * n)


def in_process(obs: Any, sizes: list[int], repeats: int) -> dict[str, dict[str, float]]:
    from mfdi_core.fdi.identifiability import ObservedModel

    out: dict[str, dict[str, float]] = {}
    for workers in (1, 2):
        model = ObservedModel(obs, "hf", workers=workers)
        model(np.tile(K_RUN, (2, 1)), np.array([1, 2]))  # pool start, numba cache load
        out[f"in_process_{workers}"] = {str(n): _per_run(model, n, repeats, 100)
                                        for n in sizes}
    return out


def through_servers(obs: Any, n_values: int, sizes: list[int], repeats: int
                    ) -> dict[str, dict[str, Any]]:
    from domain_coordinator import domain_id
    from rclpy.callback_groups import ReentrantCallbackGroup

    from mfdi_ros import launcher
    from mfdi_ros.model_client import ServiceModel
    from mfdi_ros.probe import GraphProbe

    out: dict[str, dict[str, Any]] = {}
    names = ["/bench/hf_1/evaluate", "/bench/hf_2/evaluate"]
    graph = launcher.load_graph(None)
    graph.nodes = [launcher.NodeSpec(f"bench_hf_{i}", "model_server",
                                     {"fidelity": "hf", "service_name": name})
                   for i, name in enumerate(names)]
    with domain_id() as did:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
        env.pop("ROS_LOCALHOST_ONLY", None)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        servers = launcher.Launcher(graph, env=env, output=None)
        servers.start()
        client = GraphProbe("bench_hf_pool", int(did), threads=4)  # as the diagnosis node's
        client.start()
        try:
            for n_servers in (1, 2):
                pool = ServiceModel(client.node, "hf", names[:n_servers], obs.map_id, n_values,
                                    ReentrantCallbackGroup())
                t0 = time.monotonic()
                while len(pool.ready_servers()) < n_servers and time.monotonic() - t0 < 60:
                    time.sleep(0.1)
                for _ in range(2):  # each server builds the full-signal model once
                    pool(np.tile(K_RUN, (2, 1)), np.array([1, 2]))
                row: dict[str, Any] = {}
                overhead: dict[str, float] = {}
                for n in sizes:
                    calls0, over0 = pool.overhead_calls, pool.overhead_s
                    row[str(n)] = _per_run(pool, n, repeats, 100)
                    # a call's latency − its longest share's own time (ServiceModel doc)
                    overhead[str(n)] = ((pool.overhead_s - over0)
                                        / max(pool.overhead_calls - calls0, 1))
                out[f"servers_{n_servers}"] = row
                out[f"servers_{n_servers}_call_overhead_s"] = overhead
        finally:
            client.close()
            servers.stop()
    return out


def stage_profile(obs: Any) -> dict[str, Any]:
    """Batch sizes of one default full-signal local stage (in process, 2 workers)."""
    from mfdi_core.fdi.diagnoser import in_process_local_stage
    from mfdi_core.fdi.identifiability import ObservedModel

    stage = in_process_local_stage(obs, workers=2)
    inner = stage.model
    sizes: list[int] = []

    class Recorded:
        accepts_realisations = True

        def __call__(self, K: np.ndarray, realisations: Any = None) -> np.ndarray:
            sizes.append(len(np.atleast_2d(K)))
            return inner(K, realisations)

    stage.model = Recorded()
    ref = ObservedModel(obs, "hf", workers=1)(K_RUN[None], np.array([987_654]))[0]
    ref = ref + np.random.default_rng(1).normal(0.0, 0.02, ref.shape)
    start = np.clip(K_RUN + np.array([0.01, -0.02, 0.05, 0.03, 0.0, 0.03, 0.05]), 0.0, 1.0)
    t0 = time.perf_counter()
    _, _, spent = stage.run(ref, [start])
    return {"wall_s": time.perf_counter() - t0, "runs": int(spent), "calls": len(sizes),
            "batch_sizes": dict(sorted(collections.Counter(sizes).items()))}


def floor_on(per_run: dict[str, float], batch_sizes: dict[int, int]) -> float:
    """Σ over the stage's calls of size n: n × (per-run wall time at the nearest measured
    size ≤ n, call overhead included) — the model time of the stage on that pool."""
    measured = sorted(int(s) for s in per_run)
    total = 0.0
    for n, count in batch_sizes.items():
        ref = max([s for s in measured if s <= n] or measured[:1])
        total += count * n * per_run[str(ref)]
    return total


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,2,8,48")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-profile", action="store_true", help="skip the local-stage profile")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "hf_pool.json"))
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]

    from mfdi_core.compression import load_default_map
    from mfdi_core.fdi.diagnoser import local_observation
    from mfdi_core.fdi.identifiability import value_channels

    obs = local_observation("full", load_default_map())
    n_values = len(value_channels(obs))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, check=False, cwd=ROOT).stdout.strip()
    doc: dict[str, Any] = {"benchmark": "hf_pool",
                           "command": " ".join([".venv/bin/python", "benchmarks/hf_pool.py",
                                                *(argv if argv is not None else sys.argv[1:])]),
                           "commit": commit, "observation": obs.map_id, "values": n_values,
                           "k": K_RUN.tolist(), "repeats": args.repeats,
                           "unit": "wall seconds per HF run, by batch size",
                           "loadavg_before": list(os.getloadavg())}
    doc.update(in_process(obs, sizes, args.repeats))
    doc.update(through_servers(obs, n_values, sizes, args.repeats))
    if not args.no_profile:
        prof = stage_profile(obs)
        doc["local_stage_profile"] = prof
        bs = {int(k): v for k, v in prof["batch_sizes"].items()}
        doc["local_stage_model_s"] = {
            "in_process_2": floor_on(doc["in_process_2"], bs),
            "servers_2": floor_on(doc["servers_2"], bs)}
    doc["loadavg_after"] = list(os.getloadavg())
    doc["machine"] = {"cpus": os.cpu_count(), "python": platform.python_version()}
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(json.dumps(doc, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
