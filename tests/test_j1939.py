"""dbc/j1939.dbc and the j1939 preset: J1939 positions, no-value codes, and a J1939 drive
replayed through ``python -m apest replay`` gives the same report as the apest layout."""

from __future__ import annotations

import gzip
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from apest.config import DATA_DIR, parse_config
from apest.core.estimator import Estimator
from apest.io.codec import InputDecoder, compile_signal, j1939_pgn
from apest.io.frames import Frame, format_line
from apest.io.logformats import iter_log

ROOT = Path(__file__).resolve().parents[1]
J1939_DBC = ROOT / "dbc" / "j1939.dbc"
APEST_DBC = ROOT / "dbc" / "apest.dbc"
PRESET = ROOT / "apest" / "data" / "presets" / "j1939.toml"
DB = cantools.database.load_file(str(J1939_DBC), strict=True)
NA = float("nan")

# (message, PGN, default priority, sender) from the J1939 application layer
MESSAGES = [
    ("HRW", 65134, 2, 0x0B),
    ("EBC2", 65215, 6, 0x0B),
    ("EBC1", 61441, 6, 0x0B),
    ("CCVS1", 65265, 6, 0x00),
    ("EEC1", 61444, 3, 0x00),
    ("EEC2", 61443, 3, 0x00),
    ("ERC1", 61440, 6, 0x10),
    ("SSI", 61459, 3, 0x00),
    ("EBS_BrakePressures", 0xFF11, 6, 0x0B),
]

# (message, signal, J1939 start byte (1-based), start bit (1-based), length, scale, offset)
POSITIONS = [
    ("HRW", "FrontAxleLeftWheelSpeed", 1, 1, 16, 1 / 256, 0),
    ("HRW", "FrontAxleRightWheelSpeed", 3, 1, 16, 1 / 256, 0),
    ("HRW", "RearAxleLeftWheelSpeed", 5, 1, 16, 1 / 256, 0),
    ("HRW", "RearAxleRightWheelSpeed", 7, 1, 16, 1 / 256, 0),
    ("EBC2", "FrontAxleSpeed", 1, 1, 16, 1 / 256, 0),
    ("EBC2", "RelativeSpeedFrontAxleLeftWheel", 3, 1, 8, 1 / 16, -7.8125),
    ("EBC2", "RelativeSpeedRearAxle2RightWheel", 8, 1, 8, 1 / 16, -7.8125),
    ("EBC1", "AbsActive", 1, 5, 2, 1, 0),
    ("EBC1", "EbsBrakeSwitch", 1, 7, 2, 1, 0),
    ("EBC1", "BrakePedalPosition", 2, 1, 8, 0.4, 0),
    ("EBC1", "EngineRetarderSelection", 5, 1, 8, 0.4, 0),
    ("CCVS1", "WheelBasedVehicleSpeed", 2, 1, 16, 1 / 256, 0),
    ("CCVS1", "BrakeSwitch", 4, 5, 2, 1, 0),
    ("CCVS1", "ClutchSwitch", 4, 7, 2, 1, 0),
    ("EEC1", "EngineTorqueMode", 1, 1, 4, 1, 0),
    ("EEC1", "DriversDemandEnginePercentTorque", 2, 1, 8, 1, -125),
    ("EEC1", "ActualEnginePercentTorque", 3, 1, 8, 1, -125),
    ("EEC1", "EngineSpeed", 4, 1, 16, 0.125, 0),
    ("EEC2", "AcceleratorPedalPosition1", 2, 1, 8, 0.4, 0),
    ("ERC1", "RetarderTorqueMode", 1, 1, 4, 1, 0),
    ("ERC1", "ActualRetarderPercentTorque", 2, 1, 8, 1, -125),
    ("ERC1", "RetarderRequestingBrakeLight", 4, 3, 2, 1, 0),
    ("SSI", "RoadSlope", 1, 1, 16, 0.002 * math.pi / 180 * 100, -64 * math.pi / 180 * 100),
    ("SSI", "PitchAngleFigureOfMerit", 7, 1, 2, 1, 0),
]


