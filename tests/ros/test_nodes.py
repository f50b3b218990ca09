"""In-process node tests with real messages: compression, model_server, ema_simulator,
fault_monitor and the diagnostics/parameter plumbing (the diagnosis node: test_diagnosis_node).
"""
from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from mfdi_msgs.msg import CompressedSignal, FaultEstimate, StatorCurrents
from mfdi_msgs.srv import EvaluateModel
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from mfdi_core.bags.stream import Chunk, chunk_from_message, chunk_signal
from mfdi_ros import diagnostics as diag
from mfdi_ros.compression import CompressionNode
from mfdi_ros.fault_monitor import FaultMonitorNode
from mfdi_ros.model_server import ModelServerNode
from mfdi_ros.node_common import as_array, chunk_to_msg
from mfdi_ros.testing import Collector, StandInMap, activated, spin_until, statuses
from mfdi_ros.topics import (
    COMPRESSED,
    COMPRESSED_QOS,
    DIAGNOSTICS,
    DIAGNOSTICS_QOS,
    FAULT_ESTIMATE,
    FAULT_ESTIMATE_QOS,
    MODEL_SERVICE,
    STATOR_CURRENTS,
    STATOR_CURRENTS_QOS,
)

N = 1200
RATE = 2000.0


def _manoeuvre(mid: int, seed: int = 0, n: int = N, rate: float = RATE, key: str = "default@1",
               chunk: int = 50) -> list[Chunk]:
    rng = np.random.default_rng(seed)
    arrays = dict(equivalent_current=rng.normal(size=n), phase_a=rng.normal(size=n),
                  phase_b=rng.normal(size=n), phase_c=rng.normal(size=n),
                  position_command=np.zeros(n), position=np.zeros(n))
    return chunk_signal(arrays, chunk, manoeuvre_id=mid, sample_rate_hz=rate, manoeuvre=key)


def _expected(chunks: list[Chunk], m: StandInMap) -> np.ndarray:
    i = np.concatenate([c.equivalent_current for c in chunks]).astype(np.float32)
    return i.astype(np.float64)[m.sample_indices]


@pytest.fixture
def probe(ros_context):
    node = __import__("rclpy").create_node("probe", context=ros_context)
    yield node
    node.destroy_node()


class _Compression:
    def __init__(self, ctx, probe, timeout_s=2.0):
        self.map = StandInMap()
        self.node = activated(CompressionNode(
            encoding_map=self.map, context=ctx, parameter_overrides=[
            Parameter("chunk_timeout_s", value=timeout_s),
            Parameter("diagnostic_updater.period", value=0.2)]))
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(probe)
        self.pub = probe.create_publisher(StatorCurrents, STATOR_CURRENTS, STATOR_CURRENTS_QOS)
        self.out, self.diag = Collector(), Collector()
        probe.create_subscription(CompressedSignal, COMPRESSED, self.out, COMPRESSED_QOS)
        probe.create_subscription(DiagnosticArray, DIAGNOSTICS, self.diag, DIAGNOSTICS_QOS)
        assert spin_until(self.ex, lambda: self.pub.get_subscription_count() > 0, 5)

    def send(self, chunks):
        for c in chunks:
            self.pub.publish(c if isinstance(c, StatorCurrents) else chunk_to_msg(c))
            self.ex.spin_once(timeout_sec=0)

    def wait_out(self, n, timeout=5.0):
        return spin_until(self.ex, lambda: len(self.out.msgs) >= n, timeout)

    def status(self):
        return statuses(self.diag.msgs).get("mfdi_compression: compression")

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()


@pytest.fixture
def compression(ros_context, probe):
    c = _Compression(ros_context, probe)
    yield c
    c.close()


def test_chunk_message_roundtrip():
    c = _manoeuvre(5)[3]
    back = chunk_from_message(chunk_to_msg(c))
    assert (back.manoeuvre_id, back.first_sample, back.total_samples, back.manoeuvre) == (
        5, 150, N, "default@1")
    np.testing.assert_allclose(back.phase_c, c.phase_c.astype(np.float32))
    assert back.stamp_ns == c.stamp_ns


