"""The ``apest`` command line: one sub-command per module.

Each module named in :data:`COMMANDS` provides ``register(subparsers)``, which adds
its sub-parser and sets ``func`` (``args -> exit code``). Modules keep heavy imports
(cantools, python-can, numpy) inside their functions so ``apest --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from apest import __version__

#: module paths, in the order ``--help`` lists them
COMMANDS: tuple[str, ...] = (
    "apest.replay.streaming",
    "apest.daemon.service",
    "apest.sim.output",
    "apest.cli.demo",
    "apest.fleet.run",
    "apest.plots.report",
)


class UsageError(Exception):
    """A problem the user can fix (missing file, bad config): one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="apest",
        description=(
            "Learn each wheel's brake application pressure from CAN data and publish it "
            "back on the bus. See README.md for the method and the CAN layout."
        ),
    )
    parser.add_argument("--version", action="version", version=f"apest {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"apest {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
