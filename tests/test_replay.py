"""Replay end to end on synthetic drives with known onsets (tests/synthlog.py).

Physics the tolerances come from: eq. 36 with h = 50 is a centred difference, so
the acceleration the method assigns to a sample already contains the speed h dt =
0.5 s later. The thesis profile's point of deviation therefore lies before the true
onset by up to 0.5 s, never after it; with the synthetic 1 bar/s ramp and
application pressures of 0.35 - 0.50 bar the onset comes 0.35 - 0.5 s after the
pressure starts to rise, so the thesis reads the pressure at the event's very first
samples (0.01 - 0.02 bar). The default profile's event fit places the onset itself,
within a few hundredths of a second and of a bar. The windows below are the
measured ones with a margin (see ``WINDOWS``).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import pytest
import synthlog

from apest.cli import main
from apest.config import load_config
from apest.io.frames import parse_line
from apest.replay.bulk import fast_replay_log
from apest.replay.streaming import StrictError, replay_log

REPO = Path(__file__).resolve().parents[1]
DB = cantools.database.load_file(str(REPO / "dbc" / "apest.dbc"))
H_DT = 0.5  # s: h = 50 samples at 100 Hz
EVENTS = 3


@dataclass(frozen=True)
class Window:
    """Where a profile's observations fall: the time of each against the true onset
    (s), and its pressure, against the wheel's application pressure (``app + lo`` to
    ``app + hi``) or, ``absolute``, in bar."""

    t_lo: float
    t_hi: float
    p_lo: float
    p_hi: float
    absolute: bool = False


WINDOWS = {
    # measured (synthlog, noise 0.01 km/h, seed 1; both drives, every wheel): t - onset
    # -0.025 .. +0.075 s, p - app -0.032 .. +0.066 bar. The margins leave room for a few
    # ms of tick placement (a few thousandths of a bar on the 1 bar/s ramp), not for a
    # reading 0.1 bar off.
    "default": Window(-0.06, 0.11, -0.06, 0.095),
    # measured: t - onset -0.49 .. -0.34 s (the 0.5 s look-ahead of eq. 36), p 0.010 ..
    # 0.020 bar, i.e. the first samples of the 1 bar/s ramp
    "thesis": Window(-H_DT, -0.3, 0.005, 0.035, absolute=True),
}
STATES = {"init", "learning", "valid", "stale", "fault"}


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, Any]]]:
    d = tmp_path_factory.mktemp("logs")
    out = {}
    for name, braked in (("single", ("FL",)), ("all", synthlog.WHEELS)):
        path = d / f"{name}.log"
        drive = synthlog.Drive(braked=braked, noise_kmh=0.01, events=EVENTS)
        out[name] = (path, synthlog.write(path, drive))
    return out


@pytest.fixture(scope="module")
def reports(logs: dict) -> dict[tuple[str, str], dict[str, Any]]:  # type: ignore[type-arg]
    return {
        (name, prof): replay_log(path, load_config(profile=prof)).report
        for name, (path, _) in logs.items()
        for prof in ("default", "thesis")
    }


def _check_report_shape(report: dict[str, Any]) -> None:
    json.dumps(report)  # serialisable as the contract's JSON
    assert isinstance(report["apest_version"], str) and report["apest_version"]
    assert set(report["wheels"]) == {"FL", "FR", "RL", "RR"}
    for w in report["wheels"].values():
        assert w["estimate_bar"] is None or isinstance(w["estimate_bar"], float)
        assert w["state"] in STATES
        assert isinstance(w["observations"], list)
        for o in w["observations"]:
            assert isinstance(o["t"], float) and isinstance(o["pressure_bar"], float)
        ts = [o["t"] for o in w["observations"]]
        assert ts == sorted(ts)  # in time order
        assert isinstance(w["rejected_events"], list)
        for r in w["rejected_events"]:
            assert isinstance(r["t"], float) and isinstance(r["reason"], str)
        if not w["observations"]:
            assert w["estimate_bar"] is None


@pytest.mark.parametrize("name", ["single", "all"])
@pytest.mark.parametrize("profile", ["default", "thesis"])
def test_report_follows_the_contract(reports: dict, name: str, profile: str) -> None:
    report = reports[(name, profile)]
    _check_report_shape(report)
    assert report["profile"] == profile
    assert report["bad_lines"] == 0
    assert report["decode"]["short_dlc"] == 0 and report["decode"]["out_of_range"] == 0
    assert report["never_seen_messages"] == []


def _detections(w: dict[str, Any]) -> list[tuple[float, float | None]]:
    """Every event's point of deviation: accepted observations and rejected events."""
    out = [(o["t"], o["pressure_bar"]) for o in w["observations"]]
    out += [(r["t"], None) for r in w["rejected_events"]]
    return sorted(out)