@pytest.mark.parametrize(("name", "pgn", "priority", "sa"), MESSAGES)
def test_message_ids_carry_pgn_priority_and_sender(
    name: str, pgn: int, priority: int, sa: int
) -> None:
    msg = DB.get_message_by_name(name)
    assert msg.is_extended_frame and msg.length == 8
    assert j1939_pgn(msg.frame_id) == pgn
    assert msg.frame_id >> 26 == priority
    assert msg.frame_id & 0xFF == sa
    assert msg.cycle_time and msg.comment


@pytest.mark.parametrize(("name", "signal", "byte", "bit", "length", "scale", "offset"), POSITIONS)
def test_signal_positions_follow_j1939(
    name: str, signal: str, byte: int, bit: int, length: int, scale: float, offset: float
) -> None:
    sig = DB.get_message_by_name(name).get_signal_by_name(signal)
    assert sig.byte_order == "little_endian" and not sig.is_signed
    assert sig.start == (byte - 1) * 8 + (bit - 1)
    assert sig.length == length
    assert sig.scale == pytest.approx(scale, rel=1e-12)
    assert sig.offset == pytest.approx(offset, rel=1e-12)


def test_no_signal_range_rejects_a_valid_j1939_value() -> None:
    # the decoder counts values outside [min, max] as errors: the range must reach the
    # largest valid raw value (0xFAFF, 0xFA, state 1)
    for msg in DB.messages:
        for sig in msg.signals:
            top = {2: 1, 4: 13}.get(
                sig.length,
                0xFA << (sig.length - 8) | ((1 << (sig.length - 8)) - 1)
                if sig.length >= 8
                else (1 << sig.length) - 1,
            )
            lowest = sig.offset
            highest = top * sig.scale + sig.offset
            assert sig.minimum <= lowest + 1e-9, (msg.name, sig.name)
            assert sig.maximum >= highest - 1e-6, (msg.name, sig.name, sig.maximum, highest)


def _decode(name: str, signal: str, data: bytes) -> float:
    sig = compile_signal(DB.get_message_by_name(name).get_signal_by_name(signal))
    return sig.decode(int.from_bytes(data, "little"))


def test_decoding_j1939_frames_by_hand() -> None:
    hrw = bytes([0x00, 0x20, 0x80, 0x20, 0x00, 0xFB, 0xFF, 0xFF])
    assert _decode("HRW", "FrontAxleLeftWheelSpeed", hrw) == 32.0
    assert _decode("HRW", "FrontAxleRightWheelSpeed", hrw) == 32.5
    assert math.isnan(_decode("HRW", "RearAxleLeftWheelSpeed", hrw))  # 0xFB00: error code
    assert math.isnan(_decode("HRW", "RearAxleRightWheelSpeed", hrw))  # 0xFFFF: not available
    ebc1 = bytes([0b11_01_00_00, 0x64, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF])
    assert _decode("EBC1", "AbsActive", ebc1) == 1.0
    assert math.isnan(_decode("EBC1", "EbsBrakeSwitch", ebc1))  # state 3
    assert _decode("EBC1", "BrakePedalPosition", ebc1) == pytest.approx(40.0)
    ccvs = bytes([0xFF, 0x00, 0x32, 0b01_00_11_11, 0xFF, 0xFF, 0xFF, 0xFF])
    assert _decode("CCVS1", "WheelBasedVehicleSpeed", ccvs) == 50.0
    assert _decode("CCVS1", "BrakeSwitch", ccvs) == 0.0
    assert _decode("CCVS1", "ClutchSwitch", ccvs) == 1.0
    erc1 = bytes([0xF0, 125 - 40, 0xFF, 0b11_11_01_11, 0xFF, 0xFF, 0xFF, 0xFF])
    assert _decode("ERC1", "ActualRetarderPercentTorque", erc1) == -40.0
    assert _decode("ERC1", "RetarderRequestingBrakeLight", erc1) == 1.0
    assert _decode("ERC1", "RetarderTorqueMode", erc1) == 0.0
    pitch = round((5.0 + 64) / 0.002)  # 5 degrees nose up
    ssi = pitch.to_bytes(2, "little") + bytes([0xFF] * 6)
    assert _decode("SSI", "RoadSlope", ssi) == pytest.approx(
        100 * math.tan(math.radians(5)), rel=0.003
    )
    flat = round(64 / 0.002).to_bytes(2, "little") + bytes(6)
    assert _decode("SSI", "RoadSlope", flat) == pytest.approx(0.0, abs=1e-9)


