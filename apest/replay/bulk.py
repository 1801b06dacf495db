"""The bulk replay: the streaming replay's report and frames, with no Python object per frame.

:func:`fast_replay_log` gives exactly what :func:`apest.replay.streaming.replay_log` gives
(the same report dict, the same published frames). Per chunk of the file
(constant memory):

1. parse the lines in bulk (:mod:`apest.io.bulkcandump`) if the file is a plain
   candump ``-l`` log; other formats and compressed files come through the
   streaming readers (:func:`apest.io.logformats.iter_log`), batched;
2. decode the configured signals with array rules (:mod:`apest.io.bulkdecode`),
   grouped by the message the engine's own :class:`~apest.io.codec.InputDecoder`
   finds for each id;
3. find the ticks with the streaming replay's own :class:`~apest.replay.ticks.TickClock`
   (its rules as arrays between gaps, the rules themselves at a gap);
4. forward-fill per input: the store's values and times at each tick are those
   of the last frame in file order before it (short-DLC frames ignored,
   no-value and out-of-range as NaN), and the decoder's counters likewise;
5. run the whole block of ticks through ``engine.tick_many``
   (:meth:`apest.core.estimator.Estimator.tick_many`, bit for bit the ticks one
   by one), building the published frames only if they are written; with the
   observer or the CUSUM, which have no block form, write each row into the
   store and call ``engine.tick(t)``.

>>> from apest.config import load_config
>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.log"
>>> _ = p.write_text("(1.000000) can0 18FF100B#0000000000000000\\n")
>>> r = fast_replay_log(p, load_config())
>>> r.frames, r.ticks, r.report["decode"]["decoded"]
(1, 1, 1)
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO, cast

import numpy as np
from numpy.typing import NDArray

from apest.config import Config
from apest.core.event import EventResult
from apest.core.resample import BlockState, place, resample_block
from apest.engine import Engine
from apest.io.atomic import AtomicOutput, is_stdio
from apest.io.bulkcandump import CHUNK_BYTES, Chunk, iter_chunks
from apest.io.bulkdecode import MessageIndex, decode_message, supported
from apest.io.codec import MessageDecoder
from apest.io.frames import Frame, format_line
from apest.io.logformats import BadLine, detect_format, iter_log
from apest.io.logformats.textio import decompressed_size
from apest.replay.progress import Progress
from apest.replay.report import MAX_BAD_LINES_KEPT, ReplayResult, finish_result
from apest.replay.streaming import log_file, replay_log, replay_with_engine
from apest.replay.ticks import MAX_GAP_S, TickClock, tick_runner

#: a frame this far (in ticks) from a tick time may start one: the exact schedule decides
_MARGIN = 0.01
#: decoder counters, in the order the per-tick arrays keep them
_COUNTERS = ("decoded", "unknown_id", "short_dlc", "out_of_range", "missing_values", "fd_mismatch")


def _decoders(engine: Engine) -> list[MessageDecoder]:
    """The input messages, as the engine's decoder knows them."""
    return engine.decoder.messages


