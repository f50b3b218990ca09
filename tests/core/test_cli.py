"""The ``mfdi`` parser is built for the command that runs: cheap help, the same interface."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys

from mfdi_core import cli

HEAVY = ("numba", "scipy", "sklearn")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    found = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return found[0].choices if found else {}


def _helps(parser: argparse.ArgumentParser, path: str) -> dict[str, str]:
    out = {path: parser.format_help()}
    for name, sub in _subparsers(parser).items():
        out.update(_helps(sub, f"{path} {name}"))
    return out


def test_help_imports_none_of_numba_scipy_sklearn():
    code = ("import sys\nfrom mfdi_core.cli import main\ntry:\n    main(['--help'])\n"
            "except SystemExit:\n    pass\n"
            f"print(sorted(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ), check=True, timeout=600)
    assert "usage: mfdi" in out.stdout and "diagnose" in out.stdout
    assert out.stderr.strip().splitlines()[-1] == "[]", out.stderr


def test_each_command_built_alone_has_the_help_of_the_full_parser():
    full = _helps(cli.build_parser(), "mfdi")
    top = cli.build_parser(None, lazy=True)
    assert top.format_help() == full["mfdi"]
    names = list(_subparsers(top))
    assert names == list(_subparsers(cli.build_parser())) and set(cli.CORE_COMMANDS) <= set(names)
    for name in names:
        alone = _subparsers(cli.build_parser(name, lazy=True))[name]
        lazy = _helps(alone, f"mfdi {name}")
        assert lazy == {k: v for k, v in full.items() if k.split(" ")[:2] == ["mfdi", name]}


def test_the_command_is_the_first_argument_that_is_no_option():
    assert cli.command_named(["--version"]) is None
    assert cli.command_named([]) is None
    assert cli.command_named(["-h", "diagnose", "--bag", "x"]) == "diagnose"
    assert cli.command_named(["--", "simulate"]) == "simulate"


def test_a_core_command_parses_its_own_arguments_when_built_alone():
    args = cli.build_parser("simulate", lazy=True).parse_args(
        ["simulate", "--fidelity", "lf", "--k", "0.1,0,0,0,0,0,0"])
    assert args.fidelity == "lf" and args.func.__module__ == "mfdi_core.ema.commands"
