"""Receive stamps as candump writes them: whole microseconds, parsed back to one double.

The tick rule (apest.tickrule) runs on the frames' receive stamps. The daemon
takes each stamp exactly as candump writes it into a log, and as the replay's
readers parse it back, so that a candump of the bus holds the very times the
daemon used: its replay runs the same ticks on the same times.
"""

from __future__ import annotations


def log_time(sec: int, usec: int) -> float:
    """A receive stamp as ``float`` of candump's ``(sec.usec)`` text gives it.

    ``N / 10**6`` of the stamp as one integer number of microseconds (below 2**53)
    is the correctly rounded double of that decimal, the very value the replay's
    log readers parse (apest.io.bulkcandump), so a recording replays to the daemon's
    own times.

    >>> log_time(1700000000, 123456) == float("1700000000.123456")
    True
    """
    return (sec * 1_000_000 + usec) / 1e6


def message_time(stamp: float) -> float:
    """A python-can receive stamp rounded as its candump-format log writer writes it.

    >>> message_time(1700000000.1234564999)
    1700000000.123456
    """
    return float(f"{stamp:.6f}")
