"""Any DBC layout decodes as cantools decodes it: scalar and array rules, random layouts.

Random DBC files (Intel and Motorola, signed, floats, any length and start bit,
multiplexers, value tables, ranges, 11-bit and 29-bit ids, up to 64 data bytes)
are written as text, loaded by cantools, and every signal of every random frame
is decoded three ways: cantools' ``decode``, the compiled scalar rules
(:class:`apest.io.codec.CompiledSignal`) and the array rules
(:mod:`apest.io.bulkdecode`, classic frames). They must agree.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apest.config import ConfigError, parse_config
from apest.core.estimator import Estimator
from apest.io.bulkdecode import decode_array, decode_message, numbers, selected, supported
from apest.io.codec import (
    CompiledSignal,
    InputDecoder,
    MessageDecoder,
    compile_signal,
    decode_plain,
    invalid_label,
    load_dbc_file,
)

DATA = Path(__file__).resolve().parent / "data" / "dbc"

LABELS = ["Off", "On", "Error", "Not available", "SNA", "No error", "Invalid", "OK", "Init"]
SCALES = [(1, 0), (0.1, 0), (0.00390625, 0), (0.4, -20), (2, -100), (0.03125, -273), (1e-3, 5.5)]


@st.composite
def layouts(draw: Any) -> tuple[str, int, bool, int]:
    """A DBC text with one message: (text, frame id, extended, length)."""
    length = draw(st.sampled_from([1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 12, 16, 64]))
    extended = draw(st.booleans())
    frame_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    bits = 8 * length
    n = draw(st.integers(1, 6))
    mux = draw(st.booleans()) and bits >= 4
    sigs: list[str] = []
    extra: list[str] = []
    for k in range(n):
        is_mux = mux and k == 0
        kind = "int" if is_mux else draw(st.sampled_from(["int", "int", "int", "f32", "f64"]))
        if (kind == "f32" and bits < 32) or (kind == "f64" and bits < 64):
            kind = "int"
        size = {"f32": 32, "f64": 64}.get(kind) or draw(st.integers(1, min(64, bits)))
        if is_mux:
            size = draw(st.integers(1, 4))
        motorola = draw(st.booleans()) and not is_mux
        lsb_net = draw(st.integers(0, bits - size))  # network position of the field's MSB
        if motorola:
            start = 8 * (lsb_net // 8) + 7 - lsb_net % 8
            order = "0"
        else:
            start = draw(st.integers(0, bits - size))
            order = "1"
        signed = kind == "int" and not is_mux and draw(st.booleans())
        scale, offset = (1, 0) if is_mux else draw(st.sampled_from(SCALES))
        if draw(st.booleans()) or kind != "int":
            lo = hi = 0
        else:
            lo = draw(st.sampled_from([0, -10, -1000]))
            hi = draw(st.sampled_from([0.5, 100, 250.99, 1e6]))
        tag = ""
        if is_mux:
            tag = " M"
        elif mux and draw(st.booleans()):
            tag = f" m{draw(st.integers(0, 3))}"
        sigs.append(
            f" SG_ S{k}{tag} : {start}|{size}@{order}{'-' if signed else '+'} "
            f'({scale},{offset}) [{lo}|{hi}] "u" N'
        )
        if kind != "int":
            extra.append(f"SIG_VALTYPE_ {frame_id | (0x80000000 if extended else 0)} S{k} : "
                         f"{1 if kind == 'f32' else 2};")  # fmt: skip
        elif draw(st.booleans()) and size >= 2:
            top = (1 << (size - 1)) - 1 if signed else (1 << size) - 1
            raws = draw(st.lists(st.integers(0, top), min_size=1, max_size=3, unique=True))
            names = " ".join(f'{r} "{draw(st.sampled_from(LABELS))}"' for r in raws)
            extra.append(f"VAL_ {frame_id | (0x80000000 if extended else 0)} S{k} {names} ;")
    dbc_id = frame_id | (0x80000000 if extended else 0)
    text = "\n".join(
        [
            *('VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: N", ""),
            f"BO_ {dbc_id} M: {length} N",
            *sigs,
            "",
            *extra,
            "",
        ]
    )
    return text, frame_id, extended, length


def _load(text: str, tmp: Path) -> Any:
    path = tmp / "random.dbc"
    path.write_text(text)
    return cantools.database.load_file(str(path), strict=False).messages[0]


def _same(a: float, b: float) -> bool:
    if a != a or b != b:
        return a != a and b != b
    if a == b:
        return True
    return math.isclose(a, b, rel_tol=4e-16)  # int arithmetic beyond 2**53 in cantools


@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(layout=layouts(), payloads=st.lists(st.binary(min_size=64, max_size=64), min_size=1,
                                           max_size=6))  # fmt: skip
def test_random_layouts_decode_as_cantools(
    tmp_path: Path, layout: tuple[str, int, bool, int], payloads: list[bytes]
) -> None:
    text, _frame_id, _ext, length = layout
    msg = _load(text, tmp_path)
    compiled = [compile_signal(s, msg, j1939=False) for s in msg.signals]
    frames = [p[: length + (p[0] % 3 if length < 8 else 0)] for p in payloads]
    for data in frames:
        try:
            expected: dict[str, Any] | None = msg.decode(data, decode_choices=False)
        except cantools.database.DecodeError:
            expected = None  # a multiplexer value no branch has: cantools gives up the frame
        le, be = int.from_bytes(data, "little"), int.from_bytes(data[:length], "big")
        for s, cs in zip(msg.signals, compiled, strict=True):
            carried = cs.selected(le, be)
            if expected is None:
                continue
            assert carried == (s.name in expected), s.name
            if not carried:
                continue
            frame = cs.frame_of(data)
            assert _same(cs.number(frame), float(expected[s.name])), (s.name, data.hex())
            v = cs.decode(frame)
            want = float(expected[s.name])
            raw = cs.raw(frame)
            if cs.signed and raw >> (cs.length - 1):
                raw -= 1 << cs.length
            named = not cs.float_bits and raw in cs.invalid
            lo = -math.inf if s.minimum is None else s.minimum
            hi = math.inf if s.maximum is None else s.maximum
            if want != want or named or not lo <= want <= hi or math.isinf(want):
                assert v != v, (s.name, data.hex())
            else:
                assert _same(v, want), (s.name, data.hex())
    # the streaming decoder's inlined loop (decode_plain): bit for bit each plain
    # signal's own decode, with J1939's no-value codes and without, and its counts
    for j1939 in (False, True):
        sigs = [compile_signal(s, msg, j1939=j1939) for s in msg.signals]
        fields = MessageDecoder.of("M", length, list(enumerate(sigs))).plain
        assert [f.slot for f in fields] == [
            i for i, c in enumerate(sigs) if not (c.motorola or c.mux or c.float_bits)
        ]
        for data in frames:
            frame = int.from_bytes(data, "little")
            values, times = [-1.0] * len(sigs), [-1.0] * len(sigs)
            missing, oor = decode_plain(fields, frame, 7.0, values, times)
            want = {f.slot: sigs[f.slot].decode(frame) for f in fields}
            for i, w in want.items():
                assert values[i] == w or (values[i] != values[i] and w != w), (i, data.hex())
                assert times[i] == 7.0
            ranges = [sigs[i].in_range(frame) for i in want]
            assert oor == (not all(ranges))
            assert missing == sum(w != w and r for w, r in zip(want.values(), ranges, strict=True))
    # the array rules: bit for bit the scalar ones, classic frames
    if length > 8:
        return  # CAN FD: the streaming path's (bulkdecode takes 8 bytes)
    payload = np.array([int.from_bytes(d[:8], "little") for d in frames], dtype=np.uint64)
    dec = MessageDecoder.of("M", length, list(enumerate(compiled)))
    for col, cs, rows, values, oor in decode_message(dec, payload):
        picked = range(len(frames)) if rows is None else rows.tolist()
        want_rows = [
            i
            for i, d in enumerate(frames)
            if cs.selected(int.from_bytes(d, "little"), int.from_bytes(d[:length], "big"))
        ]
        assert list(picked) == want_rows
        for j, i in enumerate(picked):
            f = cs.frame_of(frames[i])
            got, exp = float(values[j]), cs.decode(f)
            assert got == exp or (got != got and exp != exp), (cs.name, frames[i].hex())
            assert bool(oor[j]) == (not cs.in_range(f))
        assert col == compiled.index(cs)
        nums = numbers(cs, payload)
        assert all(
            _same(float(x), cs.number(cs.frame_of(d))) for x, d in zip(nums, frames, strict=True)
        )
        assert selected(cs, payload).tolist() == [
            cs.selected(int.from_bytes(d, "little"), int.from_bytes(d[:length], "big"))
            for d in frames
        ]


def _sig(text: str, name: str = "S") -> tuple[Any, CompiledSignal]:
    db = cantools.database.load_string(text, strict=False)
    msg = db.messages[0]
    return msg, compile_signal(msg.get_signal_by_name(name), msg, j1939=False)


HEAD = 'VERSION ""\nBU_: N\n'


def test_motorola_across_bytes_and_a_short_message() -> None:
    msg, cs = _sig(HEAD + 'BO_ 1200 M: 3 N\n SG_ S : 3|12@0+ (0.5,0) [0|0] "" N\n')
    data = bytes([0x0A, 0xBC, 0xFF])  # S: bits 3..0 of byte 0, then byte 1's top 8 bits
    assert cs.decode(cs.frame_of(data)) == msg.decode(data)["S"] == 0xABC * 0.5
    payload = np.array([int.from_bytes(data, "little")], dtype=np.uint64)
    assert decode_array(cs, payload)[0].tolist() == [0xABC * 0.5]


def test_value_table_names_make_a_sample_invalid_and_count_as_missing() -> None:
    _, cs = _sig(
        HEAD + 'BO_ 100 M: 8 N\n SG_ S : 0|8@1+ (1,0) [0|255] "" N\n'
        'VAL_ 100 S 255 "Signal not available" 254 "Error" 0 "No error" ;\n'
    )
    assert cs.invalid == {254, 255}
    assert math.isnan(cs.decode(255)) and math.isnan(cs.decode(254)) and cs.in_range(255)
    assert cs.decode(0) == 0.0 and cs.decode(253) == 253.0


@pytest.mark.parametrize(
    "label,invalid",
    [
        ("Error", True),
        ("SNA", True),
        ("Signal_Not_Available", True),
        ("n/a", True),
        ("Invalid", True),
        ("Sensor fault", True),
        ("Init", True),
        ("No error", False),
        ("NoError", False),
        ("SignalNotAvailable", True),
        ("OK", False),
        ("Active", False),
        ("Not active", False),
        ("Released", False),
        ("Initial value", True),
    ],
)
def test_invalid_labels(label: str, invalid: bool) -> None:
    assert invalid_label(label) == invalid


def test_floats_nan_is_missing_and_inf_out_of_range() -> None:
    _, cs = _sig(
        HEAD + 'BO_ 100 M: 8 N\n SG_ S : 0|32@1- (1,0) [0|0] "" N\nSIG_VALTYPE_ 100 S : 1;\n'
    )
    nan32 = 0x7FC00000
    inf32 = 0x7F800000
    assert math.isnan(cs.decode(nan32)) and cs.in_range(nan32)
    assert math.isnan(cs.decode(inf32)) and not cs.in_range(inf32)
    assert cs.decode(0x3FC00000) == 1.5
    vals, oor = decode_array(cs, np.array([nan32, inf32, 0x3FC00000], dtype=np.uint64))
    assert np.isnan(vals[:2]).all() and vals[2] == 1.5 and oor.tolist() == [False, True, False]


def test_nested_multiplexing_follows_both_multiplexers() -> None:
    text = (
        HEAD
        + "BO_ 100 M: 8 N\n"
        + ' SG_ A M : 0|4@1+ (1,0) [0|15] "" N\n'
        + ' SG_ B m1M : 4|4@1+ (1,0) [0|15] "" N\n'
        + ' SG_ S m2 : 8|8@1+ (1,0) [0|255] "" N\n'
        + "SG_MUL_VAL_ 100 B A 1-1;\nSG_MUL_VAL_ 100 S B 2-2;\n"
    )
    msg, cs = _sig(text)
    assert [(c.name, sorted(ids)) for c, ids in cs.mux] == [("B", [2]), ("A", [1])]
    for a, b, carried in ((1, 2, True), (1, 3, False), (0, 2, False)):
        data = bytes([a | b << 4, 0x55]) + bytes(6)
        le = int.from_bytes(data, "little")
        assert cs.selected(le, 0) == carried
        try:
            decoded = msg.decode(data, decode_choices=False)
        except cantools.database.DecodeError:
            decoded = {}
        assert ("S" in decoded) == carried


def test_a_fd_message_decodes_in_the_scalar_path_only() -> None:
    msg, cs = _sig(HEAD + 'BO_ 100 M: 64 N\n SG_ S : 500|12@1+ (1,0) [0|0] "" N\n')
    data = bytes(62) + bytes([0x30, 0x0A])
    assert cs.decode(cs.frame_of(data)) == msg.decode(data)["S"] == 0xA3
    assert not supported(cs)


# -- loading real-looking DBCs ------------------------------------------------------


def test_overlapping_signals_load_with_one_warning(capsys: pytest.CaptureFixture[str]) -> None:
    f = load_dbc_file(DATA / "coach_powertrain.dbc")
    assert "EMS2" in f.quirks and "overlapping" in f.quirks["EMS2"]
    assert not f.is_j1939("auto")  # 11-bit ids: the DBC's own value tables
    assert load_dbc_file(DATA / "coach_powertrain.dbc") is f  # cached: loaded once


def _coach(tmp_path: Path, extra: str = "") -> Any:
    import foreign_layout  # tests/ helper

    return parse_config(foreign_layout.config_text() + extra, base_dir=tmp_path)


def test_several_dbcs_merge_and_ids_keep_their_space(tmp_path: Path) -> None:
    cfg = _coach(tmp_path)
    est = Estimator(cfg.estimator)
    dec = InputDecoder(cfg, est.store.index)
    assert sorted(dec.standard_ids) == [0x0C8, 0x1A0, 0x1F0, 0x2A0, 0x2B0, 0x3C0]
    values, times = est.store.values, est.store.times
    # page 0 of the pressures: FL 1.5 bar = 150.0 kPa = raw 1500, FR raw 2500
    page0 = bytes([0x00]) + (1500).to_bytes(2, "little") + (2500).to_bytes(2, "little")
    page0 += bytes(3)
    assert dec.decode(0x2A0, page0, 1.0, values, times, extended=False) is None
    fl, fr = est.store.index["pressure_FL"], est.store.index["pressure_FR"]
    rl = est.store.index["pressure_RL"]
    assert values[fl] == pytest.approx(1.5) and values[fr] == pytest.approx(2.5)
    assert math.isnan(values[rl]) and times[rl] == -math.inf  # page 1 not seen yet
    # the same number in the 29-bit space is another message (none here)
    assert dec.decode(0x2A0, page0, 2.0, values, times, extended=True) == "unknown_id"
    assert times[fl] == 1.0
    # page 1 leaves page 0's wheels as they were
    page1 = bytes([0x01]) + (800).to_bytes(2, "little") + (65535).to_bytes(2, "little")
    assert dec.decode(0x2A0, page1 + bytes(3), 3.0, values, times, extended=False) is None
    assert values[rl] == pytest.approx(0.8) and times[fl] == 1.0
    assert math.isnan(values[est.store.index["pressure_RR"]])  # "SNA"
    assert dec.counters.missing_values == 1


def test_motorola_speeds_and_unit_conversion(tmp_path: Path) -> None:
    cfg = _coach(tmp_path, "")
    cfg = parse_config(
        __import__("foreign_layout")
        .config_text()
        .replace(
            'speed = "WHL_SPD.WHL_SPD_FL"', 'speed = "WHL_SPD.WHL_SPD_FL"\nspeed_unit = "mph"'
        ),
        base_dir=tmp_path,
    )
    est = Estimator(cfg.estimator)
    dec = InputDecoder(cfg, est.store.index)
    raw = round(50.0 * 256)
    data = raw.to_bytes(2, "big") * 4
    assert dec.decode(0x1A0, data, 1.0, est.store.values, est.store.times, False) is None
    v = est.store.values
    assert v[est.store.index["speed_FR"]] == 50.0  # km/h, as the DBC says
    assert v[est.store.index["speed_FL"]] == pytest.approx(50.0 * 1.609344)  # the config's mph
    assert dec.roles["speed_FL"].unit == "km/h" and dec.roles["pressure_FL"].dbc_unit == "kPa"


@pytest.mark.parametrize(
    "edit,expected",
    [
        (('"BRK_PRES.PRES_FL"', '"ESC_STAT.YAW_RATE"'), 'unit "deg/s" is not a pressure unit'),
        (('"WHL_SPD.WHL_SPD_FL"', '"EMS1.ENG_SPD"'), 'unit "rpm" is not a speed unit'),
        (('"WHL_SPD.WHL_SPD_FL"', '"ESC_STAT.ESC_ACT"'), "the DBC gives no unit"),
        (('"EMS1.ACC_PEDAL"', '"NOPE.ACC_PEDAL"'), "no message NOPE in"),
    ],
)
def test_bad_units_and_messages_name_the_key(
    tmp_path: Path, edit: tuple[str, str], expected: str
) -> None:
    import foreign_layout

    cfg = parse_config(foreign_layout.config_text().replace(*edit, 1), base_dir=tmp_path)
    with pytest.raises(ConfigError, match=expected):
        InputDecoder(cfg, Estimator(cfg.estimator).store.index)


def test_a_message_in_two_dbcs_is_ambiguous(tmp_path: Path) -> None:
    import foreign_layout

    text = foreign_layout.config_text().replace(
        'coach_powertrain.dbc"]',
        'coach_powertrain.dbc", "' + str(DATA / "coach_chassis.dbc") + '"]',
    )
    cfg = parse_config(text, base_dir=tmp_path)
    with pytest.raises(ConfigError, match="defined in both"):
        InputDecoder(cfg, Estimator(cfg.estimator).store.index)


def test_semantics_j1939_forced_on_a_foreign_dbc(tmp_path: Path) -> None:
    cfg = _coach(tmp_path, "\n[estimator]\n")
    cfg = parse_config(
        __import__("foreign_layout").config_text().replace("[can]", '[can]\nsemantics = "j1939"'),
        base_dir=tmp_path,
    )
    est = Estimator(cfg.estimator)
    dec = InputDecoder(cfg, est.store.index)
    # EMS1.ACC_PEDAL 0xFB is a J1939 "error" code now (the DBC's range would call it 100.4 %)
    data = bytes([0x00, 0xFB]) + bytes(6)
    assert dec.decode(0xC8, data, 1.0, est.store.values, est.store.times, False) is None
    assert math.isnan(est.store.values[est.store.index["accelerator_pedal"]])
    assert dec.counters.missing_values == 1


@settings(max_examples=200, deadline=None)
@given(
    frames=st.lists(
        st.tuples(
            st.one_of(
                st.sampled_from([0x0C8, 0x1A0, 0x1F0, 0x2A0, 0x2B0, 0x3C0, 0x601, 0x18FEF100]),
                st.integers(0, 0x1FFFFFFF),
            ),
            st.booleans(),
            st.binary(max_size=8),
        ),
        max_size=40,
    )
)
def test_any_frame_on_the_coach_config_is_counted_never_fatal(
    frames: list[tuple[int, bool, bytes]],
) -> None:
    import foreign_layout

    cfg = parse_config(foreign_layout.config_text())
    est = Estimator(cfg.estimator)
    dec = InputDecoder(cfg, est.store.index)
    values, times = est.store.values, est.store.times
    for can_id, extended, data in frames:
        if not extended:
            can_id &= 0x7FF
        problem = dec.decode(can_id, data, 1.0, values, times, extended)
        assert problem in (None, "unknown_id", "short_dlc", "out_of_range")
    c = dec.counters
    assert c.decoded + c.unknown_id + c.short_dlc + c.out_of_range == len(frames)
    for name, i in est.store.index.items():
        v = values[i]
        if name.startswith("pressure_"):
            assert v != v or 0.0 <= v <= 10.0  # 0..1000 kPa
        elif name.startswith("speed_"):
            assert v != v or 0.0 <= v <= 256.0
        else:
            assert v != v or math.isfinite(v)
