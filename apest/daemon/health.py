"""The ``health`` report: cycle times and counters over the window since the last one.

The daemon logs one every :data:`HEALTH_EVERY_S` (and at once on SIGUSR1): how
many cycles and core ticks ran, the cycle durations' p50, p99 and maximum, and
how much every counter moved (frames by kind, decoding, bus faults, sent and
dropped frames, frames held back), plus the totals. docs/operations.md explains
each field.

>>> class Log:
...     def info(self, event, **kw): print(event, kw["ticks"], kw["sent"], kw["tick_ms_p99"])
>>> d = Durations()
>>> h = HealthReporter(Log(), d)
>>> h.start(0.0, {"sent": 0})
>>> for x in (0.001, 0.002, 0.004): d.add(x)
>>> h.report(600.0, {"sent": 30}, yielded=[])
health 3 30 4.0
"""

from __future__ import annotations

from typing import Any

from apest.daemon.bus import BusLink
from apest.daemon.clock import Durations
from apest.daemon.guard import OutputGuard
from apest.daemon.inbox import Inbox
from apest.engine import Engine

#: seconds between periodic ``health`` reports (SIGUSR1 asks for one at once)
HEALTH_EVERY_S = 600.0


class HealthReporter:
    """Logs ``health`` with what changed since the last report."""

    def __init__(self, log: Any, durations: Durations) -> None:
        self.log = log
        self.durations = durations
        self._mark: dict[str, Any] = {}
        self._mark_t = 0.0
        self._mark_n = 0

    def start(self, t: float, counts: dict[str, Any]) -> None:
        """The window starts at monotonic time ``t`` with these counters."""
        self._mark, self._mark_t, self._mark_n = counts, t, self.durations.count

    def report(self, t: float, counts: dict[str, Any], yielded: list[int]) -> None:
        """Log the window up to ``t`` and start the next one."""
        was, n0 = self._mark or counts, self._mark_n
        d = self.durations

        def ms(q: float) -> float:
            return round(1e3 * d.percentile(q, since=n0), 3)

        def delta(key: str) -> Any:
            a, b = counts[key], was.get(key, 0)
            if isinstance(a, dict):
                return {k: a[k] - (b.get(k, 0) if isinstance(b, dict) else 0) for k in a}
            return a - b

        self.log.info(
            "health",
            window_s=round(t - self._mark_t, 3),
            ticks=d.count - n0,
            tick_ms_p50=ms(0.5),
            tick_ms_p99=ms(0.99),
            tick_ms_max=ms(1.0),
            **{k: delta(k) for k in counts},
            yielded_ids=[f"0x{i:08X}" for i in yielded],
            totals={**counts, "ticks": d.count},
        )
        self.start(t, counts)


def health_counts(
    engine: Engine, inbox: Inbox, link: BusLink, guard: OutputGuard
) -> dict[str, Any]:
    """Every counter a ``health`` report shows (the report gives their change)."""
    c = engine.counters()
    return {
        "core_ticks": c.core_ticks,
        "overruns": engine.overruns,
        "late_frames": c.late_frames,
        "frames": inbox.counts(),
        "kernel_dropped": link.kernel_dropped,
        "decode": c.decode,
        "bus_errors": engine.bus_errors,
        "sent": link.sent,
        "send_dropped": link.send_dropped,
        "held_frames": guard.held_frames,
        "foreign_frames": guard.foreign_frames,
    }
