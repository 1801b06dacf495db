"""``apest dbc``: the DBC an installed apest gives out decodes the frames it publishes.

The file it prints has the packaged layout's messages and signals, at the ids the
configuration gives apest's frames; the frames of a replay decode with it. ``--out``
is written atomically and refused, one line and exit 2, over an input or in a folder
that does not exist. (tests/test_package.py runs it from an installed wheel.)
"""

from __future__ import annotations

import re
from pathlib import Path

import cantools
import pytest
import synthlog
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.cli import main
from apest.config import BUILTIN_DBC, parse_config
from apest.io.codec import OutputEncoder

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "dbc" / "apest.dbc"


def signals(msg: cantools.database.Message) -> dict[str, tuple[object, ...]]:
    return {
        s.name: (
            s.start,
            s.length,
            s.byte_order,
            s.is_signed,
            s.scale,
            s.offset,
            s.minimum,
            s.maximum,
            s.unit,
            dict(s.choices or {}),
        )
        for s in msg.signals
    }


def printed(capsys: pytest.CaptureFixture[str], *args: str) -> cantools.database.Database:
    assert main(["dbc", *args]) == 0
    return cantools.database.load_string(capsys.readouterr().out, database_format="dbc")


def test_default_is_the_packaged_layout(capsys: pytest.CaptureFixture[str]) -> None:
    db = printed(capsys)
    ref = cantools.database.load_file(str(DBC))
    assert sorted(m.name for m in db.messages) == sorted(m.name for m in ref.messages)
    for msg in ref.messages:
        got = db.get_message_by_name(msg.name)
        assert (got.frame_id, got.length, got.is_extended_frame) == (
            msg.frame_id,
            msg.length,
            msg.is_extended_frame,
        )
        assert signals(got) == signals(msg), msg.name


def test_the_configured_ids_decode_a_replay(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A replay publishing from source address 0x81 at priority 3: its frames decode
    with the DBC of that configuration, and not with the packaged one."""
    log = tmp_path / "drive.log"
    synthlog.write(log)
    config = tmp_path / "truck.toml"
    config.write_text("[can]\noutput_priority = 3\noutput_source_address = 0x81\n")
    out_log = tmp_path / "estimates.log"
    assert main(["replay", str(log), "--config", str(config), "--out-log", str(out_log), "-q"]) == 0
    capsys.readouterr()
    db = printed(capsys, "--config", str(config))
    packaged = cantools.database.load_file(str(DBC))
    frames = [
        (int(ident, 16), bytes.fromhex(data))
        for ident, data in re.findall(r"\) \S+ ([0-9A-F]{8})#([0-9A-F]*)", out_log.read_text())
    ]
    assert len(frames) > 100
    names = set()
    for ident, data in frames:
        assert ident & 0xFF == 0x81 and ident >> 26 == 3, hex(ident)
        msg = db.get_message_by_frame_id(ident)
        names.add(msg.name)
        values = msg.decode(data, decode_choices=False)
        # the same bytes through the packaged layout of that message
        assert values == packaged.get_message_by_name(msg.name).decode(data, decode_choices=False)
        with pytest.raises(KeyError):
            packaged.get_message_by_frame_id(ident)
    assert names == {f"APEST_Estimate{w}" for w in ("FL", "FR", "RL", "RR")} | {"APEST_Status"}


@settings(max_examples=40, deadline=None)
@given(prio=st.integers(0, 7), sa=st.integers(0, 253))
def test_every_output_id_is_the_encoders(prio: int, sa: int) -> None:
    from apest.cli.dbc import output_dbc

    config = parse_config(f"[can]\noutput_priority = {prio}\noutput_source_address = {sa}\n")
    db = cantools.database.load_string(output_dbc(config), database_format="dbc")
    encoder = OutputEncoder(config, ["FL", "FR", "RL", "RR"])
    for wheel, spec in encoder.estimates.items():
        assert db.get_message_by_name(f"APEST_Estimate{wheel}").frame_id == spec[0]
    assert db.get_message_by_name("APEST_Status").frame_id == encoder.status[0]
    values = {"ApplicationPressure": 0.431, "ObservationCount": 7, "EstimateState": 2}
    ident, data = encoder.estimate("RL", values)
    decoded = db.get_message_by_frame_id(ident).decode(data, decode_choices=False)
    assert decoded["ApplicationPressure"] == pytest.approx(0.431, abs=0.0005)
    assert (decoded["ObservationCount"], decoded["EstimateState"]) == (7, 2)


def test_a_foreign_input_layout_is_left_out() -> None:
    """With the J1939 preset the inputs come from another DBC: only apest's frames."""
    from apest.cli.dbc import output_dbc

    text = output_dbc(parse_config('preset = "j1939"\n'))
    db = cantools.database.load_string(text, database_format="dbc")
    assert {m.name for m in db.messages} == {
        "APEST_EstimateFL",
        "APEST_EstimateFR",
        "APEST_EstimateRL",
        "APEST_EstimateRR",
        "APEST_Status",
    }


def test_out_is_written_whole_and_replaces_an_old_output(tmp_path: Path) -> None:
    out = tmp_path / "apest.dbc"
    out.write_text("an older export\n")
    assert main(["dbc", "--out", str(out)]) == 0
    db = cantools.database.load_file(str(out))
    assert db.get_message_by_name("APEST_Status").frame_id == 0x18FF2F80
    assert [p.name for p in tmp_path.iterdir()] == ["apest.dbc"]  # no temporary left


@pytest.mark.parametrize("what", ["config", "packaged", "missing_folder", "folder"])
def test_out_refused_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], what: str
) -> None:
    config = tmp_path / "truck.toml"
    config.write_text("[can]\noutput_source_address = 0x81\n")
    before = config.read_bytes()
    out = {
        "config": config,
        "packaged": BUILTIN_DBC,
        "missing_folder": tmp_path / "nowhere" / "apest.dbc",
        "folder": tmp_path / "a.dbc",
    }[what]
    if what == "folder":
        out.mkdir()
    packaged = BUILTIN_DBC.read_bytes()
    assert main(["dbc", "--config", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("apest dbc: --out "), err
    expect = {
        "config": "the name must end in .dbc",
        "packaged": "writing it would destroy it",
        "missing_folder": "no such directory",
        "folder": "is a directory",
    }[what]
    assert expect in err
    assert config.read_bytes() == before and BUILTIN_DBC.read_bytes() == packaged
    assert not (tmp_path / "nowhere").exists()
