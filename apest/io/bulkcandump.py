"""Bulk candump ``-l`` parsing with numpy: frames as arrays, chunk by chunk.

:func:`iter_chunks` reads a candump ``-l`` file (plain, or gzip, bzip2 or xz
compressed: :func:`apest.io.logformats.textio.open_binary`) in chunks of about
``chunk_bytes`` of its text and gives, per chunk, the frames as arrays (time, id,
extended, data length, data bytes as one little-endian ``uint64``) and the bad
lines, exactly as :func:`apest.io.logformats.iter_log` would have yielded them, in
constant memory whatever the file's size.

How: the lines of one length share the layout of the first of them,
``(digits.digits) iface id#hexdata``. Each line is read as a few 8-byte words
(one ``uint64`` per line and word), and every check and conversion is a handful
of whole-array integer operations on those words, eight characters at a time
(SWAR): a range test per character class, then decimal digits and hex nibbles
combined pairwise by three multiply-shift steps. When every line of a chunk has
one length (the usual case) the words are strided views of the buffer itself;
otherwise the lines are grouped by length, long runs of neighbours copied into
one buffer, scattered lines gathered word by word. Every line that does
not fit (bad hex, remote or FD frames, odd spacing, non-ASCII, over-long
lines...) goes through the streaming reader's own :func:`apest.io.frames.parse_line`,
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
import io
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
from numpy.typing import NDArray

from apest.io.frames import Frame, LogLineError, parse_line
from apest.io.logformats.records import BadLine, bad
from apest.io.logformats.textio import LINE_LIMIT, open_binary

#: bytes read per chunk (about 20 k lines of a 51-byte layout; the words of a
#: chunk stay in the CPU cache)
CHUNK_BYTES = 1 << 20
#: groups of equal-length lines smaller than this are parsed line by line
MIN_GROUP = 8
#: layouts tried per line length before the rest go line by line
MAX_TEMPLATES = 4
#: lines of one length that come in runs at least this long on average are copied
#: run by run into one buffer; shorter runs are gathered word by word
RUN_LINES = 64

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
_HIGH32 = np.uint64(0xFFFFFFFF00000000)


def _sh(bits: int) -> np.uint64:
    return np.uint64(bits)


@dataclass
class Chunk:
    """The frames of one chunk in file order, and its bad lines (with file line numbers).

    ``payload`` holds a frame's first 8 bytes (little-endian), ``dlen`` its length:
    a CAN FD frame (``fd``) may be longer; the bulk replay decodes it only as a
    message of at most 8 bytes.
    """

    t: NDArray[np.float64]
    can_id: NDArray[np.int64]
    extended: NDArray[np.bool_]
    dlen: NDArray[np.int64]
    payload: NDArray[np.uint64]
    bad: list[BadLine]
    fd: NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.t)

    def part(self, a: int, b: int) -> Chunk:
        """Frames ``a`` to ``b`` (no bad lines: they belong to the whole chunk)."""
        return Chunk(
            self.t[a:b],
            self.can_id[a:b],
            self.extended[a:b],
            self.dlen[a:b],
            self.payload[a:b],
            [],
            self.fd[a:b],
        )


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
class _Word:
    """One word to load and its range test (see :func:`_parse_rows`)."""

    offset: int
    lo: np.uint64
    hi: np.uint64
    letters: tuple[np.uint64, np.uint64] | None  # the same test of ``c & 0x5F``, for A..F


@dataclass(frozen=True)
class _Move:
    """Lanes of word ``word`` shifted by ``lanes`` (left if positive), then masked."""

    word: int
    lanes: int
    mask: np.uint64 | None  # None: nothing else is left in the word


@dataclass(frozen=True)
class _Plan:
    """The words of one layout and where its values sit in them."""

    words: tuple[_Word, ...]
    digits: tuple[tuple[tuple[_Move, ...], int], ...]  # 8-digit groups and their power of ten
    ident: _Move  # id nibbles in the top lanes
    data: tuple[tuple[_Move, int], ...]  # data nibbles in the low lanes, and their bit shift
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


def _split(start: int, stop: int, from_right: bool) -> list[tuple[int, int]]:
    """``(start, size)`` pieces of at most 8 columns covering ``start..stop``."""
    if from_right:
        return [(max(start, b - 8), b - max(start, b - 8)) for b in range(stop, start, -8)][::-1]
    return [(a, min(8, stop - a)) for a in range(start, stop, 8)]


def _move(word: int, lane: int, size: int, to: int, nibble: int = 0xFF) -> _Move:
    """Lanes ``lane..lane+size`` of a word to ``to..to+size`` (the rest zero)."""
    shift = to - lane
    kept = range(max(0, shift), min(8, 8 + shift))  # lanes that still hold a byte
    mask = _lanes([nibble if to <= i < to + size else 0 for i in range(8)])
    clean = nibble == 0xFF and all(to <= i < to + size for i in kept)
    return _Move(word, shift, None if clean else mask)


@functools.lru_cache(maxsize=64)
def _plan(lay: _Layout, width: int) -> _Plan:
    """Words to load for lines of ``width`` bytes (``\\n`` included) of one layout.

    The id and each 8 hex digits of data sit in one word; the timestamp's digits are
    placed piece by piece, and each group of 8 of them (one SWAR number) takes its
    runs from the words that hold them. Each word checks the columns no earlier word
    checks; a few more words check what is left. Of a few ways to cut the digits and
    to place the words, the one with fewest words (then groups, then moves) wins.
    """
    options = [(a, b, c) for a in (False, True) for b in (False, True) for c in (False, True)]
    plans = [_plan_with(lay, width, *opt) for opt in options]
    return min(plans, key=lambda p: (len(p.words), len(p.digits), sum(len(m) for m, _ in p.digits)))


def _run(columns: list[int], j: int, offset: int) -> int:
    """How many of ``columns[j:]`` follow each other within the word at ``offset``."""
    run = 1
    while (
        j + run < len(columns)
        and columns[j + run] == columns[j] + run
        and columns[j + run] < offset + 8
    ):
        run += 1
    return run


def _plan_with(
    lay: _Layout, width: int, int_from_right: bool, frac_from_right: bool, leftmost: bool
) -> _Plan:
    cls = _classes(lay, width)
    covered = [False] * width
    words: list[_Word] = []

    def load(o: int) -> int:
        for i, w in enumerate(words):
            if w.offset == o:
                return i
        lanes = [_ANY if covered[c] else cls[c] for c in range(o, o + 8)]
        covered[o : o + 8] = [True] * 8
        hexdigit = [h for _, _, h in lanes]
        words.append(
            _Word(
                o,
                _lanes([0x80 - lo for lo, _, _ in lanes]),
                _lanes([0x7F - hi for _, hi, _ in lanes]),
                # an empty range (both bit 7 the same) in the lanes of no hex digit
                (_lanes([0x3F * h for h in hexdigit]), _lanes([0x39 * h for h in hexdigit]))
                if any(hexdigit)
                else None,
            )
        )
        return len(words) - 1

    def best(choices: range) -> int:
        def gain(o: int) -> tuple[int, int]:
            new = 99 if any(w.offset == o for w in words) else width - sum(covered[o : o + 8])
            return new, -o if leftmost else o

        return max(choices, key=gain)

    def place(a: int, size: int) -> tuple[int, int]:
        """(word, first lane) of the piece of ``size`` columns at ``a``."""
        o = best(range(max(0, a + size - 8), min(a, width - 8) + 1))
        return load(o), a - o

    cuts = [
        *_split(1, lay.dot, int_from_right),
        *_split(lay.dot + 1, lay.close, frac_from_right),
    ]
    for a, size in cuts:
        place(a, size)
    ident_at = place(lay.space2 + 1, lay.id_len)
    data_cuts = _split(lay.sharp + 1, width - 1, False)
    data_at = [place(a, size) for a, size in data_cuts]
    while not all(covered):
        u = covered.index(False)
        load(best(range(max(0, u - 7), min(u, width - 8) + 1)))
    # the digits, 8 by 8 from the last one, each group from the words that hold them
    columns = [c for c in range(1, lay.close) if c != lay.dot]
    digits = []
    for end in range(len(columns), 0, -8):
        group = columns[max(0, end - 8) : end]
        moves, j = [], 0
        while j < len(group):  # the longest run of neighbouring digits in one word
            run, w = max(
                (_run(group, j, word.offset), i)
                for i, word in enumerate(words)
                if word.offset <= group[j] < word.offset + 8
            )
            lane = group[j] - words[w].offset
            moves.append(_move(w, lane, run, 8 - len(group) + j, 0x0F))
            j += run
        digits.append((tuple(moves), len(columns) - end))
    return _Plan(
        tuple(words),
        tuple(digits),
        _move(*ident_at, lay.id_len, 8 - lay.id_len),
        tuple(
            (_move(w, lane, size, 0), 4 * (a - lay.sharp - 1))
            for (w, lane), (a, size) in zip(data_at, data_cuts, strict=True)
        ),
        lay.close - lay.dot - 1,
        29 if lay.id_len == 8 else 11,
        lay.id_len == 8,
        lay.n_bytes,
    )


# -- SWAR on uint64 words: eight characters per integer operation ----------------------

_Load = Callable[[int], _Words]


def _apply(x: _Words, mv: _Move) -> _Words:
    """``x`` moved as ``mv`` says; ``x`` itself if there is nothing to do (never changed)."""
    if mv.lanes > 0:
        y = x << _sh(8 * mv.lanes)
    elif mv.lanes < 0:
        y = x >> _sh(-8 * mv.lanes)
    elif mv.mask is not None:
        return x & mv.mask
    else:
        return x
    if mv.mask is not None:
        y &= mv.mask
    return y


def _step(x: _Words, mul: int, shift: int, mask: np.uint64 | None = None) -> _Words:
    """``x = (x * mul) >> shift & mask``, in place: one SWAR step, lanes pairwise."""
    x *= np.uint64(mul)
    x >>= _sh(shift)
    if mask is not None:
        x &= mask
    return x


def _decimal(d: _Words) -> _Words:
    """The number written by 8 decimal digits in lanes ``0..7`` (in place).

    Each step puts ``10 * left + right`` of two neighbours (``100 * ...`` of two
    pairs, ...) in the upper one and shifts it down; no lane carries.
    """
    _step(d, 1 + (10 << 8), 8, _PAIRS)
    _step(d, 1 + (100 << 16), 16, _QUADS)
    return _step(d, 1 + (10000 << 32), 32)


def _bytes_of(v: _Words) -> _Words:
    """New: the 4 bytes of 8 nibbles in lanes ``0..7`` (the high one first), in 16-bit lanes."""
    return _step(v * np.uint64(1 + (16 << 8)), 1, 8, _PAIRS)


def _parse_rows(
    load: _Load, plan: _Plan, plain: bool
) -> tuple[NDArray[np.bool_], _Words, _Words, _Words]:
    """(fits, N, id, payload) of lines of one layout; ``load(o)`` gives their words at ``o``.

    A word holds 8 bytes of a line, little-endian (byte ``b`` in lane ``b``). A lane
    ``c`` passes when ``lo <= c <= hi`` (bit 7 of ``c + 0x80 - lo`` differs from
    that of ``c + 0x7F - hi``: no lane carries as long as ``c < 0x80``), or for hex
    digits when ``c & 0x5F`` is in ``A..F``. ``plain``: every byte is known to be
    ASCII; else ``c & 0x7F`` is tested and bit 7 of every byte checked. Digits and
    hex nibbles (``(c & 15) + 9 * bit 6``): three multiply-shift steps per 8.
    """
    words = [load(w.offset) for w in plan.words]
    good: _Words | None = None
    high = None if plain else np.zeros_like(words[0])
    a, b, c = (np.empty_like(words[0]) for _ in range(3))
    for x, w in zip(words, plan.words, strict=True):
        if high is not None:
            high |= x
            x = np.bitwise_and(x, _M7F, out=c)
        ok = np.add(x, w.lo, out=a if good is not None else None)
        ok ^= np.add(x, w.hi, out=b)
        if w.letters is not None:
            m5 = np.bitwise_and(x, _M5F, out=b)
            letter = np.add(m5, w.letters[0], out=c)
            m5 += w.letters[1]
            letter ^= m5
            ok |= letter
        if good is None:
            good = ok
        else:
            good &= ok
    assert good is not None
    fail = np.invert(good, out=good)
    if high is not None:
        fail |= high
    fail &= _M80
    num: _Words | None = None
    for moves, power in plan.digits:  # each move is masked: d is a new array
        d = _apply(words[moves[0].word], moves[0])
        for mv in moves[1:]:
            d |= _apply(words[mv.word], mv)
        _decimal(d)
        if power:
            d *= np.uint64(10**power)
        if num is None:
            num = d
        else:
            num += d
    assert num is not None
    nibbles: dict[int, _Words] = {}
    for i in {plan.ident.word, *(mv.word for mv, _ in plan.data)}:
        x = words[i]
        v = x >> _sh(6)
        v &= _M01
        v *= np.uint64(9)
        v += np.bitwise_and(x, _M0F, out=a)
        nibbles[i] = v
    # the id: bytes big-endian, 16-bit pairs then the two halves (no lane carries)
    ident = _bytes_of(_apply(nibbles[plan.ident.word], plan.ident))
    _step(ident, (1 << 24) + 1, 16, _QUADS)
    _step(ident, (1 << 48) + 1, 32)
    # the data: bytes little-endian, then both 16-bit halves up to bits 32..63
    payload: _Words | None = None
    for mv, shift in plan.data:
        r = _step(_bytes_of(_apply(nibbles[mv.word], mv)), (1 << 8) + 1, 8, _QUADS)
        r *= np.uint64((1 << 16) + (1 << 32))
        if shift:
            r &= _HIGH32
        else:
            r >>= _sh(32)
        if payload is None:
            payload = r
        else:
            payload |= r
    if payload is None:
        payload = np.zeros_like(num)
    fail |= np.right_shift(num, _sh(53), out=a)  # N / 10**d is exact below 2**53
    fail |= np.right_shift(ident, _sh(plan.id_bits), out=a)
    return fail == 0, num, ident, payload


def _strided(buf: _Buffer, start: int, n: int, width: int) -> _Load:
    """Words of ``n`` lines of ``width`` bytes from ``buf[start:]``, read in place."""

    def load(o: int) -> _Words:
        view: _Words = np.ndarray((n,), "<u8", buffer=buf, offset=start + o, strides=(width,))
        return view.astype(np.uint64)

    return load


def _gathered(buf: _Buffer, start: int, size: int, rows: NDArray[np.int64]) -> _Load:
    """Words of the lines starting at ``rows`` within ``buf[start : start + size]``."""
    sliding: _Words = np.ndarray((size - 7,), "<u8", buffer=buf, offset=start, strides=(1,))

    def load(o: int) -> _Words:
        return np.asarray(sliding[rows + o], dtype=np.uint64)

    return load


def _plain(buf: _Buffer, start: int, end: int) -> bool:
    """True if ``buf[start:end]`` is all ASCII (one OR over its 8-byte words)."""
    n = (end - start) // 8
    words: _Words = np.ndarray((n,), "<u8", buffer=buf, offset=start)
    tail = bytes(buf[start + 8 * n : end])
    return not (int(np.bitwise_or.reduce(words)) & int(_M80)) and tail.isascii()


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
        self.fd = np.zeros(n, dtype=np.bool_)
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
            self.payload[i] = int.from_bytes(item.data[:8], "little")
            self.fd[i] = item.fd

    def chunk(self) -> Chunk:
        m = self.is_frame
        return Chunk(
            self.t[m],
            self.ident[m],
            self.ext[m],
            self.dlen[m],
            self.payload[m],
            self.bad,
            self.fd[m],
        )


def _times(num: _Words, plan: _Plan) -> NDArray[np.float64]:
    t = num.astype(np.float64)
    t /= float(10**plan.frac_digits)
    return t


def _parse_uniform(
    buf: _Buffer, start: int, n: int, width: int, first_lineno: int, plain: bool
) -> tuple[Chunk, int] | None:
    """The chunk if its lines all have ``width`` bytes and nearly all fit one layout."""
    lay = _Layout.of(bytes(buf[start : start + width - 1]))
    if lay is None:
        return None
    plan = _plan(lay, width)
    ok, num, ident, payload = _parse_rows(_strided(buf, start, n, width), plan, plain)
    if ok.all():
        chunk = Chunk(
            _times(num, plan),
            ident.view(np.int64),
            np.full(n, plan.extended),
            np.full(n, plan.n_bytes, dtype=np.int64),
            payload,
            [],
            np.zeros(n, dtype=np.bool_),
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
    out.fd = np.zeros(n, dtype=np.bool_)
    for i in odd:
        s = start + i * width
        out.put(i, _slow_line(buf, s, s + width - 1, first_lineno + i))
    return out.chunk(), n


def _group_loader(
    buf: _Buffer,
    start: int,
    size: int,
    starts: NDArray[np.int64],
    rows: NDArray[np.int64],
    width: int,
) -> _Load:
    """Words of the lines ``rows`` (all ``width`` bytes long, ``\\n`` included).

    Runs of neighbouring lines (most of a chunk with a few odd lines in it) are
    copied into one buffer, one slice per run, and read as strided words; scattered
    lines are gathered word by word.
    """
    breaks = np.flatnonzero(np.diff(rows) != 1) + 1
    if (len(breaks) + 1) * RUN_LINES > len(rows):
        return _gathered(buf, start, size, starts[rows])
    firsts = np.concatenate(([0], breaks))
    lasts = np.concatenate((breaks, [len(rows)]))
    begin = start + starts[rows[firsts]]
    stop = begin + (lasts - firsts) * width
    view = memoryview(buf)
    joined = b"".join(view[a:b] for a, b in zip(begin.tolist(), stop.tolist(), strict=True))
    return _strided(joined, 0, len(rows), width)


def _parse_general(
    buf: _Buffer, start: int, end: int, first_lineno: int, plain: bool
) -> tuple[Chunk, int]:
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
                load = _group_loader(buf, start, size, starts, todo, length + 1)
                ok, num, ident, payload = _parse_rows(load, plan, plain)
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
    plain = _plain(buf, start, end)
    if size % width == 0 and size // width >= MIN_GROUP and 8 <= width - 1 < LINE_LIMIT:
        got = _parse_uniform(buf, start, size // width, width, first_lineno, plain)
        if got is not None:
            return got
    return _parse_general(buf, start, end, first_lineno, plain)


def iter_chunks(path: Path, chunk_bytes: int = CHUNK_BYTES) -> Iterator[Chunk]:
    """The frames and bad lines of a candump ``-l`` file, chunk by chunk.

    A compressed file is decompressed on the fly. Its stream must be whole: where
    it is damaged, the decompressor's error is raised (the streaming reader
    instead ends the file with a bad line; :func:`apest.replay.bulk.chunks_of`
    checks the stream first and sends a damaged one there).

    Lines end at ``\\n``, ``\\r\\n`` or ``\\r`` and blank lines are skipped, as
    :func:`apest.io.logformats.textio.iter_lines` does; a line of
    :data:`~apest.io.logformats.textio.LINE_LIMIT` characters or more is one bad line.

    One buffer serves the whole file: the unfinished last line of a chunk moves to
    its front and the next read lands right after it, so no chunk is copied.
    """
    chunk_bytes = max(chunk_bytes, 64)
    long_head = 4 * LINE_LIMIT  # bytes that surely hold LINE_LIMIT characters
    most_pending = max(chunk_bytes, long_head)
    buf = bytearray(most_pending + chunk_bytes + 2)  # + a held \r + a final \n
    view = memoryview(buf)
    lineno = 1
    n_pending = 0  # buf[:n_pending]: the start of a line (\r already translated)
    held_cr = False  # the last read ended in \r: it may be half of a \r\n
    skipping: bytes | None = None  # head of an over-long line whose end is not read yet
    with open_binary(path) as fh:
        readinto = cast(io.BufferedIOBase, fh).readinto  # every open_binary file has it
        while True:
            pos = n_pending
            if held_cr:
                buf[pos] = 0x0D
                pos += 1
            got = readinto(view[pos : pos + chunk_bytes])
            eof = not got
            end = pos + got
            held_cr = not eof and buf[end - 1] == 0x0D
            if held_cr:
                end -= 1
            if buf.find(b"\r", n_pending, end) >= 0:
                data = bytes(buf[n_pending:end]).replace(b"\r\n", b"\n").replace(b"\r", b"\n")
                end = n_pending + len(data)
                buf[n_pending:end] = data
            start = 0
            if skipping is not None:  # then n_pending == 0
                cut = buf.find(b"\n", 0, end)
                if cut < 0 and not eof:
                    continue
                text = skipping.decode("utf-8", errors="replace")[:LINE_LIMIT]
                yield _empty([bad(lineno, text, _too_long())])
                lineno += 1
                skipping = None
                start = cut + 1 if cut >= 0 else end
            if eof and end > start and buf[end - 1] != 0x0A:
                buf[end] = 0x0A
                end += 1
            last = buf.rfind(b"\n", start, end)
            if last >= 0:
                chunk, n_lines = _parse(buf, start, last + 1, lineno)
                lineno += n_lines
                yield chunk
                start = last + 1
            n_pending = end - start
            if n_pending > most_pending:
                skipping, n_pending = bytes(buf[start : start + long_head]), 0
            elif n_pending:
                buf[:n_pending] = buf[start:end]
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
        np.zeros(0, np.bool_),
    )
