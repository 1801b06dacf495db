"""The ``apest`` command line: one module per sub-command, each with ``register``.

Each module named in :data:`COMMANDS` provides ``register(subparsers)``, which
adds its sub-parser and sets ``func`` (``args -> exit code``). The modules import
only argparse at their top; what a command needs (numpy, cantools, python-can,
the estimator) is imported when it runs, so ``apest --help`` starts at once.

Exit codes: 0 done; 1 the command ran and found a problem (``--strict`` met a
bad line, a fleet with no vehicle replayed, ``apest inspect`` missing a
required input); 2 usage: a bad argument, configuration or file, or a missing
optional package (:class:`apest.extras.MissingExtra`), or an output that would
destroy an input or cannot be written (:class:`apest.io.atomic.OutputError`); 130
interrupted; 141 the reader of stdout went away (``apest replay x | head``), as ``cat``.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
from collections.abc import Sequence
from typing import NoReturn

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
    "apest.cli.watch",
    "apest.cli.dbc",
)

#: thread-pool sizes of the numerical libraries, set before numpy loads (docs/performance.md)
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def single_threaded() -> None:
    """One BLAS/OpenMP thread unless the user set otherwise: apest's matrices are small,
    and a pool of busy-waiting threads per core only costs CPU (docs/performance.md)."""
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")


class Parser(argparse.ArgumentParser):
    """argparse, with a mistake told in one line (what is wrong, where the help is)
    rather than the usage block and the error."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The command line. ``command``: when it names a sub-command, that one alone is
    registered, so ``apest run`` does not import the other commands' modules (their
    choices read the log formats, the scenarios and the fleet table: a third of the
    daemon's start-up to READY=1, docs/performance.md); anything else gets them all,
    for the top-level help and its errors."""
    parser = Parser(
        prog="apest",
        description=(
            "Learn each wheel's brake application pressure from CAN data and publish it "
            "back on the bus. docs/interface.md has the CAN layout, the report and the "
            "exit codes; each command's --help its options."
        ),
    )
    parser.add_argument("--version", action="version", version=f"apest {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    names = COMMANDS
    if command is not None and f"apest.cli.{command}" in COMMANDS:
        names = (f"apest.cli.{command}",)
    for name in names:
        importlib.import_module(name).register(sub)
    return parser


#: the exit code of a command whose reader went away (``| head``), as ``cat`` gives it
#: (128 + SIGPIPE)
EXIT_PIPE = 141


def _quiet_stdout() -> None:
    """Point stdout at /dev/null: the reader of the pipe is gone, and the interpreter's
    flush at exit would otherwise fail and print a second error."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


#: the exit code after SIGTERM (128 + 15), as if killed by it
EXIT_TERM = 143


def _terminated(_signum: int, _frame: object) -> None:
    """SIGTERM: stop as an exception does, so outputs being written are dropped (their
    temporary files removed, the old files kept), then exit 143."""
    raise SystemExit(EXIT_TERM)


def _for_the_user(exc: Exception) -> bool:
    """Whether ``exc`` is a mistake the user can fix, told in one line (exit 2).

    The classes are imported here, on the way out, so that no command loads the
    output writer's module (secrets, hashlib) just to name its error."""
    from apest.extras import MissingExtra
    from apest.io.atomic import OutputError

    return isinstance(exc, (UsageError, MissingExtra, OutputError))


def main(argv: Sequence[str] | None = None) -> int:
    single_threaded()
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)

    # the daemon handles SIGTERM itself (it saves its state); signals are the main thread's
    previous = None
    if args.command != "run" and threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        code = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, not at the interpreter's exit
        return code
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_PIPE
    except Exception as exc:
        if not _for_the_user(exc):
            raise
        with contextlib.suppress(BrokenPipeError):
            print(f"apest {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
