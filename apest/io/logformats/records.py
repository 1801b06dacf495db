"""What log readers yield besides frames: :class:`BadLine`, and the checks every reader shares.

Every non-empty line (or binary record) of a log becomes exactly one
:class:`~apest.io.frames.Frame` or one :class:`BadLine`, so counters add up. A
:class:`BadLine` says why, and its :attr:`BadLine.category` sorts the reasons:

- ``"meta"``: file structure (headers, comments, markers, bus statistics); nothing lost;
- ``"unsupported"``: real traffic that carries no data (remote and error frames);
- ``"malformed"``: everything else (garbage, truncated lines, bad hex, ids out of range).

>>> BadLine(3, "// a comment", meta("comment")).category
'meta'
>>> classic_frame(1, "", 0.5, "1", 0x123, False, b"\\x01")
Frame(t=0.5, channel='1', can_id=291, extended=False, data=b'\\x01')
>>> classic_frame(1, "", 0.5, "1", 0x123, False, bytes(12), fd=True).fd
True
>>> classic_frame(2, "x", 0.5, "1", 0x800, False, b"").reason
'id 0x800 is more than 11 bits'
"""

from __future__ import annotations

import math
from typing import NamedTuple

from apest.io.frames import Frame, fd_length_problem

#: :attr:`BadLine.reason` texts for the frames that carry no data
REMOTE = "remote frame (carries no data)"
ERROR_FRAME = "error frame (bus error report, not data)"
_UNSUPPORTED = (REMOTE, ERROR_FRAME)
_META_PREFIX = "meta: "

#: lines are cut to this many characters in :attr:`BadLine.text`
TEXT_LIMIT = 200


class BadLine(NamedTuple):
    """A line that could not be read: where, what, and why."""

    lineno: int
    text: str
    reason: str

    @property
    def category(self) -> str:
        """``"meta"``, ``"unsupported"`` or ``"malformed"`` (see the module docstring)."""
        if self.reason.startswith(_META_PREFIX):
            return "meta"
        if self.reason.startswith(_UNSUPPORTED):
            return "unsupported"
        return "malformed"


def meta(what: str) -> str:
    """The reason text for a structural (non-frame) line: ``meta("comment")``."""
    return _META_PREFIX + what


def bad(lineno: int, text: str, reason: str) -> BadLine:
    """A :class:`BadLine` with the text cut to :data:`TEXT_LIMIT` and the newline dropped."""
    return BadLine(lineno, text.rstrip("\r\n")[:TEXT_LIMIT], reason)


def classic_frame(
    lineno: int,
    text: str,
    t: float,
    channel: str,
    can_id: int,
    extended: bool,
    data: bytes,
    fd: bool = False,
) -> Frame | BadLine:
    """A :class:`Frame` if the fields make a CAN data frame (classic, or CAN FD with
    ``fd``), else a :class:`BadLine`."""
    if not math.isfinite(t):
        return bad(lineno, text, f"timestamp {t!r} is not a finite number")
    if can_id < 0 or can_id >= (1 << 29 if extended else 1 << 11):
        bits = 29 if extended else 11
        return bad(lineno, text, f"id {can_id:#x} is more than {bits} bits")
    if fd:
        if (problem := fd_length_problem(len(data))) is not None:
            return bad(lineno, text, problem)
        return Frame(t, channel, can_id, extended, bytes(data), True)
    if len(data) > 8:
        return bad(lineno, text, f"{len(data)} data bytes: more than classic CAN's 8")
    return Frame(t, channel, can_id, extended, bytes(data))
