"""In-process tests of the diagnosis node with real messages and real EvaluateModel services.

Model servers are real ``ModelServerNode`` instances in the same context; their model is the
in-process LF model (fast; with switching realisations, so the local stage runs on it), wrapped
to be slow or failing where the test needs it. Accuracy is not the point here (see
test_graph.py): budgets are small. The interval-based ``/diagnostics`` rules are tested with a
stand-in Diagnoser that returns a chosen result (the node, its messages and statuses are real).
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from mfdi_msgs.msg import CompressedSignal, FaultEstimate
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter

from mfdi_ros import diagnostics as diag
from mfdi_ros.node_common import as_array
from mfdi_ros.testing import Collector, wait_until
from mfdi_ros.topics import (
    COMPRESSED,
    COMPRESSED_QOS,
    DIAGNOSTICS,
    DIAGNOSTICS_QOS,
    FAULT_ESTIMATE,
    FAULT_ESTIMATE_QOS,
)

BUDGET = 4.0
LOCAL_BUDGET = 180
K_TRUE = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def core():
    from mfdi_core.compression import load_default_map
    from mfdi_core.ema import simulate
    from mfdi_core.fdi import in_process_models

    from mfdi_ros.model_server import make_model

    emap = load_default_map()
    lf = make_model(emap, "lf")
    assert np.array_equal(lf(K_TRUE[None]), in_process_models(emap)[0](K_TRUE[None]))
    ref = np.asarray(emap.transform(simulate(K_TRUE, fidelity="lf").current,
                                    manoeuvre=emap.manoeuvre,
                                    sample_rate_hz=emap.sample_rate_hz))
    return emap, lf, ref


class _Slow:
    def __init__(self, model, delay):
        self.model, self.delay = model, delay

    def __call__(self, K):
        time.sleep(self.delay)
        return self.model(K)


def _refuse(K):
    raise RuntimeError("injected model failure")


class Rig:
    """Diagnosis node + model servers + a probe, on one MultiThreadedExecutor thread."""

    def __init__(self, ctx, core, servers=("lf", "hf"), wrap=None, overrides=()):
        import rclpy

        from mfdi_ros.diagnosis import DiagnosisNode

        self.ctx, self.map, self.lf, self.ref = ctx, *core
        self.ex = MultiThreadedExecutor(num_threads=4, context=ctx)
        self.servers = {}
        self.wrap = wrap or {}
        for fid in servers:
            self.add_server(fid)
        self.node = DiagnosisNode(encoding_map=self.map, context=ctx, parameter_overrides=[
            Parameter("budget", value=BUDGET), Parameter("diagnostic_updater.period", value=0.2),
            Parameter("local_budget", value=LOCAL_BUDGET),
            Parameter("timeouts.discovery_s", value=0.2), *overrides])
        self.probe = rclpy.create_node("probe", context=ctx)
        self.est, self.diag = Collector(), Collector()
        self.probe.create_subscription(FaultEstimate, FAULT_ESTIMATE, self.est,
                                       FAULT_ESTIMATE_QOS)
        self.probe.create_subscription(DiagnosticArray, DIAGNOSTICS, self.diag, DIAGNOSTICS_QOS)
        self.pub = self.probe.create_publisher(CompressedSignal, COMPRESSED, COMPRESSED_QOS)
        self.ex.add_node(self.node)
        self.ex.add_node(self.probe)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()
        assert wait_until(lambda: self.pub.get_subscription_count() > 0, 5)

    def add_server(self, fid):
        from mfdi_ros.model_server import ModelServerNode

        model = self.wrap.get(fid, self.lf)
        node = ModelServerNode(encoding_map=self.map, model=model, context=self.ctx,
                               node_name=f"server_{fid}_{len(self.servers)}",
                               parameter_overrides=[Parameter("fidelity", value=fid),
                                                    Parameter("warm_up", value=False)])
        self.servers[fid] = node
        self.ex.add_node(node)
        return node

    def send(self, mid, map_id=None, values=None, indices=None):
        msg = CompressedSignal(manoeuvre_id=mid, map_id=map_id or self.map.map_id)
        msg.sample_indices = as_array("I", self.map.sample_indices if indices is None
                                      else indices)
        msg.values = as_array("d", self.ref if values is None else values)
        self.pub.publish(msg)

    def status(self, name):
        for arr in reversed(self.diag.msgs):
            for st in arr.status:
                if st.name == name:
                    return st
        return None

    def wait_status(self, name, level, text="", timeout=10):
        def ok():
            st = self.status(name)
            return st is not None and st.level == level and text in st.message
        return wait_until(ok, timeout)

    def estimates(self, mid):
        return [e for e in self.est.msgs if e.manoeuvre_id == mid]

    def close(self):
        self.node.close()
        self.ex.shutdown()
        self.thread.join(timeout=5)
        for n in [self.node, self.probe, *self.servers.values()]:
            n.destroy_node()


@pytest.fixture
def rig_factory(ros_context, core):
    rigs = []

    def make(**kw):
        r = Rig(ros_context, core, **kw)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


HEALTH = "mfdi_diagnosis: health"


def test_estimate_and_fault_mode_statuses(rig_factory):
    r = rig_factory()
    r.send(1)
    assert wait_until(lambda: r.estimates(1), 90)
    e = r.estimates(1)[0]
    assert list(e.names)[0] == "friction" and len(e.k) == 7
    assert e.method == "NM-MFEI" and len(e.evaluations) == 2 and e.elapsed_s > 0
    assert all(0.0 <= v <= 1.0 for v in e.k)
    # the local stage ran on the HF service (realisations): sd, 95 % interval, adequacy
    assert len(e.k_std) == len(e.k_low) == len(e.k_high) == 7
    assert all(lo <= v <= hi for lo, v, hi in zip(e.k_low, e.k, e.k_high, strict=True))
    assert np.isfinite(e.adequacy) and 0.0 <= e.adequacy_p_value <= 1.0
    assert r.node.last_result.local_evaluations > 0
    assert e.evaluations[1] >= r.node.last_result.local_evaluations
    assert r.servers["hf"].realisation_vectors > 0
    assert wait_until(lambda: r.status("mfdi: friction") is not None, 5)
    levels = r.node.fault_levels(e.k, e.k_std, e.k_low)
    for name, lvl in zip(e.names, levels, strict=True):
        assert r.wait_status(f"mfdi: {name}", lvl, "k=")
    st = r.status("mfdi: friction")
    assert {kv.key for kv in st.values} >= {"k", "k_std", "k_low", "k_high", "identifiable",
                                            "manoeuvre_id", "discrepancy"}
    assert r.status("mfdi: model adequacy") is not None
    assert r.wait_status(HEALTH, diag.OK)
    assert r.wait_status("mfdi_diagnosis: model_service_hf", diag.OK, "reachable")


@pytest.mark.parametrize("kw, reason", [
    (dict(map_id="0123456789abcdef"), "foreign map_id"),
    (dict(indices=np.arange(5)), "sample_indices"),
    (dict(values=np.zeros(3)), "values for"),
    (dict(values=np.full(40, np.nan)), "NaN"),
])
def test_bad_compressed_signal_rejected_next_processed(rig_factory, core, kw, reason):
    r = rig_factory()
    if "values" in kw and kw["values"].size == 40:
        kw["values"] = np.full(len(core[0].sample_indices), np.nan)
    r.send(7, **kw)
    assert r.wait_status(HEALTH, diag.WARN, reason)
    assert r.node.rejected == 1
    r.send(8)
    assert wait_until(lambda: r.estimates(8), 90)
    assert not r.estimates(7)


def test_absent_model_services_report_error_then_recover(rig_factory):
    r = rig_factory(servers=())
    assert r.wait_status(HEALTH, diag.ERROR, "no model service reachable")
    r.send(11)
    assert wait_until(lambda: r.node.failed == 1 or r.estimates(11), 60)
    assert not r.estimates(11)
    assert r.wait_status(HEALTH, diag.ERROR, "absent")
    assert r.wait_status("mfdi_diagnosis: model_service_lf", diag.WARN, "no server")
    # servers come up: the same node diagnoses the next manoeuvre
    r.add_server("lf")
    r.add_server("hf")
    assert wait_until(lambda: r.node.models[1].available(), 10)
    r.send(12)
    assert wait_until(lambda: r.estimates(12), 90)
    assert r.wait_status(HEALTH, diag.OK)


def test_slow_hf_times_out_and_lf_carries_on(rig_factory, core):
    r = rig_factory(wrap={"hf": _Slow(core[1], 1.5)},
                    overrides=[Parameter("timeouts.hf_per_vector_s", value=0.05),
                               Parameter("timeouts.base_s", value=0.2)])
    r.send(21)
    # while the diagnosis runs the executor still serves: /diagnostics says "diagnosing"
    assert r.wait_status(HEALTH, diag.OK, "diagnosing manoeuvre 21", timeout=30)
    assert wait_until(lambda: r.estimates(21) or r.node.failed, 120)
    hf = r.node.models[1]
    assert hf.failures >= 1 and "timed out" in (hf.last_error or "timed out")
    if r.estimates(21):  # the diagnosis continued with the LF model
        e = r.estimates(21)[0]
        assert e.evaluations[0] > 0
        assert r.wait_status(HEALTH, diag.WARN, "failed model calls")
    else:
        assert r.wait_status(HEALTH, diag.ERROR, "timed out")


def test_hf_refusing_requests(rig_factory):
    r = rig_factory(wrap={"hf": _refuse})
    r.send(31)
    assert wait_until(lambda: r.estimates(31) or r.node.failed, 90)
    hf = r.node.models[1]
    assert hf.failures >= 1
    assert r.wait_status("mfdi_diagnosis: model_service_hf", diag.WARN, "refused") or \
        r.node.models[1].last_error == ""
    if r.estimates(31):
        assert r.wait_status(HEALTH, diag.WARN, "hf:")
    else:
        assert r.wait_status(HEALTH, diag.ERROR, "injected model failure")


@pytest.mark.parametrize("name, value, reason", [
    ("method", "simplex", "not one of"),
    ("budget", -1.0, ""),
    ("thresholds.warn", [0.1] * 6, "7 finite"),
    ("thresholds.warn", [0.9] * 7, "exceeds its ERROR"),
    ("thresholds.error", [0.05] * 7, "below its WARN"),
    ("services.hf", "/elsewhere", ""),  # read-only
    ("timeouts.hf_per_vector_s", 0.0, ""),
])
def test_invalid_parameters_rejected_with_reason(rig_factory, name, value, reason):
    r = rig_factory(servers=())
    res = r.node.set_parameters([Parameter(name, value=value)])[0]
    assert not res.successful and reason in res.reason
    ok = r.node.set_parameters([Parameter("method", value="ego"),
                                Parameter("thresholds.warn", value=[0.2] * 6 + [2.0])])
    assert all(x.successful for x in ok)
