"""python-can's log readers, wrapped so that every line of a log is one Frame or one BadLine.

python-can parses; apest feeds its reader the file one line at a time through
an iterator of its own, and so knows which line each :class:`can.Message` came
from:

- a message answers the line the reader was given last;
- a line the reader asked past without yielding anything was skipped by it: the
  format's :meth:`Dialect.skipped` names it (``meta``, ``unsupported`` or ``malformed``);
- a line on which the reader raised is a ``malformed`` :class:`BadLine` naming
  the error, and a new reader, told the header settings the file made so far
  (:meth:`Dialect.prelude`), goes on at the next line.

Around the reader, a format's :class:`Dialect` answers the lines whose settings
apest keeps itself or that python-can would misread (:meth:`Dialect.pre`), and
turns each message into a frame (:meth:`Dialect.frame`) with apest's checks
(:func:`from_message`): data frames only (classic, or CAN FD of a valid length),
ids within 11/29 bits, as many bytes as the DLC says, a finite timestamp.

>>> import can
>>> class Csv(Dialect):
...     name = "can.CSVReader"
...     def open(self, lines): return can.CSVReader(lines)
...     def prelude(self): return ["header\\n"]  # CSVReader skips the first line unread
>>> lines = [(1, "1.5,0x123,0,0,0,1,AQ==\\n"), (2, "junk\\n"), (3, "2.5,0x7ff,0,0,0,0,\\n")]
>>> [getattr(x, "reason", x) for x in read_lines(lines, Csv())]  # doctest: +NORMALIZE_WHITESPACE
[Frame(t=1.5, channel='', can_id=291, extended=False, data=b'\\x01'),
 'can.CSVReader: ValueError: not enough values to unpack (expected 7, got 1)',
 Frame(t=2.5, channel='', can_id=2047, extended=False, data=b'')]
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Generator, Iterable, Iterator
from typing import TYPE_CHECKING, TextIO, cast

from apest.io.frames import Frame
from apest.io.logformats.records import (
    ERROR_FRAME,
    REMOTE,
    TEXT_LIMIT,
    BadLine,
    bad,
    classic_frame,
)

if TYPE_CHECKING:
    import can

_STANDARD, _EXTENDED = 1 << 11, 1 << 29

#: lines the reader may skip in a row before it is replaced by a new one, so that the
#: answers waiting for its next message (a file of nothing but comments) stay few
BACKLOG = 1024


def channel_number(channel: object) -> str:
    """Vector's 1-based channel number of python-can's 0-based one (ASC, BLF); else as is."""
    if type(channel) is int:
        return str(channel + 1)
    return str(channel or "")


def from_message(lineno: int, text: str, msg: can.Message, channel: str) -> Frame | BadLine:
    """A :class:`can.Message` as a frame, or a bad line when it is not a data frame.

    >>> import can
    >>> from_message(7, "x", can.Message(arbitration_id=0x123, is_extended_id=False, dlc=2,
    ...                                  data=b"\\x01"), "1").reason
    'DLC 2 but 1 data bytes'
    """
    if msg.is_error_frame:
        return bad(lineno, text, ERROR_FRAME)
    if msg.is_remote_frame:
        return bad(lineno, text, REMOTE)
    data = bytes(msg.data)
    size = len(data)
    fd = bool(msg.is_fd) or size > 8
    dlc = msg.dlc
    if fd:
        if dlc != size:
            return bad(lineno, text, f"CAN FD length {dlc} but {size} data bytes")
    elif dlc != size and not (dlc > 8 and size == 8):  # DLC 9..15: a classic frame's 8 bytes
        return bad(lineno, text, f"DLC {dlc} but {size} data bytes")
    t, ident, extended = msg.timestamp, msg.arbitration_id, bool(msg.is_extended_id)
    if type(t) is not float or type(ident) is not int:
        if not isinstance(t, float | int) or isinstance(t, bool) or not isinstance(ident, int):
            return bad(lineno, text, f"timestamp {t!r} or id {ident!r} is not a number")
        t, ident = float(t), int(ident)
    if not fd and t - t == 0.0 and 0 <= ident < (_EXTENDED if extended else _STANDARD):
        return Frame(t, channel, ident, extended, data)  # the common case: finite, in range
    return classic_frame(lineno, text, t, channel, ident, extended, data, fd)


class Dialect:
    """One python-can reader and what apest does around it; a new instance per file.

    The defaults fit a reader that needs nothing around it. A dialect that
    changes a setting the running reader was built with (in :meth:`pre`) sets
    :attr:`restart`: the line then goes to a new reader, built by :meth:`open`
    and told the settings by :meth:`prelude`.
    """

    #: the reader's name in reasons: ``can.ASCReader: ValueError: ...``
    name = "python-can"
    #: python-can loggers quieted while a file is read (it logs lines apest counts itself)
    loggers: tuple[str, ...] = ()
    #: set by :meth:`pre` when the running reader must be replaced before the line
    restart = False

    def open(self, lines: TextIO) -> Iterable[can.Message]:
        """A new python-can reader of ``lines`` (an iterator of text lines, not a file)."""
        raise NotImplementedError

    def prelude(self) -> list[str]:
        """Lines for a new reader before the file's next line: the settings so far."""
        return []

    def pre(self, lineno: int, line: str) -> str | BadLine:
        """The line to give the reader (as is, or mended), or apest's own answer for it."""
        return line

    def skipped(self, lineno: int, line: str) -> BadLine:
        """The answer for a line the reader skipped."""
        return bad(lineno, line, f"{self.name} skipped the line")

    def channel(self, msg: can.Message) -> str:
        """The frame's channel."""
        return channel_number(msg.channel)

    def frame(self, lineno: int, line: str, msg: can.Message) -> Frame | BadLine:
        """The answer for a line the reader read as ``msg``."""
        return from_message(lineno, line, msg, self.channel(msg))


