"""Wall time of the node-default diagnosis in the running graph, one manoeuvre at a time.

    .venv/bin/python benchmarks/node_diagnosis_time.py [--references 10] [--seed 7]
        [--set NODE.PARAM=VALUE ...] [--out benchmarks/results/node_diagnosis_time.json]

Starts the nodes of ``config/graph.yaml`` with their defaults (``config/mfdi.yaml``: NM-MFEI
with measured costs and a global budget of 30, the full-signal local stage of 800 HF runs on
the raw currents the diagnosis node reassembles, two HF model servers) except the simulator
and the fault monitor, on a reserved ROS domain limited to localhost. The actuator is
``bag_replay`` at real time: first the four sample bags of ``bags/``, then ``--references``
bags written here with the recipe of ``bags/make_samples.py``
(HF model, default manoeuvre, 0.02 A sensor noise, a switching realisation of their own) at
scaled-LHS faults (seed ``--seed``): independent-realisation references the models did not
produce. Each bag is replayed once the previous estimate has arrived. Per manoeuvre it records
what the ``FaultEstimate`` says: ``elapsed_s`` (the diagnosis, from the compressed manoeuvre
to the estimate), ``model_cost_s`` (wall time inside model service calls, as the diagnosis
node's clients see them), k, k_std, the interval and the adequacy; for the references also the
true k and |error|. Prints JSON (median and worst wall time, median model share) and writes it
to ``--out`` after every manoeuvre; a rerun keeps the manoeuvres already there (resumable).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mfdi_ros.probe import GraphProbe  # noqa: E402

SAMPLE_BAGS = ["nominal", "friction_backlash", "short_circuit_b", "eccentricity"]
REALISATION0 = 910_000_000
START_NS = 1735689600 * 10**9


def write_reference(path: Path, k: np.ndarray, j: int) -> None:
    """One independent-realisation reference bag (the recipe of ``bags/make_samples.py``)."""
    from mfdi_core.bags import bagfile
    from mfdi_core.bags.stream import chunk_signal
    from mfdi_core.ema import simulate

    sim = simulate(k, fidelity="hf", manoeuvre="default", noise_std=0.02, seed=1000 + j,
                   realisation=REALISATION0 + j)
    chunks = chunk_signal(sim, 50, manoeuvre_id=5000 + j, start_ns=START_NS)
    bagfile.write_chunks(str(path), chunks, custom_data={"k_true": json.dumps(k.tolist())})


class EstimateProbe(GraphProbe):
    """Keeps every ``FaultEstimate`` received on the benchmark's domain."""

    def __init__(self, did: int) -> None:
        import rclpy  # noqa: F401  (rclpy before its submodules: importing rclpy.qos first is circular)
        from mfdi_msgs.msg import FaultEstimate
        from rclpy.qos import DurabilityPolicy, QoSProfile

        from mfdi_ros.topics import FAULT_ESTIMATE, FAULT_ESTIMATE_QOS

        super().__init__("mfdi_timing_probe", did)
        self.lock = threading.Lock()
        self.estimates: dict[int, Any] = {}

        def on_estimate(msg: Any) -> None:
            with self.lock:
                self.estimates[int(msg.manoeuvre_id)] = msg
        self.node.create_subscription(
            FaultEstimate, FAULT_ESTIMATE, on_estimate,
            QoSProfile(depth=10, reliability=FAULT_ESTIMATE_QOS.reliability,
                       durability=DurabilityPolicy.VOLATILE))
        self.start()

    def wait_graph(self, services: list[str], timeout_s: float = 120.0) -> None:
        """Until the diagnosis subscribes to the compressed signal, the compression to the
        currents, and every model service is on the graph."""
        from mfdi_ros.topics import COMPRESSED, STATOR_CURRENTS

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            names = {n for n, _ in self.node.get_service_names_and_types()}
            if self.node.count_subscribers(COMPRESSED) >= 1 and \
                    self.node.count_subscribers(STATOR_CURRENTS) >= 1 and \
                    all(s in names for s in services):
                time.sleep(2.0)  # the nodes' own discovery of each other
                return
            time.sleep(0.2)
        raise RuntimeError("the graph did not come up")

    def wait(self, manoeuvre_id: int, timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if manoeuvre_id in self.estimates:
                    return self.estimates.pop(manoeuvre_id)
            time.sleep(0.05)
        return None



def _bag_ids(path: Path) -> list[int]:
    from mfdi_core.bags import bagfile

    with bagfile.BagReader(str(path)) as bag:
        return sorted({int(bag.decode(c, bytes(raw)).manoeuvre_id)
                       for c, _t, raw in bag.raw_messages(["/ema/stator_currents"])})


def _row(name: str, msg: Any, k_true: list[float] | None) -> dict[str, Any]:
    row = {"bag": name, "manoeuvre_id": int(msg.manoeuvre_id), "wall_s": float(msg.elapsed_s),
           "model_s": float(msg.model_cost_s), "model_share": float(msg.model_cost_s)
           / max(float(msg.elapsed_s), 1e-9), "evaluations": list(msg.evaluations),
           "k": list(msg.k), "k_std": list(msg.k_std), "k_low": list(msg.k_low),
           "k_high": list(msg.k_high), "adequacy": float(msg.adequacy),
           "adequacy_p_value": float(msg.adequacy_p_value)}
    if k_true is not None:
        kt = np.asarray(k_true)
        row["k_true"] = k_true
        row["abs_error"] = np.abs(np.asarray(msg.k) - kt).tolist()
        if len(msg.k_low):
            row["covered"] = [bool(lo <= t <= hi) for lo, t, hi
                              in zip(msg.k_low, kt, msg.k_high, strict=True)]
    return row


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    def stats(rs: list[dict[str, Any]]) -> dict[str, Any]:
        if not rs:
            return {}
        w = np.array([r["wall_s"] for r in rs])
        return {"n": len(rs), "wall_s_median": float(np.median(w)), "wall_s_worst": float(w.max()),
                "model_share_median": float(np.median([r["model_share"] for r in rs])),
                "adequacy_median": float(np.median([r["adequacy"] for r in rs]))}
    refs = [r for r in rows if "k_true" in r]
    out = {"sample_bags": stats([r for r in rows if "k_true" not in r]), "references": stats(refs),
           "all": stats(rows)}
    if refs:
        err = np.array([r["abs_error"] for r in refs])
        out["references"]["abs_error_median"] = np.median(err, axis=0).tolist()
        cov = [r["covered"] for r in refs if "covered" in r]
        if cov:
            out["references"]["coverage"] = float(np.mean(np.asarray(cov)[:, :6]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--references", type=int, default=10)
    ap.add_argument("--seed", type=int, default=7, help="scaled-LHS seed of the references")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="node parameter override (YAML value); repeatable")
    ap.add_argument("--timeout-s", type=float, default=300.0, help="per manoeuvre")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "node_diagnosis_time.json"))
    args = ap.parse_args(argv)

    from domain_coordinator import domain_id

    from mfdi_core.sampling import scaled_lhs
    from mfdi_ros import launcher as launch_mod
    from mfdi_ros.arguments import parse_set

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    cmd = " ".join([".venv/bin/python", "benchmarks/node_diagnosis_time.py",
                    *(argv if argv is not None else sys.argv[1:])])
    if doc and (doc.get("overrides") != args.set or doc.get("seed") != args.seed):
        raise SystemExit(f"{out} holds a run with other settings; use another --out")
    rows: list[dict[str, Any]] = doc.get("manoeuvres", [])
    done = {r["bag"] for r in rows}
    tmp = Path(tempfile.mkdtemp(prefix="mfdi-timing-"))
    todo: list[tuple[str, Path, list[float] | None]] = [
        (f"bags/{b}", ROOT / "bags" / b, None) for b in SAMPLE_BAGS]
    faults = scaled_lhs(args.references, args.seed)
    for j, k in enumerate(faults):
        todo.append((f"reference_{j}", tmp / f"reference_{j}", [float(v) for v in k]))
    todo = [t for t in todo if t[0] not in done]
    graph = launch_mod.load_graph(None)
    graph.nodes = [n for n in graph.nodes if n.executable not in ("ema_simulator",
                                                                  "fault_monitor")]
    for node, param, value in parse_set(args.set):
        graph.set_parameter(node, param, value)
    doc.update({"benchmark": "node_diagnosis_time", "command": cmd, "seed": args.seed,
                "overrides": args.set, "graph": [n.name for n in graph.nodes],
                "machine": {"cpus": os.cpu_count()}})
    with domain_id() as did:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1")
        env.pop("ROS_LOCALHOST_ONLY", None)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        log = open(tmp / "graph.log", "w", encoding="utf-8")
        run = launch_mod.Launcher(graph, env=env, output=log)
        probe = None
        try:
            run.start()
            probe = EstimateProbe(int(did))
            probe.wait_graph(["/mfdi/model/lf/evaluate", "/mfdi/model/hf/evaluate",
                              "/mfdi/model/hf_2/evaluate"])
            for name, path, k_true in todo:
                if k_true is not None:
                    write_reference(path, np.asarray(k_true), int(name.split("_")[-1]))
                ids = _bag_ids(path)
                load = os.getloadavg()[0]
                player = subprocess.run(
                    [sys.executable, "-m", "mfdi_ros.bag_replay", str(path),
                     "--min-subscribers", "2", "--wait-for-subscribers", "120"],
                    env=env, capture_output=True, text=True, timeout=300)
                if player.returncode != 0:
                    raise RuntimeError(f"replay of {path} failed: {player.stderr[-500:]}")
                for mid in ids:
                    msg = probe.wait(mid, args.timeout_s)
                    if msg is None:
                        raise RuntimeError(f"no estimate for manoeuvre {mid} of {name} "
                                           f"(log: {tmp / 'graph.log'})")
                    row = _row(name, msg, k_true)
                    row["loadavg_before"] = load
                    rows.append(row)
                    print(f"{name}: {row['wall_s']:.1f} s, model {row['model_s']:.1f} s, "
                          f"chi2/nu {row['adequacy']:.2f}", file=sys.stderr, flush=True)
                doc["manoeuvres"] = rows
                doc["summary"] = summary(rows)
                out.write_text(json.dumps(doc, indent=2))
        finally:
            if probe is not None:
                probe.close()
            run.stop()
            log.close()
    doc["summary"] = summary(rows)
    out.write_text(json.dumps(doc, indent=2))
    print(json.dumps(doc["summary"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