def test_compression_publishes_one_signal_per_manoeuvre(compression):
    a, b = _manoeuvre(1), _manoeuvre(2, seed=1)
    compression.send(a + b)
    assert compression.wait_out(2)
    m0, m1 = compression.out.msgs
    assert (m0.manoeuvre_id, m1.manoeuvre_id) == (1, 2)
    assert m0.map_id == "standin-map"
    np.testing.assert_array_equal(np.asarray(m0.sample_indices), compression.map.sample_indices)
    np.testing.assert_allclose(np.asarray(m0.values), _expected(a, compression.map))


def test_compression_out_of_order_and_duplicates(compression):
    a = _manoeuvre(3)
    order = a[::-1] + a[4:9] + a[:2]
    compression.send(order)
    assert compression.wait_out(1)
    spin_until(compression.ex, lambda: False, 0.3)
    assert len(compression.out.msgs) == 1
    np.testing.assert_allclose(np.asarray(compression.out.msgs[0].values),
                               _expected(a, compression.map))
    assert compression.node.assembler.stats["duplicates"] + \
        compression.node.assembler.stats["late"] == 7


@pytest.mark.parametrize("breakage, reason", [
    ("unequal", "unequal array lengths"),
    ("nan", "non-finite"),
    ("inf", "non-finite"),
])
def test_compression_rejects_bad_chunk_and_keeps_going(compression, breakage, reason):
    a, b = _manoeuvre(10), _manoeuvre(11, seed=2)
    bad = chunk_to_msg(a[5])
    if breakage == "unequal":
        bad.phase_b = as_array("f", np.zeros(10))
    elif breakage == "nan":
        arr = np.asarray(bad.equivalent_current, dtype=np.float32)
        arr[3] = np.nan
        bad.equivalent_current = as_array("f", arr)
    else:
        arr = np.asarray(bad.position, dtype=np.float32)
        arr[0] = np.inf
        bad.position = as_array("f", arr)
    compression.send([bad] + a + b)  # the good copy of chunk 5 follows: manoeuvre 10 completes
    assert compression.wait_out(2)
    assert [m.manoeuvre_id for m in compression.out.msgs] == [10, 11]
    assert spin_until(compression.ex, lambda: compression.status() is not None
                      and compression.status().level == diag.WARN, 3)
    assert reason in compression.status().message


@pytest.mark.parametrize("kw, reason", [
    (dict(rate=1000.0, n=600), "Hz"),
    (dict(key="bogus@7"), "manoeuvre"),
])
def test_compression_rejects_manoeuvre_the_map_does_not_know(compression, kw, reason):
    compression.send(_manoeuvre(20, **kw) + _manoeuvre(21))
    assert compression.wait_out(1)
    spin_until(compression.ex, lambda: False, 0.3)
    assert [m.manoeuvre_id for m in compression.out.msgs] == [21]
    assert compression.node.rejected_manoeuvres == 1
    assert spin_until(compression.ex, lambda: compression.status() is not None
                      and compression.status().level == diag.WARN, 3)
    assert "rejected manoeuvre 20" in compression.status().message
    assert reason in compression.status().message


def test_compression_drops_incomplete_manoeuvre_after_timeout(ros_context, probe):
    c = _Compression(ros_context, probe, timeout_s=0.3)
    try:
        a, b = _manoeuvre(30), _manoeuvre(31, seed=3)
        c.send(a[:10] + a[11:])  # chunk 10 never comes
        assert spin_until(c.ex, lambda: c.node.assembler.stats["dropped"] == 1, 3)
        assert spin_until(c.ex, lambda: c.status() is not None and c.status().level == diag.WARN,
                          3)
        assert "dropped manoeuvre 30" in c.status().message
        assert "timeout" in c.status().message
        c.send(b)
        assert c.wait_out(1)
        assert [m.manoeuvre_id for m in c.out.msgs] == [31]
    finally:
        c.close()


def test_compression_rejects_invalid_parameter(compression):
    res = compression.node.set_parameters([Parameter("chunk_timeout_s", value=-1.0)])
    assert not res[0].successful
    res = compression.node.set_parameters([Parameter("chunk_timeout_s", value=0.5)])
    assert res[0].successful and compression.node.assembler.timeout_s == 0.5