@dataclass
class _Schedule(TickClock):
    """The streaming replay's tick schedule (:class:`~apest.replay.ticks.TickClock`) for the
    frames of a chunk at once, carried from chunk to chunk."""

    t_max: float = -math.inf  # latest frame time so far

    def ticks_of(self, t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Tick times and, per tick, the number of the chunk's frames applied before it."""
        if not len(t):
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        self.start(float(t[0]))  # the log's first frame sets the grid, ticks nothing
        prev = np.maximum.accumulate(np.concatenate(([self.t_max], t[:-1])))
        cand = t > prev  # a frame not later than an earlier one cannot start a tick
        cand &= ~self._inside_one_period(prev, t)
        idx = np.flatnonzero(cand)  # records of the running maximum: strictly increasing
        tc = t[idx]
        # a frame after a gap goes through the scalar rules; the next tick is never before
        # the previous candidate, so only these can be gaps
        maybe_gap = np.flatnonzero(np.diff(tc) > MAX_GAP_S - 2 * self.dt) + 1
        ticks: list[NDArray[np.float64]] = []
        bounds: list[NDArray[np.int64]] = []
        edges = [0, *maybe_gap.tolist(), len(tc)]
        for a, b in itertools.pairwise(edges):
            if a == b:
                continue
            one_t, one_b = self._scalar(float(tc[a]), int(idx[a]))  # the first, or a gap
            ticks.append(one_t)
            bounds.append(one_b)
            a += 1
            if a < b:
                run_t, run_pos = self._run(tc[a:b])
                ticks.append(run_t)
                bounds.append(idx[a:b][run_pos])
        self.t_max = max(self.t_max, float(t.max()))
        if not ticks:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        return np.concatenate(ticks), np.concatenate(bounds)

    def _scalar(self, tj: float, j: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """The streaming replay's very rules for one frame that may start ticks."""
        ticks = self.ticks_before(tj)
        return np.array(ticks, dtype=np.float64), np.full(len(ticks), j, dtype=np.int64)

    def _run(self, tc: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Ticks of increasing frame times with no gap among them, and the position of
        the frame that starts each: every grid point before the last, each started by
        the first frame later than it (what the scalar rules do frame by frame)."""
        dt, base, k = self.dt, self.base, self.k
        last = float(tc[-1])
        end = k + max(0, math.ceil((last - self.next_tick) / dt))
        while base + end * dt < last:
            end += 1
        while end > k and base + (end - 1) * dt >= last:
            end -= 1
        grid = np.arange(k, end, dtype=np.float64) * dt + base
        self.k = end
        self.next_tick = base + end * dt
        pos: NDArray[np.int64] = np.searchsorted(tc, grid, side="right").astype(np.int64)
        return grid, pos

    def _inside_one_period(
        self, prev: NDArray[np.float64], t: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Frames whose time and the latest earlier time lie well inside one tick period.

        The next tick is a grid point ``base + k * dt`` not before the latest
        earlier frame, so it is not before the end of that period either, and the
        frame cannot start a tick. The margin (1 % of a period) dwarfs rounding.
        """
        with np.errstate(invalid="ignore"):
            qp = (prev - self.base) / self.dt
            qt = (t - self.base) / self.dt
            fp, ft = np.floor(qp), np.floor(qt)
            inside: NDArray[np.bool_] = (
                (fp == ft)
                & (qp - fp > _MARGIN)
                & (qp - fp < 1 - _MARGIN)
                & (qt - ft > _MARGIN)
                & (qt - ft < 1 - _MARGIN)
            )
        return inside


class _Filler:
    """Decodes a chunk and forward-fills the store and counters to each tick."""

    def __init__(self, engine: Engine) -> None:
        self.decoder = engine.decoder
        self.lookup = MessageIndex(engine.decoder)
        self.messages = self.lookup.messages
        n = len(engine.store.values)
        self.values = np.full(n, np.nan)  # the store after the frames so far
        self.times = np.full(n, -np.inf)
        self.counters = np.zeros(len(_COUNTERS), dtype=np.int64)
        self.seen = [0] * len(self.messages)
        #: ``can.resample = "linear"``: per input, what the resampler carries between chunks
        self.delay = engine.resample_delay
        self.resampled: list[BlockState] | None = None
        self.interpolated: list[bool] = []
        if engine.resampler is not None:
            self.resampled = [BlockState() for _ in range(n)]
            self.interpolated = list(engine.resampler.interpolated)

    def fill(
        self,
        chunk: Chunk,
        bounds: NDArray[np.int64],
        ticks: NDArray[np.float64] | None = None,
        *,
        per_tick_counters: bool = True,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64] | None]:
        """Per tick (row): the store's values, its times, and the decoder's counters.

        Resampling (``can.resample = "linear"``) needs the ticks' times: the store is
        then each input as of ``tick - delay`` (:func:`apest.core.resample.resample_block`).

        Values and times come as (ticks x inputs) views of column-major arrays: the
        core reads them an input at a time. Without ``per_tick_counters`` only the
        running totals are kept (the bulk core does not publish the status frame).
        """
        n = len(chunk)
        msg = self.lookup.of(chunk.can_id, chunk.extended)
        lengths = np.array([d.length for d in self.messages] + [0], dtype=np.int64)
        is_fd = np.array([d.fd for d in self.messages] + [False], dtype=np.bool_)
        # the decoder's order: unknown id, then CAN FD against classic, then too short
        mismatch = (msg >= 0) & (chunk.fd != is_fd[msg])
        short = (msg >= 0) & ~mismatch & (chunk.dlen < lengths[msg])
        skip = short | mismatch
        flags = np.zeros((n, len(_COUNTERS)), dtype=np.int64) if per_tick_counters else None
        totals = np.zeros(len(_COUNTERS), dtype=np.int64)
        totals[1] = np.count_nonzero(msg < 0)
        totals[2] = np.count_nonzero(short)
        totals[5] = np.count_nonzero(mismatch)
        if flags is not None:
            flags[:, 1] = msg < 0
            flags[:, 2] = short
            flags[:, 5] = mismatch
        b = np.asarray(bounds, dtype=np.int64)
        width = len(self.values)
        vals = np.empty((width, len(b)))
        times = np.empty((width, len(b)))
        filled = np.zeros(width, dtype=np.bool_)
        #: resampling: per input, the chunk's samples (positions, stamps, values)
        samples: dict[int, tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]
        samples = {}
        for m, dec in enumerate(self.messages):
            rows = np.flatnonzero((msg == m) & ~skip)
            if not len(rows):
                continue
            oor_any = np.zeros(len(rows), dtype=np.bool_)
            missing = np.zeros(len(rows), dtype=np.int64)
            frames = chunk.payload[rows]
            ft = chunk.t[rows]
            # per tick, how many frames of m come before it: 0 keeps the value held
            # (resampling places the samples itself)
            pick_all = rows if self.resampled is not None else np.searchsorted(rows, b, "left")
            for col, _sig, sub, v, oor in decode_message(dec, frames):
                if sub is None:
                    pick, tt = pick_all, ft
                    oor_any |= oor
                    missing += np.isnan(v) & ~oor
                else:  # a multiplexed signal: only the frames that carry it
                    if not len(sub):
                        continue
                    pick, tt = np.searchsorted(rows[sub], b, side="left"), ft[sub]
                    oor_any[sub] |= oor
                    missing[sub] += np.isnan(v) & ~oor
                filled[col] = True
                if self.resampled is not None:
                    samples[col] = (rows if sub is None else rows[sub], tt, v)
                    self.values[col] = v[-1]
                    self.times[col] = tt[-1]
                    continue
                held_v = np.empty(len(v) + 1)
                held_t = np.empty(len(v) + 1)
                held_v[0], held_v[1:] = self.values[col], v
                held_t[0], held_t[1:] = self.times[col], tt
                np.take(held_v, pick, out=vals[col])
                np.take(held_t, pick, out=times[col])
                self.values[col] = v[-1]
                self.times[col] = tt[-1]
            n_oor = int(np.count_nonzero(oor_any))
            totals += (len(rows) - n_oor, 0, 0, n_oor, int(missing.sum()), 0)
            if flags is not None:
                flags[rows, 0] = ~oor_any
                flags[rows, 3] = oor_any
                flags[rows, 4] = missing
            self.seen[m] += len(rows)
        if self.resampled is not None:
            assert ticks is not None
            tau = ticks - self.delay
            none = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))
            placed: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
            for col, state in enumerate(self.resampled):
                pos, st, sv = samples.get(col, none)
                key = id(pos)  # one message's unmultiplexed signals share their arrays
                if key not in placed:
                    placed[key] = place(pos, st, b, tau)
                vals[col], times[col] = resample_block(
                    state, pos, st, sv, b, tau, self.interpolated[col], placed[key]
                )
        else:
            held = np.flatnonzero(~filled)  # inputs no frame of this chunk wrote
            vals[held] = self.values[held, None]
            times[held] = self.times[held, None]
        per_tick = None
        if flags is not None:
            cum = np.empty((n + 1, len(_COUNTERS)), dtype=np.int64)
            cum[0] = self.counters
            np.cumsum(flags, axis=0, out=cum[1:])
            cum[1:] += self.counters
            per_tick = cum[b]
        self.counters = self.counters + totals
        return vals.T, times.T, per_tick

    def finish(self, engine: Engine) -> None:
        """Leave the store, counters and seen-counts as the streaming replay would."""
        engine.store.values[:] = self.values.tolist()
        engine.store.times[:] = self.times.tolist()
        self.set_counters(self.counters.tolist())
        for m, dec in enumerate(self.messages):
            self.decoder.seen[dec.name] += self.seen[m]
        if self.resampled is not None and engine.resampler is not None:
            for col, st in enumerate(self.resampled):
                engine.resampler.set_state(
                    col, st.held_t, st.held_v, st.pending_t.tolist(), st.pending_v.tolist()
                )

    def set_counters(self, row: list[int]) -> None:
        c = self.decoder.counters
        c.decoded, c.unknown_id, c.short_dlc, c.out_of_range, c.missing_values, c.fd_mismatch = row


