"""Received frames with their receive stamps, queued for the tick thread.

The bus link (:meth:`apest.daemon.bus.BusLink.receive`, or any python-can
listener, e.g. a Notifier's thread) calls :meth:`Inbox.put` or
:meth:`Inbox.on_message_received`; that only appends ``(stamp, id, data,
extended, fd)`` to a deque (appends and pops are atomic in CPython). The stamp is
the interface's own receive stamp (the kernel's for socketcan) in whole
microseconds, as candump writes it (:func:`apest.daemon.bus.message_time`), never
the moment the daemon read the frame: the tick rule runs on it, so a candump of
the bus replays to the daemon's very ticks. A frame without a stamp gets the
clock's time when it is queued. The tick thread drains the queue
(:meth:`Inbox.drain`), so decoding and the core run on one thread, in arrival
order, exactly as in replay. Receive errors are queued too; the bus link acts on
them.

Frames that are not data are counted by kind and never queued: error frames
(socketcan delivers them to every socket) and remote frames. CAN FD frames are
queued with their flag (the bus is opened with FD frames on): the decoder
decodes them where the DBC declares the message CAN FD and counts them as
``fd_mismatch`` elsewhere, so an FD frame on a classic input id is counted
instead of being dropped by the kernel without a trace, and never decoded.

>>> box = Inbox()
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

from apest.daemon.stamps import message_time

#: one received frame: (receive stamp, arbitration id, data, extended id, CAN FD)
Received = tuple[float, int, bytes, bool, bool]

#: a stalled tick thread keeps the newest frames only (about 10 s of the contract's inputs)
MAX_QUEUED = 4096


class Inbox(can.Listener):
    """Thread-safe hand-over of received frames and receive errors."""

    def __init__(self, wall: Callable[[], float] = time.time, maxlen: int = MAX_QUEUED) -> None:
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
        stamp = message_time(msg.timestamp) if msg.timestamp > 0 else 0.0
        self.put(stamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_fd)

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
        ``stamp`` is its receive stamp in whole microseconds (0: none, the clock's now).

        >>> box = Inbox(wall=lambda: 100.0000004)
        >>> box.put(99.99, 0x18FF100B, bytes(8), True, False)
        >>> box.put(0.0, 0x18FF100B, bytes(8), True, False)
        >>> box.put(0.0, 0x1, b"", False, False, remote=True)
        >>> [(t, hex(i)) for t, i, _d, _e, _fd in box.drain()], box.remote_frames
        ([(99.99, '0x18ff100b'), (100.0, '0x18ff100b')], 1)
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
        if not stamp > 0.0:
            stamp = message_time(self._wall())
        self._frames.append((stamp, can_id, data, extended, fd))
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
