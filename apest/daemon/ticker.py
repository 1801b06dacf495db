"""The daemon's cycle: received frames into the engine with their stamps, then what to send.

The shell only moves messages: every frame the bus link read goes to
:meth:`apest.engine.Engine.feed` with its receive stamp, in arrival order, and
the tick rule (apest.tickrule) decides from the stamps which core ticks that
runs: a tick runs once the first input frame stamped after it is in, which is
also when a replay of the bus runs it. While the bus carries frames, every tick
is run so, and the daemon computes exactly what a replay of a candump of the bus
computes, whatever the machine's load (``apest replay --verify``). Only when the
frames stop does the daemon's own clock run the ticks still owed
(:meth:`apest.engine.Engine.due`), once the grace has passed: long enough for
any frame stamped before them to have come in. *When* a cycle runs is the
daemon's scheduling; *what* it computes depends on the frames and their stamps.

* **catch-up**: a cycle that comes late (the machine stalled) finds several bus
  cycles queued and feeds them in order: the core runs each missed tick, by the
  same rule; only the newest frame per id of those ticks is sent, so the bus
  sees no burst;
* **late frames**: the grace is how long after a tick's time a frame stamped
  before it may still be on its way through the kernel when the frames stop. A
  frame that comes later than that would have gone before that tick in a replay
  (the rule counts it, :attr:`apest.tickrule.TickRule.late`); the ticker then
  doubles the grace, up to :data:`GRACE_MAX_S`, and says so (``frames_late``);
* **idle**: while no wheel-speed frame comes the core stops (the rule's idle);
  the ticker still sends the last estimates (stale by then) and the status at
  their rates, on the monotonic clock, so a receiver sees apest alive;
* **stamps on another clock**: an interface whose receive stamps do not read the
  wall clock (a device's own counter) is followed by the smallest difference
  between the wall clock and the stamps seen in the last seconds, so the
  deadlines fall right on any interface. A difference under
  :data:`OTHER_CLOCK_S` is the time frames take to be read, not another clock,
  and is not followed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from apest.core.event import EventResult
from apest.daemon.clock import Clock
from apest.daemon.inbox import Inbox
from apest.engine import Engine, Tick

#: the grace at start (s): five periods of silence before the daemon's clock runs a tick
GRACE_S = 0.05
#: the grace grows up to this (s) if frames come later than it
GRACE_MAX_S = 1.0
#: the daemon wakes this long (s) before the next wheel-speed frame is expected
EARLY_S = 0.001
#: the stamps' offset from the wall clock is the smallest seen over this long (s)
OFFSET_WINDOW_S = 2.0
#: stamps this far (s) from the wall clock come from another clock
OTHER_CLOCK_S = 0.5


@dataclass
class Cycle:
    """What one cycle gave: the braking events that ended, the frames to send (the
    newest per id, in the order of the tick that sent it last), the core ticks run."""

    events: list[EventResult] = field(default_factory=list)
    frames: dict[int, bytes] = field(default_factory=dict)
    ticks: int = 0


class Ticker:
    """Feeds the engine and collects what it publishes (see the module doc)."""

    def __init__(
        self,
        engine: Engine,
        inbox: Inbox,
        clock: Clock,
        *,
        own_ids: frozenset[int],
        on_foreign: Callable[[int, float], None],
        log: Any,
        grace_s: float = GRACE_S,
    ) -> None:
        self.engine = engine
        self.inbox = inbox
        self.clock = clock
        self.own_ids = own_ids
        self.on_foreign = on_foreign
        self.log = log
        self.grace = grace_s
        self.dt = engine.config.estimator.dt
        #: wall clock minus stamp: the smallest of this window and of the one before
        self._offset = 0.0
        self._window_min = math.inf
        self._prev_min = math.inf
        self._window_end = -math.inf
        self._wall_mono = math.nan  # wall minus monotonic: a change is a wall-clock step
        self._late_seen = 0
        self._every_estimate_s = 0.0
        self._every_status_s = 0.0
        self._status_id = engine.encoder.output_ids[-1]
        self.last_estimate = -math.inf  # monotonic time of the last estimate frames
        self.last_status = -math.inf
        self.configure()

    def configure(self) -> None:
        """Take the engine's (possibly reloaded) publishing rates and ids."""
        out = self.engine.config.output
        self._every_estimate_s = 1.0 / out.estimate_rate_hz
        self._every_status_s = 1.0 / out.status_rate_hz
        self._status_id = self.engine.encoder.output_ids[-1]

    def stamp_now(self, wall: float) -> float:
        """The stamps' clock now."""
        return wall - self._offset

    def deadline(self) -> float | None:
        """When (the wall clock) the daemon's clock runs the next core tick if no frame
        comes; None while the core idles."""
        d = self.engine.deadline(self.grace)
        return None if d is None else d + self._offset

    def next_frame(self) -> float | None:
        """When (the wall clock) the next wheel-speed frame is expected, a little early;
        None if none is (before the first, or idle)."""
        rule = self.engine.rule
        if rule.pending() is None or rule.last_anchor == -math.inf:
            return None
        return rule.last_anchor + self.dt - EARLY_S + self._offset

    def wake(self) -> tuple[float | None, bool]:
        """When (the wall clock) the loop next wakes, and whether it then waits on the
        bus for a frame (True) or runs at once what has come and is due (False).

        One wake-up per tick: while a tick's deadline (its wheel-speed frame's stamp
        plus the lock offset and the grace) falls before the next wheel-speed frame (a
        grace shorter than a period less the offset), the daemon's clock runs every
        tick; the loop then sleeps
        until the next tick's deadline as the last anchor predicts it, and reads the
        whole bus cycle at once, instead of also waking for its wheel-speed frame.
        Otherwise (the default grace) the frame closes the tick: the loop sleeps until
        just before the frame is expected, then waits for it. ``(None, True)``: no
        frame is expected (before the first, or idle); wait for one, up to the
        deadline if there is one."""
        due = self.deadline()
        soon = self.next_frame()
        if soon is None:
            return None, True
        rule = self.engine.rule
        if rule.offset + self.grace < self.dt - EARLY_S:
            predicted = soon + EARLY_S + rule.offset + self.grace
            return (predicted if due is None else min(due, predicted)), False
        return (soon if due is None else min(due, soon)), True

    def cycle(self, drained: bool = True) -> Cycle:
        """Feed what was received, run the ticks that are due, and say what to send.

        ``drained``: the bus link read everything the socket held. If it did not (a
        flood, or the daemon far behind), no tick is run on the clock: the frames still
        queued may belong before it."""
        wall, mono = self.clock.wall(), self.clock.monotonic()
        out = Cycle()
        engine = self.engine
        feed, own = engine.feed, self.own_ids
        low = math.inf
        for stamp, can_id, data, extended, fd in self.inbox.drain():
            if extended and can_id in own:  # another sender on apest's output ids
                self.on_foreign(can_id, mono)
                continue
            low = min(low, wall - stamp)
            ticks = feed(can_id, data, stamp, extended, fd)
            if ticks:
                self._take(ticks, out, wall - stamp, mono)
        self._follow_stamps(low, wall, mono)
        now = self.stamp_now(wall)
        ticks = engine.due(now, self.grace) if drained else None
        if ticks:
            self._take(ticks, out, now - ticks[0].t - self.grace, mono)
        if engine.rule.late > self._late_seen:
            self._late(engine.rule.late - self._late_seen)
        if engine.deadline(self.grace) is None:
            self._idle(out, wall, mono)
        return out

    def _take(self, ticks: list[Tick], out: Cycle, behind: float, mono: float) -> None:
        """Collect the ticks that the frame read ``behind`` s after it came in closed (or,
        without frames, that came due ``behind`` s ago)."""
        frames = out.frames
        if behind > self.dt:  # over a period late: the daemon fell behind the bus
            self.engine.overruns += len(ticks)
        for tick in ticks:
            out.ticks += 1
            if tick.events:
                out.events.extend(tick.events)
            if tick.frames:
                for can_id, data in tick.frames:
                    frames.pop(can_id, None)  # keep the send order of the newest tick
                    frames[can_id] = data
                    if can_id == self._status_id:
                        self.last_status = mono
                    else:
                        self.last_estimate = mono

    def _idle(self, out: Cycle, wall: float, mono: float) -> None:
        """The core idles: repeat the estimates and the status at their rates."""
        engine = self.engine
        if mono - self.last_estimate >= self._every_estimate_s:
            for can_id, data in engine.estimate_frames():
                out.frames[can_id] = data
            self.last_estimate = mono
        if mono - self.last_status >= self._every_status_s:
            can_id, data = engine.status_frame(self.stamp_now(wall) - engine.resample_delay)
            out.frames[can_id] = data
            self.last_status = mono

    def _follow_stamps(self, low: float, wall: float, mono: float) -> None:
        step = wall - mono
        if abs(step - self._wall_mono) > OTHER_CLOCK_S:  # the wall clock was set: frames
            self._window_min = self._prev_min = math.inf  # queued before it mislead
            low = math.inf
        self._wall_mono = step
        if low < self._window_min:
            self._window_min = low
        if mono >= self._window_end:
            self._prev_min, self._window_min = self._window_min, math.inf
            self._window_end = mono + OFFSET_WINDOW_S
        best = min(self._window_min, self._prev_min)
        if best < math.inf:
            self._offset = best if abs(best) > OTHER_CLOCK_S else 0.0

    def _late(self, n: int) -> None:
        self._late_seen = self.engine.rule.late
        before = self.grace
        self.grace = min(GRACE_MAX_S, 2 * self.grace)
        self.log.warning(
            "frames_late",
            frames=n,
            total=self._late_seen,
            grace_ms=round(1e3 * self.grace, 3),
            was_ms=round(1e3 * before, 3),
            note="input frames came in later than the grace after the bus went quiet, after "
            "this daemon had run the ticks they belong to, so a replay of the bus differs "
            "there; the grace was doubled",
        )
