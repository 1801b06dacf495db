"""The daemon's parts on their own: notify protocol, state file, filters, inbox, bus link."""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import socket
import uuid
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from apest.config import load_config, parse_config
from apest.daemon.bus import BusLink, input_filters, python_can_factory
from apest.daemon.inbox import Inbox
from apest.daemon.notify import SystemdNotifier, socket_address, watchdog_interval
from apest.daemon.state import StateFile, differing_parts, fingerprint, resolve_state_dir

# -- sd_notify -----------------------------------------------------------------------


def _receiver(abstract: bool, tmp_path: Path) -> tuple[socket.socket, str]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"apest-test-{uuid.uuid4().hex}"
        sock.bind("\0" + name)
        return sock, "@" + name
    path = str(tmp_path / "notify.sock")
    sock.bind(path)
    return sock, path


@pytest.mark.parametrize("abstract", [True, False])
def test_notify_datagrams(abstract: bool, tmp_path: Path) -> None:
    sock, addr = _receiver(abstract, tmp_path)
    sock.settimeout(5)
    try:
        n = SystemdNotifier(env={"NOTIFY_SOCKET": addr, "WATCHDOG_USEC": "3000000"})
        assert n.enabled and n.watchdog_s == 1.5
        assert n.ready("FL 0.4 bar\nsecond line")
        assert sock.recv(4096) == b"READY=1\nSTATUS=FL 0.4 bar second line"
        assert n.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
        n.close()
    finally:
        sock.close()


def test_notify_without_systemd_is_a_no_op() -> None:
    n = SystemdNotifier(env={})
    assert not n.enabled and n.watchdog_s is None
    assert not n.ready("x")