def _assert_near_onsets(
    w: dict[str, Any], onsets: list[float], app: float, profile: str, *, observations: bool
) -> None:
    win = WINDOWS[profile]
    points: list[tuple[float, float | None]] = list(_obs(w)) if observations else _detections(w)
    assert len(points) == len(onsets), (points, onsets)
    base = 0.0 if win.absolute else app
    for (t, p), onset in zip(points, onsets, strict=True):
        assert onset + win.t_lo <= t <= onset + win.t_hi, (t - onset, p)
        if p is not None:
            assert base + win.p_lo <= p <= base + win.p_hi, (p, app)


def _obs(w: dict[str, Any]) -> list[tuple[float, float]]:
    return [(o["t"], o["pressure_bar"]) for o in w["observations"]]


def test_thesis_single_wheel_observations_at_the_onsets(reports: dict, logs: dict) -> None:
    report = reports[("single", "thesis")]
    truth = logs["single"][1]
    fl = report["wheels"]["FL"]
    onsets = [o["FL"] for o in truth["onsets"]]
    assert len(onsets) == EVENTS
    _assert_near_onsets(fl, onsets, truth["app_bar"]["FL"], "thesis", observations=True)
    assert fl["state"] == "learning"  # 3 of the 5 observations that make it valid
    assert fl["estimate_bar"] is not None
    for name in ("FR", "RL", "RR"):  # never braked: no events at all
        w = report["wheels"][name]
        assert w["observations"] == [] and w["rejected_events"] == []
        assert w["state"] == "init"


def test_thesis_all_wheels_observations_at_their_onsets(reports: dict, logs: dict) -> None:
    report = reports[("all", "thesis")]
    truth = logs["all"][1]
    for name in synthlog.WHEELS:
        onsets = [o[name] for o in truth["onsets"]]
        _assert_near_onsets(
            report["wheels"][name], onsets, truth["app_bar"][name], "thesis", observations=True
        )


@pytest.mark.parametrize("name", ["single", "all"])
def test_default_profile_detects_every_event_near_its_onset(
    reports: dict, logs: dict, name: str
) -> None:
    report = reports[(name, "default")]
    truth = logs[name][1]
    for wheel in truth["onsets"][0]:
        onsets = [o[wheel] for o in truth["onsets"]]
        _assert_near_onsets(
            report["wheels"][wheel], onsets, truth["app_bar"][wheel], "default", observations=False
        )


def test_default_profile_learns_healthy_brakes_instead_of_declaring_them_faulty(
    reports: dict, logs: dict
) -> None:
    """The bug this guards (design, default profile, once): on a clean drive with 1 bar/s
    ramps the h = 50 look-ahead put the point of deviation at the event's first sample
    (0.01 bar), the plausibility window (>= 0.05 bar) rejected every event as
    implausible_observation, and after fault_after = 3 of them every braked wheel said
    "fault": a healthy truck flagged faulty that never learned. Now every event is an
    observation at the onset and the estimate is the application pressure."""
    for name in ("single", "all"):
        report = reports[(name, "default")]
        truth = logs[name][1]
        for wheel in truth["onsets"][0]:
            w = report["wheels"][wheel]
            app = truth["app_bar"][wheel]
            assert w["rejected_events"] == [], (name, wheel)
            assert w["state"] == "learning", (name, wheel)  # 3 of the 5 that make it valid
            onsets = [o[wheel] for o in truth["onsets"]]
            _assert_near_onsets(w, onsets, app, "default", observations=True)
            # measured: within 0.058 bar of app (RL, whose readings are the highest)
            assert abs(w["estimate_bar"] - app) <= 0.075, (name, wheel, w["estimate_bar"])