def _batched(path: Path, fmt: str, size: int) -> Iterator[Chunk]:
    """Any format through the streaming readers, as chunks of ``size`` items."""
    items = iter_log(path, fmt)
    while True:
        batch = list(itertools.islice(items, size))
        if not batch:
            return
        frames = [x for x in batch if type(x) is Frame]
        yield Chunk(
            np.array([f.t for f in frames], dtype=np.float64),
            np.array([f.can_id for f in frames], dtype=np.int64),
            np.array([f.extended for f in frames], dtype=np.bool_),
            np.array([len(f.data) for f in frames], dtype=np.int64),
            np.array([int.from_bytes(f.data[:8], "little") for f in frames], dtype=np.uint64),
            [x for x in batch if type(x) is BadLine],
            np.array([f.fd for f in frames], dtype=np.bool_),
        )


def chunks_of(
    path: Path, fmt: str = "auto", chunk_bytes: int = CHUNK_BYTES
) -> tuple[Iterator[Chunk], int]:
    """The log as chunks, and the bytes they come from (a progress bar's total).

    Parsed in bulk if candump ``-l``, plain or compressed. A compressed file is
    first read through once (:func:`~apest.io.logformats.textio.decompressed_size`;
    gzip at about 300 MB/s), since a damaged stream must end where and as the
    streaming reader ends it; such a file, and every other format, comes through
    the streaming reader.
    """
    if fmt in ("auto", "candump") and detect_format(path) == "candump":
        size = decompressed_size(path)
        if size is not None:
            return iter_chunks(path, chunk_bytes), size
    return _batched(path, fmt, max(1, chunk_bytes // 45)), path.stat().st_size


def engine_supported(engine: Engine) -> bool:
    """True if the array rules take every input signal the engine decodes (classic frames;
    a CAN FD message longer than 8 bytes needs the streaming replay), and, when inputs are
    resampled, the core runs blocks of ticks (it would refill the store tick by tick)."""
    if engine.resampler is not None and not engine.estimator.bulk_ok:
        return False
    return all(d.length <= 8 and supported(s) for d in _decoders(engine) for _, s in d.targets)


@dataclass
class FastRun:
    """A fast replay's result plus what a fleet needs: the engine after it, the log's span."""

    result: ReplayResult
    engine: Engine
    #: earliest and latest frame time of the log (None: no frames)
    span: tuple[float, float] | None
    #: seconds per stage: parse, decode_fill (decode, schedule, forward fill), ticks (the core)
    timings: dict[str, float]


def replay_with(
    engine: Engine,
    path: str | Path,
    *,
    out_log: str | Path | None = None,
    progress: bool = False,
    chunk_bytes: int = CHUNK_BYTES,
    fmt: str = "auto",
    on_event: Callable[[EventResult], None] | None = None,
) -> FastRun:
    """Replay a log through a given engine (fresh, or with a restored learned state)."""
    path = log_file(path)
    if not engine_supported(engine) or is_stdio(path):  # the same result, frame by frame
        t0 = time.perf_counter()
        res, span = replay_with_engine(
            engine, path, out_log=out_log, progress=progress, fmt=fmt, on_event=on_event
        )
        return FastRun(res, engine, span, {"streaming": time.perf_counter() - t0})
    config = engine.config
    dt = config.estimator.dt
    sched = _Schedule(dt, math.ceil(config.estimator.stale_after_s / dt) + 1)
    filler = _Filler(engine)
    result = ReplayResult(report={})
    source, size = chunks_of(path, fmt, chunk_bytes)
    sink = AtomicOutput(out_log, encoding="ascii", compress=True) if out_log else None
    out: TextIO | None = None if sink is None else cast(TextIO, sink.file)
    channel = config.can.channel
    bar = Progress(size, enabled=None if progress else False)
    t0 = time.perf_counter()
    store_values, store_times = engine.store.values, engine.store.times
    set_counters = filler.set_counters
    width, n_counters = len(store_values), len(_COUNTERS)
    run_tick = tick_runner(engine, result, out, channel, on_event)
    # blocks of ticks at once (Estimator.tick_many), where the core supports it
    bulk = engine.estimator.bulk_ok

    def run_block(
        at: NDArray[np.float64],
        vals: NDArray[np.float64],
        times: NDArray[np.float64],
        counts: NDArray[np.int64] | None,
    ) -> None:
        at_row: Callable[[int], None] | None = None
        if out is not None and counts is not None:

            def at_row(i: int) -> None:
                store_values[:] = vals[i].tolist()
                store_times[:] = times[i].tolist()
                set_counters(counts[i].tolist())

        found, published, frames = engine.tick_many(at, vals, times, at_row)
        result.published += published
        for _, evs in found:
            result.events.extend(evs)
            if on_event is not None:
                for e in evs:
                    on_event(e)
        if out is not None:
            for i, row in frames:
                stamp = float(at[i])
                out.writelines(format_line(stamp, channel, c, d) + "\n" for c, d in row)

    clock = time.perf_counter
    spent = {"parse": 0.0, "decode_fill": 0.0, "ticks": 0.0}
    lo, hi = math.inf, -math.inf
    try:
        done = 0
        while True:
            c0 = clock()
            chunk = next(source, None)
            c1 = clock()
            spent["parse"] += c1 - c0
            if chunk is None:
                break
            for b in chunk.bad:
                if b.category == "meta":
                    result.meta_lines += 1
                    continue
                result.bad_line_count += 1
                if len(result.bad_lines) < MAX_BAD_LINES_KEPT:
                    result.bad_lines.append(b)
            result.frames += len(chunk)
            if len(chunk):
                lo, hi = min(lo, float(chunk.t.min())), max(hi, float(chunk.t.max()))
            ticks, bounds = sched.ticks_of(chunk.t)
            result.ticks_run += len(ticks)
            per_tick = out is not None or not bulk  # the status frame reads the counters
            vals, times, counts = filler.fill(chunk, bounds, ticks, per_tick_counters=per_tick)
            c2 = clock()
            spent["decode_fill"] += c2 - c1
            if bulk:
                run_block(ticks, vals, times, counts)
            else:
                assert counts is not None
                # flat lists sliced per tick: a list per row would be as many GC-tracked
                # objects, and the collections they trigger cost more than the fill
                flat_v, flat_t = vals.ravel().tolist(), times.ravel().tolist()
                flat_c = counts.ravel().tolist()
                for i, at in enumerate(ticks.tolist()):
                    o = i * width
                    store_values[:] = flat_v[o : o + width]
                    store_times[:] = flat_t[o : o + width]
                    set_counters(flat_c[i * n_counters : (i + 1) * n_counters])
                    run_tick(at)
            spent["ticks"] += clock() - c2
            done += chunk_bytes
            bar.update(done)
        filler.finish(engine)
        if (last := sched.last_tick()) is not None:
            run_tick(last)
            result.ticks_run += 1
    except BaseException:
        if sink is not None:
            sink.abort()  # no half-written file; the old one, if any, stays
        raise
    finally:
        bar.close()
        if sink is not None:
            sink.commit()
    span = (lo, hi) if result.frames else None
    result.span = span
    finish_result(result, path, config, engine, sched.k, t0)
    return FastRun(result, engine, span, spent)


def fast_replay_log(
    path: str | Path,
    config: Config,
    *,
    out_log: str | Path | None = None,
    progress: bool = False,
    trace: bool = False,
    strict: bool = False,
    fmt: str = "auto",
    on_event: Callable[[EventResult], None] | None = None,
    chunk_bytes: int = CHUNK_BYTES,
    timings: dict[str, float] | None = None,
) -> ReplayResult:
    """:func:`apest.replay.streaming.replay_log`'s result (same arguments), computed in bulk.

    Plain candump ``-l`` files are parsed in bulk; other formats come through the
    streaming readers and are decoded and forward-filled in bulk all the same.
    ``trace`` and ``strict`` (per-tick samples, stop at the first bad line) are
    the streaming replay's own: with either, this calls it. ``timings``, if
    given, receives the seconds per stage (see :class:`FastRun`).
    """
    engine = Engine(config)
    if trace or strict or not engine_supported(engine) or is_stdio(path):
        return replay_log(
            path,
            config,
            out_log=out_log,
            progress=progress,
            trace=trace,
            strict=strict,
            fmt=fmt,
            on_event=on_event,
        )
    run = replay_with(
        engine,
        path,
        out_log=out_log,
        progress=progress,
        chunk_bytes=chunk_bytes,
        fmt=fmt,
        on_event=on_event,
    )
    if timings is not None:
        timings.update(run.timings)
    return run.result
