"""Replay speed of one drive in three layouts: apest's, J1939's and a foreign bus.

One simulated drive (``apest simulate``, ``--minutes`` long) is written in apest's
layout, translated to J1939 (the preset's messages at their J1939 rates) and
re-encoded onto the coach's buses (bench/_foreign.py: 11-bit ids, Motorola speeds
at 50 Hz, multiplexed pressures, value tables, unrelated traffic). Each is replayed
with ``fast_replay_log`` (best of ``--repeat``, interleaved) and the table gives
frames, seconds, frames/s and the drive's seconds per replay second.

    .venv/bin/python bench/foreign_speed.py [--minutes 60] [--scenario all_wheels_flat]
        [--repeat 3] [--profile default]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _drive import CACHE, sim_log
from _foreign import coach, j1939

from apest.config import Config, parse_config
from apest.replay.bulk import fast_replay_log


def _time(log: Path, cfg: Config) -> tuple[int, float]:
    t0 = time.perf_counter()
    result = fast_replay_log(log, cfg)
    return result.frames, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--scenario", default="all_wheels_flat")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--profile", default="default")
    ap.add_argument("--cache", type=Path, default=CACHE)
    args = ap.parse_args()
    log = sim_log(args.scenario, args.minutes, 1, args.cache)
    profile = f'[estimator]\nprofile = "{args.profile}"\n'
    jlog, jcfg = j1939(log, args.cache)
    clog, ccfg = coach(log, args.cache)
    _, clin = coach(log, args.cache, resample="linear")
    runs: dict[str, tuple[Path, Config]] = {
        "apest layout (29-bit, 100 Hz)": (log, parse_config(profile)),
        "J1939 preset (PGN matching)": (jlog, jcfg),
        "coach bus (11-bit, Motorola, mux)": (clog, ccfg),
        'coach bus, resample = "linear"': (clog, clin),
    }
    best: dict[str, tuple[int, float]] = {}
    for _ in range(args.repeat):
        for name, (path, cfg) in runs.items():
            frames, secs = _time(path, cfg)
            if name not in best or secs < best[name][1]:
                best[name] = (frames, secs)
    drive_s = args.minutes * 60.0
    print(f"{args.scenario}, {args.minutes:g} min, profile {args.profile}, best of {args.repeat}")
    print()
    print("| layout | frames | replay s | frames/s | drive s per replay s |")
    print("|---|---|---|---|---|")
    for name, (frames, secs) in best.items():
        print(
            f"| {name} | {frames:,} | {secs:.2f} | {frames / secs:,.0f} | {drive_s / secs:,.0f} |"
        )


if __name__ == "__main__":
    main()
