"""Estimator.tick_many in blocks gives bit for bit what tick() one row at a time gives.

Random drives with braking events and every disturbance the gates know (missing
and stale inputs, ABS, accelerator, turning, low speed), cut into random blocks,
for both profiles and variants of the event logic; then both estimators go on
tick by tick, which checks the state the blocks leave behind. What each wheel
publishes after every row (the blocks' :class:`Marks`) is checked too.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.config import PROFILES
from apest.core.estimator import Estimator, FitHook, Marks
from apest.core.event import EventResult
from apest.core.inputs import InputName
from apest.core.params import EstimatorParams, EventParams, WecoParams

Rows = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]


def _drive(est: Estimator, seed: int, n: int, disturb: int) -> Rows:
    """Per tick: time, and the store's values and times (n x inputs)."""
    rng = np.random.default_rng(seed)
    idx = est.store.index
    t = 50.0 + 0.01 * np.arange(n) + rng.uniform(-0.0005, 0.0005, n)
    values = np.zeros((n, len(idx)))
    times = np.repeat((t - 0.004)[:, None], len(idx), axis=1)
    wheels = [w.name for w in est.params.wheels]
    press = np.zeros(n)
    # events 3.5 - 7 s apart (an event lasts up to 2.2 s; the reference then needs 100
    # free samples more): most have a full reference and are fitted, a few start too
    # soon after the last (short_pre_braking). With gaps of 3 - 5.2 s and the first
    # event at 1.5 s, 5 of 8 seeds had no accepted event under the default profile.
    starts, start = [], int(rng.integers(250, 400))
    while start < n - 200:
        starts.append(start)
        start += int(rng.integers(350, 700))
    for start in starts:
        ramp = np.clip(np.arange(n - start) * rng.uniform(0.008, 0.02), 0.0, 1.2)
        hold = int(rng.integers(20, 120))
        down = np.clip(1.2 - (np.arange(n - start) - 60 - hold) * 0.03, 0.0, 1.2)
        press[start:] = np.maximum(press[start:], np.minimum(ramp, down))
    decel = np.zeros(n)
    for j, w in enumerate(wheels):
        p = np.floor((press * rng.uniform(0.9, 1.1)) / 0.05) * 0.05
        theta = 0.3 + 0.05 * j
        decel += np.maximum(p - theta, 0.0)
        values[:, idx[str(InputName("pressure", w))]] = p
    v0 = 40.0 + 30.0 * rng.random()
    body = v0 - np.cumsum(decel) * 0.01 * 0.8 * 3.6 / len(wheels)
    for j, w in enumerate(wheels):
        slip = (
            np.maximum(values[:, idx[str(InputName("pressure", w))]] - (0.3 + 0.05 * j), 0.0) * 0.4
        )
        noise = rng.normal(0.0, 0.02, n)
        values[:, idx[str(InputName("speed", w))]] = np.round((body - slip + noise) * 256) / 256
    # repeated speed frames: the tick sees no new sample now and then
    rep = rng.random(n) < 0.03
    for w in wheels:
        c = idx[str(InputName("speed", w))]
        for i in np.flatnonzero(rep)[1:]:
            values[i, c], times[i, c] = values[i - 1, c], times[i - 1, c]
    names = list(idx)
    for _ in range(disturb):  # after the first 8 s, so that the first events stay clean
        a = int(rng.integers(800, n - 10))
        b = min(n, a + int(rng.integers(1, 160)))
        kind = rng.integers(0, 6)
        col = idx[names[int(rng.integers(0, len(names)))]]
        if kind == 0:
            values[a:b, col] = np.nan  # a J1939 no-value
        elif kind == 1:
            times[a:b, col] = times[a, col]  # the input stops arriving
        elif kind == 2 and "abs_active" in idx:
            values[a:b, idx["abs_active"]] = 1.0
        elif kind == 3 and "accelerator_pressed" not in idx and "accelerator_pedal" in idx:
            values[a:b, idx["accelerator_pedal"]] = 12.0
        elif kind == 4:
            values[a:b, idx[str(InputName("speed", wheels[0]))]] += 3.0  # turning
        else:
            values[a:b, idx[str(InputName("speed", wheels[-1]))]] = 5.0  # below the speed window
    return t, values, times


def _tick(est: Estimator, rows: Rows, i: int) -> list[EventResult]:
    t, values, times = rows
    est.store.values[:] = values[i].tolist()
    est.store.times[:] = times[i].tolist()
    return est.tick(float(t[i]))


def _state(est: Estimator) -> list[object]:
    history = [x.tobytes() for x in est._raw.rows()]  # bit for bit, NaN included
    out: list[object] = [est.ticks, est.state_dict(), history, est._job is not None]
    for w in est.wheels:
        out.append(
            (w.state, w.in_event, w.stale, w._k, w._dirty_until, w._dirty_reason, w._below,
             w._ev_reason, w._dev_t, w.ref.values(), w.deriv.value, w.pdelay.history(),
             len(w.pending or ()))
        )  # fmt: skip
    return out


