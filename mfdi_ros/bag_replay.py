"""``bag_replay`` node: publish the messages of a rosbag2 MCAP bag into the live graph.

The raw CDR bytes of each message are published as recorded (no decode/encode), with the
original spacing of the receive times scaled by ``1/rate``, on publishers whose QoS follows the
bag's recorded offered QoS (reliability and durability; history/depth, which DDS discovery does
not report, from ``mfdi_core.interfaces`` for the mfdi topics, else keep-last 100). Optionally
``/clock`` is published (at every message and at 40 Hz in between) for ``use_sim_time``
consumers. Before playing, the player waits (up to ``wait_for_subscribers_s``) until every
publisher has ``min_subscribers`` subscribers (1; more when several nodes must get the first
messages: one matched earlier than another would otherwise make the player start while the
other still misses them); at the end it waits until reliable messages are acknowledged.

``--loop --renumber`` gives every pass fresh manoeuvre ids: from the second pass on, pass ``p``
(0-based) adds ``p × m`` to the ``manoeuvre_id`` of every message type that has one (``m`` = the
largest id of the first pass; 0, "no manoeuvre", stays 0), so that a looped bag keeps bringing
new manoeuvres; without it, a receiver that remembers completed ids (the compression node)
ignores the repeats as late duplicates. Such messages are decoded, changed and re-encoded.

Run it as ``mfdi bag replay DIR [--rate R] [--loop] [--clock]``, as the console script
``bag_replay DIR ...``, or ``python -m mfdi_ros.bag_replay DIR ...``; ``--ros-args`` are passed
to rclpy (remaps, domain, node name). Keep it in its own process: it is a timing loop (see
``docs/platform.md`` §4.4).

A bag whose stored definition of a type differs from the installed one (type hash) is refused:
its raw bytes would not decode on the live graph. The exception is ``StatorCurrents`` of the
published contract (no ``manoeuvre``/``total_samples``, e.g. a bench logger's bag): its messages
are converted on the fly (:class:`mfdi_core.bags.bagfile.StatorConverter`: decoded with the
bag's definition, ``manoeuvre`` = the bag's profile (``custom_data`` ``mfdi.manoeuvre``), else
``manoeuvre=``, else the default manoeuvre, ``total_samples`` = its length at the bag's rate)
and published as the installed type.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from mfdi_core import interfaces
from mfdi_core.bags import bagfile, rosbag
from mfdi_ros.arguments import add_replay_arguments
from mfdi_ros.node_common import StopSignals, stop_requested
from mfdi_ros.topics import message_class, qos_profile

NODE_NAME = "mfdi_bag_replay"
CLOCK_PERIOD_S = 0.025  # 40 Hz, like ``ros2 bag play --clock``


def replay_qos(topic: str, offered: Sequence[Any]) -> QoSProfile:
    """Publisher QoS for ``topic`` from the recorded offered profiles (rosbags ``Qos``).

    Compatible with every recorded profile (:func:`mfdi_core.interfaces.compatible_qos`), at
    least as deep as the topic's documented depth; without recorded profiles, the documented
    QoS of an mfdi topic, else reliable keep-last :data:`~mfdi_core.interfaces.DEFAULT_DEPTH`.
    """
    known = interfaces.TOPICS.get(topic)
    if not offered:
        return qos_profile(known[1] if known is not None
                           else interfaces.QosSpec(depth=interfaces.DEFAULT_DEPTH))
    depth = known[1].depth if known is not None else interfaces.DEFAULT_DEPTH
    return qos_profile(interfaces.compatible_qos(offered, depth))


@dataclass
class ReplayStats:
    """What one run of the player did."""

    published: int = 0
    loops: int = 0
    renumber_stride: int = 0
    wall_s: float = 0.0
    bag_span_s: float = 0.0
    max_lag_s: float = 0.0


class BagReplayNode(Node):
    """Publish a bag's messages with their recorded timing scaled by ``rate``."""

    def __init__(self, bag: str, *, rate: float = 1.0, loop: bool = False,
                 clock: bool = False, topics: Sequence[str] | None = None,
                 wait_for_subscribers_s: float = 5.0, manoeuvre: str | None = None,
                 renumber: bool = False, min_subscribers: int = 1, **kwargs: Any) -> None:
        super().__init__(kwargs.pop("node_name", NODE_NAME), **kwargs)
        if not rate > 0:
            raise ValueError(f"--rate must be > 0, got {rate}")
        self.rate = float(rate)
        self.loop = bool(loop)
        self.clock = bool(clock)
        self.renumber = bool(renumber)
        self._ids: dict[str, type] = {}  # topic -> class, for topics with a manoeuvre_id
        self.wait_s = float(wait_for_subscribers_s)
        self.min_subscribers = max(1, int(min_subscribers))
        self.stats = ReplayStats()
        self.manoeuvre = manoeuvre
        self._convert: dict[str, bagfile.StatorConverter] = {}
        self._bag = rosbag.BagReader(bag)
        self._bag.open()
        try:
            self._setup(topics)
        except BaseException:
            self._bag.close()
            raise

    def _setup(self, topics: Sequence[str] | None) -> None:
        infos = {t.name: t for t in self._bag.topics()}
        if topics:
            missing = [t for t in topics if t not in infos]
            if missing:
                raise rosbag.BagError(f"{self._bag.path}: topic(s) not in the bag: "
                                     f"{', '.join(missing)} (bag has: {', '.join(infos)})")
            infos = {name: infos[name] for name in topics}
        if not infos:
            raise rosbag.BagError(f"{self._bag.path}: the bag has no topics to replay")
        installed = rosbag.typestore()
        self._pubs: dict[str, Any] = {}
        for name, info in infos.items():
            reason = self._bag.undecodable_reason(info.msgtype)
            if reason is not None:
                raise rosbag.BagError(f"{self._bag.path}: topic {name} ({info.msgtype}): {reason}")
            try:
                cls = message_class(info.msgtype)
            except LookupError as exc:
                raise rosbag.BagError(f"{self._bag.path}: topic {name}: {exc}") from None
            if self._check_hash(installed, info):
                self._convert[name] = self._converter(installed, info)
            self._pubs[name] = self.create_publisher(cls, name,
                                                     replay_qos(name, info.offered_qos))
            if self.renumber and hasattr(cls(), "manoeuvre_id"):
                self._ids[name] = cls
        self._topics = list(infos)
        self._clock_pub = None
        if self.clock:
            from rosgraph_msgs.msg import Clock

            self._clock_cls = Clock
            self._clock_pub = self.create_publisher(Clock, "/clock", QoSProfile(depth=10))
        self.get_logger().info(
            f"replaying {self._bag.path}: {self._bag.message_count} messages on "
            f"{', '.join(self._topics)} at rate {self.rate:g}"
            + (" (loop)" if self.loop else "") + (" with /clock" if self.clock else "")
            + (f"; fresh manoeuvre ids every pass on {', '.join(self._ids)}" if self._ids
               else ""))

    def _check_hash(self, installed: Any, info: rosbag.TopicInfo) -> bool:
        """True when the bag's definition differs from the installed one and the topic's
        messages must be converted; raise :class:`BagError` when they cannot be."""
        try:
            rosbag.resolve_type(installed, info.msgtype)
            want = installed.hash_rihs01(info.msgtype)
        except Exception:  # noqa: BLE001 - no installed definition to compare with
            return False
        try:
            have = info.type_hash or self._bag.ts.hash_rihs01(info.msgtype)
        except Exception:  # noqa: BLE001
            return False
        if not have or have == want:
            return False
        if info.msgtype == interfaces.STATOR_CURRENTS_TYPE:
            missing = bagfile.StatorConverter.missing_fields(self._bag, info.msgtype)
            if not missing:
                return True
            raise rosbag.BagError(
                f"{self._bag.path}: topic {info.name}: the bag's {info.msgtype} definition "
                "differs from the installed one and lacks field(s) of the published contract "
                f"({', '.join(missing)}); it cannot be converted for the live graph")
        raise rosbag.BagError(
            f"{self._bag.path}: topic {info.name}: the bag's {info.msgtype} definition "
            f"differs from the installed one (type hash {have[:20]}… vs {want[:20]}…); "
            "its raw messages would not decode on the live graph")

    def _converter(self, installed: Any, info: rosbag.TopicInfo) -> bagfile.StatorConverter:
        key, source = bagfile.bag_profile(self._bag, self.manoeuvre)
        self.get_logger().info(
            f"{info.name}: the bag's {info.msgtype} definition differs from the installed one "
            "(e.g. the published contract, without the mfdi additions); converting each "
            f"message to the installed type with manoeuvre {key} ({source}) and "
            "total_samples = its length at the bag's rate")
        return bagfile.StatorConverter(self._bag, installed, key)

    # -- playing -----------------------------------------------------------------------------
    def wait_for_subscribers(self) -> bool:
        """Wait until each publisher has ``min_subscribers`` subscribers (or the timeout);
        True if all have."""
        deadline = time.monotonic() + self.wait_s
        n = self.min_subscribers
        while self.context.ok():
            if all(p.get_subscription_count() >= n for p in self._pubs.values()):
                return True
            if time.monotonic() >= deadline:
                lonely = [t for t, p in self._pubs.items() if p.get_subscription_count() < n]
                self.get_logger().warning(
                    f"{'no subscriber' if n == 1 else f'fewer than {n} subscribers'} for "
                    f"{', '.join(lonely)} after {self.wait_s:g} s; playing anyway")
                return False
            time.sleep(0.02)
        return False

    def _publish_clock(self, t_ns: int) -> None:
        if self._clock_pub is None:
            return
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self._clock_pub.publish(msg)

    def play(self) -> ReplayStats:
        """Play the bag (repeatedly with ``loop``) until done or the context shuts down."""
        self.wait_for_subscribers()
        wall_start = time.monotonic()
        try:
            while self.context.ok():
                self._play_once()
                self.stats.loops += 1
                if not self.loop:
                    break
        finally:  # also when a signal ends the loop
            self.stats.wall_s = time.monotonic() - wall_start
        self._wait_acked()
        return self.stats

    def summary(self) -> str:
        """One line: what was replayed (printed at the end, also after Ctrl-C / SIGTERM)."""
        st = self.stats
        return (f"replayed {st.published} messages ({st.loops} pass(es)) in {st.wall_s:.3f} s "
                f"wall, bag span {st.bag_span_s:.3f} s, max lag {st.max_lag_s * 1e3:.1f} ms")

    def _renumbered(self, topic: str, raw: bytes) -> bytes:
        """``raw`` with its manoeuvre_id moved to this pass (module doc); the first pass only
        records the largest id."""
        from rclpy.serialization import deserialize_message, serialize_message

        msg = deserialize_message(bytes(raw), self._ids[topic])
        mid = int(msg.manoeuvre_id)
        if self.stats.loops == 0:
            self.stats.renumber_stride = max(self.stats.renumber_stride, mid)
            return raw
        if mid == 0 or self.stats.renumber_stride == 0:
            return raw
        msg.manoeuvre_id = (mid + self.stats.loops * self.stats.renumber_stride) % 2**32
        return serialize_message(msg)

    def _play_once(self) -> None:
        wall0: float | None = None
        t0 = 0
        for conn, t_ns, raw in self._bag.raw_messages(self._topics):
            if not self.context.ok():
                return
            if wall0 is None:
                wall0, t0 = time.monotonic(), t_ns
            target = wall0 + (t_ns - t0) / 1e9 / self.rate
            while True:
                now = time.monotonic()
                if now >= target or not self.context.ok():
                    break
                self._publish_clock(t0 + int((now - wall0) * self.rate * 1e9))
                time.sleep(min(target - now, CLOCK_PERIOD_S))
            self.stats.max_lag_s = max(self.stats.max_lag_s, time.monotonic() - target)
            self._publish_clock(t_ns)
            convert = self._convert.get(conn.topic)
            if convert is not None:
                try:
                    raw = convert(conn, raw)
                except rosbag.BagError as exc:  # one bad message: skip it, keep playing
                    self.get_logger().warning(f"message at {t_ns} ns not replayed: {exc}")
                    continue
            if conn.topic in self._ids:
                raw = self._renumbered(conn.topic, raw)
            self._pubs[conn.topic].publish(bytes(raw))
            self.stats.published += 1
            self.stats.bag_span_s = (t_ns - t0) / 1e9

    def _wait_acked(self, timeout_s: float = 4.0) -> None:
        """Wait until reliable messages are acknowledged (Fast DDS: up to one heartbeat, ~3 s)."""
        for pub in self._pubs.values():
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                try:
                    pub.wait_for_all_acked(Duration(seconds=timeout_s))
                except Exception:  # noqa: BLE001 - best effort at shutdown
                    pass

    def close(self) -> None:
        """Release the bag."""
        self._bag.close()


