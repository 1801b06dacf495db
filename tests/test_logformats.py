"""Each log format reads back what python-can's writers (or candump) wrote, detected by content."""

from __future__ import annotations

import bz2
import gzip
import lzma
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

import can
import pytest

from apest.io.frames import Frame
from apest.io.logformats import FORMATS, BadLine, detect_format, iter_log

T0 = 1_700_000_000.0


def _messages() -> list[can.Message]:
    """Four classic data frames, then one remote, one error and one CAN FD frame."""
    data = [
        can.Message(
            timestamp=T0 + i * 0.01,
            arbitration_id=0x18FF100B,
            is_extended_id=True,
            data=bytes([i, 2, 3, 4, 5, 6, 7, 8]),
            channel=0,
        )
        for i in range(3)
    ]
    return [
        *data,
        can.Message(
            timestamp=T0 + 0.05,
            arbitration_id=0x123,
            is_extended_id=False,
            data=b"\x01\x02",
            channel=0,
        ),
        can.Message(
            timestamp=T0 + 0.06,
            arbitration_id=0x123,
            is_extended_id=False,
            is_remote_frame=True,
            dlc=2,
            channel=0,
        ),
        can.Message(
            timestamp=T0 + 0.07,
            arbitration_id=0x123,
            is_extended_id=False,
            is_error_frame=True,
            channel=0,
        ),
        can.Message(
            timestamp=T0 + 0.08,
            arbitration_id=0x18FF100B,
            is_extended_id=True,
            is_fd=True,
            data=bytes(12),
            channel=0,
        ),
    ]


WRITERS: dict[str, tuple[str, Callable[[Path], can.io.generic.MessageWriter]]] = {
    "asc": ("asc", can.ASCWriter),
    "blf": ("blf", can.BLFWriter),
    "trc": ("trc", can.TRCWriter),
    "csv": ("csv", can.CSVWriter),
    "sqlite": ("db", can.SqliteWriter),
}


def _write(tmp_path: Path, fmt: str, name: str = "log") -> Path:
    # the file name's extension is deliberately wrong: detection goes by content
    path = tmp_path / f"{name}.bin"
    writer = WRITERS[fmt][1](path)
    for msg in _messages():
        writer.on_message_received(msg)
    writer.stop()
    return path


def _frames(items: list[Frame | BadLine]) -> list[Frame]:
    return [x for x in items if isinstance(x, Frame)]


def _bad(items: list[Frame | BadLine]) -> list[BadLine]:
    return [x for x in items if isinstance(x, BadLine)]


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_python_can_files_read_back_the_data_frames(tmp_path: Path, fmt: str) -> None:
    path = _write(tmp_path, fmt)
    assert detect_format(path) == fmt
    items = list(iter_log(path))
    frames = _frames(items)
    # python-can's TRC writer drops remote, error and FD frames instead of writing them
    fd = [] if fmt == "trc" else [(0x18FF100B, True, bytes(12), True)]
    assert [(f.can_id, f.extended, f.data, f.fd) for f in frames] == [
        (0x18FF100B, True, bytes([0, 2, 3, 4, 5, 6, 7, 8]), False),
        (0x18FF100B, True, bytes([1, 2, 3, 4, 5, 6, 7, 8]), False),
        (0x18FF100B, True, bytes([2, 2, 3, 4, 5, 6, 7, 8]), False),
        (0x123, False, b"\x01\x02", False),
        *fd,
    ]
    # ASC keeps the file's own seconds since the start of the measurement
    start = 0.0 if fmt == "asc" else T0
    stamps = [0.0, 0.01, 0.02, 0.05] + ([] if fmt == "trc" else [0.08])
    assert [f.t - start for f in frames] == pytest.approx(stamps, abs=1e-6)
    unsupported = sorted(b.reason.split()[0] for b in _bad(items) if b.category == "unsupported")
    expected = [] if fmt == "trc" else ["error", "remote"]
    assert unsupported == expected
    assert not [b for b in _bad(items) if b.category == "malformed"]


