"""``apest replay``: drive the estimator from a recorded log, as the daemon would live.

Ticks run every ``dt`` on the log's own clock, at the middle of each 10 ms period
after the first frame; every frame stamped up to a tick's time is applied before
that tick (CONTRACT.md). A gap longer than one second in the log lets the inputs
go stale (as they would on the bus) and then jumps ahead instead of ticking
through hours of silence.

The report follows CONTRACT.md; keys beyond it are additions.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from apest import __version__
from apest.config import Config, ConfigError, load_config
from apest.core.event import EventResult
from apest.engine import Engine
from apest.io.frames import format_line
from apest.io.logformats import FORMATS, BadLine, iter_log
from apest.replay.progress import Progress

#: a log gap longer than this (s) is jumped over after the inputs went stale
MAX_GAP_S = 1.0
#: bad lines kept in the report with their line numbers
MAX_BAD_LINES_KEPT = 100


@dataclass
class TickClock:
    """The replay's 10 ms ticks, on a grid set by the log's first frame.

    Ticks fall at ``base + k * dt``, ``base`` half a period after the first
    frame (which ticks nothing). A frame stamped after the next tick first runs
    the ticks before it; after a gap of more than :data:`MAX_GAP_S` the inputs go
    stale over ``stale_ticks`` ticks and the grid jumps to the frame. The fast
    replay applies the same rules to arrays (tests/test_fastreplay.py).

    >>> c = TickClock(0.01, 2)
    >>> c.ticks_before(1.0), [round(x, 3) for x in c.ticks_before(1.03)]
    ([], [1.005, 1.015, 1.025])
    """

    dt: float
    stale_ticks: int
    base: float = 0.0
    next_tick: float = math.inf
    k: int = 0  # ticks so far

    def start(self, t: float) -> None:
        """Set the grid by the log's first frame, stamped ``t`` (later frames: no-op)."""
        if self.next_tick == math.inf:
            self.base = t + 0.5 * self.dt
            self.next_tick = self.base

    def last_tick(self) -> float | None:
        """The tick after the log's last frame, counted; None if no frame came."""
        if self.next_tick == math.inf:
            return None
        self.k += 1
        return self.next_tick

    def ticks_before(self, t: float) -> list[float]:
        """The tick times a frame stamped ``t`` runs before it is applied."""
        self.start(t)
        if not t > self.next_tick:
            return []
        dt, base, next_tick, k = self.dt, self.base, self.next_tick, self.k
        ticks: list[float] = []
        if t - next_tick > MAX_GAP_S:
            for _ in range(self.stale_ticks):
                ticks.append(next_tick)
                k += 1
                next_tick = base + k * dt
            k += int((t - next_tick) / dt)
            next_tick = base + k * dt
        while next_tick < t:
            ticks.append(next_tick)
            k += 1
            next_tick = base + k * dt
        self.next_tick, self.k = next_tick, k
        return ticks


class StrictError(Exception):
    """``--strict``: the first bad line stops the replay."""


@dataclass
class ReplayResult:
    """What a replay produced: the CONTRACT.md report and the run's figures."""

    report: dict[str, Any]
    frames: int = 0
    ticks: int = 0
    bad_lines: list[BadLine] = field(default_factory=list)
    bad_line_count: int = 0
    meta_lines: int = 0
    published: int = 0
    elapsed_s: float = 0.0
    events: list[EventResult] = field(default_factory=list)
    trace: dict[str, Any] | None = None


class _Trace:
    """Per-tick aligned samples for plots (only when asked for: it costs memory)."""

    def __init__(self, engine: Engine) -> None:
        self.wheels = engine.estimator.wheels
        self.t: list[float] = []
        self.cols: dict[str, dict[str, list[float]]] = {
            w.name: {"accel": [], "pressure": [], "ref_mean": [], "ref_std": []}
            for w in self.wheels
        }

    def sample(self) -> None:
        w0 = self.wheels[0]
        if w0.stale or w0.deriv.value is None:
            return
        self.t.append(w0.last_t)
        for w in self.wheels:
            c = self.cols[w.name]
            c["accel"].append(w.last_acc if not w.stale else math.nan)
            c["pressure"].append(w.last_p if not w.stale else math.nan)
            c["ref_mean"].append(w.ref_mean)
            c["ref_std"].append(w.ref_std)

    def arrays(self) -> dict[str, Any]:
        import numpy as np

        out: dict[str, Any] = {"t": np.asarray(self.t)}
        for name, cols in self.cols.items():
            out[name] = {k: np.asarray(v) for k, v in cols.items()}
        return out


