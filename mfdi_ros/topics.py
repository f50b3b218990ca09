"""The mfdi interface table (:mod:`mfdi_core.interfaces`) as rclpy objects.

Names and QoS are defined once, as plain data, in :mod:`mfdi_core.interfaces` (importable
without rclpy: the bag files use it too); this module re-exports the names and turns each
:class:`~mfdi_core.interfaces.QosSpec` into an rclpy ``QoSProfile``. It also resolves message
classes from type names (``pkg/msg/Name``) for the raw bag recorder and player.
"""
from __future__ import annotations

import importlib

from rclpy.qos import (
                       DurabilityPolicy,
                       HistoryPolicy,
                       QoSProfile,
                       ReliabilityPolicy,
                       qos_profile_services_default,
)

from mfdi_core import interfaces
from mfdi_core.interfaces import (  # noqa: F401 - re-exported names of the interface table
    COMPRESSED,
    DIAGNOSTICS,
    FAULT_ESTIMATE,
    MODEL_SERVICE,
    STATOR_CURRENTS,
    QosSpec,
)


def qos_profile(spec: QosSpec) -> QoSProfile:
    """The rclpy ``QoSProfile`` of a :class:`~mfdi_core.interfaces.QosSpec`."""
    return QoSProfile(depth=int(spec.depth),
                      history=HistoryPolicy.KEEP_ALL if spec.keep_all else HistoryPolicy.KEEP_LAST,
                      reliability=(ReliabilityPolicy.RELIABLE if spec.reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local
                                  else DurabilityPolicy.VOLATILE))


STATOR_CURRENTS_QOS = qos_profile(interfaces.STATOR_CURRENTS_QOS)
COMPRESSED_QOS = qos_profile(interfaces.COMPRESSED_QOS)
FAULT_ESTIMATE_QOS = qos_profile(interfaces.FAULT_ESTIMATE_QOS)
DIAGNOSTICS_QOS = qos_profile(interfaces.DIAGNOSTICS_QOS)
SERVICE_QOS = qos_profile_services_default


def message_class(msgtype: str) -> type:
    """The Python class of ``pkg/msg/Name`` (stand-in for rosidl_runtime_py's get_message).

    Raises ``LookupError`` naming the type when it is malformed or its package is not installed.
    """
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise LookupError(f"malformed message type name {msgtype!r}")
    pkg, sub, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{sub}"), name)
    except (ImportError, AttributeError):
        raise LookupError(f"unknown message type {msgtype!r}: package {pkg} is not installed "
                          "(no Python module)") from None
