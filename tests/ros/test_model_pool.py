"""Load sharing over several named model servers (``ServiceModel`` with a pool of names).

* in process: a batch of fault vectors is split across two ``model_server`` nodes with their
  own service names (both get requests, the rows come back in order); a server that hangs or
  refuses has its share served by the other; when every server fails the call raises; the
  diagnosis node's ``pools.*`` and ``q`` parameters drive the split. With realisations
  (``RealisationServiceModel``, the local stage's model) each share carries its own rows'
  realisation numbers, and a pool that fails gives NaN rows (never a raise), then gives up.
* multi-process: two ``model_server`` processes; one is SIGKILLed while still discovered (its
  participant has not expired yet), and the next batch is completed by the survivor.

No result depends on how busy the machine is: every wait is for an event with a generous cap,
the call deadlines are far above any share's time where no timeout is under test, and the
hung server of the timeout test blocks until the test releases it (a timeout fires because the
server never answers, not because the machine is slow).
"""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter

from mfdi_ros.model_client import ModelUnavailableError, RealisationServiceModel, ServiceModel
from mfdi_ros.testing import Collector, activated, statuses, wait_until
from mfdi_ros.topics import DIAGNOSTICS, DIAGNOSTICS_QOS

NAMES = ["/mfdi/model/hf_1/evaluate", "/mfdi/model/hf_2/evaluate"]
#: call deadline of a share, base + per row [s], where no timeout is under test
CALM_TIMEOUT_S = (60.0, 1.0)
#: ... and where the hung server's share must time out while the other server's is answered
HUNG_TIMEOUT_S = (5.0, 0.5)
#: cap on waits for events (discovery, diagnostics, a process's start)
CAP_S = 120.0


@pytest.fixture(scope="module")
def core():
    from mfdi_core.compression import load_default_map
    from mfdi_core.fdi import in_process_models

    emap = load_default_map()
    return emap, in_process_models(emap)[0]


class _Counting:
    """The LF model (fast), optionally slow, failing or hung, counting the rows it evaluates.

    ``hang``: each call blocks until ``release`` is set (the rig sets it when it closes);
    ``entered`` is set once a call has started. ``busy_s``: the calls' own time.
    """

    def __init__(self, model, delay: float = 0.0, fail: bool = False,
                 hang: bool = False) -> None:
        self.model, self.delay, self.fail, self.hang, self.rows = model, delay, fail, hang, 0
        self.entered, self.release = threading.Event(), threading.Event()
        self.busy_s = 0.0

    def __call__(self, K):
        t0 = time.perf_counter()
        self.entered.set()
        if self.fail:
            raise RuntimeError("injected model failure")
        if self.hang:
            self.release.wait(CAP_S)
        time.sleep(self.delay)
        self.rows += len(K)
        Y = self.model(K)
        self.busy_s += time.perf_counter() - t0
        return Y


class _CountingRealisations(_Counting):
    """A realisation-aware LF model (``model_server.RealisationModel``), counting rows."""

    accepts_realisations = True

    def __call__(self, K, realisations=None):
        if self.fail:
            raise RuntimeError("injected model failure")
        self.rows += len(K)
        return self.model(K, realisations)


