"""The replay's ticks: when they fall on the log's clock, and what one tick does.

Both replays (:mod:`apest.replay.streaming` frame by frame,
:mod:`apest.replay.bulk` in blocks) run their ticks by these rules, so a log
replays to the same estimates either way, and to the ones the live daemon gives.
Ticks run every ``dt`` on the log's own clock, at the middle of each 10 ms
period after the first frame; every frame stamped up to a tick's time is applied
before that tick. A gap longer than :data:`MAX_GAP_S` in the log lets the inputs
go stale (as they would on the bus) and then jumps ahead instead of ticking
through hours of silence.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TextIO

from apest.core.event import EventResult
from apest.engine import Engine
from apest.io.frames import format_line
from apest.replay.report import ReplayResult

#: a log gap longer than this (s) is jumped over after the inputs went stale
MAX_GAP_S = 1.0


@dataclass
class TickClock:
    """The replay's 10 ms ticks, on a grid set by the log's first frame.

    Ticks fall at ``base + k * dt``, ``base`` half a period after the first
    frame (which ticks nothing). A frame stamped after the next tick first runs
    the ticks before it; after a gap of more than :data:`MAX_GAP_S` the inputs go
    stale over ``stale_ticks`` ticks and the grid jumps to the frame. The fast
    replay applies the same rules to arrays (tests/test_fastreplay.py).

    >>> c = TickClock(0.01, 2)
    >>> c.ticks_before(1.0), [round(x, 3) for x in c.ticks_before(1.03)]
    ([], [1.005, 1.015, 1.025])
    """

    dt: float
    stale_ticks: int
    base: float = 0.0
    next_tick: float = math.inf
    k: int = 0  # ticks so far

    def start(self, t: float) -> None:
        """Set the grid by the log's first frame, stamped ``t`` (later frames: no-op)."""
        if self.next_tick == math.inf:
            self.base = t + 0.5 * self.dt
            self.next_tick = self.base

    def last_tick(self) -> float | None:
        """The tick after the log's last frame, counted; None if no frame came."""
        if self.next_tick == math.inf:
            return None
        self.k += 1
        return self.next_tick

    def ticks_before(self, t: float) -> list[float]:
        """The tick times a frame stamped ``t`` runs before it is applied."""
        self.start(t)
        if not t > self.next_tick:
            return []
        dt, base, next_tick, k = self.dt, self.base, self.next_tick, self.k
        ticks: list[float] = []
        if t - next_tick > MAX_GAP_S:
            for _ in range(self.stale_ticks):
                ticks.append(next_tick)
                k += 1
                next_tick = base + k * dt
            k += int((t - next_tick) / dt)
            next_tick = base + k * dt
        while next_tick < t:
            ticks.append(next_tick)
            k += 1
            next_tick = base + k * dt
        self.next_tick, self.k = next_tick, k
        return ticks


def tick_runner(
    engine: Engine,
    result: ReplayResult,
    out: TextIO | None,
    channel: str,
    on_event: Callable[[EventResult], None] | None,
    after: Callable[[], None] | None = None,
) -> Callable[[float], None]:
    """One replay tick: run the engine, keep its events, count and write what it published.

    Shared by the streaming and the bulk replay, so both publish alike.
    """
    tick, events = engine.tick, result.events

    def run_tick(at: float) -> None:
        evs, frames = tick(at)
        if evs:
            events.extend(evs)
            if on_event is not None:
                for e in evs:
                    on_event(e)
        if frames:
            result.published += len(frames)
            if out is not None:
                for can_id, data in frames:
                    out.write(format_line(at, channel, can_id, data) + "\n")
        if after is not None:
            after()

    return run_tick
