"""Fuzzing the log readers: nothing escapes iter_log, and every non-empty line is accounted for."""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TextIO

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apest.io.frames import Frame
from apest.io.logformats import FORMATS, BadLine, iter_log
from apest.io.logformats.records import bad, meta
from apest.io.logformats.resilient import Dialect, read_lines

TEXT_FORMATS = ["auto", *(name for name in FORMATS if name not in ("blf", "sqlite"))]

SEEDS = [
    "(1700000000.000000) can0 18FF100B#0102030405060708",
    "(1700000000.000000) can0 123#R",
    "(1700000000.000000) can0 123##1AABB",
    " (000.000000)  can0  18FCF200   [8]  E1 FF FF FF FF FF FF FF",
    " (2026-12-12 06:17:47.123456)  can0  123   [2]  01 02",
    " (000.010000)  can0  TX - -  123   [0]  remote request",
    "date Sat Dec 12 06:17:47.123 am 2026",
    "base hex  timestamps relative",
    "base dec  timestamps absolute",
    "Begin Triggerblock Sat Dec 12 06:17:47.123 am 2026",
    "   0.010000 1  18FF100Bx       Rx   d 8 01 02 03 04 05 06 07 08",
    "   0.010000 1  ErrorFrame",
    "   0.020000 CANFD   1 Rx   18FF100Bx   0 0 8  8 01 02 03 04 05 06 07 08  0 0 2000 0 0 0",
    ";$FILEVERSION=2.1",
    ";$STARTTIME=45244.92592592593",
    ";$COLUMNS=N,O,T,B,I,d,R,L,D",
    "      1        10.000 DT  1 18FF100B Rx -  8    01 02 03 04 05 06 07 08",
    "   1)      1841.0 1  Rx  0300 -  2  0A 0B",
    "   1)      1841  0300  2  0A 0B",
    "timestamp,arbitration_id,extended,remote,error,dlc,data",
    "1700000000.0,0x18ff100b,1,0,0,8,AQIDBAUGBwg=",
]

_noise = st.text(
    alphabet=st.sampled_from(
        list("0123456789abcdefABCDEFxX#()[].,;:-_=$ \t/RrTdD\x00\u00e9\u2028")
    ),
    max_size=40,
)


@st.composite
def _line(draw: st.DrawFn) -> str:
    seed = draw(st.sampled_from(SEEDS))
    how = draw(st.sampled_from(["keep", "cut", "replace", "insert", "noise", "any"]))
    at = draw(st.integers(0, len(seed)))
    if how == "cut":
        return seed[:at]
    if how == "replace":
        return seed[:at] + draw(_noise) + seed[at + 1 :]
    if how == "insert":
        return seed[:at] + draw(_noise) + seed[at:]
    if how == "noise":
        return draw(_noise)
    if how == "any":
        return draw(st.text(max_size=60))
    return seed


def _nonempty_lines(path: Path) -> int:
    """Non-blank lines as Python's universal newlines see them (how the readers split)."""
    with open(path, encoding="utf-8", errors="replace") as fh:
        return sum(1 for line in fh if line.strip())


