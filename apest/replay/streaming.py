"""The streaming replay: a log read frame by frame through the engine, as the daemon runs.

Every reader of :mod:`apest.io.logformats` feeds it, one :class:`~apest.io.frames.Frame`
or :class:`~apest.io.logformats.BadLine` at a time, into :meth:`Engine.feed`, as
the live daemon feeds the frames it receives: the ticks fall by the tick rule
(:mod:`apest.tickrule`), on the log's own stamps. It is the reference the bulk replay
(:mod:`apest.replay.bulk`) is checked against, and the path for ``--strict`` and
for plots that need every tick's samples.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO, cast

from apest.config import Config
from apest.core.event import EventResult
from apest.engine import Engine
from apest.io.atomic import AtomicOutput, is_stdio
from apest.io.logformats import BadLine, iter_log, read_stdin
from apest.replay.progress import Progress
from apest.replay.report import MAX_BAD_LINES_KEPT, ReplayResult, finish_result
from apest.replay.ticks import TickSink


class StrictError(Exception):
    """``--strict``: the first bad line stops the replay."""


class _Trace:
    """Per-tick aligned samples for plots (only when asked for: it costs memory)."""

    def __init__(self, engine: Engine) -> None:
        self.wheels = engine.wheels
        self.t: list[float] = []
        self.cols: dict[str, dict[str, list[float]]] = {
            w.name: {"accel": [], "pressure": [], "ref_mean": [], "ref_std": []}
            for w in self.wheels
        }

    def sample(self) -> None:
        w0 = self.wheels[0]
        if w0.stale or w0.deriv.value is None:
            return
        self.t.append(w0.last_t)
        for w in self.wheels:
            c = self.cols[w.name]
            c["accel"].append(w.last_acc if not w.stale else math.nan)
            c["pressure"].append(w.last_p if not w.stale else math.nan)
            c["ref_mean"].append(w.ref_mean)
            c["ref_std"].append(w.ref_std)

    def arrays(self) -> dict[str, Any]:
        import numpy as np

        out: dict[str, Any] = {"t": np.asarray(self.t)}
        for name, cols in self.cols.items():
            out[name] = {k: np.asarray(v) for k, v in cols.items()}
        return out


def _estimate_lines(path: Path) -> int:
    """Rough line count from the file size and the first 64 KiB (for the progress bar)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(65536)
    except OSError:
        return 1
    lines = head.count(b"\n")
    return max(1, int(size / (len(head) / lines))) if lines else 1


def log_file(path: str | Path) -> Path:
    """``path``, if it is a file to replay (or ``-``, standard input); else the error
    that says what it is."""
    path = Path(path)
    if is_stdio(path):
        return path
    if path.is_dir():
        raise IsADirectoryError(
            f"{path} is a directory, not a log file (apest fleet replays directories)"
        )
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    return path


def replay_log(
    path: str | Path,
    config: Config,
    *,
    out_log: str | Path | None = None,
    progress: bool = False,
    trace: bool = False,
    strict: bool = False,
    fmt: str = "auto",
    on_event: Callable[[EventResult], None] | None = None,
) -> ReplayResult:
    """Replay one log through a fresh :class:`Engine`; see the module doc."""
    return replay_with_engine(
        Engine(config),
        path,
        out_log=out_log,
        progress=progress,
        trace=trace,
        strict=strict,
        fmt=fmt,
        on_event=on_event,
    )[0]


def replay_with_engine(
    engine: Engine,
    path: str | Path,
    *,
    out_log: str | Path | None = None,
    progress: bool = False,
    trace: bool = False,
    strict: bool = False,
    fmt: str = "auto",
    on_event: Callable[[EventResult], None] | None = None,
    until: float | None = None,
) -> tuple[ReplayResult, tuple[float, float] | None]:
    """:func:`replay_log` through a given engine; also the log's earliest and latest
    frame time (None: no frames), as the bulk replay's :class:`~apest.replay.bulk.FastRun`.
    ``until``: see :meth:`Engine.finish`."""
    path = log_file(path)
    config = engine.config
    result = ReplayResult(report={})
    tracer = _Trace(engine) if trace else None
    if is_stdio(path):  # a pipe: its format told from its first lines, its length unknown
        result.log_format, items = read_stdin(fmt)
        progress = False
    else:
        items = iter_log(path, fmt)
    out_file = AtomicOutput(out_log, encoding="ascii", compress=True) if out_log else None
    out: TextIO | None = None if out_file is None else cast(TextIO, out_file.file)
    bar = Progress(_estimate_lines(path), unit=" lines", enabled=None if progress else False)
    t0 = time.perf_counter()
    ticks0 = engine.core_ticks
    feed = engine.feed
    sink = TickSink(
        result, out, config.can.channel, on_event, None if tracer is None else tracer.sample
    )
    take = sink.take
    lo, hi = math.inf, -math.inf

    try:
        n_items = 0
        for item in items:
            n_items += 1
            if type(item) is BadLine:
                if item.category == "meta":  # headers and comments of ASC, TRC, CSV
                    result.meta_lines += 1
                    continue
                result.bad_line_count += 1
                if strict:
                    raise StrictError(f"{path}:{item.lineno}: {item.reason}")
                if len(result.bad_lines) < MAX_BAD_LINES_KEPT:
                    result.bad_lines.append(item)
                continue
            t = item.t  # type: ignore[union-attr]
            ticks = feed(item.can_id, item.data, t, item.extended, item.fd)  # type: ignore[union-attr]
            if ticks:
                take(ticks)
            result.frames += 1
            lo, hi = min(lo, t), max(hi, t)
            if not n_items & 0x3FFF:
                bar.update(n_items)
        take(engine.finish(until))
    except BaseException:
        if out_file is not None:
            out_file.abort()  # no half-written file; the old one, if any, stays
        raise
    finally:
        bar.close()
        if out_file is not None:
            out_file.commit()
    result.span = (lo, hi) if result.frames else None
    finish_result(result, path, config, engine, engine.core_ticks - ticks0, t0)
    if tracer is not None:
        result.trace = tracer.arrays()
    return result, ((lo, hi) if result.frames else None)
