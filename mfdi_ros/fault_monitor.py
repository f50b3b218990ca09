"""``fault_monitor`` node: the example flight-control-side consumer (the pattern to copy).

It subscribes to ``/mfdi/fault_estimate`` with the publisher's QoS (reliable, transient-local:
a monitor that starts late still receives the latest estimate) and to ``/diagnostics``, and for
each estimate prints one line and logs it: the fault vector, δ*, the method, the evaluations,
and the worst diagnostic level among the statuses whose name starts with ``status_prefix``.
With ``log_file`` set, each estimate is also appended to that file as one JSON line. Only the
latest :data:`KEEP_ESTIMATES` estimates stay in memory (``received`` counts every one).
"""
from __future__ import annotations

import json
import time
from collections import deque
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray

from mfdi_ros import diagnostics as diag
from mfdi_ros.managed_node import ManagedNode
from mfdi_ros.node_common import run_node
from mfdi_ros.topics import DIAGNOSTICS, DIAGNOSTICS_QOS, FAULT_ESTIMATE, FAULT_ESTIMATE_QOS

NODE_NAME = "mfdi_fault_monitor"
#: Estimates kept in memory (``received`` counts them all).
KEEP_ESTIMATES = 100


class FaultMonitorNode(ManagedNode):
    """Print and log every ``FaultEstimate`` and the worst ``/diagnostics`` level (managed
    node: subscribed while active; ``configure`` checks that ``log_file`` can be appended to).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        from mfdi_msgs.msg import FaultEstimate

        self._estimate_type = FaultEstimate
        p = self.params
        p.declare("status_prefix", "mfdi", "consider /diagnostics statuses whose name starts "
                  "with this ('' = all)")
        p.declare("log_file", "", "append each estimate as a JSON line to this file ('' = no)")
        p.declare("print", True, "print each estimate on stdout")
        #: the latest estimates (bounded: a long run must not grow the node), and how many came
        self.estimates: deque[Any] = deque(maxlen=KEEP_ESTIMATES)
        self.received = 0
        self.levels: dict[str, bytes] = {}
        self.messages: dict[str, str] = {}
        self._worst_reported: bytes | None = None

    def configure(self) -> None:
        path = str(self.params.value("log_file"))
        if path:
            with open(path, "a", encoding="utf-8"):
                pass  # refuse a log file that cannot be written now, not at the first estimate

    def activate(self) -> None:
        self.while_active(self.create_subscription(
            self._estimate_type, FAULT_ESTIMATE, self._on_estimate, FAULT_ESTIMATE_QOS))
        self.while_active(self.create_subscription(
            DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS))
        p = self.params
        self.get_logger().info(f"ready: status_prefix={p.value('status_prefix')}, "
                               f"log_file={p.value('log_file')}")

    def worst(self) -> tuple[bytes, str]:
        """The worst level among the watched statuses and the name of one status at it."""
        prefix = self.params.value("status_prefix")
        items = [(lvl, name) for name, lvl in self.levels.items() if name.startswith(prefix)]
        if not items:
            return diag.OK, ""
        return max(items)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        own = f"{self.get_name()}: "
        for st in msg.status:
            if st.name.startswith(own):  # the monitor does not watch itself
                continue
            level = st.level if isinstance(st.level, bytes) else bytes([st.level])
            self.levels[st.name] = level
            self.messages[st.name] = st.message
        level, name = self.worst()
        if level != self._worst_reported and self.estimates:
            self._worst_reported = level
            self.get_logger().info(f"worst diagnostic level now {diag.level_name(level)}"
                                   + (f" ({name}: {self.messages.get(name, '')})" if name else ""))

    def _on_estimate(self, msg: Any) -> None:
        self.estimates.append(msg)
        self.received += 1
        level, name = self.worst()
        ks = ", ".join(f"{n}={v:.3f}" for n, v in zip(msg.names, msg.k, strict=False))
        line = (f"manoeuvre {msg.manoeuvre_id}: {ks} | delta*={msg.discrepancy:.4g} "
                f"{msg.method} evaluations={list(msg.evaluations)} "
                f"{'converged' if msg.converged else 'not converged'} "
                f"elapsed {msg.elapsed_s:.1f} s | worst diagnostic level "
                f"{diag.level_name(level)}" + (f" ({name})" if name else ""))
        self.get_logger().info(line)
        if self.params.value("print"):
            print(f"FAULT ESTIMATE {line}", flush=True)
        path = self.params.value("log_file")
        if path:
            record = {"received_unix_s": time.time(), "manoeuvre_id": msg.manoeuvre_id,
                      "names": list(msg.names), "k": list(msg.k),
                      "discrepancy": msg.discrepancy, "method": msg.method,
                      "evaluations": list(msg.evaluations), "model_cost_s": msg.model_cost_s,
                      "elapsed_s": msg.elapsed_s, "converged": msg.converged,
                      "worst_level": diag.level_name(level)}
            with open(path, "a", encoding="utf-8") as f:
                f.write(json.dumps(record) + "\n")


def main(args: list[str] | None = None) -> int:
    return run_node(FaultMonitorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
