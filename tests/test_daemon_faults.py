"""The daemon when things go wrong: bad state files, reloads, bus faults, bad config."""

from __future__ import annotations

import errno
import json
import os
import threading
from pathlib import Path
from typing import Any

import can
import pytest
from test_daemon_support import Recorder, decode_estimates, running_daemon, wait_for

from apest.config import load_config, parse_config
from apest.daemon.bus import python_can_factory
from apest.daemon.service import Daemon, DaemonError, DaemonOptions

WHEELS = ("FL", "FR", "RL", "RR")
LEARNED = {
    w: {"estimate": 0.5 + 0.01 * i, "count": 9.0, "var": 0.0004, "implausible": 0.0}
    for i, w in enumerate(WHEELS)
}


def first_estimates(state_dir: Path, **kwargs: Any) -> tuple[dict[str, Any], Any]:
    """Start a daemon, return its first estimate frame per wheel and its log."""
    with running_daemon(state_dir, **kwargs) as run:
        rec = Recorder(run.channel)
        try:
            wait_for(lambda: len(decode_estimates(rec.snapshot())["RR"]) >= 1, what="estimates")
        finally:
            rec.close()
    est = decode_estimates(rec.snapshot())
    return {w: est[w][0] for w in WHEELS}, run.log


def write_state(state_dir: Path, fp: str, wheels: Any = None, schema: int = 1) -> Path:
    state_dir.mkdir(parents=True, exist_ok=True)
    path = state_dir / "state.json"
    doc = {"schema": schema, "fingerprint": fp, "wheels": wheels or LEARNED}
    path.write_text(json.dumps(doc))
    return path


def test_restores_a_saved_state(tmp_path: Path) -> None:
    from apest.daemon.state import fingerprint

    write_state(tmp_path, fingerprint(load_config()))
    first, log = first_estimates(tmp_path)
    assert first["FL"]["ObservationCount"] == 9
    assert first["RR"]["ApplicationPressure"] == pytest.approx(0.53)
    assert log.events("state_restored")[0]["wheels"]["FL"]["n"] == 9


def test_corrupt_state_is_moved_aside_and_defaults_used(tmp_path: Path) -> None:
    (tmp_path / "state.json").write_text('{"schema": 1, "wheels": {"FL": ')  # torn write
    first, log = first_estimates(tmp_path)
    aside = list(tmp_path.glob("state.json.corrupt-*"))
    assert len(aside) == 1 and aside[0].read_text().startswith('{"schema"')
    warn = log.events("state_moved_aside")[0]
    assert warn["kind"] == "corrupt" and warn["moved_to"] == str(aside[0])
    initial = load_config().estimator.filter.initial_bar
    for w in WHEELS:
        assert first[w]["ObservationCount"] == 0
        assert first[w]["ApplicationPressure"] == pytest.approx(initial)
    # and the fresh state was saved over it on exit
    assert json.loads((tmp_path / "state.json").read_text())["wheels"]["FL"]["count"] == 0


def test_state_of_another_configuration_is_foreign(tmp_path: Path) -> None:
    from apest.daemon.state import fingerprint

    other = parse_config("[estimator.filter]\nkd = 0.5\n")
    write_state(tmp_path, fingerprint(other))
    first, log = first_estimates(tmp_path)
    assert len(list(tmp_path.glob("state.json.foreign-*"))) == 1
    assert log.events("state_moved_aside")[0]["kind"] == "foreign"
    assert first["FL"]["ObservationCount"] == 0


def test_wrong_schema_is_foreign(tmp_path: Path) -> None:
    from apest.daemon.state import fingerprint

    write_state(tmp_path, fingerprint(load_config()), schema=0)
    _first, log = first_estimates(tmp_path)
    assert log.events("state_moved_aside")[0]["kind"] == "foreign"


def test_periodic_save(tmp_path: Path) -> None:
    cfg = parse_config("[daemon]\nsave_interval_s = 0.2\n")
    with running_daemon(tmp_path, config=cfg) as run:
        wait_for(lambda: len(run.log.events("state_saved")) >= 2, what="two saves")
    assert {e["why"] for e in run.log.events("state_saved")} == {"interval", "exit"}


