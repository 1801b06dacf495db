"""Log reader speed and memory per format: items/s, MB/s of file and peak traced memory.

Writes one file per format of ``--frames`` classic frames of 8 bytes (100 000 by
default; python-can's writers for ASC, BLF, TRC and CSV, rows inserted directly
for SQLite, apest's own lines for candump), then reads each with
``iter_log(path, fmt)``, counting items only (no decoding): best of ``--repeat``
runs (3) for the time, and one run of its own under tracemalloc for the peak
memory. The time is the reading process's CPU time, which other work on a
shared machine disturbs far less than the wall clock. Every run is a fresh
interpreter, so one reader's garbage does not weigh on the next.

The ``python-can`` rows read the same file with python-can's own reader alone
(``can.ASCReader(path)`` and so on, ``can.CanutilsLogReader`` for candump,
``can.SqliteReader``), counting its messages: the floor of what a wrapper
around it costs.

``--against DIR`` measures a second apest source tree on the same files in the
same run, its runs interleaved with this tree's: for instance the readers before
a change, exported with ``git archive HEAD apest | tar -x -C DIR``. The last
column gives each row's time over this tree's. The figures also give the
time an hour of a 400 frames/s bus (1.44 M frames) would take in each format.

    .venv/bin/python bench/log_readers.py [--frames 100000] [--repeat 3] [--against DIR]
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
T0 = 1_700_000_000.0
HOUR_FRAMES = 1_440_000


def _payload(i: int) -> bytes:
    return bytes((i + k) % 256 for k in range(8))


def _messages(n: int) -> list[object]:
    import can

    ids = (0x18FF100B, 0x0CF00400, 0x18FEF100, 0x123)
    return [
        can.Message(
            timestamp=T0 + i * 0.0025,
            arbitration_id=ids[i % 4],
            is_extended_id=ids[i % 4] > 0x7FF,
            data=_payload(i),
            channel=0,
        )
        for i in range(n)
    ]


def _with_writer(name: str) -> Callable[[Path, int], None]:
    def write(path: Path, n: int) -> None:
        import can

        writer = getattr(can, name)(path)
        for msg in _messages(n):
            writer.on_message_received(msg)
        writer.stop()

    return write


def _candump(path: Path, n: int) -> None:
    from apest.io.frames import format_line

    with open(path, "w") as fh:
        for i in range(n):
            fh.write(format_line(T0 + i * 0.0025, "can0", 0x18FF100B, _payload(i)) + "\n")


def _candump_gz(path: Path, n: int) -> None:
    plain = path.with_suffix(".plain")
    _candump(plain, n)
    path.write_bytes(gzip.compress(plain.read_bytes()))
    plain.unlink()


def _screen_delta(path: Path, n: int) -> None:
    with open(path, "w") as fh:
        for i in range(n):
            data = " ".join(f"{b:02X}" for b in _payload(i))
            fh.write(f" (000.{2500 + i % 7:06d})  can0  18FF100B   [8]  {data}\n")


def _sqlite(path: Path, n: int) -> None:
    # can.SqliteWriter drops messages that arrive faster than its writer thread: write directly
    db = sqlite3.connect(path)
    db.execute(
        "CREATE TABLE messages (ts REAL, arbitration_id INTEGER, extended INTEGER, "
        "remote INTEGER, error INTEGER, dlc INTEGER, data BLOB)"
    )
    rows = ((T0 + i * 0.0025, 0x18FF100B, 1, 0, 0, 8, _payload(i)) for i in range(n))
    db.executemany("INSERT INTO messages VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
    db.commit()
    db.close()


#: row label -> (``iter_log`` format, file writer)
CASES: dict[str, tuple[str, Callable[[Path, int], None]]] = {
    "candump": ("candump", _candump),
    "candump, gzip": ("candump", _candump_gz),
    "candump-screen-delta": ("candump-screen-delta", _screen_delta),
    "asc": ("asc", _with_writer("ASCWriter")),
    "blf": ("blf", _with_writer("BLFWriter")),
    "trc": ("trc", _with_writer("TRCWriter")),
    "csv": ("csv", _with_writer("CSVWriter")),
    "sqlite": ("sqlite", _sqlite),
}


#: python-can's own reader of each format (None: it has none)
PYTHON_CAN = {
    "candump": "CanutilsLogReader",
    "candump-screen-delta": None,
    "asc": "ASCReader",
    "blf": "BLFReader",
    "trc": "TRCReader",
    "csv": "CSVReader",
    "sqlite": "SqliteReader",
}


def _python_can(fmt: str, path: Path) -> Iterable[object]:
    import can

    reader = getattr(can, PYTHON_CAN[fmt] or "")
    with open(path, "rb") as fh:
        gzipped = fh.read(2) == b"\x1f\x8b"
    if gzipped:
        return reader(gzip.open(path, "rt"))  # type: ignore[no-any-return]
    return reader(path)  # type: ignore[no-any-return]


def measure(fmt: str, path: Path, memory: bool, tree: str) -> dict[str, float]:
    """One read of ``path`` in this interpreter: items, seconds and (``memory``) peak bytes."""
    import can  # noqa: F401  imported before tracing: some readers import it on first use

    from apest.io.logformats import iter_log

    if memory:
        tracemalloc.start()
    t0 = time.process_time()
    if tree == "python-can":
        items = sum(1 for _ in _python_can(fmt, path))
    else:
        items = sum(1 for _ in iter_log(path, fmt=fmt))
    seconds = time.process_time() - t0
    peak = tracemalloc.get_traced_memory()[1] if memory else 0
    tracemalloc.stop()
    return {"items": items, "seconds": seconds, "peak": peak}


def run(tree: Path | str, fmt: str, path: Path, memory: bool) -> dict[str, float]:
    """:func:`measure` in a fresh interpreter that imports apest from ``tree``."""
    cmd = [sys.executable, __file__, "--measure", fmt, str(path), "--tree", str(tree)]
    if memory:
        cmd.append("--memory")
    env = {**os.environ, "PYTHONPATH": str(ROOT if tree == "python-can" else tree)}
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    result: dict[str, float] = json.loads(out)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--against", type=Path, help="a second apest source tree to compare")
    parser.add_argument("--measure", nargs=2, metavar=("FMT", "PATH"), help=argparse.SUPPRESS)
    parser.add_argument("--tree", help=argparse.SUPPRESS)
    parser.add_argument("--memory", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        sys.path.insert(0, str(args.tree))
        fmt, path = args.measure
        print(json.dumps(measure(fmt, Path(path), args.memory, str(args.tree))))
        return

    trees: dict[str, Path | str] = {"this": ROOT}
    if args.against:
        trees["against"] = args.against.resolve()
    trees["python-can"] = "python-can"
    sys.path.insert(0, str(ROOT))
    print(f"{args.frames} frames of 8 bytes per file; best of {args.repeat}; trees: {trees}")
    header = f"{'format':<22} {'tree':<10} {'file':>8} {'items/s':>9} {'MB/s':>6} {'peak':>9}"
    print(header + f" {'1.44 M':>7} {'ratio':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, (fmt, write) in CASES.items():
            path = Path(tmp) / label.replace(", ", ".")
            write(path, args.frames)
            size = path.stat().st_size
            here = {n: t for n, t in trees.items() if n != "python-can" or PYTHON_CAN[fmt]}
            best = dict.fromkeys(here, float("inf"))
            items: dict[str, float] = {}
            for _ in range(args.repeat):
                for name, tree in here.items():
                    got = run(tree, fmt, path, memory=False)
                    best[name] = min(best[name], got["seconds"])
                    items[name] = got["items"]
            for name, tree in here.items():
                peak = run(tree, fmt, path, memory=True)["peak"]
                rate = items[name] / best[name]
                ratio = f"{best[name] / best['this']:6.2f}" if name != "this" else ""
                print(
                    f"{label:<22} {name:<10} {size / 1e6:6.1f}MB {rate / 1e3:8.0f}k"
                    f" {size / 1e6 / best[name]:6.1f} {peak / 1024:6.0f}KiB"
                    f" {HOUR_FRAMES / rate:6.1f}s {ratio}"
                )
            path.unlink()
    print("ratio: the row's time over this tree's (above 1: this tree is faster)")


if __name__ == "__main__":
    main()
