"""The tick rule (apest/tickrule.py): what it does with a bus's frames, and its block form
giving exactly what the frame-by-frame calls give."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.tickrule import ANCHOR, IDLE, STEP_BACK_S, TickRule

DT, OFF = 0.01, 0.002


def frame_by_frame(
    rule: TickRule, t: list[float], anchor: list[bool]
) -> tuple[list[float], list[int]]:
    ticks: list[float] = []
    bounds: list[int] = []
    for i, (ti, ai) in enumerate(zip(t, anchor, strict=True)):
        due = rule.before(ti)
        ticks += due
        bounds += [i] * len(due)
        rule.after(ti, ai)
    return ticks, bounds


def state(rule: TickRule) -> tuple[object, ...]:
    return (
        rule.origin if rule.index != IDLE else None,
        rule.index,
        rule.last_anchor,
        rule.t_max,
        rule.last_tick,
        rule.ticks,
        rule.steps,
    )


def bus(
    n_cycles: int,
    *,
    t0: float = 1700000000.0,
    jitter: float = 0.0,
    loss: float = 0.0,
    dup: float = 0.0,
    seed: int = 0,
) -> tuple[list[float], list[bool]]:
    """Four frames per 10 ms cycle, the wheel speeds first, as a candump gives them."""
    rng = np.random.default_rng(seed)
    t: list[float] = []
    anchor: list[bool] = []
    for k in range(n_cycles):
        base = t0 + k * DT
        for m in range(4):
            if rng.random() < loss:
                continue
            stamp = round(base + 0.0002 * (m + 1) + rng.uniform(0, jitter), 6)
            t.append(stamp)
            anchor.append(m == 0)
            if rng.random() < dup:
                t.append(round(stamp + 0.0001, 6))
                anchor.append(m == 0)
    order = np.argsort(t, kind="stable")
    return [t[i] for i in order], [anchor[i] for i in order]


def test_one_tick_per_wheel_speed_frame_at_its_stamp_plus_the_offset() -> None:
    t, a = bus(100)
    rule = TickRule(DT, OFF, idle_after=20)
    ticks, bounds = frame_by_frame(rule, t, a)
    anchors = [ti for ti, ai in zip(t, a, strict=True) if ai]
    assert len(ticks) == len(anchors) - 1  # the last one runs at finish()
    assert ticks == [x + OFF for x in anchors[:-1]]
    # each runs before the next cycle's first frame: its own cycle is in
    assert bounds == [4 * (k + 1) for k in range(99)]
    assert rule.finish() == [anchors[-1] + OFF] and rule.finish() == []


def test_a_repeat_makes_no_tick_a_lost_frame_still_gets_one_a_late_one_its_own() -> None:
    rule = TickRule(DT, OFF, idle_after=20)
    t = [10.000, 10.0001, 10.010, 10.030, 10.0441, 10.050]
    a = [True, True, True, True, True, True]
    ticks, _ = frame_by_frame(rule, t, a)
    # 10.0001 repeats 10.000; 10.020 is lost: a free tick 1.5 periods after 10.012;
    # 10.0441 is 4 ms late: its own tick, no free tick before it
    assert [round(x, 4) for x in ticks] == [10.002, 10.012, 10.027, 10.032, 10.0461]


def test_when_the_speeds_stop_the_core_runs_stale_then_idles_and_resumes() -> None:
    rule = TickRule(DT, OFF, idle_after=5)
    frame_by_frame(rule, [10.0], [True])
    ticks, _ = frame_by_frame(rule, [20.0], [False])  # ten seconds of other frames
    assert [round(x, 3) for x in ticks] == [10.002, 10.017, 10.027, 10.037, 10.047, 10.057]
    assert rule.pending() is None and rule.index == IDLE
    more, _ = frame_by_frame(rule, [20.5, 20.505], [True, False])
    assert [round(x, 3) for x in more] == [20.502]


def test_a_clock_step_back_runs_what_is_owed_and_starts_again() -> None:
    rule = TickRule(DT, OFF, idle_after=3)
    ticks, bounds = frame_by_frame(rule, [100.0, 100.01, 40.0, 40.01], [True] * 4)
    # at the step: the anchor tick of 100.01 and its three free ticks (as after a long
    # silence); then the rule starts again from the frame stamped 40.0
    assert rule.steps == 1
    assert [round(x, 3) for x in ticks] == [100.002, 100.012, 100.027, 100.037, 100.047, 40.002]
    assert bounds == [1, 2, 2, 2, 2, 3]
    # a wrong stamp far ahead, then the right ones again: no tick at the wrong one's time
    rule = TickRule(DT, OFF, idle_after=3)
    ticks, _ = frame_by_frame(rule, [10.0, 1e17, 10.01, 10.02], [True, False, True, True])
    assert [round(x, 3) for x in ticks] == [10.002, 10.017, 10.027, 10.037, 10.012]


def test_due_runs_a_tick_once_its_time_and_the_grace_have_passed() -> None:
    rule = TickRule(DT, OFF, idle_after=3)
    rule.before(5.0)
    rule.after(5.0, True)
    assert rule.due(5.0025, grace=0.001) == []
    assert rule.deadline(0.001) == pytest.approx(5.003)
    assert rule.due(5.003, grace=0.001) == [5.002]
    # a frame stamped before that tick arriving after it: a replay would differ
    rule.before(5.0015)
    assert rule.late == 1
    rule.before(5.004)
    rule.before(5.0016)
    assert rule.late == 1  # the later frame closed the window


@pytest.mark.parametrize("offset", [-0.001, 0.005, math.nan])
def test_the_offset_must_leave_half_a_period(offset: float) -> None:
    with pytest.raises(ValueError, match="lock offset"):
        TickRule(DT, offset, idle_after=3)


@st.composite
def frames(draw: st.DrawFn) -> tuple[list[float], list[bool], list[int]]:
    """A bus with jitter, loss, copies, gaps, reordering and clock steps, cut into blocks."""
    n = draw(st.integers(1, 60))
    t0 = draw(st.sampled_from([0.0, 1700000000.0]))
    t, a = bus(
        n,
        t0=t0,
        jitter=draw(st.sampled_from([0.0, 0.001, 0.004, 0.009])),
        loss=draw(st.sampled_from([0.0, 0.1, 0.5])),
        dup=draw(st.sampled_from([0.0, 0.2])),
        seed=draw(st.integers(0, 2**16)),
    )
    for _ in range(draw(st.integers(0, 4))):  # gaps, steps, a frame out of order
        if not t:
            break
        i = draw(st.integers(0, len(t) - 1))
        kind = draw(st.sampled_from(["gap", "back", "forward", "swap", "far", "wild"]))
        if kind == "gap":
            t[i:] = [x + draw(st.sampled_from([0.05, 0.3, 2.0])) for x in t[i:]]
        elif kind == "back":
            t[i:] = [x - draw(st.sampled_from([STEP_BACK_S + 0.5, 3600.0])) for x in t[i:]]
        elif kind == "forward":
            t[i:] = [x + 3600.0 for x in t[i:]]
        elif kind == "swap" and i + 1 < len(t):
            t[i], t[i + 1] = t[i + 1], t[i]
        elif kind == "far":
            t[i] = t[i] - draw(st.sampled_from([0.5, 0.004]))
        elif kind == "wild":  # a wrong stamp, far ahead or behind
            t[i] = draw(st.sampled_from([1e17, 1e12, 1.0, 0.0]))
    cuts = sorted(draw(st.lists(st.integers(0, len(t)), max_size=4)))
    return t, a, cuts


@settings(max_examples=400, deadline=None)
@given(frames(), st.sampled_from([1, 3, 21]), st.sampled_from([0.0, 0.002, 0.0049]))
def test_block_gives_what_the_frames_one_by_one_give(
    data: tuple[list[float], list[bool], list[int]], idle_after: int, offset: float
) -> None:
    t, a, cuts = data
    one = TickRule(DT, offset, idle_after)
    want_ticks, want_bounds = frame_by_frame(one, t, a)
    blk = TickRule(DT, offset, idle_after)
    got_ticks: list[float] = []
    got_bounds: list[int] = []
    for lo, hi in zip([0, *cuts], [*cuts, len(t)], strict=True):
        ticks, bounds = blk.block(np.array(t[lo:hi], dtype=np.float64), np.array(a[lo:hi]))
        got_ticks += ticks.tolist()
        got_bounds += (bounds + lo).tolist()
    assert got_ticks == want_ticks
    assert got_bounds == want_bounds
    assert state(blk) == state(one)
    assert blk.finish() == one.finish()


def test_block_of_a_clean_bus_ticks_once_per_cycle() -> None:
    t, a = bus(6000, jitter=0.0001)
    rule = TickRule(DT, OFF, idle_after=21)
    ticks, bounds = rule.block(np.array(t), np.array(a))
    assert len(ticks) == 5999 and rule.index == ANCHOR
    assert (np.diff(bounds) == 4).all()
