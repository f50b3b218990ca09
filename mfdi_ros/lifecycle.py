"""A lifecycle supervisor client: the standard ``lifecycle_msgs`` services of managed nodes.

``ros2 lifecycle`` (ros2cli) is not on PyPI; :class:`LifecycleClient` does its part for the
project's launcher (:mod:`mfdi_ros.launcher`: configure all, then activate all) and for
``mfdi lifecycle list | get NODE | set NODE TRANSITION``. It works with any managed node, not
only mfdi's: it calls ``<node>/get_state`` and ``<node>/change_state`` (transitions by label:
``configure``, ``activate``, ``deactivate``, ``cleanup``, ``shutdown``) and lists the nodes that
offer ``get_state``. ``change_state`` answers only success or failure; for the reason, the
client listens on ``/diagnostics`` for the node's ``"<node>: lifecycle"`` status, which an mfdi
node publishes at once when a transition fails (:mod:`mfdi_ros.managed_node`).

The client runs its own rclpy context (no signal handlers: the caller keeps its own) on the
domain it is given, spun by a daemon thread.
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Mapping
from contextlib import contextmanager
from typing import Any

#: The transitions ``set`` accepts (labels of the managed-node state machine).
TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")
#: The states a launcher can bring a graph to, in order.
STATES = ("unconfigured", "inactive", "active")


@contextmanager
def _discovery_env(env: Mapping[str, str] | None):
    """Use ``env``'s discovery range while the context and its node are made (rmw reads the
    process environment then)."""
    key = "ROS_AUTOMATIC_DISCOVERY_RANGE"
    want = None if env is None else env.get(key)
    old = os.environ.get(key)
    if want is not None:
        os.environ[key] = want
    try:
        yield
    finally:
        if want is not None:
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old


def full_name(node: str) -> str:
    """``mfdi_diagnosis`` → ``/mfdi_diagnosis`` (names with a namespace are kept)."""
    return "/" + node.strip("/")


class LifecycleClient:
    """Get and change the state of managed nodes; ``close()`` when done."""

    def __init__(self, domain_id: int | None = None, env: Mapping[str, str] | None = None,
                 name: str = "mfdi_lifecycle_client") -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from mfdi_ros.topics import DIAGNOSTICS, DIAGNOSTICS_QOS

        if domain_id is None and env is not None and env.get("ROS_DOMAIN_ID"):
            domain_id = int(env["ROS_DOMAIN_ID"])
        self.context = rclpy.Context()
        with _discovery_env(env):
            rclpy.init(context=self.context, domain_id=domain_id,
                       signal_handler_options=SignalHandlerOptions.NO)
            self.node = rclpy.create_node(name, context=self.context)
        self._clients: dict[tuple[str, str], Any] = {}
        self._reasons: dict[str, tuple[float, str]] = {}
        self._lock = threading.Lock()
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics,
                                      DIAGNOSTICS_QOS)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True, name="lifecycle-client")
        self._thread.start()

    def _spin(self) -> None:
        try:
            self._executor.spin()
        except Exception:  # the context was shut down under it (close)
            pass

    def _on_diagnostics(self, msg: Any) -> None:
        for st in msg.status:
            node, _, task = st.name.partition(": ")
            if task == "lifecycle" and " failed: " in st.message:
                with self._lock:
                    self._reasons[node] = (time.monotonic(), st.message)

    def _client(self, node: str, kind: str) -> Any:
        from lifecycle_msgs.srv import ChangeState, GetState

        key = (full_name(node), kind)
        if key not in self._clients:
            srv = {"get_state": GetState, "change_state": ChangeState}[kind]
            self._clients[key] = self.node.create_client(srv, f"{key[0]}/{kind}")
        return self._clients[key]

    def _call(self, client: Any, request: Any, timeout_s: float) -> Any:
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout_s):
            client.remove_pending_request(future)
            raise TimeoutError(f"no answer from {client.srv_name} within {timeout_s:g} s")
        return future.result()

    def wait_for(self, node: str, timeout_s: float = 60.0,
                 alive: Callable[[], bool] | None = None) -> bool:
        """Wait until ``node`` offers its lifecycle services; False after ``timeout_s`` or
        once ``alive()`` is false (its process exited)."""
        deadline = time.monotonic() + timeout_s
        clients = [self._client(node, "get_state"), self._client(node, "change_state")]
        while time.monotonic() < deadline:
            if all(c.wait_for_service(timeout_sec=0.2) for c in clients):
                return True
            if alive is not None and not alive():
                return False
        return False

    def _call_idempotent(self, client: Any, request: Any, timeout_s: float,
                         resend_s: float = 2.0) -> Any:
        """``_call`` for a request that may be repeated: sent again every ``resend_s`` until
        answered or ``timeout_s``. Right after discovery a service can answer before it has
        matched the client's reply reader (rclpy warns "failed to send response"), and that
        answer is lost; a second request then gets through."""
        deadline = time.monotonic() + timeout_s
        while True:
            wait = min(resend_s, deadline - time.monotonic())
            try:
                return self._call(client, request, max(wait, 0.0))
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"no answer from {client.srv_name} within "
                                       f"{timeout_s:g} s") from None

    def get_state(self, node: str, timeout_s: float = 60.0) -> str:
        """The node's current state label (``unconfigured``, ``inactive``, ``active``, …)."""
        from lifecycle_msgs.srv import GetState

        client = self._client(node, "get_state")
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError(f"{full_name(node)} offers no {full_name(node)}/get_state")
        answer = self._call_idempotent(client, GetState.Request(), timeout_s)
        return str(answer.current_state.label)

    def transition(self, node: str, label: str, timeout_s: float = 300.0) -> tuple[bool, str]:
        """Ask ``node`` for a transition; ``(True, new state)`` or ``(False, reason)``."""
        from lifecycle_msgs.srv import ChangeState

        if label not in TRANSITIONS:
            raise ValueError(f"unknown transition '{label}' (one of {', '.join(TRANSITIONS)})")
        client = self._client(node, "change_state")
        if not client.wait_for_service(timeout_sec=min(timeout_s, 30.0)):
            return False, f"{full_name(node)} offers no {full_name(node)}/change_state"
        before = self.get_state(node)
        t0 = time.monotonic()
        req = ChangeState.Request()
        req.transition.label = label
        if self._call(client, req, timeout_s).success:
            return True, self.get_state(node)
        return False, self._reason(node, label, before, t0)

    def _reason(self, node: str, label: str, before: str, since: float) -> str:
        """Why a transition failed: the node's lifecycle status, or the state it is in."""
        base = full_name(node).rsplit("/", 1)[-1]
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            with self._lock:
                t, text = self._reasons.get(base, (-1.0, ""))
            if t >= since - 0.5 and text.startswith(label):
                return text
            time.sleep(0.05)
        state = self.get_state(node)
        if state == before:
            return (f"{label} failed (the node is {state}; no reason on /diagnostics: not a "
                    f"transition from {before}, or not an mfdi node)")
        return f"{label} failed; the node is now {state}"

    def list_nodes(self, wait_s: float = 2.0, settle_s: float = 1.0) -> list[str]:
        """Full names of the nodes that offer ``get_state``: discovery goes on until ``settle_s``
        after the first one is seen (the others of a graph are seen within it), or ``wait_s``
        when none is."""
        deadline = time.monotonic() + wait_s
        first_seen: float | None = None
        found: set[str] = set()
        while True:
            for name, types in self.node.get_service_names_and_types():
                if name.endswith("/get_state") and "lifecycle_msgs/srv/GetState" in types:
                    found.add(name[:-len("/get_state")])
            now = time.monotonic()
            if found and first_seen is None:
                first_seen = now
            if now >= deadline or (first_seen is not None and now - first_seen >= settle_s):
                return sorted(found)
            time.sleep(0.1)

    def close(self) -> None:
        import rclpy

        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=2.0)