# -- SIGHUP --------------------------------------------------------------------------


def test_reload_applies_publishing_changes_and_keeps_the_state(tmp_path: Path) -> None:
    from apest.daemon.state import fingerprint

    conf = tmp_path / "apest.toml"
    conf.write_text("[output]\nestimate_rate_hz = 10\n")
    write_state(tmp_path / "st", fingerprint(load_config(conf)))
    with running_daemon(tmp_path / "st", config=load_config(conf), config_path=conf) as run:
        d = run.daemon
        learned = d.engine
        conf.write_text("[output]\nestimate_rate_hz = 2\n")
        d.request_reload()
        wait_for(lambda: "config_reloaded" in run.log.names(), what="reload")
        assert d.config.output.estimate_rate_hz == 2
        assert d.engine is learned  # learned state, windows and counters carried over
        assert d.engine.wheels[0].filter.count == 9
        conf.write_text("[estimator.filter]\nkd = 0.5\n")
        d.request_reload()
        wait_for(lambda: "reload_refused" in run.log.names(), what="refusal")
        refused = run.log.events("reload_refused")[0]
        assert refused["changed"] == ["estimator"] and "restart" in refused["reason"]
        assert d.config.output.estimate_rate_hz == 2  # the running config stays
        conf.write_text("[output]\nestimate_rate_hz = -1\n")
        d.request_reload()
        wait_for(lambda: len(run.log.events("reload_refused")) == 2, what="second refusal")
        assert "estimate_rate_hz" in run.log.events("reload_refused")[1]["reason"]


# -- bus faults ----------------------------------------------------------------------


class FlakyBus(can.BusABC):  # type: ignore[misc]
    """A virtual bus whose send fails with ``code`` while ``failing`` is set."""

    def __init__(self, channel: str, failing: threading.Event, code: int = 105, **kw: Any) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, **kw)
        self._failing = failing
        self._code = code
        self.channel_info = f"flaky {channel}"
        super().__init__(channel=channel, **kw)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._failing.is_set():
            text = os.strerror(self._code)
            raise can.CanOperationError(f"{text} [Error Code {self._code}]", self._code)
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._inner.recv(timeout), False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


@pytest.mark.parametrize(
    ("code", "reopens"),
    [(errno.EIO, True), (errno.ENOBUFS, False)],  # a full transmit queue keeps its socket
)
def test_send_faults_are_counted_retried_and_keep_the_estimates(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: int, reopens: bool
) -> None:
    from apest.daemon import guard
    from apest.daemon.state import fingerprint

    monkeypatch.setattr(guard, "BUS_RECOVERED_AFTER_S", 1.0)

    write_state(tmp_path, fingerprint(load_config()))
    failing = threading.Event()
    opened: list[str] = []

    def factory(filters: list[dict[str, Any]]) -> can.BusABC:
        opened.append("open")
        return FlakyBus(run_channel[0], failing, code, can_filters=filters)

    run_channel = ["apest-flaky-" + tmp_path.name]
    with running_daemon(tmp_path, channel=run_channel[0], bus_factory=factory) as run:
        rec = Recorder(run.channel)
        try:
            wait_for(lambda: len(decode_estimates(rec.snapshot())["FL"]) >= 2, what="frames")
            failing.set()
            wait_for(lambda: run.daemon.engine.bus_errors >= 4, what="bus errors")
            failing.clear()
            n = len(rec.snapshot())
            wait_for(lambda: len(rec.snapshot()) > n + 10, what="sending resumed")
            wait_for(lambda: "bus_recovered" in run.log.names(), what="recovery logged")
        finally:
            rec.close()
    errors = run.log.events("bus_error")
    # one line for the outage (a line a minute if it lasted), every fault counted
    assert len(errors) == 1 and errors[0]["op"] == "send" and str(code) in errors[0]["error"]
    assert run.daemon.engine.bus_errors >= 4
    faults = list(run.daemon.guard.recent_faults)
    retries = [f.retry_in_s for f in faults[:3]]
    assert retries == sorted(retries) and retries[0] < retries[-1]  # exponential backoff
    # repeated send failures reopen the bus, unless the socket is still good
    assert (len(opened) >= 2) is reopens, opened
    (recovered,) = run.log.events("bus_recovered")
    assert recovered["faults"] == len(faults) and (recovered["reopened"] >= 1) is reopens
    est = decode_estimates(rec.snapshot())["FL"]
    assert est[-1]["ObservationCount"] == 9  # learned estimates kept
    assert est[-1]["ApplicationPressure"] == pytest.approx(0.5)


