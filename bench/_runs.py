"""Shared by the benchmarks that run many simulated drives: a pool of workers with
its progress shown, and the check of a figure's path before the work."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable
from multiprocessing import Pool
from pathlib import Path
from typing import Any, TextIO, TypeVar

T = TypeVar("T")


def run_all(
    fn: Callable[[T], dict[str, Any]],
    tasks: Iterable[T],
    jobs: int,
    *,
    label: str,
    note: Callable[[dict[str, Any]], str] = lambda r: f"{r['scenario']} seed {r['seed']}",
    seconds: Callable[[dict[str, Any]], float] = lambda r: float(r["seconds"]),
    stream: TextIO = sys.stderr,
) -> list[dict[str, Any]]:
    """``fn`` over ``tasks`` in ``jobs`` worker processes; the results as they finish.
    A bar on a terminal, else one line per finished run on ``stream``."""
    todo = list(tasks)
    done: list[dict[str, Any]] = []
    bar: Any = None
    if stream.isatty():
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc=label, unit="run", file=stream, leave=False)
    t0 = time.perf_counter()
    with Pool(processes=max(1, jobs)) as pool:
        for r in pool.imap_unordered(fn, todo):
            done.append(r)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(note(r), refresh=False)
            else:
                print(
                    f"[{len(done)}/{len(todo)}] {note(r)}: {seconds(r):.1f} s, "
                    f"{time.perf_counter() - t0:.0f} s in",
                    file=stream,
                    flush=True,
                )
    if bar is not None:
        bar.close()
    return done


def plot_refused(path: Path) -> str | None:
    """Why a figure cannot be written at ``path`` (before the work), or None."""
    if not path.parent.is_dir():
        return f"--plot {path}: the folder does not exist"
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return "--plot needs matplotlib (the 'plot' extra); or --no-plot"
    return None