@pytest.mark.parametrize("fmt", ["asc", "trc", "csv", "blf"])
def test_same_frames_as_python_can_reader(tmp_path: Path, fmt: str) -> None:
    path = _write(tmp_path, fmt)
    reader = {
        "asc": can.ASCReader,
        "trc": can.TRCReader,
        "csv": can.CSVReader,
        "blf": can.BLFReader,
    }[fmt]
    theirs = [
        (round(m.timestamp, 6), m.arbitration_id, bytes(m.data))
        for m in reader(path)
        if not (m.is_remote_frame or m.is_error_frame)
    ]
    ours = [(round(f.t, 6), f.can_id, f.data) for f in _frames(list(iter_log(path)))]
    assert ours == theirs


@pytest.mark.parametrize("compress", [gzip.compress, bz2.compress, lzma.compress])
@pytest.mark.parametrize("fmt", ["asc", "trc", "csv", "blf"])
def test_compressed_files_are_detected_by_magic_bytes(
    tmp_path: Path, fmt: str, compress: Callable[[bytes], bytes]
) -> None:
    plain = _write(tmp_path, fmt)
    packed = tmp_path / "log.txt"  # no .gz in the name
    packed.write_bytes(compress(plain.read_bytes()))
    assert detect_format(packed) == fmt
    assert list(iter_log(packed)) == list(iter_log(plain))


