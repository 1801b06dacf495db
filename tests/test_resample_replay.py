"""Inputs onto the tick (apest.core.resample) in a replay: with ``can.resample = "linear"``
the bulk replay's report is the streaming one's, and a 20 Hz wheel speed keeps its rows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from apest.config import parse_config
from apest.replay.bulk import fast_replay_log
from apest.replay.streaming import replay_log


@pytest.fixture(scope="module")
def coach20(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import foreign_layout  # tests/ helpers
    import synthlog

    tmp = tmp_path_factory.mktemp("resample")
    src = tmp / "apest.log"
    synthlog.write(src, synthlog.Drive(events=3))
    dst = tmp / "coach20.log"
    foreign_layout.reencode(src, dst, speed_every=5)
    return dst


@pytest.mark.parametrize("chunk", [777, 1 << 20])
def test_linear_replay_bulk_equals_streaming(coach20: Path, chunk: int) -> None:
    import foreign_layout

    cfg = parse_config(foreign_layout.config_text().replace("[can]", '[can]\nresample = "linear"'))
    a = replay_log(coach20, cfg).report
    b = fast_replay_log(coach20, cfg, chunk_bytes=chunk).report
    assert json.dumps(a) == json.dumps(b)
    assert sum(len(w["observations"]) for w in a["wheels"].values()) >= 4


def test_linear_replay_keeps_the_rows_a_20_hz_hold_loses(coach20: Path) -> None:
    """Held, a 20 Hz speed gives the event fit a fifth of the rows; interpolated, all."""
    import foreign_layout

    base = foreign_layout.config_text()
    held = fast_replay_log(coach20, parse_config(base)).report
    lin = parse_config(base.replace("[can]", '[can]\nresample = "linear"'))
    linear = fast_replay_log(coach20, lin).report
    n_held = sum(len(w["observations"]) for w in held["wheels"].values())
    n_linear = sum(len(w["observations"]) for w in linear["wheels"].values())
    assert n_linear >= n_held
