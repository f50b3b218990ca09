"""The ``mfdi bag`` command group: ``record``, ``replay``, ``info``, ``from-csv``.

This is the one home of the ``bag`` group (registered through the entry-point group
``mfdi.commands``). ``record`` and ``replay`` need rclpy and import it only when they run;
``info`` and ``from-csv`` are pure core commands whose arguments and ``run_*`` functions live in
:mod:`mfdi_core.bags.commands` (``mfdi diagnose --bag`` is registered there too). The arguments of
``record`` and ``replay`` live in :mod:`mfdi_ros.arguments`, shared with the nodes' own mains.
Importing this module never imports rclpy.
"""
from __future__ import annotations

import argparse
import sys

from mfdi_core.bags import commands as core
from mfdi_ros.arguments import add_record_arguments, add_replay_arguments


def _run_record(args: argparse.Namespace) -> int:
    from mfdi_ros import bag_record

    return bag_record.run(args, ros_args=args.ros_args)


def _run_replay(args: argparse.Namespace) -> int:
    from mfdi_ros import bag_replay

    return bag_replay.run(args, ros_args=args.ros_args)


def _ros_args_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None,
                   help="everything after this goes to rclpy (remaps, -p name:=value, ...)")


def _prepend_ros_args(args: argparse.Namespace) -> argparse.Namespace:
    if args.ros_args is not None:
        args.ros_args = ["mfdi", "--ros-args", *args.ros_args]
    return args


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bag`` command group to the ``mfdi`` command line."""
    bag = subparsers.add_parser(
        "bag", help="record, replay, inspect and import rosbag2 MCAP bags",
        description="rosbag2 MCAP bags (metadata.yaml v9 + .mcap, ros2msg schemas, CDR) of "
        "test-bench runs: record and replay them on the live graph, summarise them, and turn "
        "bench CSV acquisitions into bags. Offline diagnosis: mfdi diagnose --bag DIR.")
    sub = bag.add_subparsers(dest="bag_command", metavar="SUBCOMMAND")
    bag.set_defaults(func=lambda _args: (bag.print_help(), 0)[1])

    p = sub.add_parser("record", help="record live topics into a bag (needs ROS)",
                       description="Record the graph's topics into a new bag directory until "
                       "Ctrl-C/SIGTERM, --duration or --max-messages; the bag appears only "
                       "when complete.")
    add_record_arguments(p)
    _ros_args_option(p)
    p.set_defaults(func=lambda a: _run_record(_prepend_ros_args(a)))

    p = sub.add_parser("replay", help="publish a bag into the live graph (needs ROS)",
                       description="Publish a bag's messages with their recorded timing "
                       "scaled by --rate (raw bytes, recorded QoS), optionally /clock.")
    add_replay_arguments(p)
    _ros_args_option(p)
    p.set_defaults(func=lambda a: _run_replay(_prepend_ros_args(a)))

    p = sub.add_parser("info", help="topics, types, counts, duration and manoeuvres of a bag",
                       description="Summarise a bag: files, duration, topics with type, "
                       "message count and offered QoS, and the manoeuvres on "
                       "/ema/stator_currents.")
    core.add_info_arguments(p)
    p.set_defaults(func=core.run_info)

    p = sub.add_parser("from-csv", help="convert a bench CSV acquisition into a bag",
                       description="Convert a bench acquisition CSV (time, phase currents, "
                       "torque sign or equivalent current, position command, position) into a "
                       "bag of StatorCurrents chunks; see docs/bags.md for the format.")
    core.add_from_csv_arguments(p)
    p.set_defaults(func=core.run_from_csv)


if __name__ == "__main__":  # pragma: no cover - convenience
    from mfdi_core.cli import main

    sys.exit(main(["bag", *sys.argv[1:]]))
