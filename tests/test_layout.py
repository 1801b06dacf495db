"""A DBC's layout as plain data, and its cache (apest/io/layout.py): what the codec
compiles from the cached layout is what it compiles from cantools, and a cache that
is missing, damaged, stale, foreign or unwritable only costs a parse."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apest.config import BUILTIN_DBC
from apest.io import layout as layout_mod
from apest.io.codec import compile_signal
from apest.io.layout import (
    CACHE_ENV,
    LayoutError,
    cache_dir,
    from_json,
    parse_dbc,
    read_dbc,
    to_json,
)

ROOT = Path(__file__).resolve().parents[1]
DBCS = sorted([*(ROOT / "dbc").rglob("*.dbc"), *(ROOT / "tests" / "data" / "dbc").glob("*.dbc")])

#: every feature the codec compiles: Motorola, signed, a float, a value table naming
#: an invalid code, multiplexing two deep, an 11-bit id, CAN FD, a cycle time
EDGES = """VERSION ""
BS_:
BU_: ECU
BO_ 2566869248 Mixed: 8 ECU
 SG_ Intel : 0|16@1+ (0.01,-5) [-5|650] "km/h" ECU
 SG_ Moto : 23|12@0- (2,0) [-4096|4094] "" ECU
 SG_ Flag : 40|2@1+ (1,0) [0|3] "" ECU
BO_ 1280 Muxed: 8 ECU
 SG_ Page M : 0|4@1+ (1,0) [0|15] "" ECU
 SG_ Sub m1M : 4|4@1+ (1,0) [0|15] "" ECU
 SG_ Deep m3 : 8|16@1+ (0.5,0) [0|1000] "bar" ECU
 SG_ Plain m2 : 8|16@1- (1,0) [-100|100] "" ECU
BO_ 2566869504 Floaty: 8 ECU
 SG_ F : 0|32@1- (1,0) [0|0] "" ECU
BO_ 2566869760 Wide: 64 ECU
 SG_ Far : 500|12@1+ (1,0) [0|4095] "" ECU
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","StandardCAN_FD","ExtendedCAN_FD";
BA_ "GenMsgCycleTime" BO_ 2566869248 20;
BA_ "VFrameFormat" BO_ 2566869760 3;
VAL_ 2566869248 Flag 0 "Off" 1 "On" 2 "Error" 3 "Not available";
SIG_VALTYPE_ 2566869504 F : 1;
"""


@pytest.fixture
def edges(tmp_path: Path) -> Path:
    p = tmp_path / "edges.dbc"
    p.write_text(EDGES)
    return p


def _all_dbcs(tmp_path: Path) -> list[Path]:
    p = tmp_path / "edges.dbc"
    p.write_text(EDGES)
    return [*DBCS, p]


def test_the_layout_compiles_exactly_as_cantools_objects_do(tmp_path: Path) -> None:
    """Every signal of every DBC apest ships or tests with (and one with every
    feature): compiled from the layout, read back from its JSON, it is the compiled
    signal cantools' own objects give, field for field; and the messages' ids,
    lengths, kinds and cycle times are cantools'."""
    paths = _all_dbcs(tmp_path)
    assert len(paths) >= 6
    compiled = 0
    for path in paths:
        db = cantools.database.load_file(str(path), strict=False)
        lay = from_json(json.loads(json.dumps(to_json(parse_dbc(path)))))
        assert [m.name for m in lay.messages] == [m.name for m in db.messages]
        for m in db.messages:
            lm = lay.get_message_by_name(m.name)
            assert (lm.frame_id, lm.is_extended_frame, lm.length, lm.is_fd, lm.cycle_time) == (
                m.frame_id,
                m.is_extended_frame,
                m.length,
                m.is_fd,
                m.cycle_time,
            )
            for s in m.signals:
                for j1939 in (True, False):
                    try:
                        want = compile_signal(s, m, j1939=j1939)
                    except Exception as exc:  # the same refusal from the layout, below
                        with pytest.raises(type(exc)):
                            compile_signal(lm.get_signal_by_name(s.name), lm, j1939=j1939)
                        continue
                    got = compile_signal(lm.get_signal_by_name(s.name), lm, j1939=j1939)
                    assert got == want, (path.name, m.name, s.name)
                    compiled += 1
    assert compiled > 100