def test_receive_fault_reopens_the_bus(tmp_path: Path) -> None:
    attempts: list[int] = []
    channel = "apest-rx-" + tmp_path.name
    inner = python_can_factory("virtual", channel)

    class RxFails(can.BusABC):  # type: ignore[misc]
        def __init__(self, filters: list[dict[str, Any]]) -> None:
            self._inner = inner(filters)
            self.channel_info = "rx fails"
            self.failed = False
            super().__init__(channel=channel)

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            self._inner.send(msg, timeout)

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            if not self.failed and len(attempts) == 1:  # the interface went away
                self.failed = True
                raise can.CanOperationError("No such device [Error Code 19]", errno.ENODEV)
            return self._inner.recv(timeout), False

        def shutdown(self) -> None:
            self._inner.shutdown()
            super().shutdown()

    def factory(filters: list[dict[str, Any]]) -> can.BusABC:
        attempts.append(1)
        if len(attempts) == 2:
            raise can.CanInitializationError("interface still down")
        return RxFails(filters)

    with running_daemon(tmp_path, channel=channel, bus_factory=factory) as run:
        wait_for(lambda: len(attempts) >= 3 and run.daemon.link.is_open, what="reopened")
    ops = [f.op for f in run.daemon.guard.recent_faults]
    assert ops[:2] == ["receive", "open"]
    assert [e["op"] for e in run.log.events("bus_error")] == ["receive"]  # one per outage
    assert run.daemon.engine.bus_errors >= 2


def test_bus_down_at_start_retries_until_ready(tmp_path: Path) -> None:
    tries: list[int] = []
    channel = "apest-late-" + tmp_path.name

    def factory(filters: list[dict[str, Any]]) -> can.BusABC:
        tries.append(1)
        if len(tries) < 3:
            raise OSError(19, "No such device")
        return can.Bus(interface="virtual", channel=channel, can_filters=filters)

    with running_daemon(tmp_path, channel=channel, bus_factory=factory) as run:
        assert run.daemon.ready.is_set()
    assert [f.op for f in run.daemon.guard.recent_faults] == ["open", "open"]
    assert [e["op"] for e in run.log.events("bus_error")] == ["open"]


# -- configuration refused at start --------------------------------------------------


def test_transmitting_on_an_input_id_is_refused(tmp_path: Path) -> None:
    cfg = parse_config('[inputs]\nroad_slope = "APEST_EstimateFL.ApplicationPressure"\n')
    with pytest.raises(DaemonError, match="0x18FF2080"):
        Daemon(DaemonOptions(interface="virtual", state_dir=str(tmp_path)), config=cfg)