def build_arg_parser(prog: str = "bag_replay") -> argparse.ArgumentParser:
    """Command-line arguments of the player (shared with ``mfdi bag replay``)."""
    p = argparse.ArgumentParser(prog=prog, description="Replay a rosbag2 MCAP bag into the "
                                "live ROS graph (raw messages, original timing / rate).")
    add_replay_arguments(p)
    return p


def run(args: argparse.Namespace, ros_args: Sequence[str] | None = None) -> int:
    """Play ``args.bag``; return the exit code (0 done or interrupted, 2 bad input)."""
    if not args.rate > 0:
        print(f"mfdi bag replay: error: --rate must be > 0, got {args.rate}", file=sys.stderr)
        return 2
    StopSignals().install()  # a stop shuts the context down, never raises mid-callback
    rclpy.init(args=list(ros_args) if ros_args is not None else None)
    node: BagReplayNode | None = None
    code = 0
    try:
        node = BagReplayNode(args.bag, rate=args.rate, loop=args.loop, clock=args.clock,
                             topics=args.topics, wait_for_subscribers_s=args.wait_for_subscribers,
                             manoeuvre=getattr(args, "manoeuvre", None),
                             renumber=getattr(args, "renumber", False),
                             min_subscribers=getattr(args, "min_subscribers", 1))
        node.play()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except rosbag.BagError as exc:
        print(f"mfdi bag replay: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    except Exception:
        if not stop_requested():  # else: the context went away under a publish or a wait
            raise
    finally:
        if node is not None:
            if code == 0:
                print(node.summary(), flush=True)
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``bag_replay``: ``bag_replay DIR [options] [--ros-args ...]``."""
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else ["bag_replay", *argv])
    args = build_arg_parser().parse_args(remove_ros_args(argv)[1:])
    return run(args, ros_args=argv)


if __name__ == "__main__":
    sys.exit(main())
