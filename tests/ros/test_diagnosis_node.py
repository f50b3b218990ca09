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
from mfdi_ros.diagnosis_statuses import LEVELS, fault_alarms
from mfdi_ros.node_common import as_array
from mfdi_ros.testing import Collector, activated, wait_until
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
        self.node = activated(DiagnosisNode(
            encoding_map=self.map, context=ctx, parameter_overrides=[
            Parameter("budget", value=BUDGET), Parameter("diagnostic_updater.period", value=0.2),
            Parameter("local_budget", value=LOCAL_BUDGET),
            Parameter("timeouts.discovery_s", value=0.2),
            # the node mechanics on the map's values (the full-signal stage: test_graph.py and
            # the fallback test below)
            Parameter("local_stage", value="map"), *overrides]))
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
        node = activated(ModelServerNode(encoding_map=self.map, model=model, context=self.ctx,
                               node_name=f"server_{fid}_{len(self.servers)}",
                               parameter_overrides=[Parameter("fidelity", value=fid),
                                                    Parameter("warm_up", value=False)]))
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
    alarms = fault_alarms(r.node.params, e.k, e.k_std, e.k_low)
    for name, a in zip(e.names, alarms, strict=True):
        assert r.wait_status(f"mfdi: {name}", LEVELS[a.level], "k=")
    st = r.status("mfdi: friction")
    assert {kv.key for kv in st.values} >= {"k", "k_std", "k_low", "k_high", "identifiable",
                                            "manoeuvre_id", "discrepancy"}
    assert r.status("mfdi: model adequacy") is not None
    assert r.wait_status(HEALTH, diag.OK)
    assert r.wait_status("mfdi_diagnosis: model_service_hf", diag.OK, "reachable")


def _health(r):
    st = r.status(HEALTH)
    return {} if st is None else {kv.key: kv.value for kv in st.values}


def test_full_signal_stage_on_the_raw_currents_of_the_manoeuvre(rig_factory, core):
    """local_stage full: the node reassembles the manoeuvre's StatorCurrents and the local
    stage fits every sample of I and the phases on the HF server (its full-signal model is
    the real HF model; the map requests go to the rig's fast stand-in)."""
    from mfdi_msgs.msg import StatorCurrents

    from mfdi_core.bags.stream import chunk_signal
    from mfdi_core.ema import simulate
    from mfdi_ros.node_common import chunk_to_msg
    from mfdi_ros.topics import STATOR_CURRENTS, STATOR_CURRENTS_QOS

    emap = core[0]
    r = rig_factory(overrides=[Parameter("local_stage", value="full")])
    raw_pub = r.probe.create_publisher(StatorCurrents, STATOR_CURRENTS, STATOR_CURRENTS_QOS)
    assert wait_until(lambda: raw_pub.get_subscription_count() > 0, 5)
    sim = simulate(K_TRUE, fidelity="hf", noise_std=0.02, seed=3, realisation=812_000_003)
    for chunk in chunk_signal(sim, 50, manoeuvre_id=21):
        raw_pub.publish(chunk_to_msg(chunk, StatorCurrents))
    values = np.asarray(emap.transform(sim.current, manoeuvre=emap.manoeuvre,
                                       sample_rate_hz=emap.sample_rate_hz))
    r.send(21, values=values)
    # 180 runs of the real HF model: a generous bound (a loaded machine took over 120 s)
    assert wait_until(lambda: r.estimates(21), 300)
    e = r.estimates(21)[0]
    assert r.node.last_local_observation == "full" and r.node.local_fallbacks == 0
    assert r.node.full_pool.vectors > 0 and r.servers["hf"].realisation_vectors > 0
    assert len(e.k_std) == 7 and all(np.isfinite(e.k_std)) and np.isfinite(e.adequacy)
    assert abs(e.k[0] - 0.3) <= max(0.05, 3 * e.k_std[0]), (list(e.k), list(e.k_std))
    assert wait_until(lambda: _health(r).get("local_observation_last") == "full", 5)


