"""candump ``-l`` logs (``(1700000000.000000) can0 18FF100B#0102``), read with canlog.

>>> from apest.io.logformats.records import BadLine
>>> lines = [(1, "(1.000000) can0 123#01\\n"), (2, "(1.1) can0 123##1AB\\n"), (3, "x\\n")]
>>> [x.reason if isinstance(x, BadLine) else (x.data, x.fd) for x in parse_lines(lines)]
[(b'\\x01', False), (b'\\xab', True), "expected '(timestamp) interface id#data'"]
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

from apest.io.frames import Frame, LogLineError, parse_line
from apest.io.logformats.records import BadLine, bad
from apest.io.logformats.textio import iter_lines


def parse_lines(lines: Iterable[tuple[int, str] | BadLine]) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered candump ``-l`` lines."""
    for item in lines:
        if isinstance(item, BadLine):
            yield item
            continue
        lineno, line = item
        try:
            yield parse_line(line)
        except LogLineError as exc:
            yield bad(lineno, line, str(exc))


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of a candump ``-l`` file."""
    return parse_lines(iter_lines(path))
