"""Frames <-> values: J1939 no-value codes, counters, PGN matching, the output encoder."""

from __future__ import annotations

import math
from pathlib import Path

import cantools
import pytest

from apest.config import BUILTIN_DBC, Config, ConfigError, load_config, parse_config
from apest.core.estimator import Estimator
from apest.engine import Engine
from apest.io.codec import (
    InputDecoder,
    OutputEncoder,
    compile_signal,
    j1939_pgn,
    load_dbc,
)

DB = cantools.database.load_file(str(BUILTIN_DBC))
SPEEDS, PRESSURES = 0x18FF100B, 0x18FF110B
DRIVER, VEHICLE = 0x18FF120B, 0x18FF130B


def _sig(msg: str, sig: str):
    return compile_signal(DB.get_message_by_name(msg).get_signal_by_name(sig))


def _frame(raw: int, start: int) -> int:
    return raw << start


def _decoder(config: Config | None = None) -> tuple[InputDecoder, Estimator]:
    cfg = config or load_config()
    est = Estimator(cfg.estimator)
    return InputDecoder(cfg, est.store.index), est


def _decode(dec: InputDecoder, est: Estimator, can_id: int, data: bytes, t: float = 1.0):
    return dec.decode(can_id, data, t, est.store.values, est.store.times)


def _value(est: Estimator, name: str) -> float:
    return est.store.values[est.store.index[name]]


# -- no-value codes --------------------------------------------------------------------


@pytest.mark.parametrize(
    "msg,sig,start,raw,expected",
    [
        # unsigned 16-bit: 0xFB00 and up are no value
        ("EBS_WheelSpeeds", "WheelSpeedFR", 16, 0xFAFF, 0xFAFF / 256),
        ("EBS_WheelSpeeds", "WheelSpeedFR", 16, 0xFB00, None),
        ("EBS_WheelSpeeds", "WheelSpeedFR", 16, 0xFE00, None),
        ("EBS_WheelSpeeds", "WheelSpeedFR", 16, 0xFFFF, None),
        ("EBS_BrakePressures", "BrakePressureRR", 48, 0xFAFF, 64.255),
        ("EBS_BrakePressures", "BrakePressureRR", 48, 0xFB00, None),
        ("EBS_Vehicle", "TorqueLoss", 32, 0xFB00, None),
        # 8-bit: 0xFB and up
        ("EBS_Driver", "AcceleratorPedalPosition", 8, 0xFA, 100.0),
        ("EBS_Driver", "AcceleratorPedalPosition", 8, 0xFB, None),
        ("EBS_Driver", "BrakePedalPosition", 0, 0xFF, None),
        # 2-bit states: 2 error, 3 not available
        ("EBS_Driver", "AbsActive", 18, 0, 0.0),
        ("EBS_Driver", "AbsActive", 18, 1, 1.0),
        ("EBS_Driver", "AbsActive", 18, 2, None),
        ("EBS_Driver", "AbsActive", 18, 3, None),
        ("EBS_Driver", "ClutchOpen", 24, 3, None),
        # signed 16-bit: 0x7FFF only
        ("EBS_Vehicle", "RoadSlope", 0, 0x7FFF, None),
        ("EBS_Vehicle", "RoadSlope", 0, 0x7FFE, 327.66),
        ("EBS_Vehicle", "WheelTorque", 16, 0x7FFF, None),
        # 4-bit states: 14, 15
        ("APEST_EstimateFL", "EstimateState", 56, 13, 13.0),
        ("APEST_EstimateFL", "EstimateState", 56, 14, None),
        ("APEST_EstimateFL", "EstimateState", 56, 15, None),
    ],
)
def test_no_value_codes(msg: str, sig: str, start: int, raw: int, expected: float | None) -> None:
    s = _sig(msg, sig)
    # every other bit set: unused and neighbouring bits must not leak in
    frame = ((1 << 64) - 1) & ~(((1 << s.length) - 1) << start) | _frame(raw, start)
    v = s.decode(frame)
    if expected is None:
        assert math.isnan(v)
        assert s.in_range(frame)  # a no-value code is not out of range
    else:
        assert v == pytest.approx(expected)