# -- the preset --------------------------------------------------------------------------


def _preset_config(tmp_path: Path, extra: str = "") -> Any:
    # the preset names "j1939.dbc" in apest's data; point at the repo's copy explicitly
    text = f'preset = "j1939"\n[can]\ndbc = "{J1939_DBC}"\n{extra}'
    return parse_config(text, source="test", base_dir=tmp_path)


def test_preset_maps_every_reference_onto_the_dbc(tmp_path: Path) -> None:
    cfg = _preset_config(tmp_path)
    assert cfg.can.match == "pgn" and cfg.can.source_address == -1
    assert cfg.can.output_source_address == 0x80
    assert cfg.estimator.stale_after_s >= 0.25  # 100 ms messages must not go stale
    assert {w: (c.axle, c.side) for w, c in cfg.wheels.items()} == {
        "FL": (1, "left"),
        "FR": (1, "right"),
        "RL": (2, "left"),
        "RR": (2, "right"),
    }
    est = Estimator(cfg.estimator)
    dec = InputDecoder(cfg, est.store.index)  # raises ConfigError on a bad reference
    used = {ref.partition(".")[0] for ref in cfg.inputs.values() if ref}
    assert used == {"EBC1", "EEC2", "CCVS1", "ERC1", "SSI"}
    assert set(dec.seen) == used | {"HRW", "EBS_BrakePressures"}


def test_preset_matches_pgn_whatever_priority_and_sender(tmp_path: Path) -> None:
    cfg = _preset_config(tmp_path)
    est = Estimator(cfg.estimator)
    dec = InputDecoder(cfg, est.store.index)
    values, times = est.store.values, est.store.times
    speeds = bytes([0x00, 0x20] * 4)
    for can_id in (0x08FE6E0B, 0x0CFE6E0B, 0x18FE6E33):
        assert dec.decode(can_id, speeds, 1.0, values, times) is None
    assert values[est.store.index["speed_FL"]] == 32.0
    assert dec.decode(0x18FEEE00, bytes(8), 1.0, values, times) == "unknown_id"


def test_preset_is_packaged_with_its_dbc() -> None:
    packaged = DATA_DIR / "j1939.dbc"  # the project's own file: missing is a failure
    assert packaged.is_file(), f"{packaged} (a link to dbc/j1939.dbc) is missing"
    assert packaged.read_bytes() == J1939_DBC.read_bytes()
    cfg = parse_config('preset = "j1939"\n', source="test", base_dir=Path("/nonexistent"))
    assert cfg.dbc_path().resolve() == J1939_DBC.resolve()


# -- a J1939 drive through the replay command line ---------------------------------------

APEST = cantools.database.load_file(str(APEST_DBC))


def _pack(msg_name: str, values: dict[str, float]) -> bytes:
    """A J1939 frame: unused bits and unset signals all ones, the given values rounded."""
    msg = DB.get_message_by_name(msg_name)
    bits = (1 << 64) - 1
    for name, value in values.items():
        sig = msg.get_signal_by_name(name)
        raw = round((value - sig.offset) / sig.scale)
        mask = ((1 << sig.length) - 1) << sig.start
        bits = (bits & ~mask) | (raw << sig.start)
    return bits.to_bytes(8, "little")


