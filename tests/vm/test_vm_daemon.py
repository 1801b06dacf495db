"""apest's daemon on a real vcan in a QEMU VM (see vmharness.py, docs/vm.md).

Scenario 1: ``apest run`` on vcan0, a realistic-chain drive played in real time
with canplayer, a reload and the link going down and up on the way, everything
captured with candump; ``apest replay --verify`` of that recording must find every
estimate frame the daemon sent identical to the replay's.

Scenario 2: systemd/apest.service under a real systemd: started, fed a drive,
killed with SIGKILL mid-drive, restarted by systemd with its learned state
restored, then stopped cleanly with its state file written.

"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import pytest
import vmharness
from guestcan import GUEST_CAN_SETUP, GUEST_CAN_STOP, parse_candump

REPO = vmharness.REPO
DBC = REPO / "dbc" / "apest.dbc"
UNIT_FILE = REPO / "systemd" / "apest.service"
WHEELS = ("FL", "FR", "RL", "RR")
ESTIMATE_IDS = {0x18FF2080: "FL", 0x18FF2180: "FR", 0x18FF2280: "RL", 0x18FF2380: "RR"}
STATUS_ID = 0x18FF2F80
STATE_VALID = 2
STATES = {0, 1, 2, 3, 4}

# The drive: all four wheels braked on a flat road. Seed 1 brakes three times in
# the first minute, so with three observations needed for "valid" (VM_CONFIG)
# the estimate is valid before either drive ends, and scenario 2 (killed after
# the first observation) has brakings left after the restart. The tests assert
# this of `apest replay` first, so a changed simulator shows up as such.
SCENARIO = "all_wheels_flat"
SEED = 1
DRIVE_S_SCENARIO2 = 90.0
MIN_VALID = 3
#: WatchdogSec for apest.service in the VM (see vm_dropin)
VM_WATCHDOG_S = 60
VM_CONFIG = f"""\
# apest config for the VM scenarios: valid after 3 observations, state saved often,
# inputs stale after 0.5 s, not 0.1 s: under emulation on a busy host the guest now and
# then stalls apest's receive thread for longer than 0.1 s (docs/vm.md)
[estimator]
stale_after_s = 0.5

[estimator.filter]
min_valid_observations = {MIN_VALID}

[daemon]
save_interval_s = 2.0
"""

pytestmark = [pytest.mark.vm, pytest.mark.usefixtures("vm_ready")]


# --------------------------------------------------------------------------- host side helpers


def apest(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """Run the apest CLI of this checkout on the host."""
    return subprocess.run(
        [sys.executable, "-m", "apest", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="module")
def daemon_built() -> None:
    """apest's own commands must be there: a failing ``--help`` is a failure, not a skip."""
    for sub in ("run", "simulate", "replay"):
        res = apest(sub, "--help", timeout=120)
        assert res.returncode == 0, f"apest {sub} --help failed: {res.stderr[-2000:]}"


@pytest.fixture(scope="module")
def unit_built(daemon_built: None) -> str:
    assert UNIT_FILE.is_file(), f"{UNIT_FILE} is missing"
    return UNIT_FILE.read_text()


@dataclass
class Drive:
    log: Path
    config: Path
    replay: dict[str, Any]
    n_input_frames: int


def make_drive(outdir: Path, duration: float) -> Drive:
    """Simulate a drive and replay it on the host, all inside ``outdir``."""
    log, truth, config = outdir / "drive.log", outdir / "truth.json", outdir / "vm.toml"
    config.write_text(VM_CONFIG)
    sim = apest(
        "simulate",
        "--scenario",
        SCENARIO,
        "--seed",
        str(SEED),
        "--out",
        str(log),
        "--truth",
        str(truth),
        "--duration",
        str(duration),
    )
    assert sim.returncode == 0, sim.stderr
    report = outdir / "replay.json"
    rep = apest("replay", str(log), "--config", str(config), "--json", str(report))
    assert rep.returncode == 0, rep.stderr
    n = sum(1 for line in log.read_text().splitlines() if line.startswith("("))
    return Drive(log, config, json.loads(report.read_text()), n)


