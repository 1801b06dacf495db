"""The ``apest`` command line: one module per sub-command, each with ``register``.

Each module named in :data:`COMMANDS` provides ``register(subparsers)``, which
adds its sub-parser and sets ``func`` (``args -> exit code``). The modules import
only argparse at their top; what a command needs (numpy, cantools, python-can,
the estimator) is imported when it runs, so ``apest --help`` starts at once.

Exit codes: 0 done; 1 the command ran and found a problem (``--strict`` met a
bad line, a fleet with no vehicle replayed, ``apest inspect`` missing a
required input); 2 usage: a bad argument, configuration or file, or a missing
optional package (:class:`apest.extras.MissingExtra`); 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from apest import __version__
from apest.cli.usage import UsageError

__all__ = ["COMMANDS", "UsageError", "build_parser", "main"]

#: module paths, in the order ``--help`` lists them
COMMANDS: tuple[str, ...] = (
    "apest.cli.replay",
    "apest.cli.run",
    "apest.cli.simulate",
    "apest.cli.demo",
    "apest.cli.fleet",
    "apest.cli.report",
    "apest.cli.inspect",
    "apest.cli.dbc",
)

#: thread-pool sizes of the numerical libraries, set before numpy loads (docs/performance.md)
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded() -> None:
    """One BLAS/OpenMP thread unless the user set otherwise: apest's matrices are small,
    and a pool of busy-waiting threads per core only costs CPU (docs/performance.md)."""
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="apest",
        description=(
            "Learn each wheel's brake application pressure from CAN data and publish it "
            "back on the bus. docs/interface.md has the CAN layout, the report and the "
            "exit codes; each command's --help its options."
        ),
    )
    parser.add_argument("--version", action="version", version=f"apest {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    single_threaded()
    parser = build_parser()
    args = parser.parse_args(argv)
    from apest.extras import MissingExtra

    try:
        return int(args.func(args))
    except (UsageError, MissingExtra) as exc:
        print(f"apest {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
