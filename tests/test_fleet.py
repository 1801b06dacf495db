"""``apest fleet`` on two simulated trucks: one with even brakes, one with a stiff RL brake.

Each truck has two logs (a later one first in path order), so the table also
shows the time ordering and the learned state carried from log to log.
"""

from __future__ import annotations

import csv
import gzip
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from apest.cli import main
from apest.config import load_config
from apest.engine import Engine
from apest.fleet.run import FleetResult, run_fleet
from apest.fleet.table import COLUMNS, Trend
from apest.replay.bulk import replay_with
from apest.sim.output import write_outputs

SHIFT_S = 1000.0
BRAKES = {
    "truckA": "{ FL = 0.40, FR = 0.40, RL = 0.40, RR = 0.40 }",
    "truckB": "{ FL = 0.40, FR = 0.40, RL = 0.75, RR = 0.40 }",
}


def _scenario(path: Path, brakes: str) -> Path:
    path.write_text(
        "[scenario]\nname = 'fleet'\nduration_s = 120.0\npressure_step_bar = 0.05\n"
        "[driver]\nclutch_open_probability = 1.0\nmodes = { all_wheels = 1.0 }\n"
        f"[events]\nnormal = 1.0\n[brakes]\napplication_pressure_bar = {brakes}\n",
        encoding="utf-8",
    )
    return path


def _shift(src: Path, dst: Path, by: float) -> None:
    out = []
    for line in src.read_text(encoding="ascii").splitlines():
        stamp, rest = line.split(")", 1)
        out.append(f"({float(stamp[1:]) + by:.6f}){rest}")
    dst.write_text("\n".join(out) + "\n", encoding="ascii")
    src.unlink()


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fleet")
    for truck, brakes in BRAKES.items():
        sc = _scenario(root / f"{truck}.toml", brakes)
        d = root / "logs" / truck
        write_outputs(str(sc), 1, d / "b_early.log", root / "t.json", 120.0)
        write_outputs(str(sc), 2, d / "tmp.log", root / "t.json", 120.0)
        _shift(d / "tmp.log", d / "a_late.log", SHIFT_S)  # later in time, first by name
    return root / "logs"


@pytest.fixture(scope="module")
def result(fleet_dir: Path) -> FleetResult:
    return run_fleet([fleet_dir])


def _rows(result: FleetResult) -> dict[tuple[str, str], dict[str, object]]:
    return {(str(r["vehicle"]), str(r["wheel"])): r for r in result.rows}


def test_table_names_the_stiff_brake(result: FleetResult) -> None:
    rows = _rows(result)
    assert sorted(rows) == [(t, w) for t in BRAKES for w in ("FL", "FR", "RL", "RR")]
    stiff = rows["truckB", "RL"]
    assert 0.65 < float(stiff["estimate_bar"]) < 0.85  # type: ignore[arg-type]
    assert stiff["flag_others"] == 1 and stiff["flag_nominal"] == 1
    assert float(stiff["dev_others_bar"]) > 0.2  # type: ignore[arg-type]
    for key, r in rows.items():
        assert r["logs"] == 2 and r["state"] == "valid"
        assert int(r["observations"]) >= 6  # type: ignore[call-overload]
        assert 0 < float(r["spread_bar"]) < 0.05  # type: ignore[arg-type]
        if key != ("truckB", "RL"):
            assert abs(float(r["estimate_bar"]) - 0.40) < 0.05, key  # type: ignore[arg-type]
            assert r["flag_others"] == 0 and r["flag_nominal"] == 0, key
    assert result.problems == []


def test_time_span_covers_both_logs(result: FleetResult) -> None:
    r = _rows(result)["truckA", "FL"]
    first, last = float(r["t_first"]), float(r["t_last"])  # type: ignore[arg-type]
    assert first == pytest.approx(1_700_000_000.0, abs=0.01)
    assert last == pytest.approx(1_700_000_000.0 + SHIFT_S + 120.0, abs=0.05)
    assert str(r["t_first_utc"]).startswith("2023-11-14T22:13:20")


def test_state_is_carried_from_the_earlier_log_to_the_later(
    fleet_dir: Path, result: FleetResult
) -> None:
    cfg = load_config()
    d = fleet_dir / "truckA"
    first = Engine(cfg)
    replay_with(first, d / "b_early.log")
    second = Engine(cfg)
    second.estimator.restore(first.estimator.state_dict())
    report = replay_with(second, d / "a_late.log").result.report
    alone = replay_with(Engine(cfg), d / "a_late.log").result.report
    rows = _rows(result)
    for w in ("FL", "FR", "RL", "RR"):
        assert rows["truckA", w]["estimate_bar"] == report["wheels"][w]["estimate_bar"]
        assert report["wheels"][w]["observation_count"] > alone["wheels"][w]["observation_count"]


