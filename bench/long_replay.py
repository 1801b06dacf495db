"""RSS over a long drive: one engine streams a simulated 24 h, as the daemon runs.

One hour is simulated once (``apest simulate``'s scenario, cached under out/bench);
the log is then read frame by frame (never held in memory) and fed to one
:class:`~apest.engine.Engine` ``--hours`` times, each pass's timestamps shifted by
its length, through the engine's tick rule as the streaming replay and the daemon
run it (:mod:`apest.tickrule`). VmRSS (/proc/self/status) is
sampled at the start and after every simulated hour. Prints the samples, the
least-squares slope in MB/h from hour 2 on (the warm-up left out), the peak
(VmHWM) and the wall time. Prints figures; asserts nothing. The per-buffer check
is tests/test_bounded_memory.py.

``--fast``: the fast replay path instead, as ``apest fleet`` carries a vehicle's state
over its logs: per hour a fresh engine, restored from the last one's learned state,
replays the hour's log in bulk (:func:`apest.replay.bulk.replay_with`); the same log
each hour (its timestamps are not shifted: a carried state holds no time).

    .venv/bin/python bench/long_replay.py [--hours 24] [--profile default]
        [--scenario road_realistic] [--fast] [--json FILE]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import time
from pathlib import Path

from _drive import sim_log

from apest.config import load_config
from apest.engine import Engine
from apest.io.frames import Frame
from apest.io.logformats import iter_log
from apest.replay.bulk import replay_with


def status_mb(key: str) -> float:
    """A ``kB`` line of /proc/self/status (VmRSS, VmHWM), in MB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0
    raise SystemExit(f"/proc/self/status has no {key} line (Linux only)")


def slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of ys over xs (0.0 with fewer than two points).

    >>> slope([2.0, 3.0, 4.0], [10.0, 10.5, 11.0])
    0.5
    """
    n = len(xs)
    if n < 2:
        return 0.0
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx


def hour_span(path: Path) -> tuple[float, float]:
    """The log's first frame time and its length plus one frame period (s)."""
    lo, hi = math.inf, -math.inf
    for f in iter_log(path):
        if isinstance(f, Frame):
            lo, hi = min(lo, f.t), max(hi, f.t)
    return lo, hi - lo + 0.01


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=int, default=24)
    ap.add_argument("--profile", default="default", choices=("default", "thesis"))
    ap.add_argument("--scenario", default="road_realistic")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--fast", action="store_true", help="bulk replays with the state carried")
    ap.add_argument("--json", type=Path, help="also write the figures to this file")
    args = ap.parse_args()
    if args.hours < 1:
        raise SystemExit("--hours must be >= 1")

    path = sim_log(args.scenario, 60.0, args.seed)
    t0, length = hour_span(path)
    config = load_config(profile=args.profile)
    engine = Engine(config)
    feed = engine.feed
    how = "bulk replays, state carried" if args.fast else "one engine, streaming"
    print(f"long replay: {args.hours} x {path.name}, profile {args.profile}, {how}")
    gc.collect()
    samples = [(0, status_mb("VmRSS"))]
    print("| hour | VmRSS MB | events | wall s |")
    print("|---|---|---|---|")
    print(f"| 0 | {samples[0][1]:.1f} | 0 | 0 |")
    events = frames = ticks = 0
    start = time.perf_counter()
    for hour in range(1, args.hours + 1):
        if args.fast:
            state = engine.learned_state()
            engine = Engine(config)
            engine.restore(state)
            run = replay_with(engine, path)
            events += len(run.result.events)
            frames += run.result.frames
            ticks += run.result.ticks
            del run
            rss = status_mb("VmRSS")
            samples.append((hour, rss))
            print(f"| {hour} | {rss:.1f} | {events} | {time.perf_counter() - start:.0f} |")
            continue
        shift = (hour - 1) * length - t0
        for f in iter_log(path):
            if not isinstance(f, Frame):
                continue
            for tick in feed(f.can_id, f.data, f.t + shift, f.extended, f.fd) or ():
                events += len(tick.events)
            frames += 1
        rss = status_mb("VmRSS")
        samples.append((hour, rss))
        print(f"| {hour} | {rss:.1f} | {events} | {time.perf_counter() - start:.0f} |", flush=True)
    wall = time.perf_counter() - start
    ticks += engine.core_ticks
    late = [(h, r) for h, r in samples if h >= 2]
    mb_per_h = slope([float(h) for h, _ in late], [r for _, r in late])
    # the engine's encoded-frame cache fills to its cap (4096 frames, ~0.3k new a
    # simulated hour, ~2 MB) over the first half of a day: the second half's slope is
    # the one a longer drive keeps
    half = [(h, r) for h, r in samples if h >= args.hours // 2]
    half_mb_per_h = slope([float(h) for h, _ in half], [r for _, r in half])
    peak = status_mb("VmHWM")
    counts = [w.filter.count for w in engine.wheels]
    print(
        f"slope from hour 2: {mb_per_h:+.3f} MB/h, from hour {args.hours // 2}: "
        f"{half_mb_per_h:+.3f} MB/h; peak (VmHWM) {peak:.1f} MB; "
        f"RSS {samples[0][1]:.1f} -> {samples[-1][1]:.1f} MB"
    )
    print(
        f"{frames} frames, {ticks} ticks, {events} events, observations per wheel {counts}; "
        f"wall {wall:.0f} s ({args.hours * 3600 / wall:.0f}x real time)"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "log": path.name,
                    "profile": args.profile,
                    "path": "fast (bulk, state carried)" if args.fast else "streaming",
                    "hours": args.hours,
                    "rss_mb": [{"hour": h, "rss_mb": round(r, 2)} for h, r in samples],
                    "slope_mb_per_h": round(mb_per_h, 4),
                    "second_half_slope_mb_per_h": round(half_mb_per_h, 4),
                    "peak_mb": round(peak, 2),
                    "wall_s": round(wall, 1),
                    "frames": frames,
                    "ticks": ticks,
                    "events": events,
                },
                indent=2,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
