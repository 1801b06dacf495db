"""PEAK TRC logs (PCAN-View, PCAN-Explorer, python-can's TRCWriter), versions 1.0 to 2.1.

Lines starting with ``;`` are comments, except ``;$FILEVERSION``,
``;$STARTTIME`` (days since 1899-12-30, read as UTC like python-can does) and
``;$COLUMNS`` (the column letters of version 2.x). Version 1.x lines number
their messages ``1)`` and have fixed columns; their shape tells 1.0 (no
direction), 1.1 (direction) and 1.2/1.3 (bus, direction, optional ``-``)
apart. Times are milliseconds since the start time; a frame's time is the start
time plus the offset (plain offset when there is no start time). 4-digit ids
are 11-bit, longer ones 29-bit.

>>> lines = [(1, ";$FILEVERSION=1.1\\n"), (2, "  1)  1841.0  Rx  0300  2  0A 0B\\n")]
>>> [(x.reason,) if isinstance(x, BadLine) else x.t for x in parse_lines(lines)]
[('meta: TRC header or comment',), 1.841]
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from pathlib import Path

from apest.io.frames import Frame, is_hex, parse_seconds
from apest.io.logformats.records import (
    CAN_FD,
    ERROR_FRAME,
    REMOTE,
    BadLine,
    bad,
    classic_frame,
    meta,
)
from apest.io.logformats.textio import iter_lines, parse_numbered

_DIRECTIONS = ("Rx", "Tx")
_COLUMNS_20 = ("N", "O", "T", "I", "d", "l", "D")
_COLUMNS_21 = ("N", "O", "T", "B", "I", "d", "R", "L", "D")
_FD_TYPES = ("FD", "FB", "FE", "BI")
_META_TYPES = {"ST": "bus status", "EC": "error counter", "EV": "user"}
#: OLE automation date of 1970-01-01
_UNIX_DAY = 25569.0


class _State:
    """The header's start time (Unix seconds) and 2.x columns."""

    def __init__(self) -> None:
        self.start = 0.0
        self.columns: tuple[str, ...] = ()


def _digits(text: str) -> bool:
    return text.isascii() and text.isdigit()


def _header(lineno: int, line: str, state: _State) -> BadLine:
    key, _, value = line.strip().partition("=")
    value = value.strip()
    if key == ";$STARTTIME":
        try:
            days = parse_seconds(value)
        except ValueError:
            return bad(lineno, line, f"bad TRC start time {value!r}")
        start = (days - _UNIX_DAY) * 86400.0
        state.start = start if math.isfinite(start) else 0.0
    elif key == ";$COLUMNS":
        state.columns = tuple(c.strip() for c in value.split(","))
    return bad(lineno, line, meta("TRC header or comment"))


def _frame(
    lineno: int,
    line: str,
    t_ms: str,
    channel: str,
    ident: str,
    count: int,
    raw: list[str],
    state: _State,
) -> Frame | BadLine:
    try:
        t = state.start + parse_seconds(t_ms) / 1000.0
    except ValueError as exc:
        return bad(lineno, line, str(exc))
    if not is_hex(ident):
        return bad(lineno, line, f"bad id {ident!r}")
    raw = raw[:count]
    if len(raw) < count or not all(len(b) == 2 for b in raw):
        return bad(lineno, line, f"expected {count} data bytes as two hex digits each")
    try:
        data = bytes.fromhex("".join(raw))
    except ValueError:
        return bad(lineno, line, f"bad hex data {' '.join(raw)!r}")
    return classic_frame(lineno, line, t, channel, int(ident, 16), len(ident) > 4, data)


def _v1(lineno: int, line: str, tokens: list[str], state: _State) -> Frame | BadLine:
    # 1.0: N) time id dlc data | 1.1: N) time dir id dlc data
    # 1.2/1.3: N) time bus dir id [-] dlc data
    channel = "1"
    rest = tokens[2:]
    direction = ""
    if rest and rest[0] in (*_DIRECTIONS, "Warng", "Error"):
        direction, rest = rest[0], rest[1:]
    elif len(rest) > 1 and _digits(rest[0]) and rest[1] in (*_DIRECTIONS, "Warng", "Error"):
        channel, direction, rest = rest[0], rest[1], rest[2:]
        if len(rest) > 1 and rest[1] == "-":
            rest = rest[:1] + rest[2:]
    if direction == "Warng":
        return bad(lineno, line, meta("TRC bus status warning"))
    if direction == "Error":
        return bad(lineno, line, ERROR_FRAME)
    if len(rest) < 2 or not _digits(rest[1]):
        return bad(lineno, line, "expected 'id dlc bytes' in a TRC 1.x line")
    ident, dlc, raw = rest[0], int(rest[1]), rest[2:]
    if ident.upper() == "FFFFFFFF":
        return bad(lineno, line, meta("TRC bus status warning"))
    if raw[:1] == ["RTR"]:
        return bad(lineno, line, REMOTE)
    if raw[:1] == ["ERROR"]:
        return bad(lineno, line, ERROR_FRAME)
    return _frame(lineno, line, tokens[1], channel, ident, min(dlc, 8), raw, state)


def _v2(lineno: int, line: str, tokens: list[str], state: _State) -> Frame | BadLine:
    columns = state.columns
    if not columns:
        looks_21 = len(tokens) > 6 and tokens[5] in _DIRECTIONS
        columns = _COLUMNS_21 if looks_21 else _COLUMNS_20
    at = {c: i for i, c in enumerate(columns)}
    if "T" not in at or "O" not in at or "I" not in at or "D" not in at:
        return bad(lineno, line, "TRC $COLUMNS lack one of O, T, I, D")
    if len(tokens) <= at["T"]:
        return bad(lineno, line, "truncated TRC line")
    kind = tokens[at["T"]]
    if kind in _FD_TYPES:
        return bad(lineno, line, CAN_FD)
    if kind == "RR":
        return bad(lineno, line, REMOTE)
    if kind == "ER":
        return bad(lineno, line, ERROR_FRAME)
    if kind in _META_TYPES:
        return bad(lineno, line, meta(f"TRC {_META_TYPES[kind]} event ({kind})"))
    if kind != "DT":
        return bad(lineno, line, f"unknown TRC message type {kind!r}")
    if len(tokens) < at["D"] or len(tokens) <= max(at["O"], at["I"]):
        return bad(lineno, line, "truncated TRC line")
    length_col = "L" if "L" in at else "l"
    if length_col not in at or len(tokens) <= at[length_col]:
        return bad(lineno, line, "TRC line without a length column")
    length = tokens[at[length_col]]
    if not _digits(length):
        return bad(lineno, line, f"bad TRC length {length!r}")
    channel = tokens[at["B"]] if "B" in at and len(tokens) > at["B"] else "1"
    raw = tokens[at["D"] :]
    return _frame(
        lineno, line, tokens[at["O"]], channel, tokens[at["I"]], min(int(length), 8), raw, state
    )


def parse_one(lineno: int, line: str, state: _State) -> Frame | BadLine:
    """One TRC line; ``state`` carries the header's start time and columns."""
    if line.lstrip().startswith(";"):
        return _header(lineno, line, state)
    tokens = line.split()
    if len(tokens) < 3:
        return bad(lineno, line, "truncated TRC line")
    if tokens[0].endswith(")"):
        return _v1(lineno, line, tokens, state)
    return _v2(lineno, line, tokens, state)


def parse_lines(lines: Iterable[tuple[int, str] | BadLine]) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered TRC lines."""
    return parse_numbered(lines, parse_one, _State())


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of a TRC file."""
    return parse_lines(iter_lines(path))
