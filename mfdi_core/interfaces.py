"""The mfdi ROS interfaces as plain data: topic and service names, message types, QoS.

This is the single home of the default names and QoS fixed in docs/contracts.md §4 (all
names are remappable). It imports neither rclpy nor rosbags, so both sides use it: the nodes
turn the :class:`QosSpec` records into rclpy ``QoSProfile`` objects (:mod:`mfdi_ros.topics`),
the bag files into rosbags ``Qos`` records (:mod:`mfdi_core.bags.bagfile`).

The fidelity names keyed in :data:`MODEL_SERVICE` are :data:`mfdi_core.ema.FIDELITIES`, in
that order (low to high).
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

STATOR_CURRENTS = "/ema/stator_currents"
COMPRESSED = "/mfdi/compressed"
FAULT_ESTIMATE = "/mfdi/fault_estimate"
DIAGNOSTICS = "/diagnostics"
#: ``EvaluateModel`` service of each model fidelity, low to high (``mfdi_core.ema.FIDELITIES``).
MODEL_SERVICE: dict[str, str] = {"lf": "/mfdi/model/lf/evaluate",
                                 "hf": "/mfdi/model/hf/evaluate"}

STATOR_CURRENTS_TYPE = "mfdi_msgs/msg/StatorCurrents"
COMPRESSED_TYPE = "mfdi_msgs/msg/CompressedSignal"
FAULT_ESTIMATE_TYPE = "mfdi_msgs/msg/FaultEstimate"
DIAGNOSTICS_TYPE = "diagnostic_msgs/msg/DiagnosticArray"

#: Depth used where nothing else says how deep a queue must be (as ``ros2 bag`` does).
DEFAULT_DEPTH = 100


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data: keep-last ``depth`` (or keep-all), reliability, durability.

    Deadline, lifespan and liveliness are left at the rmw defaults (unspecified).
    """

    depth: int
    reliable: bool = True
    transient_local: bool = False
    keep_all: bool = False


#: Chunks of one manoeuvre: reliable, keep-last deep enough for a whole manoeuvre of chunks
#: (0.6 s at 2 kHz in 50-sample chunks = 24; 10x headroom for longer manoeuvres and bursts).
STATOR_CURRENTS_QOS = QosSpec(depth=256)
#: One compressed signal per manoeuvre: reliable.
COMPRESSED_QOS = QosSpec(depth=10)
#: Latched estimate: late-joining monitors get the latest one.
FAULT_ESTIMATE_QOS = QosSpec(depth=1, transient_local=True)
#: ROS default for /diagnostics (reliable, volatile, depth 10).
DIAGNOSTICS_QOS = QosSpec(depth=10)

#: The mfdi topics: name -> (message type, QoS).
TOPICS: dict[str, tuple[str, QosSpec]] = {
    STATOR_CURRENTS: (STATOR_CURRENTS_TYPE, STATOR_CURRENTS_QOS),
    COMPRESSED: (COMPRESSED_TYPE, COMPRESSED_QOS),
    FAULT_ESTIMATE: (FAULT_ESTIMATE_TYPE, FAULT_ESTIMATE_QOS),
    DIAGNOSTICS: (DIAGNOSTICS_TYPE, DIAGNOSTICS_QOS),
}


def _policy(value: Any) -> str:
    """The name of a QoS policy value (rclpy and rosbags enums both carry the rmw names)."""
    return str(getattr(value, "name", value)).upper()


def compatible_qos(offered: Iterable[Any], depth: int = DEFAULT_DEPTH) -> QosSpec:
    """A QoS that matches every offered profile of a topic (derived as ``ros2 bag`` does).

    ``offered`` are the publishers' profiles as DDS discovery reports them (rclpy
    ``QoSProfile``) or as a bag recorded them (rosbags ``Qos``): anything with
    ``reliability``, ``durability``, ``history`` and ``depth``. Reliable or transient-local
    only if every profile offers it (a stricter request would not match the others); keep-all
    only if every profile is keep-all. The depth is the deepest offered one, but at least
    ``depth`` (discovery does not report history and depth: they come as ``UNKNOWN``/0).
    Raises ``ValueError`` without any offered profile (nothing to be compatible with).
    """
    offered = list(offered)
    if not offered:
        raise ValueError("no offered QoS profile to derive a compatible QoS from")
    return QosSpec(
        depth=max([int(depth)] + [int(q.depth) for q in offered]),
        reliable=all(_policy(q.reliability) == "RELIABLE" for q in offered),
        transient_local=all(_policy(q.durability) == "TRANSIENT_LOCAL" for q in offered),
        keep_all=all(_policy(q.history) == "KEEP_ALL" for q in offered))