def tick_runner(
    engine: Engine,
    result: ReplayResult,
    out: TextIO | None,
    channel: str,
    on_event: Callable[[EventResult], None] | None,
    after: Callable[[], None] | None = None,
) -> Callable[[float], None]:
    """One replay tick: run the engine, keep its events, count and write what it published.

    Shared by the streaming and the bulk replay, so both publish alike.
    """
    tick, events = engine.tick, result.events

    def run_tick(at: float) -> None:
        evs, frames = tick(at)
        if evs:
            events.extend(evs)
            if on_event is not None:
                for e in evs:
                    on_event(e)
        if frames:
            result.published += len(frames)
            if out is not None:
                for can_id, data in frames:
                    out.write(format_line(at, channel, can_id, data) + "\n")
        if after is not None:
            after()

    return run_tick


def _estimate_lines(path: Path) -> int:
    """Rough line count from the file size and the first 64 KiB (for the progress bar)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(65536)
    except OSError:
        return 1
    lines = head.count(b"\n")
    return max(1, int(size / (len(head) / lines))) if lines else 1


def log_file(path: str | Path) -> Path:
    """``path``, if it is a file to replay; else the error that says what it is."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(
            f"{path} is a directory, not a log file (apest fleet replays directories)"
        )
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    return path


def replay_log(
    path: str | Path,
    config: Config,
    *,
    out_log: str | Path | None = None,
    progress: bool = False,
    trace: bool = False,
    strict: bool = False,
    fmt: str = "auto",
    on_event: Callable[[EventResult], None] | None = None,
) -> ReplayResult:
    """Replay one log through a fresh :class:`Engine`; see the module doc."""
    path = log_file(path)
    engine = Engine(config)
    dt = config.estimator.dt
    stale_ticks = math.ceil(config.estimator.stale_after_s / dt) + 1
    result = ReplayResult(report={})
    tracer = _Trace(engine) if trace else None
    out: TextIO | None = open(out_log, "w", encoding="ascii") if out_log else None  # noqa: SIM115
    channel = config.can.channel
    bar = Progress(_estimate_lines(path), enabled=None if progress else False)
    t0 = time.perf_counter()
    clock = TickClock(dt, stale_ticks)
    on_frame = engine.on_frame
    run_tick = tick_runner(
        engine, result, out, channel, on_event, None if tracer is None else tracer.sample
    )

    try:
        n_items = 0
        for item in iter_log(path, fmt):
            n_items += 1
            if type(item) is BadLine:
                if item.category == "meta":  # headers and comments of ASC, TRC, CSV
                    result.meta_lines += 1
                    continue
                result.bad_line_count += 1
                if strict:
                    raise StrictError(f"{path}:{item.lineno}: {item.reason}")
                if len(result.bad_lines) < MAX_BAD_LINES_KEPT:
                    result.bad_lines.append(item)
                continue
            t, can_id, data = item.t, item.can_id, item.data  # type: ignore[union-attr]
            for at in clock.ticks_before(t):
                run_tick(at)
            if item.extended:  # type: ignore[union-attr]
                on_frame(can_id, data, t)
            else:
                engine.decoder.counters.unknown_id += 1
            result.frames += 1
            if not n_items & 0x3FFF:
                bar.update(n_items)
        if (last := clock.last_tick()) is not None:
            run_tick(last)
    finally:
        bar.close()
        if out is not None:
            out.close()
    result.ticks = clock.k
    result.elapsed_s = time.perf_counter() - t0
    result.report = build_report(path, config, engine, result)
    if tracer is not None:
        result.trace = tracer.arrays()
    return result


def build_report(
    path: Path, config: Config, engine: Engine, result: ReplayResult
) -> dict[str, Any]:
    """The CONTRACT.md replay report, plus additions (counters, bad lines, rules)."""
    wheels: dict[str, Any] = {}
    for w in engine.estimator.wheels:
        obs = [e for e in result.events if e.wheel == w.name and e.accepted]
        rej = [e for e in result.events if e.wheel == w.name and not e.accepted]
        wheels[w.name] = {
            "estimate_bar": round(w.filter.estimate, 6) if w.filter.count else None,
            "state": w.state.label,
            "observations": [
                {
                    "t": e.t,
                    "pressure_bar": round(e.pressure_bar or 0.0, 6),
                    "estimate_bar": round(e.estimate_bar or 0.0, 6),
                    "rule": e.rule,
                }
                for e in obs
            ],
            "rejected_events": [
                {"t": e.t, "reason": e.reason, "t_start": e.t_start, "t_end": e.t_end} for e in rej
            ],
            "published_bar": round(w.filter.estimate, 6),
            "spread_bar": round(w.filter.spread, 6),
            "observation_count": w.filter.count,
        }
    dec = engine.decoder
    return {
        "apest_version": __version__,
        "log": str(path),
        "profile": config.profile,
        "config": config.source,
        "frames": result.frames,
        "ticks": result.ticks,
        "bad_lines": result.bad_line_count,
        "meta_lines": result.meta_lines,
        "bad_line_examples": [
            {"line": b.lineno, "reason": b.reason, "text": b.text} for b in result.bad_lines[:20]
        ],
        "decode": dec.counters.as_dict(),
        "never_seen_messages": sorted(m for m, n in dec.seen.items() if n == 0),
        "published_frames": result.published,
        "wheels": wheels,
    }