# -- model_server ------------------------------------------------------------------------------
class _Linear:
    """A fake model: K (n, 7) -> (n, len(x̂)), deterministic."""

    def __init__(self, n_values: int) -> None:
        self.W = np.arange(7 * n_values, dtype=float).reshape(7, n_values) / 100.0

    def __call__(self, K):
        return np.asarray(K) @ self.W


class _LinearRealisations(_Linear):
    """The fake model with switching realisations: realisation r adds r/1000 to every value."""

    accepts_realisations = True

    def __call__(self, K, realisations=None):
        r = np.zeros(len(K)) if realisations is None else np.asarray(realisations, float)
        return np.asarray(K) @ self.W + r[:, None] / 1000.0


@pytest.fixture(params=[_Linear], ids=["plain"])
def model_server(ros_context, probe, request):
    m = StandInMap()
    node = activated(ModelServerNode(encoding_map=m, model=request.param(len(m.sample_indices)),
                           context=ros_context,
                           parameter_overrides=[Parameter("fidelity", value="lf"),
                                                Parameter("max_batch", value=8)]))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    cli = probe.create_client(EvaluateModel, MODEL_SERVICE["lf"])
    assert spin_until(ex, cli.service_is_ready, 5)

    def call(k, map_id="standin-map", realisations=()):
        fut = cli.call_async(EvaluateModel.Request(k=list(np.ravel(k)), map_id=map_id,
                                                   realisations=[int(r) for r in realisations]))
        assert spin_until(ex, fut.done, 5)
        return fut.result()
    yield call, node
    ex.shutdown()
    node.destroy_node()


def test_model_server_evaluates_batches(model_server):
    call, node = model_server
    K = np.random.default_rng(0).uniform(size=(3, 7))
    r = call(K)
    assert r.success and r.message == ""
    np.testing.assert_allclose(np.asarray(r.values).reshape(3, -1), _Linear(24)(K))
    assert r.elapsed_s >= 0 and node.vectors == 3


@pytest.mark.parametrize("k, map_id, reason", [
    ([0.1] * 6, "standin-map", "n x 7"),
    ([], "standin-map", "n x 7"),
    ([0.1] * 6 + [1.5], "standin-map", "invalid fault vector"),
    ([0.1] * 6 + [float("nan")], "standin-map", "invalid fault vector"),
    ([0.1] * 7, "some-other-map", "not served here"),
    ([0.1] * 63, "standin-map", "max_batch"),
])
def test_model_server_refuses_bad_requests(model_server, k, map_id, reason):
    call, node = model_server
    r = call(k, map_id)
    assert not r.success and reason in r.message and len(r.values) == 0
    assert call([0.0] * 7).success  # still serving


@pytest.mark.parametrize("model_server", [_LinearRealisations], ids=["realisations"],
                         indirect=True)
def test_model_server_passes_realisations(model_server):
    call, node = model_server
    K = np.random.default_rng(1).uniform(size=(3, 7))
    base = _Linear(24)(K)
    r = call(K)  # empty = every row the deterministic run r = 0
    assert r.success
    np.testing.assert_allclose(np.asarray(r.values).reshape(3, -1), base)
    r = call(K, realisations=[0, 5, 1000])
    assert r.success, r.message
    np.testing.assert_allclose(np.asarray(r.values).reshape(3, -1),
                               base + np.array([0.0, 0.005, 1.0])[:, None])
    assert node.realisation_vectors == 2


@pytest.mark.parametrize("model_server", [_LinearRealisations], ids=["realisations"],
                         indirect=True)
@pytest.mark.parametrize("realisations, reason", [
    ([1, -2, 3], "must be >= 0"),
    ([1, 2], "one per fault vector"),
    ([1, 2, 3, 4], "one per fault vector"),
])
def test_model_server_refuses_bad_realisations(model_server, realisations, reason):
    call, node = model_server
    r = call(np.full((3, 7), 0.1), realisations=realisations)
    assert not r.success and reason in r.message and len(r.values) == 0
    assert node.failures == 1 and reason in node.last_error
    assert call(np.full((3, 7), 0.1), realisations=[1, 2, 3]).success  # still serving


