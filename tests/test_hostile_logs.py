"""Hostile log content at the reader level: nothing crashes, nothing is silently lost."""

from __future__ import annotations

import gzip
import logging
import sqlite3
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from apest.io.frames import Frame, format_line
from apest.io.logformats import BadLine, detect_format, iter_log
from apest.io.logformats.textio import LINE_LIMIT

T0 = 1_700_000_000.0
GOOD = "(1700000000.000000) can0 18FF100B#0102030405060708"


def _write(tmp_path: Path, text: str, name: str = "x.log") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_every_truncation_of_a_line_is_a_frame_or_a_bad_line(tmp_path: Path) -> None:
    cuts = [GOOD[:n] for n in range(1, len(GOOD) + 1)]
    path = _write(tmp_path, "\n".join(cuts) + "\n")
    items = list(iter_log(path, fmt="candump"))
    assert len(items) == len(cuts)
    frames = [x for x in items if isinstance(x, Frame)]
    # only the whole bytes survive a cut: 'id#', 'id#01', ..., the full line
    assert sorted(len(f.data) for f in frames) == list(range(9))
    assert all(x.category == "malformed" for x in items if isinstance(x, BadLine))


@pytest.mark.parametrize(
    "line, why",
    [
        ("(nan) can0 123#01", "bad timestamp"),
        ("(inf) can0 123#01", "bad timestamp"),
        ("(1e9) can0 123#01", "bad timestamp"),
        ("(1_000.5) can0 123#01", "bad timestamp"),
        ("(١٢٣.٤) can0 123#01", "bad timestamp"),  # Arabic-Indic digits: float() takes them
        ("(1.0) can0 1_3#01", "bad hex"),
        ("(1.0) can0 -12#01", "bad hex"),
        ("(1.0) can0 FFF#01", "more than 11 bits"),
        ("(1.0) can0 3FFFFFFF#01", "error frame"),
        ("(1.0) can0 5FFFFFFF#01", "reserved"),
        ("(1.0) can0 123#012", "bad hex"),
        ("(1.0) can0 123#0102030405060708090A", "more than classic"),
        ("(1.0) can0 123#01_5", "raw DLC"),
        ("\x00\x00\x00", "expected"),
        ("(1.0) can0", "expected"),
    ],
)
def test_candump_rejects_what_float_and_int_would_take(tmp_path: Path, line: str, why: str) -> None:
    items = list(iter_log(_write(tmp_path, line + "\n"), fmt="candump"))
    assert len(items) == 1 and isinstance(items[0], BadLine)
    assert why in items[0].reason


def test_garbage_between_frames_keeps_the_frames_and_counts_the_rest(tmp_path: Path) -> None:
    text = f"{GOOD}\nhello world\n\x00\x01\x02\n{GOOD}\n\n   \n#####\n{GOOD}\n"
    path = tmp_path / "x.log"
    path.write_bytes(text.encode() + b"\xff\xfe broken utf-8\n")
    items = list(iter_log(path))
    assert [type(x).__name__ for x in items] == [
        "Frame",
        "BadLine",
        "BadLine",
        "Frame",
        "BadLine",
        "Frame",
        "BadLine",
    ]
    assert [x.lineno for x in items if isinstance(x, BadLine)] == [2, 3, 7, 9]


def test_duplicated_out_of_order_and_gapped_timestamps_pass_through_in_file_order(
    tmp_path: Path,
) -> None:
    # the reader does not reorder or drop: judging time is the consumer's job
    stamps = [T0, T0, T0 + 0.01, T0 - 5.0, T0 + 3600.0, T0 + 3600.0]
    path = _write(tmp_path, "".join(format_line(t, "can0", 0x123, b"\x01") + "\n" for t in stamps))
    assert [f.t for f in iter_log(path) if isinstance(f, Frame)] == stamps