def _published(est: Estimator) -> list[tuple[object, bool]]:
    return [(w.snapshot(), w.stale) for w in est.wheels]


def _published_by_marks(marks: Marks, n_rows: int) -> list[list[tuple[object, bool]]]:
    """What each wheel publishes after each row of a block, read from the block's marks
    as the engine reads them (the latest mark at or before the row)."""
    for m in [*marks.filters, *marks.stale]:
        rows = [r for r, _ in m]
        assert rows == sorted(rows)
    return [
        [
            ([v for r, v in f if r <= i][-1], [v for r, v in s if r <= i][-1])
            for f, s in zip(marks.filters, marks.stale, strict=True)
        ]
        for i in range(n_rows)
    ]


def _variant(name: str, rules: tuple[int, ...], side: str, freeze: bool) -> EstimatorParams:
    p = PROFILES[name]
    return dataclasses.replace(
        p,
        weco=WecoParams(rules=rules, side=side),  # type: ignore[arg-type]
        event=EventParams(vehicle_braking_freezes_reference=freeze),
    )


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    profile=st.sampled_from(["thesis", "default"]),
    rules=st.sampled_from([(1, 3), (1, 2, 3, 4), (3,)]),
    side=st.sampled_from(["both", "lower"]),
    freeze=st.booleans(),
    disturb=st.integers(0, 12),
    cuts=st.lists(st.integers(1, 2399), max_size=6),
)
def test_blocks_equal_ticks(
    seed: int,
    profile: str,
    rules: tuple[int, ...],
    side: str,
    freeze: bool,
    disturb: int,
    cuts: list[int],
) -> None:
    check_blocks(seed, profile, rules, side, freeze, disturb, cuts)


def check_blocks(
    seed: int,
    profile: str,
    rules: tuple[int, ...],
    side: str,
    freeze: bool,
    disturb: int,
    cuts: list[int],
) -> None:
    """One drive, ticked one by one and in blocks cut at ``cuts``: :func:`compare_blocks`
    (also used on fixed drives by tests/test_tick_many_parts.py, for the mutation runs)."""
    params = _variant(profile, rules, side, freeze)
    n = 2400
    rows = _drive(Estimator(params), seed, n + 300, disturb)
    expected = compare_blocks(params, rows, n, cuts)
    # the drive does reach the observations (the first 8 s carry no disturbance)
    assert any(e.accepted for e in expected), [e.reason for e in expected]


def compare_blocks(
    params: EstimatorParams,
    rows: Rows,
    n: int,
    cuts: list[int],
    fit_hook: FitHook | None = None,
    inputs: list[str] | None = None,
) -> list[EventResult]:
    """The first ``n`` rows ticked one by one and in blocks cut at ``cuts`` give the same
    events at the same rows, what each wheel publishes after every row and the state
    left behind (the rows after ``n`` then ticked alike by both); returns the events.
    ``fit_hook``: each estimator's (:attr:`Estimator.fit_hook`); ``inputs``: the vehicle
    inputs they have (default: all, as the rows' columns)."""
    one, bulk = Estimator(params, inputs), Estimator(params, inputs)
    one.fit_hook = bulk.fit_hook = fit_hook
    expected: list[tuple[int, list[EventResult]]] = []
    published = []
    for i in range(n):
        evs = _tick(one, rows, i)
        if evs:
            expected.append((i, evs))
        published.append(_published(one))
    got: list[tuple[int, list[EventResult]]] = []
    got_published = []
    t, values, times = rows
    for a, b in zip([0, *sorted(set(cuts))], [*sorted(set(cuts)), n], strict=True):
        marks = Marks.of(bulk)
        got.extend(
            (a + row, evs) for row, evs in bulk.tick_many(t[a:b], values[a:b], times[a:b], marks)
        )
        got_published.extend(_published_by_marks(marks, b - a))
    assert got == expected
    assert got_published == published
    assert _state(bulk) == _state(one)
    for i in range(n, len(t)):  # the state left behind carries on alike
        assert _tick(bulk, rows, i) == _tick(one, rows, i)
    assert _state(bulk) == _state(one)
    return [e for _, evs in expected for e in evs]


@pytest.mark.parametrize("profile", ["thesis", "default"])
def test_a_drive_has_events_of_every_kind(profile: str) -> None:
    """The generator above does make what the property needs, in both profiles: events,
    accepted ones in every drive, and rejections of several kinds."""
    reasons: set[str] = set()
    for seed in (0, 2, 3, 17, 999, 4242, 7777, 10_000):
        est = Estimator(PROFILES[profile])
        rows = _drive(est, seed, 2400, 6)
        events = [e for i in range(2400) for e in _tick(est, rows, i)]
        assert sum(e.accepted for e in events) >= 3, (seed, [e.reason for e in events])
        reasons.update(e.reason for e in events if e.reason)
        assert not any(e.pressure_bar is not None and math.isnan(e.pressure_bar) for e in events)
    assert len(reasons) >= 4, reasons
