"""Received frames, stamped on arrival and queued for the tick thread.

The bus link (:meth:`apest.daemon.bus.BusLink.receive`, or any python-can
listener, e.g. a Notifier's thread) calls :meth:`Inbox.on_message_received`; that
only appends ``(arrival time, id, data, extended, fd)`` to a deque (appends and
pops are atomic in CPython). The arrival time is the daemon's clock now, minus
the age of the interface's own receive stamp (the kernel's for socketcan), so
reading the frame late does not jitter the samples. The tick thread drains it
(:meth:`Inbox.drain`) at the start of each tick, so decoding and the core run
on one thread, in arrival order, exactly as in replay. Receive errors are queued
too; the bus link acts on them.

Frames that are not data are counted by kind and never queued: error frames
(socketcan delivers them to every socket) and remote frames. CAN FD frames are
queued with their flag (the bus is opened with FD frames on): the decoder
decodes them where the DBC declares the message CAN FD and counts them as
``fd_mismatch`` elsewhere, so an FD frame on a classic input id is counted
instead of being dropped by the kernel without a trace, and never decoded.

>>> box = Inbox(lambda: 5.0)
>>> box.on_message_received(can.Message(arbitration_id=0x18FF100B, data=bytes(8)))
>>> box.on_message_received(can.Message(arbitration_id=0x18FF100B, data=bytes(12), is_fd=True))
>>> box.on_message_received(can.Message(arbitration_id=0x4, is_error_frame=True))
>>> box.received, box.fd_frames, box.error_frames, box.ignored
(2, 1, 1, 1)
>>> [fd for _t, _id, _data, _ext, fd in box.drain()]
[False, True]
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import can

#: one received frame: (arrival time, arbitration id, data, extended id, CAN FD)
Received = tuple[float, int, bytes, bool, bool]

#: a stalled tick thread keeps the newest frames only (about 10 s of the contract's inputs)
MAX_QUEUED = 4096
#: a receive stamp older than this (s) is not believed (the wall clock was stepped)
MAX_AGE_S = 0.05


class Inbox(can.Listener):
    """Thread-safe hand-over of received frames and receive errors."""

    def __init__(
        self,
        now: Callable[[], float],
        maxlen: int = MAX_QUEUED,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self._now = now
        self._wall = wall
        self._frames: deque[Received] = deque(maxlen=maxlen)
        self._errors: deque[Exception] = deque(maxlen=16)
        self._maxlen = maxlen
        self.received = 0
        self.dropped = 0  #: frames pushed out unprocessed because the queue was full
        self.error_frames = 0  #: error frames (bus errors the controller reports)
        self.remote_frames = 0  #: remote (RTR) frames: no data
        self.fd_frames = 0  #: CAN FD frames received (queued; the decoder checks them)

    @property
    def ignored(self) -> int:
        """Frames that were not data frames (error, remote)."""
        return self.error_frames + self.remote_frames

    def counts(self) -> dict[str, int]:
        """The counters, for the operations log."""
        return {
            "received": self.received,
            "queue_dropped": self.dropped,
            "error_frames": self.error_frames,
            "remote_frames": self.remote_frames,
            "fd_frames": self.fd_frames,
        }

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.error_frames += 1
            return
        if msg.is_remote_frame:
            self.remote_frames += 1
            return
        self.put(msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd)

    def put(
        self,
        stamp: float,
        can_id: int,
        data: bytes,
        extended: bool,
        fd: bool,
        error: bool = False,
        remote: bool = False,
    ) -> None:
        """One received frame, without a ``can.Message`` (the bus link's socketcan read):
        ``stamp`` is the interface's receive stamp (0: none).

        >>> box = Inbox(lambda: 5.0, wall=lambda: 100.0)
        >>> box.put(99.99, 0x18FF100B, bytes(8), True, False)
        >>> box.put(0.0, 0x1, b"", False, False, remote=True)
        >>> [(round(t, 3), hex(i)) for t, i, _d, _e, _fd in box.drain()], box.remote_frames
        ([(4.99, '0x18ff100b')], 1)
        """
        if error:
            self.error_frames += 1
            return
        if remote:
            self.remote_frames += 1
            return
        if fd:
            self.fd_frames += 1
        if len(self._frames) == self._maxlen:
            self.dropped += 1
        now = self._now()
        if stamp > 0.0:
            # the interface's receive stamp (the kernel's, for socketcan) is wall-clock
            # time: use only its age, so reading the frame late does not shift the
            # sample while a clock step cannot (the age is clamped)
            now -= min(MAX_AGE_S, max(0.0, self._wall() - stamp))
        self._frames.append((now, can_id, data, extended, fd))
        self.received += 1

    def on_error(self, exc: Exception) -> None:
        """A receive error on a listener's thread: queue it and slow the failing reader
        down (it retries)."""
        self._errors.append(exc)
        time.sleep(0.05)

    def queue_error(self, exc: Exception) -> None:
        """A receive error on the tick thread: queue it for the bus link, no delay."""
        self._errors.append(exc)

    def drain(self) -> list[Received]:
        """Everything received so far, oldest first."""
        out: list[Received] = []
        pop = self._frames.popleft
        for _ in range(len(self._frames)):
            try:
                out.append(pop())
            except IndexError:  # pragma: no cover - only this thread pops
                break
        return out

    def errors(self) -> list[Exception]:
        """The receive errors queued since the last call."""
        out: list[Exception] = []
        while self._errors:
            out.append(self._errors.popleft())
        return out
