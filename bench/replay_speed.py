"""Replay speed on 1-hour logs (1.44 M frames): streaming, fast path, and a plain python-can loop.

For each log, prints frames/s, in the same run and on the same file, for:
- the file's raw read speed (bytes read in 4 MiB blocks; lines iterated): the upper limits;
- a plain loop: ``can.LogReader`` + ``cantools`` ``decode_message`` per frame
  (parse and decode only, no estimation): the baseline of the ratios;
- ``apest replay`` end to end, streaming (``replay_log``);
- the fast path end to end (``fast_replay_log``: parse, decode, estimate, report),
  with the seconds per stage (parse, decode + schedule + forward fill, ticks)
  and what the issue's 10x target would leave for the tick loop;
then one summary table of the ratios. The plain loop and the fast path are timed
best of ``--repeat`` runs (3), the fast runs between the plain ones; the streaming
replay once.

The logs (``--logs``, comma-separated):
- a simulator scenario by name, ``NAME`` or ``NAME:SEED`` (``apest simulate``, seed 1
  by default): ``all_wheels_flat`` brakes all four wheels at every event, the
  densest load on the default profile's event fit among the simulator's scenarios;
  ``road_realistic`` is its least idealised drive;
- ``stress``: a synthetic drive braking all four wheels every 9 s (404 four-wheel
  events an hour, about three times ``all_wheels_flat``): the worst case;
- the path of one of your own candump -l files.

    .venv/bin/python bench/replay_speed.py [--minutes 60] [--profiles default,thesis]
        [--logs all_wheels_flat,road_realistic,stress] [--repeat 3] [--cache out/bench] [--profile]

``--profile`` adds the fast path's cProfile top functions (the core's share) for each log.

``--whole-process`` times whole processes instead, as a user runs them, start-up
included, interleaved (one run of each in turn, ``--repeat`` rounds, median), on the
1-hour simulated drive in three layouts: apest's own (the contract's), the J1939
preset's, and a foreign car-style bus (11-bit ids, Motorola 50 Hz speeds, multiplexed
kPa pressures, unrelated traffic: tests/foreign_layout.py):

- the plain loop (bench/_plain_loop.py: ``can.LogReader`` + cantools per frame);
- ``apest replay LOG --config CFG --json REPORT -q``;
- the file's raw read and split (``numpy.fromfile`` and its line ends): the floor.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from _drive import CACHE, ROOT, resolve_log

from apest.config import load_config
from apest.io.logformats.textio import open_binary
from apest.replay import ReplayResult, replay_log
from apest.replay.bulk import fast_replay_log


def timed(fn: Callable[[], int]) -> tuple[int, float]:
    """``fn()``'s result and the seconds it took."""
    t0 = time.perf_counter()
    n = fn()
    return n, time.perf_counter() - t0


@dataclass
class Summary:
    """One log's ratios against the plain loop, per profile."""

    name: str
    wheel_events: int
    plain_fps: float
    fast: dict[str, float]  # profile -> ratio
    streaming: dict[str, float]


