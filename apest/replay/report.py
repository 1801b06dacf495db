"""What a replay produced: :class:`ReplayResult` and the report it writes as JSON.

The report's keys are docs/interface.md's (per wheel: the final estimate, the
state, every accepted observation and every rejected event); the others are
additions: the run's counters, bad lines and what the decoder never saw.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from apest import __version__
from apest.config import Config
from apest.core.event import EventResult
from apest.engine import Engine
from apest.io.logformats import BadLine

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


def finish_result(
    result: ReplayResult, path: Path, config: Config, engine: Engine, ticks: int, t0: float
) -> None:
    """Close a replay's result, the same for both replays: its ticks, the seconds since
    ``t0`` (``time.perf_counter``), the report and its inputs table."""
    result.ticks = ticks
    result.elapsed_s = time.perf_counter() - t0
    result.report = build_report(path, config, engine, result)
    result.report["inputs"] = engine.decoder.role_report()


def build_report(
    path: Path, config: Config, engine: Engine, result: ReplayResult
) -> dict[str, Any]:
    """The replay report of docs/interface.md: the wheels, counters, bad lines, rules."""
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
