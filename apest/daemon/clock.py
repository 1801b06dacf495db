"""The daemon's clocks and its tick-duration record.

Two clocks: the wall clock, which the kernel's receive stamps use (the tick rule
runs on those stamps, so a tick's deadline is on the same clock), and the
monotonic clock, for everything the daemon times itself (the watchdog, the
status and health reports, saves, the listen window), so a wall-clock step
moves none of that. :class:`Clock` gives both and can be replaced in tests.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Clock:
    """The wall clock (the receive stamps' clock) and the monotonic clock."""

    def __init__(
        self,
        wall: Callable[[], float] = time.time,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.wall = wall
        self.monotonic = monotonic


class Durations:
    """The last ``size`` tick durations (s) in a fixed ring, for percentiles."""

    def __init__(self, size: int = 65536) -> None:
        from array import array

        self._buf = array("d", bytes(8 * size))
        self._size = size
        self.count = 0
        self.max = 0.0

    def add(self, d: float) -> None:
        self._buf[self.count % self._size] = d
        self.count += 1
        if d > self.max:
            self.max = d

    def values(self) -> list[float]:
        n = min(self.count, self._size)
        return list(self._buf[:n])

    def since(self, count: int) -> list[float]:
        """The durations added after the ``count``-th (as many as the ring still holds).

        >>> d = Durations(4); [d.add(x) for x in (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)] and None
        >>> d.since(3), d.since(0), d.since(6)
        ([4.0, 5.0, 6.0], [3.0, 4.0, 5.0, 6.0], [])
        """
        first = max(count, self.count - self._size)
        return [self._buf[i % self._size] for i in range(first, self.count)]

    def percentile(self, q: float, since: int | None = None) -> float:
        """The ``q`` quantile (0..1) of the kept durations, or of those added after the
        ``since``-th (0.0 when there are none).

        >>> d = Durations(4); [d.add(x) for x in (4.0, 1.0, 3.0, 2.0, 5.0)] and None
        >>> d.percentile(0.5), d.max, d.percentile(1.0, since=3)
        (3.0, 5.0, 5.0)
        """
        vals = sorted(self.values() if since is None else self.since(since))
        if not vals:
            return 0.0
        return vals[min(len(vals) - 1, int(q * len(vals)))]