def bench_log(name: str, path: Path, profiles: list[str], repeat: int, profile: bool) -> Summary:
    """Every row for one log; returns its ratios."""
    db = cantools.database.load_file(str(ROOT / "dbc" / "apest.dbc"))
    with open_binary(path) as fh:  # a compressed log's lines, not its bytes'
        n_lines = sum(1 for _ in fh)
    size = path.stat().st_size

    def raw_bytes() -> int:
        with open(path, "rb") as fh:
            while fh.read(4 << 20):
                pass
        return n_lines

    def raw_lines() -> int:
        n = 0
        with open_binary(path) as fh:  # decompressed, if compressed
            for _ in fh:
                n += 1
        return n

    def plain() -> int:
        n = 0
        for msg in can.LogReader(str(path)):
            db.decode_message(msg.arbitration_id, msg.data)
            n += 1
        return n

    print(f"\n## {name}: {path.name}, {size / 1e6:.0f} MB, {n_lines:,} lines\n")
    print("| path | frames | seconds | frames/s | vs plain |")
    print("|---|---|---|---|---|")
    base = 0.0

    def row(label: str, n: int, s: float) -> float:
        ratio = n / s / base if base else 0.0
        shown = f"{ratio:.1f}x" if base else "-"
        print(f"| {label} | {n:,} | {s:.2f} | {n / s:,.0f} | {shown} |")
        return ratio

    configs = {p: load_config(profile=p) for p in profiles}
    fast_best = dict.fromkeys(profiles, float("inf"))
    stages: dict[str, dict[str, float]] = {}
    fast: dict[str, ReplayResult] = {}
    plain_best = float("inf")
    # the fast runs between the plain ones: a few seconds of a busy machine then slow
    # down one sample of each, not every sample of one
    for _ in range(repeat):
        n_frames, took = timed(plain)
        plain_best = min(plain_best, took)
        for prof_name, config in configs.items():
            run: dict[str, float] = {}
            t0 = time.perf_counter()
            fast[prof_name] = fast_replay_log(path, config, timings=run)
            took = time.perf_counter() - t0
            if took < fast_best[prof_name]:
                fast_best[prof_name], stages[prof_name] = took, run
    row("raw read, 4 MiB blocks (limit)", *timed(raw_bytes))
    row("raw read, line by line", *timed(raw_lines))
    base = n_frames / plain_best
    row("plain LogReader + decode_message", n_frames, plain_best)
    summary = Summary(name, 0, base, {}, {})
    breakdown: list[tuple[str, dict[str, float], int, bool]] = []
    for prof_name, config in configs.items():
        streaming = replay_log(path, config)
        summary.streaming[prof_name] = row(
            f"apest replay, streaming, {prof_name} profile", streaming.frames, streaming.elapsed_s
        )
        got = fast[prof_name]
        summary.fast[prof_name] = row(
            f"apest fast path, {prof_name} profile", got.frames, fast_best[prof_name]
        )
        summary.wheel_events = max(summary.wheel_events, len(got.events))
        same = json.dumps(streaming.report) == json.dumps(got.report)
        breakdown.append((prof_name, stages[prof_name], got.ticks, same))
    print("\nfast path, where the time goes (end to end = these stages + the report):\n")
    print("| profile | parse | decode + schedule + fill | ticks (core) | per tick | same report |")
    print("|---|---|---|---|---|---|")
    for prof_name, st, ticks, same in breakdown:
        print(
            f"| {prof_name} | {st['parse']:.2f} s ({st['parse'] / n_frames * 1e6:.2f} us/frame) "
            f"| {st['decode_fill']:.2f} s ({st['decode_fill'] / n_frames * 1e6:.2f} us/frame) "
            f"| {st['ticks']:.2f} s | {st['ticks'] / ticks * 1e6:.1f} us | {same} |"
        )
    budget = n_frames / (10 * base)
    bulk = breakdown[0][1]["parse"] + breakdown[0][1]["decode_fill"]
    print(
        f"\n10x the plain loop = {10 * base:,.0f} frames/s = {budget:.2f} s for this log "
        f"({budget / breakdown[0][2] * 1e6:.1f} us per tick for everything); "
        f"parse + decode + fill alone take {bulk:.2f} s; {summary.wheel_events} wheel-events"
    )
    if profile:
        prof = cProfile.Profile()
        prof.enable()
        fast_replay_log(path, load_config())
        prof.disable()
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(15)
        print(out.getvalue())
    return summary


RAW_SPLIT = (
    "import sys, numpy as np; b = np.fromfile(sys.argv[1], dtype=np.uint8); "
    "print(np.flatnonzero(b == 10).size)"
)