def _check(path: Path, fmt: str) -> None:
    items = list(iter_log(path, fmt=fmt))
    assert all(isinstance(x, Frame | BadLine) for x in items)
    assert len(items) == _nonempty_lines(path)
    linenos = [x.lineno for x in items if isinstance(x, BadLine)]
    assert linenos == sorted(set(linenos))
    for x in items:
        if isinstance(x, Frame):
            assert 0 <= x.can_id < (1 << 29 if x.extended else 1 << 11)
            assert len(x.data) <= 8 and x.t == x.t
        else:
            assert x.reason and x.category in ("meta", "unsupported", "malformed")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    lines=st.lists(_line(), max_size=30),
    newline=st.sampled_from(["\n", "\r\n", "\r"]),
    fmt=st.sampled_from(TEXT_FORMATS),
)
def test_text_readers_account_for_every_line(lines: list[str], newline: str, fmt: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.log"
        path.write_bytes(newline.join(lines).encode("utf-8", errors="surrogatepass"))
        _check(path, fmt)


@settings(max_examples=200, deadline=None)
@given(blob=st.binary(max_size=400), fmt=st.sampled_from(TEXT_FORMATS))
def test_random_bytes_never_raise(blob: bytes, fmt: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.bin"
        path.write_bytes(blob)
        _check(path, fmt)


#: each binary or compressed format's magic, and the words its damage is named by
DAMAGED = {
    b"LOGG": "BLF file",
    b"SQLite format 3\x00": "SQLite",
    b"\x1f\x8b": "compressed file",
    b"BZh": "compressed file",
    b"\xfd7zXZ\x00": "compressed file",
}


@settings(max_examples=200, deadline=None)
@given(magic=st.sampled_from(sorted(DAMAGED)), blob=st.binary(max_size=600))
def test_binary_and_compressed_garbage_is_named_as_damaged(magic: bytes, blob: bytes) -> None:
    """Garbage behind a format's magic never raises and is never silently empty: the
    reader reports one malformed line naming the format's damage (after any frames
    it could read, each a valid one)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.bin"
        path.write_bytes(magic + blob)
        items = list(iter_log(path))
    assert items, "the damaged file was read as an empty log"
    *frames, last = items
    assert isinstance(last, BadLine) and last.category == "malformed", last
    assert DAMAGED[magic] in last.reason, last.reason
    for x in frames:
        assert isinstance(x, Frame), x
        assert 0 <= x.can_id < (1 << 29 if x.extended else 1 << 11) and len(x.data) <= 64


class _Scripted(Dialect):
    """A reader that does what each line tells it: the wrapper must account for every line.

    ``y`` yields a message, ``2`` two, ``s`` skips, ``r`` raises, ``e`` ends the reader,
    ``h`` is a header line apest answers (a new reader follows), ``p`` changes a setting
    the next reader needs before it reads the line. ``bad_prelude``: every new reader
    raises before the file's first line.
    """

    name = "scripted"

    def __init__(self, bad_prelude: bool) -> None:
        self.bad_prelude = bad_prelude
        self.setting = 0

    def open(self, lines: TextIO) -> Iterable[can.Message]:
        def read() -> Iterator[can.Message]:
            for line in lines:
                what = line[0]
                if what in "y2":
                    yield can.Message(timestamp=1.0, arbitration_id=1, is_extended_id=False)
                if what == "2":
                    yield can.Message(timestamp=2.0, arbitration_id=2, is_extended_id=False)
                if what == "r":
                    raise ValueError("told to")
                if what == "e":
                    return

        return read()

    def prelude(self) -> list[str]:
        return ["r\n" if self.bad_prelude else "s\n"]

    def pre(self, lineno: int, line: str) -> str | BadLine:
        if line[0] == "h":
            self.restart = True
            return bad(lineno, line, meta("header"))
        if line[0] == "p" and self.setting != lineno:
            self.setting, self.restart = lineno, True
        return line


@settings(max_examples=300, deadline=None)
@given(script=st.text(alphabet="y2sreh p", max_size=60), bad_prelude=st.booleans())
def test_every_line_is_answered_once_whatever_the_reader_does(
    script: str, bad_prelude: bool
) -> None:
    lines = [(n, c + "\n") for n, c in enumerate(script, start=1) if c != " "]
    items = list(read_lines(lines, _Scripted(bad_prelude)))
    assert len(items) == len(lines)
    linenos = [x.lineno for x in items if isinstance(x, BadLine)]
    assert linenos == sorted(set(linenos))
    if not bad_prelude:
        frames = [c for _, c in lines if c[0] in "y2"]
        assert [x.t for x in items if isinstance(x, Frame)] == [1.0] * len(frames)
        reasons = [x.reason for x in items if isinstance(x, BadLine) and "told" in x.reason]
        assert reasons == ["scripted: ValueError: told to"] * script.count("r")
    else:
        assert not any(isinstance(x, Frame) for x in items)
