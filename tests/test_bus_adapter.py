"""apest.daemon.pycan against the installed python-can: the internals it relies on exist,
with the shapes it uses, on python-can's real ``SocketcanBus``.

The host has no ``AF_CAN``, so the bus's socket is a datagram Unix socket that accepts
the ``SOL_CAN_RAW`` options (the kernel's part), while the class, its constructor, its
filter logic, its ``recv`` and its frame format are python-can's own. A python-can
release that renames ``socket`` or ``_is_filtered``, reshapes ``dissect_can_frame`` or
changes what ``recv`` makes of a frame fails here.
"""

from __future__ import annotations

import inspect
import re
import socket
import struct
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from can.interfaces.socketcan import constants
from can.interfaces.socketcan import socketcan as sc
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.daemon import pycan
from apest.daemon.bus import BusLink
from apest.daemon.inbox import Inbox

ROOT = Path(__file__).resolve().parents[1]


class _KernelFilteredSocket(socket.socket):
    """A Unix datagram socket standing in for a raw CAN socket: it takes the CAN_RAW
    options (filters, FD frames, loopback) as the kernel would; the rest is real."""

    def setsockopt(self, level: int, option: int, value: Any, *rest: Any) -> None:
        if level == constants.SOL_CAN_RAW:
            return None
        return super().setsockopt(level, option, value, *rest)


@pytest.fixture
def socketcan_bus(monkeypatch: pytest.MonkeyPatch) -> Iterator[tuple[can.BusABC, socket.socket]]:
    """python-can's SocketcanBus on a stand-in socket, and the sending end of it."""
    sender, end = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock = _KernelFilteredSocket(socket.AF_UNIX, socket.SOCK_DGRAM, fileno=end.detach())
    monkeypatch.setattr(sc, "create_socket", lambda: sock)
    monkeypatch.setattr(sc, "bind_socket", lambda _sock, _channel: None)
    bus = can.Bus(
        interface="socketcan",
        channel="vcan-test",
        fd=True,
        can_filters=[{"can_id": 0, "can_mask": 0, "extended": True}],
    )
    try:
        yield bus, sender
    finally:
        bus.shutdown()
        sender.close()


def test_written_for_is_the_python_can_of_the_lock() -> None:
    """A new python-can in uv.lock fails here until the adapter has been checked against
    it (and WRITTEN_FOR says so)."""
    lock = (ROOT / "uv.lock").read_text()
    locked = re.search(r'name = "python-can"\nversion = "([^"]+)"', lock)
    assert locked is not None, "python-can is not in uv.lock"
    assert locked.group(1) == pycan.WRITTEN_FOR
    assert can.__version__ == pycan.WRITTEN_FOR, "the installed python-can is not the locked one"


def test_the_frame_dissector_is_python_cans_with_the_signature_used() -> None:
    dissect = pycan.frame_dissector()
    assert dissect is sc.dissect_can_frame
    assert list(inspect.signature(dissect).parameters) == ["frame"]
    msg = can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False)
    assert dissect(sc.build_can_frame(msg)) == (0x123, 2, 0, b"\x01\x02")


def test_the_kernel_socket_of_a_real_socketcan_bus(
    socketcan_bus: tuple[can.BusABC, socket.socket],
) -> None:
    bus, _sender = socketcan_bus
    assert type(bus).__module__ == pycan.SOCKETCAN_MODULE
    assert bus._is_filtered is True  # type: ignore[attr-defined]
    assert pycan.kernel_socket(bus) is bus.socket  # type: ignore[attr-defined]
    assert pycan.kernel_socket(can.Bus(interface="virtual", channel=uuid.uuid4().hex)) is None


