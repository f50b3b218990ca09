"""Soak: the whole onboard graph under looped bag replay faster than any diagnosis can follow.

    .venv/bin/python benchmarks/soak.py [--minutes 10] [--rate 10] [--bag bags/bench_unit]
        [--sample-s 10] [--set NODE.PARAM=VALUE ...] [--out benchmarks/results/soak.json]

Starts the nodes of ``config/graph.yaml`` with the project's launcher (one process per node,
reserved ROS domain, discovery limited to localhost), except the simulator: the actuator is
``bag_replay BAG --rate R --loop --renumber`` in its own process (fresh manoeuvre ids every
pass, so that each pass brings new manoeuvres; it starts once the compression node and the
probe are both matched). It runs for ``--minutes`` of replay, then
stops the player, lets the graph drain, takes the final counters and stops every node.

Measured, every ``--sample-s`` seconds and written to ``--out`` as it goes (``"complete":
false`` until the end, so a killed run leaves its partial results): every process's RSS and
peak RSS (``VmRSS``/``VmHWM`` of ``/proc/PID/status``) and CPU time (psutil), the load
average, and the nodes' own counters from ``/diagnostics`` (diagnosis ``queue`` status:
received / rejected / diagnosed / failed / skipped / queued / in progress; compression
status: chunks, completed, dropped, published). A probe in this process counts what it
receives on ``/ema/stator_currents``, ``/mfdi/compressed`` and ``/mfdi/fault_estimate``.

RSS growth is judged after a warm-up (imports, numba compilation, the first diagnosis inflate
the first minute): ``rss_start`` = the first sample taken after the first ``FaultEstimate``
arrived (``--warmup-s`` after the player started if none arrives by then), ``rss_end`` = the
last sample; growth = (end - start) / start. Lost messages per link, after the drain:
player published - compression received (chunks accepted + rejected), compression published
- diagnosis received, diagnosis diagnosed - estimates received by the probe. Every skipped
manoeuvre is accounted for when the diagnosis node's ``received = rejected + diagnosed +
failed + skipped + queued + in_progress``.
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
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mfdi_ros.probe import GraphProbe  # noqa: E402

DIAG, COMP = "mfdi_diagnosis", "mfdi_compression"
QUEUE_STATUS, COMP_STATUS = f"{DIAG}: queue", f"{COMP}: compression"
PLAYER = "bag_replay"


def _proc_mem(pid: int) -> dict[str, float]:
    """VmRSS and VmHWM (peak RSS) of a process, MB; {} when it is gone."""
    out: dict[str, float] = {}
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                key, _, rest = line.partition(":")
                if key in ("VmRSS", "VmHWM"):
                    out["rss_mb" if key == "VmRSS" else "hwm_mb"] = round(
                        int(rest.split()[0]) / 1024.0, 2)
    except OSError:
        return {}
    return out


class Probe(GraphProbe):
    """In-process observer on the soak's domain: counts messages, keeps the latest statuses."""

    def __init__(self, did: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from mfdi_msgs.msg import CompressedSignal, FaultEstimate, StatorCurrents

        from mfdi_ros.topics import (
            COMPRESSED,
            COMPRESSED_QOS,
            DIAGNOSTICS,
            DIAGNOSTICS_QOS,
            FAULT_ESTIMATE,
            FAULT_ESTIMATE_QOS,
            STATOR_CURRENTS,
            STATOR_CURRENTS_QOS,
        )

        super().__init__("mfdi_soak_probe", did)
        self.lock = threading.Lock()
        self.counts = {"stator_currents": 0, "compressed": 0, "fault_estimates": 0}
        self.estimate_ids: list[int] = []  # one per diagnosis: a few dozen in a soak
        self.first_estimate_t: float | None = None
        self.status: dict[str, dict[str, str]] = {}
        self.status_t: dict[str, float] = {}
        self.levels: dict[str, str] = {}

        def count(key: str):
            def cb(_msg: Any) -> None:
                with self.lock:
                    self.counts[key] += 1
            return cb

        def on_estimate(msg: Any) -> None:
            with self.lock:
                self.counts["fault_estimates"] += 1
                self.estimate_ids.append(int(msg.manoeuvre_id))
                if self.first_estimate_t is None:
                    self.first_estimate_t = time.monotonic()

        def on_diag(msg: Any) -> None:
            from mfdi_ros.diagnostics import level_name

            with self.lock:
                for st in msg.status:
                    if st.name in (QUEUE_STATUS, COMP_STATUS) or st.name.startswith(DIAG):
                        self.status[st.name] = {kv.key: kv.value for kv in st.values}
                        self.status_t[st.name] = time.monotonic()
                        self.levels[st.name] = f"{level_name(st.level)}: {st.message}"

        n = self.node
        n.create_subscription(StatorCurrents, STATOR_CURRENTS, count("stator_currents"),
                              STATOR_CURRENTS_QOS)
        n.create_subscription(CompressedSignal, COMPRESSED, count("compressed"), COMPRESSED_QOS)
        # volatile, unlike the publisher's transient-local: count only what arrives live
        from rclpy.qos import DurabilityPolicy, QoSProfile
        n.create_subscription(FaultEstimate, FAULT_ESTIMATE, on_estimate,
                              QoSProfile(depth=10, reliability=FAULT_ESTIMATE_QOS.reliability,
                                         durability=DurabilityPolicy.VOLATILE))
        n.create_subscription(DiagnosticArray, DIAGNOSTICS, on_diag, DIAGNOSTICS_QOS)
        self.start()

    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            return {"probe_received": dict(self.counts),
                    "diagnosis_queue": dict(self.status.get(QUEUE_STATUS, {})),
                    "compression": dict(self.status.get(COMP_STATUS, {})),
                    "levels": {k: v for k, v in self.levels.items()
                               if k in (QUEUE_STATUS, COMP_STATUS, f"{DIAG}: health")}}

    def fresh_status_after(self, t: float, timeout_s: float) -> bool:
        """Wait until both counter statuses were received after monotonic time ``t``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if all(self.status_t.get(k, -1.0) > t for k in (QUEUE_STATUS, COMP_STATUS)):
                    return True
            time.sleep(0.1)
        return False



def _int(d: dict[str, str], key: str) -> int | None:
    try:
        return int(d[key])
    except (KeyError, ValueError):
        return None


def _git() -> dict[str, Any]:
    def run(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                              check=False).stdout.rstrip("\n")
    return {"commit": run("rev-parse", "HEAD"),
            "dirty_files": [ln[3:] for ln in run("status", "--porcelain").splitlines()
                            if not ln.startswith("??")]}


def _write(path: Path, doc: dict[str, Any]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    tmp.replace(path)


def _summary(doc: dict[str, Any]) -> dict[str, Any]:
    """RSS start/end/growth per process, counters and losses from the samples so far."""
    samples = doc["samples"]
    warm_t = doc.get("warmup_t_s")
    out: dict[str, Any] = {"rss": {}}
    if not samples:
        return out
    after = [s for s in samples if warm_t is not None and s["t_s"] >= warm_t]
    start = after[0] if after else None
    end = samples[-1]
    for name in end["processes"]:
        series = [s["processes"].get(name, {}) for s in samples]
        rss = [p["rss_mb"] for p in series if "rss_mb" in p]
        row: dict[str, Any] = {"first_sample_mb": rss[0] if rss else None,
                               "max_mb": max(rss) if rss else None}
        if start is not None and "rss_mb" in start["processes"].get(name, {}):
            s0, s1 = start["processes"][name], end["processes"].get(name, {})
            row.update(start_mb=s0["rss_mb"], end_mb=s1.get("rss_mb"),
                       peak_at_start_mb=s0.get("hwm_mb"), peak_at_end_mb=s1.get("hwm_mb"))
            if s1.get("rss_mb"):
                row["growth_pct"] = round(100.0 * (s1["rss_mb"] - s0["rss_mb"]) / s0["rss_mb"],
                                          2)
                row["peak_growth_pct"] = round(100.0 * (s1["hwm_mb"] - s0["hwm_mb"])
                                               / s0["hwm_mb"], 2)
        out["rss"][name] = row
    out["rss_start_sample_t_s"] = start["t_s"] if start else None
    out["rss_end_sample_t_s"] = end["t_s"]
    growth = [r.get("growth_pct") for r in out["rss"].values()]
    out["max_rss_growth_pct"] = max(g for g in growth if g is not None) if any(
        g is not None for g in growth) else None
    return out


def _final_counts(doc: dict[str, Any], final: dict[str, Any]) -> dict[str, Any]:
    q, comp, probe = final["diagnosis_queue"], final["compression"], final["probe_received"]
    keys = ("received", "rejected", "diagnosed", "failed", "skipped", "skipped_fused",
            "queued", "in_progress")
    man = {k: _int(q, k) for k in keys}
    parts = [man[k] for k in ("rejected", "diagnosed", "failed", "skipped", "queued",
                              "in_progress")]
    balanced = None if None in parts or man["received"] is None else \
        man["received"] == sum(parts)  # type: ignore[arg-type]
    published = doc.get("player", {}).get("published")
    comp_in = None
    if _int(comp, "chunks") is not None:
        comp_in = _int(comp, "chunks") + (_int(comp, "chunks_rejected") or 0)
    comp_out = _int(comp, "published")
    lost = {
        "stator_currents_player_to_compression": None if published is None or comp_in is None
        else published - comp_in,
        "stator_currents_player_to_probe": None if published is None
        else published - probe["stator_currents"],
        "compressed_compression_to_diagnosis": None if comp_out is None or
        man["received"] is None else comp_out - man["received"],
        "compressed_compression_to_probe": None if comp_out is None
        else comp_out - probe["compressed"],
        "fault_estimates_diagnosis_to_probe": None if man["diagnosed"] is None
        else man["diagnosed"] - probe["fault_estimates"],
    }
    per_pass = doc["bag"].get("manoeuvres_per_pass")
    passes = doc.get("player", {}).get("passes")
    return {
        "manoeuvres": {**man, "balanced": balanced},
        "manoeuvres_replayed_complete_passes": None if per_pass is None or passes is None
        else per_pass * passes,
        "compression": {k: _int(comp, k) for k in ("chunks", "chunks_rejected",
                                                   "chunks_duplicates", "chunks_late",
                                                   "completed", "dropped", "published",
                                                   "rejected_manoeuvres")},
        "probe_received": probe,
        "lost_messages": lost,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="replay time (default 10)")
    ap.add_argument("--rate", type=float, default=10.0, help="replay rate factor (default 10)")
    ap.add_argument("--bag", default=str(ROOT / "bags" / "bench_unit"))
    ap.add_argument("--graph", default=None, help="graph file (default config/graph.yaml)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE",
                    help="node parameter override (YAML value); repeatable")
    ap.add_argument("--sample-s", type=float, default=10.0, help="sampling period (10 s)")
    ap.add_argument("--warmup-s", type=float, default=120.0,
                    help="RSS start at the first sample after the first FaultEstimate, or "
                    "this long after the player started if none came by then (120 s)")
    ap.add_argument("--drain-s", type=float, default=8.0,
                    help="after the player stops, wait this long before the final counters")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "soak.json"))
    ap.add_argument("--log", default=str(ROOT / "runs" / "soak" / "soak.log"),
                    help="every node's output, prefixed with its name")
    args = ap.parse_args(argv)

    import psutil
    from domain_coordinator import domain_id

    from mfdi_core.bags import bagfile
    from mfdi_ros import launcher as launch_mod
    from mfdi_ros.arguments import parse_set

    out_path, log_path = Path(args.out), Path(args.log)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    graph = launch_mod.load_graph(args.graph)
    graph.nodes = [n for n in graph.nodes if n.executable != "ema_simulator"]
    for node, param, value in parse_set(args.set):
        graph.set_parameter(node, param, value)
    with bagfile.BagReader(args.bag) as bag:
        ids = {int(bag.decode(conn, bytes(raw)).manoeuvre_id)
               for conn, _t, raw in bag.raw_messages(["/ema/stator_currents"])}
        info = {"path": os.path.relpath(os.path.abspath(args.bag), ROOT),
                "messages": bag.message_count, "manoeuvres_per_pass": len(ids),
                "span_s": None}
    doc: dict[str, Any] = {
        "benchmark": "soak", "complete": False, "started_utc": time.strftime(
            "%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": " ".join([".venv/bin/python", "benchmarks/soak.py", *(
            argv if argv is not None else sys.argv[1:])]),
        "git": _git(), "machine": {"cpus": os.cpu_count(), "loadavg_start": os.getloadavg()},
        "minutes": args.minutes, "rate": args.rate, "sample_s": args.sample_s,
        "bag": info, "graph": [{"name": n.name, "executable": n.executable,
                                "parameters": n.parameters} for n in graph.nodes],
        "overrides": args.set, "log": os.path.relpath(log_path, ROOT),
        "rss_rule": "start = first sample after the first FaultEstimate (or --warmup-s after "
                    "the player started), end = last sample; growth = (end-start)/start",
        "samples": [], "events": []}

    def event(text: str) -> None:
        doc["events"].append({"t_s": round(time.monotonic() - t0, 1), "event": text})
        print(f"[soak {time.monotonic() - t0:7.1f} s] {text}", file=sys.stderr, flush=True)

    t0 = time.monotonic()
    code = 1
    with domain_id() as did, open(log_path, "w", encoding="utf-8") as log:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   PYTHONUNBUFFERED="1")
        env.pop("ROS_LOCALHOST_ONLY", None)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        doc["domain_id"] = int(did)
        graph_run = launch_mod.Launcher(graph, env=env, output=log)
        probe = None
        player = None
        player_lines: list[str] = []
        try:
            graph_run.start()
            probe = Probe(int(did))
            deadline = time.monotonic() + 180
            while not (probe.snapshot()["diagnosis_queue"] and probe.snapshot()["compression"]):
                if time.monotonic() > deadline or graph_run.alive() != list(graph_run.procs):
                    raise RuntimeError("graph did not come up (see the log)")
                time.sleep(0.5)
            event("graph up: " + ", ".join(f"{n} pid {p.popen.pid}"
                                           for n, p in graph_run.procs.items()))
            player = subprocess.Popen(
                [sys.executable, "-m", "mfdi_ros.bag_replay", args.bag, "--rate",
                 str(args.rate), "--loop", "--renumber", "--min-subscribers", "3",
                 "--wait-for-subscribers", "60", "--ros-args", "-r",
                 f"__node:=mfdi_{PLAYER}"], env=env, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True, bufsize=1)

            def read_player() -> None:
                assert player is not None and player.stdout is not None
                for line in player.stdout:
                    player_lines.append(line.rstrip("\n"))
                    log.write(f"[{PLAYER}] {line}")
            reader = threading.Thread(target=read_player, daemon=True)
            reader.start()
            t_play = time.monotonic()
            event(f"player started (pid {player.pid}): {info['path']} at {args.rate:g}x, "
                  "loop, renumber")
            pids = {n: p.popen.pid for n, p in graph_run.procs.items()}
            pids[PLAYER] = player.pid
            ps = {n: psutil.Process(pid) for n, pid in pids.items()}
            end_t = t_play + 60.0 * args.minutes
            next_sample = time.monotonic()
            died: list[str] = []
            while True:
                now = time.monotonic()
                gone = [n for n, p in graph_run.procs.items() if p.popen.poll() is not None]
                if player.poll() is not None:
                    gone.append(PLAYER)
                if gone:
                    died = gone
                    event(f"process(es) exited during the soak: {', '.join(gone)}")
                    break
                if now >= next_sample or now >= end_t:
                    snap = probe.snapshot()
                    procs = {}
                    for name, pr in ps.items():
                        row = _proc_mem(pr.pid)
                        try:
                            ct = pr.cpu_times()
                            row["cpu_s"] = round(ct.user + ct.system, 1)
                        except psutil.Error:
                            pass
                        procs[name] = row
                    with probe.lock:
                        first = probe.first_estimate_t
                    if doc.get("warmup_t_s") is None and (
                            first is not None or now - t_play >= args.warmup_s):
                        doc["warmup_t_s"] = round(now - t0, 1)
                        event("warm-up over (" + ("first FaultEstimate received" if first
                                                  is not None else f"{args.warmup_s:g} s "
                                                  "without a FaultEstimate") + ")")
                    doc["samples"].append({
                        "t_s": round(now - t0, 1), "replay_s": round(now - t_play, 1),
                        "loadavg": [round(x, 2) for x in os.getloadavg()],
                        "processes": procs, **snap})
                    doc["summary"] = _summary(doc)
                    _write(out_path, doc)
                    q = snap["diagnosis_queue"]
                    event(f"sample: received {q.get('received')} diagnosed "
                          f"{q.get('diagnosed')} skipped {q.get('skipped')}, load "
                          f"{os.getloadavg()[0]:.1f}, RSS " + ", ".join(
                              f"{n} {p.get('rss_mb', '-')}" for n, p in procs.items()))
                    next_sample += args.sample_s
                if now >= end_t:
                    break
                time.sleep(0.2)
            # stop the player, let the graph drain, take the final counters
            if player.poll() is None:
                player.send_signal(signal.SIGINT)
            try:
                player.wait(20)
            except subprocess.TimeoutExpired:
                player.kill()
                player.wait(5)
            reader.join(timeout=5)
            doc["player"] = {"exit_code": player.returncode, "summary": next(
                (ln for ln in reversed(player_lines) if ln.startswith("replayed ")), None)}
            summ = doc["player"]["summary"]
            if summ:
                parts = summ.split()
                doc["player"]["published"] = int(parts[1])
                doc["player"]["passes"] = int(parts[3].strip("("))
            event(f"player stopped: {summ}")
            t_stop = time.monotonic()
            time.sleep(args.drain_s)
            fresh = probe.fresh_status_after(t_stop + args.drain_s, 10.0)
            final = probe.snapshot()
            doc["final"] = {"status_fresh": fresh, **final}
            doc["counts"] = _final_counts(doc, final)
            doc["died"] = died
        finally:
            if player is not None and player.poll() is None:
                player.kill()
            codes = graph_run.stop()
            doc["exit_codes"] = codes
            if probe is not None:
                probe.close()
            doc["machine"]["loadavg_end"] = os.getloadavg()
            doc["wall_s"] = round(time.monotonic() - t0, 1)
            doc["summary"] = _summary(doc)
            doc["complete"] = "counts" in doc
            _write(out_path, doc)
    c = doc.get("counts", {})
    growth = doc["summary"].get("max_rss_growth_pct")
    # every manoeuvre the compression node published reached the diagnosis node, and each one
    # it received is in exactly one bucket (diagnosed, failed, skipped, queued, in progress)
    counted = (c.get("manoeuvres", {}).get("balanced") is True and c.get(
        "lost_messages", {}).get("compressed_compression_to_diagnosis") == 0)
    doc["done_when"] = {
        "no_node_died": not doc.get("died") and all(v == 0 for v in codes.values()),
        "rss_growth_below_10_pct": growth is not None and growth < 10.0,
        "every_skip_counted": counted}
    ok = bool(doc["complete"]) and all(doc["done_when"].values())
    _write(out_path, doc)
    print(json.dumps({k: doc.get(k) for k in ("benchmark", "command", "git", "minutes", "rate",
                                              "wall_s", "machine", "player", "counts",
                                              "summary", "exit_codes", "died", "done_when")},
                     indent=1))
    code = 0 if ok else 1
    return code


if __name__ == "__main__":
    sys.exit(main())
