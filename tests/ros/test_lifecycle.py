"""Every mfdi node is a managed node: driven through the standard ``lifecycle_msgs`` services
from a plain rclpy client (nothing of the project on the client side), it starts
``unconfigured``, takes input or serves only while ``active``, deactivates and reactivates, and
its ``shutdown`` ends the process with exit code 0. A node given a missing or corrupt unit file
ends ``configure`` with FAILURE, says why on ``/diagnostics`` and stays alive.

All nodes run at once as real processes (one start-up wait for all of them: lean on a loaded
machine); every wait is on an event with a generous cap.
"""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

#: Generous caps: process start-up (imports, JIT) under heavy load takes tens of seconds.
START_S, CALL_S, GRAPH_S = 180.0, 120.0, 60.0

#: node name -> (module, parameters, how "active" shows from outside: ("service", name) — it
#: serves — or ("subscription", topic) — it takes input)
NODES = {
    "lc_simulator": ("ema_simulator", {"fidelity": "lf", "warm_up": "false"},
                     ("service", "/lc_simulator/run_manoeuvre")),
    "lc_compression": ("compression", {}, ("subscription", "/ema/stator_currents")),
    "lc_model": ("model_server", {"fidelity": "lf", "warm_up": "false",
                                  "service_name": "/lc/model/evaluate"},
                 ("service", "/lc/model/evaluate")),
    "lc_diagnosis": ("diagnosis", {}, ("subscription", "/mfdi/compressed")),
    "lc_monitor": ("fault_monitor", {}, ("subscription", "/mfdi/fault_estimate")),
}


def _popen(name: str, module: str, params: dict, env: dict) -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"mfdi_ros.{module}", "--ros-args", "-r", f"__node:={name}"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


class Supervisor:
    """A plain rclpy lifecycle client: lifecycle_msgs services and a /diagnostics listener."""

    def __init__(self, ctx) -> None:
        self.node = rclpy.create_node("lc_supervisor", context=ctx)
        self.status: dict[str, object] = {}
        self.node.create_subscription(
            DiagnosticArray, "/diagnostics", self._on_diag,
            QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE,
                       durability=QoSDurabilityPolicy.VOLATILE))
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.clients: dict[str, object] = {}

    def _spin(self) -> None:
        try:
            self.ex.spin()
        except Exception:
            pass

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            self.status[st.name] = st

    def client(self, node: str, srv: str):
        key = f"/{node}/{srv}"
        if key not in self.clients:
            self.clients[key] = self.node.create_client(
                {"get_state": GetState, "change_state": ChangeState}[srv], key)
        return self.clients[key]

    def call(self, node: str, srv: str, req):
        cli = self.client(node, srv)
        assert cli.wait_for_service(timeout_sec=START_S), f"/{node}/{srv} never appeared"
        done = threading.Event()
        fut = cli.call_async(req)
        fut.add_done_callback(lambda _f: done.set())
        assert done.wait(CALL_S), f"/{node}/{srv}: no answer within {CALL_S} s"
        return fut.result()

    def state(self, node: str) -> str:
        return self.call(node, "get_state", GetState.Request()).current_state.label

    def change(self, node: str, label: str) -> bool:
        req = ChangeState.Request()
        req.transition.label = label
        return self.call(node, "change_state", req).success

    def active_sign(self, kind: str, name: str) -> bool:
        """Is the node's service offered / its subscription present (as the graph shows)?"""
        if kind == "service":
            return any(n == name for n, _ in self.node.get_service_names_and_types())
        return self.node.count_subscribers(name) > 0

    def wait(self, cond, cap: float = GRAPH_S) -> bool:
        deadline = time.monotonic() + cap
        while not cond() and time.monotonic() < deadline:
            time.sleep(0.05)
        return bool(cond())

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


@pytest.fixture
def supervisor(peer_context):
    s = Supervisor(peer_context)
    yield s
    s.close()