def test_full_signal_stage_without_raw_currents_falls_back_to_the_map(rig_factory):
    r = rig_factory(overrides=[Parameter("local_stage", value="full")])
    r.send(3)  # a CompressedSignal whose StatorCurrents never came
    assert wait_until(lambda: r.estimates(3), 90)
    e = r.estimates(3)[0]
    assert len(e.k_std) == 7 and np.isfinite(e.adequacy)   # the map's local stage ran
    assert r.node.local_fallbacks == 1 and r.node.last_local_observation == "map"
    assert r.node.full_pool.vectors == 0
    assert wait_until(lambda: _health(r).get("local_fallbacks") == "1", 5)
    assert r.wait_status(HEALTH, diag.OK)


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
    assert r.node.counters()["rejected"] == 1
    r.send(8)
    assert wait_until(lambda: r.estimates(8), 90)
    assert not r.estimates(7)


def test_absent_model_services_report_error_then_recover(rig_factory):
    r = rig_factory(servers=())
    assert r.wait_status(HEALTH, diag.ERROR, "no model service reachable")
    r.send(11)
    assert wait_until(lambda: r.node.counters()["failed"] == 1 or r.estimates(11), 60)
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
    assert wait_until(lambda: r.estimates(21) or r.node.counters()["failed"], 120)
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
    assert wait_until(lambda: r.estimates(31) or r.node.counters()["failed"], 90)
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
    ("local_stage", "current", "not one of"),
    ("local_budget", 10, ""),
    ("sensor_noise", -0.1, ""),
])
def test_invalid_parameters_rejected_with_reason(rig_factory, name, value, reason):
    r = rig_factory(servers=())
    res = r.node.set_parameters([Parameter(name, value=value)])[0]
    assert not res.successful and reason in res.reason
    ok = r.node.set_parameters([Parameter("method", value="ego"),
                                Parameter("thresholds.warn", value=[0.2] * 6 + [2.0])])
    assert all(x.successful for x in ok)


# -- interval-based /diagnostics (a stand-in Diagnoser returns the result under test) --------
Z95 = 1.959963984540054


class _StubDiagnoser:
    """Replaces ``mfdi_core.fdi.Diagnoser``: records its arguments, returns ``result``."""

    result = None
    calls: list = []
    values: list = []

    def __init__(self, encoding_map, models, **kw):
        type(self).calls.append(kw)

    def diagnose(self, values, local_reference=None):
        type(self).values.append(np.asarray(values))
        return type(self).result


def _result(k, k_std=None, p_value=None, chi2_ratio=None):
    from mfdi_core.bayes.loop import OptimizationResult
    from mfdi_core.fdi.diagnoser import DiagnosisResult, fault_names

    k = np.asarray(k, float)
    search = OptimizationResult(x=k, value=0.5, method="nm-mfei", history=[],
                                evaluations=[20, 5], failed_evaluations=[0, 0],
                                model_cost_s=1.0, elapsed_s=2.0, converged=True,
                                stop_reason="target", budget=4.0, spent=4.0, costs=[0.1, 1.0],
                                iterations=3)
    out = DiagnosisResult(search=search, names=fault_names(), k=k, elapsed_s=2.0)
    if k_std is not None:
        sd = np.asarray(k_std, float)
        out.k_std = sd
        out.k_low = np.clip(k - Z95 * sd, 0.0, 1.0)
        out.k_high = np.clip(k + Z95 * sd, 0.0, 1.0)
        out.adequacy = {"chi2": chi2_ratio * 33, "dof": 33, "chi2_ratio": chi2_ratio,
                        "p_value": p_value}
        out.local_evaluations, out.local_stop = 170, "converged"
    return out


@pytest.fixture
def stub(monkeypatch):
    import mfdi_core.fdi

    _StubDiagnoser.calls = []
    _StubDiagnoser.values = []
    monkeypatch.setattr(mfdi_core.fdi, "Diagnoser", _StubDiagnoser)
    return _StubDiagnoser


