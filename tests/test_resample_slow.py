"""Inputs onto the tick (apest.core.resample), the slow tests: Hypothesis' streams for the
block form against the streaming one, and replays: with ``can.resample = "linear"`` the bulk
replay's report is the streaming one's, and a 20 Hz wheel speed keeps its rows
(tests/test_resample.py has the fast ones, which mutmut runs)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_resample import _block_form_equals_sample_by_sample  # tests/ helpers

from apest.config import parse_config
from apest.replay.bulk import fast_replay_log
from apest.replay.streaming import replay_log


@st.composite
def streams(draw: Any) -> tuple[list[tuple[str, float, float]], list[int]]:
    """Frames and ticks interleaved: ("s", stamp, value) or ("t", tick time, 0); and
    where the stream is cut into blocks."""
    n = draw(st.integers(1, 60))
    items: list[tuple[str, float, float]] = []
    clock = 0.0
    for _ in range(n):
        if draw(st.booleans()):
            clock += draw(st.sampled_from([0.0, 0.004, 0.01, 0.02, 0.05]))
            items.append(("t", clock, 0.0))
        else:
            jitter = draw(st.sampled_from([0.0, 0.0, -0.001, 0.003, -0.03, 0.07]))
            value = draw(st.one_of(st.floats(-100, 100), st.just(math.nan)))
            items.append(("s", clock + jitter, value))
    cuts = sorted(draw(st.lists(st.integers(0, len(items)), max_size=4)))
    return items, cuts


@settings(max_examples=300, deadline=None)
@given(stream=streams(), delay=st.sampled_from([0.0, 0.01, 0.06]), linear=st.booleans())
def test_block_form_equals_sample_by_sample(
    stream: tuple[list[tuple[str, float, float]], list[int]], delay: float, linear: bool
) -> None:
    """Hypothesis' streams (its edge values, and a shrunk stream if one fails)."""
    _block_form_equals_sample_by_sample(*stream, delay, linear)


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
