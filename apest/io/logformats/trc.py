"""PEAK TRC logs (PCAN-View, PCAN-Explorer, python-can's TRCWriter), read by can.TRCReader.

Lines starting with ``;`` are comments, except ``;$FILEVERSION``,
``;$STARTTIME`` (days since 1899-12-30, read as UTC) and ``;$COLUMNS`` (the
column letters of version 2.x). Times are milliseconds since the start time; a
frame's time is the start time plus the offset (the offset alone without a start
time, and always in version 1.0). 4-digit ids are 11-bit, longer ones 29-bit.

python-can parses every line (:mod:`apest.io.logformats.resilient`); around it
apest keeps what it does not do:

- the header lines are apest's: it keeps their settings and tells each new
  python-can reader them (a ``;$STARTTIME`` python-can would fail on is a bad line);
- version 1.x lines (``1)``) are told apart by their shape, as before, whatever the
  header says: no direction (1.0), a direction (1.1), bus and direction (1.2) and a
  ``-`` column (1.3). python-can does not know 1.2: its lines get the ``-`` column
  and are read as 1.3;
- 2.x without ``;$COLUMNS`` gets the columns of 2.1 on lines of its shape, else of 2.0;
- 1.x ``ERROR`` data (on which python-can raises) is an error frame, and the
  lines python-can skips are named: ``Warng`` and id ``FFFFFFFF`` bus status,
  ``Error`` error frames, 2.x ``ER`` error frames and ``ST``, ``EC``, ``EV`` events.

Channels are the bus numbers, ``1`` without one.

>>> lines = [(1, ";$FILEVERSION=1.1\\n"), (2, "  1)  1841.0  Rx  0300  2  0A 0B\\n")]
>>> [(x.reason,) if isinstance(x, BadLine) else x.t for x in parse_lines(lines)]
[('meta: TRC header or comment',), 1.841]
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from apest.io.frames import Frame, parse_seconds
from apest.io.logformats.records import ERROR_FRAME, BadLine, bad, meta
from apest.io.logformats.resilient import Dialect, read_lines
from apest.io.logformats.textio import iter_lines

if TYPE_CHECKING:
    import can

_KINDS = ("Rx", "Tx", "Warng", "Error")
_DIRECTIONS = ("Rx", "Tx")
_COLUMNS_20 = ("N", "O", "T", "I", "d", "l", "D")
_COLUMNS_21 = ("N", "O", "T", "B", "I", "d", "R", "L", "D")
_KNOWN_TYPES = ("DT", "FD", "FB", "FE", "BI", "RR")
_META_TYPES = {"ST": "bus status", "EC": "error counter", "EV": "user"}
_HEADER = meta("TRC header or comment")
_WARNING = meta("TRC bus status warning")
#: where a 1.x line's data starts, by version
_DATA_AT = {"1.0": 4, "1.1": 5, "1.3": 7}

#: what a reader is told: version, start time (days) and 2.x columns
_Settings = tuple[str, float | None, tuple[str, ...]]


def _digits(text: str) -> bool:
    return text.isascii() and text.isdigit()


def _start_days(value: str) -> float | None:
    """The days of a ``;$STARTTIME`` if python-can can take them (it computes the same)."""
    try:
        days = parse_seconds(value)
        (datetime(1899, 12, 30, tzinfo=UTC) + timedelta(days=days)).timestamp()
    except (ValueError, OverflowError):
        return None
    return days


class TrcDialect(Dialect):
    """:class:`can.TRCReader`, told the header's settings and the 1.x version by line shape."""

    name = "can.TRCReader"
    loggers = ("can.io.trc",)

    def __init__(self) -> None:
        self.version = ""  # as ;$FILEVERSION says
        self.start: float | None = None
        self.columns: tuple[str, ...] = ()
        self.told: _Settings = ("1.0", None, ())  # what the running reader was told

    def open(self, lines: TextIO) -> Iterable[can.Message]:
        import can

        return can.TRCReader(lines)

    def prelude(self) -> list[str]:
        version, start, columns = self.told
        lines = [] if version == "1.0" else [f";$FILEVERSION={version}\n"]
        if start is not None:
            lines.append(f";$STARTTIME={start!r}\n")
        if columns:
            lines.append(f";$COLUMNS={','.join(columns)}\n")
        return lines

    def _header(self, lineno: int, line: str) -> BadLine:
        key, _, value = line.strip().partition("=")
        value = value.strip()
        if key == ";$FILEVERSION":
            self.version = value
        elif key == ";$STARTTIME":
            days = _start_days(value)
            if days is None:
                return bad(lineno, line, f"bad TRC start time {value!r}")
            self.start = days
        elif key == ";$COLUMNS":
            self.columns = tuple(c.strip() for c in value.split(","))
        return bad(lineno, line, _HEADER)

    def pre(self, lineno: int, line: str) -> str | BadLine:
        if line.lstrip().startswith(";"):
            return self._header(lineno, line)
        tokens = line.split()
        fed = line
        if tokens[0].endswith(")"):  # 1.x
            if len(tokens) > 2 and tokens[2] in _KINDS:
                version = "1.1"
            elif len(tokens) > 3 and _digits(tokens[2]) and tokens[3] in _KINDS:
                version = "1.3"
                if tokens[5:6] != ["-"]:  # 1.2: no '-' column
                    tokens.insert(5, "-")
                    fed = " ".join(tokens) + "\n"
            else:
                version = "1.0"
            if tokens[_DATA_AT[version] : _DATA_AT[version] + 1] == ["ERROR"]:
                return bad(lineno, line, ERROR_FRAME)
            told: _Settings = (version, None if version == "1.0" else self.start, ())
        else:  # 2.x
            version = self.version if self.version in ("2.0", "2.1") else "2.0"
            columns = self.columns
            if not columns:  # the columns of 2.1 when the line has its shape, else of 2.0
                looks_21 = len(tokens) > 6 and tokens[5] in _DIRECTIONS
                columns = _COLUMNS_21 if looks_21 else _COLUMNS_20
            told = (version, self.start, columns)
        if told != self.told:
            self.told, self.restart = told, True
        return fed

    def skipped(self, lineno: int, line: str) -> BadLine:
        tokens = line.split()
        if len(tokens) < 3:
            return bad(lineno, line, "truncated TRC line")
        if tokens[0].endswith(")"):
            if "Warng" in tokens[2:4] or "FFFFFFFF" in (t.upper() for t in tokens[2:5]):
                return bad(lineno, line, _WARNING)
            if "Error" in tokens[2:4]:
                return bad(lineno, line, ERROR_FRAME)
            return bad(lineno, line, "expected 'id dlc bytes' in a TRC 1.x line")
        columns = self.told[2]
        at = columns.index("T") if "T" in columns else len(tokens)
        kind = tokens[at] if at < len(tokens) else ""
        if kind == "ER":
            return bad(lineno, line, ERROR_FRAME)
        if kind in _META_TYPES:
            return bad(lineno, line, meta(f"TRC {_META_TYPES[kind]} event ({kind})"))
        if kind not in _KNOWN_TYPES:
            return bad(lineno, line, f"unknown TRC message type {kind!r}")
        return bad(lineno, line, "truncated TRC line")

    def channel(self, msg: can.Message) -> str:
        return str(msg.channel)


def parse_lines(lines: Iterable[tuple[int, str] | BadLine]) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered TRC lines."""
    return read_lines(lines, TrcDialect())


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of a TRC file."""
    return parse_lines(iter_lines(path))
