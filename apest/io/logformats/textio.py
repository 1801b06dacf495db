"""Open a log whatever its compression, and stream its lines in constant memory.

Compression is recognised by its magic bytes, not the file name: gzip
(``1f 8b``), bzip2 (``BZh``) and xz (``fd 37 7a 58 5a 00``). Lines are decoded
as UTF-8 (bad bytes become U+FFFD), split at ``\\n``, ``\\r\\n`` or ``\\r``, and
read at most :data:`LINE_LIMIT` characters at a time, so a file without line
breaks cannot fill the memory.

>>> import tempfile, gzip, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.log"
>>> _ = p.write_bytes(gzip.compress(b"a\\n\\nb\\r\\n"))
>>> compression(p), list(iter_lines(p))
('gzip', [(1, 'a\\n'), (3, 'b\\n')])
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import zlib
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import BinaryIO, TypeVar, cast

from apest.io.frames import Frame
from apest.io.logformats.records import BadLine, bad

#: longest line read as one piece; longer lines become one :class:`BadLine` each
LINE_LIMIT = 65536

_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x1f\x8b", "gzip"),
    (b"BZh", "bzip2"),
    (b"\xfd7zXZ\x00", "xz"),
)

#: what a damaged compressed stream raises while it is read
STREAM_ERRORS: tuple[type[Exception], ...] = (
    OSError,  # gzip.BadGzipFile and friends
    EOFError,  # stream ends before its end marker
    zlib.error,
    lzma.LZMAError,
    ValueError,  # bz2 on some corrupt input
)


def compression(path: Path) -> str:
    """``"gzip"``, ``"bzip2"``, ``"xz"`` or ``""`` (plain), from the first bytes of the file."""
    with open(path, "rb") as fh:
        head = fh.read(8)
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    return ""


def open_binary(path: Path) -> BinaryIO:
    """The file's bytes, decompressed on the fly when it is compressed."""
    kind = compression(path)
    if kind == "gzip":
        return cast(BinaryIO, gzip.open(path, "rb"))
    if kind == "bzip2":
        return cast(BinaryIO, bz2.open(path, "rb"))
    if kind == "xz":
        return cast(BinaryIO, lzma.open(path, "rb"))
    return open(path, "rb")


def decompressed_size(path: Path, block: int = 1 << 20) -> int | None:
    """The bytes a compressed file decompresses to, read through in ``block``-sized
    pieces (constant memory); None if the stream is damaged or truncated. A plain
    file: its size."""
    if not compression(path):
        return path.stat().st_size
    total = 0
    try:
        with open_binary(path) as fh:
            while piece := fh.read(block):
                total += len(piece)
    except STREAM_ERRORS:
        return None
    return total


def head_bytes(path: Path, size: int = 65536) -> bytes:
    """Up to ``size`` leading bytes after decompression (a damaged stream gives what it can)."""
    with open_binary(path) as fh:
        chunks: list[bytes] = []
        got = 0
        try:
            while got < size:
                chunk = fh.read(size - got)
                if not chunk:
                    break
                chunks.append(chunk)
                got += len(chunk)
        except STREAM_ERRORS:
            pass
    return b"".join(chunks)


def iter_lines(path: Path) -> Iterator[tuple[int, str] | BadLine]:
    """Yield ``(lineno, line)`` for every non-blank line, keeping its ``\\n``.

    An over-long line comes as one :class:`BadLine`; a damaged compressed stream
    ends the file with one :class:`BadLine` saying so.
    """
    with io.TextIOWrapper(open_binary(path), encoding="utf-8", errors="replace") as fh:
        yield from numbered_lines(fh.readline)


def open_stream(stream: BinaryIO) -> BinaryIO:
    """A byte stream that may be compressed (standard input), decompressed on the fly:
    the magic bytes are peeked, so a pipe that cannot seek is read as it is."""
    peek = getattr(stream, "peek", None)
    head = peek(8)[:8] if peek is not None else b""
    kind = next((name for magic, name in _MAGIC if head.startswith(magic)), "")
    if kind == "gzip":
        return cast(BinaryIO, gzip.GzipFile(fileobj=stream, mode="rb"))
    if kind == "bzip2":
        return cast(BinaryIO, bz2.BZ2File(stream, "rb"))
    if kind == "xz":
        return cast(BinaryIO, lzma.LZMAFile(stream, "rb"))
    return stream


def numbered_lines(read: Callable[[int], str]) -> Iterator[tuple[int, str] | BadLine]:
    """:func:`iter_lines` over any ``readline`` (a file's, or standard input's)."""
    lineno = 0
    while True:
        try:
            line = read(LINE_LIMIT)
        except STREAM_ERRORS as exc:
            yield bad(lineno + 1, "", f"damaged or truncated compressed file: {exc}")
            return
        if not line:
            return
        lineno += 1
        if len(line) == LINE_LIMIT and not line.endswith("\n"):
            try:
                rest = read(LINE_LIMIT)
                while rest and not rest.endswith("\n"):
                    rest = read(LINE_LIMIT)
            except STREAM_ERRORS as exc:
                yield bad(lineno, line, f"damaged or truncated compressed file: {exc}")
                return
            yield bad(lineno, line, f"line longer than {LINE_LIMIT} characters")
            continue
        if line.strip():
            yield lineno, line


S = TypeVar("S")


def parse_numbered(
    lines: Iterable[tuple[int, str] | BadLine],
    parse_one: Callable[[int, str, S], Frame | BadLine],
    state: S,
) -> Iterator[Frame | BadLine]:
    """Run a text format's line parser over numbered lines, with its per-file state.

    Bad lines from reading (undecodable, over-long) pass through as they are.
    """
    for item in lines:
        if isinstance(item, BadLine):
            yield item
        else:
            yield parse_one(item[0], item[1], state)
