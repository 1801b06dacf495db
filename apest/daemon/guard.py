"""What may go out on the bus, and what the operator hears of the bus's faults.

:class:`OutputGuard` stands between the estimator's published frames and the bus
(docs/operations.md):

* **the listen window**: after the bus opens, nothing is sent for ``listen_s``,
  so another sender already on apest's output ids (a second apest) is heard
  before a single frame collides;
* **yielding an id**: a frame on one of apest's output ids that apest did not
  send makes apest stop sending on that id until that sender has been silent for
  :data:`YIELD_HOLD_S` plus up to :data:`YIELD_JITTER_S` at random (two
  instances that yielded together do not come back together);
* **outages**: every bus fault is counted, the first of an outage is logged
  (``bus_error``), then one line a minute while it lasts, and ``bus_recovered``
  once frames have gone out for :data:`BUS_RECOVERED_AFTER_S` without a fault.

Its times are the daemon's monotonic clock: a wall-clock step moves none of it.

>>> g = OutputGuard(log=None, channel="vcan0", listen_s=1.0, own_ids=[0x18FF2080])
>>> g.opened(10.0)
>>> g.allow({0x18FF2080: b"x"}, 10.5), g.held_frames
([], 1)
>>> g.allow({0x18FF2080: b"x"}, 11.5)
[(419373184, b'x')]
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Iterable
from typing import Any

from apest.config import Config
from apest.daemon.bus import BusFault

#: while a bus outage lasts, one ``bus_error`` line per this many seconds
BUS_LOG_EVERY_S = 60.0
#: an outage is over once frames have been sent this long without a fault (a bus that
#: passes some frames and refuses others, e.g. a full transmit queue, stays one outage)
BUS_RECOVERED_AFTER_S = 10.0
#: apest yields an output id for this long (plus up to YIELD_JITTER_S, at random) after
#: another sender's last frame on it
YIELD_HOLD_S = 10.0
YIELD_JITTER_S = 5.0


class OutputGuard:
    """The listen window, yielded output ids and the outage log (see the module doc)."""

    def __init__(
        self,
        log: Any,
        channel: str,
        listen_s: float,
        own_ids: Iterable[int],
        rng: random.Random | None = None,
    ) -> None:
        self.log = log
        self.channel = channel
        self.listen_s = listen_s
        self.own_ids = frozenset(own_ids)
        self._rng = rng or random.Random()
        self._send_after = math.inf  # no sending before this time (the listen window)
        self._yield_until: dict[int, float] = {}
        self.foreign_frames = 0
        self.held_frames = 0
        self.faults = 0
        #: the latest faults, logged or not (for tests and post-mortems)
        self.recent_faults: deque[BusFault] = deque(maxlen=32)
        self._outage_since: float | None = None
        self._outage_faults = 0
        self._outage_logged_at = -math.inf
        self._outage_unlogged = 0
        self._last_fault_t = -math.inf

    @classmethod
    def of(cls, log: Any, channel: str, config: Config, own_ids: Iterable[int]) -> OutputGuard:
        """The guard for a configuration: it listens 1.5 periods of its slowest output."""
        out = config.output
        slowest = 1.0 / min(out.estimate_rate_hz, out.status_rate_hz)
        return cls(log, channel, 1.5 * slowest, own_ids)

    def opened(self, now: float) -> None:
        """The bus is open for the first time: the listen window starts."""
        if self._send_after == math.inf:
            self._send_after = now + self.listen_s

    # -- another sender on apest's ids ---------------------------------------------------

    def foreign(self, can_id: int, now: float) -> None:
        """A frame on one of apest's output ids that apest did not send: yield the id."""
        self.foreign_frames += 1
        first = can_id not in self._yield_until
        self._yield_until[can_id] = now + YIELD_HOLD_S + self._rng.uniform(0.0, YIELD_JITTER_S)
        if first:
            self.log.error(
                "output_id_in_use",
                id=f"0x{can_id:08X}",
                channel=self.channel,
                foreign_frames=self.foreign_frames,
                note="another sender (a second apest?) transmits on this output id: apest "
                f"does not transmit on it until that sender has been silent for "
                f"{YIELD_HOLD_S:.0f} s; run one apest per bus, or give the other "
                "can.output_source_address another value",
            )

    def yielded(self, now: float) -> list[int]:
        """The output ids apest does not send on now."""
        return sorted(i for i, until in self._yield_until.items() if until > now)

    def allow(self, frames: dict[int, bytes], now: float) -> list[tuple[int, bytes]]:
        """Of a tick's frames, those that may go out now (the others are counted held)."""
        if now < self._send_after:
            self.held_frames += len(frames)
            return []
        if self._yield_until:
            for can_id in list(self._yield_until):
                if now >= self._yield_until[can_id]:
                    del self._yield_until[can_id]
                    self.log.info(
                        "output_id_released",
                        id=f"0x{can_id:08X}",
                        note="no other sender on it any more: apest transmits on it again",
                    )
            kept = [(i, d) for i, d in frames.items() if i not in self._yield_until]
            self.held_frames += len(frames) - len(kept)
            return kept
        return list(frames.items())

    # -- faults ------------------------------------------------------------------------

    def fault(self, fault: BusFault, now: float) -> None:
        """Count every fault; log the first of an outage, then one line a minute."""
        self.faults += 1
        self.recent_faults.append(fault)
        self._last_fault_t = now
        since = self._outage_since
        first = since is None
        if since is None:
            since = self._outage_since = now
            self._outage_faults = 0
        self._outage_faults += 1
        if not first and now - self._outage_logged_at < BUS_LOG_EVERY_S:
            self._outage_unlogged += 1
            return
        self.log.warning(
            "bus_error",
            op=fault.op,
            error=fault.error,
            retry_in_s=round(fault.retry_in_s, 3),
            count=self.faults,
            channel=self.channel,
            outage_s=round(now - since, 3),
            not_logged=self._outage_unlogged,
        )
        self._outage_logged_at = now
        self._outage_unlogged = 0

    def sent(self, now: float, reopened: int) -> None:
        """Frames went out without a fault: the end of an outage, once it has lasted."""
        if self._outage_since is not None and now - self._last_fault_t >= BUS_RECOVERED_AFTER_S:
            self.log.info(
                "bus_recovered",
                channel=self.channel,
                down_s=round(self._last_fault_t - self._outage_since, 3),
                faults=self._outage_faults,
                reopened=reopened,
            )
            self._outage_since = None
