"""Bags on the live graph: replay (``bag_replay`` console script) of a bag written by the
independent rosbags library, recording with correct offered QoS, the live → record → replay 5×
round trip through the real ``compression`` node, and bad input of record/replay.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from mfdi_msgs.msg import CompressedSignal, FaultEstimate, StatorCurrents
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosgraph_msgs.msg import Clock

from mfdi_core import interfaces
from mfdi_core.bags import bagfile, rosbag
from mfdi_core.bags.stream import chunk_signal
from mfdi_ros import topics
from mfdi_ros.testing import activated, spin_until
from mfdi_ros.topics import (
    COMPRESSED,
    COMPRESSED_QOS,
    FAULT_ESTIMATE,
    FAULT_ESTIMATE_QOS,
    STATOR_CURRENTS,
    STATOR_CURRENTS_QOS,
)

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
RATE = 2000.0
T0 = 1_735_689_600 * 10**9


def _chunks(mid: int = 7, n: int = 1200, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    sig = {"current": rng.normal(size=n), "phase_currents": rng.normal(size=(n, 3)),
           "position_command": np.sin(t), "position": np.cos(t)}
    return chunk_signal(sig, 50, manoeuvre_id=mid, sample_rate_hz=RATE, manoeuvre="default@1",
                        start_ns=T0)


def _rosbags_write(path: Path, chunks) -> None:
    """A bag written by rosbags alone, with the mfdi_msgs definitions from msg_defs/."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.ROS2_JAZZY)
    for f in (REPO / "msg_defs" / "msg").glob("*.msg"):
        ts.register(get_types_from_msg(f.read_text(), f"mfdi_msgs/msg/{f.stem}"))
    msg_t = ts.types["mfdi_msgs/msg/StatorCurrents"]
    h, tm = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        offered = [rosbag.bag_qos(interfaces.STATOR_CURRENTS_QOS)]
        conn = w.add_connection(STATOR_CURRENTS, msg_t.__msgtype__, typestore=ts,
                                offered_qos_profiles=offered)
        for c in chunks:
            sec, nsec = divmod(c.stamp_ns, 10**9)
            m = msg_t(header=h(stamp=tm(sec=sec, nanosec=nsec), frame_id="bench"),
                      manoeuvre_id=c.manoeuvre_id, first_sample=c.first_sample,
                      sample_rate_hz=c.sample_rate_hz, manoeuvre=c.manoeuvre,
                      total_samples=c.total_samples,
                      **{k: np.asarray(v, np.float32) for k, v in c.arrays().items()})
            w.write(conn, c.stamp_ns, ts.serialize_cdr(m, conn.msgtype))


