"""The CAN bus link: open with kernel filters, receive in batches, send, recover.

The tick thread itself empties the socket at the start of each tick
(:meth:`BusLink.receive`: ``bus.recv(0)`` until nothing is waiting; for socketcan
the kernel socket read directly, see :func:`raw_socket`) instead of a python-can
Notifier thread waking for every frame (400 a second). Each frame's arrival time
comes from the interface's receive stamp (the kernel's, for socketcan), so it
does not matter that the frame is read up to a tick later. Figures:
``bench/daemon_load.py`` and docs/performance.md.

Each frame's time is its receive stamp as candump writes it, in microseconds
(:func:`apest.daemon.stamps.log_time`), so that a candump of the same bus holds
exactly the times the daemon used and replays to the same ticks (apest.tickrule,
docs/daemon.md).

A fault (``can.CanError`` or ``OSError`` on send or receive: interface down,
bus-off, transmit buffer full) is reported to the caller (who logs and counts
it) and retried with exponential backoff. A receive fault, or sends that keep
failing, close the bus and reopen it after the backoff, except where the socket
is still good: an interface that is merely down (``ENETDOWN``) or a full transmit
queue (``ENOBUFS``). The socket then stays bound, as candump's does, and not a
frame is missed when the link comes back. One failed send only drops that tick's
frames and holds sending back for the backoff. Nothing here touches the
estimator: learned estimates stay, and inputs that stop arriving go stale in the
core by themselves.
"""

from __future__ import annotations

import contextlib
import errno
import select
import socket
import struct
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from typing import Any

import can

from apest.daemon import pycan
from apest.daemon.inbox import Inbox
from apest.daemon.stamps import log_time
from apest.engine import Engine
from apest.io.codec import j1939_pgn

#: backoff after the first fault and its ceiling (s)
BACKOFF_MIN_S = 0.1
BACKOFF_MAX_S = 5.0
#: consecutive failed sends after which the bus is reopened
REOPEN_AFTER_SEND_FAILURES = 3
#: at most this many frames read per tick (a flood cannot hold the tick for long; the
#: rest waits in the socket's buffer, then the kernel drops them, counted by ``ip -s``)
RECEIVE_PER_TICK = 512

BusFactory = Callable[[list[dict[str, Any]]], can.BusABC]

# struct can_frame / canfd_frame (linux/can.h); apest.daemon.pycan splits them
_TIMESPEC = struct.Struct("@ll")  # SO_TIMESTAMPNS, which python-can turns on
_DROPS = struct.Struct("=I")  # SO_RXQ_OVFL: frames the kernel dropped for this socket
_CANFD_MTU = 72
_CAN_EFF_FLAG, _CAN_RTR_FLAG, _CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
# socket options of linux/socket.h (asm-generic) that Python's socket module lacks
SO_TIMESTAMPNS, SO_RCVBUFFORCE, SO_RXQ_OVFL = 35, 33, 40
#: the receive buffer asked for (bytes): about 5,000 frames, 12 s of the contract's
#: inputs, so a stalled daemon catches up instead of the kernel dropping its frames
#: (candump's -r in the VM tests is the same)
RCVBUF = 4 * 1024 * 1024
try:
    _ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_DROPS.size)
except AttributeError:  # pragma: no cover - not Linux
    _ANCILLARY = 0


#: errors after which the socket is still good: it is kept, not reopened
KEEP_SOCKET_ERRNOS = frozenset({errno.ENETDOWN, errno.ENOBUFS, errno.EAGAIN})


def keeps_socket(exc: BaseException) -> bool:
    """Whether the socket is still good after this error (see the module doc)."""
    code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
    if code is None and isinstance(exc.__cause__, OSError):
        code = exc.__cause__.errno
    return code in KEEP_SOCKET_ERRNOS


def raw_socket(bus: can.BusABC) -> socket.socket | None:
    """The kernel socket of a python-can socketcan bus whose filters the kernel applies
    (so every frame it holds is one python-can would return), else None
    (:func:`apest.daemon.pycan.kernel_socket`, the one place that knows python-can's
    attributes).

    :meth:`BusLink.receive` reads that socket itself: in the QEMU guest on vcan0,
    python-can's ``recv(0)`` took 213 us a frame (select, recvmsg, a ``can.Message``)
    and ``recvmsg(..., MSG_DONTWAIT)`` with ``struct`` 41 us, 5.2 times less
    (bench/_vm_recv.py, docs/performance.md); at 400 frames a second that is the
    largest single cost of the daemon outside the estimator.
    """
    return pycan.kernel_socket(bus)