def _stop(procs: dict[str, subprocess.Popen]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.kill()
            p.wait(10)


def test_every_node_is_managed_and_a_bad_unit_fails_configure(tmp_path, ros_env, supervisor):
    corrupt = tmp_path / "corrupt.yaml"
    corrupt.write_text("ke0: [not, a, number\n")
    bad = {"lc_bad_missing": ("model_server", {"fidelity": "lf", "warm_up": "false",
                                               "unit_path": str(tmp_path / "missing.yaml")}),
           "lc_bad_corrupt": ("compression", {"unit_path": str(corrupt)})}
    procs = {name: _popen(name, module, params, ros_env)
             for name, (module, params, *_rest) in {**NODES, **bad}.items()}
    s = supervisor
    try:
        for name in procs:
            assert s.state(name) == "unconfigured", name
        # a missing or corrupt unit file: configure FAILURE, the reason on /diagnostics, alive
        for name, path in (("lc_bad_missing", "missing.yaml"), ("lc_bad_corrupt", "corrupt")):
            assert not s.change(name, "configure")
            assert s.wait(lambda name=name: name + ": lifecycle" in s.status)
            st = s.status[name + ": lifecycle"]
            assert st.level == DiagnosticStatus.ERROR and "configure failed" in st.message \
                and path in st.message, st.message
            assert s.state(name) == "unconfigured" and procs[name].poll() is None
        for name, (_module, _params, (kind, what)) in NODES.items():
            assert not s.active_sign(kind, what), name  # nothing before activate
            assert s.change(name, "configure") and s.state(name) == "inactive", name
            assert not s.active_sign(kind, what), name
            assert s.change(name, "activate") and s.state(name) == "active", name
            assert s.wait(lambda kind=kind, what=what: s.active_sign(kind, what)), name
            assert s.change(name, "deactivate") and s.state(name) == "inactive", name
            assert s.wait(lambda kind=kind, what=what: not s.active_sign(kind, what)), name
            assert s.change(name, "activate"), name
            assert s.wait(lambda kind=kind, what=what: s.active_sign(kind, what)), name
        for name in [*NODES, *bad]:  # from active, and from unconfigured
            assert s.change(name, "shutdown"), name
        for name, p in procs.items():
            out, _ = p.communicate(timeout=60)
            assert p.returncode == 0, (name, out[-3000:])
            assert "FATAL" not in out and "Traceback" not in out, (name, out[-3000:])
    finally:
        _stop(procs)



BENCH_UNIT = "config/units/bench_unit.yaml"


def test_a_graph_of_two_units_refuses_the_foreign_signals(tmp_path, ros_env, peer_context):
    """Compression of the bench unit, diagnosis of the nominal set on the same map: the
    CompressedSignal states its unit, the diagnosis node refuses it (WARN, counted, the reason
    on /diagnostics) and publishes no FaultEstimate."""
    from mfdi_msgs.msg import CompressedSignal, FaultEstimate
    from std_srvs.srv import Trigger

    from mfdi_core.ema.params import EMAParameters, parameter_hash
    from mfdi_ros import launcher
    from mfdi_ros.testing import Collector
    from mfdi_ros.topics import (
        COMPRESSED,
        COMPRESSED_QOS,
        DIAGNOSTICS,
        DIAGNOSTICS_QOS,
        FAULT_ESTIMATE,
        FAULT_ESTIMATE_QOS,
    )

    unit_hash = parameter_hash(EMAParameters.from_yaml(BENCH_UNIT))
    graph = launcher.load_graph(launcher.DEFAULT_GRAPH)
    graph.nodes = [
        launcher.NodeSpec("mfdi_ema_simulator", "ema_simulator", {
            "fidelity": "lf", "warm_up": False, "rate_factor": 0.0, "unit_path": BENCH_UNIT}),
        launcher.NodeSpec("mfdi_compression", "compression", {"unit_path": BENCH_UNIT}),
        launcher.NodeSpec("mfdi_diagnosis", "diagnosis", {
            "map_path": "config/units/bench_unit.map.json", "unit_path": "",
            "diagnostic_updater.period": 0.5})]
    node = rclpy.create_node("unit_probe", context=peer_context)
    got, est, diags = Collector(), Collector(), Collector()
    node.create_subscription(CompressedSignal, COMPRESSED, got, COMPRESSED_QOS)
    node.create_subscription(FaultEstimate, FAULT_ESTIMATE, est, FAULT_ESTIMATE_QOS)
    node.create_subscription(DiagnosticArray, DIAGNOSTICS, diags, DIAGNOSTICS_QOS)
    trigger = node.create_client(Trigger, "/mfdi_ema_simulator/run_manoeuvre")
    ex = SingleThreadedExecutor(context=peer_context)
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()

    def health(key: str) -> str | None:
        for arr in reversed(diags.msgs):
            for st in arr.status:
                if st.name == "mfdi_diagnosis: health":
                    return st.message if key == "message" else \
                        {kv.key: kv.value for kv in st.values}.get(key)
        return None

    def wait(cond, cap: float) -> bool:
        deadline = time.monotonic() + cap
        while not cond() and time.monotonic() < deadline:
            time.sleep(0.05)
        return bool(cond())

    la = launcher.Launcher(graph, env=ros_env, output=None)
    la.start()
    try:
        assert la.wait_up(START_S), la.failure
        assert wait(lambda: int(health("compressed_publishers") or 0) >= 1, GRAPH_S)
        assert trigger.wait_for_service(timeout_sec=GRAPH_S)
        fut = trigger.call_async(Trigger.Request())
        assert wait(fut.done, GRAPH_S) and fut.result().success
        assert wait(lambda: len(got.msgs) >= 1, START_S)
        assert got.msgs[0].parameter_hash == unit_hash
        assert wait(lambda: int(health("rejected_unit") or 0) >= 1, GRAPH_S)
        assert "another unit" in (health("last_rejected") or ""), health("last_rejected")
        assert health("diagnoses") == "0" and est.msgs == []
    finally:
        la.stop()
        ex.shutdown()
        node.destroy_node()