@pytest.mark.parametrize(
    "sig,start,raw,expected",
    [
        ("RoadSlope", 0, 0x8000, -327.68),
        ("RoadSlope", 0, 0xFF38, -2.0),
        ("RoadSlope", 0, 0xFFFF, -0.01),
        ("WheelTorque", 16, 0xFFFE, -4.0),
        ("WheelTorque", 16, 0x8000, -65536.0),
    ],
)
def test_bug_negative_signed_values_decode_as_no_value(
    sig: str, start: int, raw: int, expected: float
) -> None:
    # BUG (codec.py CompiledSignal.decode/in_range): the signed 16-bit no-value code
    # 0x7FFF is compared with the *unsigned* raw value before the sign is applied,
    # so every negative RoadSlope (downhill) and WheelTorque (engine braking),
    # raw 0x8000..0xFFFF, decodes to NaN and is counted as a missing value.
    s = _sig("EBS_Vehicle", sig)
    assert s.decode(_frame(raw, start)) == pytest.approx(expected)
    dec, est = _decoder()
    assert _decode(dec, est, VEHICLE, _frame(raw, start).to_bytes(8, "little")) is None
    name = "road_slope" if sig == "RoadSlope" else "wheel_torque"
    assert _value(est, name) == pytest.approx(expected)
    assert dec.counters.missing_values == 0


def test_big_endian_signals_decode_as_cantools_does() -> None:
    db = cantools.database.load_string(
        'VERSION ""\nBU_: A\nBO_ 2566852619 M: 8 A\n SG_ S : 7|16@0+ (1,0) [0|100] "" A\n'
    )
    msg = db.messages[0]
    sig = compile_signal(msg.signals[0], msg)
    data = bytes([0x00, 0x2A]) + bytes(6)  # Motorola: byte 0 is the high byte
    assert sig.motorola
    assert sig.decode(sig.frame_of(data)) == msg.decode(data)["S"] == 42


def test_missing_dbc() -> None:
    with pytest.raises(ConfigError, match="DBC file not found"):
        load_dbc("/nonexistent/x.dbc")


# -- the input decoder and its counters ------------------------------------------------


def _speeds(fl: float, fr: float, rl: float, rr: float) -> bytes:
    raw = [round(v * 256) for v in (fl, fr, rl, rr)]
    return b"".join(r.to_bytes(2, "little") for r in raw)


def test_decodes_into_the_store() -> None:
    dec, est = _decoder()
    assert _decode(dec, est, SPEEDS, _speeds(50.0, 50.5, 49.75, 60.0), t=3.5) is None
    assert _value(est, "speed_FL") == 50.0
    assert _value(est, "speed_RR") == 60.0
    assert est.store.times[est.store.index["speed_RL"]] == 3.5
    assert dec.counters.decoded == 1
    assert dec.seen["EBS_WheelSpeeds"] == 1


def test_no_value_in_a_frame_is_missing_not_an_error() -> None:
    dec, est = _decoder()
    data = bytearray(_speeds(50.0, 50.0, 50.0, 50.0))
    data[2:4] = (0xFB00).to_bytes(2, "little")
    assert _decode(dec, est, SPEEDS, bytes(data)) is None
    assert math.isnan(_value(est, "speed_FR"))
    assert dec.counters.missing_values == 1
    assert dec.counters.errors == 0
    assert dec.counters.decoded == 1


def test_short_dlc_counted_and_ignored_whole() -> None:
    dec, est = _decoder()
    _decode(dec, est, SPEEDS, _speeds(50.0, 50.0, 50.0, 50.0), t=1.0)
    assert _decode(dec, est, SPEEDS, _speeds(70.0, 70.0, 70.0, 70.0)[:7], t=2.0) == "short_dlc"
    assert dec.counters.short_dlc == 1
    assert dec.counters.errors == 1
    assert _value(est, "speed_FL") == 50.0  # untouched
    assert est.store.times[est.store.index["speed_FL"]] == 1.0


