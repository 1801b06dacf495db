"""Start-up time of the command line, and how many cores a replay keeps busy.

Whole processes, as a user starts them, interleaved (one run of each command in
turn, ``--repeat`` rounds) and summarised by the median:

- ``python -c pass``: the interpreter alone, the baseline of every ratio;
- ``apest --help``, ``apest run --help``, ``apest replay --help``: the CLI's own
  start-up (argument parsing loads no sub-command's numerical code);
- ``apest run --interface virtual`` until READY=1 (read from a NOTIFY_SOCKET
  this script listens on, as systemd does): everything the daemon loads before
  its first tick (numpy, python-can, cantools, the DBC, the engine);
- ``apest replay LOG`` of a simulated drive: wall time, and CPU time (user +
  system) over wall time, with apest's default of one BLAS thread and with the
  thread pool numpy would start by itself (``OPENBLAS_NUM_THREADS`` = cores).

    .venv/bin/python bench/startup.py [--repeat 7] [--minutes 10]
    .venv/bin/python bench/startup.py --ready-only --baseline out/apest-base

``--baseline DIR`` adds ``apest run`` until READY=1 of the apest tree in DIR (``git
archive REV apest dbc | tar -x -C DIR``, run with ``PYTHONPATH=DIR``), interleaved
with the checkout's; ``--ready-only`` times the interpreter and the READYs alone.

Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
APEST = [str(BIN / "apest")]


def wall(cmd: list[str], env: dict[str, str] | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env)
    return time.perf_counter() - t0


#: CPU seconds (user + system) and RSS (MB) of each process at its READY=1, by tree
READY_CPU: dict[str, list[float]] = {}
READY_RSS: dict[str, list[float]] = {}


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _cpu_s(pid: int) -> float:
    """utime + stime of a process, from /proc (clock ticks of 10 ms)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def until_ready(workdir: Path, tree: Path | None = None) -> float:
    """Seconds from spawning ``apest run --interface virtual`` to its READY=1 (``tree``:
    the apest source tree to run instead of the installed one)."""
    path = workdir / "notify.sock"
    path.unlink(missing_ok=True)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(30.0)
    env = dict(os.environ, NOTIFY_SOCKET=str(path))
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    cmd = [*APEST, "run", "--interface", "virtual", "--channel", "bench"]
    cmd += ["--state-dir", str(workdir / "state"), "--log-level", "error"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while True:
            msg = sock.recv(4096).decode(errors="replace")
            if "READY=1" in msg.split("\n"):
                took = time.perf_counter() - t0
                READY_CPU.setdefault(str(tree), []).append(_cpu_s(proc.pid))
                READY_RSS.setdefault(str(tree), []).append(_rss_mb(proc.pid))
                return took
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        sock.close()


def cpu_over_wall(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall s, CPU s / wall s) of one run of ``cmd`` (its children's rusage)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = wall(cmd, env)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return t, cpu / t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7, help="rounds (median of these)")
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the replayed drive")
    ap.add_argument("--baseline", type=Path, help="an apest source tree to time READY=1 of too")
    ap.add_argument("--ready-only", action="store_true", help="the interpreter and READY=1 only")
    args = ap.parse_args(argv)
    cores = os.cpu_count() or 1
    print(f"# apest start-up ({platform.python_version()}, {platform.machine()}, {cores} cores)")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        log = work / "drive.log"
        subprocess.run(  # the replays' drive (a short one with --ready-only: unused)
            [
                *APEST,
                *("simulate", "--scenario", "all_wheels_flat", "--seed", "1"),
                *("--out", str(log), "--truth", str(work / "t.json")),
                *("--duration", str(1 if args.ready_only else args.minutes * 60)),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        replay = [*APEST, "replay", str(log), "-q", "--json", str(work / "r.json")]
        own = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
        pool = dict(own, OPENBLAS_NUM_THREADS=str(cores), OMP_NUM_THREADS=str(cores))
        runs: dict[str, Callable[[], float]] = {
            "python -c pass": lambda: wall([sys.executable, "-c", "pass"]),
            "apest --help": lambda: wall([*APEST, "--help"]),
            "apest run --help": lambda: wall([*APEST, "run", "--help"]),
            "apest replay --help": lambda: wall([*APEST, "replay", "--help"]),
            "apest run until READY=1": lambda: until_ready(work),
        }
        if args.baseline is not None:
            base_tree = args.baseline.resolve()
            runs["baseline: apest run until READY=1"] = lambda: until_ready(work, base_tree)
        if args.ready_only:
            runs = {k: v for k, v in runs.items() if k == "python -c pass" or "READY" in k}
        times: dict[str, list[float]] = {k: [] for k in runs}
        replays: dict[str, list[tuple[float, float]]] = {"1 thread (apest)": [], "pool": []}
        for _ in range(args.repeat):
            for name, run in runs.items():
                times[name].append(run())
            if not args.ready_only:
                replays["1 thread (apest)"].append(cpu_over_wall(replay, own))
                replays["pool"].append(cpu_over_wall(replay, pool))
    base = statistics.median(times["python -c pass"])
    print("\n| command | median s | min s | vs python -c pass |\n|---|---|---|---|")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| `{name}` | {med:.3f} | {min(ts):.3f} | {med / base:.1f}x |")
    for tree, cpu in READY_CPU.items():
        name = "installed" if tree == "None" else tree
        rss = statistics.median(READY_RSS[tree])
        print(
            f"CPU s until READY=1 ({name}): median {statistics.median(cpu):.3f}, RSS {rss:.1f} MB"
        )
    if args.ready_only:
        print(f"\nload average {os.getloadavg()[0]:.2f}")
        return 0
    print(f"\nreplay of a {args.minutes:g}-minute drive, median of {args.repeat}:\n")
    print("| BLAS threads | wall s | CPU s / wall s |\n|---|---|---|")
    for name, rs in replays.items():
        label = name if name != "pool" else f"{cores} (numpy's default)"
        wall_med = statistics.median(r[0] for r in rs)
        ratio = statistics.median(r[1] for r in rs)
        print(f"| {label} | {wall_med:.3f} | {ratio:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
