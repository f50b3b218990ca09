"""ROS sub-commands of the ``mfdi`` CLI (entry-point group ``mfdi.commands``).

``mfdi launch [graph.yaml]`` runs the onboard graph (see :mod:`mfdi_ros.launcher`);
``mfdi lifecycle list | get NODE | set NODE TRANSITION`` drives managed nodes (see
:mod:`mfdi_ros.lifecycle`); ``mfdi demo`` runs the end-to-end demonstration (see
:mod:`mfdi_ros.demo`). The arguments are
defined in :mod:`mfdi_ros.arguments` (shared with ``python -m mfdi_ros.demo``). Nothing here
imports rclpy: the commands import what they need only when they run.
"""
from __future__ import annotations

import argparse
import os

from mfdi_ros.arguments import (
    add_demo_arguments,
    add_launch_arguments,
    add_lifecycle_arguments,
    parse_fault,
    parse_set,
)


def _launch(args: argparse.Namespace) -> int:
    from mfdi_ros import launcher

    graph = launcher.load_graph(args.graph)
    for node, param, value in parse_set(args.set or []):
        graph.set_parameter(node, param, value)
    if args.fault is not None:
        sims = [n for n in graph.nodes if n.executable == "ema_simulator"]
        if not sims:
            raise ValueError("--fault given but the graph has no ema_simulator node")
        for n in sims:
            n.parameters["fault"] = parse_fault(args.fault)
    env = dict(os.environ)
    if args.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(args.domain_id)
    return launcher.run(graph, env=env, duration_s=args.duration, target=args.target_state)


def _lifecycle(args: argparse.Namespace) -> int:
    import sys

    from mfdi_ros.lifecycle import run_command

    return run_command(args.action, getattr(args, "node", None),
                       getattr(args, "transition", None), args.domain_id, args.timeout,
                       sys.stdout)


def _demo(args: argparse.Namespace) -> int:
    from mfdi_ros import demo

    return demo.main_from_args(args)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``launch``, ``lifecycle`` and ``demo`` to the ``mfdi`` CLI."""
    p = subparsers.add_parser(
        "launch", help="start the onboard ROS 2 graph (one process per node)",
        description="Start the nodes of a graph file as separate processes, forward their "
        "output prefixed with the node name, and stop them all on Ctrl-C/SIGTERM or as soon "
        "as one exits.")
    add_launch_arguments(p)
    p.set_defaults(func=_launch)

    c = subparsers.add_parser(
        "lifecycle", help="list, get or change the lifecycle state of managed nodes",
        description="The standard lifecycle_msgs services of managed nodes, for a shell "
        "without ros2cli: list the nodes and their states, get one node's state, or ask a node "
        "for a transition (configure, activate, deactivate, cleanup, shutdown). A failed "
        "transition prints the node's reason and exits 1.")
    add_lifecycle_arguments(c)
    c.set_defaults(func=_lifecycle)

    d = subparsers.add_parser(
        "demo", help="end-to-end demo: graph, injected fault, one manoeuvre, report + PNG",
        description="Start the graph with an injected incipient fault, run one diagnostic "
        "manoeuvre, print injected vs identified fault vectors and save a summary PNG.")
    add_demo_arguments(d)
    d.set_defaults(func=_demo)