def test_bad_files_are_reported_and_skipped(
    fleet_dir: Path, result: FleetResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    junk = tmp_path / "truckC"
    junk.mkdir()
    (junk / "garbage.log").write_bytes(b"\x00\xffnot a log\n" * 50)
    (junk / "broken.log.gz").write_bytes(gzip.compress(b"(1.0) can0 18FF100B#00\n" * 9)[:20])
    other = tmp_path / "truckD"
    other.mkdir()
    (other / "other_bus.log").write_text("(1.000000) can0 0CF00400#0011223344556677\n")
    out = tmp_path / "fleet.csv"
    code = main([
        "fleet", str(fleet_dir), str(junk), str(other), str(tmp_path / "missing"),
        "--out", str(out), "--quiet",
    ])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 0
    assert len(err) == 4, err
    for name in ("garbage.log", "broken.log.gz", "other_bus.log", "missing"):
        assert sum(name in line for line in err) == 1, (name, err)
    with open(out, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == COLUMNS
    assert {r["vehicle"] for r in rows} == set(BRAKES)
    assert [r["estimate_bar"] for r in rows] == [str(r["estimate_bar"]) for r in result.rows]


def test_the_table_of_an_earlier_run_among_the_logs_is_not_a_log(
    fleet_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``.csv`` is a log format too: the table written into the logs' directory is
    not read back as a log on the next run (one named explicitly still is)."""
    logs = tmp_path / "logs"
    (logs / "truckA").mkdir(parents=True)
    for log in (fleet_dir / "truckA").glob("*.log"):
        (logs / "truckA" / log.name).write_bytes(log.read_bytes())
    out = logs / "truckA" / "fleet.csv"
    for _ in range(2):
        assert main(["fleet", str(logs), "--out", str(out), "--quiet"]) == 0
        assert capsys.readouterr().err == ""
    with open(out, newline="", encoding="utf-8") as fh:
        assert {r["logs"] for r in csv.DictReader(fh)} == {"2"}
    assert main(["fleet", str(logs), str(out), "--out", str(tmp_path / "t.csv"), "-q"]) == 0
    assert "skipped" in capsys.readouterr().err


def test_nothing_to_replay_says_why_and_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty"
    (empty / "notes").mkdir(parents=True)
    (empty / "notes" / "readme.md").write_text("no logs here\n", encoding="utf-8")
    assert main(["fleet", str(empty), "--out", str(tmp_path / "a.csv"), "-q"]) == 1
    err = capsys.readouterr().err
    assert f"no log files found in {empty} (looked for *.log, *.asc" in err, err
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "noise.log").write_bytes(b"\x00\x01 not a log\n")
    assert main(["fleet", str(junk), "--out", str(tmp_path / "b.csv"), "-q"]) == 1
    err = capsys.readouterr().err
    assert "skipped" in err and "no vehicle could be replayed" in err, err
    assert "no log files found" not in err
    with open(tmp_path / "b.csv", newline="", encoding="utf-8") as fh:
        assert next(csv.reader(fh)) == list(COLUMNS)  # the table, empty but for its header


def test_mapping_file_names_the_vehicles(fleet_dir: Path, tmp_path: Path) -> None:
    m = tmp_path / "vehicles.csv"
    late_b = fleet_dir / "truckB" / "a_late.log"
    m.write_text(
        f"path,vehicle\n{fleet_dir / 'truckA'},SE-123\n{late_b},SE-456\n", encoding="utf-8"
    )
    res = run_fleet([fleet_dir], mapping=m)
    logs = {str(r["vehicle"]): r["logs"] for r in res.rows}
    assert logs == {"SE-123": 2, "SE-456": 1, "truckB": 1}


def test_a_vehicle_directory_of_links_names_its_own_vehicle(
    fleet_dir: Path, result: FleetResult, tmp_path: Path
) -> None:
    """Per-vehicle directories of symbolic links into one archive: each link counts
    where it is (the vehicle's directory), not where it points (the archive's)."""
    archive = tmp_path / "archive"
    archive.mkdir()
    for truck in BRAKES:
        for log in sorted((fleet_dir / truck).glob("*.log")):
            (archive / f"{truck}_{log.name}").write_bytes(log.read_bytes())
            link = tmp_path / "vehicles" / f"{truck}_linked" / log.name
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(archive / f"{truck}_{log.name}")
    linked = run_fleet([tmp_path / "vehicles"])
    strip = {f"{t}_linked": t for t in BRAKES}
    assert [{**r, "vehicle": strip[str(r["vehicle"])]} for r in linked.rows] == result.rows
    # a mapping names the links' directory, or else the archive the targets are in
    m = tmp_path / "vehicles.csv"
    m.write_text("vehicles/truckA_linked,SE-123\narchive,ARCHIVE\n", encoding="utf-8")
    mapped = run_fleet([tmp_path / "vehicles"], mapping=m)
    assert sorted({str(r["vehicle"]) for r in mapped.rows}) == ["ARCHIVE", "SE-123"]
    # a second link to a log already found is named, not silently dropped; a file
    # named twice (its directory and itself) is simply replayed once
    twin = tmp_path / "vehicles" / "truckC_linked" / "twin.log"
    twin.parent.mkdir()
    first = sorted((tmp_path / "vehicles" / "truckA_linked").glob("*.log"))[0]
    twin.symlink_to(first.resolve())
    again = run_fleet([tmp_path / "vehicles", first])
    assert again.problems == [(str(twin), f"the same file as {first}, replayed once")]
    assert [{**r, "vehicle": strip[str(r["vehicle"])]} for r in again.rows] == result.rows


def test_jobs_and_dask_give_the_same_table(fleet_dir: Path, result: FleetResult) -> None:
    assert run_fleet([fleet_dir], jobs=2).rows == result.rows
    pytest.importorskip("dask.distributed")
    dask_rows = run_fleet([fleet_dir], jobs=2, dask="local", dask_processes=False).rows
    assert dask_rows == result.rows


def test_plot_is_written(result: FleetResult, tmp_path: Path) -> None:
    from apest.plots.fleet import plot_fleet

    png = tmp_path / "fleet.png"
    plot_fleet(result, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000


# -- drift: a truck whose RL brake needs more pressure week after week, and a steady one ----

DAY_S = 86400.0
#: the logs' days; the drifting truck's RL brake gains 0.05 bar from one to the next
DRIFT_DAYS = (0, 5, 10, 15, 20, 25)


@pytest.fixture(scope="module")
def drift_result(tmp_path_factory: pytest.TempPathFactory) -> FleetResult:
    root = tmp_path_factory.mktemp("drift")
    for seed, truck, gain in ((10, "drifter", 0.05), (20, "steady", 0.0)):
        d = root / "logs" / truck
        for i, day in enumerate(DRIFT_DAYS):
            rl = 0.40 + gain * i
            brakes = f"{{ FL = 0.40, FR = 0.40, RL = {rl:.2f}, RR = 0.40 }}"
            sc = _scenario(root / f"{truck}{i}.toml", brakes)
            write_outputs(str(sc), seed + i, d / "tmp.log", root / "t.json", 120.0)
            _shift(d / "tmp.log", d / f"day{day:02d}.log", day * DAY_S)
    return run_fleet([root / "logs"])


def test_a_drifting_brake_is_flagged_and_the_steady_ones_are_not(
    drift_result: FleetResult,
) -> None:
    rows = _rows(drift_result)
    rl = rows["drifter", "RL"]
    # 0.05 bar per 5 days is 0.3 bar per 30 days
    assert float(rl["drift_bar_per_30d"]) == pytest.approx(0.3, abs=0.05)  # type: ignore[arg-type]
    assert 0 < float(rl["drift_se_bar_per_30d"]) < 0.05  # type: ignore[arg-type]
    assert rl["flag_drift"] == 1
    for key, r in rows.items():
        assert r["obs_days"] == len(DRIFT_DAYS), key
        assert float(r["obs_span_days"]) == pytest.approx(25.0, abs=0.01)  # type: ignore[arg-type]
        if key != ("drifter", "RL"):
            assert abs(float(r["drift_bar_per_30d"])) < 0.05, (key, r)  # type: ignore[arg-type]
            assert r["flag_drift"] == 0, (key, r)


def test_no_drift_is_given_over_a_short_span(result: FleetResult) -> None:
    for r in result.rows:  # two logs 1000 s apart: one day, under the 7 days asked for
        assert r["obs_days"] == 1 and float(r["obs_span_days"]) < 0.02  # type: ignore[arg-type]
        assert r["drift_bar_per_30d"] == r["drift_se_bar_per_30d"] == r["flag_drift"] == ""


def test_drift_needs_five_days_even_over_a_long_span() -> None:
    from apest.fleet.table import drift_flags

    assert drift_flags(4, 25 * DAY_S, (0.3, 0.01), limit=0.05, min_days=7.0)["flag_drift"] == ""
    assert drift_flags(5, 25 * DAY_S, (0.3, 0.01), limit=0.05, min_days=7.0)["flag_drift"] == 1
    assert drift_flags(5, 6 * DAY_S, (0.3, 0.01), limit=0.05, min_days=7.0)["flag_drift"] == ""


@given(st.lists(st.tuples(st.floats(0.0, 1e8), st.floats(0.0, 2.0)), min_size=3, max_size=40))
def test_trend_is_the_least_squares_line_through_the_daily_means(
    pts: list[tuple[float, float]],
) -> None:
    tr = Trend()
    days: dict[int, list[tuple[float, float]]] = {}
    for t, p in pts:
        tr.add(t, p)
        days.setdefault(int(t // DAY_S), []).append((t, p))
    means = np.array([np.mean(v, axis=0) for v in days.values()])
    got = tr.drift()
    assert tr.days == len(days)
    assert tr.span_s == pytest.approx(max(t for t, _ in pts) - min(t for t, _ in pts))
    if len(days) < 3:
        assert got is None
        return
    assert got is not None
    ts, ps = means[:, 0] / DAY_S, means[:, 1]
    (slope, icpt), cov = np.polyfit(ts - ts.min(), ps, 1, cov="unscaled")
    res = ps - np.polyval([slope, icpt], ts - ts.min())
    se = math.sqrt(float(res @ res) / (len(ts) - 2) * cov[0, 0])
    assert got[0] == pytest.approx(30 * slope, rel=1e-6, abs=1e-9)
    assert got[1] == pytest.approx(30 * se, rel=1e-5, abs=1e-9)


def test_drift_plot_is_written(drift_result: FleetResult, tmp_path: Path) -> None:
    from apest.plots.fleet import plot_fleet

    png = tmp_path / "drift.png"
    plot_fleet(drift_result, png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000


def test_parquet_table_is_the_csv_typed(fleet_dir: Path, tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    csv_out, pq_out = tmp_path / "fleet.csv", tmp_path / "fleet.parquet"
    for out in (csv_out, pq_out):
        assert main(["fleet", str(fleet_dir), "--out", str(out), "--quiet"]) == 0
    with open(csv_out, newline="", encoding="utf-8") as fh:
        want = list(csv.DictReader(fh))
    got = pq.read_table(pq_out)
    assert got.column_names == list(COLUMNS)
    types = {f.name: str(f.type) for f in got.schema}
    assert types["observations"] == "int64" and types["flag_others"] == "bool"
    assert types["estimate_bar"] == "double" and types["t_first_utc"] == "timestamp[ms, tz=UTC]"
    rows = got.to_pylist()
    assert len(rows) == len(want) == 8
    for g, w in zip(rows, want, strict=True):
        for col in COLUMNS:
            if w[col] == "":
                assert g[col] is None, col
            elif isinstance(g[col], bool):
                assert g[col] == (w[col] == "1"), col
            elif isinstance(g[col], float):
                assert g[col] == float(w[col]), col
            elif col.endswith("_utc"):
                assert g[col].isoformat().replace("+00:00", "Z") == w[col], col
            else:
                assert str(g[col]) == w[col], col


def test_parquet_without_pyarrow_is_a_usage_error_before_any_replay(
    fleet_dir: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import fails as if not installed
    monkeypatch.setattr("apest.fleet.run.run_fleet", lambda *a, **k: pytest.fail("replayed"))
    code = main(["fleet", str(fleet_dir), "--out", str(tmp_path / "f.parquet"), "--quiet"])
    assert code == 2
    assert "pip install 'apest[parquet]'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flag", "value", "says"),
    [
        ("--threshold-bar", "0", "--threshold-bar must be > 0"),
        ("--drift-bar", "-0.1", "--drift-bar must be > 0"),
        ("--drift-min-days", "-1", "--drift-min-days must be >= 0"),
    ],
)
def test_bad_thresholds_are_usage_errors(
    fleet_dir: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    flag: str,
    value: str,
    says: str,
) -> None:
    out = tmp_path / "f.csv"
    assert main(["fleet", str(fleet_dir), "--out", str(out), flag, value, "--quiet"]) == 2
    assert says in capsys.readouterr().err
    assert not out.exists()