def _run(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU (user + system) seconds the whole process ``cmd`` took (it must
    succeed). The CPU figure is the kernel's accounting of the finished child: it
    moves less than the wall time when other jobs share the machine."""
    import resource
    import subprocess

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def whole_process(minutes: float, repeat: int, cache: Path, profiles: list[str]) -> None:
    """The ``--whole-process`` tables (see the module doc)."""
    import statistics
    import sys

    from _foreign import coach_files, j1939_files

    from apest.config import BUILTIN_DBC

    base = resolve_log("all_wheels_flat", minutes, cache)
    layouts = [
        ("apest (contract)", base, None, [str(BUILTIN_DBC)]),
        ("J1939 preset", *j1939_files(base, cache)),
        ("foreign bus", *coach_files(base, cache)),
    ]
    apest = str(Path(sys.executable).parent / "apest")
    plain = [sys.executable, str(Path(__file__).parent / "_plain_loop.py")]
    print(
        f"\n## Whole processes, {minutes:g}-minute all_wheels_flat drive, median of {repeat} "
        "(wall s, and CPU s in brackets)\n"
    )
    print(
        "| layout | profile | frames | plain loop s | apest replay s | raw read+split s "
        "| apest vs plain | apest vs raw |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, log, cfg, dbcs in layouts:
        with open(log, "rb") as fh:
            frames = sum(1 for _ in fh)
        cmds = {"plain": [*plain, str(log), *dbcs]}
        for prof in profiles:
            replay = [apest, "replay", str(log), "-q", "--json", str(cache / "whole.json")]
            if cfg is not None:
                replay += ["--config", str(cfg)]
            cmds[prof] = [*replay, "--profile", prof]
        cmds["raw"] = [sys.executable, "-c", RAW_SPLIT, str(log)]
        runs: dict[str, list[tuple[float, float]]] = {k: [] for k in cmds}
        for _ in range(repeat):  # interleaved: one run of each in turn
            for k, cmd in cmds.items():
                runs[k].append(_run(cmd))
        wall = {k: statistics.median(w for w, _ in v) for k, v in runs.items()}
        cpu = {k: statistics.median(c for _, c in v) for k, v in runs.items()}
        for prof in profiles:
            print(
                f"| {name} | {prof} | {frames:,} | {wall['plain']:.2f} ({cpu['plain']:.2f}) "
                f"| {wall[prof]:.2f} ({cpu[prof]:.2f}) | {wall['raw']:.2f} ({cpu['raw']:.2f}) "
                f"| {wall['plain'] / wall[prof]:.1f}x ({cpu['plain'] / cpu[prof]:.1f}x) "
                f"| {wall[prof] / wall['raw']:.1f}x ({cpu[prof] / cpu['raw']:.1f}x) |"
            )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument(
        "--whole-process",
        action="store_true",
        help="time whole processes (start-up included) in three layouts instead",
    )
    ap.add_argument("--profile", action="store_true", help="cProfile the fast path too")
    ap.add_argument("--profiles", default="default,thesis", help="estimator profiles to time")
    ap.add_argument(
        "--cache", type=Path, default=CACHE, help="where the generated logs are kept (out/bench)"
    )
    ap.add_argument(
        "--repeat", type=int, default=3, help="best of this many runs (plain loop, fast path)"
    )
    ap.add_argument(
        "--logs",
        default="all_wheels_flat,road_realistic,stress",
        help="simulator scenarios, 'stress' (all four wheels every 9 s) or candump -l files",
    )
    args = ap.parse_args()
    profiles = args.profiles.split(",")
    if args.whole_process:
        whole_process(args.minutes, max(3, args.repeat), args.cache, profiles)
        return
    names = args.logs.split(",")
    paths = [resolve_log(name, args.minutes, args.cache) for name in names]  # made before timing
    results = [
        bench_log(n, p, profiles, args.repeat, args.profile)
        for n, p in zip(names, paths, strict=True)
    ]
    print("\n## Summary: end to end against the plain loop (target 10x)\n")
    cols = [f"fast, {p}" for p in profiles] + [f"streaming, {p}" for p in profiles]
    print("| log | wheel-events | plain frames/s | " + " | ".join(cols) + " |")
    print("|---|---|---|" + "---|" * len(cols))
    for r in results:
        ratios = [r.fast[p] for p in profiles] + [r.streaming[p] for p in profiles]
        print(
            f"| {r.name} | {r.wheel_events} | {r.plain_fps:,.0f} | "
            + " | ".join(f"{x:.1f}x" for x in ratios)
            + " |"
        )


if __name__ == "__main__":
    main()
