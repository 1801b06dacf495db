"""Vector ASC logs (CANoe, CANalyzer, python-can's ASCWriter), read line by line.

A classic frame is ``<time> <channel> <id>[x] Rx|Tx d <dlc> <bytes...> [extras]``
(``x`` marks a 29-bit id). The header says ``base hex|dec`` for ids and bytes and
``timestamps absolute|relative``: absolute times are seconds since the start of
the measurement and are kept as written (python-can's ASCReader does the
same); relative times are seconds since the previous event and are summed up.
``CANFD`` events are classic frames when their flags lack the EDL bit (0x1000),
else CAN FD; ``r`` frames are remote frames; ``ErrorFrame`` events are error
frames; every other line (header, comments, ``Start of measurement``,
statistics, J1939 transport events) is a ``meta`` :class:`BadLine`.

>>> lines = [(1, "base hex  timestamps absolute\\n"), (2, "0.5 1 18FF100Bx Rx d 2 0A 0B\\n")]
>>> [getattr(x, "reason", None) or x for x in parse_lines(lines)]
['meta: ASC header', Frame(t=0.5, channel='1', can_id=419368971, extended=True, data=b'\\n\\x0b')]
"""

from __future__ import annotations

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
from apest.io.logformats.textio import iter_lines, parse_numbered

_HEADER_WORDS = ("date", "base", "internal", "no", "begin", "end", "//", "version")
_EDL = 0x1000


class _State:
    """What the header said so far, and the running time for relative timestamps."""

    def __init__(self) -> None:
        self.base = 16
        self.relative = False
        self.clock = 0.0


def _digits(text: str) -> bool:
    return text.isascii() and text.isdigit()


def _number(text: str, base: int) -> int:
    if base == 16:
        if not is_hex(text):
            raise ValueError(f"bad hex number {text!r}")
    elif not _digits(text):
        raise ValueError(f"bad decimal number {text!r}")
    return int(text, base)


def _bytes(tokens: list[str], base: int) -> bytes:
    """Data bytes from their tokens; the common two-hex-digit case in one C call."""
    if base == 16 and all(len(b) == 2 for b in tokens):
        try:
            return bytes.fromhex("".join(tokens))
        except ValueError:
            raise ValueError(f"bad hex data {' '.join(tokens)!r}") from None
    values = [_number(b, base) for b in tokens]
    if any(v > 255 for v in values):
        raise ValueError(f"data byte above 255 in {' '.join(tokens)!r}")
    return bytes(values)


def _ident(text: str, base: int) -> tuple[int, bool]:
    if text[-1:] in ("x", "X"):
        return _number(text[:-1], base), True
    return _number(text, base), False


def _header(lineno: int, line: str, state: _State) -> BadLine:
    words = line.lower().split()
    if words[0] == "base" and len(words) >= 2:
        state.base = 10 if words[1] == "dec" else 16
        if "relative" in words[2:]:
            state.relative = True
        elif "absolute" in words[2:]:
            state.relative = False
    if words[0] == "begin":
        state.clock = 0.0
    if words[0] in _HEADER_WORDS or words[0].startswith("//"):
        return bad(lineno, line, meta("ASC header"))
    return bad(lineno, line, "not an ASC event: no timestamp")


def _classic(lineno: int, line: str, t: float, tokens: list[str], base: int) -> Frame | BadLine:
    # tokens: channel, id, direction, kind, [dlc, bytes...]
    channel, ident, kind = tokens[0], tokens[1], tokens[3].lower()
    can_id, extended = _ident(ident, base)
    if kind == "r":
        return bad(lineno, line, REMOTE)
    if kind != "d":
        return bad(lineno, line, f"unknown ASC frame kind {tokens[3]!r}")
    if len(tokens) < 5:
        return bad(lineno, line, "no DLC after 'd'")
    dlc = _number(tokens[4], base)
    count = min(dlc, 8)
    raw = tokens[5 : 5 + count]
    if len(raw) < count:
        return bad(lineno, line, f"DLC {dlc} but only {len(raw)} data bytes")
    return classic_frame(lineno, line, t, channel, can_id, extended, _bytes(raw, base))


def _canfd(lineno: int, line: str, t: float, tokens: list[str], base: int) -> Frame | BadLine:
    # tokens: CANFD, channel, direction, id, [name], brs, esi, dlc, length, bytes..., duration,
    # bit length, flags, ...
    if len(tokens) < 5:
        return bad(lineno, line, "truncated CANFD event")
    if tokens[3].lower() == "errorframe":
        return bad(lineno, line, ERROR_FRAME)
    channel = tokens[1]
    can_id, extended = _ident(tokens[3], base)
    rest = tokens[4:] if _digits(tokens[4]) else tokens[5:]  # skip a symbolic name
    if len(rest) < 4:
        return bad(lineno, line, "truncated CANFD event")
    length = int(rest[3]) if _digits(rest[3]) else -1
    if length < 0:
        return bad(lineno, line, f"bad CANFD data length {rest[3]!r}")
    raw = rest[4 : 4 + length]
    flags_at = 4 + length + 2
    if len(raw) < length:
        return bad(lineno, line, f"CANFD data length {length} but only {len(raw)} data bytes")
    if len(rest) <= flags_at or not is_hex(rest[flags_at]) or int(rest[flags_at], 16) & _EDL:
        return bad(lineno, line, CAN_FD)
    if length == 0 and _number(rest[2], 16) != 0:
        return bad(lineno, line, REMOTE)
    return classic_frame(lineno, line, t, channel, can_id, extended, _bytes(raw, base))


def parse_one(lineno: int, line: str, state: _State) -> Frame | BadLine:
    """One ASC line; ``state`` carries the header settings and the relative-time sum."""
    tokens = line.split()
    if not tokens:
        return bad(lineno, line, "blank line")
    try:
        t = parse_seconds(tokens[0])
    except ValueError:
        return _header(lineno, line, state)
    if state.relative:
        state.clock += t
        t = state.clock
    tokens = tokens[1:]
    if not tokens:
        return bad(lineno, line, "timestamp and nothing else")
    try:
        if tokens[0] == "CANFD":
            return _canfd(lineno, line, t, tokens, state.base)
        if not _digits(tokens[0]):
            return bad(lineno, line, meta(f"ASC event {tokens[0][:20]!r}"))
        if len(tokens) >= 2 and tokens[1].lower() == "errorframe":
            return bad(lineno, line, ERROR_FRAME)
        if len(tokens) < 4 or tokens[2] not in ("Rx", "Tx"):
            return bad(lineno, line, meta("ASC event that is not a CAN frame"))
        return _classic(lineno, line, t, tokens, state.base)
    except ValueError as exc:
        return bad(lineno, line, str(exc))


def parse_lines(lines: Iterable[tuple[int, str] | BadLine]) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered ASC lines."""
    return parse_numbered(lines, parse_one, _State())


def read(path: Path) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of an ASC file."""
    return parse_lines(iter_lines(path))
