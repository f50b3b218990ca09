"""The ``mfdi`` command line.

Sub-commands live next to the code they drive: each module named in ``CORE_COMMANDS`` (and
each module registered by another installed package under the entry-point group
``mfdi.commands``, e.g. the ROS commands of ``mfdi_ros``) exposes ``register(subparsers)``,
which adds one or more sub-parsers whose ``func(args) -> int`` runs the command. This module
never imports ROS: ROS commands import rclpy only when they run.

The parser is built for the command that runs: :func:`main` builds in full only the core
module of the command named on the command line (``mfdi diagnose ...`` imports
``mfdi_core.bags.commands`` and what its arguments need) and lists every other core command
by its one-line help, so ``mfdi --help`` imports none of the rooms (no numba, scipy or
scikit-learn). The entry-point modules are light and always register in full.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

from mfdi_core import __version__

#: Sub-commands of mfdi_core in the order ``--help`` lists them: name → (the module whose
#: ``register`` adds it, its one-line help as that module gives it).
CORE_COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("mfdi_core.ema.commands", "simulate the EMA (HF or LF) with a fault vector"),
    "calibrate": ("mfdi_core.bags.commands",
                  "calibrate a unit's nominal parameters from healthy manoeuvres"),
    "diagnose": ("mfdi_core.bags.commands",
                 "diagnose the manoeuvres of a bag offline (no ROS nodes)"),
    "build-map": ("mfdi_core.compression.commands", "build an encoding map (DMD-SOM compression)"),
    "build-database": ("mfdi_core.compression.commands", "simulate a fault database (resumable)"),
    "identify": ("mfdi_core.fdi.commands", "identify the fault vector behind one HF signal"),
    "campaign": ("mfdi_core.fdi.commands", "every method on scaled-LHS faults (paper §V)"),
    "identifiability": ("mfdi_core.fdi.commands",
                        "Cramér–Rao bound per fault at k for a map or the full signal"),
    "plot-campaign": ("mfdi_core.fdi.commands", "Fig. 5 analogue and table of medians"),
}

ENTRY_POINT_GROUP = "mfdi.commands"


def _core_modules() -> list[str]:
    """The modules of ``CORE_COMMANDS``, each once, in order."""
    return list(dict.fromkeys(module for module, _ in CORE_COMMANDS.values()))


def _entry_point_modules() -> list:
    return [ep.load() for ep in sorted(entry_points(group=ENTRY_POINT_GROUP),
                                       key=lambda e: e.name)]


def command_named(argv: Sequence[str]) -> str | None:
    """The sub-command argparse will run for ``argv``: its first argument that is no option.

    The top-level parser has no option that takes a value (``-h``, ``--version``), so the first
    argument not starting with ``-`` (or the one after ``--``) is the command.
    """
    for i, arg in enumerate(argv):
        if arg == "--":
            return argv[i + 1] if i + 1 < len(argv) else None
        if not arg.startswith("-"):
            return arg
    return None


def build_parser(command: str | None = None, lazy: bool = False) -> argparse.ArgumentParser:
    """Return the ``mfdi`` argument parser with every registered sub-command.

    ``lazy``: build in full only the core module that adds ``command`` (none when ``command``
    is None or not a core command); every other core command is listed with its one-line help
    but has no arguments, so that building imports nothing of the other rooms.
    """
    parser = argparse.ArgumentParser(
        prog="mfdi",
        description="mfdi: multifidelity identification of incipient, coupled faults of "
        "aircraft electromechanical actuators from their stator currents.",
    )
    parser.add_argument("--version", action="version", version=f"mfdi {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = CORE_COMMANDS.get(command, ("", ""))[0] if lazy else None
    for name in _core_modules():
        if wanted is None or name == wanted:
            importlib.import_module(name).register(subparsers)
            continue
        for cmd, (module, summary) in CORE_COMMANDS.items():
            if module == name and cmd not in subparsers.choices:
                subparsers.add_parser(cmd, help=summary)
    for module in _entry_point_modules():
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mfdi`` console script; returns the process exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(command_named(argv), lazy=True)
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
