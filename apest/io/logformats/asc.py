"""Vector ASC logs (CANoe, CANalyzer, python-can's ASCWriter), parsed by :class:`can.ASCReader`.

A classic frame is ``<time> <channel> <id>[x] Rx|Tx d <dlc> <bytes...> [extras]``
(``x`` marks a 29-bit id); ``base hex|dec`` in the header sets the base of ids
and bytes. python-can parses every line (:mod:`apest.io.logformats.resilient`);
around it apest keeps what it does not do:

- ``timestamps relative`` (seconds since the previous event): python-can keeps
  every time as written, apest sums them; absolute times are seconds since the
  start of the measurement and are kept as written, like python-can does;
- a ``CANFD`` event whose flags lack the EDL bit (0x1000) is a classic frame
  logged on an FD-capable channel, not CAN FD;
- a classic frame's kind must be ``d`` (python-can reads any word there, and
  the fields of a mangled line then shift into a wrong DLC and payload);
- its header scan reads the file's first line that is not a header line and
  drops it (a header without ``internal events logged``): apest gives each new
  reader one such line of its own first;
- the lines it skips are named: header, comments, ``Start of measurement``,
  statistics and J1939 transport events are ``meta`` lines.

Channels are Vector's 1-based numbers, as written. ``r`` frames are remote frames
and ``ErrorFrame`` events error frames (``unsupported``).

>>> lines = [(1, "base hex  timestamps absolute\\n"), (2, "0.5 1 18FF100Bx Rx d 2 0A 0B\\n")]
>>> [getattr(x, "reason", None) or x for x in parse_lines(lines)]
['meta: ASC header', Frame(t=0.5, channel='1', can_id=419368971, extended=True, data=b'\\n\\x0b')]
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from apest.io.frames import Frame, is_hex, parse_seconds
from apest.io.logformats.records import BadLine, bad, meta
from apest.io.logformats.resilient import Dialect, channel_number, from_message, read_lines
from apest.io.logformats.textio import iter_lines

if TYPE_CHECKING:
    import can

_HEADER_WORDS = ("date", "base", "internal", "no", "begin", "end", "//", "version")
_EDL = 0x1000
_HEADER = meta("ASC header")


def _digits(text: str) -> bool:
    return text.isascii() and text.isdigit()


def _seconds(text: str) -> float | None:
    try:
        return parse_seconds(text)
    except ValueError:
        return None


def _classic_canfd(line: str) -> bool:
    """True if a ``CANFD`` event's flags lack the EDL bit: a classic frame on an FD channel."""
    # time CANFD channel dir id [name] brs esi dlc length bytes... duration bit-count flags ...
    tokens = line.split()
    rest = tokens[5:] if len(tokens) > 5 and _digits(tokens[5]) else tokens[6:]
    if len(rest) < 4 or not _digits(rest[3]):
        return False
    flags_at = 4 + int(rest[3]) + 2
    return len(rest) > flags_at and is_hex(rest[flags_at]) and not int(rest[flags_at], 16) & _EDL


class AscDialect(Dialect):
    """:class:`can.ASCReader`, told the base; relative times summed; classic CANFD events."""

    name = "can.ASCReader"
    loggers = ("can.io.asc",)

    def __init__(self) -> None:
        self.base = "hex"
        self.relative = False
        self.clock = 0.0

    def open(self, lines: TextIO) -> Iterable[can.Message]:
        import can

        # relative_timestamp=True: python-can adds no date from the header to the times
        return can.ASCReader(lines, base=self.base, relative_timestamp=True)

    def prelude(self) -> list[str]:
        # python-can's header scan ends at (and drops) the first line it does not know
        return ["internal events logged\n"]

    def pre(self, lineno: int, line: str) -> str | BadLine:
        if self.relative:  # every event's time counts, frame or not
            self.clock += _seconds(line.split(None, 1)[0]) or 0.0
        if line.lstrip()[:1] in ("b", "B"):
            words = line.lower().split()
            if words[0] == "base" and len(words) >= 2:
                base = "dec" if words[1] == "dec" else "hex"
                self.restart = base != self.base
                self.base = base
                if "relative" in words[2:]:
                    self.relative = True
                elif "absolute" in words[2:]:
                    self.relative = False
                return bad(lineno, line, _HEADER)
            if words[0] == "begin":
                self.clock = 0.0
        return line

    def skipped(self, lineno: int, line: str) -> BadLine:
        tokens = line.split()
        if _seconds(tokens[0]) is None:
            first = tokens[0].lower()
            if first in _HEADER_WORDS or first.startswith("//"):
                return bad(lineno, line, _HEADER)
            return bad(lineno, line, "not an ASC event: no timestamp")
        if len(tokens) == 1:
            return bad(lineno, line, "timestamp and nothing else")
        if not _digits(tokens[1]) and tokens[1] != "CANFD":
            return bad(lineno, line, meta(f"ASC event {tokens[1][:20]!r}"))
        if tokens[1] != "CANFD" and (len(tokens) < 4 or tokens[3].lower() not in ("rx", "tx")):
            return bad(lineno, line, meta("ASC event that is not a CAN frame"))
        return bad(lineno, line, f"{self.name} could not read this frame")

    def frame(self, lineno: int, line: str, msg: can.Message) -> Frame | BadLine:
        if self.relative:
            msg.timestamp = self.clock
        if msg.is_fd:
            if not msg.is_error_frame and _classic_canfd(line):
                msg.is_fd = False
                msg.is_remote_frame = msg.is_remote_frame and msg.dlc != 0  # DLC 0: empty frame
        elif not (msg.is_error_frame or msg.is_remote_frame):
            # python-can reads whatever stands where the 'd' should: a mangled line's fields
            # would shift into a wrong DLC and payload
            kind = line.split(None, 5)[4:5]
            if not kind or kind[0] not in ("d", "D"):
                return bad(lineno, line, f"unknown ASC frame kind {''.join(kind)!r}")
        return from_message(lineno, line, msg, channel_number(msg.channel))


def parse_lines(lines: Iterable[tuple[int, str] | BadLine]) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered ASC lines."""
    return read_lines(lines, AscDialect())


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of an ASC file."""
    return parse_lines(iter_lines(path))