def test_filters_python_can_applies_itself_keep_its_recv(monkeypatch: pytest.MonkeyPatch) -> None:
    """When the kernel refuses the filters python-can filters in Python (``_is_filtered``
    false): the socket then holds frames ``recv`` would drop, so apest does not read it."""
    sender, end = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    monkeypatch.setattr(sc, "create_socket", lambda: end)
    monkeypatch.setattr(sc, "bind_socket", lambda _sock, _channel: None)
    bus = can.Bus(
        interface="socketcan", channel="vcan-test", can_filters=[{"can_id": 1, "can_mask": 0x7FF}]
    )
    try:
        assert bus._is_filtered is False  # type: ignore[attr-defined]
        assert pycan.kernel_socket(bus) is None
    finally:
        bus.shutdown()
        sender.close()


def _classic(can_id: int, data: bytes, len8_dlc: int = 0) -> bytes:
    """struct can_frame; ``len8_dlc`` (9..15) is the DLC of an 8-byte frame beyond 8."""
    return struct.pack("=IBBBB8s", can_id, len(data), 0, 0, len8_dlc, data)


def _fd(can_id: int, length: int, data: bytes, flags: int) -> bytes:
    """struct canfd_frame with any length byte (the kernel's are DLC lengths; python-can
    rounds others up to the next)."""
    return struct.pack("=IBBBB64s", can_id, length, flags, 0, 0, data)


_frames = st.one_of(
    st.builds(
        lambda ext, i, d, l8: _classic(
            (i & 0x1FFFFFFF) | constants.CAN_EFF_FLAG if ext else i & 0x7FF,
            d,
            l8 if len(d) == 8 else 0,
        ),
        st.booleans(),
        st.integers(0, 0x1FFFFFFF),
        st.binary(max_size=8),
        st.sampled_from([0, 9, 12, 15]),
    ),
    st.builds(
        lambda i, n, d, f: _fd(i | constants.CAN_EFF_FLAG, n, d, f),
        st.integers(0, 0x1FFFFFFF),
        st.integers(0, 64),
        st.binary(min_size=64, max_size=64),
        st.sampled_from([0, constants.CANFD_BRS, constants.CANFD_ESI]),
    ),
    st.builds(
        lambda i, flag: _classic(i | flag, b""),
        st.integers(0, 0x7FF),
        st.sampled_from([constants.CAN_RTR_FLAG, constants.CAN_ERR_FLAG]),
    ),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(_frames, max_size=10))
def test_apest_reads_what_python_can_recv_returns(frames: list[bytes]) -> None:
    """The same frames through python-can's ``recv`` and through apest's read of the same
    bus's socket: the inboxes hold the same ids, data, flags and counts, and the DLC
    (len8_dlc included) is python-can's ``Message.dlc``."""
    mp = pytest.MonkeyPatch()
    sender, end = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock = _KernelFilteredSocket(socket.AF_UNIX, socket.SOCK_DGRAM, fileno=end.detach())
    mp.setattr(sc, "create_socket", lambda: sock)
    mp.setattr(sc, "bind_socket", lambda _sock, _channel: None)
    bus = can.Bus(interface="socketcan", channel="vcan-test", fd=True, can_filters=[])
    try:
        theirs, ours = Inbox(wall=lambda: 1.0), Inbox(wall=lambda: 1.0)
        dlcs = []
        for frame in frames:
            sender.send(frame)
        for _frame in frames:
            msg = bus.recv(0)
            assert msg is not None
            dlcs.append(msg.dlc)
            theirs.on_message_received(msg)
        assert [pycan.frame_dissector()(f)[1] for f in frames] == dlcs
        link = BusLink(lambda _f: bus, [], ours)
        assert link.open(0.0) is None
        assert link._raw is bus.socket  # type: ignore[attr-defined]
        for frame in frames:
            sender.send(frame)
        assert link.receive() == len(frames)
        want = [(i, d, e, fd) for _t, i, d, e, fd in theirs.drain()]
        got = [(i, d, e, fd) for _t, i, d, e, fd in ours.drain()]
        assert got == want
        assert ours.counts() == theirs.counts()
    finally:
        bus.shutdown()
        sender.close()
        mp.undo()