def tune_socket(sock: socket.socket) -> None:
    """A large receive buffer (:data:`RCVBUF`; ``SO_RCVBUFFORCE`` where apest may, else
    as much as ``net.core.rmem_max`` allows) and the kernel's count of frames it
    dropped for the socket (``SO_RXQ_OVFL``). Best effort: refused options are left."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, RCVBUF)
    except OSError:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)


def input_filters(
    input_ids: Sequence[int],
    *,
    match_pgn: bool,
    source_address: int = -1,
    standard_ids: Collection[int] = (),
) -> list[dict[str, Any]]:
    """python-can ``can_filters`` that pass the input frames only.

    29-bit ids by exact id, or (``match_pgn``) by J1939 PGN whatever the priority,
    and the source address only when one is configured; the ids named in
    ``standard_ids`` are 11-bit ids, passed by exact id in the 11-bit space (a
    29-bit frame with the same number does not pass).

    >>> [hex(f["can_mask"]) for f in input_filters([0x18FF100B], match_pgn=True)]
    ['0x3ffff00']
    >>> input_filters([0x18FF100B], match_pgn=False)[0]["can_mask"] == 0x1FFFFFFF
    True
    >>> input_filters([0x4B0], match_pgn=True, standard_ids=[0x4B0])
    [{'can_id': 1200, 'can_mask': 2047, 'extended': False}]
    """
    filters: list[dict[str, Any]] = []
    seen: set[tuple[int, int, bool]] = set()
    std = list(standard_ids)
    for can_id in input_ids:
        extended = True
        if can_id in std:
            std.remove(can_id)  # a number listed twice is one 11-bit and one 29-bit id
            extended = False
            mask, value = 0x7FF, can_id
        elif match_pgn:
            pgn = j1939_pgn(can_id)
            mask = 0x3FFFF00 if (pgn >> 8) & 0xFF >= 0xF0 else 0x3FF0000
            value = pgn << 8
            if source_address >= 0:
                mask |= 0xFF
                value |= source_address
        else:
            mask, value = 0x1FFFFFFF, can_id
        if (value, mask, extended) not in seen:
            seen.add((value, mask, extended))
            filters.append({"can_id": value, "can_mask": mask, "extended": extended})
    return filters


def receive_filters(engine: Engine) -> list[dict[str, Any]]:
    """The daemon's ``can_filters``: its input messages (:func:`input_filters`), and
    apest's own output ids, so another sender on them is heard (apest's own frames do
    not come back to it)."""
    dec = engine.decoder
    filters = input_filters(
        dec.input_ids,
        match_pgn=dec.match_pgn,
        source_address=dec.source_address,
        standard_ids=dec.standard_ids,
    )
    own = [
        {"can_id": i, "can_mask": 0x1FFFFFFF, "extended": True} for i in engine.encoder.output_ids
    ]
    return filters + own


def python_can_factory(
    interface: str, channel: str, bitrate: int | None = None, **extra: Any
) -> BusFactory:
    """A factory opening ``can.Bus(interface=..., channel=..., can_filters=...)``."""

    def open_bus(filters: list[dict[str, Any]]) -> can.BusABC:
        kwargs: dict[str, Any] = dict(extra)
        if bitrate is not None:
            kwargs["bitrate"] = bitrate
        return can.Bus(interface=interface, channel=channel, can_filters=filters, **kwargs)

    return open_bus


@dataclass(frozen=True, slots=True)
class BusFault:
    """One fault for the caller to log: where, what, and when the retry is."""

    op: str  # "open" | "send" | "receive"
    error: str
    retry_in_s: float


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


class BusLink:
    """Owns the bus; every method runs on the tick thread."""

    def __init__(self, factory: BusFactory, filters: list[dict[str, Any]], inbox: Inbox) -> None:
        self._factory = factory
        self._filters = filters
        self._inbox = inbox
        self.bus: can.BusABC | None = None
        self._raw: socket.socket | None = None  # see raw_socket
        self._dissect: Any = None  # python-can's frame dissector, with _raw
        self._backoff = 0.0
        self._retry_at = 0.0  # reopen / resume sending not before this time
        self._send_failures = 0
        self.opened = 0  #: successful opens (1 after a clean start)
        self.sent = 0
        self.send_dropped = 0
        #: frames the kernel dropped for apest's socket (its buffer was full), as the
        #: socket counts them (SO_RXQ_OVFL, socketcan only)
        self.kernel_dropped = 0

    @property
    def is_open(self) -> bool:
        return self.bus is not None

    def _fault(self, op: str, exc: BaseException, now: float) -> BusFault:
        self._backoff = min(BACKOFF_MAX_S, max(BACKOFF_MIN_S, 2 * self._backoff))
        self._retry_at = now + self._backoff
        return BusFault(op, _describe(exc), self._backoff)

    def open(self, now: float) -> BusFault | None:
        """Open the bus and start receiving; a fault schedules the next attempt."""
        try:
            bus = self._factory(self._filters)
        except can.CanInterfaceNotImplementedError:
            raise  # a bad --interface: not a fault to retry
        except (can.CanError, OSError) as exc:
            return self._fault("open", exc, now)
        self.bus = bus
        sock = raw_socket(bus)
        if sock is not None:
            self.read_socket(sock)
        self.opened += 1
        self._send_failures = 0
        return None

    def read_socket(self, sock: socket.socket) -> None:
        """Receive from this kernel socket directly (see :func:`raw_socket`), tuned by
        :func:`tune_socket`, instead of through the bus's ``recv``."""
        tune_socket(sock)
        self._dissect = pycan.frame_dissector()
        self._raw = sock

    def close(self) -> None:
        self._raw = None
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None

    def receive(self, limit: int = RECEIVE_PER_TICK) -> int:
        """Read what the bus holds now, at most ``limit`` frames, into the inbox; a
        receive error is queued for :meth:`poll`. Returns the number of frames read."""
        bus = self.bus
        if bus is None:
            return 0
        if self._raw is not None:
            return self._receive_raw(self._raw, limit)
        recv = bus.recv
        deliver = self._inbox.on_message_received
        n = 0
        try:
            while n < limit:
                msg = recv(0)
                if msg is None:
                    break
                deliver(msg)
                n += 1
        except (can.CanError, OSError) as exc:
            self._inbox.queue_error(exc)
        return n

    def _receive_raw(self, sock: socket.socket, limit: int) -> int:
        """:meth:`receive` from a socketcan socket without python-can's ``recv`` (see
        raw_socket), each frame split by python-can's own dissector
        (:mod:`apest.daemon.pycan`): the same frames, stamps, flags and errors as its
        ``recv`` gives (tests/test_bus_adapter.py)."""
        put = self._inbox.put
        recvmsg = sock.recvmsg
        dissect = self._dissect
        n = 0
        try:
            while n < limit:
                try:
                    cf, anc, _flags, _addr = recvmsg(_CANFD_MTU, _ANCILLARY, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    break
                # the DLC (python-can's len8_dlc included) is not needed: apest decodes
                # the data bytes, which are python-can's Message.data
                can_id, _dlc, _fd_flags, data = dissect(cf)
                stamp = 0.0
                for _level, kind, value in anc:
                    if kind == SO_TIMESTAMPNS:
                        sec, nsec = _TIMESPEC.unpack_from(value)
                        stamp = log_time(sec, nsec // 1000)  # candump's microseconds
                    elif kind == SO_RXQ_OVFL:
                        self.kernel_dropped = _DROPS.unpack_from(value)[0]
                extended = bool(can_id & _CAN_EFF_FLAG)
                put(
                    stamp,
                    can_id & (0x1FFFFFFF if extended else 0x7FF),
                    data,
                    extended,
                    len(cf) == _CANFD_MTU,
                    bool(can_id & _CAN_ERR_FLAG),
                    bool(can_id & _CAN_RTR_FLAG),
                )
                n += 1
        except OSError as exc:  # as python-can words it (the interface went down, ...)
            err = can.CanOperationError(f"Error receiving: {exc.strerror}", exc.errno)
            self._inbox.queue_error(err)
        return n

    def wait(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for a frame to arrive (what arrives is queued)."""
        if timeout <= 0:
            return
        if self._raw is not None:
            with contextlib.suppress(OSError, ValueError):
                select.select([self._raw], [], [], timeout)
            return
        bus = self.bus
        if bus is None:
            return
        try:
            msg = bus.recv(timeout)
        except (can.CanError, OSError) as exc:
            self._inbox.queue_error(exc)
            return
        if msg is not None:
            self._inbox.on_message_received(msg)

    def poll(self, now: float) -> list[BusFault]:
        """Act on receive errors and reopen a closed bus when its backoff has passed."""
        faults: list[BusFault] = []
        errors = self._inbox.errors()
        if errors and self.bus is not None:
            faults.append(self._fault("receive", errors[-1], now))
            if not keeps_socket(errors[-1]):
                self.close()
        if self.bus is None and now >= self._retry_at:
            fault = self.open(now)
            if fault is not None:
                faults.append(fault)
        return faults

    def send(self, frames: Sequence[tuple[int, bytes]], now: float) -> BusFault | None:
        """Send this tick's frames; on a fault drop the rest and back off."""
        bus = self.bus
        if bus is None or not frames:
            self.send_dropped += len(frames)
            return None
        if now < self._retry_at:
            self.send_dropped += len(frames)
            return None
        for i, (can_id, data) in enumerate(frames):
            msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=True)
            try:
                bus.send(msg)
            except (can.CanError, OSError) as exc:
                self.send_dropped += len(frames) - i
                self._send_failures += 1
                fault = self._fault("send", exc, now)
                if self._send_failures >= REOPEN_AFTER_SEND_FAILURES and not keeps_socket(exc):
                    self.close()
                return fault
            self.sent += 1
        self._send_failures = 0
        self._backoff = 0.0
        return None
