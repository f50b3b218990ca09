"""Default topic and service names and their QoS, as fixed in ``spec/ros_interfaces.md``.

All names are remappable; nodes take them from here so one table is the single home.
"""
from __future__ import annotations

from rclpy.qos import (
                       DurabilityPolicy,
                       HistoryPolicy,
                       QoSProfile,
                       ReliabilityPolicy,
                       qos_profile_services_default,
)

STATOR_CURRENTS = "/ema/stator_currents"
COMPRESSED = "/mfdi/compressed"
FAULT_ESTIMATE = "/mfdi/fault_estimate"
DIAGNOSTICS = "/diagnostics"
MODEL_SERVICE = {"lf": "/mfdi/model/lf/evaluate", "hf": "/mfdi/model/hf/evaluate"}
#: Model fidelities served over ROS, low to high (the order of the Diagnoser's model list).
FIDELITIES: tuple[str, ...] = tuple(MODEL_SERVICE)

#: Chunks of one manoeuvre: reliable, keep-last deep enough for a whole manoeuvre of chunks
#: (0.6 s at 2 kHz in 50-sample chunks = 24; 10x headroom for longer manoeuvres and bursts).
STATOR_CURRENTS_QOS = QoSProfile(depth=256, history=HistoryPolicy.KEEP_LAST,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
#: One compressed signal per manoeuvre: reliable.
COMPRESSED_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                            reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
#: Latched estimate: late-joining monitors get the latest one.
FAULT_ESTIMATE_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: ROS default for /diagnostics (reliable, volatile, depth 10).
DIAGNOSTICS_QOS = QoSProfile(depth=10)
SERVICE_QOS = qos_profile_services_default