#: friction: lower bound 0.30 - 0.098 above WARN 0.1; backlash: point 0.15 above WARN, lower
#: bound 0.052 below; sc_a: lower bound 0.60 above ERROR 0.5; sc_b: sd unknown; sc_c: nominal;
#: eccentricity: interval 0.78 wide (> 0.5); phase: thresholds 2.0 (never), wide.
K_CASE = [0.30, 0.15, 0.70, 0.40, 0.00, 0.05, 0.5]
SD_CASE = [0.05, 0.05, 0.05, float("nan"), 0.01, 0.20, 0.4]


def test_interval_lower_bound_raises_not_the_point_estimate(rig_factory, stub):
    stub.result = _result(K_CASE, SD_CASE, p_value=0.3, chi2_ratio=1.1)
    r = rig_factory(servers=(), overrides=[Parameter("sensor_noise", value=0.05)])
    r.send(41)
    assert wait_until(lambda: r.estimates(41), 20)
    e = r.estimates(41)[0]
    np.testing.assert_allclose(e.k_std, SD_CASE)
    np.testing.assert_allclose(e.k_low, stub.result.k_low)
    np.testing.assert_allclose(e.k_high, stub.result.k_high)
    assert e.adequacy == pytest.approx(1.1) and e.adequacy_p_value == pytest.approx(0.3)
    # the node built a local stage on the map with its parameters
    stage = stub.calls[-1]["local_stage"]
    assert stage.observation is r.map and stage.max_evals == LOCAL_BUDGET
    assert stage.noise.sensor_sd == 0.05 and stage.model is r.node.local_model
    expect = {"friction": (diag.WARN, "95 % ["), "backlash": (diag.OK, "95 % ["),
              "short_circuit_a": (diag.ERROR, "95 % ["),
              "short_circuit_b": (diag.OK, "not identifiable (no uncertainty"),
              "short_circuit_c": (diag.OK, "95 % ["),
              "eccentricity": (diag.OK, "not identifiable (95 % interval 0.78 wide > 0.5)"),
              "eccentricity_phase": (diag.OK, "not identifiable")}
    for name, (level, text) in expect.items():
        assert r.wait_status(f"mfdi: {name}", level, text), (name, r.status(f"mfdi: {name}"))
    st = {kv.key: kv.value for kv in r.status("mfdi: friction").values}
    assert st["identifiable"] == "true" and float(st["k_low"]) == pytest.approx(0.3 - Z95 * 0.05)
    assert {kv.key: kv.value for kv in r.status("mfdi: eccentricity").values}[
        "identifiable"] == "false"
    assert "not identifiable" not in r.status("mfdi: backlash").message
    assert r.wait_status("mfdi: model adequacy", diag.OK, "chi2/nu = 1.1")


def test_wide_interval_with_lower_bound_above_threshold_still_raises(rig_factory, stub):
    k = [0.9, 0, 0, 0, 0, 0, 0]
    stub.result = _result(k, [0.2] + [0.01] * 6, p_value=0.5, chi2_ratio=1.0)
    r = rig_factory(servers=())
    r.send(45)
    assert r.wait_status("mfdi: friction", diag.ERROR, "not identifiable (95 % interval 0.78")


def test_model_adequacy_warns_on_a_rejected_residual(rig_factory, stub):
    stub.result = _result([0.3] + [0.0] * 6, [0.01] * 7, p_value=1e-6, chi2_ratio=2.4)
    r = rig_factory(servers=())
    r.send(51)
    assert r.wait_status("mfdi: model adequacy", diag.WARN, "not explained by the noise model")
    assert r.wait_status("mfdi: friction", diag.WARN, "95 % [")
    # a stricter threshold off: the same fit is OK; a good fit is OK at the default
    assert r.node.set_parameters([Parameter("thresholds.adequacy_p_value", value=0.0)])[0] \
        .successful
    assert r.wait_status("mfdi: model adequacy", diag.OK, "chi2/nu = 2.4")
    assert r.node.set_parameters([Parameter("thresholds.adequacy_p_value", value=1e-3)])[0] \
        .successful
    stub.result = _result([0.3] + [0.0] * 6, [0.01] * 7, p_value=0.2, chi2_ratio=1.05)
    r.send(52)
    assert wait_until(lambda: r.estimates(52), 20)
    assert r.wait_status("mfdi: model adequacy", diag.OK, "p = 0.2")
    # adequacy unknown (a local stage whose runs failed) is a WARN too
    stub.result = _result([0.3] + [0.0] * 6, [float("nan")] * 7, p_value=float("nan"),
                          chi2_ratio=float("nan"))
    r.send(53)
    assert wait_until(lambda: r.estimates(53), 20)
    assert np.isnan(r.estimates(53)[0].adequacy)
    assert r.wait_status("mfdi: model adequacy", diag.WARN, "unknown")