def test_notify_to_a_vanished_socket_is_not_fatal(tmp_path: Path) -> None:
    n = SystemdNotifier(env={"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert not n.watchdog()
    assert n.failures == 1


def test_watchdog_interval_rules() -> None:
    assert socket_address("@x") == "\0x"
    assert watchdog_interval({}, 1) is None
    assert watchdog_interval({"WATCHDOG_USEC": "0"}, 1) is None
    assert watchdog_interval({"WATCHDOG_USEC": "junk"}, 1) is None
    assert watchdog_interval({"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}, 1) == 0.5


# -- state file ----------------------------------------------------------------------

WHEELS = {"FL": {"estimate": 0.42, "count": 7.0, "var": 0.001, "implausible": 0.0}}


def test_state_round_trip_and_atomic_write(tmp_path: Path) -> None:
    f = StateFile(tmp_path)
    f.save(WHEELS, "abc")
    f.save(WHEELS, "abc")  # over an existing file
    assert [p.name for p in tmp_path.iterdir()] == ["state.json"]  # no temp files left
    res = f.load("abc")
    assert res.outcome == "restored" and res.wheels == WHEELS and res.saved_at


def test_absent_state(tmp_path: Path) -> None:
    assert StateFile(tmp_path).load("abc").outcome == "absent"


@pytest.mark.parametrize(
    ("content", "kind"),
    [
        (b"{not json", "corrupt"),
        (b"\xff\xfe", "corrupt"),
        (b"[1, 2]", "corrupt"),
        (
            json.dumps({"schema": 1, "fingerprint": "abc", "wheels": {"FL": {"count": 1}}}),
            "corrupt",
        ),
        (
            json.dumps({"schema": 1, "fingerprint": "abc", "wheels": {"FL": {"estimate": "x"}}}),
            "corrupt",
        ),
        (json.dumps({"schema": 99, "fingerprint": "abc", "wheels": WHEELS}), "foreign"),
        (json.dumps({"schema": 1, "fingerprint": "other", "wheels": WHEELS}), "foreign"),
    ],
)
def test_bad_state_is_moved_aside(tmp_path: Path, content: bytes | str, kind: str) -> None:
    path = tmp_path / "state.json"
    data = content.encode() if isinstance(content, str) else content
    path.write_bytes(data)
    res = StateFile(tmp_path).load("abc")
    assert res.outcome == kind
    assert res.moved_to is not None and res.moved_to.name.startswith(f"state.json.{kind}-")
    assert res.moved_to.read_bytes() == data  # kept, for a post-mortem
    assert not path.exists()


def test_two_bad_files_in_one_second_both_kept(tmp_path: Path) -> None:
    f = StateFile(tmp_path)
    for _ in range(2):
        (tmp_path / "state.json").write_text("junk")
        assert f.load("abc").outcome == "corrupt"
    assert len(list(tmp_path.glob("state.json.corrupt-*"))) == 2


def test_fingerprint_follows_what_learning_depends_on() -> None:
    base = load_config()
    assert fingerprint(base) == fingerprint(load_config())
    rate = parse_config("[output]\nestimate_rate_hz = 5\n[daemon]\nsave_interval_s = 1\n")
    assert fingerprint(rate) == fingerprint(base)  # publishing is not learning
    kd = parse_config("[estimator.filter]\nkd = 0.3\n")
    assert fingerprint(kd) != fingerprint(base)
    assert differing_parts(base, kd) == ["estimator"]
    swapped = parse_config(
        '[wheels.FL]\nspeed = "EBS_WheelSpeeds.WheelSpeedFR"\n'
        '[wheels.FR]\nspeed = "EBS_WheelSpeeds.WheelSpeedFL"\n'
    )
    assert "wheels" in differing_parts(base, swapped)
    thesis = load_config(profile="thesis")
    assert fingerprint(thesis) != fingerprint(base)


def test_state_dir_precedence(tmp_path: Path) -> None:
    cfg = load_config()
    env = {"STATE_DIRECTORY": "/var/lib/apest:/var/lib/other"}
    assert resolve_state_dir("/x", cfg, env) == Path("/x")
    assert resolve_state_dir(None, cfg, env) == Path("/var/lib/apest")
    assert resolve_state_dir(None, cfg, {}) == Path("/var/lib/apest")
    env = {"STATE_DIRECTORY": "/run/sd"}
    assert resolve_state_dir(None, cfg, env) == Path("/run/sd")
    with_dir = dataclasses.replace(
        cfg, daemon=dataclasses.replace(cfg.daemon, state_dir="st"), base_dir=tmp_path
    )
    assert resolve_state_dir(None, with_dir, env) == tmp_path / "st"


# -- filters and inbox ---------------------------------------------------------------


def _passes(filters: list[dict[str, int]], can_id: int) -> bool:
    return any(can_id & f["can_mask"] == f["can_id"] & f["can_mask"] for f in filters)


def test_filters_by_id() -> None:
    f = input_filters([0x18FF100B, 0x18FF110B], match_pgn=False)
    assert _passes(f, 0x18FF100B) and _passes(f, 0x18FF110B)
    assert not _passes(f, 0x1CFF100B)  # another priority is another id
    assert not _passes(f, 0x18FF2080)


def test_filters_by_pgn_with_and_without_source() -> None:
    f = input_filters([0x18FF100B], match_pgn=True)
    assert _passes(f, 0x1CFF100B) and _passes(f, 0x18FF1022)
    assert not _passes(f, 0x18FF110B)
    f = input_filters([0x18FF100B], match_pgn=True, source_address=0x0B)
    assert _passes(f, 0x0CFF100B) and not _passes(f, 0x18FF1022)
    pdu1 = input_filters([0x18EA0B22], match_pgn=True)  # destination byte ignored
    assert _passes(pdu1, 0x18EAFF22) and not _passes(pdu1, 0x18EB0B22)


def test_inbox_keeps_the_receive_stamp_as_candump_writes_it() -> None:
    """The frame's time is its own stamp in whole microseconds (never when it was read):
    the value a candump of the bus gives back; a frame without one gets the clock's."""
    box = Inbox(wall=lambda: 1000.0000004)
    for stamp in (999.9900004, 900.0, 0.0):
        box.on_message_received(can.Message(arbitration_id=1, timestamp=stamp))
    got = [t for t, _i, _d, _e, _fd in box.drain()]
    assert got == [float("999.990000"), 900.0, 1000.0]


def test_inbox_queues_and_bounds() -> None:
    box = Inbox(maxlen=3)
    for i in range(5):
        box.on_message_received(can.Message(arbitration_id=i, data=bytes([i]), timestamp=i + 1))
    box.on_message_received(can.Message(arbitration_id=9, is_error_frame=True))
    got = box.drain()
    assert [(t, i) for t, i, _d, _e, _fd in got] == [(3.0, 2), (4.0, 3), (5.0, 4)]
    assert box.dropped == 2 and box.ignored == 1 and box.drain() == []


@given(st.integers(0, 2**33), st.integers(0, 999_999))  # to the year 2242: N < 2**53
def test_a_kernel_stamp_becomes_the_float_a_log_reader_parses(sec: int, usec: int) -> None:
    from apest.daemon.stamps import log_time
    from apest.io.frames import format_line, parse_line

    t = log_time(sec, usec)
    assert t == float(f"{sec}.{usec:06d}")
    assert parse_line(format_line(t, "can0", 0x18FF100B, b"")).t == t


def test_link_receives_in_batches_up_to_its_limit() -> None:
    """The tick thread reads what the bus holds, at most ``limit`` frames per call, in
    order, and the rest stays on the bus for the next tick."""
    channel = "apest-batch-" + uuid.uuid4().hex[:8]
    box = Inbox()
    link = BusLink(python_can_factory("virtual", channel), [], box)
    sender = can.Bus(interface="virtual", channel=channel)
    try:
        assert link.open(0.0) is None
        for i in range(7):
            sender.send(can.Message(arbitration_id=0x100 + i, data=bytes([i])))
        assert link.receive(limit=5) == 5
        assert link.receive(limit=5) == 2
        assert link.receive(limit=5) == 0
        assert [i for _t, i, _d, _e, _fd in box.drain()] == [0x100 + i for i in range(7)]
    finally:
        sender.shutdown()
        link.close()


def _failing_factory(code: int, opened: list[int]) -> Any:
    class Failing(can.BusABC):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__(channel="failing")

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            raise can.CanOperationError(f"{os.strerror(code)} [Error Code {code}]", code)

    def factory(_filters: list[dict[str, object]]) -> can.BusABC:
        opened.append(1)
        return Failing()

    return factory


def test_a_receive_error_on_the_tick_thread_closes_and_reopens_the_bus() -> None:
    opened: list[int] = []
    box = Inbox()
    link = BusLink(_failing_factory(errno.ENODEV, opened), [], box)
    assert link.open(0.0) is None
    assert link.receive() == 0  # the error is queued, not raised
    (fault,) = link.poll(10.0)
    assert fault.op == "receive" and "No such device" in fault.error
    assert not link.is_open and len(opened) == 1
    assert link.poll(10.0 + fault.retry_in_s) == [] and link.is_open and len(opened) == 2


def test_an_interface_that_is_only_down_keeps_its_socket() -> None:
    """ENETDOWN: the socket stays bound, as candump's does, so no frame is missed when
    the link comes back (a reopen would lose what arrives before it)."""
    opened: list[int] = []
    link = BusLink(_failing_factory(errno.ENETDOWN, opened), [], Inbox())
    assert link.open(0.0) is None
    link.receive()
    (fault,) = link.poll(10.0)
    assert "Network is down" in fault.error
    assert link.is_open and len(opened) == 1


_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


@given(
    st.lists(
        st.tuples(
            st.booleans(),  # extended
            st.integers(0, 0x1FFFFFFF),
            st.sampled_from(["data", "fd", "remote", "error"]),
            st.binary(max_size=64),
        ),
        max_size=12,
    )
)
def test_socketcan_read_without_python_can_gives_what_python_can_gives(
    frames: list[tuple[bool, int, str, bytes]],
) -> None:
    """BusLink's own socketcan read (bus.raw_socket, python-can's dissector) against
    python-can's frame format: each frame as python-can builds it for the kernel comes
    out with the id, data, flags and counters python-can's Message says; a closed
    socket is a queued receive fault."""
    from can.interfaces.socketcan.socketcan import build_can_frame

    from apest.daemon import bus as busmod

    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    box = Inbox(wall=lambda: 7.0)
    link = BusLink(lambda _f: can.Bus(interface="virtual", channel=uuid.uuid4().hex), [], box)
    link.open(0.0)
    link.read_socket(b)  # as open does for a kernel-filtered socketcan bus
    want = []
    try:
        for extended, ident, kind, payload in frames:
            ident &= 0x1FFFFFFF if extended else 0x7FF
            fd = kind == "fd"
            size = max(n for n in _FD_LENGTHS if n <= len(payload)) if fd else len(payload[:8])
            msg = can.Message(
                arbitration_id=ident,
                is_extended_id=extended,
                is_fd=fd,
                is_remote_frame=kind == "remote",
                is_error_frame=kind == "error",
                data=payload[:size] if kind in ("data", "fd") else b"",
                check=False,
            )
            a.send(build_can_frame(msg))
            if kind in ("data", "fd"):
                want.append((ident, bytes(msg.data), extended, fd))
        assert link.receive() == len(frames)
        got = [(i, d, e, fd) for t, i, d, e, fd in box.drain() if t == 7.0]
        assert got == want
        assert box.remote_frames == sum(k == "remote" for _e, _i, k, _p in frames)
        assert box.error_frames == sum(k == "error" for _e, _i, k, _p in frames)
        b.close()
        assert link.receive() == 0
        (fault,) = link.poll(1.0)
        assert fault.op == "receive" and fault.error.startswith(
            "CanOperationError: Error receiving"
        )
    finally:
        a.close()
        b.close()
        link.close()
    assert busmod.raw_socket(can.Bus(interface="virtual", channel="x")) is None


# -- the ticker's wake-up ------------------------------------------------------------


@pytest.mark.parametrize("grace_s", [0.002, 0.05])
def test_the_ticker_wakes_once_a_tick(grace_s: float) -> None:
    """A grace shorter than a period less the lock offset: the clock runs every tick,
    so the loop sleeps until the next tick's deadline as the last wheel-speed frame
    predicts it, without waking for that frame; the default grace: the frame closes
    the tick, so the loop wakes just before it is expected and waits for it."""
    from apest.daemon.clock import Clock
    from apest.daemon.ticker import EARLY_S, Ticker
    from apest.engine import Engine

    engine = Engine(load_config())
    offset, dt = engine.rule.offset, engine.rule.dt
    now = [100.0]
    inbox = Inbox(wall=lambda: now[0])
    ticker = Ticker(
        engine,
        inbox,
        Clock(wall=lambda: now[0], monotonic=lambda: now[0]),
        own_ids=frozenset(engine.encoder.output_ids),
        on_foreign=lambda _i, _t: None,
        log=None,
        grace_s=grace_s,
    )
    assert ticker.wake() == (None, True)  # no frame yet: wait for one
    inbox.put(100.0, 0x18FF100B, bytes(8), True, False)  # the wheel speeds: the anchor
    assert ticker.cycle().ticks == 0
    wake, listen = ticker.wake()
    if grace_s > 0.005:
        assert listen and wake == pytest.approx(100.0 + dt - EARLY_S)
        return
    assert not listen and wake == pytest.approx(100.0 + offset + grace_s)  # this tick's
    now[0] = wake
    assert ticker.cycle().ticks == 1  # run by the clock
    wake, listen = ticker.wake()
    assert not listen and wake == pytest.approx(100.0 + dt + offset + grace_s)  # the next