def test_what_the_file_says_about_itself_is_kept(edges: Path) -> None:
    """J1939 declared or not, and the quirks cantools' strict check found."""
    coach = parse_dbc(ROOT / "tests" / "data" / "dbc" / "coach_powertrain.dbc")
    assert "EMS2" in coach.quirks and "overlapping" in coach.quirks["EMS2"]
    assert not coach.all_extended
    j1939 = parse_dbc(ROOT / "dbc" / "j1939.dbc")
    assert j1939.declares_j1939 and j1939.all_extended
    lay = parse_dbc(edges)
    assert not lay.declares_j1939 and not lay.all_extended
    # cantools' strict check takes two pages of one multiplexer for an overlap
    assert list(lay.quirks) == ["Muxed"] and "overlapping" in lay.quirks["Muxed"]
    assert lay.get_message_by_name("Mixed").get_signal_by_name("Flag").choices == {
        0: "Off",
        1: "On",
        2: "Error",
        3: "Not available",
    }
    with pytest.raises(KeyError):
        lay.get_message_by_name("Nope")
    with pytest.raises(KeyError):
        lay.messages[0].get_signal_by_name("Nope")


def test_a_second_read_comes_from_the_cache(
    edges: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first read parses and writes one cache file; the next reads it and does not
    parse at all, and gives the same layout."""
    where = tmp_path / "cache"
    first = read_dbc(edges, where)
    files = list(where.iterdir())
    assert len(files) == 1 and files[0].name.startswith("dbc-") and files[0].suffix == ".json"

    def no_parse(path: object) -> None:
        raise AssertionError("parsed again")

    monkeypatch.setattr(layout_mod, "parse_dbc", no_parse)
    assert read_dbc(edges, where) == first


def test_an_edited_dbc_is_read_again(edges: Path, tmp_path: Path) -> None:
    """The cache is named by the file's bytes: an edited DBC gets its own entry, never
    the old layout."""
    where = tmp_path / "cache"
    read_dbc(edges, where)
    edges.write_text(EDGES.replace("(0.01,-5)", "(0.02,-5)"))
    sig = read_dbc(edges, where).get_message_by_name("Mixed").get_signal_by_name("Intel")
    assert sig.scale == 0.02 and len(list(where.iterdir())) == 2


def _damage(cached: Path, how: str) -> None:
    doc = json.loads(cached.read_text())
    # a file that were trusted would also give a wrong id
    doc["layout"]["messages"][-1]["frame_id"] += 1
    if how == "version":
        doc["apest"] = "0.0.0-other"
    elif how == "format":
        doc["format"] = 999
    elif how == "sha":
        doc["sha256"] = "0" * 64
    elif how == "type":
        doc["layout"]["messages"][0]["signals"][0]["length"] = "sixteen"
    elif how == "missing":
        del doc["layout"]["messages"][0]["frame_id"]
    elif how == "bool":
        doc["layout"]["messages"][0]["signals"][0]["scale"] = True
    cached.write_text(json.dumps(doc))


@pytest.mark.parametrize("how", ["version", "format", "sha", "type", "missing", "bool"])
def test_a_stale_or_damaged_cache_file_is_replaced(edges: Path, tmp_path: Path, how: str) -> None:
    """A cache file of another apest version or format, of other bytes, or with a field
    of the wrong type or missing, is not used: the DBC is parsed and the file written
    again, right."""
    where = tmp_path / "cache"
    want = read_dbc(edges, where)
    (cached,) = where.iterdir()
    _damage(cached, how)
    assert read_dbc(edges, where) == want
    assert from_json(json.loads(cached.read_text())["layout"]) == want


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(garbage=st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
def test_any_bytes_in_the_cache_file_give_the_right_layout(tmp_path: Path, garbage: bytes) -> None:
    """Whatever a cache file holds (a torn write, another program's file, JSON of any
    shape), reading the DBC gives its true layout and raises nothing."""
    where = tmp_path / "gcache"
    edges = tmp_path / "g.dbc"
    edges.write_text(EDGES)
    want = parse_dbc(edges)
    read_dbc(edges, where)
    (cached,) = where.iterdir()
    cached.write_bytes(garbage)
    assert read_dbc(edges, where) == want


def test_another_users_cache_file_is_not_trusted(edges: Path, tmp_path: Path) -> None:
    """A cache file owned by someone else could say anything: it is not read (and is
    replaced by the user's own)."""
    if os.getuid() != 0:
        pytest.skip("changing a file's owner needs root")  # the suite runs as root in CI
    where = tmp_path / "cache"
    want = read_dbc(edges, where)
    (cached,) = where.iterdir()
    doc = json.loads(cached.read_text())
    doc["layout"]["messages"][0]["frame_id"] = 1
    cached.write_text(json.dumps(doc))
    os.chown(cached, 4242, -1)
    assert read_dbc(edges, where) == want
    assert cached.stat().st_uid == os.getuid()


def test_an_unwritable_cache_is_no_cache(edges: Path, tmp_path: Path) -> None:
    """A file where the cache directory should be: the DBC is read through cantools,
    with no error, and nothing is left behind."""
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    assert read_dbc(edges, blocker / "apest") == parse_dbc(edges)
    assert read_dbc(edges, None) == parse_dbc(edges)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["edges.dbc", "not-a-dir"]


def test_a_missing_or_bad_dbc_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(LayoutError, match=r"DBC file not found: .*nope\.dbc"):
        read_dbc(tmp_path / "nope.dbc", tmp_path / "c")
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a dbc\n")
    with pytest.raises(LayoutError, match=r"cannot load DBC .*bad\.dbc"):
        read_dbc(bad, tmp_path / "c")
    assert not (tmp_path / "c").exists() or not list((tmp_path / "c").iterdir())


def test_where_the_cache_lives() -> None:
    """APEST_CACHE_DIR first (off: none), then systemd's CacheDirectory, then XDG's,
    then ~/.cache."""
    home = {"HOME": "/home/u"}
    assert cache_dir(home) == Path("/home/u/.cache/apest")
    assert cache_dir({**home, "XDG_CACHE_HOME": "/x"}) == Path("/x/apest")
    assert cache_dir({**home, "XDG_CACHE_HOME": "relative"}) == Path("/home/u/.cache/apest")
    sd = {**home, "XDG_CACHE_HOME": "/x", "CACHE_DIRECTORY": "/var/cache/apest:/other"}
    assert cache_dir(sd) == Path("/var/cache/apest")
    assert cache_dir({**sd, CACHE_ENV: "/mine"}) == Path("/mine")
    for off in ("off", "", "OFF", "0"):
        assert cache_dir({**sd, CACHE_ENV: off}) is None
    assert cache_dir({}) is None


def test_a_warm_start_does_not_import_cantools(tmp_path: Path) -> None:
    """What the daemon builds before its first tick (the engine: decoder and encoder)
    reads its DBC through cantools on the first start only; from the second on, from
    the cache, without loading cantools."""
    code = (
        "import sys; from apest.config import load_config; from apest.engine import Engine; "
        "Engine(load_config()); print('cantools' in sys.modules)"
    )
    env = dict(os.environ, **{CACHE_ENV: str(tmp_path / "c")})
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        ).stdout.strip()
        for _ in range(2)
    ]
    assert runs == ["True", "False"]


def test_the_builtin_layout_is_the_builtin_dbc() -> None:
    """The module's own example, beyond its doctest: the cached read of apest.dbc in
    this run's cache equals a fresh parse."""
    assert read_dbc(BUILTIN_DBC, cache_dir()) == parse_dbc(BUILTIN_DBC)
