"""Record live topics into a rosbag2 MCAP bag (``mfdi bag record DIR [--topics ...]``).

Subscriptions are raw (the CDR bytes go to the bag untouched), written with the receive time
(node clock) as log time by :class:`mfdi_core.bags.rosbag.BagWriter` (rosbags, metadata.yaml v9).

* The mfdi topics (:data:`mfdi_core.interfaces.TOPICS`) are subscribed at once with their
  documented QoS, so nothing published after the recorder is up is missed. Other topics are
  subscribed when a publisher appears, with a QoS compatible with every publisher
  (reliable/transient-local only if all publishers offer it), as ``ros2 bag record`` does
  (:func:`mfdi_core.interfaces.compatible_qos`, shared with the player).
* Each topic enters the bag with its first message; its ``offered_qos_profiles`` are the QoS
  profiles the publishers offer, as DDS discovery reports them (history and depth are not
  propagated by discovery and show as ``unknown``/0, exactly as with ``ros2 bag record``).
* The bag is written to a hidden partial directory and renamed into place when recording stops
  (SIGINT/SIGTERM, ``--duration`` or ``--max-messages``); a killed recorder leaves only the
  hidden ``.<name>.partial-<pid>`` directory, never a bag that looks complete.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from mfdi_core import interfaces
from mfdi_core.bags import rosbag
from mfdi_ros.arguments import add_record_arguments
from mfdi_ros.node_common import StopSignals, stop_requested
from mfdi_ros.topics import message_class, qos_profile

NODE_NAME = "mfdi_bag_record"

#: Topics recorded when none are named: the mfdi graph (:data:`mfdi_core.interfaces.TOPICS`).
DEFAULT_TOPICS: tuple[str, ...] = tuple(interfaces.TOPICS)
#: Never recorded by ``--all``.
EXCLUDED_FROM_ALL: frozenset[str] = frozenset({"/parameter_events", "/rosout"})


def _qos_time(duration: Any) -> QosTime:
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec=sec, nsec=nsec)


def to_bag_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile as a rosbags ``Qos`` record (same rmw enum values)."""
    return Qos(history=QosHistory(int(profile.history)), depth=int(profile.depth),
               reliability=QosReliability(int(profile.reliability)),
               durability=QosDurability(int(profile.durability)),
               deadline=_qos_time(profile.deadline), lifespan=_qos_time(profile.lifespan),
               liveliness=QosLiveliness(int(profile.liveliness)),
               liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


class BagRecorderNode(Node):
    """Subscribe raw to topics and append every message to a :class:`rosbag.BagWriter`."""

    def __init__(self, out: str, *, topics: Sequence[str] | None = None, all_topics: bool = False,
                 max_messages: int = 0, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        self.all_topics = bool(all_topics)
        self.wanted = list(topics) if topics else ([] if all_topics else list(DEFAULT_TOPICS))
        self.max_messages = int(max_messages)
        self.count = 0
        self.problems: list[str] = []
        self._subs: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._sub_qos: dict[str, QoSProfile] = {}
        self._skipped: set[str] = set()
        self.writer = rosbag.BagWriter(out, custom_data={"mfdi.recorder": NODE_NAME})
        self.writer.open()
        for topic in self.wanted:
            if topic in interfaces.TOPICS:  # known type and QoS: subscribe before publishers
                msgtype, spec = interfaces.TOPICS[topic]
                self._subscribe(topic, msgtype, qos_profile(spec))
        self._scan()
        self._timer = self.create_timer(0.2, self._scan)

    @property
    def done(self) -> bool:
        """True once ``max_messages`` messages are recorded."""
        return bool(self.max_messages) and self.count >= self.max_messages

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile) -> None:
        try:
            cls = message_class(msgtype)
            rosbag.resolve_type(self.writer.ts, msgtype)
        except (LookupError, rosbag.BagError) as exc:
            if topic not in self._skipped:
                self._skipped.add(topic)
                self.problems.append(f"{topic}: {exc}")
                self.get_logger().error(f"not recording {topic}: {exc}")
            return
        self._types[topic] = msgtype
        self._sub_qos[topic] = qos
        self._subs[topic] = self.create_subscription(
            cls, topic, lambda raw, t=topic: self._on_message(t, raw), qos, raw=True)
        self.get_logger().info(f"recording {topic} ({msgtype})")

    def _scan(self) -> None:
        """Subscribe to wanted topics that now have publishers."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic in self._skipped:
                continue
            if self.all_topics and not self.wanted:
                if topic in EXCLUDED_FROM_ALL:
                    continue
            elif topic not in self.wanted:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos or not types:
                continue
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; "
                                          f"recording {types[0]}")
            known = interfaces.TOPICS.get(topic)
            depth = max(interfaces.DEFAULT_DEPTH, known[1].depth if known else 0)
            qos = qos_profile(interfaces.compatible_qos([i.qos_profile for i in infos], depth))
            self._subscribe(topic, types[0], qos)

    def _offered(self, topic: str) -> list[Qos]:
        infos = self.get_publishers_info_by_topic(topic)
        if infos:
            return [to_bag_qos(i.qos_profile) for i in infos]
        return [to_bag_qos(self._sub_qos[topic])]

    def _on_message(self, topic: str, raw: bytes) -> None:
        if self.done:
            return
        t_ns = self.get_clock().now().nanoseconds
        if topic not in self.writer.topics:
            self.writer.add_topic(topic, self._types[topic], self._offered(topic))
        self.writer.write_raw(topic, t_ns, raw)
        self.count += 1

    def finish(self) -> str:
        """Close the bag (rename into place); return a one-line summary."""
        self.destroy_timer(self._timer)
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs.clear()
        counts = self.writer.topics
        if not counts:
            self.writer.abort()
            return f"nothing recorded: no messages on {', '.join(self.wanted) or 'any topic'}"
        path = self.writer.close()
        return (f"recorded {sum(counts.values())} messages to {path}: "
                + ", ".join(f"{t} {n}" for t, n in counts.items()))


def run(args: argparse.Namespace, ros_args: Sequence[str] | None = None) -> int:
    """Record until stopped; return the exit code (0 bag written, 2 error/nothing recorded)."""
    StopSignals().install()  # a stop shuts the context down, never raises mid-callback
    rclpy.init(args=list(ros_args) if ros_args is not None else None)
    node: BagRecorderNode | None = None
    code = 0
    try:
        node = BagRecorderNode(args.out, topics=args.topics, all_topics=args.all_topics,
                               max_messages=args.max_messages)
        print(f"recording to {args.out} (stop with Ctrl-C)", flush=True)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = time.monotonic() + args.duration if args.duration > 0 else None
        try:
            while rclpy.ok() and not node.done:
                if deadline is not None and time.monotonic() >= deadline:
                    break
                executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception:
            if not stop_requested():  # else: the context went away under the executor
                raise
    except rosbag.BagError as exc:
        print(f"mfdi bag record: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            try:
                summary = node.finish()
                print(summary, flush=True)
                if summary.startswith("nothing recorded"):
                    code = 2
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m mfdi_ros.bag_record DIR [options] [--ros-args ...]``."""
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else ["bag_record", *argv])
    p = argparse.ArgumentParser(prog="bag_record", description=__doc__.splitlines()[0])
    add_record_arguments(p)
    args = p.parse_args(remove_ros_args(argv)[1:])
    return run(args, ros_args=argv)


if __name__ == "__main__":
    sys.exit(main())