def test_unknown_id_counted() -> None:
    dec, est = _decoder()
    assert _decode(dec, est, 0x18FF140B, bytes(8)) == "unknown_id"
    assert _decode(dec, est, 0x18FF2080, bytes(8)) == "unknown_id"  # apest's own output
    assert dec.counters.unknown_id == 2
    assert dec.counters.errors == 0


def _narrow_dbc_config(tmp_path: Path) -> Config:
    text = BUILTIN_DBC.read_text().replace(
        " SG_ WheelSpeedFL : 0|16@1+ (0.00390625,0) [0|250.99609375]",
        " SG_ WheelSpeedFL : 0|16@1+ (0.00390625,0) [0|200]",
    )
    assert "[0|200]" in text
    (tmp_path / "narrow.dbc").write_text(text)
    (tmp_path / "apest.toml").write_text('[can]\ndbc = "narrow.dbc"\n')
    return load_config(tmp_path / "apest.toml")


def test_out_of_range_counted_and_missing(tmp_path: Path) -> None:
    dec, est = _decoder(_narrow_dbc_config(tmp_path))
    assert _decode(dec, est, SPEEDS, _speeds(200.5, 50.0, 50.0, 50.0)) == "out_of_range"
    assert math.isnan(_value(est, "speed_FL"))
    assert _value(est, "speed_FR") == 50.0  # the other signals still decode
    assert dec.counters.out_of_range == 1
    assert dec.counters.errors == 1
    assert dec.counters.decoded == 0
    assert _decode(dec, est, SPEEDS, _speeds(200.0, 50.0, 50.0, 50.0)) is None  # the bound


@pytest.mark.parametrize(
    "can_id,pgn",
    [
        (0x18FF100B, 0xFF10),
        (0x0CFF1021, 0xFF10),
        (0x19FF100B, 0x1FF10),  # data page
        (0x18EA0B21, 0xEA00),  # PDU1: the destination byte is not part of the PGN
        (0x18EAFF21, 0xEA00),
        (0x18F0040B, 0xF004),  # first PDU2 format
    ],
)
def test_j1939_pgn(can_id: int, pgn: int) -> None:
    assert j1939_pgn(can_id) == pgn


def test_pgn_matching_ignores_priority_and_source_address() -> None:
    dec, est = _decoder(parse_config('[can]\nmatch = "pgn"\n'))
    for i, can_id in enumerate((0x18FF100B, 0x0CFF100B, 0x1CFF1021, 0x00FF10FE)):
        assert _decode(dec, est, can_id, _speeds(40.0 + i, 0, 0, 0)) is None
        assert _value(est, "speed_FL") == 40.0 + i
    assert _decode(dec, est, 0x18FF150B, bytes(8)) == "unknown_id"
    assert _decode(dec, est, 0x19FF100B, bytes(8)) == "unknown_id"  # other data page


def test_pgn_matching_honours_the_source_address_filter() -> None:
    dec, est = _decoder(parse_config('[can]\nmatch = "pgn"\nsource_address = 11\n'))
    assert _decode(dec, est, 0x0CFF100B, _speeds(33.0, 0, 0, 0)) is None
    assert _decode(dec, est, 0x18FF1021, _speeds(44.0, 0, 0, 0)) == "unknown_id"
    assert _value(est, "speed_FL") == 33.0
    assert dec.counters.unknown_id == 1


def test_id_matching_is_exact() -> None:
    dec, est = _decoder()
    assert _decode(dec, est, 0x0CFF100B, _speeds(40.0, 0, 0, 0)) == "unknown_id"
    assert _decode(dec, est, 0x18FF1021, _speeds(40.0, 0, 0, 0)) == "unknown_id"


