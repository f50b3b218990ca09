"""Command-line argument definitions shared by the ``mfdi`` command modules and the nodes' mains.

``mfdi bag record`` and ``python -m mfdi_ros.bag_record`` take the same arguments, as do
``mfdi bag replay`` and the ``bag_replay`` console script, and ``mfdi demo`` and
``python -m mfdi_ros.demo``. The definitions live here, so that the command modules
(:mod:`mfdi_ros.bag_commands`, :mod:`mfdi_ros.launch_commands`) and the programs they start
(:mod:`mfdi_ros.bag_record`, :mod:`mfdi_ros.bag_replay`, :mod:`mfdi_ros.demo`) both import them
from one place and never from each other. Importing this module never imports rclpy.
"""
from __future__ import annotations

import argparse

import yaml

from mfdi_core.bags.commands import manoeuvre_option


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi bag record`` (also of ``python -m mfdi_ros.bag_record``)."""
    p.add_argument("out", metavar="DIR", help="output bag directory (must not exist)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC",
                   help="topics to record (default: /ema/stator_currents /mfdi/compressed "
                        "/mfdi/fault_estimate /diagnostics)")
    p.add_argument("--all", action="store_true", dest="all_topics",
                   help="record every topic that appears (except /rosout, /parameter_events)")
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--max-messages", type=int, default=0, metavar="N",
                   help="stop after N messages (default: no limit)")


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi bag replay`` (also of the ``bag_replay`` console script)."""
    p.add_argument("bag", metavar="DIR", help="bag directory (or a bare .mcap file)")
    p.add_argument("--rate", type=float, default=1.0,
                   help="playback speed factor: 5 = five times faster (default 1)")
    p.add_argument("--loop", action="store_true", help="play again and again until stopped")
    p.add_argument("--renumber", action="store_true",
                   help="with --loop: add pass x (the bag's largest manoeuvre_id) to every "
                   "manoeuvre_id from the second pass on, so that each pass brings new "
                   "manoeuvres (receivers ignore a manoeuvre id they already completed)")
    p.add_argument("--clock", action="store_true",
                   help="publish /clock (bag time, 40 Hz) for nodes with use_sim_time")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics")
    p.add_argument("--wait-for-subscribers", type=float, default=5.0, metavar="S",
                   help="wait up to S seconds for every topic to have a subscriber (5)")
    p.add_argument("--min-subscribers", type=int, default=1, metavar="N",
                   help="... at least N subscribers (1), e.g. the graph's node and a probe: "
                   "messages published before a subscriber is matched never reach it")
    p.add_argument("--manoeuvre", type=manoeuvre_option, default=None, metavar="NAME",
                   help="manoeuvre profile of published-contract StatorCurrents that name "
                   "none, unless the bag does (default: the default manoeuvre)")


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


def add_launch_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi launch``."""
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
    p.add_argument("--target-state", choices=("unconfigured", "inactive", "active"),
                   default="active", help="bring the managed nodes this far: configure all, "
                   "then activate all (default active); unconfigured or inactive leave that to "
                   "a supervisor (mfdi lifecycle set NODE TRANSITION)")


#: The transitions of ``mfdi lifecycle set`` (the managed-node state machine's labels).
LIFECYCLE_TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")


def add_lifecycle_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi lifecycle``."""
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    ls = sub.add_parser("list", help="list the managed nodes and their states")
    g = sub.add_parser("get", help="print one node's state")
    g.add_argument("node", help="node name, e.g. mfdi_diagnosis")
    s = sub.add_parser("set", help="ask a node for a transition")
    s.add_argument("node", help="node name, e.g. mfdi_diagnosis")
    s.add_argument("transition", choices=LIFECYCLE_TRANSITIONS)
    for q in (ls, g, s):
        q.add_argument("--domain-id", type=int, default=None,
                       help="ROS domain (default: ROS_DOMAIN_ID)")
        q.add_argument("--timeout", type=float, default=30.0,
                       help="seconds to wait for the node's lifecycle services (30)")


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``mfdi demo`` (also of ``python -m mfdi_ros.demo``)."""
    p.add_argument("--fault", default="0.3,0,0,0,0,0,0", metavar="K1,...,K7",
                   help="injected fault vector (default: friction 0.3)")
    p.add_argument("--method", default=None, help="nm-mfei (default), mfei or ego")
    p.add_argument("--budget", type=float, default=None, help="diagnosis budget")
    p.add_argument("--noise", type=float, default=None, help="sensor noise std (A)")
    p.add_argument("--timeout", type=float, default=170.0,
                   help="give up after this many seconds (default 170)")
    p.add_argument("--png", default="results/demo_summary.png", help="summary figure path")
    p.add_argument("--json", default="results/demo_summary.json", help="summary JSON path")
