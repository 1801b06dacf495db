"""CAN log readers: every format yields :class:`apest.io.frames.Frame` or :class:`BadLine`.

:func:`iter_log` streams a log of any format in :data:`FORMATS` (plain, gzip,
bzip2 or xz), telling the format from the content unless ``fmt`` names it. Every
non-empty line (binary formats: every CAN record) comes out as exactly one
``Frame`` or one ``BadLine``; nothing in a file's content makes it raise.
See docs/log-formats.md.

>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.log"
>>> _ = p.write_text("(1.000000) can0 123#0102\\ngarbage\\n")
>>> detect_format(p), [type(x).__name__ for x in iter_log(p)]
('candump', ['Frame', 'BadLine'])
"""

from __future__ import annotations

import io
import itertools
import sys
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO, NamedTuple

from apest.io.frames import Frame
from apest.io.logformats import asc, blf, candump, pycsv, screen, sqlitelog, trc
from apest.io.logformats.detect import detect_format, sniff_text
from apest.io.logformats.records import BadLine
from apest.io.logformats.textio import numbered_lines, open_stream

__all__ = [
    "FORMATS",
    "STDIN_FORMATS",
    "BadLine",
    "LogFormat",
    "detect_format",
    "iter_log",
    "read_stdin",
]


class LogFormat(NamedTuple):
    """One readable format: its name (for ``fmt=``), a one-line description, its reader."""

    name: str
    description: str
    read: Callable[[Path], Iterator[Frame | BadLine]]


#: the readable formats by name, in the order ``--help`` should list them
FORMATS: dict[str, LogFormat] = {
    f.name: f
    for f in (
        LogFormat(
            "candump", "candump -l / -L log: (1700000000.000000) can0 123#0102", candump.read
        ),
        LogFormat(
            "candump-screen",
            "candump screen output with -ta, -tz or -tA timestamps",
            screen.read,
        ),
        LogFormat(
            "candump-screen-delta",
            "candump screen output with -td timestamps (summed from 0)",
            screen.read_delta,
        ),
        LogFormat("asc", "Vector ASC of CANoe, CANalyzer, python-can (via python-can)", asc.read),
        LogFormat("blf", "Vector BLF binary logging format (via python-can)", blf.read),
        LogFormat("trc", "PEAK TRC, versions 1.0 to 2.1 (via python-can)", trc.read),
        LogFormat("csv", "python-can CSV of can.CSVWriter (via python-can)", pycsv.read),
        LogFormat("sqlite", "python-can SQLite database (can.SqliteWriter)", sqlitelog.read),
    )
}


def iter_log(path: Path, fmt: str = "auto") -> Iterator[Frame | BadLine]:
    """Yield the frames of a log in file order; unreadable lines come as :class:`BadLine`.

    ``fmt`` is ``"auto"`` (detect from the content) or a key of :data:`FORMATS`.
    An unknown ``fmt`` raises ValueError and a missing file OSError, both at once,
    before the first item; the content itself never raises.
    """
    if fmt != "auto" and fmt not in FORMATS:
        raise ValueError(f"unknown log format {fmt!r}; choose auto, {', '.join(FORMATS)}")
    path = Path(path)
    name = detect_format(path) if fmt == "auto" else fmt
    if fmt != "auto":
        with open(path, "rb"):  # fail now, not at the first next(), on a missing file
            pass
    return FORMATS[name].read(path)


#: what standard input takes: candump's line formats, as a pipe brings them
#: (``candump -L can0 | apest replay -``); the others need a file
STDIN_FORMATS: dict[str, Callable[[Iterable[tuple[int, str] | BadLine]], Iterator[Frame | BadLine]]]
STDIN_FORMATS = {
    "candump": candump.parse_lines,
    "candump-screen": screen.parse_lines,
    "candump-screen-delta": lambda lines: screen.parse_lines(lines, delta=True),
}
#: lines read before standard input's format is told (``auto``)
_SNIFF_LINES = 10


def read_stdin(
    fmt: str = "auto", stream: BinaryIO | None = None
) -> tuple[str, Iterator[Frame | BadLine]]:
    """A log piped in: the format it is read in, and its frames and bad lines.

    ``stream`` defaults to standard input's bytes (gzip, bzip2 and xz are
    decompressed). With ``fmt="auto"`` the first lines tell the format
    (:func:`~apest.io.logformats.detect.sniff_text`), waiting for them; a format
    that needs a file raises ValueError at once. Ctrl-C (KeyboardInterrupt) while
    waiting for a line ends the input, so a live pipe can be stopped and still replayed.

    >>> import io
    >>> name, items = read_stdin(stream=io.BytesIO(b"(1.000000) can0 123#01\\nx\\n"))
    >>> name, [type(x).__name__ for x in items]
    ('candump', ['Frame', 'BadLine'])
    """
    if fmt != "auto" and fmt not in STDIN_FORMATS:
        if fmt not in FORMATS:
            raise ValueError(f"unknown log format {fmt!r}; choose auto, {', '.join(FORMATS)}")
        raise ValueError(
            f"standard input takes {', '.join(STDIN_FORMATS)}; to read {fmt}, "
            "save the log to a file and name the file"
        )
    raw = sys.stdin.buffer if stream is None else stream
    text = io.TextIOWrapper(open_stream(raw), encoding="utf-8", errors="replace")

    def readline(limit: int) -> str:
        try:
            return text.readline(limit)
        except KeyboardInterrupt:  # Ctrl-C on a live pipe: the end of the input
            return ""

    lines = numbered_lines(readline)
    if fmt == "auto":
        head = list(itertools.islice(lines, _SNIFF_LINES))
        sniffed = sniff_text("".join(x[1] for x in head if isinstance(x, tuple)))
        fmt = sniffed if sniffed in STDIN_FORMATS else "candump"  # whose reader names every line
        lines = itertools.chain(head, lines)
    return fmt, STDIN_FORMATS[fmt](lines)
