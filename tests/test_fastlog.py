"""The bulk candump parser (apest.io.bulkcandump) yields exactly what the streaming reader yields.

Frame by frame against ``iter_log(path, "candump")``: fixed-width runs (the fast
path: the lines as strided 8-byte words) mixed with odd lines of every kind, any
line ends, any chunk size; and, per character class, every byte value in every
column of many layouts against :func:`apest.io.frames.parse_line`.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apest.io import bulkcandump as fastlog
from apest.io.bulkcandump import iter_chunks
from apest.io.frames import Frame, LogLineError, parse_line
from apest.io.logformats import BadLine, iter_log
from apest.io.logformats.textio import LINE_LIMIT

Flat = tuple[list[float], list[int], list[bool], list[int], list[int], list[BadLine]]


def _fast(path: Path, chunk_bytes: int = fastlog.CHUNK_BYTES) -> Flat:
    chunks = list(iter_chunks(path, chunk_bytes))
    for c in chunks:
        assert c.t.dtype == np.float64 and c.can_id.dtype == np.int64
        assert c.extended.dtype == np.bool_ and c.dlen.dtype == np.int64
        assert c.payload.dtype == np.uint64
        assert len({len(c.t), len(c.can_id), len(c.extended), len(c.dlen), len(c.payload)}) == 1

    def cat(name: str) -> list[object]:
        return [x for c in chunks for x in getattr(c, name).tolist()]

    return (
        cat("t"),  # type: ignore[return-value]
        cat("can_id"),
        cat("extended"),
        cat("dlen"),
        cat("payload"),
        [b for c in chunks for b in c.bad],
    )


def _reference(path: Path) -> Flat:
    items = list(iter_log(path, "candump"))
    frames = [x for x in items if isinstance(x, Frame)]
    return (
        [f.t for f in frames],
        [f.can_id for f in frames],
        [f.extended for f in frames],
        [len(f.data) for f in frames],
        [int.from_bytes(f.data, "little") for f in frames],
        [x for x in items if isinstance(x, BadLine)],
    )


def _same(path: Path, chunk_bytes: int = fastlog.CHUNK_BYTES) -> Flat:
    got, want = _fast(path, chunk_bytes), _reference(path)
    assert got[5] == want[5]  # bad lines first: the clearest message
    assert got == want
    return got


# -- generated files ----------------------------------------------------------------------


def _good(r: random.Random, t: int, std: bool = False, n_bytes: int = 8) -> str:
    ident = f"{r.randrange(0x800):03X}" if std else f"{r.randrange(1 << 29):08X}"
    data = r.randbytes(n_bytes).hex().upper()
    return f"({1700000000 + t // 10**6}.{t % 10**6:06d}) can0 {ident}#{data}"


_ODD = [
    "lower",
    "std",
    "short_dlc",
    "cut",
    "fd",
    "remote",
    "bad_hex",
    "blank",
    "spaces",
    "iface",
    "no_digit",
    "int_only",
    "frac_only",
    "huge_time",
    "err_flag",
    "reserved",
    "std_too_big",
    "non_ascii",
    "nul",
    "tab",
    "extra_field",
    "raw_dlc",
    "garbage",
    "letter_neighbours",
]


def _odd(r: random.Random, t: int, kind: str) -> str:
    base = _good(r, t)
    stamp, rest = base.split(" ", 1)
    at = r.randrange(len(base))
    if kind == "lower":
        return base.lower()
    if kind == "std":
        return _good(r, t, std=True, n_bytes=r.randrange(9))
    if kind == "short_dlc":
        return _good(r, t, n_bytes=r.randrange(8))
    if kind == "cut":
        return base[:at]
    if kind == "fd":
        return base.replace("#", "##")
    if kind == "remote":
        return base.split("#")[0] + "#R"
    if kind == "bad_hex":
        return base[:-1] + r.choice("GgZz@`/:_ ")
    if kind == "blank":
        return ""
    if kind == "spaces":
        return " " * r.randrange(1, 60)
    if kind == "iface":
        return base.replace("can0", r.choice(["can1", "vcan0", "x", "slcan12", "c\u00e9n0"]))
    if kind == "no_digit":
        return "(.) " + rest
    if kind == "int_only":
        return f"({r.randrange(10**6)}.) " + rest
    if kind == "frac_only":
        return f"(.{r.randrange(10**6)}) " + rest
    if kind == "huge_time":
        return f"({r.choice(['9007199254740993', '99999999999', '9007199.254740993'])}.0) " + rest
    if kind == "err_flag":
        return base.replace(base.split()[2][:8], "2" + base.split()[2][1:8])
    if kind == "reserved":
        return base.replace(base.split()[2][:8], r.choice("4689CF") + base.split()[2][1:8])
    if kind == "std_too_big":
        return f"{stamp} can0 {r.randrange(0x800, 0x1000):03X}#01"
    if kind == "non_ascii":
        return base[:at] + r.choice("\u00e9\u0660\u00a0\u2028\x85") + base[at + 1 :]
    if kind == "nul":
        return base[:at] + r.choice("\x00\x0b\x0c\x1c\x1f\x7f") + base[at + 1 :]
    if kind == "tab":
        return base.replace(" ", "\t", 1)
    if kind == "extra_field":
        return base + " x"
    if kind == "raw_dlc":
        return base + "_" + r.choice("9Af0G")
    if kind == "letter_neighbours":
        return base[:at] + r.choice("@G`g/:AFaf09") + base[at + 1 :]
    return r.choice(["garbage", "(1.0)", "((1.0) can0 123#01", "(1.0) can0 123#0"])


@st.composite
def _log(draw: st.DrawFn) -> bytes:
    r = random.Random(draw(st.integers(0, 2**32)))
    t = r.randrange(10**12)
    lines = []
    for _ in range(draw(st.integers(1, 12))):
        if draw(st.booleans()):  # a fixed-width run, the common case
            n, std, n_bytes = (
                draw(st.integers(1, 300)),
                draw(st.booleans()),
                draw(st.integers(0, 8)),
            )
            for _ in range(n):
                t += r.randrange(1, 2000)
                lines.append(_good(r, t, std, n_bytes) if std else _good(r, t, n_bytes=n_bytes))
        else:
            for _ in range(draw(st.integers(1, 5))):
                t += 1
                lines.append(_odd(r, t, draw(st.sampled_from(_ODD))))
    ends = draw(st.sampled_from(["\n", "\r\n", "\r", "mixed"]))
    out = []
    for line in lines:
        out.append(line + (r.choice(["\n", "\r\n", "\r"]) if ends == "mixed" else ends))
    text = "".join(out)
    if draw(st.booleans()):
        text = text.rstrip("\r\n")  # no final line end
    return text.encode("utf-8")


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=_log(), chunk_bytes=st.sampled_from([64, 200, 1000, 4096, 50_000, fastlog.CHUNK_BYTES]))
def test_generated_logs_match_the_streaming_reader(
    tmp_path: Path, data: bytes, chunk_bytes: int
) -> None:
    p = tmp_path / "x.log"
    p.write_bytes(data)
    _same(p, chunk_bytes)


@pytest.mark.parametrize("chunk_bytes", [64, 777, 4096, 65536, fastlog.CHUNK_BYTES])
def test_fixed_width_log_with_odd_lines(tmp_path: Path, chunk_bytes: int) -> None:
    r = random.Random(7)
    lines = [_good(r, 10_000 * i) for i in range(20_000)]
    for i in range(0, len(lines), 997):  # a few odd lines of every kind, most of them elsewhere
        lines[i] = _odd(r, 10_000 * i, _ODD[(i // 997) % len(_ODD)])
    p = tmp_path / "x.log"
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    got = _same(p, chunk_bytes)
    assert len(got[0]) > 19_900


def test_uniform_chunk_fast_path_with_same_width_odd_rows(tmp_path: Path) -> None:
    """Odd rows as wide as the good ones (bad hex, lowercase, a '\\n' inside) stay exact."""
    r = random.Random(3)
    lines = [_good(r, 1000 * i) for i in range(5000)]
    width = len(lines[0])
    lines[10] = lines[10][:-1] + "g"
    lines[20] = lines[20].lower()
    lines[30] = lines[30][:5] + "x" + lines[30][6:]
    lines[40] = " " * width
    # two short lines that fill one row exactly: rows and lines no longer coincide
    lines[50] = "(1.5) can0 123#01\n" + "(2.5) can0 18FF100B#01020304".ljust(width - 18, "0")
    p = tmp_path / "x.log"
    p.write_text("\n".join(lines) + "\n", encoding="ascii")
    for chunk_bytes in (width * 1000, 1 << 16, fastlog.CHUNK_BYTES):
        _same(p, chunk_bytes)


def test_over_long_and_long_lines(tmp_path: Path) -> None:
    r = random.Random(5)
    good = [_good(r, i) for i in range(300)]
    body = [
        *good[:100],
        "x" * (LINE_LIMIT + 10),
        *good[100:200],
        "(1.0) can0 123#01" + " " * (LINE_LIMIT - 30),
        "y" * (3 * LINE_LIMIT),
        *good[200:],
        "z" * (LINE_LIMIT - 1),
    ]
    p = tmp_path / "x.log"
    p.write_text("\r\n".join(body), encoding="ascii")
    for chunk_bytes in (64, 5000, 100_000, fastlog.CHUNK_BYTES):
        _same(p, chunk_bytes)


def test_crlf_and_cr_split_across_chunks(tmp_path: Path) -> None:
    """Chunk boundaries everywhere, between a \\r and its \\n too (64 is the least chunk)."""
    r = random.Random(11)
    lines = [_good(r, i) for i in range(300)]
    p = tmp_path / "x.log"
    p.write_bytes(
        b"".join((ln + ("\r\n", "\r", "\n")[i % 3]).encode() for i, ln in enumerate(lines))
    )
    for chunk_bytes in range(64, 64 + 56):
        _same(p, chunk_bytes)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\n",
        b"\r",
        b"\r\r\n\r",
        b"(1.5) can0 123#01",
        b"(1.5) can0 123#01\r",
        b"(1.5) can0 123#01\r\n\r\n",
        b"x" * (LINE_LIMIT + 5),
        b"(1.5) can0 123#01\n" + b"y" * (5 * LINE_LIMIT) + b"\r",
        b"(1.5) can0 123#01\n" * 20 + b"\xff\xfe\n" + b"(1.5) can0 123#01\n" * 20,
        "(1.5) can0 123#01\n(1.5) can\u00e90 123#01\n".encode() * 20,
    ],
)
def test_edge_files(tmp_path: Path, data: bytes) -> None:
    p = tmp_path / "x.log"
    p.write_bytes(data)
    for chunk_bytes in (64, 100, 4096, fastlog.CHUNK_BYTES):
        _same(p, chunk_bytes)


def test_times_are_exact_at_every_dot_position(tmp_path: Path) -> None:
    r = random.Random(2)
    lines = []
    for n_int in range(0, 12):
        for n_frac in range(0, 19 - n_int):
            if n_int + n_frac == 0:
                continue
            for _ in range(12):
                i = "".join(r.choice("0123456789") for _ in range(n_int))
                f = "".join(r.choice("0123456789") for _ in range(n_frac))
                lines.append(f"({i}.{f}) can0 {r.randrange(1 << 29):08X}#0102")
    p = tmp_path / "x.log"
    p.write_text("\n".join(lines) + "\n", encoding="ascii")
    got = _same(p)
    assert len(got[0]) > 0.9 * len(lines)


# -- the word checks, byte by byte ------------------------------------------------------


def _reference_line(row: bytes) -> Frame | None:
    try:
        return parse_line(row.decode("utf-8", errors="replace") + "\n")
    except LogLineError:
        return None


LAYOUTS = [
    "(1700000000.000200) can0 18FF100B#015A045A015AF959",
    "(1700000000.000200) can0 123#015A045A015AF959",
    "(1.5) vcan12 1ABCDEF0#",
    "(.5) x 7FF#0a",
    "(000000000012345678.) can0 00000000#0102030405",
    "(9007199.254740991) can0 1FFFFFFF#FF",
    "(12.3456) slcan0 0000abcd#0102030405060708",
    "(1700000000.000200) can0 18FF100B#015A045A015AF9",
]


@pytest.mark.parametrize("template", LAYOUTS)
@pytest.mark.parametrize("plain", [False, True])
def test_every_byte_in_every_column(template: str, plain: bool) -> None:
    """A row passes the word checks only if parse_line takes it, and then gives the same.

    ``plain``: the chunk is known to be ASCII (then no row holds a byte above 0x7F).
    """
    row = template.encode()
    lay = fastlog._Layout.of(row)
    assert lay is not None
    width = len(row) + 1
    rows = [row]
    for col in range(len(row)):
        for b in range(256):
            if b not in (0x0A, 0x0D) and (b < 0x80 or not plain):
                rows.append(row[:col] + bytes([b]) + row[col + 1 :])
    buf = b"".join(r + b"\n" for r in rows)
    plan = fastlog._plan(lay, width)
    load = fastlog._strided(buf, 0, len(rows), width)
    ok, num, ident, payload = fastlog._parse_rows(load, plan, plain)
    t = fastlog._times(num, plan)
    passed = 0
    for i, r in enumerate(rows):
        want = _reference_line(r)
        if not ok[i]:
            continue
        passed += 1
        assert want is not None, r
        assert (t[i], int(ident[i]), plan.extended, plan.n_bytes) == (
            want.t,
            want.can_id,
            want.extended,
            len(want.data),
        ), r
        assert int(payload[i]) == int.from_bytes(want.data, "little"), r
    # every hex column takes its 22 digits, every digit column its 10, and so on
    assert passed > 10 * len(row)


def test_a_stamp_without_digits_is_a_bad_line(tmp_path: Path) -> None:
    """Many "(.)" lines of one length: once frames at t=0, iter_log says bad timestamp."""
    p = tmp_path / "x.log"
    p.write_text("".join(f"(.) can0 1{i:02X}#01\n" for i in range(50)), encoding="ascii")
    got = _same(p)
    assert not got[0] and len(got[5]) == 50