class PoolRig:
    """Two named model servers and a client node on one MultiThreadedExecutor thread."""

    def __init__(self, ctx, core, models, timeout_s: tuple[float, float] = CALM_TIMEOUT_S) -> None:
        import rclpy

        from mfdi_ros.model_server import ModelServerNode

        self.map, self.lf = core
        self.models = models
        self.ex = MultiThreadedExecutor(num_threads=4, context=ctx)
        self.servers = []
        for i, (name, model) in enumerate(zip(NAMES, models, strict=True)):
            node = activated(ModelServerNode(encoding_map=self.map, model=model, context=ctx,
                                   node_name=f"pool_server_{i}", parameter_overrides=[
                                       Parameter("fidelity", value="hf"),
                                       Parameter("service_name", value=name),
                                       Parameter("warm_up", value=False)]))
            assert node.service_name == name
            self.servers.append(node)
            self.ex.add_node(node)
        self.node = rclpy.create_node("pool_client", context=ctx)
        self.model = ServiceModel(self.node, "hf", NAMES, self.map.map_id,
                                  len(self.map.sample_indices), ReentrantCallbackGroup(),
                                  timeout_base_s=timeout_s[0], timeout_per_k_s=timeout_s[1],
                                  discovery_s=2.0)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()
        assert wait_until(lambda: len(self.model.ready_servers()) == 2, CAP_S)

    def close(self) -> None:
        for m in self.models:
            if isinstance(m, _Counting):
                m.release.set()
        self.model.closing = True
        self.ex.shutdown()
        self.thread.join(timeout=5)
        for n in [self.node, *self.servers]:
            n.destroy_node()


@pytest.fixture
def pool(ros_context, core):
    rigs = []

    def make(models, timeout_s=CALM_TIMEOUT_S):
        r = PoolRig(ros_context, core, models, timeout_s)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def _batch(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).random((n, 7)) * 0.4


def test_batch_split_across_two_named_servers(pool, core):
    a, b = _Counting(core[1]), _Counting(core[1])
    r = pool([a, b])
    K = _batch(4)
    Y = r.model(K)
    assert Y.shape == (4, len(core[0].sample_indices))
    np.testing.assert_allclose(Y, core[1](K), rtol=1e-9, atol=1e-12)  # rows in order
    assert [s.requests for s in r.servers] == [1, 1]  # one request each, concurrently
    assert a.rows == 2 and b.rows == 2
    assert [s.requests for s in r.model.servers] == [1, 1]
    assert r.model.failures == 0 and r.model.last_error == ""
    # a single vector goes to one server only
    r.model(_batch(1, 1))
    assert sum(s.requests for s in r.servers) == 3


def test_call_time_split_into_served_and_overhead(pool, core):
    """The servers' own time of the shares and the call's overhead add up to its latency."""
    slow, fast = _Counting(core[1], delay=0.3), _Counting(core[1], delay=0.1)
    r = pool([slow, fast])
    m = r.model
    m(_batch(4))
    served0, overhead0, busy0 = m.served_s, m.overhead_s, slow.busy_s + fast.busy_s
    m(_batch(4, 1))
    assert m.overhead_calls == 2
    # two concurrent shares of 0.3 and 0.1 s: the servers' time of the shares holds the
    # models' own time, and each share's server time lies within the call
    served = m.served_s - served0
    assert 0.4 <= slow.busy_s + fast.busy_s - busy0 <= served <= 2 * m.last_latency_s
    # the call waited for its slowest share (>= 0.3 s): the rest is transport and waiting
    assert m.last_latency_s >= 0.3
    assert 0.0 <= m.last_overhead_s <= m.last_latency_s - 0.3
    assert m.overhead_s - overhead0 == pytest.approx(m.last_overhead_s)


@pytest.mark.parametrize("bad", [dict(hang=True), dict(fail=True)], ids=["hung", "refusing"])
def test_failed_servers_share_is_served_by_the_other(pool, core, bad):
    good, failing = _Counting(core[1]), _Counting(core[1], **bad)
    r = pool([good, failing], HUNG_TIMEOUT_S if "hang" in bad else CALM_TIMEOUT_S)
    K = _batch(4, 2)
    t0 = time.monotonic()
    Y = r.model(K)
    waited = time.monotonic() - t0
    assert np.all(np.isfinite(Y))
    np.testing.assert_allclose(Y, core[1](K), rtol=1e-9, atol=1e-12)
    assert good.rows == 4  # its own share, then the failed server's share
    assert r.servers[0].requests == 2 and r.servers[1].requests == 1
    assert r.model.servers[1].failures == 1
    assert r.model.last_error == ""  # every row was evaluated
    if "hang" in bad:  # the call ended on the share's deadline, the server still blocked
        share_timeout = HUNG_TIMEOUT_S[0] + 2 * HUNG_TIMEOUT_S[1]
        assert failing.entered.is_set() and not failing.release.is_set() and failing.rows == 0
        assert waited >= share_timeout and "timed out" in r.model.servers[1].last_error