@pytest.mark.parametrize(
    "text,expected",
    [
        ('[inputs]\nabs_active = "Nope.AbsActive"\n', 'inputs.abs_active = "Nope.AbsActive"'),
        ('[inputs]\nabs_active = "EBS_Driver.Nope"\n', "has no signal Nope"),
        ('[wheels.FL]\nspeed = "EBS_WheelSpeeds.Nope"\n', 'wheels.FL.speed = "EBS_Wheel'),
    ],
)
def test_bad_signal_references_name_the_key(text: str, expected: str) -> None:
    with pytest.raises(ConfigError, match=expected.replace(".", r"\.")):
        _decoder(parse_config(text))


def test_switched_off_input_is_not_decoded() -> None:
    cfg = parse_config('[inputs]\nclutch_open = ""\n')
    est = Estimator(cfg.estimator, [n for n, r in cfg.inputs.items() if r])
    dec = InputDecoder(cfg, est.store.index)
    assert "clutch_open" not in est.store.index
    assert "clutch_open" not in dec.input_message
    assert dec.decode(DRIVER, bytes(8), 1.0, est.store.values, est.store.times) is None


# -- the output encoder ----------------------------------------------------------------


def _estimate_values(**kw: float | None) -> dict[str, float | None]:
    v: dict[str, float | None] = {
        "ApplicationPressure": 0.431,
        "LastObservedPressure": 0.44,
        "ObservationCount": 7,
        "EstimateSpread": 0.012,
        "EstimateState": 2,
    }
    v.update(kw)
    return v


def test_estimate_frame_decodes_with_cantools() -> None:
    enc = OutputEncoder(load_config(), ["FL", "FR", "RL", "RR"])
    for wheel, fid in (("FL", 0x18FF2080), ("RR", 0x18FF2380)):
        can_id, data = enc.estimate(wheel, _estimate_values())
        assert can_id == fid
        assert len(data) == 8
        msg = DB.get_message_by_frame_id(can_id)
        assert msg.name == f"APEST_Estimate{wheel}"
        d = msg.decode(data, decode_choices=False)
        assert d["ApplicationPressure"] == pytest.approx(0.431)
        assert d["LastObservedPressure"] == pytest.approx(0.44)
        assert d["ObservationCount"] == 7
        assert d["EstimateSpread"] == pytest.approx(0.012)
        assert d["EstimateState"] == 2
    assert enc.output_ids == [0x18FF2080, 0x18FF2180, 0x18FF2280, 0x18FF2380, 0x18FF2F80]


def test_unused_bits_are_ones() -> None:
    enc = OutputEncoder(load_config(), ["FL"])
    _, data = enc.estimate("FL", _estimate_values(EstimateState=0))
    assert data[7] == 0xF0  # EstimateState 0 in bits 56-59, bits 60-63 unused
    _, zeros = enc.estimate(
        "FL",
        {
            "ApplicationPressure": 0.0,
            "LastObservedPressure": 0.0,
            "ObservationCount": 0,
            "EstimateSpread": 0.0,
            "EstimateState": 0,
        },
    )
    assert zeros == bytes(7) + b"\xf0"


def test_missing_last_observed_pressure_is_no_value() -> None:
    enc = OutputEncoder(load_config(), ["FL"])
    for missing in (None, math.nan):
        _, data = enc.estimate("FL", _estimate_values(LastObservedPressure=missing))
        raw = int.from_bytes(data[2:4], "little")
        assert raw >= 0xFB00
        assert math.isnan(_sig("APEST_EstimateFL", "LastObservedPressure").decode(raw << 16))
        assert int.from_bytes(data[0:2], "little") == 431  # neighbours intact


def test_encoder_saturates_at_the_dbc_range() -> None:
    enc = OutputEncoder(load_config(), ["FL"])
    _, data = enc.estimate("FL", _estimate_values(EstimateSpread=0.9, ApplicationPressure=99.0))
    assert data[6] == 250  # 0.5 bar / 0.002
    assert int.from_bytes(data[0:2], "little") == 64255
    _, data = enc.estimate("FL", _estimate_values(ApplicationPressure=-1.0))
    assert int.from_bytes(data[0:2], "little") == 0


