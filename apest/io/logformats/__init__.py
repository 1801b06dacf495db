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

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NamedTuple

from apest.io.frames import Frame
from apest.io.logformats import asc, blf, candump, pycsv, screen, sqlitelog, trc
from apest.io.logformats.detect import detect_format
from apest.io.logformats.records import BadLine

__all__ = ["FORMATS", "BadLine", "LogFormat", "detect_format", "iter_log"]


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