def test_all_servers_failing_raises(pool, core):
    r = pool([_Counting(core[1], fail=True), _Counting(core[1], fail=True)])
    with pytest.raises(ModelUnavailableError, match="refused"):
        r.model(_batch(3))
    assert r.model.failures == 1 and "injected model failure" in r.model.last_error


def test_realisations_split_with_their_rows(pool, core):
    from mfdi_ros.model_server import make_model

    served = make_model(core[0], "lf")
    a, b = _CountingRealisations(served), _CountingRealisations(served)
    r = pool([a, b])
    adapter = RealisationServiceModel(r.model)
    K = np.tile(_batch(1, 3), (4, 1))
    reals = np.array([7, 8, 9, 10])
    Y = adapter(K, reals)
    np.testing.assert_array_equal(Y, served(K, reals))  # each row with its own realisation
    assert a.rows == 2 and b.rows == 2
    assert not np.array_equal(Y[0], Y[1])
    assert adapter.runs == 4 and adapter.failed_runs == 0 and adapter.model_s > 0
    with pytest.raises(ValueError, match="realisations"):
        r.model(K, reals[:2])


def test_realisation_adapter_nan_rows_then_gives_up(pool, core):
    from mfdi_ros.model_server import make_model

    served = make_model(core[0], "lf")
    bad = [_CountingRealisations(served, fail=True), _CountingRealisations(served, fail=True)]
    r = pool(bad)
    adapter = RealisationServiceModel(r.model, give_up_after=2)
    K = _batch(3, 4)
    for _ in range(2):
        Y = adapter(K, [1, 2, 3])  # the local stage's contract: NaN rows, no raise
        assert Y.shape == (3, len(core[0].sample_indices)) and np.all(np.isnan(Y))
    assert adapter.gave_up and r.model.failures == 2
    requests = sum(s.requests for s in r.servers)
    assert np.all(np.isnan(adapter(K, [4, 5, 6])))
    assert sum(s.requests for s in r.servers) == requests  # nothing sent after giving up
    assert adapter.failed_runs == 9
    adapter.reset()
    bad[0].fail = bad[1].fail = False
    assert np.all(np.isfinite(adapter(K, [7, 8, 9])))


def test_server_without_realisations_refuses_nonzero(pool, core):
    r = pool([_Counting(core[1]), _Counting(core[1])])
    Y = RealisationServiceModel(r.model)(_batch(2, 5), [0, 3])
    assert np.all(np.isfinite(Y[0]))  # its share is r = 0 only: today's deterministic run
    assert np.all(np.isnan(Y[1])) and "no switching realisations" in r.model.last_error


