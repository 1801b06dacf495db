"""The daemon's answers to what a live bus does, in process on the virtual bus.

The same faults on a real kernel socket under systemd are tests/vm/test_vm_faults.py;
these check the daemon's side of each quickly: another sender on apest's output
ids, frames that are not data, a save killed midway, the fault injection hooks,
and that no generated burst of frames crashes the tick or moves a learned estimate.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Generator
from pathlib import Path
from typing import Any

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_daemon_faults import LEARNED, write_state
from test_daemon_support import Recorder, decode_estimates, running_daemon, wait_for

from apest.config import load_config
from apest.daemon import guard
from apest.daemon.inject import InjectedFault, fit_error_hook, parse_faults
from apest.daemon.service import Daemon, DaemonError, DaemonOptions
from apest.daemon.state import fingerprint

FL, STATUS = 0x18FF2080, 0x18FF2F80
INPUT_IDS = (0x18FF100B, 0x18FF110B, 0x18FF120B, 0x18FF130B)


def test_a_second_sender_on_an_output_id_is_yielded_to(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(guard, "YIELD_HOLD_S", 0.5)
    monkeypatch.setattr(guard, "YIELD_JITTER_S", 0.0)
    write_state(tmp_path, fingerprint(load_config()))
    with running_daemon(tmp_path) as run:
        rec = Recorder(run.channel)
        other = can.Bus(interface="virtual", channel=run.channel)
        stop = threading.Event()

        def second_apest() -> None:  # another sender on FL's estimate id, at 10 Hz
            while not stop.wait(0.1):
                other.send(can.Message(arbitration_id=FL, data=bytes(8), is_extended_id=True))

        try:
            wait_for(lambda: len(decode_estimates(rec.snapshot())["FL"]) >= 2, what="FL")
            sender = threading.Thread(target=second_apest, daemon=True)
            sender.start()
            wait_for(lambda: "output_id_in_use" in run.log.names(), what="collision")
            n_other = len(rec.snapshot())
            wait_for(lambda: len(rec.snapshot()) > n_other + 40, what="more frames")
            during = rec.snapshot()[n_other:]
            stop.set()
            sender.join()
            wait_for(lambda: "output_id_released" in run.log.names(), what="release")
            n_after = len(rec.snapshot())
            wait_for(lambda: len(rec.snapshot()) > n_after + 20, what="frames after")
            after = rec.snapshot()[n_after:]
        finally:
            stop.set()
            other.shutdown()
            rec.close()
    # while the other sender was on FL, the FL frames on the bus were all its own
    # (zeros); apest kept publishing the other wheels; afterwards FL is apest's again
    fl_during = [d for _t, i, d in during if i == FL]
    assert fl_during and all(d == bytes(8) for d in fl_during)
    assert any(i == 0x18FF2180 for _t, i, _d in during)
    assert any(i == FL and d != bytes(8) for _t, i, d in after)
    (err,) = run.log.events("output_id_in_use")
    assert err["id"] == "0x18FF2080" and "second apest" in err["note"]
    assert run.daemon.guard.foreign_frames >= 2 and run.daemon.guard.held_frames >= 1
    est = decode_estimates(after)["FL"]
    assert est[-1]["ObservationCount"] == LEARNED["FL"]["count"]


def test_an_apest_already_on_the_bus_is_heard_before_the_first_send(tmp_path: Path) -> None:
    """The listen window: a newcomer never puts a frame on ids another sender uses."""
    channel = "apest-second-" + tmp_path.name
    other = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def incumbent() -> None:
        while not stop.wait(0.05):
            for i in (FL, STATUS):
                other.send(can.Message(arbitration_id=i, data=b"\1" * 8, is_extended_id=True))

    sender = threading.Thread(target=incumbent, daemon=True)
    sender.start()
    try:
        with running_daemon(tmp_path, channel=channel) as run:
            rec = Recorder(channel)
            try:
                wait_for(lambda: len(decode_estimates(rec.snapshot())["RR"]) >= 3, what="RR")
            finally:
                rec.close()
    finally:
        stop.set()
        sender.join()
        other.shutdown()
    ours = [(i, d) for _t, i, d in rec.snapshot() if i in (FL, STATUS) and d != b"\1" * 8]
    assert ours == []
    assert {e["id"] for e in run.log.events("output_id_in_use")} == {"0x18FF2080", "0x18FF2F80"}


def test_frames_that_are_not_data_are_counted_by_kind_and_never_decoded(
    tmp_path: Path,
) -> None:
    write_state(tmp_path, fingerprint(load_config()))
    with running_daemon(tmp_path) as run:
        bus = can.Bus(interface="virtual", channel=run.channel)
        try:
            speeds = 0x18FF100B
            frames = [  # (the virtual bus filters error frames by id; the kernel does not)
                can.Message(arbitration_id=speeds, is_error_frame=True, data=bytes(8)),
                can.Message(arbitration_id=speeds, is_remote_frame=True, dlc=8),
                can.Message(arbitration_id=speeds, is_fd=True, data=b"\x40" * 12),
                can.Message(arbitration_id=speeds, data=b"\x40\x40"),  # wrong DLC
                can.Message(arbitration_id=0x10B, is_extended_id=False, data=b"\x40" * 8),
            ]
            for msg in frames:
                bus.send(msg)
            d = run.daemon
            wait_for(lambda: d.engine.decoder.counters.short_dlc >= 1, what="short frame")
            wait_for(lambda: d.inbox.ignored >= 2 and d.inbox.fd_frames >= 1, what="the others")
            run.daemon.request_health()
            wait_for(lambda: "health" in run.log.names(), what="health")
        finally:
            bus.shutdown()
    inbox = run.daemon.inbox
    assert (inbox.error_frames, inbox.remote_frames, inbox.fd_frames) == (1, 1, 1)
    counters = run.daemon.engine.decoder.counters
    # the 11-bit 0x10B is not the 29-bit 0x0000010B: the receive filters stop it; the
    # FD frame reaches the decoder, which does not decode it as the classic message
    assert counters.decoded == 0 and counters.short_dlc == 1 and counters.unknown_id == 0
    assert counters.fd_mismatch == 1
    (health,) = run.log.events("health")
    assert health["frames"]["fd_frames"] == 1 and health["decode"]["short_dlc"] == 1
    assert health["tick_ms_p99"] >= health["tick_ms_p50"] >= 0
    # the wheel speed never became a sample
    assert math.isnan(
        run.daemon.engine.estimator.store.values[
            run.daemon.engine.estimator.store.index["speed_FL"]
        ]
    )


def test_a_save_killed_midway_leaves_the_old_file_and_its_temporary_is_removed(
    tmp_path: Path,
) -> None:
    path = write_state(tmp_path, fingerprint(load_config()))
    before = path.read_text()
    (tmp_path / ".state.json.abc123.tmp").write_text('{"schema": 1, "wheels": {"FL"')
    with running_daemon(tmp_path) as run:
        assert path.read_text() == before  # the old file, whole
    assert not list(tmp_path.glob(".state.json.*.tmp"))
    (removed,) = run.log.events("state_temp_removed")
    assert removed["files"] == [".state.json.abc123.tmp"]
    assert run.log.events("state_restored")[0]["wheels"]["FL"]["n"] == 9


def test_fault_injection_is_parsed_and_a_bad_value_refused(tmp_path: Path) -> None:
    assert parse_faults("save_pause_s=0.2") == {"save_pause_s": 0.2}
    for bad in ("fit_error", "fit_error=-1", "save_pause_s=x", "nothing=1"):
        with pytest.raises(ValueError, match="APEST_FAULT_INJECT"):
            parse_faults(bad)
    opts = DaemonOptions(interface="virtual", state_dir=str(tmp_path))
    with pytest.raises(DaemonError, match="unknown fault"):
        Daemon(opts, config=load_config(), env={"APEST_FAULT_INJECT": "boom=1"})
    d = Daemon(opts, config=load_config(), env={"APEST_FAULT_INJECT": "save_pause_s=0.01"})
    assert d.state.pause_s == 0.01
    d.state.save(dict(LEARNED), d.fingerprint)  # a paused save still writes the whole file
    assert json.loads(d.state.path.read_text())["wheels"]["FL"]["count"] == 9


def test_the_fit_hook_raises_inside_the_nth_fit_only() -> None:
    """The fault is raised where the fit is paused, inside the core's own guard, which
    sees it as it would see a bug in the fit; without a guard it propagates."""
    from apest.core.estimator import _guarded

    def fit() -> Generator[None, None, list[Any]]:
        yield
        yield
        return ["ok"]

    def run(job: Generator[None, None, Any]) -> list[Any]:
        while True:
            try:
                next(job)
            except StopIteration as done:
                return list(done.value)

    hook = fit_error_hook(2)
    assert run(hook(1, _guarded(fit, 4))) == ["ok"]
    failed = run(hook(2, _guarded(fit, 4)))
    assert len(failed) == 4 and {f.why for f in failed} == {"error"}
    assert failed[0].detail.startswith(
        "InjectedFault: injected fault in braking-event fit 2 (APEST_FAULT_INJECT)"
    )
    assert run(hook(3, _guarded(fit, 4))) == ["ok"]
    with pytest.raises(InjectedFault):
        run(fit_error_hook(1)(1, fit()))  # nothing guards the fit: the fault propagates


frame = st.tuples(
    st.one_of(st.sampled_from((*INPUT_IDS, FL, STATUS)), st.integers(0, 0x1FFFFFFF)),
    st.binary(max_size=64),
    st.sampled_from(["data", "error", "remote", "fd", "standard"]),
)


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(st.lists(st.lists(frame, max_size=30), min_size=1, max_size=6))
def test_no_burst_of_frames_crashes_a_tick_or_moves_a_learned_estimate(
    tmp_path: Path, ticks: list[list[tuple[int, bytes, str]]]
) -> None:
    cfg = load_config()
    d = Daemon(DaemonOptions(interface="virtual", state_dir=str(tmp_path)), config=cfg)
    d.engine.restore({w: dict(s) for w, s in LEARNED.items()})
    stamps = iter(100.0 + 0.0001 * k for k in range(10_000))
    for burst in ticks:
        for can_id, data, kind in burst:
            ext = kind != "standard"
            d.inbox.put(
                next(stamps),
                can_id if ext else can_id & 0x7FF,
                data if kind == "fd" else data[:8],
                ext,
                kind == "fd",
                error=kind == "error",
                remote=kind == "remote",
            )
        d.ticker.cycle()
    for w in d.engine.wheels:
        assert w.filter.count == LEARNED[w.name]["count"]
        assert w.filter.estimate == LEARNED[w.name]["estimate"]


def test_an_exception_in_a_fit_drops_its_events_and_the_daemon_goes_on(tmp_path: Path) -> None:
    import synthlog
    from test_daemon_support import play, read_log

    from apest.config import parse_config

    log = tmp_path / "drive.log"
    synthlog.write(log, synthlog.Drive(events=3, quiet_s=4.0, noise_kmh=0.1))
    env = {"APEST_FAULT_INJECT": "fit_error=1"}
    # a loaded machine's player stalls now and then: 0.5 s before an input is stale, so
    # a stall does not reject the brakings this test needs (the VM tests do the same)
    cfg = parse_config("[estimator]\nstale_after_s = 0.5\n")
    with running_daemon(tmp_path / "state", env=env, config=cfg) as run:
        play(run.channel, read_log(log))
        wait_for(lambda: len(run.log.events("observation_accepted")) >= 1, timeout=60, what="more")
    rejected = run.log.events("event_rejected")
    first = [e for e in rejected if e["reason"] == "fit_error"]
    assert {e["wheel"] for e in first} == {"FL", "FR", "RL", "RR"}  # the first fit's events
    (line, *_) = run.log.events("fit_error")  # the error line, with the traceback
    assert line["traceback"].startswith("InjectedFault: injected fault in braking-event fit 1")
    assert run.log.events("fault_injection_armed")[0]["faults"] == {"fit_error": 1.0}
    assert run.daemon.engine.wheels[0].filter.count >= 1  # and it went on learning
