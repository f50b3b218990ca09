"""mfdi_msgs over real DDS between two OS processes, and an EvaluateModel round trip.

FaultEstimate carries the uncertainty fields (k_std, 95 % interval, adequacy, and a NaN
adequacy when unknown); EvaluateModel carries per-row switching realisations (the peer adds
each row's realisation to its values)."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import pytest
from mfdi_msgs.msg import CompressedSignal, FaultEstimate, StatorCurrents
from mfdi_msgs.srv import EvaluateModel
from rclpy.executors import SingleThreadedExecutor

from mfdi_ros.testing import spin_until

PEER = os.path.join(os.path.dirname(__file__), "echo_peer.py")


def _samples():
    sc = StatorCurrents()
    sc.header.stamp.sec, sc.header.stamp.nanosec = 12, 345
    sc.header.frame_id = "ema"
    sc.manoeuvre_id, sc.first_sample, sc.sample_rate_hz = 7, 50, 2000.0
    sc.manoeuvre, sc.total_samples = "default@1", 1200
    sc.phase_a, sc.phase_b, sc.phase_c = [1.5, -2.0], [0.25, 3.0], [-1.75, -1.0]
    sc.equivalent_current = [1.75, -3.0]
    sc.position_command, sc.position = [0.0, 0.087], [0.0, 0.05]
    cs = CompressedSignal(manoeuvre_id=7, map_id="abc123", parameter_hash="9f" * 32,
                          sample_indices=[3, 99, 1000], values=[0.5, -1.25, 2.0])
    fe = FaultEstimate(manoeuvre_id=7, map_id="abc123", parameter_hash="9f" * 32,
                       names=["friction", "backlash"], k=[0.3, 0.01],
                       discrepancy=0.02, method="NM-MFEI", evaluations=[40, 306],
                       model_cost_s=1.5, elapsed_s=3.25, converged=True,
                       k_std=[0.0125, 0.25], k_low=[0.2755, 0.0], k_high=[0.3245, 0.5],
                       adequacy=1.0625, adequacy_p_value=0.375)
    return {StatorCurrents: sc, CompressedSignal: cs, FaultEstimate: fe}


def _unknown_adequacy():
    """The paper's scheme alone: empty uncertainty fields, adequacy NaN."""
    return FaultEstimate(manoeuvre_id=8, names=["friction"], k=[0.5], method="EGO",
                         adequacy=float("nan"), adequacy_p_value=float("nan"))


def _fields(msg):
    out = {}
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            value = _fields(value)
        elif not isinstance(value, (str, bytes, int, float, bool)):
            value = list(value)
        out[name] = value
    return out


@pytest.fixture
def echo_peer(ros_env):
    proc = subprocess.Popen([sys.executable, PEER], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    yield proc
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    assert proc.returncode == 0, proc.stdout.read()


def test_each_message_and_service_cross_process(peer_context, echo_peer):
    import rclpy

    node = rclpy.create_node("interface_probe", context=peer_context)
    executor = SingleThreadedExecutor(context=peer_context)
    executor.add_node(node)
    try:
        samples = _samples()
        received = {}
        pubs = {}
        for cls in samples:
            name = cls.__name__
            pubs[cls] = node.create_publisher(cls, f"/echo/in/{name}", 10)
            node.create_subscription(cls, f"/echo/out/{name}",
                                     lambda m, c=cls: received.setdefault(c, m), 10)
        # discovery of the peer's subscriptions and publishers (separate process)
        assert spin_until(executor, lambda: all(
            p.get_subscription_count() > 0 for p in pubs.values()), 20.0), "peer not discovered"
        deadline = time.monotonic() + 20.0
        while len(received) < len(samples) and time.monotonic() < deadline:
            for cls, msg in samples.items():
                if cls not in received:
                    pubs[cls].publish(msg)
            spin_until(executor, lambda: len(received) == len(samples), 0.5)
        assert set(received) == set(samples)
        for cls, msg in samples.items():
            assert _fields(received[cls]) == _fields(msg), cls.__name__
        fe = received[FaultEstimate]
        assert list(fe.k_std) == [0.0125, 0.25] and list(fe.k_high) == [0.3245, 0.5]
        assert fe.adequacy == 1.0625 and fe.adequacy_p_value == 0.375
        # NaN (unknown adequacy) and empty arrays travel too
        del received[FaultEstimate]
        blank = _unknown_adequacy()
        deadline = time.monotonic() + 20.0
        while FaultEstimate not in received and time.monotonic() < deadline:
            pubs[FaultEstimate].publish(blank)
            spin_until(executor, lambda: FaultEstimate in received, 0.5)
        got = received[FaultEstimate]
        assert got.manoeuvre_id == 8 and math.isnan(got.adequacy)
        assert math.isnan(got.adequacy_p_value) and len(got.k_std) == 0 == len(got.k_low)

        client = node.create_client(EvaluateModel, "/echo/evaluate")
        assert client.wait_for_service(timeout_sec=20.0)
        for map_id, ok in (("test-map", True), ("other", False)):
            future = client.call_async(EvaluateModel.Request(k=[0.1] * 7 + [0.2] * 7,
                                                             map_id=map_id))
            assert spin_until(executor, future.done, 10.0)
            response = future.result()
            assert response.success is ok
            if ok:
                assert list(response.values) == pytest.approx([0.2] * 7 + [0.4] * 7)
            else:
                assert "unknown map_id" in response.message
        future = client.call_async(EvaluateModel.Request(k=[0.1] * 7 + [0.2] * 7,
                                                         map_id="test-map",
                                                         realisations=[3, 2**40]))
        assert spin_until(executor, future.done, 10.0)
        response = future.result()
        assert response.success
        assert list(response.values) == pytest.approx([3.2] * 7 + [0.4 + 2**40] * 7)
    finally:
        executor.shutdown()
        node.destroy_node()