def _to_j1939(src: Path, dst: Path, slow_every: int = 10) -> int:
    """Translate a log in the apest layout into J1939 frames, at J1939-like rates."""
    by_id = {m.frame_id: m for m in APEST.messages}
    n_driver = 0
    out: list[str] = []
    for f in iter_log(src):
        assert isinstance(f, Frame)
        msg = by_id[f.can_id]
        v = msg.decode(f.data, decode_choices=False)
        if msg.name == "EBS_WheelSpeeds":
            hrw = {
                "FrontAxleLeftWheelSpeed": v["WheelSpeedFL"],
                "FrontAxleRightWheelSpeed": v["WheelSpeedFR"],
                "RearAxleLeftWheelSpeed": v["WheelSpeedRL"],
                "RearAxleRightWheelSpeed": v["WheelSpeedRR"],
            }
            # priority 3 instead of the default 2: PGN matching must not care
            out.append(format_line(f.t, "can0", 0x0CFE6E0B, _pack("HRW", hrw)))
        elif msg.name == "EBS_BrakePressures":
            out.append(format_line(f.t, "can0", 0x18FF110B, f.data))
        elif msg.name == "EBS_Driver":
            n_driver += 1
            if (n_driver - 1) % slow_every:
                continue  # 100 ms messages
            ebc1 = {"AbsActive": v["AbsActive"], "BrakePedalPosition": v["BrakePedalPosition"]}
            ccvs = {
                "BrakeSwitch": v["BrakeSwitch"],
                "ClutchSwitch": v["ClutchOpen"],
                "WheelBasedVehicleSpeed": 50.0,
            }
            erc1 = {
                "RetarderRequestingBrakeLight": v["RetarderActive"],
                "ActualRetarderPercentTorque": -30.0 if v["RetarderActive"] else 0.0,
                "RetarderTorqueMode": 0,
            }
            eec2 = {"AcceleratorPedalPosition1": v["AcceleratorPedalPosition"]}
            out.append(format_line(f.t, "can0", 0x18F0010B, _pack("EBC1", ebc1)))
            out.append(format_line(f.t + 1e-4, "can0", 0x18FEF100, _pack("CCVS1", ccvs)))
            out.append(format_line(f.t + 2e-4, "can0", 0x18F00010, _pack("ERC1", erc1)))
            out.append(format_line(f.t + 3e-4, "can0", 0x0CF00300, _pack("EEC2", eec2)))
            # unrelated J1939 traffic: engine temperature, a DM1
            out.append(format_line(f.t + 4e-4, "can0", 0x18FEEE00, bytes(8)))
            out.append(format_line(f.t + 5e-4, "can0", 0x18FECA00, bytes([0xFF] * 8)))
        elif msg.name == "EBS_Vehicle":
            ssi = {"RoadSlope": v["RoadSlope"], "PitchAngleFigureOfMerit": 0}
            out.append(format_line(f.t, "can0", 0x0CF013E2, _pack("SSI", ssi)))
    dst.write_text("\n".join(out) + "\n")
    return len(out)


