"""The interface table as plain data (no rclpy): names, QoS specs and the compatible-QoS rule."""
from __future__ import annotations

import enum
from dataclasses import dataclass

import pytest
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosReliability

from mfdi_core import interfaces
from mfdi_core.bags import bagfile
from mfdi_core.ema import FIDELITIES
from mfdi_core.interfaces import DEFAULT_DEPTH, QosSpec, compatible_qos


class _Rel(enum.Enum):  # the rclpy policy enums carry the rmw names, as these do
    RELIABLE = 1
    BEST_EFFORT = 2


class _Dur(enum.Enum):
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class _Hist(enum.Enum):
    KEEP_LAST = 1
    KEEP_ALL = 2
    UNKNOWN = 3


@dataclass
class _Offered:  # what DDS discovery reports: history UNKNOWN, depth 0
    reliability: _Rel = _Rel.RELIABLE
    durability: _Dur = _Dur.VOLATILE
    history: _Hist = _Hist.UNKNOWN
    depth: int = 0


def test_table_names_types_and_qos():
    assert tuple(interfaces.TOPICS) == (interfaces.STATOR_CURRENTS, interfaces.COMPRESSED,
                                        interfaces.FAULT_ESTIMATE, interfaces.DIAGNOSTICS)
    assert interfaces.TOPICS[interfaces.STATOR_CURRENTS] == (
        "mfdi_msgs/msg/StatorCurrents", QosSpec(depth=256))
    assert interfaces.FAULT_ESTIMATE_QOS == QosSpec(depth=1, transient_local=True)
    # the model services are keyed by the fidelity names, in their one order (low to high)
    assert tuple(interfaces.MODEL_SERVICE) == FIDELITIES == ("lf", "hf")


def test_all_reliable_volatile_from_discovery():
    q = compatible_qos([_Offered(), _Offered()])
    assert q == QosSpec(depth=DEFAULT_DEPTH, reliable=True, transient_local=False,
                        keep_all=False)


def test_mixed_reliability_gives_best_effort():
    q = compatible_qos([_Offered(), _Offered(reliability=_Rel.BEST_EFFORT)])
    assert not q.reliable


def test_transient_local_only_if_every_publisher_offers_it():
    latched = _Offered(durability=_Dur.TRANSIENT_LOCAL)
    assert compatible_qos([latched, latched]).transient_local
    assert not compatible_qos([latched, _Offered()]).transient_local


def test_keep_all_only_if_every_profile_is_keep_all():
    assert compatible_qos([_Offered(history=_Hist.KEEP_ALL)] * 2).keep_all
    assert not compatible_qos([_Offered(history=_Hist.KEEP_ALL),
                               _Offered(history=_Hist.KEEP_LAST, depth=5)]).keep_all
    # discovery reports UNKNOWN: never keep-all
    assert not compatible_qos([_Offered()]).keep_all


def test_depth_is_deepest_offered_but_at_least_the_floor():
    assert compatible_qos([_Offered(depth=3)]).depth == DEFAULT_DEPTH
    assert compatible_qos([_Offered(depth=3)], depth=1).depth == 3
    assert compatible_qos([_Offered(depth=5), _Offered(depth=300)], depth=256).depth == 300
    assert compatible_qos([_Offered(depth=0)], depth=256).depth == 256


def test_rosbags_records_work_too():
    zero = bagfile.bag_qos(QosSpec(depth=1)).deadline
    rec = [Qos(history=QosHistory.KEEP_ALL, depth=0, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL, deadline=zero, lifespan=zero,
               liveliness=bagfile.bag_qos(QosSpec(depth=1)).liveliness,
               liveliness_lease_duration=zero, avoid_ros_namespace_conventions=False)]
    assert compatible_qos(rec, depth=10) == QosSpec(depth=10, reliable=True,
                                                    transient_local=True, keep_all=True)
    rec.append(bagfile.bag_qos(QosSpec(depth=40, reliable=False)))
    assert compatible_qos(rec, depth=10) == QosSpec(depth=40, reliable=False)


@pytest.mark.parametrize("spec", [QosSpec(depth=256), QosSpec(depth=1, transient_local=True),
                                  QosSpec(depth=7, reliable=False, keep_all=True)])
def test_spec_roundtrips_through_a_bag_record(spec):
    assert compatible_qos([bagfile.bag_qos(spec)], depth=0) == spec


def test_no_offered_profile_is_an_error():
    with pytest.raises(ValueError, match="no offered QoS"):
        compatible_qos([])