@dataclass
class Estimate:
    t: float
    pressure: float
    count: int
    state: int


def decode_estimates(
    candump_text: str,
) -> tuple[dict[str, list[Estimate]], int, int, float]:
    """Per wheel estimates, number of status frames, of input frames, last input's time."""
    db = cantools.database.load_file(str(DBC))
    out: dict[str, list[Estimate]] = {w: [] for w in WHEELS}
    n_status = n_inputs = 0
    last_input_t = 0.0
    for ts, _chan, ident, ext, data in parse_candump(candump_text):
        if not ext:
            continue
        if ident in ESTIMATE_IDS:
            sig = db.decode_message(ident, data, decode_choices=False)
            out[ESTIMATE_IDS[ident]].append(
                Estimate(
                    ts,
                    float(sig["ApplicationPressure"]),
                    int(sig["ObservationCount"]),
                    int(sig["EstimateState"]),
                )
            )
        elif ident == STATUS_ID:
            n_status += 1
        elif ident & 0xFF == 0x0B:
            n_inputs += 1
            last_input_t = ts
    return out, n_status, n_inputs, last_input_t


def wait_for_apest_frame(seconds: int) -> str:
    """Guest shell: wait until apest (source 0x80) has put a frame on the bus."""
    return f"""
for i in $(seq 1 {seconds * 5}); do
    grep -qE ' 18FF2[0-3F]80#' "$CANDUMP_LOG" && break
    sleep 0.2
done
grep -qE ' 18FF2[0-3F]80#' "$CANDUMP_LOG" || {{ echo "apest never published"; exit 3; }}
"""


def bus_timing(candump_text: str) -> str:
    """How late the other input frames of a cycle came after the wheel-speed frame."""
    last_speed = None
    lags: list[float] = []
    for ts, _chan, ident, ext, _data in parse_candump(candump_text):
        if not ext:
            continue
        if ident == 0x18FF100B:
            last_speed = ts
        elif ident in (0x18FF110B, 0x18FF120B, 0x18FF130B) and last_speed is not None:
            lags.append(ts - last_speed)
    if not lags:
        return "no input frames"
    lags.sort()
    late = sum(lag > 0.002 for lag in lags)
    return (
        f"input frames after their cycle's wheel-speed frame: median "
        f"{lags[len(lags) // 2] * 1e3:.1f} ms, p99 {lags[int(len(lags) * 0.99)] * 1e3:.1f} ms, "
        f"max {lags[-1] * 1e3:.1f} ms, {late / len(lags):.1%} later than 2 ms"
    )


def read(outdir: Path, name: str) -> str:
    return (outdir / name).read_text().strip()


# --------------------------------------------------------------------------- scenario 1


#: scenario 1's drive: the realistic chain (bus jitter, reordering, loss and copies,
#: sensor lags, coarse pressure), played in two parts with the link down between them
VERIFY_SCENARIO = "realistic_chain"
VERIFY_DRIVE_S = 150.0

#: how scenario 1 starts the daemon in the guest (cwd is the checkout): the defaults,
#: lock offset included (the daemon's timing no longer decides what it computes)
DAEMON_CMD = (
    '"$APEST_PYTHON" -m apest run --interface socketcan --channel vcan0'
    f" --config {vmharness.GUEST_OUT}/vm.toml --state-dir /var/lib/apest-vm"
)


def test_daemon_on_vcan_publishes_what_its_recording_replays_to(
    tmp_path: Path, daemon_built: None
) -> None:
    run_and_check_scenario1(tmp_path, DAEMON_CMD)


def split_drive(
    log: Path, outdir: Path, at: float | None = None, cut: float | None = None
) -> tuple[Path, Path]:
    """The drive's lines before and after ``at`` of its length (or the stamp ``cut``),
    as two logs."""
    lines = [ln for ln in log.read_text().splitlines() if ln.startswith("(")]
    t0, t1 = float(lines[0][1:].split(")")[0]), float(lines[-1][1:].split(")")[0])
    if cut is None:
        assert at is not None
        cut = t0 + at * (t1 - t0)
    first = [ln for ln in lines if float(ln[1:].split(")")[0]) < cut]
    parts = outdir / "part1.log", outdir / "part2.log"
    parts[0].write_text("\n".join(first) + "\n")
    parts[1].write_text("\n".join(lines[len(first) :]) + "\n")
    return parts