def test_short_dlc_frames_are_frames(tmp_path: Path) -> None:
    # a frame shorter than its message is the decoder's concern, not the reader's
    path = _write(tmp_path, "(1.000000) can0 18FF100B#0102\n(1.0) can0 18FF100B#\n")
    assert [f.data for f in iter_log(path) if isinstance(f, Frame)] == [b"\x01\x02", b""]


def test_empty_and_blank_files_yield_nothing(tmp_path: Path) -> None:
    for text in ("", "\n\n  \n\t\n"):
        path = _write(tmp_path, text)
        assert detect_format(path) == "candump"
        assert list(iter_log(path)) == []


def test_a_file_without_newlines_is_read_in_pieces(tmp_path: Path) -> None:
    path = tmp_path / "long.log"
    path.write_text("A" * (3 * LINE_LIMIT + 5) + "\n" + GOOD + "\n")
    items = list(iter_log(path))
    assert len(items) == 2
    assert isinstance(items[0], BadLine) and "longer than" in items[0].reason
    assert len(items[0].text) <= 200
    assert isinstance(items[1], Frame)


def test_binary_garbage_in_auto_mode_is_all_bad_lines(tmp_path: Path) -> None:
    path = tmp_path / "noise.bin"
    path.write_bytes(bytes(range(256)) * 40)
    items = list(iter_log(path))
    assert items and all(isinstance(x, BadLine) for x in items)


def test_a_log_of_only_unrelated_traffic_reads_fine(tmp_path: Path) -> None:
    lines = [format_line(T0 + i * 0.01, "can0", 0x0CF00400, bytes(8)) for i in range(100)]
    path = _write(tmp_path, "\n".join(lines) + "\n")
    frames = list(iter_log(path))
    assert len(frames) == 100 and {f.can_id for f in frames if isinstance(f, Frame)} == {0x0CF00400}


# --- around python-can's readers ------------------------------------------------------------

#: a file whose middle frame makes python-can's reader raise, and the frame after it; the
#: header says something the frame after needs (decimal, the start time)
RAISING = {
    "asc": (
        "base dec  timestamps absolute\n"
        "   0.100000 1  291  Rx   d 1 ZZ\n"
        "   0.200000 1  291  Rx   d 1 255\n",
        (0.2, 0x123, b"\xff"),
    ),
    "trc": (
        ";$FILEVERSION=2.0\n;$STARTTIME=45244.92592592593\n;$COLUMNS=N,O,T,I,d,l,D\n"
        "      1      1841.000 DT     0300 Rx 2  0A ZZ\n"
        "      2      1842.000 DT     0300 Rx 2  0A 0B\n",
        (T0 + 1.842, 0x300, b"\x0a\x0b"),
    ),
    "csv": (
        "timestamp,arbitration_id,extended,remote,error,dlc,data\n"
        "1.5,0x123,0,0,0,1\n"
        "2.5,0x123,0,0,0,1,AQ==\n",
        (2.5, 0x123, b"\x01"),
    ),
}


@pytest.mark.parametrize("fmt", sorted(RAISING))
def test_a_line_python_can_raises_on_loses_nothing_after_it(tmp_path: Path, fmt: str) -> None:
    text, (t, can_id, data) = RAISING[fmt]
    path = _write(tmp_path, text * 3)  # each raise, three times over
    items = list(iter_log(path, fmt=fmt))
    assert len(items) == 3 * len(text.splitlines())
    raised = [x for x in items if isinstance(x, BadLine) and x.category == "malformed"]
    assert len(raised) == 3 and all(x.reason.startswith("can.") for x in raised)
    frames = [x for x in items if isinstance(x, Frame)]
    assert [(f.can_id, f.data) for f in frames] == [(can_id, data)] * 3
    assert [f.t for f in frames] == pytest.approx([t] * 3)


