"""python-can SQLite logs (``can.SqliteWriter``): table ``messages`` with one row a frame.

Columns ``ts, arbitration_id, extended, remote, error, dlc, data``; rows are read
in storage order through a cursor (constant memory) from a read-only
connection. A row's number is its :attr:`BadLine.lineno`. The file names no
channel, so frames get channel ``""``.

This is apest's own reader, not :class:`can.SqliteReader` (python-can 4.6), which
cannot be wrapped row by row: it opens the file read-write, selects ``*`` (the
columns in whatever order the table has), turns an integer ``data`` cell into
that many zero bytes (``bytearray(5)``: a frame that never was; a cell of 10**9
allocates 1 GB), and ends at the first row it raises on (a text ``data`` cell),
with no public way to go on at the next row. Reading the rows is one query.

>>> import sqlite3, tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.db"
>>> db = sqlite3.connect(p)
>>> _ = db.execute("CREATE TABLE messages (ts, arbitration_id, extended, remote, error, dlc, data)")
>>> _ = db.execute("INSERT INTO messages VALUES (1.5, 291, 0, 0, 0, 1, x'07')")
>>> db.commit(); db.close()
>>> list(read(p))
[Frame(t=1.5, channel='', can_id=291, extended=False, data=b'\\x07')]
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path

from apest.io.frames import Frame
from apest.io.logformats.records import (
    ERROR_FRAME,
    REMOTE,
    BadLine,
    bad,
    classic_frame,
)

TABLE = "messages"
_QUERY = f"SELECT ts, arbitration_id, extended, remote, error, dlc, data FROM {TABLE}"


def parse_row(rowno: int, row: tuple[object, ...]) -> Frame | BadLine:
    """One ``messages`` row as a frame or a bad line."""
    ts, ident, extended, remote, error, _dlc, data = row
    text = repr(row)
    if not isinstance(ts, int | float) or isinstance(ts, bool):
        return bad(rowno, text, f"bad timestamp {ts!r}")
    if not isinstance(ident, int) or not all(isinstance(x, int) for x in (extended, remote, error)):
        return bad(rowno, text, "id and flags must be integers")
    if error:
        return bad(rowno, text, ERROR_FRAME)
    if remote:
        return bad(rowno, text, REMOTE)
    if not isinstance(data, bytes | memoryview):
        return bad(rowno, text, f"data is {type(data).__name__}, not a blob")
    payload = bytes(data)  # more than 8 bytes: CAN FD (the table has no FD flag)
    return classic_frame(
        rowno, text, float(ts), "", ident, bool(extended), payload, len(payload) > 8
    )


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad rows of a python-can SQLite file."""
    rowno = 0
    try:
        db = sqlite3.connect(path.resolve().as_uri() + "?mode=ro", uri=True)
    except sqlite3.Error as exc:
        yield bad(1, "", f"cannot open SQLite file: {exc}")
        return
    try:
        for row in db.execute(_QUERY):
            rowno += 1
            yield parse_row(rowno, row)
    except sqlite3.Error as exc:
        yield bad(rowno + 1, "", f"SQLite: {exc}")
    finally:
        db.close()
