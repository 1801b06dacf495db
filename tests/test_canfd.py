"""CAN FD frames: decoded as the messages their DBC declares CAN FD, and as nothing else.

A simulated drive is re-encoded so that its wheel speeds travel in a 16-byte CAN FD
message and its pressures in an 8-byte one (both ``VFrameFormat`` =
``ExtendedCAN_FD``), the candump way (``id##<flags><data>``). Replayed with a DBC
that declares them, the estimates are the original drive's. A CAN FD frame on a
classic message's id, or a classic frame on a CAN FD message's id, is counted as
``fd_mismatch`` and never decoded.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from apest.config import BUILTIN_DBC, load_config
from apest.engine import Engine
from apest.io.frames import format_line, parse_line
from apest.replay.bulk import fast_replay_log
from apest.replay.streaming import replay_log
from apest.sim.output import write_outputs

SPEEDS, PRESSURES = 0x18FF100B, 0x18FF110B
SPEEDS_FD, PRESSURES_FD = 0x18FF140B, 0x18FF150B

FD_DBC = """VERSION ""

NS_ :

BS_:

BU_: EBS

BO_ {speeds} EBS_WheelSpeedsFD: 16 EBS
 SG_ SpeedFL : 0|16@1+ (0.00390625,0) [0|250.99609375] "km/h" Vector__XXX
 SG_ SpeedFR : 16|16@1+ (0.00390625,0) [0|250.99609375] "km/h" Vector__XXX
 SG_ SpeedRL : 32|16@1+ (0.00390625,0) [0|250.99609375] "km/h" Vector__XXX
 SG_ SpeedRR : 48|16@1+ (0.00390625,0) [0|250.99609375] "km/h" Vector__XXX
 SG_ Counter : 64|8@1+ (1,0) [0|255] "" Vector__XXX

BO_ {pressures} EBS_PressuresFD: 8 EBS
 SG_ PresFL : 0|16@1+ (0.001,0) [0|64.255] "bar" Vector__XXX
 SG_ PresFR : 16|16@1+ (0.001,0) [0|64.255] "bar" Vector__XXX
 SG_ PresRL : 32|16@1+ (0.001,0) [0|64.255] "bar" Vector__XXX
 SG_ PresRR : 48|16@1+ (0.001,0) [0|64.255] "bar" Vector__XXX

BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG","reserved",\
"reserved","reserved","reserved","reserved","reserved","reserved","reserved","reserved",\
"reserved","StandardCAN_FD","ExtendedCAN_FD";
BA_DEF_DEF_ "VFrameFormat" "StandardCAN";
BA_ "VFrameFormat" BO_ {speeds} 15;
BA_ "VFrameFormat" BO_ {pressures} 15;
""".format(speeds=SPEEDS_FD | 0x80000000, pressures=PRESSURES_FD | 0x80000000)


def fd_config(tmp: Path) -> Path:
    (tmp / "fd.dbc").write_text(FD_DBC)
    wheels = "".join(
        f'[wheels.{w}]\nspeed = "EBS_WheelSpeedsFD.Speed{w}"\n'
        f'pressure = "EBS_PressuresFD.Pres{w}"\n'
        for w in ("FL", "FR", "RL", "RR")
    )
    path = tmp / "fd.toml"
    path.write_text(f'[can]\ndbc = ["{BUILTIN_DBC}", "fd.dbc"]\n{wheels}')
    return path


def to_fd(src: Path, dst: Path) -> None:
    """The drive with its speed and pressure frames moved into the CAN FD messages."""
    with src.open() as fh, dst.open("w") as out:
        for n, line in enumerate(fh):
            f = parse_line(line)
            if f.can_id == SPEEDS:
                data, ident = f.data + bytes([n & 0xFF]) + bytes(7), SPEEDS_FD
            elif f.can_id == PRESSURES:
                data, ident = f.data, PRESSURES_FD
            else:
                out.write(line)
                continue
            out.write(format_line(f.t, f.channel, ident, data, fd=True) + "\n")


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    tmp = tmp_path_factory.mktemp("canfd")
    classic = tmp / "classic.log"
    write_outputs("all_wheels_flat", 2, classic, tmp / "truth.json", 120.0)
    fd = tmp / "fd.log"
    to_fd(classic, fd)
    return classic, fd, fd_config(tmp)


def outcome(report: dict[str, object]) -> dict[str, object]:
    wheels = report["wheels"]
    assert isinstance(wheels, dict)
    return {w: (v["estimate_bar"], len(v["observations"])) for w, v in wheels.items()}


def test_the_decoder_knows_which_messages_are_can_fd(drives: tuple[Path, Path, Path]) -> None:
    decoder = Engine(load_config(drives[2])).decoder
    for ident, fd in ((SPEEDS_FD, True), (PRESSURES_FD, True), (0x18FF120B, False)):
        dec = decoder.lookup(ident, True)
        assert dec is not None and dec.fd is fd


def test_a_drive_in_can_fd_frames_gives_the_classic_drive_s_estimates(
    drives: tuple[Path, Path, Path],
) -> None:
    classic, fd, cfg = drives
    ref = replay_log(classic, load_config()).report
    streaming = replay_log(fd, load_config(cfg)).report
    assert streaming["decode"]["fd_mismatch"] == 0
    assert streaming["decode"]["decoded"] == ref["decode"]["decoded"]
    assert outcome(streaming) == outcome(ref)
    assert sum(n for _, n in outcome(ref).values()) > 0  # type: ignore[misc]
    # the 16-byte message takes the frame-by-frame path; the result is the same
    assert fast_replay_log(fd, load_config(cfg)).report == streaming


def test_fd_frames_of_a_classic_message_are_counted_and_never_decoded(
    drives: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    """The classic drive with every pressure frame sent as CAN FD: the pressures never
    arrive (fd_mismatch), so no wheel observes; bulk and streaming agree."""
    classic = drives[0]
    odd = tmp_path / "odd.log"
    with classic.open() as fh, odd.open("w") as out:
        for line in fh:
            f = parse_line(line)
            fd = f.can_id == PRESSURES
            out.write(format_line(f.t, f.channel, f.can_id, f.data, fd=fd) + "\n")
    config = load_config()
    report = replay_log(odd, config).report
    assert report["decode"]["fd_mismatch"] == 12_000  # 100 Hz for 120 s
    assert all(not w["observations"] for w in report["wheels"].values())
    assert fast_replay_log(odd, config).report == report


def test_classic_frames_of_an_fd_message_are_counted(
    drives: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    _, fd, cfg = drives
    odd = tmp_path / "odd.log"
    lines = fd.read_text().splitlines()
    odd.write_text("\n".join(line.replace("##0", "#", 1) for line in lines) + "\n")
    report = replay_log(odd, load_config(cfg)).report
    assert report["decode"]["fd_mismatch"] == 12_000  # the 8-byte pressures, 100 Hz, 120 s
    assert report["bad_lines"] == 12_000  # 16 bytes cannot be a classic frame at all
