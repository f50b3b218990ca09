"""Replay of a bag of the published contract (``StatorCurrents`` without the mfdi additions
``manoeuvre`` and ``total_samples``, written by ``rosbags`` with that original definition): the
player converts each message on the fly and subscribers of the installed type receive it with
``manoeuvre`` and ``total_samples`` filled from the profile (patterns of ``test_bag_ros.py``).
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from mfdi_msgs.msg import StatorCurrents
from rclpy.executors import SingleThreadedExecutor
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from mfdi_ros.testing import spin_until
from mfdi_ros.topics import STATOR_CURRENTS, STATOR_CURRENTS_QOS

BIN = Path(sys.executable).parent
RATE = 2000.0
T0 = 1_700_000_000 * 10**9

ORIGINAL = """\
std_msgs/Header header
uint32 manoeuvre_id
uint32 first_sample
float64 sample_rate_hz
float32[] phase_a
float32[] phase_b
float32[] phase_c
float32[] equivalent_current
float32[] position_command
float32[] position
"""
ARRAYS = ("phase_a", "phase_b", "phase_c", "equivalent_current", "position_command", "position")


def _write_original(path: Path, manoeuvres: list[tuple[int, int]], chunk: int = 100,
                    custom_data: dict[str, str] | None = None) -> list[dict]:
    """A bench logger's bag with the ORIGINAL definition; returns the messages as dicts."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg(ORIGINAL, "mfdi_msgs/msg/StatorCurrents"))
    msg_t = ts.types["mfdi_msgs/msg/StatorCurrents"]
    hdr, tm = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    rng = np.random.default_rng(3)
    sent: list[dict] = []
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for key, value in (custom_data or {}).items():
            w.set_custom_data(key, value)
        conn = w.add_connection(STATOR_CURRENTS, msg_t.__msgtype__, typestore=ts)
        for i, (mid, n) in enumerate(manoeuvres):
            for first in range(0, n, chunk):
                stamp = T0 + i * 700_000_000 + int(round(first * 1e9 / RATE))
                arrays = {k: rng.normal(size=min(chunk, n - first)).astype(np.float32)
                          for k in ARRAYS}
                sec, nsec = divmod(stamp, 10**9)
                m = msg_t(header=hdr(stamp=tm(sec=sec, nanosec=nsec), frame_id="bench"),
                          manoeuvre_id=mid, first_sample=first, sample_rate_hz=RATE, **arrays)
                w.write(conn, stamp, ts.serialize_cdr(m, conn.msgtype))
                sent.append({"stamp": stamp, "manoeuvre_id": mid, "first_sample": first,
                             **arrays})
    return sent


