"""What a replay does with each core tick: keep its events, count and write what it published.

When the core ticks is the tick rule's to say (:mod:`apest.tickrule`, run by the
engine for both replays and for the live daemon); this is what a replay does
with the ticks: the same for the streaming and the bulk replay, so both publish
alike.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import TextIO

from apest.core.event import EventResult
from apest.engine import Published, Tick
from apest.io.frames import format_line
from apest.replay.report import ReplayResult


class TickSink:
    """Takes a replay's core ticks: their events into the result, their frames to ``out``."""

    def __init__(
        self,
        result: ReplayResult,
        out: TextIO | None,
        channel: str,
        on_event: Callable[[EventResult], None] | None = None,
        after: Callable[[], None] | None = None,
    ) -> None:
        self.result = result
        self.out = out
        self.channel = channel
        self.on_event = on_event
        self.after = after

    def events(self, evs: list[EventResult]) -> None:
        if evs:
            self.result.events.extend(evs)
            if self.on_event is not None:
                for e in evs:
                    self.on_event(e)

    def frames(self, t: float, frames: list[Published]) -> None:
        """Count a tick's frames and write them."""
        if frames:
            self.result.published += len(frames)
            self.write(t, frames)

    def write(self, t: float, frames: list[Published]) -> None:
        """Write a tick's frames (stamped with the tick's time), if there is an output."""
        if frames and self.out is not None:
            channel = self.channel
            self.out.writelines(
                format_line(t, channel, can_id, data) + "\n" for can_id, data in frames
            )

    def take(self, ticks: Iterable[Tick]) -> None:
        for tick in ticks:
            self.events(tick.events)
            self.frames(tick.t, tick.frames)
            if self.after is not None:
                self.after()
