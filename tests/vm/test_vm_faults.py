"""What a truck's bus does to apest, on a real SocketCAN bus under systemd.

One systemd boot (the fixture ``faults``) installs systemd/apest.service as in
test_vm_daemon.py's scenario 2, seeds its state directory (a tiny tmpfs of its own)
with a learned state, feeds the four inputs of a vehicle rolling at 50 km/h, and then
runs every fault row of tests/vm/faults_guest.sh in turn against the one running
unit. Each test below asserts on its own row's files: the journal (apest's JSON
lines and systemd's own), candump of apest's output ids, APEST_Status and the state
file. The learned estimates must come through every row unchanged. docs/vm.md lists
the rows with their run times; docs/operations.md says what an operator sees.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools
import pytest
import vmharness
from guestcan import parse_candump
from test_vm_daemon import UNIT_FILE, unit_config_path, vm_dropin

REPO = vmharness.REPO
DBC = REPO / "dbc" / "apest.dbc"
GUEST_SCRIPT = Path(__file__).with_name("faults_guest.sh")
WHEELS = ("FL", "FR", "RL", "RR")
ESTIMATE_IDS = {0x18FF2080: "FL", 0x18FF2180: "FR", 0x18FF2280: "RL", 0x18FF2380: "RR"}
STATUS_ID = 0x18FF2F80
STATE_VALID, STATE_STALE = 2, 3
#: the learned state the unit starts from (what every row must leave as it is)
SEED = {
    w: {"estimate": 0.45 + 0.01 * i, "count": 9.0, "var": 0.0004, "implausible": 0.0}
    for i, w in enumerate(WHEELS)
}
#: the rows, in the order the guest runs them
ROWS = (
    "link_down",
    "iface_deleted",
    "flood",
    "enobufs",
    "bad_frames",
    "state_full",
    "clock_step",
    "sighup",
    "watchdog",
    "kill_during_save",
    "second_apest",
    "fit_error",
)
N_BAD = 10  # frames of each bad kind in the bad_frames row
SAVE_INTERVAL_S = 2.0
#: WatchdogSec in the fault boot: short enough for the SIGSTOP row, long enough that
#: emulation on a busy host does not trip it (test_vm_daemon.py uses 60 s)
WATCHDOG_S = 30
SAVE_PAUSE_S = 5.0
INJECT = f"save_pause_s={SAVE_PAUSE_S:g},fit_error=1"
STATE_DIR = "/var/lib/private/apest"  # DynamicUser=yes: StateDirectory=apest lives here
DRIVE_S = 60.0
CONFIG = f"""\
# apest config of the VM fault rows: a valid estimate after 3 observations, the
# state saved every {SAVE_INTERVAL_S:g} s, and inputs stale after 0.5 s (not 0.1 s: the
# emulated guest's feed stalls now and then for longer than 0.1 s)
[estimator]
stale_after_s = 0.5

[estimator.filter]
min_valid_observations = 3