def summary_table(report: dict[str, Any]) -> str:
    """A per-wheel table for the terminal."""
    rows = [("wheel", "state", "estimate bar", "spread", "observations", "rejected")]
    for name, w in report["wheels"].items():
        est = "-" if w["estimate_bar"] is None else f"{w['estimate_bar']:.3f}"
        rows.append(
            (
                name,
                w["state"],
                est,
                f"{w['spread_bar']:.3f}",
                str(len(w["observations"])),
                str(len(w["rejected_events"])),
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(wd) for c, wd in zip(r, widths, strict=True)) for r in rows]
    lines.insert(1, "  ".join("-" * wd for wd in widths))
    return "\n".join(lines)


# -- command line ----------------------------------------------------------------------


def register(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a recorded CAN log and report each wheel's estimate",
        description=(
            "Replay a CAN log (candump -l and other formats) through the estimator, "
            "exactly as the live daemon would run, and print a per-wheel summary. "
            "Bad lines are counted and reported with their line numbers."
        ),
        epilog="Inspect published frames: python -m cantools decode dbc/apest.dbc < FRAMES",
    )
    p.add_argument("log", metavar="LOG", help="the log file (candump -l: '(t) can0 18FF100B#...')")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    p.add_argument("--profile", choices=["default", "thesis"], help="override estimator.profile")
    p.add_argument("--json", metavar="REPORT", help="write the JSON report (CONTRACT.md) here")
    p.add_argument(
        "--out-log", metavar="FRAMES", help="write the published frames as a candump -l log"
    )
    p.add_argument(
        "--format",
        dest="log_format",
        default="auto",
        choices=["auto", *FORMATS],
        metavar="FORMAT",
        help="log format: auto (detect from the content; default), " + ", ".join(FORMATS),
    )
    p.add_argument("--strict", action="store_true", help="stop at the first bad line (exit 1)")
    p.add_argument(
        "--no-fast",
        action="store_true",
        help="use the streaming reader instead of the bulk one (same results, slower)",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no summary table, no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from apest.cli import UsageError
    from apest.replay.bulk import fast_replay_log  # imports this module: import it here

    try:
        config = load_config(args.config, profile=args.profile)
        result = (replay_log if args.no_fast else fast_replay_log)(
            args.log,
            config,
            out_log=args.out_log,
            progress=not args.quiet,
            strict=args.strict,
            fmt=args.log_format,
        )
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    except FileNotFoundError as exc:
        raise UsageError(str(exc).replace("[Errno 2] ", "")) from None
    except IsADirectoryError as exc:
        raise UsageError(str(exc)) from None
    except (PermissionError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read {args.log}: {exc}") from None
    except StrictError as exc:
        print(f"apest replay: {exc}", file=sys.stderr)
        return 1
    report = result.report
    if args.json:
        tmp = f"{args.json}.tmp{os.getpid()}"
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=2)
            fh.write("\n")
        os.replace(tmp, args.json)
    if not args.quiet:
        print(summary_table(report))
        rate = result.frames / result.elapsed_s if result.elapsed_s > 0 else 0.0
        print(
            f"\n{result.frames} frames, {result.ticks} ticks in {result.elapsed_s:.1f} s "
            f"({rate:,.0f} frames/s); {result.published} frames published"
        )
    if result.bad_line_count:
        first = result.bad_lines[0]
        print(
            f"apest replay: {result.bad_line_count} bad lines skipped "
            f"(first: line {first.lineno}: {first.reason})",
            file=sys.stderr,
        )
    missing = report["never_seen_messages"]
    if missing:
        print(
            f"apest replay: these input messages were never seen: {', '.join(missing)}",
            file=sys.stderr,
        )
    return 0
