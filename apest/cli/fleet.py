"""``apest fleet LOGS_OR_DIRS... --out FLEET.csv``: every vehicle's wheels in one table."""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from apest.cli.options import add_config, add_profile, config_inputs
from apest.cli.usage import UsageError
from apest.fleet.discover import LOG_SUFFIXES
from apest.fleet.table import (
    DRIFT_BAR,
    DRIFT_MIN_DAYS,
    MIN_DRIFT_DAYS,
    PARQUET_EXTRA,
    flagged,
    is_parquet,
    is_table,
    write_table,
)


def register(sub: Any) -> None:
    p = sub.add_parser(
        "fleet",
        help="replay many vehicles' logs and write a per-wheel table (CSV)",
        description=(
            "Replay every vehicle's logs (a vehicle per directory, or per --mapping) "
            "and write one CSV row per vehicle and wheel with the estimate, spread, "
            "observations, state, time span and deviation flags. See docs/fleet.md."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="LOGS_OR_DIRS", help="log files or directories")
    p.add_argument(
        "--out",
        required=True,
        metavar="FLEET.csv",
        help="the table to write: CSV (.csv), or Parquet if the name ends in .parquet; "
        "- writes the CSV to stdout",
    )
    p.add_argument("--jobs", "-j", type=int, default=1, help="parallel vehicles (processes)")
    add_config(p)
    add_profile(p)
    p.add_argument(
        "--mapping", metavar="vehicles.csv", help="path,vehicle rows (path: file or dir)"
    )
    p.add_argument(
        "--threshold-bar",
        type=float,
        default=0.05,
        help="flag a wheel this far from its vehicle's other wheels or the nominal (bar)",
    )
    p.add_argument(
        "--drift-bar",
        type=float,
        default=DRIFT_BAR,
        help="flag a wheel whose observations drift more than this per 30 days (bar)",
    )
    p.add_argument(
        "--drift-min-days",
        type=float,
        default=DRIFT_MIN_DAYS,
        help=(
            "give a drift only for observations spanning at least this many days "
            f"(and on {MIN_DRIFT_DAYS} days or more)"
        ),
    )
    p.add_argument(
        "--plot", metavar="FLEET.png", help="draw the fleet's distribution (.png, .svg or .pdf)"
    )
    p.add_argument(
        "--dask",
        metavar="local|tcp://HOST:8786",
        help="run on Dask: a LocalCluster of --jobs workers, or an existing scheduler",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary")
    p.set_defaults(func=run)


def _count(n: int, noun: str) -> str:
    """``1 vehicle``, ``2 vehicles``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _not_among_the_logs(out: str, inputs: list[str]) -> None:
    """Refuse an ``--out`` inside a directory of logs that is a file there but not a table
    an earlier run wrote: it would be taken for the table and replaced (``.csv`` is a
    log format too)."""
    if not os.path.isfile(out) or is_table(out):
        return
    real = os.path.realpath(out)
    for d in inputs:
        if os.path.isdir(d) and real.startswith(os.path.join(os.path.realpath(d), "")):
            raise UsageError(
                f"--out {out} is a file among the logs in {d}, not a table apest fleet "
                "wrote: name another file"
            )


def run(args: argparse.Namespace) -> int:
    from apest.config import ConfigError, load_config
    from apest.extras import require
    from apest.fleet.run import run_fleet
    from apest.io.atomic import Output, check_outputs
    from apest.plots import FORMATS

    if args.jobs < 1:
        raise UsageError("--jobs must be >= 1")
    if not args.threshold_bar > 0:
        raise UsageError("--threshold-bar must be > 0")
    if not args.drift_bar > 0:
        raise UsageError("--drift-bar must be > 0")
    if not args.drift_min_days >= 0:
        raise UsageError("--drift-min-days must be >= 0")
    try:
        config = load_config(args.config, profile=args.profile)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    # what the run will write and need, before hours of replay, not after
    check_outputs(
        [
            Output(
                "--out", args.out, (".csv", ".parquet"), "apest fleet writes a table", stdout=True
            ),
            Output("--plot", args.plot, tuple(FORMATS), "a figure"),
        ],
        [
            *(("the log", p) for p in args.inputs if os.path.isfile(p)),
            ("the mapping", args.mapping),
            *config_inputs(args.config, config),
        ],
    )
    _not_among_the_logs(args.out, args.inputs)
    if is_parquet(args.out):
        require(*PARQUET_EXTRA)
    if args.plot:
        require("matplotlib", "plot")
    if args.dask:
        require("dask.distributed", "fleet")
    try:
        result = run_fleet(
            args.inputs,
            jobs=args.jobs,
            config_path=args.config,
            profile=args.profile,
            mapping=args.mapping,
            threshold_bar=args.threshold_bar,
            drift_bar=args.drift_bar,
            drift_min_days=args.drift_min_days,
            dask=args.dask,
            progress=not args.quiet,
            exclude=[args.out],  # a table from an earlier run, kept among the logs
        )
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    except (OSError, ValueError, RuntimeError) as exc:
        raise UsageError(str(exc)) from None
    for path, why in result.problems:
        print(f"apest fleet: skipped {path}: {why}", file=sys.stderr)
    if not result.logs_found:
        kinds = ", ".join(f"*{x}" for x in LOG_SUFFIXES)
        print(
            f"apest fleet: no log files found in {' '.join(args.inputs)} "
            f"(looked for {kinds}, also compressed)",
            file=sys.stderr,
        )
    elif not result.rows:
        print("apest fleet: no vehicle could be replayed", file=sys.stderr)
    write_table(result.rows, args.out)
    if not args.quiet and args.out != "-":  # with -, stdout carries the table alone
        vehicles = len({r["vehicle"] for r in result.rows})
        n_flag = sum(1 for r in result.rows if flagged(r))
        print(
            f"{_count(vehicles, 'vehicle')}, {_count(len(result.rows), 'wheel')}, "
            f"{n_flag} flagged (> {result.threshold_bar} bar off, or > {result.drift_bar} "
            f"bar per 30 days); {_count(len(result.problems), 'file')} skipped -> {args.out}"
        )
    if args.plot:  # last: the table and the summary are out already
        from apest.plots.fleet import plot_fleet

        plot_fleet(result, args.plot)
    return 0 if result.rows else 1