def test_truncated_gzip_ends_with_one_bad_line(tmp_path: Path) -> None:
    lines = "".join(f"({T0 + i:.6f}) can0 123#{i % 256:02X}\n" for i in range(20000))
    blob = gzip.compress(lines.encode())
    path = tmp_path / "cut.log.gz"
    path.write_bytes(blob[: len(blob) // 2])
    items = list(iter_log(path))
    assert all(isinstance(x, Frame) for x in items[:-1])
    assert 0 < len(items) - 1 < 20000
    assert isinstance(items[-1], BadLine) and "compressed" in items[-1].reason


def test_candump_l(tmp_path: Path) -> None:
    path = tmp_path / "x.log"
    path.write_text(
        "(1700000000.000000) can0 18FF100B#0102030405060708\n"
        "(1700000000.010000) can0 123#\n"
        "(1700000000.020000) can0 123#R\n"
        "(1700000000.030000) can0 123##10011\n"
        "(1700000000.040000) can0 20000080#0000000000000000\n"
        "(1700000000.050000) can0 123#0102030405060708_C\n"
    )
    assert detect_format(path) == "candump"
    items = list(iter_log(path))
    assert items[0] == Frame(T0, "can0", 0x18FF100B, True, bytes(range(1, 9)))
    assert items[1] == Frame(T0 + 0.01, "can0", 0x123, False, b"")
    assert [x.category for x in items[2:5] if isinstance(x, BadLine)] == ["unsupported"] * 2
    assert items[3] == Frame(T0 + 0.03, "can0", 0x123, False, b"\x00\x11", True)  # ##1 flags
    assert isinstance(items[5], Frame) and items[5].data == bytes(range(1, 9))


SCREEN_LINES = [
    "  can0  18FCF200   [8]  E1 FF FF FF FF FF FF FF",
    "  can0  123   [2]  01 02",
    "  can0  123   [0]  remote request",
    "  can0  123  [12]  00 11 22 33 44 55 66 77 88 99 AA BB",
    "  can0  20000004   [8]  00 04 00 00 00 00 00 00   ERRORFRAME",
    "  can0  321   [3]  0A 0B 0C   '...'",
    "  can0  TX - -  322   [1]  0D",
]


def _screen(tmp_path: Path, stamps: list[str]) -> list[Frame | BadLine]:
    path = tmp_path / "screen.txt"
    lines = [f" ({s}) {line}\n" for s, line in zip(stamps, SCREEN_LINES, strict=True)]
    path.write_text("".join(lines))
    return list(iter_log(path))


def _check_screen(items: list[Frame | BadLine]) -> list[float]:
    frames = _frames(items)
    assert [(f.can_id, f.data, f.fd) for f in frames] == [
        (0x18FCF200, bytes([0xE1] + [0xFF] * 7), False),
        (0x123, b"\x01\x02", False),
        (0x123, bytes.fromhex("00112233445566778899AABB"), True),
        (0x321, b"\x0a\x0b\x0c", False),
        (0x322, b"\x0d", False),
    ]
    assert [b.reason for b in _bad(items)] == [
        "remote frame (carries no data)",
        "error frame (bus error report, not data)",
    ]
    return [f.t for f in frames]


def test_candump_screen_absolute(tmp_path: Path) -> None:
    stamps = [f"{T0 + i * 0.01:.6f}" for i in range(len(SCREEN_LINES))]
    times = _check_screen(_screen(tmp_path, stamps))
    assert detect_format(tmp_path / "screen.txt") == "candump-screen"
    assert times == pytest.approx([T0, T0 + 0.01, T0 + 0.03, T0 + 0.05, T0 + 0.06])


def test_candump_screen_zero_based(tmp_path: Path) -> None:
    stamps = [f"{i * 0.01:010.6f}" for i in range(len(SCREEN_LINES))]
    times = _check_screen(_screen(tmp_path, stamps))
    assert detect_format(tmp_path / "screen.txt") == "candump-screen"
    assert times == pytest.approx([0.0, 0.01, 0.03, 0.05, 0.06])


def test_candump_screen_delta_is_accumulated(tmp_path: Path) -> None:
    deltas = [
        "000.000000",
        "000.010000",
        "000.002000",
        "000.000500",
        "001.000000",
        "000.000100",
        "000.000000",
    ]
    times = _check_screen(_screen(tmp_path, deltas))
    assert detect_format(tmp_path / "screen.txt") == "candump-screen-delta"
    # remote and error frames still advance the clock
    assert times == pytest.approx([0.0, 0.01, 0.0125, 1.0126, 1.0126], abs=1e-9)


def test_candump_screen_delta_sum_has_no_float_drift(tmp_path: Path) -> None:
    path = tmp_path / "d.txt"
    path.write_text("".join(" (000.000100)  can0  123   [0]\n" for _ in range(100_000)))
    frames = _frames(list(iter_log(path, fmt="candump-screen-delta")))
    assert frames[-1].t == 10.0


def test_candump_screen_date(tmp_path: Path) -> None:
    stamps = [f"2026-12-12 06:17:{47 + i}.123456" for i in range(len(SCREEN_LINES))]
    times = _check_screen(_screen(tmp_path, stamps))
    assert detect_format(tmp_path / "screen.txt") == "candump-screen"
    expected = datetime(2026, 12, 12, 6, 17, 47, 123456).timestamp()  # local time, like candump
    assert times == pytest.approx([expected + i for i in (0, 1, 3, 5, 6)])


def test_candump_screen_without_timestamp_says_so(tmp_path: Path) -> None:
    path = tmp_path / "plain.txt"
    path.write_text("".join(line + "\n" for line in SCREEN_LINES))
    assert detect_format(path) == "candump-screen"
    items = list(iter_log(path))
    assert len(items) == len(SCREEN_LINES)
    assert all(isinstance(x, BadLine) and "-ta" in x.reason for x in items)


ASC_TEXT = """date Sat Dec 12 06:17:47.123 am 2026
base {base}  timestamps {mode}
internal events logged
// version 13.0.0
Begin Triggerblock Sat Dec 12 06:17:47.123 am 2026
   0.000000 Start of measurement
   {t1} 1  {id1}       Rx   d 8 {data1}  Length = 280000 BitCount = 145 ID = 419368971x
   {t2} 2  {id2}             Tx   d 2 {data2}
   {t3} 1  123             Rx   r
   {t4} 1  ErrorFrame
   {t5} CANFD   1 Rx   {id1}                     0 0 8  8 {data1}  0 0 2000 0 0 0 0 0
   {t6} CANFD   1 Rx   {id3}     1 0 9 12 00 00 00 00 00 00 00 00 00 00 00 00 0 0 3000 0 0 0 0 0
   {t7} 1  Statistic: D 1 R 0 XD 0 XR 0 E 0 O 0 B 0.10%
End TriggerBlock
"""


def test_asc_hex_absolute_with_canfd_events(tmp_path: Path) -> None:
    path = tmp_path / "x.asc"
    path.write_text(
        ASC_TEXT.format(
            base="hex",
            mode="absolute",
            id1="18FF100Bx",
            id2="123",
            id3="7FFx",
            data1="01 02 03 04 05 06 07 08",
            data2="0A FF",
            t1="0.100000",
            t2="0.200000",
            t3="0.300000",
            t4="0.400000",
            t5="0.500000",
            t6="0.600000",
            t7="0.700000",
        )
    )
    items = list(iter_log(path))
    frames = _frames(items)
    assert [(f.t, f.channel, f.can_id, f.data) for f in frames] == [
        (0.1, "1", 0x18FF100B, bytes(range(1, 9))),
        (0.2, "2", 0x123, b"\x0a\xff"),
        (0.5, "1", 0x18FF100B, bytes(range(1, 9))),  # CANFD event without EDL: classic
        (0.6, "1", 0x7FF, bytes(12)),  # with EDL: CAN FD
    ]
    assert [f.fd for f in frames] == [False, False, False, True]
    assert sorted(b.category for b in _bad(items)) == ["meta"] * 8 + ["unsupported"] * 2


def test_asc_decimal_relative(tmp_path: Path) -> None:
    path = tmp_path / "x.asc"
    path.write_text(
        ASC_TEXT.format(
            base="dec",
            mode="relative",
            id1="419368971x",
            id2="291",
            id3="2047x",
            data1="1 2 3 4 5 6 7 8",
            data2="10 255",
            t1="0.100000",
            t2="0.100000",
            t3="0.100000",
            t4="0.100000",
            t5="0.100000",
            t6="0.100000",
            t7="0.100000",
        )
    )
    frames = _frames(list(iter_log(path, fmt="asc")))
    assert [(f.can_id, f.data) for f in frames[:2]] == [
        (0x18FF100B, bytes(range(1, 9))),
        (0x123, b"\x0a\xff"),
    ]
    assert [f.t for f in frames] == pytest.approx([0.1, 0.2, 0.5, 0.6])


TRC_V1 = {
    "1.0": "   1)      1841  0300  2  0A 0B\n   2)      1842  0008  4  ERROR 00 19 08 08\n"
    "   3)      1843  FFFFFFFF  4  00 00 00 04  BUSLIGHT\n   4)      1844  0100  3  RTR\n"
    "   5)      1845  18FF100B  1  0C\n",
    "1.1": ";$FILEVERSION=1.1\n;$STARTTIME=45244.92592592593\n"
    "   1)      1841.0  Rx  0300  2  0A 0B\n   2)      1842.0  Error  0008  4  00 19 08 08\n"
    "   3)      1843.0  Warng  FFFFFFFF  4  00 00 00 04  BUSLIGHT\n"
    "   4)      1844.0  Rx  0100  3  RTR\n   5)      1845.0  Tx  18FF100B  1  0C\n",
    "1.2": ";$FILEVERSION=1.2\n;$STARTTIME=45244.92592592593\n"
    "   1)      1841.0 1  Rx  0300  2  0A 0B\n"
    "   2)      1842.0 1  Error  0008  4  00 19 08 08\n"
    "   3)      1843.0 1  Warng  FFFFFFFF  4  00 00 00 04  BUSLIGHT\n"
    "   4)      1844.0 2  Rx  0100  3  RTR\n   5)      1845.0 2  Tx  18FF100B  1  0C\n",
    "1.3": ";$FILEVERSION=1.3\n;$STARTTIME=45244.92592592593\n"
    "   1)      1841.0 1  Rx  0300 -  2  0A 0B\n"
    "   2)      1842.0 1  Error  0008 -  4  00 19 08 08\n"
    "   3)      1843.0 1  Warng  FFFFFFFF -  4  00 00 00 04  BUSLIGHT\n"
    "   4)      1844.0 2  Rx  0100 -  3  RTR\n   5)      1845.0 2  Tx  18FF100B -  1  0C\n",
    "2.0": ";$FILEVERSION=2.0\n;$STARTTIME=45244.92592592593\n;$COLUMNS=N,O,T,I,d,l,D\n"
    "      1      1841.000 DT     0300 Rx 2  0A 0B\n"
    "      2      1842.000 ER     0008 Rx 4  00 19 08 08\n"
    "      3      1843.000 ST     - Rx 4  00 00 00 04\n      4      1844.000 RR     0100 Rx 3\n"
    "      5      1845.000 DT 18FF100B Tx 1  0C\n      6      1846.000 FD     0300 Rx 12  "
    + "00 " * 12
    + "\n",
}


@pytest.mark.parametrize("version", sorted(TRC_V1))
def test_trc_versions(tmp_path: Path, version: str) -> None:
    path = tmp_path / "x.trc"
    path.write_text(TRC_V1[version], newline="\r\n")
    assert detect_format(path) == "trc"
    items = list(iter_log(path))
    frames = _frames(items)
    start = 0.0 if version == "1.0" else T0
    assert [(f.can_id, f.extended, f.data) for f in frames] == [
        (0x300, False, b"\x0a\x0b"),
        (0x18FF100B, True, b"\x0c"),
    ]
    assert [f.t - start for f in frames] == pytest.approx([1.841, 1.845])
    reasons = [b.reason for b in _bad(items) if b.category != "meta" or "status" in b.reason]
    assert reasons[:3] == [
        "error frame (bus error report, not data)",
        "meta: TRC bus status warning" if version != "2.0" else "meta: TRC bus status event (ST)",
        "remote frame (carries no data)",
    ]


def test_forced_format_overrides_detection(tmp_path: Path) -> None:
    path = tmp_path / "x.log"
    path.write_text("(1.000000) can0 123#01\n")
    items = list(iter_log(path, fmt="asc"))
    assert len(items) == 1 and isinstance(items[0], BadLine)
    assert isinstance(next(iter_log(path, fmt="candump")), Frame)


def test_unknown_format_and_missing_file_fail_at_once(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown log format"):
        iter_log(tmp_path / "x.log", fmt="mf4")
    with pytest.raises(FileNotFoundError):
        iter_log(tmp_path / "missing.log")
    with pytest.raises(FileNotFoundError):
        iter_log(tmp_path / "missing.log", fmt="candump")


def test_formats_listing_is_complete() -> None:
    assert list(FORMATS) == [
        "candump",
        "candump-screen",
        "candump-screen-delta",
        "asc",
        "blf",
        "trc",
        "csv",
        "sqlite",
    ]
    assert all(f.description and f.name == name for name, f in FORMATS.items())


def test_damaged_blf_ends_with_a_bad_record(tmp_path: Path) -> None:
    path = _write(tmp_path, "blf")
    blob = path.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(blob[:200])
    items = list(iter_log(cut))
    assert items and isinstance(items[-1], BadLine)
    garbage = tmp_path / "garbage.blf"
    garbage.write_bytes(b"LOGG" + bytes(range(256)) * 10)
    items = list(iter_log(garbage))
    assert len(items) == 1 and isinstance(items[0], BadLine) and "BLF" in items[0].reason


def test_sqlite_without_messages_table(tmp_path: Path) -> None:
    import sqlite3

    path = tmp_path / "empty.db"
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE other (x)")
    db.commit()
    db.close()
    assert detect_format(path) == "sqlite"
    items = list(iter_log(path))
    assert len(items) == 1 and isinstance(items[0], BadLine) and "messages" in items[0].reason


def test_asc_first_frame_after_a_short_header_is_kept(tmp_path: Path) -> None:
    # python-can's ASCReader swallows this frame (its header scan eats the line)
    path = tmp_path / "short.asc"
    path.write_text(
        "date Sat Dec 12 06:17:47.123 am 2026\nbase hex  timestamps absolute\n"
        "   0.050000 1  123             Rx   d 1 02\n"
    )
    assert list(can.ASCReader(path)) == []
    frames = _frames(list(iter_log(path)))
    assert [(f.t, f.can_id, f.data) for f in frames] == [(0.05, 0x123, b"\x02")]


def test_trc_version_1_0_from_python_can(tmp_path: Path) -> None:
    from can.io.trc import TRCFileVersion

    path = tmp_path / "v10.bin"
    writer = can.TRCWriter(path)
    writer.file_version = TRCFileVersion.V1_0
    for msg in _messages()[:4]:
        writer.on_message_received(msg)
    writer.stop()
    assert detect_format(path) == "trc"
    ours = [(round(f.t, 6), f.can_id, f.data) for f in _frames(list(iter_log(path)))]
    theirs = [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data)) for m in can.TRCReader(path)]
    assert ours == theirs and len(ours) == 4


def test_a_perfectly_periodic_delta_log_is_still_delta(tmp_path: Path) -> None:
    path = tmp_path / "periodic.txt"
    path.write_text("".join(" (000.010000)  can0  123   [1]  01\n" for _ in range(20)))
    assert detect_format(path) == "candump-screen-delta"
    frames = _frames(list(iter_log(path)))
    assert frames[-1].t == pytest.approx(0.2)


def test_trc_1_2_and_1_3_keep_their_bus_numbers(tmp_path: Path) -> None:
    # python-can knows 1.3 (bus, direction, '-') but not 1.2 (no '-')
    for version in ("1.2", "1.3"):
        path = tmp_path / f"{version}.trc"
        path.write_text(TRC_V1[version])
        assert [f.channel for f in _frames(list(iter_log(path)))] == ["1", "2"]


def test_csv_without_column_line_keeps_its_first_frame(tmp_path: Path) -> None:
    # python-can's CSVReader skips a file's first line unread, whatever it is
    path = tmp_path / "x.csv"
    path.write_text("1.5,0x123,0,0,0,1,AQ==\n2.5,0x124,0,0,0,1,Ag==\n")
    assert len(list(can.CSVReader(path))) == 1
    frames = _frames(list(iter_log(path, fmt="csv")))
    assert [(f.t, f.can_id, f.data) for f in frames] == [
        (1.5, 0x123, b"\x01"),
        (2.5, 0x124, b"\x02"),
    ]


@pytest.mark.parametrize(
    "fmt, line, why",
    [
        # python-can reads any word where the 'd' stands: here the DLC would be 0xD, the data shift
        ("asc", "   0.010000 1  123  Rx  _e d 2 01 02", "unknown ASC frame kind '_e'"),
        # python-can's b64decode drops the '$' and gives two bytes
        ("csv", "1.5,0x123,0,0,0,2,A$QI=", "bad base64 data"),
        # python-can takes any flag but '1' as 0: an error frame would pass as data
        ("csv", "1.5,0x123,0,0,E,2,AQI=", "flags must be 0 or 1"),
    ],
)
def test_fields_python_can_reads_leniently_are_bad_lines(
    tmp_path: Path, fmt: str, line: str, why: str
) -> None:
    path = tmp_path / "x.log"
    path.write_text(line + "\n")
    items = list(iter_log(path, fmt=fmt))
    assert len(items) == 1 and isinstance(items[0], BadLine)
    assert why in items[0].reason and items[0].category == "malformed"
