"""Multi-process tests of the onboard graph, started with the project launcher.

* end to end: simulator (k1 = 0.3) → compression → diagnosis (with two HF model servers) →
  FaultEstimate within a bounded time, friction within 0.05, the others near nominal,
  ``/diagnostics`` friction WARN/ERROR and the others OK; then a fault_monitor process started
  after the estimate still receives it (transient-local).
* a model_server killed mid-diagnosis and restarted: the diagnosis node keeps running and uses
  it again, without a restart.
"""
from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from mfdi_msgs.msg import CompressedSignal, FaultEstimate
from std_srvs.srv import Trigger

from mfdi_ros import diagnostics as diag
from mfdi_ros import launcher
from mfdi_ros.node_common import as_array
from mfdi_ros.probe import GraphProbe
from mfdi_ros.testing import Collector, statuses, wait_until
from mfdi_ros.topics import (
    COMPRESSED,
    COMPRESSED_QOS,
    DIAGNOSTICS,
    DIAGNOSTICS_QOS,
    FAULT_ESTIMATE,
    FAULT_ESTIMATE_QOS,
)

REPO = Path(__file__).resolve().parents[2]
K_TRUE = [0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
#: Cap on the wait for a diagnosis's outcome. The tests wait on events (the estimate, a
#: failed diagnosis, a node that exited), never on the machine's speed: the cap only ends a
#: hung graph, and is generous (a default diagnosis takes seconds on an idle machine, several
#: minutes with many other processes on two cores). How fast it is: benchmarks/.
OUTCOME_WITHIN_S = 900.0
#: Cap on a node's start-up (imports, map, compiled models; under heavy load over a minute).
START_WITHIN_S = 300.0


class Probe(GraphProbe):
    """The test's observer of the graph (a :class:`GraphProbe`): fault estimates and
    ``/diagnostics`` collected, a ``CompressedSignal`` publisher and the simulator's
    ``run_manoeuvre`` client."""

    def __init__(self, domain_id: int) -> None:
        super().__init__("graph_probe", domain_id)
        self.est, self.diag = Collector(), Collector()
        self.node.create_subscription(FaultEstimate, FAULT_ESTIMATE, self.est,
                                      FAULT_ESTIMATE_QOS)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self.diag, DIAGNOSTICS_QOS)
        self.pub = self.node.create_publisher(CompressedSignal, COMPRESSED, COMPRESSED_QOS)
        self.trigger = self.node.create_client(Trigger, "/mfdi_ema_simulator/run_manoeuvre")
        self.start()

    def status(self, name):
        return statuses(self.diag.msgs).get(name)

    def level(self, name):
        st = self.status(name)
        return None if st is None else st.level

    def value(self, name, key):
        st = self.status(name)
        return None if st is None else {kv.key: kv.value for kv in st.values}.get(key)