def test_without_local_stage_the_point_estimate_rule(rig_factory, stub):
    stub.result = _result(K_CASE)
    r = rig_factory(servers=(), overrides=[Parameter("local_stage", value="none")])
    r.send(61)
    assert wait_until(lambda: r.estimates(61), 20)
    e = r.estimates(61)[0]
    assert len(e.k_std) == len(e.k_low) == len(e.k_high) == 0
    assert np.isnan(e.adequacy) and np.isnan(e.adequacy_p_value)
    assert stub.calls[-1]["local_stage"] is None
    assert r.wait_status("mfdi: backlash", diag.WARN, "point estimate")
    assert r.wait_status("mfdi: model adequacy", diag.OK, "no local stage")


def test_fuse_manoeuvres_diagnoses_a_sliding_window(rig_factory, stub):
    """fuse_manoeuvres M: each diagnosis gets the latest (up to) M accepted signals as rows."""
    stub.result = _result([0.3] + [0.0] * 6, [0.01] * 7, p_value=0.5, chi2_ratio=1.0)
    r = rig_factory(servers=(), overrides=[Parameter("fuse_manoeuvres", value=3)])
    for i, mid in enumerate((71, 72, 73, 74)):
        r.send(mid)
        assert wait_until(lambda mid=mid: r.estimates(mid), 20)
        assert stub.values[-1].shape == (min(i + 1, 3), len(r.map.sample_indices))
    assert not r.node.set_parameters([Parameter("fuse_manoeuvres", value=0)])[0].successful
    assert r.node.set_parameters([Parameter("fuse_manoeuvres", value=1)])[0].successful
    r.send(75)
    assert wait_until(lambda: r.estimates(75), 20)
    assert stub.values[-1].ndim == 1


# -- load beyond the diagnosis rate ------------------------------------------------------
QUEUE = "mfdi_diagnosis: queue"


def _kv(st):
    return {kv.key: kv.value for kv in st.values}


def _balanced(c):
    return c["received"] == (c["rejected"] + c["diagnosed"] + c["failed"] + c["skipped"]
                             + c["queued"] + c["in_progress"])