def test_model_server_without_realisations_refuses_them(model_server):
    call, _ = model_server
    r = call(np.full((2, 7), 0.1), realisations=[1, 2])
    assert not r.success and "no switching realisations" in r.message
    assert call(np.full((2, 7), 0.1), realisations=[0, 0]).success  # r = 0 is today's run


def test_model_server_default_model_realisations(ros_context):
    """The packaged model: r = 0 is the in-process model's deterministic run; r >= 1 differ."""
    from mfdi_core.compression import load_default_map
    from mfdi_core.fdi import in_process_models
    from mfdi_ros.model_server import evaluate_request, make_model

    emap = load_default_map()
    model = make_model(emap, "lf")
    K = np.zeros((2, 7))
    K[:, 0] = 0.3
    v0, why = evaluate_request(model, emap.map_id, K.ravel(), emap.map_id, 8)
    assert why == ""
    np.testing.assert_array_equal(v0.reshape(2, -1), in_process_models(emap)[0](K))
    v1, why = evaluate_request(model, emap.map_id, K.ravel(), emap.map_id, 8, [1, 2])
    assert why == "" and not np.array_equal(v0, v1)
    again, _ = evaluate_request(model, emap.map_id, K.ravel(), emap.map_id, 8, [1, 2])
    np.testing.assert_array_equal(v1, again)  # a realisation is reproducible


def test_model_server_model_stops_between_runs():
    """A stop check between runs changes no value; once the node stops, the batch is abandoned
    at the next check (every 16 LF runs)."""
    from mfdi_core.compression import load_default_map
    from mfdi_ros.model_server import AbandonedRequestError, make_model

    emap = load_default_map()
    K = np.random.default_rng(3).uniform(0.0, 0.4, (40, 7))
    r = np.arange(1, 41)
    whole = make_model(emap, "lf")(K, r)
    checked = make_model(emap, "lf", stopping=lambda: False)(K, r)
    np.testing.assert_array_equal(checked, whole)
    asked = []

    def stop_at_third_check():
        asked.append(1)
        return len(asked) == 3

    with pytest.raises(AbandonedRequestError, match="abandoned after 32 of 40 fault vectors"):
        make_model(emap, "lf", stopping=stop_at_third_check)(K, r)


def test_model_server_fidelity_is_read_only(model_server):
    _, node = model_server
    res = node.set_parameters([Parameter("fidelity", value="hf")])
    assert not res[0].successful


