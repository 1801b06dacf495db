"""Bulk candump ``-l`` parsing with numpy: frames as arrays, chunk by chunk.

:func:`iter_chunks` reads a plain (uncompressed) candump ``-l`` file in chunks of
about ``chunk_bytes`` and gives, per chunk, the frames as arrays (time, id,
extended, data length, data bytes as one little-endian ``uint64``) and the bad
lines, exactly as :func:`apest.logformats.iter_log` would have yielded them, in
constant memory whatever the file's size.

How: the lines of one length share the layout of the first of them,
``(digits.digits) iface id#hexdata``. Each line is read as a few 8-byte words
(one ``uint64`` per line and word), and every check and conversion is a handful
of whole-array integer operations on those words, eight characters at a time
(SWAR): a range test per character class, decimal digits by three
multiply-and-add steps, hex nibbles packed into bytes by shifts. When every line
of a chunk has one length (the usual case) the words are strided views of the
buffer itself; otherwise the lines are grouped by length. Every line that does
not fit (bad hex, remote or FD frames, odd spacing, non-ASCII, over-long
lines...) goes through the streaming reader's own :func:`apest.canlog.parse_line`,
so the rules live in one place. Times are exact: ``N / 10**d`` from the digits as
one integer ``N < 2**53`` is the correctly rounded double, the very value
``float(text)`` gives.

>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.log"
>>> _ = p.write_text("(1.500000) can0 18FF100B#0102\\ngarbage\\n")
>>> c = next(iter_chunks(p))
>>> c.t.tolist(), hex(int(c.can_id[0])), c.payload.tolist(), c.bad[0].reason
([1.5], '0x18ff100b', [513], "expected '(timestamp) interface id#data'")
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from apest.canlog import Frame, LogLineError, parse_line
from apest.logformats.records import BadLine, bad
from apest.logformats.textio import LINE_LIMIT

#: bytes read per chunk (about 20 k lines of a 51-byte layout; the words of a
#: chunk stay in the CPU cache)
CHUNK_BYTES = 1 << 20
#: groups of equal-length lines smaller than this are parsed line by line
MIN_GROUP = 8
#: layouts tried per line length before the rest go line by line
MAX_TEMPLATES = 4
_MAX_EXACT = 1 << 53

_Words = NDArray[np.uint64]
_Buffer = bytes | bytearray


def _lanes(values: Sequence[int]) -> np.uint64:
    """One ``uint64`` holding ``values[i]`` in byte ``i`` (little-endian lanes)."""
    return np.uint64(sum((v & 0xFF) << (8 * i) for i, v in enumerate(values)))


def _each(byte: int) -> np.uint64:
    return _lanes([byte] * 8)


_M7F, _M5F, _M80, _M0F, _M01 = _each(0x7F), _each(0x5F), _each(0x80), _each(0x0F), _each(0x01)
_PAIRS = np.uint64(0x00FF00FF00FF00FF)
_QUADS = np.uint64(0x0000FFFF0000FFFF)
_LOW32 = np.uint64(0xFFFFFFFF)


def _sh(bits: int) -> np.uint64:
    return np.uint64(bits)


@dataclass
class Chunk:
    """The frames of one chunk in file order, and its bad lines (with file line numbers)."""

    t: NDArray[np.float64]
    can_id: NDArray[np.int64]
    extended: NDArray[np.bool_]
    dlen: NDArray[np.int64]
    payload: NDArray[np.uint64]
    bad: list[BadLine]

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class _Layout:
    """Column positions of one line shape: ``(`` at 0, ``.`` at dot, ``)`` at close, ..."""

    dot: int
    close: int
    space2: int
    id_len: int
    n_bytes: int

    @staticmethod
    def of(row: bytes) -> _Layout | None:
        n = len(row)
        close = row.find(b")")
        if not row.startswith(b"(") or close < 2 or close + 2 >= n or row[close + 1] != 0x20:
            return None
        dot = row.find(b".", 0, close)
        space2 = row.find(b" ", close + 2)
        # one digit at least: "(.)" is no timestamp
        if dot < 1 or close < 3 or close - 2 > 18 or space2 < close + 3:
            return None
        sharp = row.find(b"#", space2)
        id_len = sharp - space2 - 1
        n_hex = n - sharp - 1
        if id_len not in (3, 8) or n_hex % 2 or n_hex > 16:
            return None
        return _Layout(dot, close, space2, id_len, n_hex // 2)

    @property
    def sharp(self) -> int:
        return self.space2 + 1 + self.id_len


# -- the plan: which words to load and what each lane must hold -----------------------

#: a column's allowed bytes: ``lo..hi``, or also the hex letters when the flag is set
_Class = tuple[int, int, bool]
_DIGIT: _Class = (0x30, 0x39, False)
_IFACE: _Class = (0x21, 0x7E, False)
_HEX: _Class = (0x30, 0x39, True)
_ANY: _Class = (0x00, 0x7F, False)  # checked by another word (only ASCII-ness here)


def _const(byte: int) -> _Class:
    return (byte, byte, False)


@dataclass(frozen=True)
class _Check:
    """Lane constants of one word's range test (see :func:`_parse_rows`)."""

    lo: np.uint64
    hi: np.uint64
    letters: tuple[np.uint64, np.uint64] | None  # the same test of ``c & 0x5F`` for A..F