def test_python_can_warnings_about_single_lines_stay_out_of_the_log(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # python-can logs a warning for each TRC line it cannot split into its columns
    path = _write(tmp_path, ";$FILEVERSION=1.1\n" + "   1)  1841.0  Rx  0300  2  0A\n" * 50)
    with caplog.at_level(logging.DEBUG):
        items = list(iter_log(path, fmt="trc"))
    assert sum(1 for x in items if isinstance(x, BadLine) and x.category == "malformed") == 50
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


# --- constant memory -------------------------------------------------------------------------

N = 12_000  # frames in the 1x file; the 4x file has four times as many


def _messages(n: int) -> list[can.Message]:
    return [
        can.Message(
            timestamp=T0 + i * 0.001,
            arbitration_id=0x18FF100B,
            is_extended_id=True,
            data=bytes([i % 256] * 8),
            channel=0,
        )
        for i in range(n)
    ]


def _with_writer(writer: Callable[[Path], can.Listener]) -> Callable[[Path, int], None]:
    def write(path: Path, n: int) -> None:
        w = writer(path)
        for msg in _messages(n):
            w.on_message_received(msg)
        w.stop()  # type: ignore[attr-defined]

    return write


def _candump(path: Path, n: int) -> None:
    with open(path, "w") as fh:
        for i in range(n):
            fh.write(format_line(T0 + i * 0.001, "can0", 0x18FF100B, bytes([i % 256] * 8)) + "\n")


def _screen_delta(path: Path, n: int) -> None:
    with open(path, "w") as fh:
        for i in range(n):
            fh.write(f" (000.{i % 997:06d})  can0  18FF100B   [8]  " + "AB " * 8 + "\n")


def _sqlite(path: Path, n: int) -> None:
    # can.SqliteWriter drops messages that arrive faster than its writer thread: write directly
    db = sqlite3.connect(path)
    db.execute(
        "CREATE TABLE messages (ts REAL, arbitration_id INTEGER, extended INTEGER, "
        "remote INTEGER, error INTEGER, dlc INTEGER, data BLOB)"
    )
    rows = ((T0 + i * 0.001, 0x18FF100B, 1, 0, 0, 8, bytes([i % 256] * 8)) for i in range(n))
    db.executemany("INSERT INTO messages VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
    db.commit()
    db.close()


def _asc_skipped(path: Path, n: int) -> None:
    # lines python-can skips, and not one frame: their answers must not pile up
    with open(path, "w") as fh:
        fh.write("base hex  timestamps absolute\n")
        for i in range(n):
            fh.write(
                f"// comment {i}\n   {i}.000000 1  Statistic: D {i} R 0 XD 0 XR 0 E 0 O 0 B 0.10%\n"
            )


def _candump_gz(path: Path, n: int) -> None:
    plain = path.with_suffix(".plain")
    _candump(plain, n)
    path.write_bytes(gzip.compress(plain.read_bytes()))
    plain.unlink()


WRITERS: dict[str, Callable[[Path, int], None]] = {
    "candump": _candump,
    "candump.gz": _candump_gz,
    "candump-screen-delta": _screen_delta,
    "asc": _with_writer(can.ASCWriter),
    "asc, skipped lines": _asc_skipped,
    "blf": _with_writer(can.BLFWriter),
    "trc": _with_writer(can.TRCWriter),
    "csv": _with_writer(can.CSVWriter),
    "sqlite": _sqlite,
}


def _peak(path: Path) -> tuple[int, int]:
    tracemalloc.start()
    try:
        count = sum(1 for _ in iter_log(path))
        return tracemalloc.get_traced_memory()[1], count
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_memory_does_not_grow_with_file_size(tmp_path: Path, kind: str) -> None:
    small, large = tmp_path / "small", tmp_path / "large"
    WRITERS[kind](small, N)
    WRITERS[kind](large, 4 * N)
    assert large.stat().st_size > 3 * small.stat().st_size
    peak_small, count_small = _peak(small)
    peak_large, count_large = _peak(large)
    assert count_large > 3.9 * count_small
    # a reader that kept every frame would need > 4 x 12000 x ~150 bytes = 7 MB more
    assert peak_large < 1.25 * peak_small + 256 * 1024, (peak_small, peak_large)