class _Feeder:
    """The file's lines as one reader after another sees them, and the answers not yet given."""

    def __init__(self, items: Iterable[tuple[int, str] | BadLine], dialect: Dialect) -> None:
        self.items = iter(items)
        self.dialect = dialect
        self.out: deque[Frame | BadLine] = deque()
        #: the line the running reader was given last and has not answered
        self.pending: tuple[int, str] | None = None
        #: a line taken from the file for the next reader (the settings changed before it)
        self.pushed: tuple[int, str] | None = None
        self.ended = False

    def lines(self) -> Generator[str, None, None]:
        """One reader's lines: the prelude, then the file's until it ends or a new reader is due."""
        dialect, out = self.dialect, self.out
        dialect.restart = False
        yield from dialect.prelude()
        while True:
            if self.pending is not None:  # the reader asks for more: it skipped the last line
                out.append(dialect.skipped(*self.pending))
                self.pending = None
                if len(out) >= BACKLOG:
                    return
            item: tuple[int, str] | BadLine | None = self.pushed
            self.pushed = None
            if item is None:
                item = next(self.items, None)
                if item is None:
                    self.ended = True
                    return
            if isinstance(item, BadLine):  # undecodable, over-long, damaged stream
                out.append(item)
                continue
            fed = dialect.pre(*item)
            if dialect.restart:
                if isinstance(fed, BadLine):
                    out.append(fed)
                else:
                    self.pushed = item
                return
            if isinstance(fed, BadLine):
                out.append(fed)
                if len(out) >= BACKLOG:
                    return
                continue
            self.pending = item
            yield fed


class _Quiet(logging.Filter):
    """Drops python-can's warnings about single lines: apest reports those lines itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno > logging.WARNING


def read_lines(
    items: Iterable[tuple[int, str] | BadLine], dialect: Dialect
) -> Iterator[Frame | BadLine]:
    """Frames and bad lines of numbered lines, parsed by the dialect's python-can reader."""
    feeder = _Feeder(items, dialect)
    out = feeder.out
    quiet = _Quiet()
    loggers = [logging.getLogger(name) for name in dialect.loggers]
    for logger in loggers:
        logger.addFilter(quiet)
    stalled = 0
    try:
        while True:
            given, error = 0, ""
            lines = feeder.lines()
            reader: Iterator[can.Message] | None = None
            while True:
                try:
                    reader = reader or iter(dialect.open(cast(TextIO, lines)))
                    msg = next(reader)
                except StopIteration:
                    break
                except Exception as exc:  # python-can raises many kinds on bad lines
                    error = f"{dialect.name}: {type(exc).__name__}: {exc}"[:TEXT_LIMIT]
                    break
                while out:
                    given += 1
                    yield out.popleft()
                item = feeder.pending
                if item is None:  # a message from the prelude, not from the file
                    continue
                feeder.pending = None
                given += 1
                yield dialect.frame(item[0], item[1], msg)
            lines.close()
            if feeder.pending is not None:
                lineno, line = feeder.pending
                out.append(bad(lineno, line, error) if error else dialect.skipped(lineno, line))
                feeder.pending = None
            while out:
                given += 1
                yield out.popleft()
            if feeder.ended:
                return
            # a reader that keeps failing before the file's next line (its prelude, say)
            # must not stop the file: that line is then answered with its error
            stalled = stalled + 1 if given == 0 and not dialect.restart else 0
            if stalled >= 2:
                stuck = feeder.pushed or next(feeder.items, None)
                feeder.pushed, stalled = None, 0
                if stuck is None:
                    return
                if not isinstance(stuck, BadLine):
                    stuck = bad(stuck[0], stuck[1], error or f"{dialect.name} stopped early")
                yield stuck
    finally:
        for logger in loggers:
            logger.removeFilter(quiet)