# -- ema_simulator -----------------------------------------------------------------------------
def test_ema_simulator_publishes_manoeuvres_on_request(ros_context, probe):
    from mfdi_ros.ema_simulator import EmaSimulatorNode

    node = activated(EmaSimulatorNode(context=ros_context, parameter_overrides=[
        Parameter("fidelity", value="lf"), Parameter("rate_factor", value=20.0),
        Parameter("chunk_size", value=100), Parameter("noise_std", value=0.05),
        Parameter("seed", value=1)]))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    got = Collector()
    probe.create_subscription(StatorCurrents, STATOR_CURRENTS, got, STATOR_CURRENTS_QOS)
    cli = probe.create_client(Trigger, "/mfdi_ema_simulator/run_manoeuvre")
    try:
        assert spin_until(ex, cli.service_is_ready, 5)
        # invalid fault vectors are refused with a reason, a valid one is taken
        for bad in ([0.5] * 6, [0.1, 0, 0, 0, 0, 0, 1.5]):
            res = node.set_parameters([Parameter("fault", value=[float(v) for v in bad])])
            assert not res[0].successful and "fault" in res[0].reason
        assert not node.set_parameters([Parameter("manoeuvre", value="nope")])[0].successful
        assert not node.set_parameters([Parameter("rate_factor", value=-2.0)])[0].successful
        assert node.set_parameters([Parameter("fault", value=[0.2, 0., 0., 0., 0., 0., 0.])])[
            0].successful
        ids = []
        for _ in range(2):
            fut = cli.call_async(Trigger.Request())
            assert spin_until(ex, fut.done, 5) and fut.result().success
            ids.append(int(fut.result().message.split("=")[1]))
            mid = ids[-1]
            assert spin_until(ex, lambda mid=mid: sum(m.manoeuvre_id == mid
                                                      for m in got.msgs) >= 12, 30)
            assert spin_until(ex, lambda: not node.busy, 5)
        assert ids[1] == ids[0] + 1
        first = [m for m in got.msgs if m.manoeuvre_id == ids[0]]
        assert [m.first_sample for m in first] == list(range(0, N, 100))
        assert all(m.total_samples == N and m.manoeuvre == "default@1"
                   and m.sample_rate_hz == RATE for m in first)
        assert node.last["k"][0] == pytest.approx(0.2)
        # default realisation -1: each manoeuvre its own switching realisation, derived from
        # its id (reproducible from the id, never a model call's number)
        from mfdi_core.ema import simulate
        from mfdi_ros.ema_simulator import SIMULATOR_REALISATION

        assert node.last["realisation"] == SIMULATOR_REALISATION + ids[1] % 100_000_000
        second = [m for m in got.msgs if m.manoeuvre_id == ids[1]]
        mine = simulate([0.2, 0, 0, 0, 0, 0, 0], fidelity="lf",
                        realisation=node.last["realisation"])
        i_pub = np.concatenate([np.asarray(m.equivalent_current) for m in second])
        assert np.sqrt(np.mean((i_pub - mine.current) ** 2)) < 0.1  # the noise 0.05 A only
    finally:
        node.close()
        ex.shutdown()
        node.destroy_node()


def test_ema_simulator_refuses_overlapping_request(ros_context):
    from mfdi_ros.ema_simulator import EmaSimulatorNode

    node = activated(EmaSimulatorNode(context=ros_context, parameter_overrides=[
        Parameter("fidelity", value="lf"), Parameter("rate_factor", value=1.0),
        Parameter("wait_for_subscriber_s", value=0.0)]))
    try:
        assert node.start_manoeuvre()[0]
        ok, why = node.start_manoeuvre()
        assert not ok and "in progress" in why
    finally:
        node.close()
        node.destroy_node()


# -- fault_monitor + diagnostics ---------------------------------------------------------------
def _estimate(mid: int, k0: float) -> FaultEstimate:
    return FaultEstimate(manoeuvre_id=mid, names=["friction", "backlash"], k=[k0, 0.0],
                         discrepancy=0.01, method="NM-MFEI", evaluations=[20, 3],
                         model_cost_s=0.5, elapsed_s=1.5, converged=True)


def test_late_joining_fault_monitor_gets_latest_estimate(ros_context, probe, tmp_path):
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(probe)
    pub = probe.create_publisher(FaultEstimate, FAULT_ESTIMATE, FAULT_ESTIMATE_QOS)
    dpub = probe.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
    pub.publish(_estimate(1, 0.1))
    pub.publish(_estimate(2, 0.3))
    log = tmp_path / "estimates.jsonl"
    mon = activated(FaultMonitorNode(context=ros_context,
                           parameter_overrides=[Parameter("log_file", value=str(log))]))
    ex.add_node(mon)
    try:
        assert spin_until(ex, lambda: len(mon.estimates) >= 1, 5)
        assert [e.manoeuvre_id for e in mon.estimates] == [2]  # depth 1: only the latest
        assert spin_until(ex, lambda: dpub.get_subscription_count() > 0, 5)
        dpub.publish(DiagnosticArray(status=[
            DiagnosticStatus(name="mfdi: friction", level=diag.WARN, message="k=0.3"),
            DiagnosticStatus(name="mfdi: backlash", level=diag.OK, message="k=0"),
            DiagnosticStatus(name="other: thing", level=diag.ERROR, message="not ours")]))
        assert spin_until(ex, lambda: len(mon.levels) == 3, 5)
        assert mon.worst() == (diag.WARN, "mfdi: friction")
        pub.publish(_estimate(3, 0.31))
        assert spin_until(ex, lambda: len(mon.estimates) == 2, 5)
        lines = log.read_text().splitlines()
        assert len(lines) == 2 and '"worst_level": "WARN"' in lines[1]
    finally:
        ex.shutdown()
        mon.destroy_node()


