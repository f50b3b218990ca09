"""The ``mfdi`` command line.

Sub-commands live next to the code they drive: each module listed in ``CORE_COMMANDS`` (and
each module registered by another installed package under the entry-point group
``mfdi.commands``, e.g. the ROS commands of ``mfdi_ros``) exposes ``register(subparsers)``,
which adds one or more sub-parsers whose ``func(args) -> int`` runs the command. This module
never imports ROS: ROS commands import rclpy only when they run.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

from mfdi_core import __version__

#: Modules of mfdi_core that add sub-commands, in the order ``--help`` lists them.
CORE_COMMANDS: tuple[str, ...] = ("mfdi_core.ema.commands", "mfdi_core.bags.commands",
                                  "mfdi_core.compression.commands", "mfdi_core.fdi.commands")

ENTRY_POINT_GROUP = "mfdi.commands"


def _command_modules() -> list:
    modules = [importlib.import_module(name) for name in CORE_COMMANDS]
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        modules.append(ep.load())
    return modules


def build_parser() -> argparse.ArgumentParser:
    """Return the full ``mfdi`` argument parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="mfdi",
        description="mfdi: multifidelity identification of incipient, coupled faults of "
        "aircraft electromechanical actuators from their stator currents.",
    )
    parser.add_argument("--version", action="version", version=f"mfdi {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _command_modules():
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mfdi`` console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, OSError) as exc:
        print(f"mfdi {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
