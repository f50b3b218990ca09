"""Memory of the diagnosis node over many diagnoses (does anything grow per manoeuvre?).

    .venv/bin/python benchmarks/diagnosis_memory.py [--diagnoses 300] [--every 10]
        [--out benchmarks/results/diagnosis_memory.json]

The 10-minute soak (``benchmarks/soak.py``) sees only a dozen diagnoses; this runs hundreds on
one node. One process, one rclpy context (discovery off, real DDS between the nodes): a real
``DiagnosisNode`` with small budgets (``budget`` 4, ``local_budget`` 180: about 1 s each) and two
real ``ModelServerNode`` s serving the LF model as both fidelities (as ``tests/ros`` does, so
that a diagnosis is cheap). Each manoeuvre is a ``CompressedSignal`` published on
``/mfdi/compressed`` (friction drawn in [0, 0.5], 0.02 A noise on the map's values) and goes
through the node's queue; the next is sent when the previous one is counted. The process's
``VmRSS`` is recorded after the first diagnosis and every ``--every`` diagnoses; growth is
judged from the sample after ``--every`` diagnoses (warm-up: first GP and local-stage
allocations) to the last, and as the least-squares slope over the second half of the samples.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--diagnoses", type=int, default=300)
    ap.add_argument("--every", type=int, default=10, help="RSS sample period (diagnoses)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "diagnosis_memory.json"))
    args = ap.parse_args(argv)

    import numpy as np
    import rclpy
    from domain_coordinator import domain_id
    from mfdi_msgs.msg import CompressedSignal
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from mfdi_core.compression import load_default_map
    from mfdi_core.ema import simulate
    from mfdi_ros.diagnosis import DiagnosisNode
    from mfdi_ros.model_server import ModelServerNode, make_model
    from mfdi_ros.node_common import as_array
    from mfdi_ros.topics import COMPRESSED, COMPRESSED_QOS

    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    emap = load_default_map()
    lf = make_model(emap, "lf")
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True, check=False).stdout.strip()
    doc = {"benchmark": "diagnosis_memory", "command": " ".join(
        [".venv/bin/python", "benchmarks/diagnosis_memory.py",
         *(argv if argv is not None else sys.argv[1:])]), "commit": commit,
        "loadavg_start": os.getloadavg(), "budget": 4.0, "local_budget": 180,
        "models": "LF model served as LF and HF (two ModelServerNodes, in-process)",
        "samples": []}
    with domain_id() as did:
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=int(did))
        ex = MultiThreadedExecutor(num_threads=4, context=ctx)
        nodes = [ModelServerNode(encoding_map=emap, model=lf, context=ctx,
                                 node_name=f"server_{fid}", parameter_overrides=[
                                     Parameter("fidelity", value=fid),
                                     Parameter("warm_up", value=False)])
                 for fid in ("lf", "hf")]
        dn = DiagnosisNode(encoding_map=emap, context=ctx, parameter_overrides=[
            Parameter("budget", value=4.0), Parameter("local_budget", value=180)])
        probe = rclpy.create_node("memory_probe", context=ctx)
        pub = probe.create_publisher(CompressedSignal, COMPRESSED, COMPRESSED_QOS)
        for n in (*nodes, dn, probe):
            ex.add_node(n)
        th = threading.Thread(target=ex.spin, daemon=True)
        th.start()
        try:
            deadline = time.monotonic() + 10
            while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            rng = np.random.default_rng(0)
            t0 = time.monotonic()
            for i in range(1, args.diagnoses + 1):
                k = np.zeros(7)
                k[0] = rng.uniform(0.0, 0.5)
                ref = np.asarray(emap.transform(simulate(k, fidelity="lf").current,
                                                manoeuvre=emap.manoeuvre,
                                                sample_rate_hz=emap.sample_rate_hz))
                msg = CompressedSignal(manoeuvre_id=i, map_id=emap.map_id)
                msg.sample_indices = as_array("I", emap.sample_indices)
                msg.values = as_array("d", ref + rng.normal(0.0, 0.02, ref.size))
                pub.publish(msg)
                while True:
                    c = dn.counters()
                    if c["diagnosed"] + c["failed"] >= i:
                        break
                    time.sleep(0.02)
                if i == 1 or i % args.every == 0:
                    doc["samples"].append({"diagnoses": i, "t_s": round(time.monotonic() - t0,
                                                                         1),
                                           "rss_mb": round(_rss_mb(), 2)})
            c = dn.counters()
        finally:
            dn.close()
            ex.shutdown()
            th.join(timeout=5)
            for n in (*nodes, dn, probe):
                n.destroy_node()
            rclpy.try_shutdown(context=ctx)
    s = doc["samples"]
    base = next((x for x in s if x["diagnoses"] >= args.every), s[0])
    doc.update(counters={k: c[k] for k in ("received", "diagnosed", "failed", "skipped")},
               loadavg_end=os.getloadavg(), rss_start=base, rss_end=s[-1],
               growth_mb=round(s[-1]["rss_mb"] - base["rss_mb"], 2),
               growth_pct=round(100.0 * (s[-1]["rss_mb"] - base["rss_mb"]) / base["rss_mb"], 2),
               growth_kb_per_diagnosis=round(1024.0 * (s[-1]["rss_mb"] - base["rss_mb"]) / max(
                   1, s[-1]["diagnoses"] - base["diagnoses"]), 2))
    half = s[len(s) // 2:]
    if len(half) >= 2:  # least-squares slope over the second half of the run
        x = np.array([h["diagnoses"] for h in half], float)
        y = np.array([h["rss_mb"] for h in half], float)
        doc["slope_kb_per_diagnosis_second_half"] = round(1024.0 * float(np.polyfit(x, y, 1)[0]),
                                                          2)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=1))
    print(json.dumps({k: v for k, v in doc.items() if k != "samples"}, indent=1))
    return 0 if c["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
