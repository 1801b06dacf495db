"""``apest simulate``: write a CAN log and its ground truth.

apest simulate --scenario single_wheel --seed 1 --out sw.log --truth sw.json
apest simulate --scenario my_truck.toml --seed 7 --out x.log --truth x.json --duration 120
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from apest.sim.scenarios import ScenarioError, builtin_names, load_scenario


def register(subparsers: Any) -> None:
    """Add the ``simulate`` sub-command (see :mod:`apest.cli`)."""
    p = subparsers.add_parser(
        "simulate",
        help="simulate a truck and write a candump log plus its ground truth",
        description=(
            "Simulate a truck braking on the contract's CAN layout. Same scenario and seed "
            "give the same bytes. Built-in scenarios: " + ", ".join(builtin_names()) + "."
        ),
    )
    p.add_argument("--scenario", required=True, help="built-in name or path to a TOML file")
    p.add_argument("--seed", type=int, required=True, help="random seed (integer >= 0)")
    p.add_argument("--out", required=True, type=Path, help="candump -l log to write")
    p.add_argument("--truth", required=True, type=Path, help="ground-truth JSON to write")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: scenario's)")
    p.set_defaults(func=run)


def write_outputs(
    scenario: str, seed: int, out: Path, truth_path: Path, duration: float | None
) -> dict[str, Any]:
    """Simulate and write both files; return the truth. Raises ScenarioError, ValueError."""
    from apest.sim.engine import simulate
    from apest.sim.logfile import log_lines
    from apest.sim.truth import build_truth

    if seed < 0:
        raise ValueError("--seed must be >= 0")
    if duration is not None and duration <= 0:
        raise ValueError("--duration must be > 0")
    sc = load_scenario(scenario)
    result = simulate(sc, seed, duration)
    truth = build_truth(result)
    out.parent.mkdir(parents=True, exist_ok=True)
    truth_path.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", encoding="ascii", newline="\n") as fh:
        for line in log_lines(result):
            fh.write(line)
            fh.write("\n")
    truth_path.write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    return truth


def run(args: argparse.Namespace) -> int:
    from apest.cli import UsageError

    try:
        truth = write_outputs(args.scenario, args.seed, args.out, args.truth, args.duration)
    except (ScenarioError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    events = truth["events"]
    rejects = sum(1 for e in events if e["must_reject"])
    print(
        f"{truth['scenario']} seed {truth['seed']}: {truth['duration_s']:.0f} s, "
        f"{len(events)} brake events ({rejects} to reject) -> {args.out}, {args.truth}"
    )
    return 0
