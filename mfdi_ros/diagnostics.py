"""A small ``/diagnostics`` publisher (the project's stand-in for ``diagnostic_updater``).

Same conventions as upstream: statuses are named ``"<node name>: <task name>"``, levels are the
``DiagnosticStatus`` byte constants, ``hardware_id`` is set on every status, and the period is the
parameter ``diagnostic_updater.period`` (seconds). Tasks are callables that fill a
:class:`Status` and are run from a node timer; :meth:`Updater.force_update` publishes at once
(e.g. right after an input was rejected). Extra statuses with their own names (one per fault
mode, ``"mfdi: friction"``) are added with :meth:`Updater.add_extra`.
"""
from __future__ import annotations

from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.node import Node

from mfdi_ros.topics import DIAGNOSTICS, DIAGNOSTICS_QOS

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def level_name(level: bytes) -> str:
    """``b'\\x01'`` → ``"WARN"`` (ints, as some bag readers decode octets, are accepted too)."""
    if isinstance(level, int):
        level = bytes([level])
    return LEVEL_NAMES.get(level, repr(level))


class Status:
    """Mutable status filled by a task: ``summary(level, message)`` and ``add(key, value)``."""

    def __init__(self, name: str, hardware_id: str) -> None:
        self.name, self.hardware_id = name, hardware_id
        self.level, self.message = OK, ""
        self.values: list[tuple[str, str]] = []

    def summary(self, level: bytes, message: str) -> Status:
        self.level, self.message = level, message
        return self

    def add(self, key: str, value: object) -> Status:
        self.values.append((str(key), str(value)))
        return self

    def to_msg(self) -> DiagnosticStatus:
        return DiagnosticStatus(level=self.level, name=self.name, message=self.message,
                                hardware_id=self.hardware_id,
                                values=[KeyValue(key=k, value=v) for k, v in self.values])


Task = Callable[[Status], object]


class Updater:
    """Publishes the node's diagnostic tasks on ``/diagnostics`` every ``period`` seconds."""

    def __init__(self, node: Node, hardware_id: str = "", period: float = 1.0,
                 callback_group=None) -> None:
        self.node, self.hardware_id = node, hardware_id
        self._tasks: list[tuple[str, Task]] = []
        self._extra: list[Callable[[], list[Status]]] = []
        if not node.has_parameter("diagnostic_updater.period"):
            node.declare_parameter("diagnostic_updater.period", float(period), ParameterDescriptor(
                description="seconds between /diagnostics publications", read_only=True,
                floating_point_range=[FloatingPointRange(from_value=0.05, to_value=60.0)]))
        self.period = float(node.get_parameter("diagnostic_updater.period").value)
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._timer = node.create_timer(self.period, self.force_update,
                                        callback_group=callback_group)

    def add(self, task_name: str, fn: Task) -> None:
        """Add a task; its status is named ``"<node name>: <task_name>"``."""
        self._tasks.append((f"{self.node.get_name()}: {task_name}", fn))

    def add_extra(self, fn: Callable[[], list[Status]]) -> None:
        """Add a producer of fully named statuses (e.g. one per fault mode)."""
        self._extra.append(fn)

    def clear(self) -> None:
        """Remove every task and producer (a managed node's ``cleanup``)."""
        self._tasks.clear()
        self._extra.clear()

    def status(self, name: str) -> Status:
        """A blank status with this updater's hardware id."""
        return Status(name, self.hardware_id)

    def collect(self) -> list[Status]:
        """Run every task once and return the statuses (a failing task reports ERROR)."""
        out: list[Status] = []
        for name, fn in self._tasks:
            st = Status(name, self.hardware_id)
            try:
                fn(st)
            except Exception as exc:  # a broken task must not stop the other statuses
                st.summary(ERROR, f"diagnostic task failed: {exc!r}")
            out.append(st)
        for fn in self._extra:
            try:
                out.extend(fn())
            except Exception as exc:
                out.append(Status(f"{self.node.get_name()}: diagnostics", self.hardware_id)
                           .summary(ERROR, f"diagnostic producer failed: {exc!r}"))
        return out

    def force_update(self) -> None:
        """Publish all statuses now."""
        if not self.node.context.ok():
            return
        msg = DiagnosticArray(status=[s.to_msg() for s in self.collect()])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)
