"""``apest report REPORT.json [--plot FILE.png]``: the per-wheel figure and table of a report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import synthlog

from apest.cli import main
from apest.plots.report import plot_report

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def report_json(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rp")
    log = d / "drive.log"
    synthlog.write(log, synthlog.Drive(events=4, flags={1: ("RetarderActive", 1)}))
    out = d / "drive.json"
    assert main(["replay", str(log), "--json", str(out), "--quiet"]) == 0
    return out


def test_figure_shows_every_observation_and_rejection(report_json: Path, tmp_path: Path) -> None:
    report = json.loads(report_json.read_text())
    png = tmp_path / "r.png"
    drawn = plot_report(report, png)
    assert png.read_bytes()[:8] == PNG and png.stat().st_size > 30000
    for name, w in report["wheels"].items():
        assert drawn[name] == {
            "observations": len(w["observations"]),
            "rejected": len(w["rejected_events"]),
        }
    assert sum(d["rejected"] for d in drawn.values()) >= 4  # the retarder event, every wheel
    assert sum(d["observations"] for d in drawn.values()) >= 8


def test_command_writes_the_png(report_json: Path, tmp_path: Path) -> None:
    png = tmp_path / "cli.png"
    assert main(["report", str(report_json), "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG


def test_contract_minimal_report_with_an_empty_wheel(tmp_path: Path) -> None:
    wheel: dict[str, Any] = {
        "estimate_bar": 0.43,
        "state": "valid",
        "observations": [
            {"t": 1700000123.45, "pressure_bar": 0.44},
            {"t": 1.7e9 + 200, "pressure_bar": 0.42},
        ],
        "rejected_events": [
            {"t": 1700000150.0, "reason": "turning"},
            {"t": 1.7e9 + 9, "reason": "new"},
        ],
    }
    empty = {"estimate_bar": None, "state": "init", "observations": [], "rejected_events": []}
    report = {"apest_version": "x", "wheels": {"FL": wheel, "FR": empty}}
    drawn = plot_report(report, tmp_path / "m.png")
    assert drawn == {
        "FL": {"observations": 2, "rejected": 2},
        "FR": {"observations": 0, "rejected": 0},
    }


def test_table_without_plot(report_json: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(report_json)]) == 0
    out = capsys.readouterr().out.splitlines()
    report = json.loads(report_json.read_text())
    # the replay's own table (apest.replay.report.summary_table): header, dashes, wheels
    assert out[0].split()[:3] == ["wheel", "state", "estimate"]
    assert [line.split()[0] for line in out[2:]] == list(report["wheels"])
    fl = report["wheels"]["FL"]
    assert out[2].split()[1:] == [
        fl["state"],
        f"{fl['estimate_bar']:.3f}",
        f"{fl['spread_bar']:.3f}",
        str(len(fl["observations"])),
        str(len(fl["rejected_events"])),
    ]


@pytest.mark.parametrize(
    ("content", "why"),
    [("not json", "not JSON"), ('{"wheels": 3}', "not a replay report"), (None, "cannot read")],
)
def test_bad_report_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str | None, why: str
) -> None:
    p = tmp_path / "bad.json"
    if content is not None:
        p.write_text(content)
    assert main(["report", str(p), "--plot", str(tmp_path / "x.png")]) == 2
    assert why in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
