"""Core cost per 100 Hz tick for 4 wheels (target: <= 50 us median).

Decodes a synthetic drive into the signal store once per sample, then times only
``Estimator.tick`` with perf_counter_ns, for both profiles. Prints figures; asserts
nothing (targets are checked by reading the output).

    .venv/bin/python bench/core_tick.py [--minutes 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from _drive import drive_log

from apest.config import load_config
from apest.engine import Engine
from apest.io.logformats import iter_log


def quantile_us(sorted_ns: list[int], q: float) -> float:
    """The q-quantile of sorted durations in ns, in microseconds."""
    return sorted_ns[min(len(sorted_ns) - 1, int(q * len(sorted_ns)))] / 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    args = ap.parse_args()
    path = drive_log(args.minutes)
    frames = [f for f in iter_log(path) if not hasattr(f, "reason")]
    print(f"core tick cost, 4 wheels, {len(frames) // 4} ticks of {path.name}")
    print("| profile | median us | p90 us | p99 us | max us |")
    print("|---|---|---|---|---|")
    for profile in ("thesis", "default"):
        engine = Engine(load_config(profile=profile))
        tick, feed = engine.estimator.tick, engine.feed
        pc = time.perf_counter_ns
        durs: list[int] = []
        for k in range(len(frames) // 4):
            for f in frames[4 * k : 4 * k + 4]:
                feed(f.can_id, f.data, f.t)  # type: ignore[union-attr]
            t = frames[4 * k + 3].t + 0.001  # type: ignore[union-attr]
            t0 = pc()
            tick(t)  # the estimator's tick alone, on the store the frames left
            durs.append(pc() - t0)
        durs.sort()
        p90, p99 = (quantile_us(durs, q) for q in (0.9, 0.99))
        med = statistics.median(durs) / 1000
        print(f"| {profile} | {med:.1f} | {p90:.1f} | {p99:.1f} | {durs[-1] / 1000:.0f} |")


if __name__ == "__main__":
    main()
