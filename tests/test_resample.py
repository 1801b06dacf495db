"""Inputs onto the tick (apest.core.resample): the block form is the streaming one, bit for bit;
a replay with ``can.resample = "linear"`` gives the same report in bulk and streaming."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.config import ConfigError, parse_config
from apest.core.resample import BlockState, Resampler, resample_block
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
    items, cuts = stream
    r = Resampler(1, [linear], delay)
    want_v: list[float] = []
    want_t: list[float] = []
    v, t = [0.0], [0.0]
    for kind, x, value in items:
        if kind == "s":
            r.push(0, x, value)
        else:
            r.fill(x - delay, v, t)
            want_v.append(v[0])
            want_t.append(t[0])
    state = BlockState()
    got_v: list[float] = []
    got_t: list[float] = []
    for a, b in zip([0, *cuts], [*cuts, len(items)], strict=True):
        block = items[a:b]
        frames = [(x, value) for kind, x, value in block if kind == "s"]
        ticks, bounds, seen = [], [], 0
        for kind, x, _ in block:
            if kind == "s":
                seen += 1
            else:
                ticks.append(x)
                bounds.append(seen)
        vals, times = resample_block(
            state,
            np.arange(len(frames), dtype=np.int64),
            np.array([f[0] for f in frames]),
            np.array([f[1] for f in frames]),
            np.array(bounds, dtype=np.int64),
            np.array(ticks) - delay,
            linear,
        )
        got_v.extend(vals.tolist())
        got_t.extend(times.tolist())
    assert len(got_v) == len(want_v)
    for a_, b_ in zip(got_v, want_v, strict=True):
        assert a_ == b_ or (a_ != a_ and b_ != b_)
    assert got_t == want_t


def test_interpolation_is_the_line_between_the_samples_around_the_tick() -> None:
    r = Resampler(2, [True, False], delay_s=0.05)
    for k in range(5):  # 20 Hz: a sample every 50 ms, v = 100 t
        r.push(0, 0.05 * k, 5.0 * k)
        r.push(1, 0.05 * k, 5.0 * k)
    v, t = [0.0, 0.0], [0.0, 0.0]
    for tick in (0.08, 0.10, 0.13):
        r.fill(tick - 0.05, v, t)
        assert v[0] == pytest.approx(100.0 * (tick - 0.05)) and t[0] == tick - 0.05
        held = math.floor(round((tick - 0.05) / 0.05, 9)) * 0.05
        assert v[1] == pytest.approx(100.0 * held) and t[1] == pytest.approx(held)
    r.fill(10.0, v, t)  # long after the last sample: held, and its own time (it goes stale)
    assert v == [20.0, 20.0] and t == [0.2, 0.2]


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


def test_resample_delay_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"can\.resample_delay_s = 0\.0: must be between"):
        parse_config("[can]\nresample_delay_s = 0.0\n")
    with pytest.raises(ConfigError, match=r'can\.resample = "cubic"'):
        parse_config('[can]\nresample = "cubic"\n')
