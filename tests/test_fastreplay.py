"""The fast replay (apest.replay.bulk) gives exactly what the streaming replay gives.

Same report dict, same published frames, on synthetic drives, simulator scenarios
and hostile logs (bad lines, gaps, out-of-order times, short DLC, unknown and
11-bit ids, no-value and out-of-range codes, CR/CRLF line ends, over-long lines),
whatever the chunk size; the array decode rules agree with CompiledSignal on
every raw value; memory stays bounded by the chunk, not the log.
"""

from __future__ import annotations

import contextlib
import gc
import gzip
import importlib
import itertools
import json
import math
import os
import random
import tracemalloc
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
import synthlog
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apest.config import BUILTIN_DBC, DATA_DIR, load_config, parse_config
from apest.engine import Engine
from apest.io.bulkcandump import iter_chunks
from apest.io.bulkdecode import decode_array
from apest.io.codec import CompiledSignal, compile_signal
from apest.io.frames import parse_line
from apest.io.logformats import iter_log
from apest.replay.bulk import chunks_of, fast_replay_log, replay_with
from apest.replay.streaming import StrictError, replay_log
from apest.sim.output import write_outputs
from apest.sim.scenarios import builtin_names

REPO = Path(__file__).resolve().parents[1]
J1939_DBC = REPO / "apest" / "data" / "j1939.dbc"


# -- the array rules against CompiledSignal --------------------------------------------


def _dbc_signals() -> list[CompiledSignal]:
    out = []
    for path in (BUILTIN_DBC, J1939_DBC):
        db = cantools.database.load_file(str(path), strict=False)
        for msg in db.messages:
            for s in msg.signals:
                if s.byte_order == "little_endian" and s.length <= 32:
                    out.append(compile_signal(s))
    return out


def _synthetic_signals() -> list[CompiledSignal]:
    out = []
    for length in range(1, 17):
        for signed in (False, True):
            nv = 0x7FFF if signed and length == 16 else -1 if signed else 0
            if not signed:
                nv = {2: 2, 4: 14}.get(length, 0xFB << (length - 8) if length >= 8 else 1 << length)
            out.append(
                CompiledSignal(
                    f"s{length}{signed}", 3, length, signed, 0.37, -1.5, -20.0, 900.0, nv
                )
            )
            out.append(
                CompiledSignal(
                    f"u{length}{signed}", 0, length, signed, 1.0, 0.0, -math.inf, math.inf, nv
                )
            )
    return out


