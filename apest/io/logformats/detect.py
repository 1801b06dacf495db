"""Tell a log's format from its content (first 64 KiB after decompression), not its name.

Binary formats have magic bytes (BLF ``LOGG``, SQLite ``SQLite format 3``).
Text formats are scored line by line over the first lines: a header that only
one format writes (ASC ``base hex``, TRC ``;$FILEVERSION``, the CSV column
line) decides at once, else the format whose line shape matches most lines
wins. candump's screen format with ``-td`` (delta) and ``-tz`` (zero-based)
look alike; delta is chosen when the times ever go backwards, or mostly
repeat one value, in the first lines. With nothing recognisable the answer is
``"candump"``, apest's own format, whose reader then reports every line.

>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.txt"
>>> _ = p.write_text(" (000.000000)  can0  123   [1]  01\\n (000.001000)  can0  123   [1]  01\\n")
>>> detect_format(p), sniff_text("base hex  timestamps absolute\\n")
('candump-screen', 'asc')
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path

from apest.io.logformats.textio import head_bytes

HEAD_SIZE = 65536
_MAX_LINES = 500
_DECISIVE = 1_000_000

_SHAPES: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("candump", re.compile(r"\s*\(\d+\.\d+\)\s+\S+\s+[0-9A-Fa-f]{3,8}#")),
    (
        "candump-screen",
        re.compile(
            r"\s*(?:\((?:\d+\.\d+|\d{4}-\d\d-\d\d \d\d:\d\d:\d\d(?:\.\d+)?)\)\s+)?"
            r"\S+\s+(?:[RT]X\s+\S+\s+\S+\s+)?[0-9A-Fa-f]{3,8}\s+\[\d+\]"
        ),
    ),
    (
        "asc",
        re.compile(r"\s*\d+\.\d+\s+(?:\d+\s+\S+\s+[RT]x\s|\d+\s+ErrorFrame|CANFD\s)", re.I),
    ),
    (
        "trc",
        re.compile(r"\s*(?:\d+\)\s+\d+(?:\.\d+)?\s|\d+\s+\d+\.\d+\s+(?:DT|FD|FB|FE|BI|RR|ER)\s)"),
    ),
    ("csv", re.compile(r"\d+(?:\.\d+)?,(?:0x)?[0-9a-fA-F]+,[01],[01],[01],\d+,[A-Za-z0-9+/=]*$")),
)
_HEADERS: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("asc", re.compile(r"\s*(?:base\s+(?:hex|dec)\b|begin\s+triggerblock\b)", re.I)),
    ("trc", re.compile(r";\$(?:FILEVERSION|STARTTIME|COLUMNS)=")),
    ("csv", re.compile(r"timestamp,arbitration_id,extended,remote,error,dlc,data\s*$")),
)
_SCREEN_STAMP = re.compile(r"\s*\((\d+\.\d+)\)")


def _looks_delta(stamps: list[float]) -> bool:
    """``-td`` rather than ``-tz``: times go backwards, or mostly repeat a non-zero value."""
    pairs = list(itertools.pairwise(stamps))
    if any(b < a for a, b in pairs):
        return True
    repeats = sum(1 for a, b in pairs if a == b and a > 0)
    return len(pairs) >= 3 and repeats * 2 > len(pairs)


def sniff_text(text: str) -> str:
    """The most likely text format of the leading ``text`` of a log."""
    scores = dict.fromkeys((name for name, _ in _SHAPES), 0)
    stamps: list[float] = []
    lines = [line for line in text.splitlines() if line.strip()][:_MAX_LINES]
    for line in lines:
        for name, pattern in _HEADERS:
            if pattern.match(line):
                scores[name] += _DECISIVE
        for name, pattern in _SHAPES:
            if pattern.match(line):
                scores[name] += 1
        stamp = _SCREEN_STAMP.match(line)
        if stamp and "#" not in line:
            stamps.append(float(stamp.group(1)))
    best = max(scores, key=lambda name: scores[name])  # first listed wins a tie
    if scores[best] == 0:
        return "candump"
    if best == "candump-screen" and stamps and stamps[0] < 1e8 and _looks_delta(stamps):
        return "candump-screen-delta"
    return best


def detect_format(path: Path) -> str:
    """The format name (a key of :data:`apest.io.logformats.FORMATS`) of the log at ``path``."""
    head = head_bytes(path, HEAD_SIZE)
    if head.startswith(b"LOGG"):
        return "blf"
    if head.startswith(b"SQLite format 3\x00"):
        return "sqlite"
    if len(head) == HEAD_SIZE:  # drop a partial last line
        head = head[: head.rfind(b"\n") + 1] or head
    return sniff_text(head.decode("utf-8", errors="replace"))
