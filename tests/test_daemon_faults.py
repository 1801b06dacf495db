"""The daemon when things go wrong: bad state files, reloads, bus faults, bad config."""

from __future__ import annotations

import json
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
        learned = d.engine.estimator
        conf.write_text("[output]\nestimate_rate_hz = 2\n")
        d.request_reload()
        wait_for(lambda: "config_reloaded" in run.log.names(), what="reload")
        assert d.config.output.estimate_rate_hz == 2
        assert d.engine.estimator is learned  # learned state and windows carried over
        assert d.engine.estimator.wheels[0].filter.count == 9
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
    """A virtual bus whose send fails while ``failing`` is set."""

    def __init__(self, channel: str, failing: threading.Event, **kw: Any) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, **kw)
        self._failing = failing
        self.channel_info = f"flaky {channel}"
        super().__init__(channel=channel, **kw)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._failing.is_set():
            raise can.CanOperationError("Transmit buffer full [Error Code 105]", 105)
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._inner.recv(timeout), False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


def test_send_faults_are_counted_retried_and_keep_the_estimates(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from apest.daemon import service
    from apest.daemon.state import fingerprint

    monkeypatch.setattr(service, "BUS_RECOVERED_AFTER_S", 1.0)

    write_state(tmp_path, fingerprint(load_config()))
    failing = threading.Event()
    opened: list[str] = []

    def factory(filters: list[dict[str, Any]]) -> can.BusABC:
        opened.append("open")
        return FlakyBus(run_channel[0], failing, can_filters=filters)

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
    assert len(errors) == 1 and errors[0]["op"] == "send" and "105" in errors[0]["error"]
    assert run.daemon.engine.bus_errors >= 4
    faults = list(run.daemon.recent_faults)
    retries = [f.retry_in_s for f in faults[:3]]
    assert retries == sorted(retries) and retries[0] < retries[-1]  # exponential backoff
    assert len(opened) >= 2  # repeated send failures reopened the bus
    (recovered,) = run.log.events("bus_recovered")
    assert recovered["faults"] == len(faults) and recovered["reopened"] >= 1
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
            if not self.failed and len(attempts) == 1:
                self.failed = True
                raise can.CanOperationError("Network is down [Error Code 100]", 100)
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
    ops = [f.op for f in run.daemon.recent_faults]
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
    assert [f.op for f in run.daemon.recent_faults] == ["open", "open"]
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


# -- one core sample per bus cycle ---------------------------------------------------


def test_core_ticks_once_per_wheel_speed_frame(tmp_path: Path) -> None:
    from apest.daemon.clock import TickScheduler

    d = Daemon(DaemonOptions(interface="virtual", state_dir=str(tmp_path)), config=load_config())
    sched = TickScheduler(0.01, 100.0)
    speeds = can.Message(arbitration_id=0x18FF100B, data=bytes(8), is_extended_id=True)
    now = iter([100.001, 100.011])
    d.inbox._now = lambda: next(now)  # arrival stamps of two bus cycles
    d.inbox.on_message_received(speeds)
    d.inbox.on_message_received(speeds)
    est = d.engine.estimator
    d._tick(100.013, sched)  # a late tick finds both cycles queued
    assert est.ticks == 2 and d.catchup_ticks == 1
    d._tick(100.023, sched)  # the next frame is merely late: no duplicate sample
    assert est.ticks == 2 and d.waited_ticks == 1
    d._tick(100.033, sched)  # frames stopped: the clock ticks the core
    assert est.ticks == 3
