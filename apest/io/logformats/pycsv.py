"""python-can CSV logs, as ``can.CSVWriter`` writes them.

Columns ``timestamp,arbitration_id,extended,remote,error,dlc,data``: the id is
hex (``0x18ff100b``), the flags are ``0``/``1``, the data is base64.
The file names no channel, so frames get channel ``""``. The header line is a
``meta`` :class:`BadLine`.

>>> lines = [(1, "timestamp,arbitration_id,extended,remote,error,dlc,data\\n"),
...          (2, "1.5,0x123,0,0,0,2,AQI=\\n")]
>>> [getattr(x, "reason", None) or x for x in parse_lines(lines)]
['meta: CSV header', Frame(t=1.5, channel='', can_id=291, extended=False, data=b'\\x01\\x02')]
"""

from __future__ import annotations

import binascii
from base64 import b64decode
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
from apest.io.logformats.textio import iter_lines

HEADER = "timestamp,arbitration_id,extended,remote,error,dlc,data"


def parse_one(lineno: int, line: str) -> Frame | BadLine:
    """One CSV line as a frame or a bad line."""
    text = line.strip()
    if text.lower() == HEADER:
        return bad(lineno, line, meta("CSV header"))
    fields = text.split(",")
    if len(fields) != 7:
        return bad(lineno, line, f"{len(fields)} fields, expected 7")
    stamp, ident, extended, remote, error, dlc, payload = fields
    if not all(flag in ("0", "1") for flag in (extended, remote, error)):
        return bad(lineno, line, "flags must be 0 or 1")
    if error == "1":
        return bad(lineno, line, ERROR_FRAME)
    if remote == "1":
        return bad(lineno, line, REMOTE)
    hex_id = ident[2:] if ident[:2].lower() == "0x" else ident
    if not is_hex(hex_id):
        return bad(lineno, line, f"bad id {ident!r}")
    try:
        t = parse_seconds(stamp)
        data = b64decode(payload, validate=True)
    except (ValueError, binascii.Error) as exc:
        return bad(lineno, line, str(exc) or "bad base64 data")
    if len(data) > 8:
        return bad(lineno, line, CAN_FD)
    if not (dlc.isascii() and dlc.isdigit()) or int(dlc) != len(data):
        return bad(lineno, line, f"dlc {dlc!r} does not match {len(data)} data bytes")
    return classic_frame(lineno, line, t, "", int(hex_id, 16), extended == "1", data)


def parse_lines(lines: Iterable[tuple[int, str] | BadLine]) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered CSV lines."""
    for item in lines:
        yield item if isinstance(item, BadLine) else parse_one(item[0], item[1])


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of a python-can CSV file."""
    return parse_lines(iter_lines(path))