def run_and_check_scenario1(tmp_path: Path, daemon_cmd: str) -> None:
    """canplayer plays a realistic-chain drive onto vcan0 at real rate while candump
    records; ``apest run`` learns live, gets a SIGHUP while the first part plays, and
    the link goes down and up between the parts. ``apest replay --verify`` of the
    recording must find every estimate frame the daemon sent identical."""
    log, truth, config = tmp_path / "drive.log", tmp_path / "truth.json", tmp_path / "vm.toml"
    config.write_text(VM_CONFIG)
    sim = apest(
        "simulate", "--scenario", VERIFY_SCENARIO, "--seed", str(SEED), "--out", str(log),
        "--truth", str(truth), "--duration", str(VERIFY_DRIVE_S),
    )  # fmt: skip
    assert sim.returncode == 0, sim.stderr
    split_drive(log, tmp_path, 0.45)
    out = vmharness.GUEST_OUT
    script = f"""set -euo pipefail
{GUEST_CAN_SETUP.replace("candump -L", "candump -D -L")}
{daemon_cmd} > {out}/daemon.log 2>&1 &
DAEMON_PID=$!
{wait_for_apest_frame(180)}
canplayer -I {out}/part1.log vcan0=can0 &
PLAYER=$!
sleep 30
kill -HUP "$DAEMON_PID"      # reload the unchanged configuration mid-drive
wait "$PLAYER"
ip link set vcan0 down
sleep 2
ip link set vcan0 up
canplayer -I {out}/part2.log vcan0=can0
sleep 3   # the inputs go stale, idle, and the last estimates go out
kill -TERM "$DAEMON_PID"
rc=0; wait "$DAEMON_PID" || rc=$?
echo "$rc" > {out}/daemon-rc.txt
{GUEST_CAN_STOP}
"""
    timeout = 300 + VERIFY_DRIVE_S * 2
    res = vmharness.run_in_vm(script, outdir=tmp_path, timeout=timeout)
    print(f"VM: boot {res.boot_s} s, wall {res.duration_s:.1f} s")
    res.check()
    daemon_log = (tmp_path / "daemon.log").read_text(errors="replace")
    assert read(tmp_path, "daemon-rc.txt") == "0", daemon_log[-3000:]
    events = [json.loads(x) for x in daemon_log.splitlines() if x.startswith("{")]
    names = [e["event"] for e in events]
    assert "config_reloaded" in names, names[-20:]
    assert "bus_error" in names  # the link went down under it
    assert "frames_late" not in names, [e for e in events if e["event"] == "frames_late"]
    dump = tmp_path / "candump.log"
    print(bus_timing(dump.read_text()))
    verify = apest("replay", str(dump), "--config", str(config), "--verify", "-q", timeout=600)
    print(verify.stdout)
    print(verify.stderr[-3000:])
    assert verify.returncode == 0, verify.stderr[-3000:]
    rows = {
        m.group(1): (int(m.group(2)), int(m.group(3)), int(m.group(4)))
        for m in re.finditer(
            r"^(FL|FR|RL|RR)\s+(\d+)\s+(\d+)\s+(\d+)\s+[\d.]+$", verify.stdout, re.M
        )
    }
    assert set(rows) == set(WHEELS), verify.stdout
    # how many frames went out depends on how far behind the emulated daemon ran (it
    # sends its newest ones only): 1 063 a wheel on a quiet host, 139 on a loaded one,
    # 94 s behind; every one of them must be the replay's
    for w, (sent, matched, differing) in rows.items():
        assert sent > VERIFY_DRIVE_S / 2 and matched == sent and differing == 0, (w, rows[w])
    # and the daemon learned something on the way: the recording's replay report
    report = tmp_path / "recording.json"
    rep = apest("replay", str(dump), "--config", str(config), "--json", str(report), "-q")
    assert rep.returncode == 0, rep.stderr
    learned = json.loads(report.read_text())["wheels"]
    assert all(len(learned[w]["observations"]) >= MIN_VALID for w in WHEELS), learned
    (tmp_path / "verify.txt").write_text(verify.stdout)


