"""python-can CSV logs, as ``can.CSVWriter`` writes them, parsed by :class:`can.CSVReader`.

Columns ``timestamp,arbitration_id,extended,remote,error,dlc,data``: the id is
hex (``0x18ff100b``), the flags are ``0``/``1``, the data is base64. python-can
parses every line (:mod:`apest.io.logformats.resilient`); apest answers the
column line itself (a ``meta`` :class:`BadLine`, wherever it is: python-can
would skip a file's first line unread, frame or not, and fail on any later
one), and checks what python-can reads leniently: flags ``0`` or ``1``, data
strict base64 that matches the ``dlc`` column. More than 8 bytes is
CAN FD (the format has no FD flag). The file names no channel, so frames get
channel ``""``.

>>> lines = [(1, "timestamp,arbitration_id,extended,remote,error,dlc,data\\n"),
...          (2, "1.5,0x123,0,0,0,2,AQI=\\n")]
>>> [getattr(x, "reason", None) or x for x in parse_lines(lines)]
['meta: CSV header', Frame(t=1.5, channel='', can_id=291, extended=False, data=b'\\x01\\x02')]
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from apest.io.frames import Frame
from apest.io.logformats.records import BadLine, bad, meta
from apest.io.logformats.resilient import Dialect, from_message, read_lines
from apest.io.logformats.textio import iter_lines

if TYPE_CHECKING:
    import can

HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"
#: the fields after the id as they must be: flags 0 or 1, any dlc, strict base64 data
_STRICT = re.compile(
    r"[01],[01],[01],[^,]*,(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)?\s*"
)


class CsvDialect(Dialect):
    """:class:`can.CSVReader`, given a column line of apest's first; no channel."""

    name = "can.CSVReader"

    def open(self, lines: TextIO) -> Iterable[can.Message]:
        import can

        return can.CSVReader(lines)

    def prelude(self) -> list[str]:
        return [HEADER + "\n"]  # the line python-can skips unread

    def pre(self, lineno: int, line: str) -> str | BadLine:
        if line[:1] in ("t", "T") and line.strip().lower() == HEADER:
            return bad(lineno, line, meta("CSV header"))
        return line

    def frame(self, lineno: int, line: str, msg: can.Message) -> Frame | BadLine:
        # python-can takes any flag but "1" as 0 and drops what is not base64 from the
        # data (b64decode without validate): a mangled line would give a wrong payload
        if _STRICT.fullmatch(line.split(",", 2)[2]) is None:  # one C call while all is well
            fields = line.split(",")
            if not all(flag in ("0", "1") for flag in fields[2:5]):
                return bad(lineno, line, "flags must be 0 or 1")
            return bad(lineno, line, f"bad base64 data {fields[6].strip()[:20]!r}")
        return from_message(lineno, line, msg, "")


def parse_lines(lines: Iterable[tuple[int, str] | BadLine]) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered CSV lines."""
    return read_lines(lines, CsvDialect())


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of a python-can CSV file."""
    return parse_lines(iter_lines(path))
