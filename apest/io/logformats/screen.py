"""candump's screen format with a timestamp (``candump -ta/-tz/-td/-tA``).

One frame a line: ``(timestamp)  can0  18FCF200   [8]  E1 FF FF FF FF FF FF FF``.
The timestamp is absolute seconds (``-ta``), seconds since the first frame
(``-tz``), seconds since the previous frame (``-td``, accumulated here into a
running time that starts at 0) or the local date and time (``-tA``,
``(2026-12-12 06:17:47.123456)``, read in this machine's time zone as candump
wrote it). ``candump -x`` adds ``RX - -`` after the interface; ``-a`` adds the
bytes as ASCII at the end; both are understood. CAN FD frames show their length
with two digits (``[08]``, ``[12]``: read as ``fd=True``), remote frames say
``remote request``, error frames carry the 0x20000000 flag in the id.

>>> lines = [(1, " (000.000000)  can0  123   [1]  05\\n"), (2, " (000.250000)  can0  123   [0]\\n")]
>>> [(f.t, f.data) for f in parse_lines(lines, delta=True)]
[(0.0, b'\\x05'), (0.25, b'')]
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from datetime import datetime
from pathlib import Path

from apest.io.frames import Frame, is_hex
from apest.io.logformats.records import (
    ERROR_FRAME,
    REMOTE,
    BadLine,
    bad,
    classic_frame,
)
from apest.io.logformats.textio import iter_lines, parse_numbered

_DIGITS = "0123456789"


class _Clock:
    """Turns the timestamp text of each line into seconds; keeps the running sum for ``-td``."""

    def __init__(self, delta: bool) -> None:
        self.delta = delta
        self.micros = 0  # running time for -td, in whole microseconds (no float drift)
        self._hours: dict[str, float] = {}  # "YYYY-MM-DD HH" -> epoch of that local hour

    def seconds(self, stamp: str) -> float:
        """Seconds for one ``(...)`` content; ValueError if it is not a candump timestamp."""
        if " " in stamp:
            return self._date(stamp)
        whole, dot, frac = stamp.partition(".")
        if not (dot and _plain(whole) and _plain(frac) and len(frac) <= 9):
            raise ValueError(f"bad timestamp ({stamp})")
        micros = int(whole) * 1_000_000 + int(frac.ljust(6, "0")[:6])
        if self.delta:
            self.micros += micros
            micros = self.micros
        return micros / 1e6

    def _date(self, stamp: str) -> float:
        # "2026-12-12 06:17:47.123456"
        day, _, clock = stamp.partition(" ")
        hh, mm, rest = [*clock.split(":"), "", ""][:3]
        ss, _, frac = rest.partition(".")
        fields = day.split("-")
        if not (
            len(fields) == 3
            and all(_plain(x) for x in fields)
            and all(_plain(x) and len(x) == 2 for x in (hh, mm, ss))
            and (frac == "" or _plain(frac))
        ):
            raise ValueError(f"bad date timestamp ({stamp})")
        key = f"{day} {hh}"
        base = self._hours.get(key)
        if base is None:
            base = datetime(int(fields[0]), int(fields[1]), int(fields[2]), int(hh)).timestamp()
            if len(self._hours) > 1000:
                self._hours.clear()
            self._hours[key] = base
        return base + int(mm) * 60 + int(ss) + (int(frac) / 10 ** len(frac) if frac else 0.0)


def _plain(text: str) -> bool:
    return bool(text) and text.isascii() and not text.strip(_DIGITS)


def parse_one(lineno: int, line: str, clock: _Clock) -> Frame | BadLine:
    """One screen line as a frame or a bad line (``clock`` advances even for non-data frames)."""
    body = line.lstrip()
    if not body.startswith("("):
        return bad(lineno, line, "no timestamp (record with candump -ta, -tz, -td or -tA)")
    close = body.find(")")
    if close < 0:
        return bad(lineno, line, "timestamp has no closing ')'")
    try:
        t = clock.seconds(body[1:close])
    except (ValueError, OverflowError) as exc:
        return bad(lineno, line, str(exc))
    tokens = body[close + 1 :].split()
    if len(tokens) >= 3 and tokens[1] in ("RX", "TX"):  # candump -x: RX/TX, BRS, ESI flags
        tokens = tokens[:1] + tokens[4:]
    if len(tokens) < 3:
        return bad(lineno, line, "expected 'interface id [length] bytes' after the timestamp")
    channel, ident, length = tokens[0], tokens[1], tokens[2]
    if not (is_hex(ident) and len(ident) in (3, 8)):
        return bad(lineno, line, f"bad id {ident!r}: need 3 or 8 hex digits")
    can_id = int(ident, 16)
    extended = len(ident) == 8
    if extended and can_id & 0x20000000:
        return bad(lineno, line, ERROR_FRAME)
    if not (len(length) >= 3 and length[0] == "[" and length[-1] == "]" and _plain(length[1:-1])):
        return bad(lineno, line, f"bad length {length!r}: expected '[n]'")
    fd = len(length) > 3  # candump writes a CAN FD frame's length with two digits
    count = int(length[1:-1])
    data_tokens = tokens[3 : 3 + count]
    if tokens[3:4] == ["remote"]:
        return bad(lineno, line, REMOTE)
    if len(data_tokens) < count or not all(len(b) == 2 for b in data_tokens):
        return bad(lineno, line, f"expected {count} data bytes as two hex digits each")
    try:
        data = bytes.fromhex("".join(data_tokens))
    except ValueError:
        return bad(lineno, line, f"bad hex data {' '.join(data_tokens)!r}")
    return classic_frame(lineno, line, t, channel, can_id, extended, data, fd)


def parse_lines(
    lines: Iterable[tuple[int, str] | BadLine], *, delta: bool = False
) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered screen lines; ``delta`` for ``candump -td``."""
    return parse_numbered(lines, parse_one, _Clock(delta))


def read(path: Path) -> Iterator[Frame | BadLine]:
    """A screen log with absolute, zero-based or date timestamps (``-ta``, ``-tz``, ``-tA``)."""
    return parse_lines(iter_lines(path))


def read_delta(path: Path) -> Iterator[Frame | BadLine]:
    """A screen log with delta timestamps (``-td``), accumulated from 0."""
    return parse_lines(iter_lines(path), delta=True)
