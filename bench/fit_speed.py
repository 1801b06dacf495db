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

``--baseline FILE`` times another implementation of ``fit_event`` too (a module
file, e.g. ``git show REV:apest/core/onset_fit.py > /tmp/old_fit.py``), in turn
with the current one fit by fit, so that both see the same machine (it is shared,
and a run an hour later can be twice as slow); it prints the baseline's table, the
ratio of the two, and how many wheel fits give another theta or verdict.

    .venv/bin/python bench/fit_speed.py [--minutes 60] [--repeat 3] [--logs stress,road_realistic]
        [--baseline FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from _drive import resolve_log

import apest.core.estimator as estimator_module
from apest.config import load_config
from apest.core.onset_fit import fit_event
from apest.replay.bulk import fast_replay_log

Calls = list[tuple[tuple[Any, ...], dict[str, Any]]]
Fit = Callable[..., Any]


def record_fits(log: Path) -> Calls:
    """The arguments of every fit of the default profile's replay of the log."""
    calls: Calls = []
    original = estimator_module.fit_steps  # type: ignore[attr-defined]

    def recording(*args: Any, **kwargs: Any) -> Any:
        calls.append((args, kwargs))
        return original(*args, **kwargs)

    estimator_module.fit_steps = recording  # type: ignore[attr-defined]
    try:
        fast_replay_log(log, load_config())
    finally:
        estimator_module.fit_steps = original  # type: ignore[attr-defined]
    return calls


def best_times(calls: Calls, repeat: int, fits: list[Fit]) -> list[list[float]]:
    """Each fit's fastest of ``repeat`` runs (s), per implementation, the
    implementations taking turns on each fit."""
    best = [[float("inf")] * len(calls) for _ in fits]
    for _ in range(repeat):
        for i, (args, kwargs) in enumerate(calls):
            for times, fit in zip(best, fits, strict=True):
                t0 = time.perf_counter()
                fit(*args, **kwargs)
                times[i] = min(times[i], time.perf_counter() - t0)
    return best


def load_baseline(path: str) -> Fit:
    """``fit_event`` of the module file at ``path``."""
    spec = importlib.util.spec_from_file_location("fit_baseline", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--baseline: cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules["fit_baseline"] = module
    spec.loader.exec_module(module)
    baseline: Fit = module.fit_event
    return baseline


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--logs", default="stress,road_realistic", help="as in replay_speed.py")
    ap.add_argument("--baseline", help="a module file with another fit_event to time in turn")
    args = ap.parse_args()
    baseline = load_baseline(args.baseline) if args.baseline else None
    for name in args.logs.split(","):
        time_fits(name, resolve_log(name, args.minutes), args.minutes, args.repeat, baseline)


def _sweeps_zero(calls: Calls) -> Calls:
    return [
        (tuple(dataclasses.replace(a[5], sweeps=0) if i == 5 else v for i, v in enumerate(a)), k)
        for a, k in calls
    ]


def _table(label: str, braked: list[int], full: list[float], base: list[float]) -> None:
    print(f"\n{label}\n")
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


def _differences(calls: Calls, baseline: Fit) -> tuple[int, int]:
    """(wheel fits, those whose theta or verdict differ from the baseline's)."""
    wheel_fits = differ = 0
    for args, kwargs in calls:
        for f, g in zip(fit_event(*args, **kwargs), baseline(*args, **kwargs), strict=True):
            if f is None:
                continue
            wheel_fits += 1
            differ += (f.theta, f.ok, f.why) != (g.theta, g.ok, g.why)
    return wheel_fits, differ


def time_fits(name: str, log: Path, minutes: float, repeat: int, baseline: Fit | None) -> None:
    """Record the log's fits, time each, print the table(s)."""
    calls = record_fits(log)
    fits: list[Fit] = [fit_event] if baseline is None else [fit_event, baseline]
    full = best_times(calls, repeat, fits)
    base = best_times(_sweeps_zero(calls), repeat, fits)
    braked = [int(a[3].sum()) for a, _ in calls]
    per_hour = 60.0 / minutes
    print(f"\n## {name}: {len(calls)} event fits in {minutes:g} minutes")
    labels = ["this code", "the baseline"] if baseline is not None else ["this code"]
    for label, f_times, b_times in zip(labels, full, base, strict=True):
        _table(label, braked, f_times, b_times)
        print(
            f"\nall fits: {sum(f_times) * per_hour:.2f} s per hour of this log; "
            f"their fixed part alone {sum(b_times) * per_hour:.2f} s"
        )
    if baseline is not None:
        wheel_fits, differ = _differences(calls, baseline)
        print(
            f"\nthis code / the baseline: all fits {sum(full[0]) / sum(full[1]):.3f}, "
            f"fixed part {sum(base[0]) / sum(base[1]):.3f}; "
            f"{differ} of {wheel_fits} wheel fits give another theta or verdict"
        )


if __name__ == "__main__":
    main()