def test_diagnosis_node_pools_and_q(ros_context, core):
    """``pools.hf`` with two names and ``q = 2``: the diagnosis uses both HF servers."""
    from mfdi_core.ema import simulate
    from mfdi_ros.diagnosis import DiagnosisNode
    from mfdi_ros.model_server import ModelServerNode, make_model

    emap = core[0]
    lf = make_model(emap, "lf")  # with switching realisations: the local stage runs on it
    ex = MultiThreadedExecutor(num_threads=4, context=ros_context)
    nodes = []
    for i, (fid, name) in enumerate([("lf", "/mfdi/model/lf/evaluate"), ("hf", NAMES[0]),
                                     ("hf", NAMES[1])]):
        nodes.append(activated(ModelServerNode(encoding_map=emap, model=lf, context=ros_context,
                                     node_name=f"srv_{i}", parameter_overrides=[
                                         Parameter("fidelity", value=fid),
                                         Parameter("service_name", value=name),
                                         Parameter("warm_up", value=False)])))
    dn = activated(DiagnosisNode(encoding_map=emap, context=ros_context, parameter_overrides=[
        Parameter("budget", value=4.0), Parameter("q", value=2),
        Parameter("costs", value=[0.1, 1.0]), Parameter("pools.hf", value=NAMES),
        Parameter("local_budget", value=180)]))
    nodes.append(dn)
    for n in nodes:
        ex.add_node(n)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        assert dn.service_names("hf") == NAMES and dn.service_names("lf") == [
            "/mfdi/model/lf/evaluate"]
        assert wait_until(lambda: len(dn.models[1].ready_servers()) == 2
                          and dn.models[0].available(), CAP_S)
        ref = np.asarray(emap.transform(simulate([0.3, 0, 0, 0, 0, 0, 0], fidelity="lf").current,
                                        manoeuvre=emap.manoeuvre,
                                        sample_rate_hz=emap.sample_rate_hz))
        res = dn.diagnose(1, ref)
        assert res is not None and res.evaluations[1] > 0
        assert all(n.requests > 0 for n in nodes[1:3])
        assert dn.models[1].failures == 0
        assert res.local_evaluations > 0 and res.k_std is not None  # the local stage too
        assert all(n.realisation_vectors > 0 for n in nodes[1:3])  # ... split over the pool
        bad = dn.set_parameters([Parameter("q", value=0)])[0]
        assert not bad.successful
    finally:
        dn.close()
        ex.shutdown()
        th.join(timeout=5)
        for n in nodes:
            n.destroy_node()


def test_sigkilled_server_share_served_by_survivor(ros_env, peer_context):
    """Two model_server processes; one SIGKILLed while its endpoints are still discovered."""
    import rclpy

    from mfdi_core.compression import load_default_map

    emap = load_default_map()
    procs = [subprocess.Popen(
        [sys.executable, "-m", "mfdi_ros.model_server", "--ros-args", "-r",
         f"__node:=pool_proc_{i}", "-p", "autostart:=true", "-p", "fidelity:=lf",
         "-p", f"service_name:={name}",
         "-p", "diagnostic_updater.period:=0.2"],
        env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT) for i, name in
        enumerate(NAMES)]
    node = rclpy.create_node("pool_probe", context=peer_context)
    diags = Collector()
    node.create_subscription(DiagnosticArray, DIAGNOSTICS, diags, DIAGNOSTICS_QOS)
    model = ServiceModel(node, "lf", NAMES, emap.map_id, len(emap.sample_indices),
                         ReentrantCallbackGroup(), timeout_base_s=HUNG_TIMEOUT_S[0],
                         timeout_per_k_s=HUNG_TIMEOUT_S[1], discovery_s=2.0)
    ex = MultiThreadedExecutor(num_threads=4, context=peer_context)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()

    def server_requests(i: int) -> int:
        st = statuses(diags.msgs).get(f"pool_proc_{i}: model_lf")
        return 0 if st is None else int({kv.key: kv.value for kv in st.values}["requests"])
    try:
        assert wait_until(lambda: len(model.ready_servers()) == 2, CAP_S)
        Y = model(_batch(4))
        assert np.all(np.isfinite(Y))
        assert wait_until(lambda: server_requests(0) > 0 and server_requests(1) > 0, CAP_S)
        procs[1].send_signal(signal.SIGKILL)
        procs[1].wait(10)
        # the dead participant is normally still discovered (lease not expired): its share
        # times out and is sent to the survivor; if DDS has dropped it already, the survivor
        # gets the whole batch at once
        still_listed = len(model.ready_servers()) == 2
        Y = model(_batch(4, 3))
        assert np.all(np.isfinite(Y))
        if still_listed:
            assert model.servers[1].failures == 1 and "timed out" in model.servers[1].last_error
        assert model.servers[0].requests == (3 if still_listed else 2)
        assert wait_until(lambda: server_requests(0) == model.servers[0].requests, CAP_S)
        print(f"dead server still listed: {still_listed}")
    finally:
        model.closing = True
        ex.shutdown()
        th.join(timeout=5)
        node.destroy_node()
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