def _replay(path: Path, peer_context, ros_env, n: int) -> tuple[int, str, list]:
    node = rclpy.create_node("probe", context=peer_context)
    got: list[StatorCurrents] = []
    node.create_subscription(StatorCurrents, STATOR_CURRENTS, got.append, STATOR_CURRENTS_QOS)
    ex = SingleThreadedExecutor(context=peer_context)
    ex.add_node(node)
    proc = subprocess.Popen([str(BIN / "bag_replay"), str(path), "--rate", "5"], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert spin_until(ex, lambda: len(got) >= n or proc.poll() is not None, 30.0)
        spin_until(ex, lambda: len(got) >= n, 2.0)
    finally:
        try:
            out, _ = proc.communicate(timeout=20.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            pytest.fail(f"bag_replay did not finish:\n{out}")
        ex.shutdown()
        node.destroy_node()
    return proc.returncode, out, got


def test_published_contract_bag_replays_as_the_current_type(tmp_path, peer_context, ros_env):
    # two whole default@1 manoeuvres and a truncated one: every message is converted as it is
    sent = _write_original(tmp_path / "bench", [(1, 1200), (2, 1200), (3, 300)])
    rc, out, got = _replay(tmp_path / "bench", peer_context, ros_env, len(sent))
    assert rc == 0, out
    assert "converting each message to the installed type with manoeuvre default@1" in out
    assert f"replayed {len(sent)} messages" in out
    assert len(got) == len(sent) == 27
    for msg, want in zip(got, sent, strict=True):
        assert (msg.manoeuvre_id, msg.first_sample) == (want["manoeuvre_id"],
                                                        want["first_sample"])
        assert (msg.manoeuvre, msg.total_samples, msg.sample_rate_hz) == ("default@1", 1200,
                                                                          RATE)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == want["stamp"]
        assert msg.header.frame_id == "bench"
        for name in ARRAYS:
            np.testing.assert_array_equal(np.asarray(getattr(msg, name)), want[name])


def test_profile_named_by_the_bag_is_used(tmp_path, peer_context, ros_env):
    sent = _write_original(tmp_path / "chirp", [(5, 2000)],
                           custom_data={"mfdi.manoeuvre": "chirp"})
    t0 = time.monotonic()
    rc, out, got = _replay(tmp_path / "chirp", peer_context, ros_env, len(sent))
    assert rc == 0, out
    assert len(got) == len(sent) == 20, (out, time.monotonic() - t0)
    assert {(m.manoeuvre, m.total_samples) for m in got} == {("chirp@1", 2000)}


def test_replay_takes_a_manoeuvre_profile_option(capsys):
    """``mfdi bag replay --manoeuvre NAME``: the profile for published-contract messages; an
    unknown name is refused by the parser with the known ones listed."""
    import argparse

    import pytest

    from mfdi_ros.arguments import add_replay_arguments

    p = argparse.ArgumentParser(prog="replay")
    add_replay_arguments(p)
    args = p.parse_args(["bags/bench_unit", "--manoeuvre", "default"])
    assert args.manoeuvre and args.manoeuvre.startswith("default")
    assert p.parse_args(["bags/bench_unit"]).manoeuvre is None
    with pytest.raises(SystemExit):
        p.parse_args(["bags/bench_unit", "--manoeuvre", "no_such_profile"])
    assert "no_such_profile" in capsys.readouterr().err


def test_loop_renumber_gives_every_pass_fresh_manoeuvre_ids(tmp_path, peer_context, ros_env):
    """``--loop --renumber``: pass p adds p x (largest id of the bag) to manoeuvre_id, so that
    the compression node (which ignores an id it already completed) sees new manoeuvres; the
    samples are unchanged; SIGINT ends the loop with exit code 0 and the summary line."""
    import signal

    sent = _write_original(tmp_path / "bench", [(2, 300), (3, 300)])
    node = rclpy.create_node("probe", context=peer_context)
    got: list[StatorCurrents] = []
    node.create_subscription(StatorCurrents, STATOR_CURRENTS, got.append, STATOR_CURRENTS_QOS)
    ex = SingleThreadedExecutor(context=peer_context)
    ex.add_node(node)
    proc = subprocess.Popen([str(BIN / "bag_replay"), str(tmp_path / "bench"), "--rate", "10",
                             "--loop", "--renumber"], env=ros_env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        assert spin_until(ex, lambda: len(got) >= 3 * len(sent) or proc.poll() is not None,
                          30.0)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=20.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, out
    assert "fresh manoeuvre ids every pass" in out and "replayed" in out, out
    n = len(sent)
    for p in range(3):
        for msg, want in zip(got[p * n:(p + 1) * n], sent, strict=True):
            assert msg.manoeuvre_id == want["manoeuvre_id"] + 3 * p
            assert msg.first_sample == want["first_sample"]
            np.testing.assert_array_equal(np.asarray(msg.equivalent_current),
                                          want["equivalent_current"])


def test_min_subscribers_waits_for_that_many(tmp_path, peer_context, ros_env):
    """``--min-subscribers 2`` with one subscriber: the player waits ``--wait-for-subscribers``
    and says so, then plays; with 2 it would start as soon as both are matched."""
    sent = _write_original(tmp_path / "bench", [(1, 300)])
    node = rclpy.create_node("probe", context=peer_context)
    got: list[StatorCurrents] = []
    node.create_subscription(StatorCurrents, STATOR_CURRENTS, got.append, STATOR_CURRENTS_QOS)
    ex = SingleThreadedExecutor(context=peer_context)
    ex.add_node(node)
    t0 = time.monotonic()
    proc = subprocess.Popen([str(BIN / "bag_replay"), str(tmp_path / "bench"),
                             "--min-subscribers", "2", "--wait-for-subscribers", "3"],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        assert spin_until(ex, lambda: len(got) >= len(sent), 30.0)
        waited = time.monotonic() - t0
        out, _ = proc.communicate(timeout=20.0)
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, out
    assert "fewer than 2 subscribers for /ema/stator_currents after 3 s; playing anyway" in out
    assert waited >= 3.0
