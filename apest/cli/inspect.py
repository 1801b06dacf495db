"""``apest inspect LOG --config FILE``: what a log holds for each configured input.

For bringing up a new vehicle (docs/vehicles.md): per configured role (each
wheel's speed and pressure, each vehicle input) the message and id it comes from,
the frames that carried it, its rate in Hz, the min / max of its decoded values in
apest's unit, its invalid samples (no-value codes, value-table names, out of
range), and what is missing, e.g. ``FL speed: WHL_SPD.WHL_SPD_FL (0x4B0): no
frames in 55 314``; then the traffic no input uses. Exits 1 when a configured
role never appears (set it to ``""`` if the vehicle does not send it).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from typing import Any

from apest.cli.options import add_config, add_log_format
from apest.cli.usage import UsageError

#: below this a wheel speed is too slow for the method (docs/vehicles.md)
MIN_SPEED_HZ = 20.0
#: ids of other traffic listed by name
SHOW_OTHER = 6


def register(sub: Any) -> None:
    p = sub.add_parser(
        "inspect",
        help="show what a log holds for each configured input (new vehicles)",
        description=(
            "Read a CAN log with a configuration and print, per configured input, the "
            "message and id found, frames seen, rate, min / max / unit of the decoded "
            "values, invalid samples and what is missing. Exit 1 if an input is missing."
        ),
    )
    p.add_argument("log", metavar="LOG", help="the log file (candump -l and other formats)")
    add_config(p)
    add_log_format(p)
    p.set_defaults(func=run)


@dataclass
class _Seen:
    """What the log held for one role."""

    samples: int = 0
    invalid: int = 0
    out_of_range: int = 0
    lo: float = math.inf
    hi: float = -math.inf
    t_first: float = math.inf
    t_last: float = -math.inf

    @property
    def rate_hz(self) -> float | None:
        span = self.t_last - self.t_first
        return (self.samples - 1) / span if self.samples > 1 and span > 0 else None


@dataclass
class Inspection:
    """A log read against a configuration (:func:`inspect_log`)."""

    frames: int = 0
    bad_lines: int = 0
    meta_lines: int = 0  # headers and comments of ASC, TRC, CSV
    first_bad: Any = None  # the first unreadable line (a BadLine)
    t_first: float = math.inf
    t_last: float = -math.inf
    roles: dict[str, _Seen] = field(default_factory=dict)  # by store name
    short_dlc: dict[str, int] = field(default_factory=dict)  # by message
    other: dict[tuple[int, bool], int] = field(default_factory=dict)  # (id, extended) -> frames


def inspect_log(path: Any, config: Any, fmt: str = "auto") -> tuple[Any, Inspection]:
    """Read the log in bulk and gather :class:`Inspection`; returns (decoder, inspection)."""
    import numpy as np

    from apest.engine import Engine
    from apest.io.bulkdecode import MessageIndex, decode_message
    from apest.io.codec import EFF_FLAG
    from apest.replay.bulk import chunks_of
    from apest.replay.streaming import log_file

    path = log_file(path)
    engine = Engine(config)
    decoder = engine.decoder
    lookup = MessageIndex(decoder)
    messages = lookup.messages
    names = {i: n for n, i in engine.estimator.store.index.items()}
    out = Inspection(roles={n: _Seen() for n in decoder.roles})
    source, _size = chunks_of(path, fmt)
    for chunk in source:
        out.bad_lines += sum(1 for b in chunk.bad if b.category != "meta")
        out.meta_lines += sum(1 for b in chunk.bad if b.category == "meta")
        if out.first_bad is None:
            out.first_bad = next((b for b in chunk.bad if b.category != "meta"), None)
        if not len(chunk):
            continue
        out.frames += len(chunk)
        out.t_first = min(out.t_first, float(chunk.t.min()))
        out.t_last = max(out.t_last, float(chunk.t.max()))
        msg = lookup.of(chunk.can_id, chunk.extended)
        keys = chunk.can_id | np.where(chunk.extended, EFF_FLAG, 0)
        for key, count in zip(*np.unique(keys[msg < 0], return_counts=True), strict=True):
            k = (int(key) & ~EFF_FLAG, bool(int(key) & EFF_FLAG))
            out.other[k] = out.other.get(k, 0) + int(count)
        for m, dec in enumerate(messages):
            rows = np.flatnonzero(msg == m)
            if not len(rows):
                continue
            short = chunk.dlen[rows] < dec.length
            if short.any():
                out.short_dlc[dec.name] = out.short_dlc.get(dec.name, 0) + int(short.sum())
                rows = rows[~short]
            for col, _sig, sub, values, oor in decode_message(dec, chunk.payload[rows]):
                if not len(values):
                    continue
                t = chunk.t[rows] if sub is None else chunk.t[rows][sub]
                seen = out.roles[names[col]]
                seen.samples += len(values)
                nan = np.isnan(values)
                seen.invalid += int(nan.sum())
                seen.out_of_range += int(oor.sum())
                if not nan.all():
                    seen.lo = min(seen.lo, float(np.nanmin(values)))
                    seen.hi = max(seen.hi, float(np.nanmax(values)))
                seen.t_first = min(seen.t_first, float(t.min()))
                seen.t_last = max(seen.t_last, float(t.max()))
    return decoder, out


def _num(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    return f"{x:.3f}" if abs(x) < 100 else f"{x:.1f}"


def _shown(path: Any) -> str:
    """A path as the user would type it: relative to the working directory if inside it."""
    from pathlib import Path

    p = Path(path)
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def report(decoder: Any, ins: Inspection, config: Any, log: str) -> tuple[str, list[str]]:
    """The table for the terminal, and the one-line problems (missing roles first)."""
    from apest.core.inputs import InputName
    from apest.io.codec import format_id
    from apest.text import group_digits
    from apest.text import table as text_table

    span = ins.t_last - ins.t_first if ins.frames else 0.0
    head = [f"log: {log}: {group_digits(ins.frames)} frames over {span:.1f} s"]
    if ins.bad_lines:
        head[0] += f", {group_digits(ins.bad_lines)} bad lines"
    for f in decoder.files:
        ids = {m.is_extended_frame for m in f.db.messages}
        kind = {frozenset([True]): "29-bit ids", frozenset([False]): "11-bit ids"}.get(
            frozenset(ids), "11- and 29-bit ids"
        )
        j1939 = any(r.j1939 for r in decoder.roles.values() if r.dbc == f.path)
        rules = "J1939 no-value codes" if j1939 else "its value tables and ranges"
        line = f"DBC: {_shown(f.path)} ({len(f.db.messages)} messages, {kind}; values: {rules})"
        if f.quirks:
            line += f"; quirks tolerated in {', '.join(sorted(f.quirks))}"
        head.append(line)
    rows = [("input", "signal", "id", "frames", "rate Hz", "min", "max", "unit", "invalid")]
    problems: list[str] = []
    notes: list[str] = []
    max_age = config.estimator.stale_after_s
    slow_speeds: list[float] = []
    wheels_first = sorted(
        decoder.roles.items(), key=lambda nr: InputName.parse(nr[0]).wheel is None
    )
    for name, role in wheels_first:
        s = ins.roles[name]
        unit = role.unit + (f" (from {role.dbc_unit})" if role.dbc_unit != role.unit else "")
        rate = s.rate_hz
        invalid = group_digits(s.invalid)
        if s.out_of_range:
            invalid += f" ({group_digits(s.out_of_range)} out of range)"
        rows.append(
            (
                role.label,
                role.ref,
                role.id_text,
                group_digits(s.samples),
                "-" if rate is None else f"{rate:.1f}",
                _num(s.lo),
                _num(s.hi),
                unit or "-",
                invalid,
            )
        )
        if not s.samples:
            problems.append(f"{role.label}: {role.where}: no frames in {group_digits(ins.frames)}")
            continue
        if s.invalid == s.samples:
            notes.append(f"{role.label}: {role.where}: every sample is invalid")
        if rate is not None and 1.0 / rate > max_age:
            notes.append(
                f"{role.label}: one sample every {1000.0 / rate:.0f} ms, longer than "
                f"estimator.stale_after_s = {max_age:g} s: it goes stale between frames; "
                "raise stale_after_s"
            )
        is_speed = InputName.parse(name).kind == "speed"
        if is_speed and rate is not None and rate < MIN_SPEED_HZ * 0.95:
            notes.append(
                f"{role.label}: {rate:.1f} Hz is below the {MIN_SPEED_HZ:g} Hz the method "
                "needs (docs/vehicles.md)"
            )
        elif is_speed and rate is not None and rate < 90.0:
            slow_speeds.append(rate)
    if slow_speeds and config.resample == "hold":
        notes.append(
            f'wheel speeds at {min(slow_speeds):.0f} Hz: set can.resample = "linear" to '
            "interpolate them onto the 100 Hz tick (docs/vehicles.md, Rates)"
        )
    for msg, n in sorted(ins.short_dlc.items()):
        notes.append(f"{msg}: {group_digits(n)} frames shorter than the DBC says (ignored)")
    other = sorted(ins.other.items(), key=lambda kv: (-kv[1], kv[0]))
    tail = []
    if other:
        n = sum(c for _, c in other)
        shown = ", ".join(
            f"{format_id(i, e)} {group_digits(c)}" for (i, e), c in other[:SHOW_OTHER]
        )
        more = ", ..." if len(other) > SHOW_OTHER else ""
        tail.append(
            f"other traffic: {group_digits(n)} frames of {len(other)} ids no input uses "
            f"({shown}{more})"
        )
    if not problems:
        tail.append(f"all {len(decoder.roles)} configured inputs found")
    text = "\n".join([*head, "", text_table(rows), "", *tail, *notes])
    return text, problems


def run(args: argparse.Namespace) -> int:
    from apest.config import ConfigError, load_config

    if args.log == "-":
        raise UsageError(
            "- (standard input): inspect reads a file; save the log first "
            "(candump -L can0 > bus.log), or replay it: apest replay -"
        )
    try:
        config = load_config(args.config)
        decoder, ins = inspect_log(args.log, config, args.log_format)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    except FileNotFoundError as exc:
        raise UsageError(str(exc).replace("[Errno 2] ", "")) from None
    except IsADirectoryError as exc:
        raise UsageError(str(exc)) from None
    except (PermissionError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read {args.log}: {exc}") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    from apest.cli.replay import format_read
    from apest.replay.report import nothing_read

    fmt = format_read("", args.log, args.log_format)
    empty = nothing_read(
        args.log, fmt, ins.frames, ins.bad_lines, ins.meta_lines, ins.first_bad, inspect=False
    )
    if empty is not None:
        raise UsageError(empty)
    text, problems = report(decoder, ins, config, args.log)
    print(text)
    for line in problems:
        print(f"apest inspect: {line}", file=sys.stderr)
    return 1 if problems else 0
