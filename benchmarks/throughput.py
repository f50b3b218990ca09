"""Throughput of the compression node: ``StatorCurrents`` replayed faster than real time.

Starts ``mfdi_ros.compression`` as its own process (real default encoding map) on a reserved
ROS domain, then publishes ``--manoeuvres`` copies of one HF-simulated diagnostic manoeuvre
(new ``manoeuvre_id`` each, 50-sample chunks) paced at ``--rate`` times real time, and counts
the ``CompressedSignal`` messages that come back. Loss = manoeuvres sent − signals received;
the compression node's own counters (chunks received, rejected, dropped) come from its
``/diagnostics`` status. Prints one JSON document per rate.

    python benchmarks/throughput.py                 # 10x real time (the README figure)
    python benchmarks/throughput.py --rate 10 50 0  # 0 = as fast as possible
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np


def _run_rate(rate: float, manoeuvres: int, chunk_size: int, sim, ctx, did: int,
              env: dict) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from mfdi_msgs.msg import CompressedSignal, StatorCurrents
    from rclpy.executors import SingleThreadedExecutor

    from mfdi_core.bags.stream import chunk_signal
    from mfdi_ros.node_common import chunk_to_msg
    from mfdi_ros.topics import (
        COMPRESSED,
        COMPRESSED_QOS,
        DIAGNOSTICS,
        DIAGNOSTICS_QOS,
        STATOR_CURRENTS,
        STATOR_CURRENTS_QOS,
    )

    proc = subprocess.Popen([sys.executable, "-m", "mfdi_ros.compression", "--ros-args",
                             "-p", "diagnostic_updater.period:=0.2", "-p",
                             "chunk_timeout_s:=5.0"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    node = rclpy.create_node("throughput_probe", context=ctx)
    received: list[tuple[int, float]] = []
    status: dict[str, str] = {}

    def on_signal(msg) -> None:
        received.append((msg.manoeuvre_id, time.monotonic()))

    def on_diag(msg) -> None:
        for st in msg.status:
            if st.name == "mfdi_compression: compression":
                status.clear()
                status.update({kv.key: kv.value for kv in st.values})

    pub = node.create_publisher(StatorCurrents, STATOR_CURRENTS, STATOR_CURRENTS_QOS)
    node.create_subscription(CompressedSignal, COMPRESSED, on_signal, COMPRESSED_QOS)
    node.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diag, DIAGNOSTICS_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    try:
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() == 0 or not status) and time.monotonic() < deadline:
            time.sleep(0.05)
        if pub.get_subscription_count() == 0:
            raise RuntimeError("compression node not discovered")
        base = 1000
        msgs = [[chunk_to_msg(c) for c in chunk_signal(sim, chunk_size, manoeuvre_id=base + i,
                                                       sample_rate_hz=2000.0)]
                for i in range(manoeuvres)]
        per = len(msgs[0])
        n_samples = sim.current.shape[0]
        duration = n_samples / 2000.0
        t0 = time.monotonic()
        sent_at: dict[int, float] = {}
        for i, chunks in enumerate(msgs):
            for c in chunks:
                if rate > 0:
                    due = t0 + (i * duration + c.first_sample / 2000.0) / rate
                    delay = due - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                pub.publish(c)
            sent_at[base + i] = time.monotonic()
        t_sent = time.monotonic() - t0
        deadline = time.monotonic() + 10 + 0.5 * manoeuvres
        while len(received) < manoeuvres and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.5)  # one more diagnostics period for the node's counters
        lat = [t - sent_at[mid] for mid, t in received if mid in sent_at]
        got = {mid for mid, _ in received}
        return {
            "rate_factor": rate if rate > 0 else "unpaced",
            "manoeuvres_sent": manoeuvres,
            "chunks_sent": manoeuvres * per,
            "chunk_size": chunk_size,
            "samples_per_manoeuvre": n_samples,
            "compressed_received": len(got),
            "lost_manoeuvres": manoeuvres - len(got & set(sent_at)),
            "publish_wall_s": round(t_sent, 3),
            "achieved_chunks_per_s": round(manoeuvres * per / t_sent, 1),
            "achieved_samples_per_s": round(manoeuvres * n_samples / t_sent, 1),
            "achieved_rate_factor": round(manoeuvres * duration / t_sent, 2),
            "latency_last_chunk_to_compressed_ms": {
                "median": round(1e3 * float(np.median(lat)), 2) if lat else None,
                "max": round(1e3 * float(np.max(lat)), 2) if lat else None},
            "compression_node_counters": {k: status.get(k) for k in
                                          ("chunks", "chunks_rejected", "chunks_duplicates",
                                           "dropped", "completed", "published")},
            "domain_id": did,
        }
    finally:
        ex.shutdown()
        node.destroy_node()
        proc.send_signal(2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, nargs="+", default=[10.0],
                    help="rate factors to measure (0 = unpaced); default 10")
    ap.add_argument("--manoeuvres", type=int, default=20, help="manoeuvres per rate")
    ap.add_argument("--chunk-size", type=int, default=50)
    args = ap.parse_args(argv)

    import rclpy
    from domain_coordinator import domain_id

    from mfdi_core.ema import simulate

    sim = simulate([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], fidelity="hf", noise_std=0.05, seed=1)
    results = []
    with domain_id() as did:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1")
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=int(did))
        try:
            for rate in args.rate:
                results.append(_run_rate(rate, args.manoeuvres, args.chunk_size, sim, ctx,
                                         int(did), env))
        finally:
            rclpy.try_shutdown(context=ctx)
    print(json.dumps({"benchmark": "compression_throughput", "results": results}, indent=2))
    return 0 if all(r["lost_manoeuvres"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