def _replay(log: Path, report: Path, config: Path | None = None) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "apest", "replay", str(log), "--json", str(report), "-q"]
    if config is not None:
        cmd += ["--config", str(config)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(report.read_text())


def _outcome(report: dict[str, Any]) -> dict[str, Any]:
    return {
        w: (
            r["estimate_bar"],
            r["state"],
            [round(o["pressure_bar"], 6) for o in r["observations"]],
            [e["reason"] for e in r["rejected_events"]],
            [e["t"] for e in r["rejected_events"]],
        )
        for w, r in report["wheels"].items()
    }


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    import synthlog  # tests/ helper

    tmp = tmp_path_factory.mktemp("j1939")
    apest_log, j1939_log = tmp / "apest.log", tmp / "j1939.log"
    # event 2 has the retarder on: both layouts must reject it for that reason
    synthlog.write(apest_log, synthlog.Drive(events=4, flags={2: ("RetarderActive", 1)}))
    lines = _to_j1939(apest_log, j1939_log)
    config = tmp / "truck.toml"
    config.write_text(f'preset = "j1939"\n\n[can]\ndbc = "{J1939_DBC}"\n')
    return {"tmp": tmp, "apest": apest_log, "j1939": j1939_log, "config": config, "lines": lines}


def test_j1939_drive_gives_the_same_report_as_the_apest_layout(drive: dict[str, Any]) -> None:
    tmp = drive["tmp"]
    ours = _replay(drive["j1939"], tmp / "j.json", drive["config"])
    # J1939 has no wheel torque or torque loss (the preset leaves them unset), so the
    # apest layout is replayed without them too: the same inputs, the same report
    same_inputs = tmp / "no_torque.toml"
    same_inputs.write_text('[inputs]\nwheel_torque = ""\ntorque_loss = ""\n')
    ref = _replay(drive["apest"], tmp / "a.json", same_inputs)
    assert ours["bad_lines"] == 0
    assert ours["never_seen_messages"] == []
    assert ours["decode"]["unknown_id"] > 0  # the unrelated traffic was there and ignored
    assert ours["decode"]["out_of_range"] == 0 and ours["decode"]["short_dlc"] == 0
    assert _outcome(ours) == _outcome(ref)
    reasons = {r for w in _outcome(ours).values() for r in w[3]}
    assert "retarder_active" in reasons


def test_j1939_drive_from_a_gzipped_asc_file(drive: dict[str, Any]) -> None:
    # the same J1939 frames, logged by a Vector tool instead of candump, then gzipped
    tmp = drive["tmp"]
    asc = tmp / "j1939.asc"
    writer = can.ASCWriter(asc)
    for f in iter_log(drive["j1939"]):
        assert isinstance(f, Frame)
        writer.on_message_received(
            can.Message(
                timestamp=f.t, arbitration_id=f.can_id, is_extended_id=True, data=f.data, channel=0
            )
        )
    writer.stop()
    packed = tmp / "j1939-asc.log"  # no hint in the name
    packed.write_bytes(gzip.compress(asc.read_bytes()))
    ours = _replay(packed, tmp / "asc.json", drive["config"])
    ref = _replay(drive["j1939"], tmp / "j2.json", drive["config"])
    assert ours["frames"] == ref["frames"] == drive["lines"]
    # ASC keeps seconds since the start: event times shift, outcomes do not
    assert {w: v[:4] for w, v in _outcome(ours).items()} == {
        w: v[:4] for w, v in _outcome(ref).items()
    }


# -- which DBCs the J1939 codes apply to ------------------------------------------------


def test_a_copy_of_the_j1939_dbc_keeps_the_j1939_codes(tmp_path: Path) -> None:
    """docs/j1939.md asks for a copy of dbc/j1939.dbc with the EBS's message added: every id
    of it is 29-bit, so its no-value codes stay J1939's, with either match."""
    copy = tmp_path / "my_truck.dbc"
    copy.write_bytes(J1939_DBC.read_bytes())
    for match in ("id", "pgn"):
        cfg = parse_config(f'preset = "j1939"\n[can]\ndbc = "{copy}"\nmatch = "{match}"\n')
        est = Estimator(cfg.estimator, [n for n, r in cfg.inputs.items() if r])
        dec = InputDecoder(cfg, est.store.index)
        speeds = (0xFB00).to_bytes(2, "little") + (32 * 256).to_bytes(2, "little") + bytes(4)
        assert dec.decode(0x08FE6E0B, speeds, 1.0, est.store.values, est.store.times) is None
        assert math.isnan(est.store.values[est.store.index["speed_FL"]])
        assert est.store.values[est.store.index["speed_FR"]] == 32.0
        assert dec.counters.missing_values == 1 and dec.counters.out_of_range == 0


def test_a_dbc_with_11_bit_ids_does_not_get_the_j1939_codes(tmp_path: Path) -> None:
    """A gateway's DBC, not declared J1939, with the HRW message on an 11-bit id: its [min,
    max] decides there, not J1939's codes (0xFB00 is above the DBC's 250.996 km/h: out of
    range, counted as an error)."""
    text = J1939_DBC.read_text(encoding="latin-1").replace("BO_ 2298375691 HRW:", "BO_ 1200 HRW:")
    text = text.replace('BA_ "ProtocolType" "J1939";', "").replace('"J1939PG";', '"StandardCAN";')
    assert "J1939PG;" not in text
    (tmp_path / "gateway.dbc").write_text(text, encoding="latin-1")
    cfg = parse_config(
        f'preset = "j1939"\n[can]\ndbc = "{tmp_path / "gateway.dbc"}"\nmatch = "id"\n'
    )
    est = Estimator(cfg.estimator, [n for n, r in cfg.inputs.items() if r])
    dec = InputDecoder(cfg, est.store.index)
    speeds = (0xFAFF).to_bytes(2, "little") + bytes(6)
    assert dec.decode(1200, speeds, 1.0, est.store.values, est.store.times, False) is None
    assert est.store.values[est.store.index["speed_FL"]] == 0xFAFF / 256
    assert dec.decode(1200, bytes(8), 1.0, est.store.values, est.store.times, True) == "unknown_id"
    over = (0xFB00).to_bytes(2, "little") + bytes(6)
    assert dec.decode(1200, over, 2.0, est.store.values, est.store.times, False) == "out_of_range"
    assert dec.counters.out_of_range == 1 and dec.counters.missing_values == 0