@dataclass(frozen=True)
class _Piece:
    """``size`` lanes of a value starting at lane ``lane`` of word ``word``."""

    word: int
    lane: int
    size: int
    weight: int  # power of ten after the piece (digits) or byte offset (data)


@dataclass(frozen=True)
class _Plan:
    offsets: tuple[int, ...]  # load offsets within a line, one word each
    checks: tuple[_Check, ...]
    digits: tuple[_Piece, ...]
    ident: _Piece
    data: tuple[_Piece, ...]
    frac_digits: int
    id_bits: int
    extended: bool
    n_bytes: int


def _classes(lay: _Layout, width: int) -> list[_Class]:
    cls = [_DIGIT] * width
    cls[0] = _const(0x28)
    cls[lay.dot] = _const(0x2E)
    cls[lay.close] = _const(0x29)
    cls[lay.close + 1] = _const(0x20)
    for c in range(lay.close + 2, lay.space2):
        cls[c] = _IFACE
    cls[lay.space2] = _const(0x20)
    for c in range(lay.space2 + 1, width - 1):
        cls[c] = _HEX
    cls[lay.sharp] = _const(0x23)
    cls[width - 1] = _const(0x0A)
    return cls


def _split(start: int, stop: int) -> list[tuple[int, int]]:
    """``(start, size)`` pieces of at most 8 columns covering ``start..stop``."""
    return [(a, min(8, stop - a)) for a in range(start, stop, 8)]


