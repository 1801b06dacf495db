"""``apest simulate``: write a simulated truck's CAN log and its ground truth.

apest simulate --scenario single_wheel --seed 1 --out sw.log --truth sw.json
apest simulate --scenario my_truck.toml --seed 7 --out x.log --truth x.json --duration 120
apest simulate --scenario realistic_chain --seed 1 --holdout --out h.log --truth h.json
apest simulate --scenario drifting_brake --seed 3 --start 2026-03-09 --out d8.log --truth d8.json
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from apest.cli.usage import UsageError


def register(subparsers: Any) -> None:
    """Add the ``simulate`` sub-command (see :mod:`apest.cli`)."""
    from apest.sim.scenarios import builtin_names  # light: names of the packaged TOML files

    p = subparsers.add_parser(
        "simulate",
        help="simulate a truck and write a candump log plus its ground truth",
        description=(
            "Simulate a truck braking on the default CAN layout (docs/interface.md). Same "
            "scenario and seed give the same bytes. Built-in scenarios: "
            + ", ".join(builtin_names())
            + "."
        ),
    )
    p.add_argument("--scenario", required=True, help="built-in name or path to a TOML file")
    p.add_argument("--seed", type=int, required=True, help="random seed (integer >= 0)")
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        help="candump -l log to write (.log, .txt; .gz, .xz or .bz2 compressed)",
    )
    p.add_argument("--truth", required=True, type=Path, help="ground-truth JSON to write")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: scenario's)")
    p.add_argument(
        "--start",
        metavar="TIME",
        help="the log's first stamp: epoch seconds, or an ISO date and time (UTC unless it "
        "gives an offset), e.g. 2026-03-02T08:00; default 1700000000 (2023-11-14)",
    )
    p.add_argument(
        "--holdout",
        action="store_true",
        help="a truck no test has seen: the seed's holdout stream and every range of the "
        "scenario widened (docs/simulator.md)",
    )
    p.set_defaults(func=run)


def start_time(text: str) -> float:
    """``--start``: epoch seconds, or an ISO date (and time; UTC unless it says otherwise).

    >>> start_time("1700000000"), start_time("2026-03-02"), start_time("2026-03-02T09:00+01:00")
    (1700000000.0, 1772409600.0, 1772438400.0)
    """
    from datetime import UTC, datetime

    try:
        return float(text)
    except ValueError:
        pass
    try:
        when = datetime.fromisoformat(text)
    except ValueError:
        raise UsageError(
            f"--start {text}: not epoch seconds or an ISO date (e.g. 2026-03-02T08:00)"
        ) from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return when.timestamp()


def run(args: argparse.Namespace) -> int:
    from apest.cli.options import LOG_SUFFIXES
    from apest.io.atomic import Output, check_outputs
    from apest.sim.output import write_outputs
    from apest.sim.scenarios import ScenarioError

    start = None if args.start is None else start_time(args.start)
    scenario = Path(args.scenario)
    check_outputs(
        [
            Output(
                "--out",
                args.out,
                LOG_SUFFIXES,
                "apest simulate writes a candump -l log",
                compressed=True,
            ),
            Output("--truth", args.truth),
        ],
        [("the scenario", scenario if scenario.is_file() else None)],
    )
    try:
        truth = write_outputs(
            args.scenario,
            args.seed,
            args.out,
            args.truth,
            args.duration,
            holdout=args.holdout,
            start=start,
        )
    except (ScenarioError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    events = truth["events"]
    rejects = sum(1 for e in events if e["must_reject"])
    print(
        f"{truth['scenario']} seed {truth['seed']}: {truth['duration_s']:.0f} s, "
        f"{len(events)} brake events ({rejects} to reject) -> {args.out}, {args.truth}"
    )
    return 0
