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
3. find the ticks by the tick rule the daemon and the streaming replay run
   (:meth:`apest.tickrule.TickRule.block`: the rule on arrays, bit for bit its
   frame-by-frame form);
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
from apest.io.bulkdecode import MessageIndex, decode_message, selected, supported
from apest.io.codec import COUNTER_FIELDS
from apest.io.frames import Frame
from apest.io.logformats import BadLine, detect_format, iter_log
from apest.io.logformats.textio import decompressed_size
from apest.replay.progress import Progress
from apest.replay.report import MAX_BAD_LINES_KEPT, ReplayResult, finish_result
from apest.replay.streaming import log_file, replay_log, replay_with_engine
from apest.replay.ticks import TickSink

#: the columns of the decoder's counters in the per-tick arrays, by counter
_COL = {name: k for k, name in enumerate(COUNTER_FIELDS)}


class _Filler:
    """Decodes a chunk and forward-fills the store and counters to each tick."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.lookup = MessageIndex(engine.decoder)
        self.messages = self.lookup.messages
        self._index = {id(d): m for m, d in enumerate(self.messages)}
        n = engine.input_width
        self.values = np.full(n, np.nan)  # the store after the frames so far
        self.times = np.full(n, -np.inf)
        self.counters = np.zeros(len(COUNTER_FIELDS), dtype=np.int64)
        self.seen = [0] * len(self.messages)
        self.lengths = np.array([d.length for d in self.messages] + [0], dtype=np.int64)
        self.is_fd = np.array([d.fd for d in self.messages] + [False], dtype=np.bool_)
        #: the tick rule's anchor: its message, and its signal if multiplexed
        anchor = engine.anchor_message
        self.anchor_m = -1 if anchor is None else self._index[id(anchor)]
        self.anchor_sig = None
        if anchor is not None:
            sig = next(s for i, s in anchor.targets if i == engine.anchor_index)
            self.anchor_sig = sig if sig.mux else None
        #: ``can.resample = "linear"``: per input, what the resampler carries between chunks
        self.delay = engine.resample_delay
        self.resampled: list[BlockState] | None = None
        self.interpolated: list[bool] = engine.interpolated or []
        if engine.interpolated is not None:
            self.resampled = [BlockState() for _ in range(n)]

    def classify(
        self, chunk: Chunk
    ) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
        """Per frame: its message (-1: no input), whether the decoder refuses it whole (a
        CAN FD frame of a classic message or the reverse, too short), whether it writes
        the tick rule's anchor, and whether it is CAN FD against its message."""
        msg = self.lookup.of(chunk.can_id, chunk.extended)
        mismatch = (msg >= 0) & (chunk.fd != self.is_fd[msg])
        short = (msg >= 0) & ~mismatch & (chunk.dlen < self.lengths[msg])
        skip = short | mismatch
        anchor = (msg == self.anchor_m) & ~skip & (msg >= 0)
        if self.anchor_sig is not None and anchor.any():
            rows = np.flatnonzero(anchor)
            anchor[rows] = selected(self.anchor_sig, chunk.payload[rows])
        return msg, skip, anchor, mismatch

    def fill(
        self,
        chunk: Chunk,
        kinds: tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]],
        bounds: NDArray[np.int64],
        ticks: NDArray[np.float64] | None = None,
        *,
        per_tick_counters: bool = True,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64] | None]:
        """Per tick (row): the store's values, its times, and the decoder's counters.

        ``kinds`` is :meth:`classify` of the chunk, ``bounds`` per tick the number of
        the chunk's frames applied before it (the tick rule's). Resampling
        (``can.resample = "linear"``) needs the ticks' times: the store is then each
        input as of ``tick - delay`` (:func:`apest.core.resample.resample_block`).

        Values and times come as (ticks x inputs) views of column-major arrays: the
        core reads them an input at a time. Without ``per_tick_counters`` only the
        running totals are kept (the bulk core does not publish the status frame).
        """
        n = len(chunk)
        msg, skip, _anchor, mismatch = kinds
        short = skip & ~mismatch
        flags = np.zeros((n, len(COUNTER_FIELDS)), dtype=np.int64) if per_tick_counters else None
        totals = np.zeros(len(COUNTER_FIELDS), dtype=np.int64)
        unknown, decoded, oor_col = _COL["unknown_id"], _COL["decoded"], _COL["out_of_range"]
        short_col, fd_col, missing_col = (
            _COL["short_dlc"],
            _COL["fd_mismatch"],
            _COL["missing_values"],
        )
        totals[unknown] = np.count_nonzero(msg < 0)
        totals[short_col] = np.count_nonzero(short)
        totals[fd_col] = np.count_nonzero(mismatch)
        if flags is not None:
            flags[:, unknown] = msg < 0
            flags[:, short_col] = short
            flags[:, fd_col] = mismatch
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
            totals[decoded] += len(rows) - n_oor
            totals[oor_col] += n_oor
            totals[missing_col] += int(missing.sum())
            if flags is not None:
                flags[rows, decoded] = ~oor_any
                flags[rows, oor_col] = oor_any
                flags[rows, missing_col] = missing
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
            cum = np.empty((n + 1, len(COUNTER_FIELDS)), dtype=np.int64)
            cum[0] = self.counters
            np.cumsum(flags, axis=0, out=cum[1:])
            cum[1:] += self.counters
            per_tick = cum[b]
        self.counters = self.counters + totals
        return vals.T, times.T, per_tick

    def finish(self, engine: Engine) -> None:
        """Leave the store, counters and seen-counts as the streaming replay would."""
        engine.set_inputs(self.values.tolist(), self.times.tolist())
        engine.set_decode_counts(self.counters.tolist())
        for m, dec in enumerate(self.messages):
            engine.add_seen(dec.name, self.seen[m])
        if self.resampled is not None:
            for col, st in enumerate(self.resampled):
                engine.set_resampled(
                    col, st.held_t, st.held_v, st.pending_t.tolist(), st.pending_v.tolist()
                )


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
    if engine.interpolated is not None and not engine.bulk_ok:
        return False
    return all(d.length <= 8 and supported(s) for d in engine.input_messages for _, s in d.targets)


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
    until: float | None = None,
) -> FastRun:
    """Replay a log through a given engine (fresh, or with a restored learned state);
    ``until``: see :meth:`Engine.finish`."""
    path = log_file(path)
    if not engine_supported(engine) or is_stdio(path):  # the same result, frame by frame
        t0 = time.perf_counter()
        res, span = replay_with_engine(
            engine,
            path,
            out_log=out_log,
            progress=progress,
            fmt=fmt,
            on_event=on_event,
            until=until,
        )
        return FastRun(res, engine, span, {"streaming": time.perf_counter() - t0})
    config = engine.config
    rule = engine.rule
    filler = _Filler(engine)
    result = ReplayResult(report={})
    source, size = chunks_of(path, fmt, chunk_bytes)
    out_file = AtomicOutput(out_log, encoding="ascii", compress=True) if out_log else None
    out: TextIO | None = None if out_file is None else cast(TextIO, out_file.file)
    sink = TickSink(result, out, config.can.channel, on_event)
    bar = Progress(size, enabled=None if progress else False)
    t0 = time.perf_counter()
    ticks0 = engine.core_ticks
    set_inputs, set_counters = engine.set_inputs, engine.set_decode_counts
    width, n_counters = engine.input_width, len(COUNTER_FIELDS)
    # blocks of ticks at once (Estimator.tick_many), where the core supports it
    bulk = engine.bulk_ok

    def run_block(
        at: NDArray[np.float64],
        vals: NDArray[np.float64],
        times: NDArray[np.float64],
        counts: NDArray[np.int64] | None,
    ) -> None:
        at_row: Callable[[int], None] | None = None
        if out is not None and counts is not None:

            def at_row(i: int) -> None:
                set_inputs(vals[i].tolist(), times[i].tolist())
                set_counters(counts[i].tolist())

        found, published, frames = engine.tick_many(at, vals, times, at_row)
        result.published += published
        for _, evs in found:
            sink.events(evs)
        for i, row in frames:
            sink.write(float(at[i]), row)

    def run_ticks(
        at: NDArray[np.float64],
        vals: NDArray[np.float64],
        times: NDArray[np.float64],
        counts: NDArray[np.int64] | None,
    ) -> None:
        if bulk:
            run_block(at, vals, times, counts)
            return
        assert counts is not None
        # flat lists sliced per tick: a list per row would be as many GC-tracked
        # objects, and the collections they trigger cost more than the fill
        flat_v, flat_t = vals.ravel().tolist(), times.ravel().tolist()
        flat_c = counts.ravel().tolist()
        for i, tick_t in enumerate(at.tolist()):
            o = i * width
            set_inputs(flat_v[o : o + width], flat_t[o : o + width])
            set_counters(flat_c[i * n_counters : (i + 1) * n_counters])
            evs, frames = engine.tick(tick_t)
            sink.events(evs)
            sink.frames(tick_t, frames)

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
            kinds = filler.classify(chunk)
            # the tick rule over the input frames the decoder takes (the others, and the
            # frames it refuses whole, do not move it)
            inputs = np.flatnonzero((kinds[0] >= 0) & ~kinds[1])
            ticks, at = rule.block(chunk.t[inputs], kinds[2][inputs])
            bounds = inputs[at]
            per_tick = out is not None or not bulk  # the status frame reads the counters
            c2 = clock()
            spent["decode_fill"] += c2 - c1
            # a clock step back makes the ticks fall: each piece between is filled on its
            # own (the resampler places samples among ticks in time order)
            cuts = np.flatnonzero(ticks[1:] < ticks[:-1]) + 1
            edges = [0, *cuts.tolist(), len(ticks)]
            for ka, kb in itertools.pairwise(edges):
                fa = 0 if ka == 0 else int(bounds[ka])
                fb = len(chunk) if kb == len(ticks) else int(bounds[kb])
                part = chunk if (fa, fb) == (0, len(chunk)) else chunk.part(fa, fb)
                kind = kinds if part is chunk else tuple(k[fa:fb] for k in kinds)
                c3 = clock()
                vals, times, counts = filler.fill(
                    part,
                    kind,  # type: ignore[arg-type]
                    bounds[ka:kb] - fa,
                    ticks[ka:kb],
                    per_tick_counters=per_tick,
                )
                c4 = clock()
                spent["decode_fill"] += c4 - c3
                run_ticks(ticks[ka:kb], vals, times, counts)
                spent["ticks"] += clock() - c4
            done += chunk_bytes
            bar.update(done)
        filler.finish(engine)
        sink.take(engine.finish(until))
    except BaseException:
        if out_file is not None:
            out_file.abort()  # no half-written file; the old one, if any, stays
        raise
    finally:
        bar.close()
        if out_file is not None:
            out_file.commit()
    span = (lo, hi) if result.frames else None
    result.span = span
    finish_result(result, path, config, engine, engine.core_ticks - ticks0, t0)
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
