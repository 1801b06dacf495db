"""``apest inspect LOG --config FILE``: per configured input, what the log holds."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from apest.cli import main
from apest.text import group_digits


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import foreign_layout  # tests/ helpers
    import synthlog

    tmp = tmp_path_factory.mktemp("inspect")
    apest_log, coach_log = tmp / "apest.log", tmp / "coach.log"
    synthlog.write(apest_log, synthlog.Drive(events=2))
    foreign_layout.reencode(apest_log, coach_log)
    config = tmp / "coach.toml"
    config.write_text(foreign_layout.config_text())
    return {"apest": apest_log, "coach": coach_log, "config": config, "tmp": tmp}


def _row(out: str, label: str) -> list[str]:
    line = next(ln for ln in out.splitlines() if ln.startswith(label + "  "))
    return re.split(r"\s{2,}", line.strip())


def test_every_role_of_a_foreign_log(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["inspect", str(logs["coach"]), "--config", str(logs["config"])]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    n_lines = len(logs["coach"].read_text().splitlines())
    assert f"{group_digits(n_lines)} frames" in out
    speed = _row(out, "FL speed")
    assert speed[:3] == ["FL speed", "WHL_SPD.WHL_SPD_FL", "0x1A0"]
    assert abs(float(speed[4]) - 50.0) < 1.0  # every other 100 Hz frame
    assert speed[7] == "km/h" and speed[8] == "0"
    pressure = _row(out, "RR pressure")
    assert pressure[1:3] == ["BRK_PRES.PRES_RR", "0x2A0"] and "from kPa" in pressure[7]
    assert abs(float(pressure[4]) - 100.0) < 2.0  # its multiplexer page, not every frame
    assert 0.0 <= float(pressure[5]) < float(pressure[6]) < 10.0  # bar, not kPa
    assert "quirks tolerated in EMS2" in out
    assert "other traffic:" in out and "0x000002A0" in out  # the 29-bit namesake
    assert "all 18 configured inputs found" in out
    assert "set can.resample" not in out  # the default interpolates 50 Hz speeds already


def test_missing_roles_are_named_and_exit_1(
    logs: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["inspect", str(logs["apest"]), "--config", str(logs["config"])]) == 1
    out, err = capsys.readouterr()
    n = group_digits(len(logs["apest"].read_text().splitlines()))
    assert f"apest inspect: FL speed: WHL_SPD.WHL_SPD_FL (0x1A0): no frames in {n}\n" in err
    assert err.count("\n") == 18  # every configured role
    assert "0x18FF100B" in out  # the frames it did hold


def test_one_missing_message(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "no_retarder.log"
    lines = logs["coach"].read_text().splitlines()
    log.write_text("\n".join(ln for ln in lines if " 3C0#" not in ln) + "\n")
    assert main(["inspect", str(log), "--config", str(logs["config"])]) == 1
    err = capsys.readouterr().err.splitlines()
    assert [e.split(":")[1].strip() for e in err] == ["retarder_active", "exhaust_brake_active"]


def test_slow_inputs_are_pointed_out(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import foreign_layout

    log = tmp_path / "slow.log"
    foreign_layout.reencode(logs["apest"], log, speed_every=10)  # 10 Hz speeds
    assert main(["inspect", str(log), "--config", str(logs["config"])]) == 0
    out = capsys.readouterr().out
    assert "FL speed: one sample every 100 ms, longer than estimator.stale_after_s" in out
    assert "FL speed: 10.0 Hz is below the 20 Hz" in out


def test_usage_errors_exit_2(
    logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[wheels.FL]\nspeed = "WHL_SPD.NOPE"\n')
    assert main(["inspect", str(logs["coach"]), "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("apest inspect: wheels.FL.speed") and err.count("\n") == 1
    assert main(["inspect", str(tmp_path / "none.log")]) == 2
    assert "no such log file" in capsys.readouterr().err
