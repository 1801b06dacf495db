"""The x86_64 bundle installed on a computer with no network, run by a real systemd.

The VM (vmharness.py, docs/vm.md) has no network device; the bundle comes in through
/vmout, as it would on a USB stick, and PATH is a system's (no checkout, no dev venv):
install.sh makes /opt/apest a venv of the guest's /usr/bin/python3 and installs the
bundle's wheels with its own pip (``--no-index --require-hashes``), then the unit, the
configuration (the VM's, placed before the install, is kept) and the docs. Then, under
systemd as PID 1, with only the emulation allowances of the other VM tests in a
drop-in (``TimeoutStartSec=300``, ``WatchdogSec=60``):

1. the unit's Documentation= files exist; ``systemd-analyze security`` rates it <= 1.2;
2. ``systemctl start`` returns once apest sent READY=1 (Type=notify); a drive played
   with canplayer on vcan0 gets estimates on vcan0, decoded with the DBC the installed
   ``apest dbc`` gives out (and by the installed cantools in the guest);
3. ``systemctl reload`` (SIGHUP) is taken by the same process (``config_reloaded``);
   ``systemctl stop`` ends it with ``Result=success`` and the state saved; the next
   start logs ``state_restored`` and publishes the saved observation counts;
4. install.sh again, an upgrade while apest runs: it stops apest (which saves its
   state), keeps the configuration and the state, upgrades, and starts apest again,
   which restores the state;
5. ``install.sh --uninstall`` removes the venv, the unit and the files it wrote, keeps
   the learned state and says where it is.

The guest's install times are printed (and recorded in docs/daemon.md).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

import cantools
import pytest
import vmharness
from guestcan import GUEST_CAN_SETUP, GUEST_CAN_STOP, parse_candump
from test_vm_daemon import VM_CONFIG, make_drive, wait_for_apest_frame

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import bundling

pytestmark = [pytest.mark.vm, pytest.mark.usefixtures("vm_ready")]

WHEELS = ("FL", "FR", "RL", "RR")
DRIVE_S = 60.0
#: emulation allowances (TCG on a busy host), as tests/vm/test_vm_daemon.py's drop-in
DROPIN = """[Service]
TimeoutStartSec=300
WatchdogSec=60
"""
SECURITY_MAX = 1.2


def guest_script(bundle: str) -> str:
    out = vmharness.GUEST_OUT
    top = bundle.removesuffix(".tar.gz")
    return f"""set -euo pipefail
# a vehicle computer's PATH: no checkout's venv, no pyenv
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
svc=apest.service
out={out}
trap 'journalctl -u "$svc" -o json --no-pager > $out/journal.json || true
      journalctl -u "$svc" -o short-monotonic --no-pager > $out/journal.txt || true' EXIT
wait_until() {{
    local end=$((SECONDS + $1)); shift
    until "$@"; do [ "$SECONDS" -lt "$end" ] || return 1; sleep 0.2; done
}}
mainpid() {{ systemctl show -p MainPID --value "$svc"; }}
logged() {{ journalctl -u "$svc" -o cat --no-pager "_PID=$1" | grep -q "\\"event\\": \\"$2\\""; }}
stamp() {{ date +%s.%N > "$out/$1.time"; }}
timed_install() {{  # NAME ARGS...: run install.sh, keep its output and its time
    local name=$1; shift
    local t0; t0=$(date +%s.%N)
    ./install.sh "$@" > "$out/$name.txt" 2>&1
    echo "$t0 $(date +%s.%N)" > "$out/$name.time"
}}
ip -o link show > $out/links.txt
{GUEST_CAN_SETUP}
mkdir -p /var/tmp/bundle
tar xzf $out/{bundle} -C /var/tmp/bundle
cd /var/tmp/bundle/{top}

# 1. install; the unit as installed
timed_install install-1 --channel vcan0
systemctl show -p Documentation --value "$svc" > $out/documentation.txt
for doc in $(cat $out/documentation.txt); do
    test -f "${{doc#file://}}" && echo "${{doc#file://}}" >> $out/documentation-found.txt
done
systemd-analyze security "$svc" > $out/security.txt 2>&1 || true

# 2. start (Type=notify: systemctl returns once READY=1 came), a drive on vcan0
systemctl start "$svc"
systemctl show -p ActiveState -p SubState -p StatusText -p NRestarts "$svc" > $out/show-1.txt
pid1=$(mainpid); echo "$pid1" > $out/pid-1.txt
{wait_for_apest_frame(180)}
stamp play-start
canplayer -I $out/drive.log vcan0=can0
stamp play-end
sleep 2   # the last estimates go out
/opt/apest/bin/apest dbc --out /run/apest.dbc
cp /run/apest.dbc $out/apest.dbc
grep -E ' 18FF2[0-3]80#' "$CANDUMP_LOG" | tail -n 8 \\
    | /opt/apest/bin/python -m cantools decode --single-line /run/apest.dbc > $out/decoded.txt