def test_unusable_state_dir_is_refused(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(DaemonError, match="state directory"):
        Daemon(DaemonOptions(interface="virtual", state_dir=str(blocker / "sub")))


# -- the daemon's cycle runs the tick rule on the frames' stamps ----------------------


class FakeClock:
    """The daemon's two clocks, set by the test."""

    def __init__(self, wall: float) -> None:
        self.t = wall
        self.mono = 0.0

    def wall(self) -> float:
        return self.t

    def monotonic(self) -> float:
        return self.mono


def _daemon(tmp_path: Path, clock: FakeClock) -> Daemon:
    from apest.daemon.clock import Clock

    return Daemon(
        DaemonOptions(interface="virtual", state_dir=str(tmp_path)),
        config=load_config(),
        clock=Clock(clock.wall, clock.monotonic),
    )


SPEEDS, PRESSURES = 0x18FF100B, 0x18FF110B


def test_core_ticks_once_per_wheel_speed_frame_whenever_the_daemon_reads(tmp_path: Path) -> None:
    """The cycle feeds the frames with their own stamps: read late (both bus cycles
    queued) or on time, the core ticks once per wheel-speed frame at its stamp + 2 ms;
    when the frames stop, the daemon's clock runs what is owed once the grace passed."""
    clock = FakeClock(100.0)
    d = _daemon(tmp_path, clock)
    ticker, est = d.ticker, d.engine.estimator
    for k in range(2):  # two bus cycles, read only now (a stall)
        d.inbox.put(100.0 + 0.01 * k, SPEEDS, bytes(8), True, False)
        d.inbox.put(100.0005 + 0.01 * k, PRESSURES, bytes(8), True, False)
    clock.t = 100.013
    assert ticker.cycle().ticks == 1 and est.ticks == 1  # the second frame closed the first
    assert d.engine.rule.last_tick == 100.002
    clock.t = 100.03  # frames stopped: nothing runs until the grace has passed
    assert ticker.cycle().ticks == 0
    clock.t = 100.012 + ticker.grace
    assert ticker.cycle().ticks == 1 and d.engine.rule.last_tick == 100.012
    d.inbox.put(100.005, PRESSURES, bytes(8), True, False)  # stamped before that tick
    ticker.cycle()
    assert d.engine.rule.late == 1 and ticker.grace == 2 * 0.05


def test_a_reload_with_the_same_configuration_loses_nothing(tmp_path: Path) -> None:
    """After 3 s of inputs, a reload with an unchanged configuration carries everything
    over: no wheel goes stale, the reference windows and every counter stay."""
    import synthlog

    from apest.daemon.stamps import message_time

    conf = tmp_path / "apest.toml"
    conf.write_text("")
    clock = FakeClock(0.0)
    d = Daemon(
        DaemonOptions(interface="virtual", state_dir=str(tmp_path), config_path=str(conf)),
        clock=__import__("apest.daemon.clock", fromlist=["Clock"]).Clock(
            clock.wall, clock.monotonic
        ),
    )
    log = tmp_path / "drive.log"
    synthlog.write(log, synthlog.Drive(events=1, quiet_s=3.0))
    frames = [f for f in __import__("apest.io.logformats", fromlist=["iter_log"]).iter_log(log)]
    t0 = frames[0].t
    for f in frames:
        if f.t - t0 > 3.0:
            break
        d.inbox.put(message_time(f.t), f.can_id, f.data, True, False)
        clock.t = f.t
        d.ticker.cycle()

    def snapshot() -> Any:
        e = d.engine
        return (
            [(w.stale, w.ref.count, w.filter.count, w.filter.estimate) for w in e.wheels],
            e.counters(),
            e.rule.ticks,
            e.rule.pending(),
        )

    before = snapshot()
    assert before[0][0][1] > 150 and not before[0][0][0], before  # windows filled, fresh
    d.reload()
    assert snapshot() == before
    more = next(f for f in frames if f.t - t0 > 3.0)
    d.inbox.put(message_time(more.t), more.can_id, more.data, True, False)
    clock.t = more.t
    d.ticker.cycle()
    assert not any(w.stale for w in d.engine.wheels)


def test_a_short_grace_runs_each_tick_on_the_clock_soon_after_its_time(tmp_path: Path) -> None:
    """--tick-grace-ms 2: the tick runs 2 ms after its time, not at the next bus cycle."""
    from apest.daemon.clock import Clock

    clock = FakeClock(100.0)
    d = Daemon(
        DaemonOptions(interface="virtual", state_dir=str(tmp_path), tick_grace_s=0.002),
        config=load_config(),
        clock=Clock(clock.wall, clock.monotonic),
    )
    d.inbox.put(100.0, SPEEDS, bytes(8), True, False)
    clock.t = 100.0035
    assert d.ticker.cycle().ticks == 0 and d.ticker.deadline() == pytest.approx(100.004)
    clock.t = 100.004
    assert d.ticker.cycle().ticks == 1 and d.engine.rule.last_tick == 100.002