def run_command(action: str, node: str | None, transition: str | None,
                domain_id: int | None, timeout_s: float, out: Any) -> int:
    """``mfdi lifecycle``: 0 on success, 1 with the reason on stderr-like ``out`` otherwise."""
    client = LifecycleClient(domain_id=domain_id, env=os.environ)
    try:
        if action == "list":
            names = client.list_nodes(wait_s=timeout_s)
            if not names:
                print(f"no managed nodes found within {timeout_s:g} s", file=out)
            for name in names:
                try:
                    state = client.get_state(name, timeout_s=min(timeout_s, 5.0))
                except TimeoutError as exc:
                    state = f"? ({exc})"
                print(f"{name}: {state}", file=out)
            return 0 if names else 1
        if not client.wait_for(node or "", timeout_s):
            print(f"{full_name(node or '')}: no lifecycle services found within "
                  f"{timeout_s:g} s", file=out)
            return 1
        if action == "get":
            print(f"{full_name(node or '')}: {client.get_state(node or '')}", file=out)
            return 0
        ok, text = client.transition(node or "", transition or "")
        print(f"{full_name(node or '')}: {transition} -> {text}" if ok
              else f"{full_name(node or '')}: {text}", file=out)
        return 0 if ok else 1
    finally:
        client.close()
