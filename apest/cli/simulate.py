"""``apest simulate``: write a simulated truck's CAN log and its ground truth.

apest simulate --scenario single_wheel --seed 1 --out sw.log --truth sw.json
apest simulate --scenario my_truck.toml --seed 7 --out x.log --truth x.json --duration 120
apest simulate --scenario realistic_chain --seed 1 --holdout --out h.log --truth h.json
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
    p.add_argument("--out", required=True, type=Path, help="candump -l log to write")
    p.add_argument("--truth", required=True, type=Path, help="ground-truth JSON to write")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: scenario's)")
    p.add_argument(
        "--holdout",
        action="store_true",
        help="a truck no test has seen: the seed's holdout stream and every range of the "
        "scenario widened (docs/simulator.md)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from apest.sim.output import write_outputs
    from apest.sim.scenarios import ScenarioError

    try:
        truth = write_outputs(
            args.scenario, args.seed, args.out, args.truth, args.duration, holdout=args.holdout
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