def test_replay_is_deterministic(logs: dict, reports: dict) -> None:
    path = logs["all"][0]
    again = replay_log(path, load_config(profile="thesis")).report
    assert again == reports[("all", "thesis")]


# -- published frames ------------------------------------------------------------------


def test_out_log_frames_decode_with_the_contract_dbc(logs: dict, tmp_path: Path) -> None:
    path = logs["single"][0]
    out = tmp_path / "frames.log"
    result = replay_log(path, load_config(profile="thesis"), out_log=out)
    lines = out.read_text(encoding="ascii").splitlines()
    assert len(lines) == result.published > 0
    counts: dict[str, int] = {}
    last: dict[str, dict[str, Any]] = {}
    for line in lines:
        f = parse_line(line)
        assert f.extended and len(f.data) == 8
        msg = DB.get_message_by_frame_id(f.can_id)
        last[msg.name] = msg.decode(f.data, decode_choices=False)
        counts[msg.name] = counts.get(msg.name, 0) + 1
    assert set(counts) == {f"APEST_Estimate{w}" for w in synthlog.WHEELS} | {"APEST_Status"}
    seconds = result.ticks * 0.01
    for w in synthlog.WHEELS:
        assert counts[f"APEST_Estimate{w}"] == pytest.approx(10 * seconds, abs=2)  # 10 Hz
    assert counts["APEST_Status"] == pytest.approx(seconds, abs=2)  # 1 Hz
    fl = result.report["wheels"]["FL"]
    final = last["APEST_EstimateFL"]
    assert final["ApplicationPressure"] == pytest.approx(fl["published_bar"], abs=0.0006)
    assert final["ObservationCount"] == len(fl["observations"])
    assert final["LastObservedPressure"] == pytest.approx(
        fl["observations"][-1]["pressure_bar"], abs=0.0006
    )
    states = {0: "init", 1: "learning", 2: "valid", 3: "stale", 4: "fault"}
    assert states[final["EstimateState"]] == fl["state"]
    fr = last["APEST_EstimateFR"]
    assert fr["ObservationCount"] == 0
    assert math.isnan(fr["LastObservedPressure"]) or fr["LastObservedPressure"] > 64.255


# -- bad lines ---------------------------------------------------------------------------


def _with_bad_lines(src: Path, dst: Path, bad: dict[int, str]) -> None:
    lines = src.read_text(encoding="ascii").splitlines()[:2000]
    for lineno in sorted(bad):
        lines.insert(lineno - 1, bad[lineno])
    dst.write_text("\n".join(lines) + "\n", encoding="ascii")


BAD = {5: "garbage", 120: "(1700000001.0) can0 18FF100B#0G", 700: "(x) can0 18FF100B#00"}


def test_bad_lines_counted_with_line_numbers(logs: dict, tmp_path: Path) -> None:
    path = tmp_path / "bad.log"
    _with_bad_lines(logs["single"][0], path, BAD)
    result = replay_log(path, load_config())
    assert result.bad_line_count == len(BAD)
    assert [b.lineno for b in result.bad_lines] == sorted(BAD)
    report = result.report
    assert report["bad_lines"] == len(BAD)
    assert [b["line"] for b in report["bad_line_examples"]] == sorted(BAD)
    assert result.frames == 2000


def test_never_seen_messages_are_the_ones_never_seen(logs: dict, tmp_path: Path) -> None:
    """A message seen once is seen; one never seen is named (both replays)."""
    vehicle = f" {DB.get_message_by_name('EBS_Vehicle').frame_id:08X}#"
    lines = logs["single"][0].read_text(encoding="ascii").splitlines()[:2000]
    first = next(i for i, line in enumerate(lines) if vehicle in line)
    once, never = tmp_path / "once.log", tmp_path / "never.log"
    once.write_text("\n".join(ln for i, ln in enumerate(lines) if i == first or vehicle not in ln))
    never.write_text("\n".join(ln for ln in lines if vehicle not in ln))
    for replay in (replay_log, fast_replay_log):
        assert replay(once, load_config()).report["never_seen_messages"] == []
        assert replay(never, load_config()).report["never_seen_messages"] == ["EBS_Vehicle"]


