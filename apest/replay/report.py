"""What a replay produced: :class:`ReplayResult` and the report it writes as JSON.

The report's keys are docs/interface.md's (per wheel: the final estimate, the
state, every accepted observation and every rejected event); the others are
additions: the run's counters, bad lines and what the decoder never saw.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from apest import __version__
from apest.config import BUILTIN_DBC, Config
from apest.core.event import EventResult
from apest.engine import Engine
from apest.io.logformats import BadLine
from apest.text import group_digits, table

#: bad lines kept in the report with their line numbers
MAX_BAD_LINES_KEPT = 100


@dataclass
class ReplayResult:
    """What a replay produced: the report (docs/interface.md) and the run's figures."""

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
    #: what was read: the format (when told from standard input's first lines), the
    #: earliest and latest frame time (None: no frame), and warnings about it
    log_format: str = ""
    span: tuple[float, float] | None = None
    notes: list[str] = field(default_factory=list)


def finish_result(
    result: ReplayResult, path: Path, config: Config, engine: Engine, ticks: int, t0: float
) -> None:
    """Close a replay's result, the same for both replays: its ticks, the seconds since
    ``t0`` (``time.perf_counter``), the report and its inputs table."""
    result.ticks = ticks
    result.elapsed_s = time.perf_counter() - t0
    result.report = build_report(path, config, engine, result)
    result.report["inputs"] = engine.decoder.role_report()
    result.notes = read_notes(result, engine)


#: warn when the frames cover less than this share of the time the log spans...
SHORT_COVER = 0.5
#: ... or an input message comes at less than this share of its cycle's rate
SLOW_RATE = 0.3
#: and only over at least this much of the log (s): a few frames say little
MIN_SPAN_S = 2.0
#: the rate of the default layout's messages (docs/interface.md, CAN layout)
LAYOUT_HZ = 100.0


def cycle_hz(engine: Engine, message: str) -> tuple[float, str] | None:
    """An input message's expected rate and where it comes from: the DBC's
    ``GenMsgCycleTime``, else the default layout's 100 Hz for its own messages; None
    for another DBC's message that gives no cycle time."""
    for f in engine.decoder.files:
        for m in f.db.messages:
            if m.name != message:
                continue
            if m.cycle_time:
                return 1000.0 / m.cycle_time, f"GenMsgCycleTime {m.cycle_time} ms"
            if f.path.resolve() == BUILTIN_DBC.resolve():
                return LAYOUT_HZ, "apest's layout"
            return None
    return None


def read_notes(result: ReplayResult, engine: Engine) -> list[str]:
    """At most one warning about what was read: the frames cover much less time than
    the log spans (long gaps), or an input message came far slower than its cycle (a log
    writer that dropped frames, a filter)."""
    if result.span is None:
        return []
    lo, hi = result.span
    span = hi - lo
    covered = min(span, result.ticks * engine.config.estimator.dt)  # the core idles in a gap
    if span >= MIN_SPAN_S and covered < SHORT_COVER * span:
        return [
            f"the frames cover {covered:.1f} s of the {span:.1f} s from the log's first frame "
            "to its last; the rest is gaps (a logger paused, or frames lost)"
        ]
    if covered < MIN_SPAN_S:
        return []
    worst: tuple[float, str] | None = None
    for name, n in engine.decoder.seen.items():
        expected = cycle_hz(engine, name)
        if not n or expected is None:
            continue
        hz, source = expected
        rate = n / covered
        if rate < SLOW_RATE * hz and (worst is None or rate / hz < worst[0]):
            worst = (
                rate / hz,
                f"{name} came at {rate:.1f} Hz, far below the {hz:g} Hz of its cycle "
                f"({source}): frames are missing (a log writer that fell behind, a filter?)",
            )
    return [] if worst is None else [worst[1]]


def build_report(
    path: Path, config: Config, engine: Engine, result: ReplayResult
) -> dict[str, Any]:
    """The replay report of docs/interface.md: the wheels, counters, bad lines, rules."""
    wheels: dict[str, Any] = {}
    for w in engine.wheels:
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
                {"t": e.t, "reason": e.reason, "t_start": e.t_start, "t_end": e.t_end}
                | ({"error": e.detail} if e.detail else {})  # fit_error: the exception
                for e in rej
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
    """A per-wheel table for the terminal (``apest replay``, ``apest report``).

    >>> w = {"estimate_bar": 0.4123, "state": "valid", "spread_bar": 0.008,
    ...      "observations": [{}] * 17, "rejected_events": [{}] * 3}
    >>> print(summary_table({"wheels": {"FL": w}}))
    wheel  state  estimate bar  spread  observations  rejected
    -----  -----  ------------  ------  ------------  --------
    FL     valid  0.412         0.008   17            3
    """
    rows = [("wheel", "state", "estimate bar", "spread", "observations", "rejected")]
    for name, w in report["wheels"].items():
        est = w.get("estimate_bar")
        spread = w.get("spread_bar")
        rows.append(
            (
                name,
                str(w.get("state", "-")),
                "-" if est is None else f"{est:.3f}",
                "-" if spread is None else f"{spread:.3f}",
                str(len(w.get("observations", []))),
                str(len(w.get("rejected_events", []))),
            )
        )
    return table(rows)


def nothing_read(
    log: str,
    fmt: str,
    frames: int,
    bad_lines: int,
    meta_lines: int,
    first: BadLine | None,
    *,
    inspect: bool = True,
) -> str | None:
    """One line if the log gave no CAN frame at all: how many lines it had, that they
    were unreadable as ``fmt`` (the format they were read in), the first one, and what
    to try (``inspect``: also ``apest inspect``); None if there were frames.

    >>> print(nothing_read("a.log", "asc", 0, 3, 0, BadLine(1, "x", "garbage")))
    ... # doctest: +ELLIPSIS
    a.log: no CAN frame in 3 lines read as asc: all 3 unreadable (line 1: garbage); try ...
    """
    if frames:
        return None
    stdin = log == "-"
    shown = "standard input" if stdin else log
    if not bad_lines:
        if meta_lines:
            return (
                f"{shown}: no CAN frame: {_lines(meta_lines)} of headers or comments of a "
                f"{fmt} log and nothing else"
            )
        return f"{shown}: empty: no lines, no CAN frames"
    where = f" (line {first.lineno}: {first.reason})" if first is not None else ""
    also = f", or apest inspect {log}" if inspect and not stdin else ""
    return (
        f"{shown}: no CAN frame in {_lines(bad_lines + meta_lines)} read as {fmt}: "
        f"{'' if bad_lines == 1 else f'all {group_digits(bad_lines)} '}unreadable"
        f"{where}; try --format FORMAT{also}"
    )


def _lines(n: int) -> str:
    return f"{group_digits(n)} line{'' if n == 1 else 's'}"


def no_speed_frames(report: Mapping[str, Any]) -> str | None:
    """One line if a replay saw no wheel-speed frame at all (the log and the config do not
    match), naming the first wheel's speed as ``apest inspect`` does; else None."""
    speeds = [(k, v) for k, v in report.get("inputs", {}).items() if k.endswith(" speed")]
    if not speeds or any(v["frames"] for _, v in speeds):
        return None
    (label, first), rest = speeds[0], speeds[1:]
    line = (
        f"{label}: {first['signal']} ({first['id']}): no frames in {group_digits(report['frames'])}"
    )
    if rest:
        line += f" (nor any {', '.join(k.split()[0] for k, _ in rest)} speed)"
    return line + "; apest inspect LOG --config FILE shows what the log holds"
