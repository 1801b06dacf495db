"""The daemon's clock and its 100 Hz tick schedule.

The core gets one time base for frame arrivals and ticks: the wall clock read
once at start plus the monotonic time elapsed since, so it looks like epoch
seconds in logs but never jumps when NTP or the user sets the clock.

The schedule puts tick ``k`` at ``origin + k * dt`` (no accumulated drift) and
skips deadlines that already passed instead of catching up in a burst; each late
tick counts one overrun. It phase-locks to the wheel-speed frames: ``origin``
follows ``arrival + lock_offset`` with a small gain, so a tick runs a couple of
ms after the frames of a bus cycle are in and publishes them with little delay.
When the reference frames stop it keeps the last phase (free running).

>>> s = TickScheduler(dt=0.01, start=100.0, lock_offset=0.002)
>>> s.anchor(99.9981)           # a wheel-speed frame: lock 2 ms after it
>>> round(s.origin, 4)
100.0001
>>> round(s.advance(now=100.0003), 4)   # tick done in time: the next period
100.0101
>>> round(s.advance(now=100.0400), 4), s.overruns, s.skipped   # late: skip, no burst
(100.0401, 1, 2)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable


class Clock:
    """Epoch seconds at start plus monotonic seconds elapsed since."""

    def __init__(
        self, epoch: float | None = None, monotonic: Callable[[], float] = time.monotonic
    ) -> None:
        self._mono = monotonic
        self._m0 = monotonic()
        self._e0 = time.time() if epoch is None else epoch

    def now(self) -> float:
        return self._e0 + (self._mono() - self._m0)


class TickScheduler:
    """Drift-free deadlines, no burst catch-up, optional phase lock to a frame."""

    def __init__(
        self,
        dt: float,
        start: float,
        *,
        lock_offset: float = 0.002,
        gain: float = 0.1,
        lock_timeout: float = 0.5,
    ) -> None:
        self.dt = dt
        self.origin = start
        self.next = start
        self.lock_offset = lock_offset
        self.gain = gain
        self.lock_timeout = lock_timeout
        self.locked = False
        self.overruns = 0  #: ticks that ended after the following deadline
        self.skipped = 0  #: deadlines skipped because of them
        self._last_anchor = -math.inf

    def anchor(self, arrival: float) -> None:
        """A phase-reference frame arrived at ``arrival``: pull the grid towards it."""
        dt = self.dt
        err = (arrival + self.lock_offset - self.origin + 0.5 * dt) % dt - 0.5 * dt
        if not self.locked or abs(err) > 0.25 * dt:
            self.origin += err  # acquire (or re-acquire after a phase jump) at once
            self.locked = True
        else:
            self.origin += self.gain * err
        self._last_anchor = arrival

    def advance(self, now: float) -> float:
        """The tick due at :attr:`next` finished at ``now``; set and return the next deadline."""
        dt = self.dt
        if self.locked and now - self._last_anchor > self.lock_timeout:
            self.locked = False  # reference frames stopped: free-run on the last phase
        # the first grid point at least half a period after the last deadline (the
        # origin may have moved a little since)
        k = math.ceil((self.next + 0.5 * dt - self.origin) / dt)
        nxt = self.origin + k * dt
        if now > nxt:
            self.overruns += 1
            k2 = math.ceil((now - self.origin) / dt)
            self.skipped += k2 - k
            nxt = self.origin + k2 * dt
        self.next = nxt
        return nxt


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

    def percentile(self, q: float) -> float:
        """The ``q`` quantile (0..1) of the kept durations (0.0 when empty).

        >>> d = Durations(4); [d.add(x) for x in (4.0, 1.0, 3.0, 2.0, 5.0)] and None
        >>> d.percentile(0.5), d.max
        (3.0, 5.0)
        """
        vals = sorted(self.values())
        if not vals:
            return 0.0
        return vals[min(len(vals) - 1, int(q * len(vals)))]