def test_strict_stops_at_the_first_bad_line(logs: dict, tmp_path: Path) -> None:
    path = tmp_path / "bad.log"
    _with_bad_lines(logs["single"][0], path, BAD)
    with pytest.raises(StrictError, match=r"bad\.log:5:"):
        replay_log(path, load_config(), strict=True)


def test_missing_log_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        replay_log(tmp_path / "nope.log", load_config())


def test_a_directory_is_named_as_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Not 'no such log file': it exists, and apest fleet is what replays directories."""
    for replay in (replay_log, fast_replay_log):
        with pytest.raises(IsADirectoryError, match="is a directory, not a log file"):
            replay(tmp_path, load_config())
    assert main(["replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path} is a directory, not a log file (apest fleet replays directories)" in err


# -- the command line (subprocesses: a few only) ---------------------------------------


def _apest(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "apest", "replay", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cli_json_and_out_log(logs: dict, tmp_path: Path) -> None:
    report, frames = tmp_path / "r.json", tmp_path / "f.log"
    p = _apest(str(logs["single"][0]), "-q", "--profile", "thesis", "--json", str(report),
               "--out-log", str(frames))  # fmt: skip
    assert p.returncode == 0, p.stderr
    data = json.loads(report.read_text())
    _check_report_shape(data)
    assert data["profile"] == "thesis"
    assert len(data["wheels"]["FL"]["observations"]) == EVENTS
    first = parse_line(frames.read_text().splitlines()[0])
    DB.decode_message(first.can_id, first.data)


def test_cli_strict_exit_1(logs: dict, tmp_path: Path) -> None:
    path = tmp_path / "bad.log"
    _with_bad_lines(logs["single"][0], path, BAD)
    p = _apest(str(path), "-q", "--strict")
    assert p.returncode == 1
    assert p.stderr.count("\n") == 1 and ":5:" in p.stderr


def test_cli_missing_file_exit_2(tmp_path: Path) -> None:
    p = _apest(str(tmp_path / "nope.log"), "-q")
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1
    assert p.stderr.startswith("apest replay:") and "nope.log" in p.stderr
    assert "Traceback" not in p.stderr


def test_cli_bad_config_exit_2(logs: dict, tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[estimator.filter]\nkd = 3.0\n")
    p = _apest(str(logs["single"][0]), "-q", "--config", str(cfg))
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1
    assert "estimator.filter.kd = 3.0" in p.stderr


def test_log_gap_during_an_event_rejects_it_as_stale(logs: dict, tmp_path: Path) -> None:
    # cut 9.0 - 12.0 s: the first event's aligned (0.5 s late) stream is still on then
    src, truth = logs["single"]
    cut = tmp_path / "gap.log"
    lines = [
        line
        for line in src.read_text(encoding="ascii").splitlines()
        if not 9.0 <= float(line[1 : line.index(")")]) - synthlog.T0 < 12.0
    ]
    cut.write_text("\n".join(lines) + "\n", encoding="ascii")
    result = replay_log(cut, load_config(profile="thesis"))
    fl = result.report["wheels"]["FL"]
    assert [r["reason"] for r in fl["rejected_events"]] == ["stale_inputs"]
    onsets = [o["FL"] for o in truth["onsets"]][1:]
    _assert_near_onsets(fl, onsets, truth["app_bar"]["FL"], "thesis", observations=True)
    assert result.events and result.ticks > 0


def test_observation_t_is_the_log_timestamp_of_the_pressure_it_reports(
    logs: dict, reports: dict
) -> None:
    path = logs["all"][0]
    pressures = DB.get_message_by_name("EBS_BrakePressures")
    frames = {}
    for line in path.read_text(encoding="ascii").splitlines():
        f = parse_line(line)
        if f.can_id == pressures.frame_id:
            frames[round(f.t, 6)] = pressures.decode(f.data)
    for name, w in reports[("all", "thesis")]["wheels"].items():
        assert w["observations"]
        for o in w["observations"]:
            frame = frames[round(o["t"], 6)]  # a real pressure frame's own timestamp
            assert o["pressure_bar"] == pytest.approx(frame[f"BrakePressure{name}"], abs=1e-6)