@functools.lru_cache(maxsize=64)
def _plan(lay: _Layout, width: int) -> _Plan:
    """Words to load for lines of ``width`` bytes (``\\n`` included) of one layout.

    Each value piece (timestamp digits, id, data) sits in one word; each word checks
    the columns no earlier word checks; a few more words check what is left.
    """
    cls = _classes(lay, width)
    covered = [False] * width
    offsets: list[int] = []
    checks: list[_Check] = []

    def load(o: int) -> int:
        if o in offsets:
            return offsets.index(o)
        lanes = []
        for col in range(o, o + 8):
            lanes.append(_ANY if covered[col] else cls[col])
            covered[col] = True
        offsets.append(o)
        letters = [hexdigit for _, _, hexdigit in lanes]
        checks.append(
            _Check(
                _lanes([0x80 - lo for lo, _, _ in lanes]),
                _lanes([0x7F - hi for _, hi, _ in lanes]),
                # an empty range (both bit 7 the same) in the lanes of no hex digit
                (_lanes([0x3F * h for h in letters]), _lanes([0x39 * h for h in letters]))
                if any(letters)
                else None,
            )
        )
        return len(offsets) - 1

    def gain(o: int) -> int:
        return 99 if o in offsets else sum(not covered[c] for c in range(o, o + 8))

    def place(a: int, size: int) -> tuple[int, int]:
        choices = range(max(0, a + size - 8), min(a, width - 8) + 1)
        o = max(choices, key=lambda o: (gain(o), o))
        return load(o), a - o

    n_digits = lay.close - 2
    digits = []
    seen = 0
    for a, size in [*_split(1, lay.dot), *_split(lay.dot + 1, lay.close)]:
        seen += size
        digits.append(_Piece(*place(a, size), size, n_digits - seen))
    ident = _Piece(*place(lay.space2 + 1, lay.id_len), lay.id_len, 0)
    data = [
        _Piece(*place(a, size), size, (a - lay.sharp - 1) // 2)
        for a, size in _split(lay.sharp + 1, width - 1)
    ]
    while not all(covered):
        u = covered.index(False)
        o = max(range(max(0, u - 7), min(u, width - 8) + 1), key=gain)
        load(o)
    return _Plan(
        tuple(offsets),
        tuple(checks),
        tuple(digits),
        ident,
        tuple(data),
        lay.close - lay.dot - 1,
        29 if lay.id_len == 8 else 11,
        lay.id_len == 8,
        lay.n_bytes,
    )


# -- SWAR on uint64 words: eight characters per integer operation ----------------------


def _decimal(x: _Words, pc: _Piece) -> _Words:
    """The value of ``pc.size`` decimal digits (ASCII, most significant first)."""
    width = next(p for p in (1, 2, 4, 8) if p >= pc.size)
    s = 8 * (width - pc.size - pc.lane)
    y = x << _sh(s) if s > 0 else x >> _sh(-s) if s < 0 else x
    y = y & _lanes([0x0F if width - pc.size <= i < width else 0 for i in range(8)])
    if width >= 2:
        y = (y * np.uint64(10) + (y >> _sh(8))) & _PAIRS
    if width >= 4:
        y = (y * np.uint64(100) + (y >> _sh(16))) & _QUADS
    if width >= 8:
        y = (y * np.uint64(10000) + (y >> _sh(32))) & _LOW32
    return y


def _nibbles(x: _Words) -> _Words:
    """Each hex character's value in its lane (garbage where it is no hex digit)."""
    return (x & _M0F) + ((x >> _sh(6)) & _M01) * np.uint64(9)


def _big_endian(v: _Words, pc: _Piece) -> _Words:
    """The number written by ``pc.size`` hex nibbles, the first the most significant."""
    to = 8 - pc.size
    s = 8 * (to - pc.lane)
    y = v << _sh(s) if s > 0 else v >> _sh(-s) if s < 0 else v
    if pc.lane and pc.size < 8:
        y = y & ~_lanes([0xFF] * to)
    p = ((y << _sh(4)) | (y >> _sh(8))) & _PAIRS
    q = ((p << _sh(8)) | (p >> _sh(16))) & _QUADS
    return ((q << _sh(16)) | (q >> _sh(32))) & _LOW32


def _little_endian(v: _Words, pc: _Piece) -> _Words:
    """The bytes written as ``pc.size`` hex nibbles, as a little-endian integer."""
    y = v >> _sh(8 * pc.lane) if pc.lane else v
    if pc.lane + pc.size < 8:
        y = y & _lanes([0xFF] * pc.size)
    p = ((y << _sh(4)) | (y >> _sh(8))) & _PAIRS
    q = (p | (p >> _sh(8))) & _QUADS
    return (q | (q >> _sh(16))) & _LOW32


def _parse_rows(
    load: Callable[[int], _Words], plan: _Plan
) -> tuple[NDArray[np.bool_], _Words, _Words, _Words]:
    """(fits, N, id, payload) of lines of one layout; ``load(o)`` gives their words at ``o``.

    A lane ``c`` passes when ``lo <= c & 0x7F <= hi`` (bit 7 of ``(c&0x7F) + 0x80-lo``
    differs from that of ``(c&0x7F) + 0x7F-hi``; no lane carries), or for hex digits
    when ``c & 0x5F`` is a letter ``A..F``; and every byte must be ASCII.
    """
    words = [load(o) for o in plan.offsets]
    good: _Words | None = None
    ascii_ = np.zeros_like(words[0])
    for x, ck in zip(words, plan.checks, strict=True):
        m = x & _M7F
        ok = (m + ck.lo) ^ (m + ck.hi)
        if ck.letters is not None:
            m5 = x & _M5F
            ok |= (m5 + ck.letters[0]) ^ (m5 + ck.letters[1])
        good = ok if good is None else good & ok
        ascii_ |= x
    assert good is not None
    num: _Words | None = None
    for pc in plan.digits:
        val = _decimal(words[pc.word], pc)
        if pc.weight:
            val = val * np.uint64(10**pc.weight)
        num = val if num is None else num + val
    assert num is not None
    nibbles = {
        w: _nibbles(words[w]) for w in sorted({plan.ident.word, *(p.word for p in plan.data)})
    }
    ident = _big_endian(nibbles[plan.ident.word], plan.ident)
    payload = np.zeros_like(num)
    for pc in plan.data:
        val = _little_endian(nibbles[pc.word], pc)
        payload |= val << _sh(8 * pc.weight) if pc.weight else val
    fail = (~good | ascii_) & _M80
    fail |= num >> _sh(53)
    fail |= ident >> _sh(plan.id_bits)
    return fail == 0, num, ident, payload


def _strided(buf: _Buffer, start: int, n: int, width: int) -> Callable[[int], _Words]:
    def load(o: int) -> _Words:
        view: _Words = np.ndarray((n,), "<u8", buffer=buf, offset=start + o, strides=(width,))
        return view.copy()

    return load


def _gathered(
    buf: _Buffer, start: int, size: int, rows: NDArray[np.int64]
) -> Callable[[int], _Words]:
    sliding: _Words = np.ndarray((size - 7,), "<u8", buffer=buf, offset=start, strides=(1,))

    def load(o: int) -> _Words:
        return sliding[rows + o]

    return load


# -- one chunk ---------------------------------------------------------------------------


def _too_long() -> str:
    return f"line longer than {LINE_LIMIT} characters"


def _slow_line(buf: _Buffer, s: int, e: int, lineno: int) -> Frame | BadLine | None:
    """One line the way the streaming reader takes it (None: blank)."""
    text = bytes(buf[s:e]).decode("utf-8", errors="replace")
    if len(text) >= LINE_LIMIT:
        return bad(lineno, text[:LINE_LIMIT], _too_long())
    if not text.strip():
        return None
    line = text + "\n"
    try:
        return parse_line(line)
    except LogLineError as exc:
        return bad(lineno, line, str(exc))


class _Frames:
    """Per-line result arrays of one chunk, filled by layout groups and single lines."""

    def __init__(self, n: int) -> None:
        self.is_frame = np.zeros(n, dtype=np.bool_)
        self.t = np.zeros(n, dtype=np.float64)
        self.ident = np.zeros(n, dtype=np.int64)
        self.ext = np.zeros(n, dtype=np.bool_)
        self.dlen = np.zeros(n, dtype=np.int64)
        self.payload = np.zeros(n, dtype=np.uint64)
        self.bad: list[BadLine] = []

    def put(self, i: int, item: Frame | BadLine | None) -> None:
        if isinstance(item, BadLine):
            self.bad.append(item)
        elif item is not None:
            self.is_frame[i] = True
            self.t[i] = item.t
            self.ident[i] = item.can_id
            self.ext[i] = item.extended
            self.dlen[i] = len(item.data)
            self.payload[i] = int.from_bytes(item.data, "little")

    def chunk(self) -> Chunk:
        m = self.is_frame
        return Chunk(self.t[m], self.ident[m], self.ext[m], self.dlen[m], self.payload[m], self.bad)


def _times(num: _Words, plan: _Plan) -> NDArray[np.float64]:
    t = num.astype(np.float64)
    t /= float(10**plan.frac_digits)
    return t


def _parse_uniform(
    buf: _Buffer, start: int, n: int, width: int, first_lineno: int
) -> tuple[Chunk, int] | None:
    """The chunk if its lines all have ``width`` bytes and nearly all fit one layout."""
    lay = _Layout.of(bytes(buf[start : start + width - 1]))
    if lay is None:
        return None
    plan = _plan(lay, width)
    ok, num, ident, payload = _parse_rows(_strided(buf, start, n, width), plan)
    if ok.all():
        chunk = Chunk(
            _times(num, plan),
            ident.view(np.int64),
            np.full(n, plan.extended),
            np.full(n, plan.n_bytes, dtype=np.int64),
            payload,
            [],
        )
        return chunk, n
    odd = np.flatnonzero(~ok).tolist()
    if len(odd) > max(MIN_GROUP, n >> 6):
        return None  # another layout of the same length, perhaps: group by layout
    for i in odd:  # the rows fit as lines only if no row holds more than one line
        s = start + i * width
        if buf.find(b"\n", s, s + width) != s + width - 1:
            return None
    out = _Frames(0)
    out.is_frame = ok
    out.t = _times(num, plan)
    out.ident = ident.view(np.int64)
    out.ext = np.full(n, plan.extended)
    out.dlen = np.full(n, plan.n_bytes, dtype=np.int64)
    out.payload = payload
    for i in odd:
        s = start + i * width
        out.put(i, _slow_line(buf, s, s + width - 1, first_lineno + i))
    return out.chunk(), n


def _parse_general(buf: _Buffer, start: int, end: int, first_lineno: int) -> tuple[Chunk, int]:
    """Lines grouped by length, each group parsed under up to MAX_TEMPLATES layouts."""
    size = end - start
    arr = np.frombuffer(buf, dtype=np.uint8, count=size, offset=start)
    ends = np.flatnonzero(arr == 0x0A)
    n = len(ends)
    starts = np.empty(n, dtype=np.int64)
    starts[:1] = 0
    starts[1:] = ends[:-1] + 1
    lens = ends - starts
    out = _Frames(n)
    done = np.zeros(n, dtype=np.bool_)
    lengths, counts = np.unique(lens, return_counts=True)
    for length, count in zip(lengths.tolist(), counts.tolist(), strict=True):
        if count < MIN_GROUP or length >= LINE_LIMIT or length < 8:
            continue
        todo = np.flatnonzero(lens == length)
        for _ in range(MAX_TEMPLATES):
            if not len(todo):
                break
            s0 = start + int(starts[todo[0]])
            lay = _Layout.of(bytes(buf[s0 : s0 + length]))
            if lay is not None:
                plan = _plan(lay, length + 1)
                ok, num, ident, payload = _parse_rows(
                    _gathered(buf, start, size, starts[todo]), plan
                )
                hit = todo[ok]
                out.is_frame[hit] = True
                done[hit] = True
                out.t[hit] = _times(num[ok], plan)
                out.ident[hit] = ident[ok].view(np.int64)
                out.ext[hit] = plan.extended
                out.dlen[hit] = plan.n_bytes
                out.payload[hit] = payload[ok]
                todo = todo[~ok]
                if len(hit):
                    continue
            todo = todo[1:]  # the first line fits no layout of its own: line by line
    for i in np.flatnonzero(~done).tolist():
        s = start + int(starts[i])
        out.put(i, _slow_line(buf, s, start + int(ends[i]), first_lineno + i))
    return out.chunk(), n


def _parse(buf: _Buffer, start: int, end: int, first_lineno: int) -> tuple[Chunk, int]:
    """The chunk of ``buf[start:end]`` (complete ``\\n``-ended lines) and its line count."""
    width = buf.find(b"\n", start, end) + 1 - start
    size = end - start
    if size % width == 0 and size // width >= MIN_GROUP and 8 <= width - 1 < LINE_LIMIT:
        got = _parse_uniform(buf, start, size // width, width, first_lineno)
        if got is not None:
            return got
    return _parse_general(buf, start, end, first_lineno)


def iter_chunks(path: Path, chunk_bytes: int = CHUNK_BYTES) -> Iterator[Chunk]:
    """The frames and bad lines of a plain candump ``-l`` file, chunk by chunk.

    Lines end at ``\\n``, ``\\r\\n`` or ``\\r`` and blank lines are skipped, as
    :func:`apest.logformats.textio.iter_lines` does; a line of
    :data:`~apest.logformats.textio.LINE_LIMIT` characters or more is one bad line.
    """
    chunk_bytes = max(chunk_bytes, 64)
    long_head = 4 * LINE_LIMIT  # bytes that surely hold LINE_LIMIT characters
    lineno = 1
    pending = b""
    held_cr = b""
    skipping: bytes | None = None  # head of an over-long line whose end is not read yet
    with open(path, "rb") as fh:
        while True:
            data = fh.read(chunk_bytes)
            eof = not data
            data = held_cr + data
            held_cr = b""
            if data.endswith(b"\r") and not eof:
                data, held_cr = data[:-1], b"\r"
            if b"\r" in data:
                data = data.replace(b"\r\n", b"\n").replace(b"\r", b"\n")
            if skipping is not None:
                cut = data.find(b"\n")
                if cut < 0 and not eof:
                    continue
                text = skipping.decode("utf-8", errors="replace")[:LINE_LIMIT]
                yield _empty([bad(lineno, text, _too_long())])
                lineno += 1
                skipping = None
                data = data[cut + 1 :] if cut >= 0 else b""
            buf = pending + data
            if eof and buf and not buf.endswith(b"\n"):
                buf += b"\n"
            last = buf.rfind(b"\n")
            pending = buf[last + 1 :]
            if last >= 0:
                chunk, n_lines = _parse(buf, 0, last + 1, lineno)
                lineno += n_lines
                yield chunk
            if len(pending) > max(chunk_bytes, long_head):
                skipping, pending = pending[:long_head], b""
            if eof:
                return


def _empty(bad_lines: list[BadLine]) -> Chunk:
    return Chunk(
        np.zeros(0, np.float64),
        np.zeros(0, np.int64),
        np.zeros(0, np.bool_),
        np.zeros(0, np.int64),
        np.zeros(0, np.uint64),
        bad_lines,
    )
