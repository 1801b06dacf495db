"""Fleet replay across cores: ``apest fleet`` over N one-hour logs, whole processes.

N vehicles (default 20), each a folder with one 1-hour simulated log (1.44 M frames;
the same drive hard-linked into every folder, so each vehicle is the same work), are
replayed by ``apest fleet`` with a process pool of 1 and of ``--jobs`` processes, and
with a Dask LocalCluster of ``--jobs`` workers. The runs are interleaved (one of
each in turn, ``--repeat`` rounds, median). Printed per mode: wall seconds, frames/s
in all and per core used, and the speed-up over one process.

    .venv/bin/python bench/fleet_speed.py [--vehicles 20] [--jobs 2] [--repeat 3]

Prints figures; asserts nothing (docs/performance.md).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _drive import CACHE, resolve_log


def fleet_dir(log: Path, vehicles: int, root: Path) -> Path:
    """``root`` with one folder per vehicle, each holding ``log`` (hard-linked)."""
    for i in range(vehicles):
        d = root / f"truck{i:02d}"
        d.mkdir(parents=True, exist_ok=True)
        target = d / log.name
        if not target.exists():
            try:
                os.link(log, target)
            except OSError:  # another file system: a symbolic link will do
                target.symlink_to(log.resolve())
    return root


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--cache", type=Path, default=CACHE)
    args = ap.parse_args()
    log = resolve_log("all_wheels_flat", args.minutes, args.cache)
    with open(log, "rb") as fh:
        frames = sum(1 for _ in fh) * args.vehicles
    root = fleet_dir(log, args.vehicles, args.cache / f"fleet{args.vehicles}")
    apest = str(Path(sys.executable).parent / "apest")
    out = args.cache / "fleet_bench.csv"
    base = [apest, "fleet", str(root), "--out", str(out), "--quiet"]
    modes: dict[str, tuple[list[str], int]] = {
        "process pool, 1": ([*base, "--jobs", "1"], 1),
        f"process pool, {args.jobs}": ([*base, "--jobs", str(args.jobs)], args.jobs),
    }
    if importlib.util.find_spec("distributed") is not None:
        modes[f"Dask LocalCluster, {args.jobs} workers"] = (
            [*base, "--dask", "local", "--jobs", str(args.jobs)],
            args.jobs,
        )
    walls: dict[str, list[float]] = {m: [] for m in modes}
    for _ in range(args.repeat):
        for name, (cmd, _cores) in modes.items():
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            walls[name].append(time.perf_counter() - t0)
    print(
        f"\n## apest fleet, {args.vehicles} vehicles x {args.minutes:g} min "
        f"({frames:,} frames), median of {args.repeat}, {os.cpu_count()} cores\n"
    )
    print("| mode | wall s | frames/s | frames/s per core | speed-up |")
    print("|---|---|---|---|---|")
    one = statistics.median(walls["process pool, 1"])
    for name, (_cmd, cores) in modes.items():
        w = statistics.median(walls[name])
        print(
            f"| {name} | {w:.1f} | {frames / w:,.0f} | {frames / w / cores:,.0f} | {one / w:.2f}x |"
        )


if __name__ == "__main__":
    main()