def _read_bag(path: Path) -> dict[str, list]:
    """topic -> [(log_time, decoded message)], decoded by rosbags from the bag's definitions."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    out: dict[str, list] = {}
    with Reader(path) as r:
        for c in r.connections:
            if c.msgtype not in ts.types:
                ts.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, ts.deserialize_cdr(raw, conn.msgtype)))
    return out


def _popen(argv: list[str], env: dict) -> subprocess.Popen:
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def _finish(proc: subprocess.Popen, timeout: float = 20.0) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"{proc.args} did not finish:\n{out}")
    return proc.returncode, out


@pytest.mark.parametrize("topic", sorted(interfaces.TOPICS))
def test_rclpy_profiles_and_bag_records_match_the_interface_table(topic):
    """``mfdi_ros.topics`` (rclpy) and ``rosbag.bag_qos`` (rosbags) render the one table."""
    _, spec = interfaces.TOPICS[topic]
    by_topic = {STATOR_CURRENTS: topics.STATOR_CURRENTS_QOS, COMPRESSED: topics.COMPRESSED_QOS,
                FAULT_ESTIMATE: topics.FAULT_ESTIMATE_QOS,
                topics.DIAGNOSTICS: topics.DIAGNOSTICS_QOS}
    for q in (by_topic[topic], topics.qos_profile(spec)):
        assert q.depth == spec.depth
        assert q.reliability == (ReliabilityPolicy.RELIABLE if spec.reliable
                                 else ReliabilityPolicy.BEST_EFFORT)
        assert q.durability == (DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                                else DurabilityPolicy.VOLATILE)
        assert q.history == (HistoryPolicy.KEEP_ALL if spec.keep_all else HistoryPolicy.KEEP_LAST)
    b = rosbag.bag_qos(spec)
    rq = by_topic[topic]
    assert b.depth == rq.depth
    assert b.reliability.value == int(rq.reliability)
    assert b.durability.value == int(rq.durability)
    assert b.history.value == int(rq.history)


def test_topic_names_are_the_interface_table():
    assert (STATOR_CURRENTS, COMPRESSED, FAULT_ESTIMATE, topics.DIAGNOSTICS) == tuple(
        interfaces.TOPICS)
    assert topics.MODEL_SERVICE is interfaces.MODEL_SERVICE


def test_rosbags_bag_replays_with_timing_and_clock(tmp_path, peer_context, ros_env):
    chunks = _chunks()
    _rosbags_write(tmp_path / "ext", chunks)
    node = rclpy.create_node("probe", context=peer_context)
    got: list[tuple[float, StatorCurrents]] = []
    clocks: list[int] = []
    node.create_subscription(StatorCurrents, STATOR_CURRENTS,
                             lambda m: got.append((time.monotonic(), m)), STATOR_CURRENTS_QOS)
    node.create_subscription(Clock, "/clock",
                             lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec), 10)
    ex = SingleThreadedExecutor(context=peer_context)
    ex.add_node(node)
    proc = _popen([str(BIN / "bag_replay"), str(tmp_path / "ext"), "--rate", "2", "--clock"],
                  ros_env)
    try:
        assert spin_until(ex, lambda: len(got) == len(chunks) or proc.poll() is not None, 20.0)
        spin_until(ex, lambda: bool(clocks) and clocks[-1] >= chunks[-1].stamp_ns, 2.0)
    finally:
        rc, out = _finish(proc)
        ex.shutdown()
        node.destroy_node()
    assert rc == 0, out
    assert "replayed 24 messages" in out
    assert len(got) == len(chunks)
    for (_, msg), c in zip(got, chunks, strict=True):
        assert (msg.manoeuvre_id, msg.first_sample, msg.manoeuvre) == (7, c.first_sample,
                                                                       "default@1")
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == c.stamp_ns
        for name, arr in c.arrays().items():
            np.testing.assert_array_equal(np.asarray(getattr(msg, name)),
                                          np.asarray(arr, np.float32))
    # the pacing is the player's: its own wall time for the bag at rate 2 (what a receiver sees
    # also depends on when its side of DDS discovery matched the writer: a reader matched after
    # the last message gets them all at once from the reliable writer's history)
    bag_span = (chunks[-1].stamp_ns - chunks[0].stamp_ns) / 1e9  # 0.575 s
    played = re.search(r"in ([0-9.]+) s wall, bag span ([0-9.]+) s", out)
    assert played, out
    assert float(played.group(2)) == pytest.approx(bag_span, abs=1e-3)
    assert 0.9 * bag_span / 2 < float(played.group(1)) < 1.8 * bag_span / 2, out
    assert clocks and max(clocks) == chunks[-1].stamp_ns
    assert min(clocks) >= chunks[0].stamp_ns and clocks == sorted(clocks)


def test_record_keeps_values_and_offered_qos(tmp_path, peer_context, ros_env):
    node = rclpy.create_node("talker", context=peer_context)
    pub = node.create_publisher(StatorCurrents, STATOR_CURRENTS, STATOR_CURRENTS_QOS)
    pub_est = node.create_publisher(FaultEstimate, FAULT_ESTIMATE, FAULT_ESTIMATE_QOS)
    from mfdi_ros.node_common import chunk_to_msg

    chunks = _chunks(mid=3)[:10]
    out_dir = tmp_path / "rec"
    proc = _popen([str(BIN / "mfdi"), "bag", "record", str(out_dir), "--topics",
                   STATOR_CURRENTS, FAULT_ESTIMATE, "--max-messages", "11"], ros_env)
    try:
        assert spin_until(_Ex(node), lambda: pub.get_subscription_count() > 0
                          and pub_est.get_subscription_count() > 0, 20.0)
        for c in chunks:
            pub.publish(chunk_to_msg(c))
        est = FaultEstimate(manoeuvre_id=3, names=["friction"], k=[0.25], method="NM-MFEI",
                            evaluations=[10, 2], converged=True, k_std=[0.03125],
                            k_low=[0.1875], k_high=[0.3125], adequacy=1.25,
                            adequacy_p_value=0.0625)
        pub_est.publish(est)
        rc, out = _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
    assert rc == 0, out
    assert "recorded 11 messages" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]  # no partial dir left
    data = _read_bag(out_dir)
    assert [m.first_sample for _, m in data[STATOR_CURRENTS]] == [c.first_sample for c in chunks]
    for (_, m), c in zip(data[STATOR_CURRENTS], chunks, strict=True):
        np.testing.assert_array_equal(m.phase_c, np.asarray(c.phase_c, np.float32))
    (_, e), = data[FAULT_ESTIMATE]
    assert list(e.k) == [0.25] and e.method == "NM-MFEI" and e.converged
    assert list(e.k_std) == [0.03125] and list(e.k_low) == [0.1875]  # decoded by rosbags
    assert list(e.k_high) == [0.3125] and (e.adequacy, e.adequacy_p_value) == (1.25, 0.0625)
    with Reader(out_dir) as r:
        qos = {c.topic: c.ext.offered_qos_profiles for c in r.connections}
    (qs,), (qe,) = qos[STATOR_CURRENTS], qos[FAULT_ESTIMATE]
    assert (qs.reliability.name, qs.durability.name) == ("RELIABLE", "VOLATILE")
    assert (qe.reliability.name, qe.durability.name) == ("RELIABLE", "TRANSIENT_LOCAL")


class _Ex:
    """spin_until adaptor for one node on its own executor."""

    def __init__(self, node):
        self.ex = SingleThreadedExecutor(context=node.context)
        self.ex.add_node(node)

    def spin_once(self, timeout_sec: float) -> None:
        self.ex.spin_once(timeout_sec=timeout_sec)


def test_killed_recorder_leaves_no_complete_looking_bag(tmp_path, peer_context, ros_env):
    node = rclpy.create_node("talker2", context=peer_context)
    pub = node.create_publisher(StatorCurrents, STATOR_CURRENTS, STATOR_CURRENTS_QOS)
    from mfdi_ros.node_common import chunk_to_msg

    proc = _popen([sys.executable, "-m", "mfdi_ros.bag_record", str(tmp_path / "rec"),
                   "--topics", STATOR_CURRENTS], ros_env)
    try:
        assert spin_until(_Ex(node), lambda: pub.get_subscription_count() > 0, 20.0)
        for c in _chunks()[:5]:
            pub.publish(chunk_to_msg(c))
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
    assert not (tmp_path / "rec").exists()
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert all(name.startswith(".rec.partial-") for name in leftovers), leftovers
    # and SIGINT finishes a bag cleanly
    proc = _popen([sys.executable, "-m", "mfdi_ros.bag_record", str(tmp_path / "rec2")],
                  ros_env)
    node = rclpy.create_node("talker3", context=peer_context)
    pub = node.create_publisher(StatorCurrents, STATOR_CURRENTS, STATOR_CURRENTS_QOS)
    try:
        assert spin_until(_Ex(node), lambda: pub.get_subscription_count() > 0, 20.0)
        for c in _chunks()[:5]:
            pub.publish(chunk_to_msg(c))
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        rc, out = _finish(proc)
    finally:
        node.destroy_node()
    assert rc == 0, out
    assert len(bagfile.read_stator_chunks(tmp_path / "rec2").chunks) == 5


def test_live_run_recorded_then_replayed_at_5x_gives_same_compressed_signal(
        tmp_path, peer_context, ros_env):
    """Record a live simulator → compression run; replay its currents at 5× into a fresh
    compression node; the compressed signal must equal the live one."""
    from mfdi_ros.bag_record import BagRecorderNode
    from mfdi_ros.compression import CompressionNode
    from mfdi_ros.ema_simulator import EmaSimulatorNode

    ctx = peer_context
    sim = activated(EmaSimulatorNode(context=ctx, parameter_overrides=[
        Parameter("fault", value=[0.3, 0.2, 0.0, 0.4, 0.0, 0.0, 0.0]),
        Parameter("noise_std", value=0.05), Parameter("seed", value=11),
        Parameter("rate_factor", value=1.0), Parameter("wait_for_subscriber_s", value=10.0)]))
    comp = activated(CompressionNode(context=ctx))
    rec = BagRecorderNode(str(tmp_path / "live"), topics=[STATOR_CURRENTS, COMPRESSED],
                          context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    for n in (sim, comp, rec):
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: comp.count_publishers(STATOR_CURRENTS) > 0
                          and rec._subs[STATOR_CURRENTS].get_publisher_count() > 0, 10.0)
        assert sim.start_manoeuvre()[0]
        assert spin_until(ex, lambda: rec.writer.topics.get(COMPRESSED, 0) >= 1, 30.0), \
            rec.writer.topics
    finally:
        sim.close()
        ex.shutdown()
        summary = rec.finish()
        for n in (sim, comp, rec):
            n.destroy_node()
    assert "/ema/stator_currents 24" in summary, summary
    live = _read_bag(tmp_path / "live")
    (_, live_sig), = live[COMPRESSED]
    live_times = [t for t, _ in live[STATOR_CURRENTS]]
    live_span = (live_times[-1] - live_times[0]) / 1e9

    # replay the recorded currents at 5x into a fresh compression node
    comp2 = activated(CompressionNode(context=ctx, node_name="mfdi_compression_replay"))
    probe = rclpy.create_node("probe_rt", context=ctx)
    outs: list[CompressedSignal] = []
    arrivals: list[float] = []
    probe.create_subscription(CompressedSignal, COMPRESSED, outs.append, COMPRESSED_QOS)
    probe.create_subscription(StatorCurrents, STATOR_CURRENTS,
                              lambda _m: arrivals.append(time.monotonic()), STATOR_CURRENTS_QOS)
    ex2 = SingleThreadedExecutor(context=ctx)
    ex2.add_node(comp2)
    ex2.add_node(probe)
    proc = _popen([str(BIN / "mfdi"), "bag", "replay", str(tmp_path / "live"), "--rate", "5",
                   "--topics", STATOR_CURRENTS], ros_env)
    try:
        assert spin_until(ex2, lambda: bool(outs) or proc.poll() is not None, 30.0)
        spin_until(ex2, lambda: bool(outs), 5.0)
    finally:
        rc, out = _finish(proc)
        ex2.shutdown()
        comp2.destroy_node()
        probe.destroy_node()
    assert rc == 0, out
    assert len(outs) == 1, out
    sig = outs[0]
    assert sig.manoeuvre_id == live_sig.manoeuvre_id
    assert sig.map_id == live_sig.map_id
    np.testing.assert_array_equal(np.asarray(sig.sample_indices), live_sig.sample_indices)
    np.testing.assert_array_equal(np.asarray(sig.values), live_sig.values)
    replay_span = arrivals[-1] - arrivals[0]
    assert len(arrivals) == 24
    assert live_span / 10 < replay_span < live_span / 2.5, (live_span, replay_span)


def test_replay_bad_input(tmp_path, capsys):
    from mfdi_core.cli import main as cli_main

    code = cli_main(["bag", "replay", str(tmp_path / "missing")])
    err = capsys.readouterr().err
    assert code == 2
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "missing" in lines[0] and "not found" in lines[0]
    # a type whose definition the bag stores but whose package is not installed
    with rosbag.BagWriter(tmp_path / "acme") as w:
        w.add_topic("/acme", "acme_msgs/msg/Foo", msgdef="int32 x\n", rihs01="RIHS01_" + "0" * 64)
        w.write_raw("/acme", 5, b"\0\1\0\0\7\0\0\0")
    code = cli_main(["bag", "replay", str(tmp_path / "acme"), "--wait-for-subscribers", "0"])
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip() and "mfdi bag replay" in x]
    assert code == 2 and len(lines) == 1
    assert "acme_msgs/msg/Foo" in lines[0] and "not installed" in lines[0]
    # a StatorCurrents definition without a field of the published contract (here position):
    # neither raw replay nor conversion is possible, one line says so (bags of the published
    # contract itself are converted: tests/ros/test_bench_replay.py)
    text = "\n".join(x for x in (REPO / "msg_defs/msg/StatorCurrents.msg").read_text().splitlines()
                     if not x.startswith(("string manoeuvre", "uint32 total_samples",
                                          "float32[] position ")))
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(text, "mfdi_msgs/msg/StatorCurrents"))
    with rosbag.BagWriter(tmp_path / "old", ts=ts) as w:
        w.add_topic(STATOR_CURRENTS, "mfdi_msgs/msg/StatorCurrents")
        w.write(STATOR_CURRENTS, 5, ts.types["mfdi_msgs/msg/StatorCurrents"](
            header=ts.types["std_msgs/msg/Header"](
                stamp=ts.types["builtin_interfaces/msg/Time"](sec=0, nanosec=5), frame_id=""),
            manoeuvre_id=1, first_sample=0, sample_rate_hz=RATE,
            **{k: np.zeros(2, np.float32) for k in ("phase_a", "phase_b", "phase_c",
                                                    "equivalent_current", "position_command")}))
    code = cli_main(["bag", "replay", str(tmp_path / "old"), "--wait-for-subscribers", "0"])
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.strip() and "mfdi bag replay" in x]
    assert code == 2 and len(lines) == 1 and "differs from the installed one" in lines[0]
    assert "cannot be converted" in lines[0] and "position" in lines[0]


def test_record_to_existing_directory_fails(tmp_path, ros_env):
    (tmp_path / "busy").mkdir()
    proc = _popen([str(BIN / "mfdi"), "bag", "record", str(tmp_path / "busy"),
                   "--duration", "0.1"], dict(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF"))
    rc, out = _finish(proc)
    assert rc == 2 and "already exists" in out
    assert os.listdir(tmp_path / "busy") == []