def test_burst_beyond_the_diagnosis_rate_skips_the_oldest_and_counts_it(rig_factory, core):
    """A burst arrives while manoeuvre 101 is diagnosed (real LF/HF servers, slowed so that one
    diagnosis outlasts the burst): with queue_depth 1 only the newest waits, every other one is
    skipped, counted in /diagnostics and the balance received = rejected + diagnosed + failed +
    skipped + queued + in_progress holds throughout."""
    slow = _Slow(core[1], 0.2)
    r = rig_factory(wrap={"lf": slow, "hf": slow},
                    overrides=[Parameter("budget", value=2.0),
                               Parameter("local_stage", value="none"),
                               Parameter("skip_log_period_s", value=0.5)])
    assert wait_until(lambda: all(m.available() for m in r.node.models), 10)
    r.send(101)
    assert wait_until(lambda: r.node.counters()["busy_id"] == 101, 10)
    seen = []
    for mid in range(102, 113):  # paced like the compression node at 10x (one per 60 ms)
        # malformed in the middle: rejected, the node carries on
        r.send(mid, **(dict(values=np.zeros(3)) if mid == 110 else {}))
        time.sleep(0.02)
        seen.append(r.node.counters())
    assert r.node.counters()["busy_id"] == 101  # the burst came within one diagnosis

    def done():
        c = r.node.counters()
        seen.append(c)
        return c["received"] == 12 and c["queued"] == 0 and c["in_progress"] == 0
    assert wait_until(done, 50, step_s=0.05), r.node.counters()
    assert all(_balanced(c) for c in seen)
    assert all(c["queued"] <= 1 for c in seen)  # bounded by queue_depth
    c = r.node.counters()
    assert (c["diagnosed"], c["failed"], c["rejected"], c["skipped"]) == (2, 0, 1, 9)
    assert c["last_skipped_id"] == 111 and c["skipped_fused"] == 0
    # the newest manoeuvre is the one diagnosed after the one in progress
    assert wait_until(lambda: r.estimates(112), 5)
    assert sorted({e.manoeuvre_id for e in r.est.msgs}) == [101, 112]

    def reported():  # the status published after 112's diagnosis ended (not one during it)
        st = r.status(QUEUE)
        return st is not None and _kv(st)["skipped"] == "9" and _kv(st)["received"] == "12" \
            and _kv(st)["in_progress"] == "0"
    assert wait_until(reported, 5)
    st = r.status(QUEUE)
    kv = _kv(st)
    assert st.level == diag.WARN and "skipping manoeuvres" in st.message
    assert (kv["diagnosed"], kv["rejected"], kv["queued"], kv["in_progress"]) == ("2", "1", "0",
                                                                                  "0")
    assert kv["last_skipped_id"] == "111" and kv["queue_depth"] == "1"
    assert "newest first" in kv["policy"]
    assert _kv(r.status(HEALTH))["skipped"] == "9"


def test_deeper_queue_with_fusion_keeps_the_backlog_in_the_diagnosis(rig_factory, core):
    """queue_depth 2, fuse_manoeuvres 3: a burst of five behind the one in progress leaves the
    two newest waiting (diagnosed in order), skips the three oldest, and the fused windows of
    the two newest carry two of the skipped ones; nothing beyond the bounds is kept."""
    slow = _Slow(core[1], 0.2)
    r = rig_factory(wrap={"lf": slow, "hf": slow},
                    overrides=[Parameter("budget", value=2.0),
                               Parameter("local_stage", value="none"),
                               Parameter("queue_depth", value=2),
                               Parameter("fuse_manoeuvres", value=3)])
    assert wait_until(lambda: all(m.available() for m in r.node.models), 10)
    r.send(201)
    assert wait_until(lambda: r.node.counters()["busy_id"] == 201, 10)
    for mid in range(202, 207):
        r.send(mid)
        time.sleep(0.02)
    assert wait_until(lambda: r.node.counters()["received"] == 6, 5)
    c = r.node.counters()
    assert c["queued_ids"] == [205, 206] and c["skipped"] == 3 and c["last_skipped_id"] == 204
    assert wait_until(lambda: r.node.counters()["diagnosed"] + r.node.counters()["failed"] == 3,
                      50), r.node.counters()
    c = r.node.counters()
    assert _balanced(c) and c["failed"] == 0 and c["skipped_fused"] == 2
    # the node counts a diagnosis once published; the probe gets the estimate a moment later
    assert wait_until(lambda: [e.manoeuvre_id for e in r.est.msgs] == [201, 205, 206], 5), \
        [e.manoeuvre_id for e in r.est.msgs]
    assert len(r.node.jobs.window_ids()) == 3 and r.node.counters()["queued"] == 0
    # lowering the depth at run time skips (and counts) the oldest that no longer fits
    for mid in (207, 208, 209):
        r.send(mid)
        time.sleep(0.02)
    assert wait_until(lambda: r.node.counters()["queued_ids"] == [208, 209], 5)
    assert r.node.counters()["busy_id"] == 207
    assert r.node.set_parameters([Parameter("queue_depth", value=1)])[0].successful
    c = r.node.counters()
    assert c["queued_ids"] == [209] and c["skipped"] == 4 and c["last_skipped_id"] == 208
    assert not r.node.set_parameters([Parameter("queue_depth", value=0)])[0].successful
    assert wait_until(lambda: r.estimates(209), 30)
    assert _balanced(r.node.counters()) and not r.estimates(208)
