"""A simulated drive written out: the candump log and its ground truth (``apest simulate``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from apest.io.atomic import AtomicOutput
from apest.sim.scenarios import load_scenario

#: the longest drive one run simulates (s); a fleet of days is one run per day (--start)
MAX_DURATION_S = 86400.0


def write_outputs(
    scenario: str,
    seed: int,
    out: Path,
    truth_path: Path,
    duration: float | None,
    *,
    holdout: bool = False,
    start: float | None = None,
) -> dict[str, Any]:
    """Simulate and write both files; return the truth. Raises ScenarioError, ValueError.

    ``holdout`` draws a truck no ordinary seed gives (:mod:`apest.sim.holdout`).
    ``start`` is the log's first stamp (epoch seconds; default
    :data:`apest.sim.loop.T0`); the truth then says it as ``start_t``.
    """
    from apest.sim.logfile import log_lines
    from apest.sim.loop import T0, simulate
    from apest.sim.truth import build_truth

    if seed < 0:
        raise ValueError("--seed must be >= 0")
    if duration is not None and not 0 < duration <= MAX_DURATION_S:
        raise ValueError(f"--duration must be > 0 and at most {MAX_DURATION_S:.0f} s (a day)")
    if start is not None and not (0 <= start < 2**32):
        raise ValueError("--start must be between 1970 and 2106 (epoch seconds >= 0)")
    sc = load_scenario(scenario)
    result = simulate(sc, seed, duration, holdout=holdout, t0=T0 if start is None else start)
    truth = build_truth(result)
    if start is not None:
        truth["start_t"] = start
    out.parent.mkdir(parents=True, exist_ok=True)
    truth_path.parent.mkdir(parents=True, exist_ok=True)
    # each file whole or not at all; the truth last, so a log never comes without it
    with AtomicOutput(out, encoding="ascii", newline="\n", compress=True) as fh:
        for line in log_lines(result):
            fh.write(line)
            fh.write("\n")
    with AtomicOutput(truth_path) as fh:
        fh.write(json.dumps(truth, indent=2) + "\n")
    return truth