[daemon]
save_interval_s = {SAVE_INTERVAL_S:g}
"""

pytestmark = [pytest.mark.vm, pytest.mark.usefixtures("vm_ready")]


def selected_rows() -> list[str]:
    """ROWS, or the ones named in APEST_VM_FAULT_ROWS (comma separated; while working on
    one row: the others' tests then fail as not run)."""
    wanted = [r for r in os.environ.get("APEST_VM_FAULT_ROWS", "").split(",") if r]
    unknown = set(wanted) - set(ROWS)
    assert not unknown, f"APEST_VM_FAULT_ROWS: no such rows {sorted(unknown)} (have {ROWS})"
    return [r for r in ROWS if r in wanted] if wanted else list(ROWS)


# --------------------------------------------------------------------------- host side


def apest(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "apest", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@dataclass
class Est:
    t: float
    pressure: float
    count: int
    state: int


@dataclass
class Row:
    """One row's results: exit status, times (the journal's monotonic clock), files."""

    name: str
    rc: int
    t0: float
    t1: float
    dir: Path
    journal: list[dict[str, Any]]
    marks: dict[str, tuple[float, float]] = field(default_factory=dict)

    @property
    def seconds(self) -> float:
        return self.t1 - self.t0

    def text(self, name: str) -> str:
        return (self.dir / name).read_text(errors="replace").strip()

    def events(self, name: str, t0: float | None = None, t1: float | None = None) -> list[Any]:
        """apest's log events of that name in the row (or in [t0, t1])."""
        lo = self.t0 if t0 is None else t0
        hi = self.t1 if t1 is None else t1
        return [
            e["apest"]
            for e in self.journal
            if "apest" in e and e["apest"].get("event") == name and lo <= e["mono"] <= hi
        ]

    def levels(self, level: str) -> list[dict[str, Any]]:
        return [
            e["apest"]
            for e in self.journal
            if "apest" in e and e["apest"].get("level") == level and self.t0 <= e["mono"] <= self.t1
        ]

    def systemd(self, pattern: str) -> list[str]:
        """systemd's own journal lines about the unit in the row."""
        return [
            e["message"]
            for e in self.journal
            if "apest" not in e
            and self.t0 <= e["mono"] <= self.t1
            and re.search(pattern, e["message"])
        ]

    def estimates(self) -> dict[str, list[Est]]:
        path = self.dir / "candump.log"
        return decode(path.read_text() if path.is_file() else "")

    def statuses(self) -> list[tuple[float, dict[str, Any]]]:
        db = cantools.database.load_file(str(DBC))
        path = self.dir / "candump.log"
        return [
            (ts, dict(db.decode_message(STATUS_ID, data, decode_choices=False)))
            for ts, _c, ident, ext, data in parse_candump(path.read_text())
            if ext and ident == STATUS_ID
        ]

    def check_ran(self) -> None:
        assert self.rc == 0, f"row {self.name} exited {self.rc}:\n{self.text('script.log')[-3000:]}"


@dataclass
class FaultRun:
    outdir: Path
    rows: dict[str, Row]
    journal: list[dict[str, Any]]
    boot_s: float | None
    wall_s: float
    result: str

    def row(self, name: str) -> Row:
        row = self.rows.get(name)
        if row is None:
            setup = self.outdir / "setup" / "script.log"
            tail = setup.read_text()[-3000:] if setup.is_file() else ""
            pytest.fail(f"row {name} did not run (set-up failed?)\n{tail}")
        print(f"row {name}: {row.seconds:.1f} s in the guest")
        return row


def decode(candump_text: str) -> dict[str, list[Est]]:
    db = cantools.database.load_file(str(DBC))
    out: dict[str, list[Est]] = {w: [] for w in WHEELS}
    for ts, _c, ident, ext, data in parse_candump(candump_text):
        if ext and ident in ESTIMATE_IDS:
            sig = db.decode_message(ident, data, decode_choices=False)
            out[ESTIMATE_IDS[ident]].append(
                Est(
                    ts,
                    float(sig["ApplicationPressure"]),
                    int(sig["ObservationCount"]),
                    int(sig["EstimateState"]),
                )
            )
    return out


def parse_journal(path: Path) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    if not path.is_file():
        return out
    for line in path.read_text(errors="replace").splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue
        msg = e.get("MESSAGE", "")
        if isinstance(msg, list):  # journald's byte-array form
            msg = bytes(msg).decode(errors="replace")
        item: dict[str, Any] = {
            "mono": int(e.get("__MONOTONIC_TIMESTAMP", 0)) / 1e6,
            "message": msg,
            "pid": e.get("_PID"),
        }
        if msg.startswith("{"):
            with contextlib.suppress(ValueError):
                item["apest"] = json.loads(msg)
        out.append(item)
    return out


@pytest.fixture(scope="module")
def faults(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FaultRun]:
    reuse = os.environ.get("APEST_VM_FAULTS_REUSE")  # check an earlier run's results again
    # make test checks this checkout's own run, never an earlier one's results
    assert not (reuse and os.environ.get("APEST_REQUIRE_VM")), "APEST_VM_FAULTS_REUSE set"
    if reuse:
        yield load_results(Path(reuse), None, 0.0)
        return
    keep = os.environ.get("APEST_VM_FAULTS_OUT")  # a folder to keep the results in
    if keep:
        outdir = Path(keep)
        shutil.rmtree(outdir, ignore_errors=True)
        outdir.mkdir(parents=True)
    else:
        outdir = tmp_path_factory.mktemp("faults")
    unit_text = UNIT_FILE.read_text()
    conf = outdir / "vm.toml"
    conf.write_text(CONFIG)
    # the seeded state, with the fingerprint of exactly this configuration
    fp = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from apest.config import load_config; "
            "from apest.daemon.state import fingerprint; "
            "print(fingerprint(load_config(sys.argv[1])))",
            str(conf),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    seed = {"schema": 1, "fingerprint": fp, "saved_at": "seed", "wheels": SEED}
    (outdir / "seed-state.json").write_text(json.dumps(seed))
    # the drive of the fit_error row: brakings on all wheels
    sim = apest(
        "simulate",
        "--scenario",
        "all_wheels_flat",
        "--seed",
        "1",
        "--out",
        str(outdir / "drive.log"),
        "--truth",
        str(outdir / "truth.json"),
        "--duration",
        str(DRIVE_S),
    )
    assert sim.returncode == 0, sim.stderr
    dropin = vm_dropin(unit_text).replace("WatchdogSec=60\n", f"WatchdogSec={WATCHDOG_S}\n")
    assert f"WatchdogSec={WATCHDOG_S}" in dropin
    (outdir / "apest.service.d-vm.conf").write_text(dropin)  # for the record
    script = GUEST_SCRIPT.read_text()
    for key, value in {
        "@STATE_DIR@": STATE_DIR,
        "@N_BAD@": str(N_BAD),
        "@INJECT@": INJECT,
        "@ROWS@": " ".join(selected_rows()),
    }.items():
        script = script.replace(key, value)
    left = re.findall(r"@[A-Z_]+@", script)
    assert not left, f"placeholders left: {left}"
    res = vmharness.run_in_vm(
        script,
        outdir=outdir,
        timeout=2400,
        systemd=True,
        units={"apest.service": unit_text, "apest.service.d/vm.conf": dropin},
        files={
            unit_config_path(unit_text): CONFIG,
            "/etc/apest/apest.env": "APEST_CHANNEL=vcan0\n",
        },
    )
    print(f"VM (systemd, fault rows): boot {res.boot_s} s, wall {res.duration_s:.1f} s")
    if not res.ok:
        print(res.output[-4000:])
    res.check()
    yield load_results(outdir, res.boot_s, res.duration_s)


def load_results(outdir: Path, boot_s: float | None, wall_s: float) -> FaultRun:
    journal = parse_journal(outdir / "journal.json")
    rows: dict[str, Row] = {}
    sections = outdir / "sections.txt"
    for line in sections.read_text().splitlines() if sections.is_file() else []:
        name, rc, t0, t1 = line.split()
        row = Row(name, int(rc), float(t0), float(t1), outdir / name, journal)
        marks = row.dir / "marks.txt"
        if marks.is_file():
            for m in marks.read_text().splitlines():
                label, mono, wall = m.split()
                row.marks[label] = (float(mono), float(wall))
        rows[name] = row
    for name in ROWS:
        if name in rows:
            print(f"  row {name}: exit {rows[name].rc}, {rows[name].seconds:.1f} s")
    result = (
        (outdir / "result.txt").read_text().strip() if (outdir / "result.txt").is_file() else ""
    )
    return FaultRun(outdir, rows, journal, boot_s, wall_s, result)


# --------------------------------------------------------------------------- helpers


def seeded(est: Est, wheel: str) -> bool:
    """The estimate frame carries the seeded learned state."""
    s = SEED[wheel]
    return est.count == s["count"] and abs(est.pressure - s["estimate"]) < 0.0015


def assert_estimates_unchanged(row: Row, *, after: float | None = None) -> dict[str, list[Est]]:
    """Every estimate frame of the row carries the seeded state; the last ones (after
    ``after``, a wall time) say valid."""
    est = row.estimates()
    for w in WHEELS:
        assert est[w], f"{row.name}: no APEST_Estimate{w} frames"
        bad = [e for e in est[w] if not seeded(e, w)]
        assert not bad, f"{row.name}: {w} estimate changed: {bad[:3]}"
        tail = [e for e in est[w] if after is None or e.t > after]
        assert tail, f"{row.name}: no {w} frames after the fault"
        assert tail[-1].state == STATE_VALID, (row.name, w, tail[-3:])
    return est


def same_process(row: Row) -> None:
    assert row.text("mainpid.txt") == row.text("mainpid-after.txt"), "apest was restarted"
    assert row.text("active.txt") == "active"


def gaps(ts: list[float]) -> list[float]:
    return [b - a for a, b in itertools.pairwise(ts)]


# --------------------------------------------------------------------------- the rows


def test_setup_status_line(faults: FaultRun) -> None:
    """``systemctl status`` shows STATUS=: per wheel its state, estimate and count."""
    row = faults.row("setup")
    row.check_ran()
    status = row.text("status.txt")
    print(status)
    for i, w in enumerate(WHEELS):
        assert f"{w} valid {0.45 + 0.01 * i:.3f} bar n=9" in status, status
    assert "overruns=" in status and "bus_errors=" in status
    assert "Status: " in row.text("systemctl-status.txt")


def test_link_down_and_up(faults: FaultRun) -> None:
    row = faults.row("link_down")
    row.check_ran()
    same_process(row)
    down, up = row.marks["down"], row.marks["up"]
    warnings = row.events("bus_error")
    assert len(warnings) == 1, warnings  # one warning for the whole outage
    assert "Network is down" in warnings[0]["error"]
    stale = row.events("input_stale", down[0], up[0] + 1)
    assert stale, "the inputs were not marked stale while the link was down"
    (recovered,) = row.events("bus_recovered")
    assert recovered["faults"] >= 1
    est = assert_estimates_unchanged(row, after=up[1] + 1)
    # nothing can go out while the link is down; afterwards publishing resumes at 10 Hz
    for w in WHEELS:
        after = [e.t for e in est[w] if e.t > up[1]]
        assert len(after) >= 20, (w, len(after))
        assert after[0] - up[1] <= 6.0, f"{w}: publishing resumed {after[0] - up[1]:.1f} s late"
    first = min(e.t for e in est["FL"] if e.t > up[1])
    print(f"link down->up: first estimate {first - up[1]:.2f} s after up")


def test_interface_deleted_and_recreated(faults: FaultRun) -> None:
    row = faults.row("iface_deleted")
    row.check_ran()
    same_process(row)
    # deleting an interface takes it down first: the socket hears ENETDOWN, then the
    # reopening meets ENODEV until the interface is back (python-can says so, once)
    (warning,) = row.events("bus_error")
    assert re.search(r"Network is down|No such device", warning["error"]), warning
    missing = row.events("python_can")
    assert any("No such device" in e["message"] for e in missing), missing
    (recovered,) = row.events("bus_recovered")
    # the socket of a deleted interface is dead: the bus was opened again, with backoff
    assert recovered["reopened"] >= 1 and recovered["faults"] >= 2
    recreated = row.marks["recreated"]
    est = assert_estimates_unchanged(row, after=recreated[1] + 1)
    first = min(e.t for e in est["FL"] if e.t > recreated[1])
    print(f"interface re-created: first estimate {first - recreated[1]:.2f} s later")
    assert first - recreated[1] <= 8.0  # the backoff's ceiling is 5 s


def test_flood(faults: FaultRun) -> None:
    row = faults.row("flood")
    row.check_ran()
    same_process(row)
    start, end = row.marks["start"], row.marks["end"]
    (base,) = row.events("health", row.marks["baseline"][0], start[0])
    (health,) = row.events("health", end[0], row.t1)
    for what, h in (("baseline, 20 s", base), ("flood, 60 s", health)):
        print(
            f"{what}: tick p50 {h['tick_ms_p50']} ms, p99 {h['tick_ms_p99']} ms, "
            f"max {h['tick_ms_max']} ms, overruns {h['overruns']} of {h['ticks']} ticks"
        )
    print(f"flood: frames {health['frames']}, decode {health['decode']}")
    before = int(re.search(r"RX:.*\n\s+\d+\s+(\d+)", row.text("link-before.txt")).group(1))  # type: ignore[union-attr]
    after = int(re.search(r"RX:.*\n\s+\d+\s+(\d+)", row.text("link-after.txt")).group(1))  # type: ignore[union-attr]
    print(f"flood: {after - before} frames on vcan0 in {end[1] - start[1]:.0f} s")
    # how many the emulated guest gets out depends on the host's load: 2.8 million in
    # 61 s unpaced on a quiet host, 43,000 paced on a busy one
    assert after - before > 10_000
    assert health["window_s"] >= 55
    # The figures (tick p99 <= 2 ms, no overrun) are for the vehicle computer;
    # in this emulated guest (TCG, on a host shared with other jobs) the ticks are
    # slower and their tails longer without any flood, so the flood is held to the
    # guest's own baseline: it must not make them much worse
    assert health["tick_ms_p99"] <= max(2.0, 3 * base["tick_ms_p99"] + 1.0), (base, health)
    rate = health["overruns"] / max(1, health["ticks"])
    base_rate = base["overruns"] / max(1, base["ticks"])
    assert rate <= max(0.01, 3 * base_rate + 0.01), (base, health)
    # what passed the filters was counted, and none of it was data
    assert health["decode"]["short_dlc"] > 1000 and health["frames"]["fd_frames"] > 100
    assert health["decode"]["fd_mismatch"] >= health["frames"]["fd_frames"] - 10
    assert health["frames"]["queue_dropped"] == 0
    assert not row.events("bus_error")
    assert_estimates_unchanged(row, after=end[1] + 0.5)


def test_transmit_queue_full(faults: FaultRun) -> None:
    row = faults.row("enobufs")
    row.check_ran()
    same_process(row)
    m = row.marks
    enobufs = row.events("bus_error", m["enobufs"][0], m["clear1"][0])
    sndbuf = row.events("bus_error", m["sndbuf"][0], m["clear2"][0])
    assert len(enobufs) == 1 and "No buffer space available" in enobufs[0]["error"], enobufs
    assert len(sndbuf) == 1 and "Transmit buffer full" in sndbuf[0]["error"], sndbuf
    # each slow bus lasted 12 s: counted all along, logged once (a line a minute at most)
    assert len(row.events("bus_recovered")) == 2
    assert len(row.events("bus_error")) == 2  # one per outage, not one per fault
    (health,) = row.events("health", m["sndbuf"][0], m["clear2"][0] + 5)
    print(f"transmit queue full: {health['bus_errors']} faults, {health['send_dropped']} dropped")
    assert health["send_dropped"] > 50 and health["bus_errors"] > 5
    rss = [int(row.text(f).split()[1]) for f in ("rss-before.txt", "rss-after.txt")]
    print(f"RSS {rss[0]} -> {rss[1]} kB")
    assert rss[1] - rss[0] < 8000, rss  # nothing queued in memory
    assert "dropped" in (row.dir / "qdisc-enobufs.txt").read_text()
    est = row.estimates()
    for w in WHEELS:  # feed stopped: stale inputs, learned estimate intact
        assert est[w] and all(seeded(e, w) for e in est[w]), (w, est[w][:3])
        assert est[w][-1].state == STATE_STALE


def test_bad_frames(faults: FaultRun) -> None:
    row = faults.row("bad_frames")
    row.check_ran()
    same_process(row)
    end = row.marks["end"]
    (health,) = row.events("health", end[0], row.t1)
    print(f"bad frames: {health['frames']}, decode {health['decode']}")
    frames, dec = health["frames"], health["decode"]
    assert frames["error_frames"] == N_BAD
    assert frames["fd_frames"] == N_BAD
    assert frames["remote_frames"] == N_BAD
    assert dec["short_dlc"] == N_BAD
    assert dec["fd_mismatch"] == N_BAD  # the FD frames reach the decoder, never as data
    # the 11-bit and 29-bit 0x10B and the other source's frame never reach the decoder
    assert dec["unknown_id"] == 0 and dec["out_of_range"] == 0
    # the status frame counts the decode errors
    statuses = [s for ts, s in row.statuses() if ts > end[1] + 1.5]
    assert statuses and statuses[-1]["DecodeErrors"] >= N_BAD
    assert_estimates_unchanged(row, after=end[1])


def test_state_directory_full(faults: FaultRun) -> None:
    row = faults.row("state_full")
    row.check_ran()
    same_process(row)
    m = row.marks
    failed = row.events("state_save_failed", m["full"][0], m["space"][0])
    span = m["space"][0] - m["full"][0]
    print(f"state dir full for {span:.1f} s: {len(failed)} failed saves")
    assert failed and all("No space left" in f["error"] for f in failed)
    # one error line per save interval, no more
    assert 2 <= len(failed) <= span / SAVE_INTERVAL_S + 1, failed
    before, during = (json.loads(row.text(f)) for f in ("before.json", "during.json"))
    assert during == before  # the previous state file, intact
    assert row.text("active-during.txt") == "active"
    assert ".tmp" not in row.text("ls-during.txt")  # no temporary left behind
    saved = row.events("state_saved", m["space"][0], row.t1)
    assert saved, "saves did not resume when space returned"
    after = json.loads(row.text("after.json"))
    assert after["wheels"] == before["wheels"] and after["saved_at"] != before["saved_at"]


def test_clock_step(faults: FaultRun) -> None:
    row = faults.row("clock_step")
    row.check_ran()
    same_process(row)
    m = row.marks
    (health,) = row.events("health", m["end"][0], row.t1)
    mono_s = m["end"][0] - m["start"][0]
    print(
        f"clock stepped +1 h and back: {health['core_ticks']} core ticks in "
        f"{health['window_s']} s "
        f"(guest monotonic {mono_s:.1f} s), overruns {health['overruns']}"
    )
    # the report's window is on the monotonic clock, from one report to the next: a
    # little longer than the marks'; the wall clock's steps do not enter it
    assert mono_s - 1 <= health["window_s"] <= mono_s + 30
    # the core's ticks (the tick rule, on the frames' stamps): no burst, 100 a second at
    # most and one run of free ticks at each step (a daemon on the wall clock would run
    # an hour's worth at once, or none for an hour); no gap: at least 30 a second over
    # the marks' span, while the inputs flow. (``ticks`` are the loop's cycles, one or
    # two per 20 Hz wheel-speed frame here.) Measured: 3 300 in 32.95 s.
    ticks = health["core_ticks"]
    assert 0.3 * 100 * mono_s <= ticks <= 100 * health["window_s"] + 100, (ticks, mono_s)
    # on the bus (candump's stamps are the wall clock: take the steps back out, each as
    # the bus shows it, the jump between two consecutive frames' stamps. `date -s "+1
    # hour"` reads the clock, then sets it, and a loaded guest loses up to a few tenths
    # of a second between the two, so a step is not exactly an hour; the jump also holds
    # the two frames' own spacing, a few ms at 400 frames a second)
    fixed: dict[str, list[float]] = {w: [] for w in WHEELS}
    jumps: list[float] = []
    prev = None
    for ts, _c, ident, ext, _data in parse_candump(row.text("candump.log")):
        if prev is not None and abs(ts - prev) > 1800:
            jumps.append(ts - prev)
        prev = ts
        if ext and ident in ESTIMATE_IDS:
            fixed[ESTIMATE_IDS[ident]].append(ts - sum(jumps))
    # an hour forward and an hour back, each as the bus saw it (measured: +3600.02 and
    # -3600.16 s in a loaded guest)
    assert len(jumps) == 2 and all(abs(abs(j) - 3600.0) < 1.0 for j in jumps), jumps
    assert jumps[0] > 0.0 > jumps[1], jumps
    for w in WHEELS:
        g = gaps(fixed[w])
        # measured: at least 1 ms (the owed ticks' estimate right after a step); a
        # step measured from two frames' stamps is off by at most their spacing
        assert g and min(g) >= -0.01 and max(g) <= 1.5, (w, min(g), max(g))
        assert statistics.median(g) <= 0.25, (w, statistics.median(g))  # 10 Hz, slowed
    assert_estimates_unchanged(row, after=m["back"][1] + 1)
    assert not row.events("bus_error") and not row.events("state_moved_aside")


def test_sighup_broken_then_good_config(faults: FaultRun) -> None:
    row = faults.row("sighup")
    row.check_ran()
    same_process(row)
    m = row.marks
    errors = row.levels("error")
    assert len(errors) == 1, errors
    (refused,) = row.events("reload_refused")
    assert refused["level"] == "error" and "output.estimate_rate_hz" in refused["reason"]
    reloaded = row.events("config_reloaded")
    assert [r["estimate_rate_hz"] for r in reloaded] == [5.0, 10.0]
    est = assert_estimates_unchanged(row)
    fl = [e.t for e in est["FL"]]
    before = [t for t in fl if m["broken"][1] <= t <= m["good"][1]]  # old config kept
    slow = [t for t in fl if m["slow"][1] + 0.5 <= t <= m["slow_end"][1]]
    # 10 Hz kept, then half that (the emulated guest is slower than the configured
    # rates, so the two are compared with each other)
    ten, five = statistics.median(gaps(before)), statistics.median(gaps(slow))
    print(f"estimate period: {ten:.3f} s with the broken config, {five:.3f} s at 5 Hz")
    assert ten <= 0.25 and 1.5 <= five / ten <= 3.0, (ten, five)


def test_watchdog_restarts_a_hung_tick(faults: FaultRun) -> None:
    row = faults.row("watchdog")
    row.check_ran()
    assert row.text("mainpid.txt") != row.text("mainpid-after.txt")
    assert int(row.text("nrestarts-after.txt")) == int(row.text("nrestarts-before.txt")) + 1
    # systemd logs to the console here (systemd.log_target=console), not the journal
    console = (faults.outdir / ".vm" / "console.log").read_text(errors="replace")
    assert f"apest.service: Watchdog timeout (limit {WATCHDOG_S}s)!" in console
    assert "apest.service: Failed with result 'watchdog'." in console
    m = row.marks
    print(
        f"SIGSTOP to restarted: {m['restarted'][0] - m['stop'][0]:.1f} s (WatchdogSec={WATCHDOG_S})"
    )
    assert m["restarted"][0] - m["stop"][0] >= WATCHDOG_S / 2
    (restored,) = row.events("state_restored")
    assert {w: v["n"] for w, v in restored["wheels"].items()} == {w: 9 for w in WHEELS}
    est = row.estimates()
    for w in WHEELS:
        after = [e for e in est[w] if e.t > m["restarted"][1]]
        assert after and all(seeded(e, w) for e in after), (w, after[:3])


def test_kill_during_a_save(faults: FaultRun) -> None:
    row = faults.row("kill_during_save")
    row.check_ran()
    assert row.text("mainpid.txt") != row.text("mainpid-after.txt")
    assert ".tmp" in row.text("ls-before.txt")  # the kill came in the middle of a save
    old = json.loads(row.text("after-kill.json"))  # the old file, whole: the seed's
    assert set(old["wheels"]) == set(SEED)  # values, plus what the daemon adds (lag state)
    for w, seed in SEED.items():
        assert {k: old["wheels"][w][k] for k in seed} == seed, (w, old["wheels"][w])
    torn = (row.dir / "torn.tmp").read_text()
    with pytest.raises(ValueError):
        json.loads(torn)  # what the kill interrupted really was half a file
    (removed,) = row.events("state_temp_removed")
    assert removed["files"] == row.text("torn-name.txt").split()
    (restored,) = row.events("state_restored")
    assert {w: v["n"] for w, v in restored["wheels"].items()} == {w: 9 for w in WHEELS}
    assert row.events("fault_injection_armed")


def test_second_apest_on_the_same_bus(faults: FaultRun) -> None:
    row = faults.row("second_apest")
    row.check_ran()
    same_process(row)
    second = row.text("second.log")
    lines = [json.loads(x) for x in second.splitlines() if x.startswith("{")]
    in_use = {e["id"] for e in lines if e["event"] == "output_id_in_use"}
    assert in_use == {f"0x{i:08X}" for i in (*ESTIMATE_IDS, STATUS_ID)}, second[-2000:]
    assert all(e["level"] == "error" for e in lines if e["event"] == "output_id_in_use")
    # the second one (no learned state: counts 0) never put a frame on the bus
    est = row.estimates()
    for w in WHEELS:
        assert est[w] and all(seeded(e, w) for e in est[w]), (
            w,
            [e for e in est[w] if not seeded(e, w)][:3],
        )
    assert not row.events("output_id_in_use")  # the first one heard nobody on its ids


def test_exception_in_a_fit(faults: FaultRun) -> None:
    row = faults.row("fit_error")
    row.check_ran()
    same_process(row)
    rejected = row.events("event_rejected")
    reasons = [e["reason"] for e in rejected]
    accepted = row.events("observation_accepted")
    print(f"fit_error row: rejected {reasons}, {len(accepted)} observations accepted")
    assert "fit_error" in reasons, reasons
    errors = row.events("fit_error")  # one error line per dropped event, with the traceback
    assert errors and all("InjectedFault" in e["traceback"] for e in errors), errors
    est = row.estimates()
    for w in WHEELS:
        assert est[w][-1].count >= SEED[w]["count"], (w, est[w][-1])


def test_stopped_cleanly_at_the_end(faults: FaultRun) -> None:
    assert faults.result == "success"
    final = faults.outdir / "state-final" / "state.json"
    doc = json.loads(final.read_text())
    assert set(doc["wheels"]) == set(WHEELS)
    print(f"fault boot: {faults.wall_s:.0f} s wall, guest boot {faults.boot_s} s")
    for name in ROWS:
        row = faults.rows.get(name)
        if row is not None:
            print(f"  {name}: {row.seconds:.1f} s")
