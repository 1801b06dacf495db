"""A simulated drive written out: the candump log and its ground truth (``apest simulate``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from apest.sim.scenarios import load_scenario


def write_outputs(
    scenario: str,
    seed: int,
    out: Path,
    truth_path: Path,
    duration: float | None,
    *,
    holdout: bool = False,
) -> dict[str, Any]:
    """Simulate and write both files; return the truth. Raises ScenarioError, ValueError.

    ``holdout`` draws a truck no ordinary seed gives (:mod:`apest.sim.holdout`).
    """
    from apest.sim.engine import simulate
    from apest.sim.logfile import log_lines
    from apest.sim.truth import build_truth

    if seed < 0:
        raise ValueError("--seed must be >= 0")
    if duration is not None and duration <= 0:
        raise ValueError("--duration must be > 0")
    sc = load_scenario(scenario)
    result = simulate(sc, seed, duration, holdout=holdout)
    truth = build_truth(result)
    out.parent.mkdir(parents=True, exist_ok=True)
    truth_path.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", encoding="ascii", newline="\n") as fh:
        for line in log_lines(result):
            fh.write(line)
            fh.write("\n")
    truth_path.write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    return truth