@pytest.fixture
def probe(ros_domain, monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # the graph's processes
    p = Probe(ros_domain)
    yield p
    p.close()


def _graph(overrides: dict) -> launcher.GraphSpec:
    g = launcher.load_graph(REPO / "config" / "graph.yaml")
    for (node, param), value in overrides.items():
        g.set_parameter(node, param, value)
    return g


def _ended(la: launcher.Launcher, probe: Probe) -> bool:
    """A diagnosis failed or a node of the graph exited: no estimate is coming."""
    return probe.value("mfdi_diagnosis: health", "failed") not in (None, "0") \
        or len(la.alive()) < len(la.procs)


def test_end_to_end_friction_fault(ros_env, probe):
    # Fixed relative costs and no wall-clock cap make the diagnosis deterministic (the same
    # inputs give the same estimate whatever the machine load); budget 40 keeps it short.
    # the actuator in a switching realisation of its own (as any real one), fixed for the test
    g = _graph({("mfdi_ema_simulator", "fault"): K_TRUE,
                ("mfdi_ema_simulator", "noise_std"): 0.0,
                ("mfdi_ema_simulator", "realisation"): 700_000_001,
                ("mfdi_diagnosis", "method"): "nm-mfei",
                ("mfdi_diagnosis", "budget"): 40.0,
                ("mfdi_diagnosis", "costs"): [0.08, 1.0],
                ("mfdi_diagnosis", "max_wall_s"): 0.0})
    # the default graph's two HF servers share the pool; a third on the first one's service
    # name answers the same requests (redundancy)
    g.nodes.insert(2, launcher.NodeSpec("mfdi_model_hf_3", "model_server", {"fidelity": "hf"}))
    mon = [n for n in g.nodes if n.executable == "fault_monitor"][0]
    g.nodes.remove(mon)  # started late, below
    lines: list[tuple[str, str]] = []
    la = launcher.Launcher(g, env=ros_env, output=None)
    la.on_line.append(lambda n, s: lines.append((n, s)))
    la.start()
    try:
        assert wait_until(lambda: probe.trigger.service_is_ready()
                          and probe.level("mfdi_diagnosis: model_service_hf") == diag.OK
                          and probe.level("mfdi_diagnosis: model_service_lf") == diag.OK,
                          START_WITHIN_S), \
            "graph did not come up:\n" + "\n".join(map(str, lines[-30:]))
        # the diagnosis node has discovered its inputs (compression and simulator): a manoeuvre
        # published before that would not reach it (volatile topics)
        assert wait_until(lambda: all(
            int(probe.value("mfdi_diagnosis: health", key) or 0) >= 1
            for key in ("compressed_publishers", "currents_publishers")), START_WITHIN_S)
        fut = probe.trigger.call_async(Trigger.Request())
        assert wait_until(fut.done, START_WITHIN_S) and fut.result().success
        mid = int(fut.result().message.split("=")[1])
        t0 = time.monotonic()

        def estimated() -> bool:
            return any(e.manoeuvre_id == mid for e in probe.est.msgs)

        wait_until(lambda: estimated() or _ended(la, probe), OUTCOME_WITHIN_S, step_s=0.1)
        latency = time.monotonic() - t0
        assert estimated(), (f"no estimate after {latency:.0f} s (diagnosis failed or a node "
                             "exited):\n" + "\n".join(map(str, lines[-40:])))
        e = [e for e in probe.est.msgs if e.manoeuvre_id == mid][0]
        k = dict(zip(e.names, e.k, strict=True))
        print(f"estimate after {latency:.1f} s: {np.round(e.k, 3).tolist()} "
              f"evaluations={list(e.evaluations)} delta*={e.discrepancy:.3g}")
        assert abs(k["friction"] - 0.3) <= 0.05
        # the local stage fitted the full signal the diagnosis node reassembled itself
        assert wait_until(lambda: probe.value("mfdi_diagnosis: health",
                                              "local_observation_last") == "full", 10)
        assert probe.value("mfdi_diagnosis: health", "local_fallbacks") == "0"
        # every estimate carries its uncertainty and the fit its adequacy; with the 40-point
        # map and an independent realisation the other modes are not always near 0 (the map
        # cannot separate them: docs/identification.md), but their intervals must then say so
        assert len(e.k_std) == len(e.k_low) == len(e.k_high) == 7
        assert all(lo <= v <= hi for lo, v, hi in zip(e.k_low, e.k, e.k_high, strict=True))
        assert np.isfinite(e.adequacy) and np.isfinite(e.adequacy_p_value)
        for name in ("short_circuit_a", "short_circuit_b", "short_circuit_c"):
            assert k[name] < 0.1, f"{name} = {k[name]:.3f} not near nominal"
        # /diagnostics: friction WARN or ERROR, the other fault modes OK (noise or an
        # unidentified mode never raises an alarm: the levels come from the lower bound)
        def fault_statuses_current():
            return all(probe.value(f"mfdi: {n}", "manoeuvre_id") == str(mid) for n in e.names)
        assert wait_until(fault_statuses_current, 10)
        assert probe.status("mfdi: friction").level in (diag.WARN, diag.ERROR)
        for name in e.names[1:]:
            assert probe.status(f"mfdi: {name}").level == diag.OK, name
        # no failed model calls with two HF servers on one service name
        assert probe.value("mfdi_diagnosis: model_service_hf", "failures") == "0"
        assert probe.value("mfdi_diagnosis: model_service_lf", "failures") == "0"
        assert probe.value("mfdi_diagnosis: health", "failed") == "0"
        # where the HF calls' time went: mostly in the servers, a little in the transport
        served = float(probe.value("mfdi_diagnosis: model_service_hf", "served_s"))
        overhead = float(probe.value("mfdi_diagnosis: model_service_hf",
                                     "mean_call_overhead_s"))
        mean_latency = float(probe.value("mfdi_diagnosis: model_service_hf", "mean_latency_s"))
        assert served > 0 and 0 <= overhead < mean_latency
        assert e.evaluations[1] > 0
        for srv in ("mfdi_model_hf", "mfdi_model_hf_2", "mfdi_model_hf_3"):
            assert wait_until(lambda s=srv: (probe.value(f"{s}: model_hf", "requests")
                                             or "0") != "0", 5), srv
        # a fault_monitor started after the estimate still gets it (transient-local)
        la.graph.nodes.append(mon)
        la.start_node(mon)
        assert wait_until(lambda: any(n == mon.name and f"FAULT ESTIMATE manoeuvre {mid}" in s
                                      for n, s in lines), START_WITHIN_S)
        assert la.alive() == list(la.procs)
    finally:
        codes = la.stop()
    assert all(c == 0 for c in codes.values()), (codes, {
        n: list(la.procs[n].lines)[-15:] for n, c in codes.items() if c != 0})


@pytest.fixture(scope="module")
def reference():
    from mfdi_core.compression import load_default_map
    from mfdi_core.ema import simulate

    emap = load_default_map()
    sim = simulate(K_TRUE, fidelity="hf")
    return emap, np.asarray(emap.transform(sim.current, manoeuvre=sim.manoeuvre,
                                           sample_rate_hz=emap.sample_rate_hz))


def test_model_server_killed_mid_diagnosis_and_restarted(ros_env, probe, reference):
    emap, ref = reference
    g = _graph({("mfdi_diagnosis", "budget"): 20.0,
                ("mfdi_diagnosis", "max_wall_s"): 30.0,
                ("mfdi_diagnosis", "timeouts.hf_per_vector_s"): 3.0,
                ("mfdi_diagnosis", "timeouts.base_s"): 1.0,
                ("mfdi_diagnosis", "pools.hf"): [""],
                ("mfdi_diagnosis", "local_stage"): "map",   # the test is about the server
                ("mfdi_diagnosis", "local_budget"): 300})
    # one HF server (the default graph's second one would take over when it is killed)
    g.nodes = [n for n in g.nodes if n.executable in ("model_server", "diagnosis")
               and n.name != "mfdi_model_hf_2"]
    la = launcher.Launcher(g, env=ros_env, output=None)
    lines: list[tuple[str, str]] = []
    la.on_line.append(lambda n, s: lines.append((n, s)))
    la.start()

    def send(mid):
        msg = CompressedSignal(manoeuvre_id=mid, map_id=emap.map_id)
        msg.sample_indices = as_array("I", emap.sample_indices)
        msg.values = as_array("d", ref)
        probe.pub.publish(msg)

    def hf_calls():
        return int(probe.value("mfdi_diagnosis: model_service_hf", "calls") or 0)
    try:
        assert wait_until(lambda: probe.pub.get_subscription_count() > 0 and
                          probe.level("mfdi_diagnosis: model_service_hf") == diag.OK,
                          START_WITHIN_S)
        send(101)
        # kill the HF server while the diagnosis is using it
        assert wait_until(lambda: hf_calls() >= 1 and "diagnosing manoeuvre 101" in
                          probe.status("mfdi_diagnosis: health").message, OUTCOME_WITHIN_S)
        la.kill_node("mfdi_model_hf", signal.SIGKILL)
        la.procs["mfdi_model_hf"].popen.wait(10)
        assert wait_until(lambda: any(e.manoeuvre_id == 101 for e in probe.est.msgs)
                          or probe.value("mfdi_diagnosis: health", "failed") == "1",
                          OUTCOME_WITHIN_S, step_s=0.1), \
            "\n".join(map(str, lines[-30:]))
        assert la.procs["mfdi_diagnosis"].popen.poll() is None  # still running
        n_lines = len(lines)
        la.restart_node("mfdi_model_hf")
        assert wait_until(lambda: any(n == "mfdi_model_hf" and "serving HF" in t
                                      for n, t in lines[n_lines:]), START_WITHIN_S)
        assert wait_until(lambda: "diagnosing" not in
                          probe.status("mfdi_diagnosis: health").message, OUTCOME_WITHIN_S)
        # discovered again by the same client (the status message stays WARN with the text of
        # the last failure, which itself may say "no server discovered", until a call
        # succeeds: check the structured key, not the message)
        assert wait_until(lambda: probe.value("mfdi_diagnosis: model_service_hf",
                                              "servers_discovered") == "1/1",
                          START_WITHIN_S), \
            "\n".join(map(str, lines[-20:]))
        before = int(probe.value("mfdi_model_hf: model_hf", "requests") or 0)
        failed = probe.value("mfdi_diagnosis: health", "failed")
        send(102)
        wait_until(lambda: any(e.manoeuvre_id == 102 for e in probe.est.msgs)
                   or probe.value("mfdi_diagnosis: health", "failed") != failed
                   or la.procs["mfdi_diagnosis"].popen.poll() is not None,
                   OUTCOME_WITHIN_S, step_s=0.1)
        assert any(e.manoeuvre_id == 102 for e in probe.est.msgs), \
            "\n".join(map(str, lines[-30:]))
        e = [e for e in probe.est.msgs if e.manoeuvre_id == 102][0]
        assert e.evaluations[1] > 0  # the restarted HF server was used
        assert wait_until(lambda: int(probe.value("mfdi_model_hf: model_hf", "requests")
                                      or 0) > before, 5)
        assert la.procs["mfdi_diagnosis"].popen.poll() is None
    finally:
        codes = la.stop()
    assert codes["mfdi_diagnosis"] == 0 and codes["mfdi_model_lf"] == 0
