"""``bench/daemon_load.py --vm``: ``apest run`` on a real vcan in the QEMU VM.

The guest (tests/vm/vmharness.py, docs/vm.md) brings up vcan0, starts candump
into its tmpfs, times a fixed pure-Python loop three times (its speed against
the host's, measured the same way before and after the boot), starts
``apest run --interface socketcan --channel vcan0`` with the built-in
configuration, and once apest publishes plays the simulator's all-wheel drive (4 input
messages at 100 Hz: wheel speeds, pressures, driver, vehicle) with ``canplayer``
at its real rate. After a warm-up it sends SIGUSR1 (a ``health`` report opens the
window), samples the daemon's utime+stime (/proc/PID/stat) and VmRSS every
``sample`` s for ``duration`` s, sends SIGUSR1 again (the ``health`` report of the
window: tick p50/p99/max, overruns) and stops everything. Latency is read from
candump's kernel stamps: each APEST_EstimateRR frame against the last input frame
(EBS_Vehicle, the last of a bus cycle) before it. candump's and canplayer's CPU are
sampled with apest's: C programs on the same traffic in the same guest, the floor
apest's CPU is given against (``apest_over_candump``), a ratio that holds across
machines where the emulated figures do not.

TCG emulates the CPU: the raw CPU figure is the emulated guest's; ``cpu_pct_scaled``
divides it by the guest's speed factor (guest loop time / host loop time).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "vm"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import vmharness  # noqa: E402
from _drive import sim_log  # noqa: E402
from guestcan import GUEST_CAN_SETUP, GUEST_CAN_STOP, parse_candump  # noqa: E402

LAST_INPUT = 0x18FF130B
LAST_ESTIMATE = 0x18FF2380
WARMUP_S = 30.0

#: a fixed pure-Python loop: its time in the guest over its time on the host is the
#: emulation's speed factor
SPEED_LOOP = (
    "import time\n"
    "t = time.perf_counter()\n"
    "d = {}\n"
    "for i in range(1_000_000):\n"
    "    d[i & 1023] = (i * 7) % 13 + len(str(i & 255))\n"
    "print(f'{time.perf_counter() - t:.4f}')\n"
)


def host_loop_s(python: str, runs: int = 3) -> list[float]:
    out = []
    for _ in range(runs):
        res = subprocess.run([python, "-c", SPEED_LOOP], capture_output=True, text=True, check=True)
        out.append(float(res.stdout.strip()))
    return out


def guest_script(drive: str, runs: list[tuple[str, str, float]], sample: float) -> str:
    """The guest's script: for each ``(label, pythonpath, duration)``, apest run with that
    code (an empty pythonpath: the checkout) on a freshly played drive."""
    out = vmharness.GUEST_OUT
    body = []
    for label, pythonpath, duration in runs:
        n = max(1, round(duration / sample))
        env = f"PYTHONPATH={pythonpath} " if pythonpath else ""
        prof = f"-m cProfile -o {out}/{label}/profile.out " if label.endswith("profile") else ""
        body.append(f"measure {label} {n} '{env}' '{prof}'")
    joined = "\n".join(body)
    return f"""set -euo pipefail
{GUEST_CAN_SETUP}
echo "bench: vcan0 up, candump running"
cp {drive} /run/drive.log
for i in 1 2 3; do "$APEST_PYTHON" -c "{SPEED_LOOP}" >> {out}/speed-guest.txt; done
echo "bench: speed loop done: $(cat {out}/speed-guest.txt | tr '\\n' ' ')"
getconf CLK_TCK > {out}/clk_tck.txt
"$APEST_PYTHON" bench/_vm_recv.py vcan0 > {out}/recv.json || echo "bench: _vm_recv failed"
echo "bench: receive cost: $(cat {out}/recv.json)"
measure() {{
    local label=$1 n=$2 env=$3 prof=$4
    local dir={out}/$label
    mkdir -p $dir /run/apest-state-$label
    env -C /run $env "$APEST_PYTHON" -c "import apest; print(apest.__file__)" > $dir/code.txt
    date +%s.%N > $dir/daemon-start.txt
    # from /run: `python -m` puts the working directory (the checkout) first on
    # sys.path, ahead of PYTHONPATH, and the variant's code would not be the one run
    env -C /run $env "$APEST_PYTHON" $prof -m apest run --interface socketcan --channel vcan0 \\
        --state-dir /run/apest-state-$label > $dir/daemon.log 2>&1 &
    local pid=$!
    for i in $(seq 1 1500); do
        grep -q '"event": "started"' $dir/daemon.log && break
        sleep 0.2
    done
    sleep 3
    echo "bench: $label: apest started, playing the drive"
    canplayer -I /run/drive.log vcan0=can0 &
    local player=$!
    sleep {WARMUP_S}
    kill -USR1 $pid
    date +%s.%N > $dir/window-start.txt
    sample $pid $dir $player
    for i in $(seq 1 $n); do
        sleep {sample}; sample $pid $dir $player; echo "bench: $label sample $i/$n"
    done
    kill -USR1 $pid
    date +%s.%N > $dir/window-end.txt
    sleep 2
    kill $player || true
    wait $player || true
    echo "bench: $label: stopping apest"
    kill -TERM $pid || true
    for i in $(seq 1 300); do kill -0 $pid 2>/dev/null || break; sleep 0.2; done
    if kill -0 $pid 2>/dev/null; then
        echo "bench: $label: apest did not stop in 60 s"; kill -9 $pid
    fi
    local rc=0; wait $pid || rc=$?
    echo "$rc" > $dir/daemon-rc.txt
    echo "bench: $label: apest exited $rc"
}}
cputimes() {{  # utime and stime of a process, in clock ticks
    cut -d')' -f2 /proc/$1/stat | awk '{{print $12, $13}}'
}}
sample() {{  # apest's CPU and RSS, then candump's and canplayer's CPU (the C floor)
    echo "$(cut -d' ' -f1 /proc/uptime) $(date +%s.%N) $(cputimes $1) \\
$(awk '/^VmRSS/ {{print $2}}' /proc/$1/status) $(cputimes $CANDUMP_PID) $(cputimes $3)" \\
        >> $2/samples.txt
}}
{joined}
cat /proc/loadavg > {out}/guest-loadavg.txt
echo "bench: stopping candump"
{GUEST_CAN_STOP}
echo "bench: done"
"""


def _slope_per_hour(ts: list[float], vs: list[float]) -> float:
    if len(ts) < 3:
        return float("nan")
    mt, mv = statistics.fmean(ts), statistics.fmean(vs)
    den = sum((t - mt) ** 2 for t in ts)
    return sum((t - mt) * (v - mv) for t, v in zip(ts, vs, strict=True)) / den * 3600


def _pct(vals: list[float], q: float) -> float:
    s = sorted(vals)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


def vm_figures(
    duration: float,
    sample: float,
    baseline: Path | None = None,
    baseline_s: float = 0.0,
    profile_s: float = 0.0,
) -> dict[str, Any]:
    """Boot the VM, run the guest script, and read its files into figures: the
    checkout's apest, after ``baseline`` (a copy of another version's ``apest`` package,
    under the checkout so the guest sees it) for ``baseline_s`` if given."""
    total = duration + baseline_s + profile_s + 3 * WARMUP_S
    # the simulator's all-wheel drive on a flat road, as `apest simulate` makes it and
    # the VM's scenario 1 plays (the bench's stress drive, a braking every 9 s with its
    # event fit, saturates the emulated guest: docs/performance.md)
    longest = max(duration, baseline_s, profile_s) + WARMUP_S + 60
    drive = sim_log("all_wheels_flat", 15.0 if longest <= 900 else float(int(longest / 60) + 1))
    (ROOT / "out").mkdir(exist_ok=True)
    outdir = Path(tempfile.mkdtemp(prefix="vmload-", dir=ROOT / "out"))
    python = vmharness._guest_python()
    host_before = host_loop_s(python)
    runs: list[tuple[str, str, float]] = []
    if baseline is not None:
        runs.append(("baseline", str(baseline.resolve()), baseline_s))
    # the checkout as it is now, copied: edits made while the VM runs do not reach it
    snap = outdir / "checkout-code"
    ignore = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "apest", snap / "apest", symlinks=True, ignore=ignore)
    shutil.copytree(ROOT / "dbc", snap / "dbc", symlinks=True, ignore=ignore)
    runs.append(("checkout", str(snap), duration))
    if profile_s > 0:
        runs.append(("checkout-profile", str(snap), profile_s))
    script = guest_script(str(drive), runs, sample)
    res = vmharness.run_in_vm(script, outdir=outdir, timeout=total + 900)
    host_after = host_loop_s(python)
    print(f"VM: boot {res.boot_s} s, wall {res.duration_s:.0f} s, files in {outdir}")
    res.check()
    guest_loop = [float(x) for x in (outdir / "speed-guest.txt").read_text().split()]
    host_loop = host_before + host_after
    factor = statistics.median(guest_loop) / statistics.median(host_loop)
    tck = int((outdir / "clk_tck.txt").read_text().strip())
    dump = parse_candump((outdir / "candump.log").read_text())
    figures: dict[str, Any] = {
        "boot_s": res.boot_s,
        "guest_speed_factor": round(factor, 2),
        "guest_loop_s": guest_loop,
        "host_loop_s": host_loop,
        "guest_loadavg": (outdir / "guest-loadavg.txt").read_text().strip(),
        "host_loadavg_1min_at_end": round(os.getloadavg()[0], 2),
        "outdir": str(outdir),
    }
    recv = outdir / "recv.json"
    if recv.is_file() and recv.read_text().strip():
        figures["receive_us_per_frame"] = json.loads(recv.read_text())["us_per_frame"]
    for label, _path, _s in runs:
        figures[label] = _run_figures(outdir / label, tck, factor, dump)
    return figures


def print_profile(outdir: Path, top: int = 30) -> None:
    """The guest's cProfile of apest run (its main thread: receive, decode, core, send)."""
    import io
    import pstats

    path = outdir / "checkout-profile" / "profile.out"
    if not path.is_file():
        return
    buf = io.StringIO()
    st = pstats.Stats(str(path), stream=buf)
    st.sort_stats("tottime").print_stats(top)
    st.sort_stats("cumulative").print_stats(top)
    print("\n## cProfile of apest run in the guest (main thread), own and cumulative time")
    print(buf.getvalue())