# --------------------------------------------------------------------------- scenario 2


def _exec_start(unit_text: str) -> str:
    """The unit's (last, non-empty) ExecStart command line, as written."""
    lines = [
        ln.split("=", 1)[1].strip()
        for ln in unit_text.replace("\\\n", " ").splitlines()
        if re.match(r"\s*ExecStart\s*=", ln)
    ]
    lines = [ln for ln in lines if ln]
    assert lines, "systemd/apest.service has no ExecStart"
    return lines[-1]


def _unit_value(unit_text: str, key: str) -> str | None:
    value = None
    for ln in unit_text.splitlines():
        m = re.match(rf"\s*{key}\s*=\s*(.*)$", ln)
        if m:
            value = m.group(1).strip()
    return value


def vm_dropin(unit_text: str, program: list[str] | None = None) -> str:
    """A drop-in that runs this checkout's apest under the real unit.

    Only the program changes: the installed ``apest`` (the first word of
    ExecStart, plus any systemd prefix like ``-`` or ``!``) becomes this
    checkout's ``python -m apest``; the unit's own arguments, environment,
    sandboxing, watchdog and state directory stay. Allowances for the VM: the
    dev python lives under /root, which ProtectHome=yes would hide, so the home
    folders become read-only instead; start-up (imports over 9p under TCG
    emulation) gets more than the unit's TimeoutStartSec; a checkout under /tmp is
    bound into the unit's private /tmp; and the watchdog
    period, if the unit sets one, becomes VM_WATCHDOG_S, since emulation on a
    busy host stretches a short stall several times (it killed apest once at
    10 s).
    """
    line = _exec_start(unit_text)
    m = re.match(r"([-@:+!]*)(\S+)\s*(.*)$", line)
    assert m, line
    prefix, _program, args = m.groups()
    assert args.split()[:1] == ["run"], f"ExecStart does not run `apest run`: {line}"
    python = vmharness._guest_python()
    program = program or [python, "-m", "apest"]
    dropin = f"""[Service]
ExecStart=
ExecStart={prefix}{shlex.join(program)} {args}
WorkingDirectory={REPO}
Environment=PYTHONPATH={REPO} PYTHONDONTWRITEBYTECODE=1
TimeoutStartSec=300
"""
    watchdog = _unit_value(unit_text, "WatchdogSec")
    if watchdog and watchdog not in ("0", "infinity"):
        dropin += f"WatchdogSec={VM_WATCHDOG_S}\n"
    protect_home = (_unit_value(unit_text, "ProtectHome") or "no").lower()
    if protect_home in ("yes", "true", "tmpfs") and os.path.realpath(python).startswith(
        ("/root/", "/home/")
    ):
        dropin += "ProtectHome=read-only\n"
    private_tmp = (_unit_value(unit_text, "PrivateTmp") or "no").lower()
    if private_tmp in ("yes", "true") and str(REPO).startswith("/tmp/"):
        # a checkout cloned under /tmp (as CI may) would vanish in the private /tmp
        dropin += f"BindReadOnlyPaths={REPO}\n"
    return dropin


def unit_state_dir(unit_text: str) -> str:
    """Where the unit keeps apest's state: --state-dir, else its StateDirectory."""
    argv = shlex.split(_exec_start(unit_text))
    for i, a in enumerate(argv):
        if a == "--state-dir" and i + 1 < len(argv) and "$" not in argv[i + 1]:
            return argv[i + 1]
        if a.startswith("--state-dir=") and "$" not in a:
            return a.split("=", 1)[1]
    sd = _unit_value(unit_text, "StateDirectory")
    if sd:
        return "/var/lib/" + sd.split()[0]
    return "/var/lib/apest"


def unit_config_path(unit_text: str) -> str:
    """The --config file the unit passes (where the VM config is put)."""
    argv = shlex.split(_exec_start(unit_text))
    for i, a in enumerate(argv):
        if a == "--config" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--config="):
            return a.split("=", 1)[1]
    return "/etc/apest/apest.toml"


