"""The live daemon on python-can's virtual bus: a drive played in real time into it.

One drive (about 25 s, three braking events per wheel) is played once for the
module; the tests then check what went out on the bus, what was logged and what
was saved, against ``apest replay`` of the same log.
"""

from __future__ import annotations

import itertools
import json
import statistics
import threading
from pathlib import Path
from typing import Any

import cantools
import pytest
import synthlog
from test_daemon_support import (
    DBC,
    STATUS_ID,
    Frame,
    Recorder,
    decode_estimates,
    play,
    read_log,
    running_daemon,
    wait_for,
    write_log,
)

from apest.config import load_config
from apest.replay import replay_log
from apest.replay.verify import verify_log

WHEELS = ("FL", "FR", "RL", "RR")
SPEEDS, PRESSURES, DRIVER = 0x18FF100B, 0x18FF110B, 0x18FF120B
N_BAD = 20


def with_bad_frames(frames: list[Frame]) -> list[Frame]:
    """The drive with bad frames: short and unknown ones during it, mid-cycle, every
    0.5 s (they must change nothing), and frames of "not available" values after it
    (those do make inputs missing, so they come once the last event is over)."""
    t0, t_end = frames[0][0], frames[-1][0]
    during: list[Frame] = []
    step = (t_end - t0) / N_BAD
    for i in range(N_BAD):
        ti = t0 + 1.0 + i * step + 0.005
        during += [(ti, SPEEDS, bytes(4)), (ti + 0.001, 0x18FF990B, bytes(8))]
    after: list[Frame] = []
    for i in range(N_BAD):
        ti = t_end + 0.5 + 0.05 * i
        after += [(ti, DRIVER, b"\xff" * 8), (ti + 0.001, PRESSURES, b"\xff" * 8)]
    return sorted(frames + during, key=lambda f: f[0]) + after


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Play the drive into a daemon, stop it; return everything the tests look at."""
    tmp = tmp_path_factory.mktemp("daemon")
    log = tmp / "drive.log"
    synthlog.write(log, synthlog.Drive(events=3, quiet_s=4.0, noise_kmh=0.1))
    replay = replay_log(log, load_config()).report
    frames = read_log(log)
    state_dir = tmp / "state"
    with running_daemon(state_dir) as run:
        rec = Recorder(run.channel)
        try:
            sent = play(run.channel, with_bad_frames(frames))
            d = run.daemon
            want = len(frames) + 3 * N_BAD  # the unknown id is filtered before apest
            wait_for(lambda: d.inbox.received >= want, what="all frames received")
            wait_for(lambda: "input_stale" in run.log.names()[-20:], what="inputs stale")
            n_status = sum(1 for f in rec.snapshot() if f[1] == STATUS_ID)
            # one more status frame: it counts everything received
            wait_for(
                lambda: sum(1 for f in rec.snapshot() if f[1] == STATUS_ID) > n_status,
                what="a status frame",
            )
            counters = d.engine.decoder.counters.as_dict()
            received = d.inbox.received
        finally:
            rec.close()
    # the drive as it went over the bus (a loaded machine sends late): what replay
    # must reproduce is that, not the intended log
    inputs = {SPEEDS, PRESSURES, DRIVER, 0x18FF130B}
    live_log = write_log(tmp / "on_bus.log", [f for f in rec.on_bus if f[1] in inputs])
    # the whole bus, the daemon's own frames too, as candump would have recorded it
    recording = write_log(tmp / "recording.log", rec.on_bus)
    return {
        "replay": replay,
        "replay_on_bus": replay_log(live_log, load_config()).report,
        "verify": verify_log(recording, load_config()),
        "recording": recording,
        "frames": frames,
        "sent": sent,
        "recorded": rec.snapshot(),
        "estimates": decode_estimates(rec.snapshot()),
        "daemon": run.daemon,
        "log": run.log,
        "counters": counters,
        "received": received,
        "state_dir": state_dir,
        "t_end": frames[-1][0],
    }


def test_estimates_decode_and_arrive_at_10_hz(drive: dict[str, Any]) -> None:
    for w in WHEELS:
        est = drive["estimates"][w]
        assert len(est) > 100, w
        gaps = [b["t"] - a["t"] for a, b in itertools.pairwise(est)]
        assert 0.08 <= statistics.median(gaps) <= 0.12, (w, statistics.median(gaps))
        assert {e["EstimateState"] for e in est} <= {0, 1, 2, 3}


def test_every_estimate_frame_sent_is_the_replays(drive: dict[str, Any]) -> None:
    """A recording of the bus, replayed, publishes every estimate frame the daemon sent."""
    v = drive["verify"]
    assert v.differences == [], v.differences[:3]
    for w in WHEELS:
        r = v.wheels[w]
        assert r["sent"] > 100 and r["matched"] == r["sent"] and r["differing"] == 0, (w, r)


def test_verify_names_a_frame_the_replay_does_not_give(
    drive: dict[str, Any], tmp_path: Path
) -> None:
    """One estimate frame of the recording altered by a byte: --verify reports exactly
    that frame, with what the daemon sent and what the replay gives."""
    lines = drive["recording"].read_text().splitlines(keepends=True)
    fl = [i for i, line in enumerate(lines) if " 18FF2080#" in line]
    i = fl[len(fl) // 2]
    head, data = lines[i].rstrip("\n").split("#")
    b = bytearray(bytes.fromhex(data))
    b[0] ^= 0x10  # the estimate's low byte: 0.016 bar off
    lines[i] = f"{head}#{b.hex().upper()}\n"
    tampered = tmp_path / "tampered.log"
    tampered.write_text("".join(lines))
    v = verify_log(tampered, load_config())
    assert v.wheels["FL"]["differing"] == 1 and not v.ok, v.wheels["FL"]
    assert [d.wheel for d in v.differences] == ["FL"], v.differences
    for w in ("FR", "RL", "RR"):
        assert v.wheels[w]["differing"] == 0, (w, v.wheels[w])


def test_final_estimates_equal_replay(drive: dict[str, Any]) -> None:
    """Live estimates = ``replay_log`` of the same drive, as recorded on the bus: exactly."""
    initial = load_config().estimator.filter.initial_bar
    for w in WHEELS:
        ref = drive["replay_on_bus"]["wheels"][w]
        last = drive["estimates"][w][-1]
        assert last["ObservationCount"] == len(ref["observations"]), (w, last, ref)
        want = ref["estimate_bar"] if ref["estimate_bar"] is not None else initial
        assert round(last["ApplicationPressure"], 3) == round(want, 3), (w, last, want)
    # the drive must have taught something, or the comparison says little. How much
    # the drive as sent teaches depends on the machine's load: a sender that stalls
    # for tens of ms bunches frames, and a few events then fail the fit (7 to 11
    # observations seen). So the count is asserted on the intended log, and of the
    # drive on the bus only that every wheel learned
    assert sum(len(drive["replay"]["wheels"][w]["observations"]) for w in WHEELS) >= 8
    on_bus = {w: len(drive["replay_on_bus"]["wheels"][w]["observations"]) for w in WHEELS}
    assert min(on_bus.values()) >= 1, on_bus


def test_inputs_stopping_sets_stale_state_and_keeps_estimates(drive: dict[str, Any]) -> None:
    for w in WHEELS:
        est = drive["estimates"][w]
        assert est[-1]["EstimateState"] == 3, w
        learned = [e for e in est if e["EstimateState"] in (1, 2)]
        assert learned, w
        assert est[-1]["ApplicationPressure"] == pytest.approx(learned[-1]["ApplicationPressure"])


def test_bad_frames_are_counted_and_leave_estimates_alone(drive: dict[str, Any]) -> None:
    c = drive["counters"]
    assert c["short_dlc"] == N_BAD
    assert c["missing_values"] >= N_BAD * (7 + 4)  # driver + pressure signals, each frame
    # the kernel/python-can filter passes the input ids only: the unknown id never arrives
    assert c["unknown_id"] == 0
    assert drive["received"] == len(drive["frames"]) + 3 * N_BAD
    assert drive["sent"] == len(drive["frames"]) + 4 * N_BAD
    # the short and unknown frames came during the drive, yet the estimates are
    # replay's of the clean log (test_final_estimates_equal_replay); the "not
    # available" ones came after the last event and did not move them
    for w in WHEELS:
        est = drive["estimates"][w]
        before = [e for e in est if e["EstimateState"] in (1, 2)][-1]
        assert est[-1]["ObservationCount"] == before["ObservationCount"]
        assert est[-1]["ApplicationPressure"] == before["ApplicationPressure"]


def test_status_frame_at_1_hz(drive: dict[str, Any]) -> None:
    db = cantools.database.load_file(str(DBC))
    status = [(t, db.decode_message(i, d)) for t, i, d in drive["recorded"] if i == STATUS_ID]
    assert len(status) >= 10
    gaps = [b[0] - a[0] for a, b in itertools.pairwise(status)]
    assert 0.8 <= statistics.median(gaps) <= 1.2
    uptimes = [s["Uptime"] for _, s in status]
    assert uptimes == sorted(uptimes) and uptimes[-1] >= 20
    assert status[-1][1]["DecodeErrors"] >= N_BAD  # the short frames
    assert status[-1][1]["StaleInputs"] != 0  # inputs stopped at the end


def test_operations_events_logged(drive: dict[str, Any]) -> None:
    log = drive["log"]
    names = log.names()
    for event in ("state_absent", "started", "observation_accepted", "estimate_updated"):
        assert event in names, event
    assert names.index("started") < names.index("observation_accepted")
    assert names[-2:] == ["stopping", "state_saved"]
    accepted = log.events("observation_accepted")
    published = sum(drive["estimates"][w][-1]["ObservationCount"] for w in WHEELS)
    assert len(accepted) == published
    assert {a["wheel"] for a in accepted} == set(WHEELS)
    stale = log.events("input_stale")
    assert any("wheel_speeds" in s["groups"] for s in stale)
    started = log.events("started")[0]
    assert sorted(started["input_ids"]) == ["0x18FF100B", "0x18FF110B", "0x18FF120B", "0x18FF130B"]


def test_state_saved_on_stop(drive: dict[str, Any]) -> None:
    doc = json.loads((drive["state_dir"] / "state.json").read_text())
    assert doc["schema"] == 1
    assert doc["fingerprint"] == drive["daemon"].fingerprint
    for w in WHEELS:
        assert doc["wheels"][w]["count"] == drive["estimates"][w][-1]["ObservationCount"]


def test_learned_state_survives_a_restart(drive: dict[str, Any], tmp_path: Path) -> None:
    state_dir = tmp_path / "state"
    state_dir.mkdir()
    (state_dir / "state.json").write_bytes((drive["state_dir"] / "state.json").read_bytes())
    with running_daemon(state_dir) as run:
        rec = Recorder(run.channel)
        try:
            wait_for(lambda: len(decode_estimates(rec.snapshot())["RR"]) >= 2, what="estimates")
        finally:
            rec.close()
    assert "state_restored" in run.log.names()
    est = decode_estimates(rec.snapshot())
    for w in WHEELS:
        before = drive["estimates"][w][-1]
        after = est[w][0]
        assert after["ObservationCount"] == before["ObservationCount"], w
        assert after["ApplicationPressure"] == pytest.approx(before["ApplicationPressure"]), w


def test_stop_saves_state_and_logs_stopping(tmp_path: Path) -> None:
    with running_daemon(tmp_path) as run:
        pass
    assert (tmp_path / "state.json").is_file()
    assert run.log.names()[-2:] == ["stopping", "state_saved"]
    assert run.log.events("state_saved")[-1]["why"] == "exit"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_transmits_only_its_own_ids(drive: dict[str, Any]) -> None:
    inputs = {i for _, i, _ in drive["frames"]} | {0x18FF990B}
    ours = {i for _, i, _ in drive["recorded"]} - inputs
    assert ours == {0x18FF2080, 0x18FF2180, 0x18FF2280, 0x18FF2380, STATUS_ID}


def test_stop_while_frames_flow(tmp_path: Path) -> None:
    """Stopping mid-drive is clean: the sender keeps going, the daemon thread ends."""
    log = tmp_path / "drive.log"
    synthlog.write(log, synthlog.Drive(events=1, quiet_s=2.0))
    frames = read_log(log)
    halt = threading.Event()
    with running_daemon(tmp_path / "state") as run:
        sender = threading.Thread(target=play, args=(run.channel, frames, halt))
        sender.start()
        wait_for(lambda: run.daemon.inbox.received > 200, what="frames")
    halt.set()
    sender.join(10)
    assert (tmp_path / "state" / "state.json").is_file()