def _run_figures(
    d: Path, tck: int, factor: float, dump: list[tuple[float, str, int, bool, bytes]]
) -> dict[str, Any]:
    rows = [line.split() for line in (d / "samples.txt").read_text().splitlines()]
    up = [float(r[0]) for r in rows]
    cpu = [(int(r[2]) + int(r[3])) / tck for r in rows]
    rss = [int(r[4]) / 1024 for r in rows]
    span = up[-1] - up[0]
    cpu_raw = 100 * (cpu[-1] - cpu[0]) / span
    # candump (every frame on vcan0 received, formatted and written) and canplayer (the
    # inputs read and sent): C programs on the same traffic in the same guest, so the
    # ratio to them holds across machines where absolute figures do not
    floor: dict[str, float] = {}
    if all(len(r) >= 9 for r in rows):
        for name, col in (("candump", 5), ("canplayer", 7)):
            ticks = [int(r[col]) + int(r[col + 1]) for r in rows]
            floor[name] = 100 * (ticks[-1] - ticks[0]) / tck / span
    per_sample = [
        round(100 * (cpu[i + 1] - cpu[i]) / (up[i + 1] - up[i]), 2) for i in range(len(up) - 1)
    ]
    health = []
    for line in (d / "daemon.log").read_text(errors="replace").splitlines():
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        if ev.get("event") == "health":
            health.append(ev)
    # the first report (SIGUSR1) opens the window; the ones after it cover the window
    # (the daemon's own every 10 min may split it): their counts add up, and of their
    # tick percentiles the worst is given
    win = health[1:] or health[-1:]
    h: dict[str, Any] = {}
    if win:
        h = {k: sum(e[k] for e in win) for k in ("ticks", "core_ticks", "overruns", "window_s")}
        h["window_s"] = round(h["window_s"], 3)
        for k in ("tick_ms_p50", "tick_ms_p99", "tick_ms_max"):
            h[k] = max(e[k] for e in win)
        h["frames"] = {k: sum(e["frames"][k] for e in win) for k in win[0]["frames"]}
        h["decode"] = {k: sum(e["decode"][k] for e in win) for k in win[0]["decode"]}
        h["reports"] = len(win)
    w0 = float((d / "window-start.txt").read_text())
    w1 = float((d / "window-end.txt").read_text())
    lat: list[float] = []
    last_in = None
    n_in = 0
    for ts, _ch, ident, ext, _data in dump:
        if not ext or not w0 <= ts <= w1:
            continue
        if ident == LAST_INPUT:
            last_in = ts
            n_in += 1
        elif ident == LAST_ESTIMATE and last_in is not None:
            lat.append(ts - last_in)
    core = h.get("core_ticks") or 0
    # CPU per bus cycle the core was ticked for, as % of a core at 100 cycles a second:
    # what the daemon would use if it kept up (a saturated guest ticks less often)
    cpu_s = cpu[-1] - cpu[0]
    per_cycle = 100 * cpu_s / (core * 0.01) if core else float("nan")
    return {
        "duration_s": round(span, 1),
        "cpu_pct_raw": round(cpu_raw, 2),
        "cpu_pct_scaled": round(cpu_raw / factor, 3),
        "core_ticks": core,
        "cpu_pct_at_100hz_raw": round(per_cycle, 2),
        "cpu_pct_at_100hz_scaled": round(per_cycle / factor, 3),
        "cpu_pct_per_sample": per_sample,
        "candump_cpu_pct_raw": round(floor.get("candump", math.nan), 3),
        "canplayer_cpu_pct_raw": round(floor.get("canplayer", math.nan), 3),
        "apest_over_candump": round(cpu_raw / floor["candump"], 1)
        if floor.get("candump")
        else None,
        "rss_mb_start": round(rss[0], 1),
        "rss_mb_end": round(rss[-1], 1),
        "rss_mb_max": round(max(rss), 1),
        "rss_mb_per_hour": round(_slope_per_hour(up, rss), 2),
        "rss_mb_samples": [round(v, 1) for v in rss],
        "ticks": h.get("ticks"),
        "tick_ms_p50": h.get("tick_ms_p50"),
        "tick_ms_p99": h.get("tick_ms_p99"),
        "tick_ms_max": h.get("tick_ms_max"),
        "overruns": h.get("overruns"),
        "health_window_s": h.get("window_s"),
        "health_reports": h.get("reports"),
        "latency_ms_p50": round(1e3 * _pct(lat, 0.5), 3),
        "latency_ms_p99": round(1e3 * _pct(lat, 0.99), 3),
        "latency_ms_max": round(1e3 * max(lat), 3) if lat else None,
        "estimate_publications": len(lat),
        "input_cycles_on_bus": n_in,
        "frames": h.get("frames"),
        "decode": h.get("decode"),
        "daemon_rc": (d / "daemon-rc.txt").read_text().strip(),
        "code": (d / "code.txt").read_text().strip(),
    }