def test_output_priority_and_source_address_configurable() -> None:
    cfg = parse_config("[can]\noutput_priority = 3\noutput_source_address = 0x21\n")
    enc = OutputEncoder(cfg, ["FL"])
    can_id, _ = enc.estimate("FL", _estimate_values())
    assert can_id == (3 << 26) | 0xFF2000 | 0x21


def test_status_frame_decodes() -> None:
    enc = OutputEncoder(load_config(), ["FL"])
    can_id, data = enc.status_frame(
        {
            "Uptime": 1234,
            "TickOverruns": 5,
            "DecodeErrors": 4095,
            "StaleInputs": 3,
            "MissingInputs": 8,
            "BusErrors": 255,
            "FitErrors": 20,
        }
    )
    assert can_id == 0x18FF2F80
    d = DB.get_message_by_name("APEST_Status").decode(data)
    # counters saturate at 250, below the J1939 no-value range of 8-bit fields (13 for 4-bit)
    assert d == {
        "Uptime": 1234,
        "TickOverruns": 5,
        "DecodeErrors": 250,
        "StaleInputs": 3,
        "MissingInputs": 8,
        "BusErrors": 250,
        "FitErrors": 13,
    }


def test_engine_first_frames_have_no_last_observation() -> None:
    eng = Engine(load_config())
    frames = eng.estimate_frames()
    assert [f[0] for f in frames] == [0x18FF2080, 0x18FF2180, 0x18FF2280, 0x18FF2380]
    for _, data in frames:
        d = DB.get_message_by_name("APEST_EstimateFL").decode(data, decode_choices=False)
        assert d["EstimateState"] == 3  # stale: no input yet
        assert d["ObservationCount"] == 0
        assert int.from_bytes(data[2:4], "little") >= 0xFB00


# -- the engine: decode, tick, publish -------------------------------------------------


def test_engine_publishing_rates_and_status_masks() -> None:
    eng = Engine(load_config())
    status = DB.get_message_by_name("APEST_Status")
    published: list[tuple[int, bytes]] = []
    data = bytearray(8)
    data[0:2] = (0xFB00).to_bytes(2, "little")  # FL pressure: no value
    cycle = (
        (0.0, SPEEDS, _speeds(50.0, 50.0, 50.0, 50.0)),
        (0.0002, PRESSURES, bytes(data)),
        (0.0004, SPEEDS, bytes(7)),  # short: a decode error
    )
    for k in range(200):  # 200 bus cycles: 200 core ticks, the last one at the end
        for dt, can_id, payload in cycle:
            for tick in eng.feed(can_id, payload, 100.0 + 0.01 * k + dt) or ():
                published.extend(tick.frames)
    for tick in eng.finish():
        published.extend(tick.frames)
    ids = [i for i, _ in published]
    assert ids.count(0x18FF2080) == 20  # 10 Hz over 2 s
    assert ids.count(0x18FF2F80) == 2  # 1 Hz
    last = status.decode([d for i, d in published if i == 0x18FF2F80][-1])
    assert last["Uptime"] == 2  # 1.99 s since the first tick, rounded
    assert last["DecodeErrors"] == 200
    assert last["MissingInputs"] == 2  # pressures
    assert last["StaleInputs"] == 4 | 8  # driver and vehicle never received
    fl = DB.get_message_by_name("APEST_EstimateFL")
    fl_state = fl.decode([d for i, d in published if i == 0x18FF2080][-1])["EstimateState"]
    fr = DB.get_message_by_name("APEST_EstimateFR")
    fr_state = fr.decode([d for i, d in published if i == 0x18FF2180][-1])["EstimateState"]
    assert (fl_state, fr_state) == ("stale", "init")
