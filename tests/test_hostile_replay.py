"""Hostile logs through ``python -m apest replay``: counted, reported, never a crash."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPEEDS, PRESSURES = "18FF100B", "18FF110B"


def _replay(log: Path, report: Path, *extra: str) -> tuple[int, dict[str, Any], str]:
    cmd = [sys.executable, "-m", "apest", "replay", str(log), "--json", str(report), "-q", *extra]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    data = json.loads(report.read_text()) if report.exists() else {}
    return proc.returncode, data, proc.stderr


def _outcome(report: dict[str, Any]) -> dict[str, Any]:
    return {
        w: (r["estimate_bar"], r["state"], [e["reason"] for e in r["rejected_events"]])
        for w, r in report["wheels"].items()
    }


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[str], dict[str, Any]]:
    import synthlog  # tests/ helper

    tmp = tmp_path_factory.mktemp("hostile")
    log = tmp / "clean.log"
    synthlog.write(log, synthlog.Drive(events=3))
    lines = log.read_text().splitlines()
    code, report, err = _replay(log, tmp / "clean.json")
    assert code == 0, err
    return tmp, lines, report


def _write(tmp: Path, name: str, lines: list[str]) -> Path:
    path = tmp / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_garbage_fd_remote_and_error_lines_are_counted_and_change_nothing(
    clean: tuple[Path, list[str], dict[str, Any]],
) -> None:
    tmp, lines, ref = clean
    junk = [
        "garbage",
        "(1700000001.000000) can0 18FF100B#0102",  # cut short: a frame with 2 bytes
        "(1700000001.000000) can0 18FF100B##10102030405060708090A0B0C",
        "(1700000001.000000) can0 123#R",
        "(1700000001.000000) can0 20000080#0000000000000000",
        "\x00\x00\x00",
        "(1700000001.000000) can0 18FF100B#0102030405060",  # odd hex digits
    ]
    noisy: list[str] = []
    for i, line in enumerate(lines):
        noisy.append(line)
        if i % 500 == 250:
            noisy.append(junk[(i // 500) % len(junk)])
    inserted = len(noisy) - len(lines)

    def count(kind: int) -> int:
        return sum(
            1 for i in range(len(lines)) if i % 500 == 250 and (i // 500) % len(junk) == kind
        )

    short, fd = count(1), count(2)  # frames: the decoder counts them, and decodes neither
    code, report, err = _replay(_write(tmp, "noisy.log", noisy), tmp / "noisy.json")
    assert code == 0, err
    assert report["bad_lines"] == inserted - short - fd
    assert report["decode"]["short_dlc"] == short
    assert report["decode"]["fd_mismatch"] == fd > 0  # a CAN FD frame of a classic message
    assert report["frames"] == ref["frames"] + short + fd
    assert "bad lines skipped" in err
    assert _outcome(report) == _outcome(ref)


def test_short_dlc_frames_are_ignored_whole(clean: tuple[Path, list[str], dict[str, Any]]) -> None:
    tmp, lines, _ = clean
    cut = [
        line[: line.index("#") + 9] if SPEEDS in line and i % 7 == 0 else line
        for i, line in enumerate(lines)
    ]
    n_short = sum(1 for a, b in zip(lines, cut, strict=True) if a != b)
    code, report, err = _replay(_write(tmp, "short.log", cut), tmp / "short.json")
    assert code == 0, err
    assert report["decode"]["short_dlc"] == n_short > 0
    assert report["bad_lines"] == 0


def test_not_available_speeds_are_missing_values(
    clean: tuple[Path, list[str], dict[str, Any]],
) -> None:
    tmp, lines, _ = clean
    # FL speed 0xFFFF ("not available") in every wheel-speed frame of the first half
    half = len(lines) // 2
    na = [
        line[: line.index("#") + 1] + "FFFF" + line[line.index("#") + 5 :]
        if SPEEDS in line and i < half
        else line
        for i, line in enumerate(lines)
    ]
    n_na = sum(1 for a, b in zip(lines, na, strict=True) if a != b)
    code, report, err = _replay(_write(tmp, "na.log", na), tmp / "na.json")
    assert code == 0, err
    assert report["decode"]["missing_values"] == n_na > 0
    assert report["decode"]["out_of_range"] == 0


def test_a_log_of_only_unrelated_traffic(tmp_path: Path) -> None:
    lines = [
        f"({1700000000 + i * 0.01:.6f}) can0 0CF00400#{i % 256:02X}00000000000000"
        for i in range(3000)
    ]
    code, report, err = _replay(_write(tmp_path, "other.log", lines), tmp_path / "other.json")
    # no wheel-speed frame at all: the config does not fit the log: exit 2
    assert code == 2, err
    assert err.count("\n") == 1 and "FL speed: " in err and "no frames in 3 000" in err
    assert report["frames"] == 3000
    assert report["decode"]["unknown_id"] == 3000
    assert set(report["never_seen_messages"]) == {
        "EBS_WheelSpeeds",
        "EBS_BrakePressures",
        "EBS_Driver",
        "EBS_Vehicle",
    }
    assert all(
        w["estimate_bar"] is None and not w["observations"] for w in report["wheels"].values()
    )


def test_duplicated_and_out_of_order_timestamps_do_not_crash(
    clean: tuple[Path, list[str], dict[str, Any]],
) -> None:
    tmp, lines, ref = clean
    shuffled = list(lines)
    for i in range(100, len(shuffled) - 1, 97):  # swap neighbours: time goes back by < 1 ms
        shuffled[i], shuffled[i + 1] = shuffled[i + 1], shuffled[i]
    doubled = [
        x for i, line in enumerate(shuffled) for x in ([line, line] if i % 50 == 0 else [line])
    ]
    back = doubled[:2000] + doubled[1000:1200] + doubled[2000:]  # a replayed stretch, 10 s back
    code, report, err = _replay(_write(tmp, "order.log", back), tmp / "order.json")
    assert code == 0, err
    assert report["frames"] == len(back)
    assert report["bad_lines"] == 0
    assert set(report["wheels"]) == set(ref["wheels"])


def test_a_long_gap_is_jumped_not_ticked_through(
    clean: tuple[Path, list[str], dict[str, Any]],
) -> None:
    tmp, lines, ref = clean
    # move the second half 10 hours later: ticking through would need 3.6 million ticks
    half = len(lines) // 2
    late = lines[:half]
    for line in lines[half:]:
        stamp, rest = line.split(") ", 1)
        late.append(f"({float(stamp[1:]) + 36000:.6f}) {rest}")
    code, report, err = _replay(_write(tmp, "gap.log", late), tmp / "gap.json")
    assert code == 0, err
    assert report["frames"] == ref["frames"]
    # ticking through would also publish 10 h of estimates (1.8 million frames)
    assert report["published_frames"] < ref["published_frames"] + 1000