def test_diagnostics_updater_names_levels_and_period(ros_context, probe):
    node = __import__("rclpy").create_node("mfdi_thing", context=ros_context,
                                           parameter_overrides=[
                                               Parameter("diagnostic_updater.period",
                                                         value=0.1)])
    up = diag.Updater(node, hardware_id="hw1")
    up.add("alpha", lambda st: st.summary(diag.WARN, "careful").add("x", 1))
    up.add("broken", lambda st: 1 / 0)
    up.add_extra(lambda: [up.status("mfdi: friction").summary(diag.ERROR, "bad")])
    got = Collector()
    probe.create_subscription(DiagnosticArray, DIAGNOSTICS, got, DIAGNOSTICS_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    try:
        assert spin_until(ex, lambda: len(got.msgs) >= 3, 5)
        st = statuses(got.msgs)
        assert st["mfdi_thing: alpha"].level == diag.WARN
        assert st["mfdi_thing: alpha"].hardware_id == "hw1"
        assert st["mfdi_thing: alpha"].values[0].key == "x"
        assert st["mfdi_thing: broken"].level == diag.ERROR
        assert "ZeroDivisionError" in st["mfdi_thing: broken"].message
        assert st["mfdi: friction"].level == diag.ERROR
        assert max(s.level for s in st.values()) == diag.ERROR
        assert diag.level_name(b"\x01") == "WARN" and diag.level_name(2) == "ERROR"
        assert not node.set_parameters([Parameter("diagnostic_updater.period",
                                                  value=5.0)])[0].successful  # read-only
    finally:
        ex.shutdown()
        node.destroy_node()


def test_hf_model_server_serves_the_full_signal_of_its_manoeuvre(ros_context, probe):
    """``map_id = full:<channels>``: every sample of those channels, from the real HF model
    (the diagnosis node's full-signal local stage); bad channel lists and LF servers refuse."""
    from mfdi_core.compression.channels import FullSignal
    from mfdi_core.ema import simulate
    from mfdi_core.fdi.identifiability import observe

    m = StandInMap()
    nodes = {fid: activated(ModelServerNode(encoding_map=m, model=_Linear(len(m.sample_indices)),
                                  context=ros_context, node_name=f"full_{fid}",
                                  parameter_overrides=[Parameter("fidelity", value=fid),
                                                       Parameter("warm_up", value=False)]))
             for fid in ("lf", "hf")}
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (*nodes.values(), probe):
        ex.add_node(n)
    clients = {fid: probe.create_client(EvaluateModel, MODEL_SERVICE[fid]) for fid in nodes}
    assert spin_until(ex, lambda: all(c.service_is_ready() for c in clients.values()), 5)

    def call(fid, k, map_id, realisations=()):
        fut = clients[fid].call_async(EvaluateModel.Request(
            k=list(np.ravel(k)), map_id=map_id, realisations=[int(r) for r in realisations]))
        assert spin_until(ex, fut.done, 30)
        return fut.result()
    try:
        k = np.array([0.3, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
        obs = FullSignal.of("default", ("current", "phase_a"))
        r = call("hf", k, obs.map_id, [5])
        assert r.success, r.message
        want = observe(simulate(k, "hf", "default", realisation=5), obs)
        np.testing.assert_allclose(np.asarray(r.values), want, rtol=1e-12, atol=1e-12)
        assert len(r.values) == 2 * 1200
        assert call("hf", k, "standin-map").success           # the map is still served
        for map_id, reason in (("full:torque", "unknown"), ("full:phase_a+current", "order")):
            bad = call("hf", k, map_id)
            assert not bad.success and reason in bad.message, bad.message
        bad = call("lf", k, obs.map_id)
        assert not bad.success and "HF servers only" in bad.message
        assert call("hf", k, obs.map_id).success               # still serving
    finally:
        ex.shutdown()
        for n in nodes.values():
            n.destroy_node()