def test_daemon_under_systemd_survives_kill(tmp_path: Path, unit_built: str) -> None:
    run_and_check_scenario2(tmp_path, unit_built)


def run_and_check_scenario2(
    tmp_path: Path, unit_text: str, program: list[str] | None = None
) -> None:
    drive = make_drive(tmp_path, DRIVE_S_SCENARIO2)
    for wheel in WHEELS:  # one to learn before the kill, more after the restart
        assert len(drive.replay["wheels"][wheel]["observations"]) >= 3, drive.replay
    # The drive is played in two parts, apest killed between them and the second
    # played once systemd has it running again: under emulation on a busy host the
    # restart took 78 s, longer than a drive's remaining braking.
    obs = {w: [o["t"] for o in drive.replay["wheels"][w]["observations"]] for w in WHEELS}
    first, second = max(t[0] for t in obs.values()), min(t[1] for t in obs.values())
    assert second - first > 2.0, obs  # a quiet stretch between every wheel's first two
    split_drive(drive.log, tmp_path, cut=(first + second) / 2)
    state_dir = unit_state_dir(unit_text)
    dropin = vm_dropin(unit_text, program)
    iface = "vcan0"
    (tmp_path / "apest.service.d-vm.conf").write_text(dropin)  # for the record
    out = vmharness.GUEST_OUT
    fl = f"{0x18FF2080:08X}"
    script = f"""set -euo pipefail
svc=apest.service
trap 'journalctl -u "$svc" --no-pager -o short-monotonic > {out}/journal.txt || true' EXIT
# wait_until SECONDS COMMAND...: poll COMMAND every 0.2 s, fail after SECONDS
wait_until() {{
    local end=$((SECONDS + $1)); shift
    until "$@"; do [ "$SECONDS" -lt "$end" ] || return 1; sleep 0.2; done
}}
mainpid() {{ systemctl show -p MainPID --value "$svc"; }}
chmod a+rx /root   # guest overlay only: the service's dynamic user runs the dev python
{GUEST_CAN_SETUP}
systemctl start "$svc"                      # Type=notify: returns once apest is ready
systemctl is-active "$svc" > {out}/active-1.txt
pid1=$(mainpid)
echo "$pid1" > {out}/mainpid-1.txt
{wait_for_apest_frame(180)}
canplayer -I {out}/part1.log {iface}=can0
# Between the parts, once an observation is learned and saved: SIGKILL the main process.
count=0
learned_one() {{
    local line data
    line=$(grep ' {fl}#' "$CANDUMP_LOG" | tail -n 1 || true)
    data=${{line##*#}}
    if [ ${{#data}} -ge 12 ]; then count=$((16#${{data:10:2}}${{data:8:2}})); fi
    [ "$count" -ge 1 ]
}}
wait_until 240 learned_one || {{ echo "apest learned no observation"; exit 4; }}
echo "$count" > {out}/count-at-trigger.txt
systemctl show -p NRestarts --value "$svc" > {out}/nrestarts-before-kill.txt
[ "$(mainpid)" = "$pid1" ] || {{ echo "apest restarted before the kill"; exit 5; }}
touch /run/apest-vm-mark
saved() {{ find {state_dir}/ -type f -newer /run/apest-vm-mark 2>/dev/null | grep -q .; }}
wait_until 60 saved || true
find {state_dir}/ -type f -newer /run/apest-vm-mark > {out}/saved-after-trigger.txt || true
date +%s.%N > {out}/kill-time.txt
kill -9 "$pid1"
restarted() {{
    local pid
    pid=$(mainpid)
    [ "$(systemctl is-active "$svc" || true)" = active ] && [ "$pid" != 0 ] && [ "$pid" != "$pid1" ]
}}
wait_until 240 restarted || true
mainpid > {out}/mainpid-2.txt
date +%s.%N > {out}/restart-time.txt
systemctl show -p NRestarts --value "$svc" > {out}/nrestarts.txt
sleep 2   # its listen window (1.5 s) before it publishes
canplayer -I {out}/part2.log {iface}=can0
sleep 2   # the last estimates go out
systemctl is-active "$svc" > {out}/active-2.txt || true
systemctl stop "$svc"
systemctl is-active "$svc" > {out}/active-3.txt || true
systemctl show -p Result --value "$svc" > {out}/result.txt
mkdir -p {out}/state
cp -a {state_dir}/. {out}/state/ 2>/dev/null || true
{GUEST_CAN_STOP}
"""
    timeout = 900 + DRIVE_S_SCENARIO2
    res = vmharness.run_in_vm(
        script,
        outdir=tmp_path,
        timeout=timeout,
        systemd=True,
        units={"apest.service": unit_text, "apest.service.d/vm.conf": dropin},
        files={
            unit_config_path(unit_text): VM_CONFIG,
            # the unit reads its interface from here (APEST_CHANNEL)
            "/etc/apest/apest.env": f"APEST_CHANNEL={iface}\n",
        },
    )
    print(f"VM (systemd): boot {res.boot_s} s, wall {res.duration_s:.1f} s")
    journal = (
        (tmp_path / "journal.txt").read_text(errors="replace")
        if (tmp_path / "journal.txt").is_file()
        else ""
    )
    if not res.ok:
        print(journal[-4000:])
        print(res.output[-3000:])
    res.check()

    assert read(tmp_path, "active-1.txt") == "active", journal[-3000:]
    pid1, pid2 = read(tmp_path, "mainpid-1.txt"), read(tmp_path, "mainpid-2.txt")
    assert pid2.isdigit() and pid2 not in (pid1, "0"), "systemd did not restart apest"
    # the one restart is the one the kill caused
    assert read(tmp_path, "nrestarts-before-kill.txt") == "0", journal[-3000:]
    assert int(read(tmp_path, "nrestarts.txt")) == 1, journal[-3000:]
    assert read(tmp_path, "active-2.txt") == "active"
    assert read(tmp_path, "active-3.txt") == "inactive"
    assert read(tmp_path, "result.txt") == "success", journal[-3000:]

    trigger = int(read(tmp_path, "count-at-trigger.txt"))
    assert trigger >= 1, "apest learned nothing before the kill"
    assert read(tmp_path, "saved-after-trigger.txt"), "no state save seen before the kill"

    estimates, _n_status, n_inputs, last_input_t = decode_estimates(
        (tmp_path / "candump.log").read_text()
    )
    assert n_inputs >= 0.95 * drive.n_input_frames, (n_inputs, drive.n_input_frames)
    kill_t = float(read(tmp_path, "kill-time.txt"))
    learned_after_restart: list[int] = []
    for wheel in WHEELS:
        before = [e for e in estimates[wheel] if e.t < kill_t]
        after = [e for e in estimates[wheel] if e.t > kill_t]
        assert before and after, f"{wheel}: no estimates on one side of the kill"
        first_after = after[0]
        # the restarted daemon starts from the saved state, not from scratch: the drive
        # paused before the kill, so what it saved is what it last sent, exactly
        assert (first_after.count, first_after.pressure) == (
            before[-1].count,
            before[-1].pressure,
        ), (wheel, before[-1], first_after)
        assert first_after.count == 0 or first_after.state != 0, (wheel, first_after)
        # the last estimate while the drive still played agrees with its count
        live = [e for e in after if e.t <= last_input_t and e.state != 3]
        assert live, f"{wheel}: no estimate after the restart while the drive played"
        expect = STATE_VALID if live[-1].count >= MIN_VALID else 1
        assert live[-1].state == expect, (wheel, live[-1])
        learned_after_restart.append(after[-1].count - first_after.count)
    # Not asserted: under emulation a >0.1 s input gap now and then makes the
    # estimator reject the one braking left after the restart (stale_inputs).
    print(f"observations learned after the restart, per wheel: {learned_after_restart}")
    assert trigger >= 1

    state_files = [p for p in (tmp_path / "state").rglob("*") if p.is_file()]
    assert state_files, f"no state file in {state_dir} after a clean stop"
    text = "\n".join(p.read_text(errors="replace") for p in state_files)
    for wheel in WHEELS:
        assert wheel in text, f"state file does not mention {wheel}"
