"""ROS sub-commands of the ``mfdi`` CLI (entry-point group ``mfdi.commands``).

``mfdi launch [graph.yaml]`` runs the onboard graph (see :mod:`mfdi_ros.launcher`);
``mfdi demo`` runs the end-to-end demonstration (see :mod:`mfdi_ros.demo`). Nothing here
imports rclpy: the commands import what they need only when they run.
"""
from __future__ import annotations

import argparse
import os

import yaml


def parse_set(items: list[str]) -> list[tuple[str, str, object]]:
    """``NODE.PARAM=VALUE`` (VALUE in YAML syntax) → ``(node, param, value)``."""
    out = []
    for item in items:
        key, sep, text = item.partition("=")
        node, dot, param = key.partition(".")
        if not sep or not dot or not node or not param:
            raise ValueError(f"--set expects NODE.PARAM=VALUE, got '{item}'")
        out.append((node, param, yaml.safe_load(text)))
    return out


def parse_fault(text: str) -> list[float]:
    """``"0.3,0,0,0,0,0,0"`` → seven floats in [0, 1] (``ema.faults.parse_fault_vector``)."""
    from mfdi_core.ema.faults import parse_fault_vector

    try:
        return parse_fault_vector(text).tolist()
    except ValueError as exc:
        raise ValueError(f"--fault needs 7 values in [0, 1], got {text!r}: {exc}") from None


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
    return launcher.run(graph, env=env, duration_s=args.duration)


def _demo(args: argparse.Namespace) -> int:
    from mfdi_ros import demo

    return demo.main_from_args(args)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``launch`` and ``demo`` to the ``mfdi`` CLI."""
    p = subparsers.add_parser(
        "launch", help="start the onboard ROS 2 graph (one process per node)",
        description="Start the nodes of a graph file as separate processes, forward their "
        "output prefixed with the node name, and stop them all on Ctrl-C/SIGTERM or as soon "
        "as one exits.")
    p.add_argument("graph", nargs="?", default=None,
                   help="graph file (default: config/graph.yaml of the package)")
    p.add_argument("--set", action="append", metavar="NODE.PARAM=VALUE",
                   help="override a node parameter (YAML value), e.g. "
                   "--set mfdi_diagnosis.method=ego; repeatable")
    p.add_argument("--fault", metavar="K1,...,K7",
                   help="fault vector injected by the simulator, e.g. 0.3,0,0,0,0,0,0")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for every node")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: run until Ctrl-C)")
    p.set_defaults(func=_launch)

    d = subparsers.add_parser(
        "demo", help="end-to-end demo: graph, injected fault, one manoeuvre, report + PNG",
        description="Start the graph with an injected incipient fault, run one diagnostic "
        "manoeuvre, print injected vs identified fault vectors and save a summary PNG.")
    d.add_argument("--fault", default="0.3,0,0,0,0,0,0", metavar="K1,...,K7",
                   help="injected fault vector (default: friction 0.3)")
    d.add_argument("--method", default=None, help="nm-mfei (default), mfei or ego")
    d.add_argument("--budget", type=float, default=None, help="diagnosis budget")
    d.add_argument("--noise", type=float, default=None, help="sensor noise std (A)")
    d.add_argument("--timeout", type=float, default=170.0,
                   help="give up after this many seconds (default 170)")
    d.add_argument("--png", default="results/demo_summary.png", help="summary figure path")
    d.add_argument("--json", default="results/demo_summary.json", help="summary JSON path")
    d.set_defaults(func=_demo)