# 3. reload, stop
systemctl reload "$svc"
wait_until 60 logged "$pid1" config_reloaded || {{ echo "no config_reloaded"; exit 3; }}
echo "$(mainpid) $(systemctl is-active "$svc")" > $out/after-reload.txt
systemctl stop "$svc"
systemctl show -p Result --value "$svc" > $out/result-1.txt
cp /var/lib/private/apest/state.json $out/state-1.json

# 3b. the next start restores the state
systemctl start "$svc"
pid2=$(mainpid); echo "$pid2" > $out/pid-2.txt
stamp start-2
wait_until 60 logged "$pid2" state_restored || {{ echo "no state_restored"; exit 4; }}
sleep 3   # its estimates, stale (the drive is over), with the restored counts

# 4. upgrade while apest runs
timed_install install-2
pid3=$(mainpid); echo "$pid3" > $out/pid-3.txt
systemctl is-active "$svc" > $out/active-3.txt || true
wait_until 60 logged "$pid3" state_restored || {{ echo "no state_restored after it"; exit 5; }}
systemctl stop "$svc"
systemctl show -p Result --value "$svc" > $out/result-3.txt

# 5. uninstall
./install.sh --uninstall > $out/uninstall.txt 2>&1
{{
    test -e /opt/apest && echo /opt/apest
    test -e /etc/systemd/system/apest.service && echo /etc/systemd/system/apest.service
    test -e /opt/apest/share/doc/apest/daemon.md && echo docs
    echo "LoadState=$(systemctl show -p LoadState --value "$svc")"
}} > $out/left.txt || true
ls /var/lib/private/apest > $out/state-after-uninstall.txt
{GUEST_CAN_STOP}
"""


def read(outdir: Path, name: str) -> str:
    return (outdir / name).read_text().strip()


def seconds(outdir: Path, name: str) -> float:
    t0, t1 = map(float, read(outdir, f"{name}.time").split())
    return t1 - t0


def journal_events(outdir: Path) -> list[tuple[int, dict[str, Any]]]:
    """(pid, apest's JSON line) of every apest log line in the guest's journal."""
    out = []
    for line in read(outdir, "journal.json").splitlines():
        entry = json.loads(line)
        message = entry.get("MESSAGE")
        if isinstance(message, str) and message.startswith("{"):
            try:
                out.append((int(entry["_PID"]), json.loads(message)))
            except (ValueError, KeyError):
                continue
    return out


def estimates(outdir: Path, dbc: Path) -> dict[str, list[tuple[float, dict[str, Any]]]]:
    db = cantools.database.load_file(str(dbc))
    names = {m.frame_id: m.name.removeprefix("APEST_Estimate") for m in db.messages}
    out: dict[str, list[tuple[float, dict[str, Any]]]] = {w: [] for w in WHEELS}
    for ts, _chan, ident, ext, data in parse_candump(read(outdir, "candump.log")):
        if ext and names.get(ident) in out:
            out[names[ident]].append((ts, db.decode_message(ident, data, decode_choices=False)))
    return out


def test_bundle_installs_runs_upgrades_and_uninstalls_under_systemd(tmp_path: Path) -> None:
    (bundle,) = bundling.build(tmp_path, ["x86_64"]).values()
    drive = make_drive(tmp_path, DRIVE_S)
    res = vmharness.run_in_vm(
        guest_script(bundle.name),
        outdir=tmp_path,
        timeout=2400,
        systemd=True,
        units={"apest.service.d/vm.conf": DROPIN},
        files={"/etc/apest/apest.toml": VM_CONFIG},
        memory_mb=1536,
    )
    journal = (tmp_path / "journal.txt").read_text() if (tmp_path / "journal.txt").exists() else ""
    times = {
        n: seconds(tmp_path, n)
        for n in ("install-1", "install-2")
        if (tmp_path / f"{n}.time").exists()
    }
    print(
        f"VM (systemd): boot {res.boot_s} s, wall {res.duration_s:.1f} s; install.sh: "
        + ", ".join(f"{n} {s:.1f} s" for n, s in times.items())
    )
    if not res.ok:
        print(journal[-4000:])
        print(res.output[-4000:])
    res.check()

    # no network on this computer: loopback and the vcan alone
    links = {
        ln.split(":")[1].strip().split("@")[0] for ln in read(tmp_path, "links.txt").splitlines()
    }
    assert links == {"lo"}, links

    # 1. installed from the bundle alone; the VM's configuration kept
    first = read(tmp_path, "install-1.txt")
    assert first.endswith("Next step: systemctl enable --now apest"), first
    assert "configuration   /etc/apest/apest.toml (kept)" in first
    assert "CAN interface   /etc/apest/apest.env (written): APEST_CHANNEL=vcan0" in first
    docs = read(tmp_path, "documentation.txt").split()
    assert docs and all(d.startswith("file:///opt/apest/share/doc/apest/") for d in docs)
    assert read(tmp_path, "documentation-found.txt").split() == [d[7:] for d in docs]
    security = read(tmp_path, "security.txt")
    m = re.search(r"Overall exposure level for apest\.service: (\d+\.\d+)", security)
    assert m, security[-2000:]
    print(f"systemd-analyze security apest.service: {m.group(1)}")
    assert float(m.group(1)) <= SECURITY_MAX

    # 2. READY=1 (systemctl start returned, active), its STATUS=, estimates on vcan0
    show = dict(ln.split("=", 1) for ln in read(tmp_path, "show-1.txt").splitlines())
    assert (show["ActiveState"], show["SubState"], show["NRestarts"]) == ("active", "running", "0")
    assert show["StatusText"], show
    events = journal_events(tmp_path)
    pid1 = int(read(tmp_path, "pid-1.txt"))
    started = [e for p, e in events if p == pid1 and e.get("event") == "started"]
    assert started and started[0]["interface"] == "socketcan" and started[0]["channel"] == "vcan0"
    est = estimates(tmp_path, tmp_path / "apest.dbc")  # the DBC the installed apest gave
    play = float(read(tmp_path, "play-start.time")), float(read(tmp_path, "play-end.time"))
    learned = {}
    for wheel in WHEELS:
        during = [v for t, v in est[wheel] if play[0] <= t <= play[1]]
        assert len(during) >= 3 * (play[1] - play[0]), (wheel, len(during))
        assert {v["EstimateState"] for v in during} <= {0, 1, 2, 3}
        learned[wheel] = max(int(v["ObservationCount"]) for _, v in est[wheel])
    replayed = {w: len(drive.replay["wheels"][w]["observations"]) for w in WHEELS}
    print(f"observations learned live: {learned}, by replay of the drive: {replayed}")
    assert all(n >= 1 for n in learned.values()), learned
    decoded = read(tmp_path, "decoded.txt")
    assert "APEST_EstimateRR(ApplicationPressure:" in decoded, decoded

    # 3. reload by the same process; a clean stop with the state saved
    assert read(tmp_path, "after-reload.txt") == f"{pid1} active"
    assert any(p == pid1 and e.get("event") == "config_reloaded" for p, e in events)
    assert read(tmp_path, "result-1.txt") == "success"
    saved = json.loads(read(tmp_path, "state-1.json"))
    counts = {w: saved["wheels"][w]["count"] for w in WHEELS}
    assert counts == learned, (counts, learned)

    # 3b. the next start restores the state and publishes its counts
    pid2 = int(read(tmp_path, "pid-2.txt"))
    (restored,) = [e for p, e in events if p == pid2 and e.get("event") == "state_restored"]
    assert {w: restored["wheels"][w]["n"] for w in WHEELS} == counts, restored
    after = float(read(tmp_path, "start-2.time"))
    for wheel in WHEELS:
        republished = [int(v["ObservationCount"]) for t, v in est[wheel] if t > after]
        assert republished and set(republished) == {counts[wheel]}, (wheel, republished)

    # 4. upgraded while running: stopped (state saved), configuration and state kept,
    # started again, state restored
    second = read(tmp_path, "install-2.txt")
    assert "stopping apest for the upgrade" in second, second
    assert "configuration   /etc/apest/apest.toml (kept)" in second
    assert "learned state   /var/lib/apest (kept: restored at the next start)" in second
    assert "apest was running: started again" in second, second
    pid3 = int(read(tmp_path, "pid-3.txt"))
    assert pid3 != pid2 and read(tmp_path, "active-3.txt") == "active"
    assert any(p == pid2 and e.get("event") == "state_saved" for p, e in events)
    (again,) = [e for p, e in events if p == pid3 and e.get("event") == "state_restored"]
    assert {w: again["wheels"][w]["n"] for w in WHEELS} == counts, again
    assert read(tmp_path, "result-3.txt") == "success"

    # 5. uninstalled: all gone but the state (and the VM's own drop-in), which it names
    gone = read(tmp_path, "uninstall.txt")
    assert "removed: /etc/systemd/system/apest.service" in gone and "/opt/apest" in gone, gone
    assert "The learned state is kept in /var/lib/apest" in gone
    assert "kept /etc/apest/apest.toml: install.sh did not write it" in gone
    assert read(tmp_path, "left.txt") == "LoadState=not-found"
    assert read(tmp_path, "state-after-uninstall.txt") == "state.json"
