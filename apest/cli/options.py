"""The options several commands share, defined once so that they read the same
in every command's ``--help``.

>>> import argparse
>>> p = argparse.ArgumentParser(prog="x")
>>> add_config(p); add_profile(p)
>>> p.parse_args(["--config", "truck.toml", "--profile", "thesis"]).profile
'thesis'
"""

from __future__ import annotations

import argparse


def add_bus(p: argparse.ArgumentParser) -> None:
    """``--interface`` and ``--channel``: the CAN bus a live command opens."""
    p.add_argument(
        "--interface", default="socketcan", help="python-can interface (default: socketcan)"
    )
    p.add_argument("--channel", default="can0", help="CAN channel, e.g. can0 (default: can0)")


def add_config(p: argparse.ArgumentParser) -> None:
    """``--config FILE``: the TOML configuration (docs/configuration.md)."""
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")


def add_profile(p: argparse.ArgumentParser) -> None:
    """``--profile``: overrides the configuration's ``estimator.profile``."""
    p.add_argument("--profile", choices=["default", "thesis"], help="override estimator.profile")


def add_log_format(p: argparse.ArgumentParser) -> None:
    """``--format FORMAT`` (stored as ``log_format``): a log's format, or auto."""
    from apest.io.logformats import FORMATS

    p.add_argument(
        "--format",
        dest="log_format",
        default="auto",
        choices=["auto", *FORMATS],
        metavar="FORMAT",
        help="log format: auto (detect from the content; default), " + ", ".join(FORMATS),
    )


def add_lock_offset(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--lock-offset-ms",
        type=float,
        metavar="MS",
        help="run each core tick this long after its wheel-speed frame's stamp, instead of "
        "the configuration's can.lock_offset_s (2 ms by default); a replay of a recorded "
        "bus needs the value the daemon ran with",
    )


def lock_offset_s(args: argparse.Namespace) -> float | None:
    """``--lock-offset-ms`` in seconds, or None when not given."""
    ms = args.lock_offset_ms
    return None if ms is None else ms / 1000.0


#: what ``--out-log`` and ``apest simulate --out`` may be named: candump ``-l`` logs
LOG_SUFFIXES = (".log", ".txt", ".candump", "")


def config_inputs(path: str | None, config: object | None = None) -> list[tuple[str, str]]:
    """A command's configuration file and the DBC files it names, as inputs that no
    output may overwrite (:func:`apest.io.atomic.check_outputs`)."""
    from apest.config import Config

    out = [] if path is None else [("the configuration", path)]
    if isinstance(config, Config):
        out += [("the DBC", str(p)) for p in config.dbc_paths()]
    return out