def _same(a: list[float], b: list[float]) -> bool:
    return all((x == y) or (x != x and y != y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("sig", _dbc_signals() + _synthetic_signals(), ids=lambda s: s.name)
def test_array_rules_agree_on_every_raw_value(sig: CompiledSignal) -> None:
    n = 1 << sig.length
    raws = (
        np.arange(n, dtype=np.uint64)
        if sig.length <= 16
        else np.concatenate(
            [
                np.arange(4096),
                n - 1 - np.arange(4096),
                np.random.default_rng(1).integers(0, n, 8192),
            ]
        ).astype(np.uint64)
    )
    other = np.random.default_rng(sig.length).integers(0, 1 << 63, len(raws), dtype=np.uint64)
    field = np.uint64(((1 << sig.length) - 1) << sig.start)
    frames = (other & ~field) | (raws << np.uint64(sig.start))
    values, oor = decode_array(sig, frames)
    ints = [int(f) for f in frames]
    assert _same(values.tolist(), [sig.decode(f) for f in ints])
    assert oor.tolist() == [not sig.in_range(f) for f in ints]


# -- logs -------------------------------------------------------------------------------


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="ascii").splitlines()


def _hostile(base: list[str], seed: int) -> bytes:
    """The drive's lines with every kind of trouble mixed in (deterministic per seed)."""
    rng = random.Random(seed)
    out: list[str] = []
    shift = 0.0
    for i, line in enumerate(base):
        stamp, iface, body = line.split(" ")
        t = float(stamp[1:-1]) + shift
        ident, _, data = body.partition("#")
        r = rng.random()
        if i == 3000:
            shift += 2.5  # a gap: stale ticks, then a jump
            t += 2.5
        if i == 6000:
            shift -= 0.3  # the clock steps back
        if r < 0.01:
            data = data[: rng.randrange(0, len(data), 2)]  # short DLC
        elif r < 0.02:
            data = "FFFF" + data[4:]  # no-value code in the first field
        elif r < 0.025:
            data = data[:-4] + "FEFF"  # out of range / no value in the last field
        elif r < 0.03:
            out.append(
                rng.choice(
                    [
                        "garbage",
                        "(1.5) can0 18FF100B##1AA",
                        "(x) can0 123#00",
                        "  ",
                        "",
                        f"({t:.6f}) can0 18FF100B#R",
                        f"({t:.6f}) can0 38FF100B#00",
                        f"({t:.6f}) can0 18FF100B#0G",
                        f"({t:.6f}) can0 18FF100B#{data}_9",
                        f"({t:.6f}) can0 18FF100B#{data}00",
                        "(1.0) can0 1234#00",
                        "\u00e9\u00e9 x",
                        f"({t:.3f}) can0 123#0102",
                        f"({t:.6f}) can0 7FF#",
                        f"({t:.6f}) can0 800#00",
                        f"({t:.6f})  can0 {ident}#{data}",
                        f"({t:.6f}) can0 {ident}#{data} extra",
                        f"({t:.6f}) can0 {ident.lower()}#{data.lower()}",
                        f"({t:.6f}) can0 FFFFFFFF#00",
                        f"({t:.2f}) vcan12 18FF990B#0011",
                        f"({t:.6f}) can0 18FF120B#00",
                        "(99999999999999999.5) can0 18FF100B#00",
                        "x" * 70000,
                    ]
                )
            )
        elif r < 0.035:
            t -= rng.choice([0.004, 0.02, 0.5])  # out of order
        out.append(f"({t:.6f}) {iface} {ident}#{data}")
    text = "\n".join(out)
    cut = len(text) // 2
    return (text[:cut].replace("\n", "\r\n", 50) + text[cut:].replace("\n", "\r", 20)).encode()


def _check_same(path: Path, tmp: Path, **fast_kw: Any) -> dict[str, Any]:
    cfg = load_config()
    a = replay_log(path, cfg, out_log=tmp / "a.frames")
    b = fast_replay_log(path, cfg, out_log=tmp / "b.frames", **fast_kw)
    assert json.dumps(a.report) == json.dumps(b.report)
    assert (tmp / "a.frames").read_bytes() == (tmp / "b.frames").read_bytes()
    assert (a.frames, a.ticks, a.published, a.bad_line_count) == (
        b.frames,
        b.ticks,
        b.published,
        b.bad_line_count,
    )
    assert a.bad_lines == b.bad_lines
    # without frames to write, the core runs in blocks of ticks (Estimator.tick_many)
    c = fast_replay_log(path, cfg, **fast_kw)
    assert json.dumps(a.report) == json.dumps(c.report)
    assert (a.events, a.ticks, a.published) == (c.events, c.ticks, c.published)
    return a.report


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("fr") / "drive.log"
    synthlog.write(p, synthlog.Drive(events=3, noise_kmh=0.02))
    return p


def test_same_as_streaming_on_a_drive(drive: Path, tmp_path: Path) -> None:
    report = _check_same(drive, tmp_path)
    assert sum(len(w["observations"]) for w in report["wheels"].values()) >= 8


def test_same_with_flags_and_thesis_profile(tmp_path: Path) -> None:
    p = tmp_path / "flags.log"
    synthlog.write(p, synthlog.Drive(events=3, flags={0: ("AbsActive", 1), 1: ("BrakeSwitch", 3)}))
    report = _check_same(p, tmp_path)
    assert any(w["rejected_events"] for w in report["wheels"].values())
    cfg = load_config(profile="thesis")
    assert replay_log(p, cfg).report == fast_replay_log(p, cfg).report


@pytest.mark.parametrize("scenario", builtin_names())
def test_same_on_simulated_scenarios(scenario: str, tmp_path: Path) -> None:
    """Two minutes of every built-in scenario (road_realistic's seed 1 has a rejected
    event after a fit settled in the same block: its estimate frames once showed
    the filter as it was before the fit)."""
    log = tmp_path / "sim.log"
    write_outputs(scenario, 1, log, tmp_path / "truth.json", 120.0)
    _check_same(log, tmp_path)


@pytest.mark.parametrize("seed", [1, 2])
def test_same_on_hostile_logs(drive: Path, tmp_path: Path, seed: int) -> None:
    p = tmp_path / "hostile.log"
    p.write_bytes(_hostile(_lines(drive), seed))
    report = _check_same(p, tmp_path)
    dec = report["decode"]
    assert report["bad_lines"] > 15
    assert dec["short_dlc"] > 0 and dec["unknown_id"] > 0 and dec["missing_values"] > 0
    assert dec["fd_mismatch"] > 0  # CAN FD frames of a classic message's id: never decoded


def test_same_with_out_of_range_values_and_pgn_matching(drive: Path, tmp_path: Path) -> None:
    """A DBC with narrower ranges (speeds over 50 km/h out of range), ids matched by PGN."""
    text = BUILTIN_DBC.read_text(encoding="latin-1").replace("[0|250.99609375]", "[0|50]")
    (tmp_path / "narrow.dbc").write_text(text, encoding="latin-1")
    cfg_path = tmp_path / "narrow.toml"
    cfg_path.write_text('[can]\ndbc = "narrow.dbc"\nmatch = "pgn"\n', encoding="utf-8")
    lines = _lines(drive)[:6000]
    lines = [ln.replace(" 18FF120B#", " 0CFF120B#") for ln in lines]  # another priority
    p = tmp_path / "x.log"
    p.write_text("\n".join(lines) + "\n", encoding="ascii")
    cfg = load_config(cfg_path)
    a, b = replay_log(p, cfg), fast_replay_log(p, cfg)
    assert json.dumps(a.report) == json.dumps(b.report)
    assert a.report["decode"]["out_of_range"] > 100


@pytest.mark.parametrize("chunk", [64, 777, 4096, 65536])
def test_chunk_boundaries_change_nothing(drive: Path, tmp_path: Path, chunk: int) -> None:
    p = tmp_path / "hostile.log"
    p.write_bytes(_hostile(_lines(drive)[:4000], 3))
    _check_same(p, tmp_path, chunk_bytes=chunk)


def test_bulk_parser_yields_what_the_reader_yields(drive: Path, tmp_path: Path) -> None:
    p = tmp_path / "hostile.log"
    p.write_bytes(_hostile(_lines(drive)[:4000], 4) + b"\n\n(1.0) can0 123#01")  # no final \n
    frames = [x for x in iter_log(p) if not hasattr(x, "reason")]
    bads = [x for x in iter_log(p) if hasattr(x, "reason")]
    chunks = list(iter_chunks(p, 1000))
    assert [c for ch in chunks for c in ch.bad] == bads
    assert np.concatenate([c.t for c in chunks]).tolist() == [f.t for f in frames]  # type: ignore[union-attr]
    assert np.concatenate([c.can_id for c in chunks]).tolist() == [f.can_id for f in frames]  # type: ignore[union-attr]
    lens = np.concatenate([c.dlen for c in chunks]).tolist()
    assert lens == [len(f.data) for f in frames]  # type: ignore[union-attr]


def _bulk(path: Path) -> bool:
    """Whether chunks_of parses the log in bulk (else: the streaming reader, batched)."""
    source, _ = chunks_of(path)
    return bool(getattr(source, "gi_code").co_name == "iter_chunks")  # noqa: B009


@pytest.mark.parametrize("module", ["gzip", "bz2", "lzma"])
def test_compressed_candump_is_parsed_in_bulk(drive: Path, tmp_path: Path, module: str) -> None:
    """Fleets keep their logs compressed: gzip, bzip2 and xz candump logs go through
    the bulk parser too, with the streaming replay's result."""
    text = _hostile(_lines(drive), 5)
    p = tmp_path / f"hostile.log.{module}"
    p.write_bytes(importlib.import_module(module).compress(text))
    assert _bulk(p)
    assert chunks_of(p)[1] == len(text)  # the progress bar counts the text's bytes
    report = _check_same(p, tmp_path)
    assert report["bad_lines"] > 20


@pytest.mark.parametrize("cut", [0.5, 0.999])
def test_a_damaged_compressed_log_ends_as_the_streaming_reader_ends_it(
    drive: Path, tmp_path: Path, cut: float
) -> None:
    """A truncated gzip stream is found before parsing and read by the streaming
    reader, which ends the file with one bad line saying so."""
    whole = gzip.compress(drive.read_bytes())
    p = tmp_path / "cut.log.gz"
    p.write_bytes(whole[: int(len(whole) * cut)])
    assert not _bulk(p)
    _check_same(p, tmp_path)
    bad = fast_replay_log(p, load_config()).bad_lines
    assert [b.reason for b in bad][-1].startswith("damaged or truncated compressed file")


@pytest.mark.parametrize("writer", ["ASCWriter", "BLFWriter"])
def test_other_formats_fall_back_to_streaming(drive: Path, tmp_path: Path, writer: str) -> None:
    """Vector ASC and BLF come through the streaming reader, batched: the same result."""
    import can

    p = tmp_path / f"drive.{writer[:3].lower()}"
    out = getattr(can, writer)(p)
    lines = _lines(drive)
    for line in lines:
        f = parse_line(line)
        out.on_message_received(
            can.Message(timestamp=f.t, arbitration_id=f.can_id, data=f.data, channel=0)
        )
    out.stop()
    assert not _bulk(p)
    report = _check_same(p, tmp_path)
    assert report["frames"] == len(lines) > 10_000


def _peak(path: Path) -> int:
    """Peak traced memory of a replay, the engine (DBC, buffers) built beforehand."""
    engine = Engine(load_config(profile="thesis"))  # no event-fit buffer to fill first
    gc.collect()
    tracemalloc.start()
    replay_with(engine, path, chunk_bytes=32768)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def test_memory_is_bounded_by_the_chunk_not_the_log(tmp_path: Path) -> None:
    short, long_ = tmp_path / "1x.log", tmp_path / "4x.log"
    synthlog.write(short, synthlog.Drive(events=1, peak_bar=0.2))  # no events: no results pile up
    lines = _lines(short)
    span = float(lines[-1][1:18]) - float(lines[0][1:18]) + 0.01
    copies = []
    for k in range(4):
        for ln in lines:
            stamp, rest = ln.split(")", 1)
            copies.append(f"({float(stamp[1:]) + k * span:.6f}){rest}")
    long_.write_text("\n".join(copies) + "\n", encoding="ascii")
    _peak(short)  # first-use allocations (imports, caches) out of the way
    p1, p4 = _peak(short), _peak(long_)
    assert p4 < 1.2 * p1, (p1, p4)


def test_takes_replay_logs_arguments(drive: Path, tmp_path: Path) -> None:
    """A drop-in for replay_log: on_event sees the same events; strict stops as it does."""
    cfg = load_config()
    seen_a: list[object] = []
    seen_b: list[object] = []
    replay_log(drive, cfg, on_event=seen_a.append)
    fast_replay_log(drive, cfg, on_event=seen_b.append, progress=False, fmt="auto")
    assert seen_a == seen_b and len(seen_a) >= 8
    p = tmp_path / "hostile.log"
    p.write_bytes(_hostile(_lines(drive)[:4000], 5))
    with pytest.raises(StrictError) as a:
        replay_log(p, cfg, strict=True)
    with pytest.raises(StrictError) as b:
        fast_replay_log(p, cfg, strict=True)
    assert str(a.value) == str(b.value)


FUZZ_EXAMPLES = int(os.environ.get("APEST_FUZZ_EXAMPLES", "40"))
_CHARS = " \t#.()R_\r\n\x00\u00e9F0a9-"
# the drive's lines from t = 3 s to 9.75 s: the 3 s of rolling the fit's window needs
# (onset.pre_s), the first braking (6 - 8.9 s) and its end, so that the fuzzed logs reach
# the event logic and the fit in both profiles (lines 2000-2400, t = 5-6 s, ended before
# the first braking: 0 events)
FUZZ_LINES = slice(1200, 3900)


@settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    edits=st.lists(
        st.tuples(
            st.integers(0, FUZZ_LINES.stop - FUZZ_LINES.start - 1),
            st.sampled_from(["insert", "delete", "swap", "dup", "shift"]),
            st.integers(0, 60),
            st.sampled_from(list(_CHARS)),
        ),
        max_size=12,
    ),
    # chunks of a few lines and more (test_chunk_boundaries_change_nothing takes 64 bytes:
    # a small chunk costs the bulk replay its per-chunk overhead ~2000 times here)
    chunk=st.integers(2048, 32768),
)
def test_same_on_fuzzed_logs(drive: Path, tmp_path: Path, edits: list[Any], chunk: int) -> None:
    lines = _lines(drive)[FUZZ_LINES]
    for i, op, pos, ch in edits:
        ln = lines[i]
        if op == "insert":
            lines[i] = ln[:pos] + ch + ln[pos:]
        elif op == "delete":
            lines[i] = ln[:pos] + ln[pos + 1 :]
        elif op == "swap" and i + 1 < len(lines):
            lines[i], lines[i + 1] = lines[i + 1], ln
        elif op == "dup":
            lines.insert(i, ln)
        elif op == "shift":
            stamp, rest = ln.split(")", 1) if ")" in ln else ("(0", ln)
            with contextlib.suppress(ValueError):
                lines[i] = f"({float(stamp[1:]) + (pos - 30) * 0.1:.6f}){rest}"
    p = tmp_path / "fuzz.log"
    p.write_bytes("\n".join(lines).encode("utf-8"))
    for profile in ("default", "thesis"):
        cfg = load_config(profile=profile)
        a = replay_log(p, cfg)
        b = fast_replay_log(p, cfg, chunk_bytes=chunk)
        assert json.dumps(a.report) == json.dumps(b.report)
        assert a.bad_lines == b.bad_lines
        assert a.events == b.events
        # the fuzzed log still reaches the braking, unless an edit moved the log's clock
        # (a shifted stamp, or a digit or the point of one lost), which can leave no event
        assert len(a.events) > 0 or _clock_jumps(lines), profile


def _clock_jumps(lines: list[str]) -> bool:
    """Whether two successive frames' stamps lie more than 0.5 s apart (the drive's are
    at most 10 ms apart)."""
    stamps = []
    for line in lines:
        with contextlib.suppress(ValueError):
            stamps.append(parse_line(line).t)
    return any(abs(b - a) > 0.5 for a, b in itertools.pairwise(stamps))


@pytest.mark.parametrize(
    "toml",
    ['[estimator.derivative]\nmethod = "observer"\n', '[estimator.detector]\nmethod = "cusum"\n'],
)
def test_same_where_the_core_runs_tick_by_tick(drive: Path, tmp_path: Path, toml: str) -> None:
    """The observer and the CUSUM have no block form: the fast path ticks them one by one."""
    cfg = parse_config(toml, base_dir=DATA_DIR)
    assert not Engine(cfg).estimator.bulk_ok
    a = replay_log(drive, cfg, out_log=tmp_path / "a.frames")
    b = fast_replay_log(drive, cfg, out_log=tmp_path / "b.frames")
    assert json.dumps(a.report) == json.dumps(b.report)
    assert (tmp_path / "a.frames").read_bytes() == (tmp_path / "b.frames").read_bytes()
