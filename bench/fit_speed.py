"""The default profile's event fit alone: milliseconds per fit, and what is fixed cost.

Replays each log of ``--logs`` (as in ``replay_speed.py``: by default the stress
drive, all four wheels braking every ~9 s, and the simulator's ``road_realistic``,
whose events brake one, two or four wheels) once with the default profile,
recording the input of every event fit
(``apest.core.onset_fit.fit_steps``), then times ``fit_event`` on each recorded
input, best of ``--repeat`` runs per fit. Prints, by the number of braked wheels,
the fits' count, median and 90th percentile, the seconds all fits of the hour take,
and the same with ``sweeps = 0`` (no coordinate descent: the fit's fixed cost of
dequantising, building the design, the coarse grid and the final scoring).

    .venv/bin/python bench/fit_speed.py [--minutes 60] [--repeat 3] [--logs stress,road_realistic]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path
from typing import Any

from _drive import resolve_log

import apest.core.estimator as estimator_module
from apest.config import load_config
from apest.core.onset_fit import fit_event
from apest.replay.bulk import fast_replay_log


def record_fits(log: Path) -> list[tuple[tuple[Any, ...], dict[str, Any]]]:
    """The arguments of every fit of the default profile's replay of the log."""
    calls: list[tuple[tuple[Any, ...], dict[str, Any]]] = []
    original = estimator_module.fit_steps

    def recording(*args: Any, **kwargs: Any) -> Any:
        calls.append((args, kwargs))
        return original(*args, **kwargs)

    estimator_module.fit_steps = recording  # type: ignore[assignment]
    try:
        fast_replay_log(log, load_config())
    finally:
        estimator_module.fit_steps = original
    return calls


def best_times(calls: list[tuple[tuple[Any, ...], dict[str, Any]]], repeat: int) -> list[float]:
    """Each fit's fastest of ``repeat`` runs (s)."""
    best = [float("inf")] * len(calls)
    for _ in range(repeat):
        for i, (args, kwargs) in enumerate(calls):
            t0 = time.perf_counter()
            fit_event(*args, **kwargs)
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--logs", default="stress,road_realistic", help="as in replay_speed.py")
    args = ap.parse_args()
    for name in args.logs.split(","):
        time_fits(name, resolve_log(name, args.minutes), args.minutes, args.repeat)


def time_fits(name: str, log: Path, minutes: float, repeat: int) -> None:
    """Record the log's fits, time each, print the table."""
    calls = record_fits(log)
    fixed = [
        (tuple(dataclasses.replace(a[5], sweeps=0) if i == 5 else v for i, v in enumerate(a)), k)
        for a, k in calls
    ]
    full, base = best_times(calls, repeat), best_times(fixed, repeat)
    braked = [int(a[3].sum()) for a, _ in calls]
    print(f"\n## {name}: {len(calls)} event fits in {minutes:g} minutes\n")
    print("| braked wheels | fits | median ms | p90 ms | fixed part (sweeps = 0), median ms |")
    print("|---|---|---|---|---|")
    for nb in sorted(set(braked)):
        ts = sorted(t for t, b in zip(full, braked, strict=True) if b == nb)
        fs = [t for t, b in zip(base, braked, strict=True) if b == nb]
        p90 = ts[min(len(ts) - 1, int(0.9 * len(ts)))]
        print(
            f"| {nb} | {len(ts)} | {statistics.median(ts) * 1e3:.2f} | {p90 * 1e3:.2f} "
            f"| {statistics.median(fs) * 1e3:.2f} |"
        )
    per_hour = 60.0 / minutes
    print(
        f"\nall fits: {sum(full) * per_hour:.2f} s per hour of this log; "
        f"their fixed part alone {sum(base) * per_hour:.2f} s"
    )


if __name__ == "__main__":
    main()
