"""The estimator's gates and its event fit's faults on fixed drives, ticked one by one
and in blocks, quickly enough for a mutation run of estimator.py.

tests/test_fit_error.py checks a fault in the fit through both replays, the status
frames and the daemon's log (a few seconds); these check the same in the estimator
alone, on drives of tests/test_tick_many.py. Its drives have no clutch and only some of
the gates: one here has each gate the estimator knows, each before its own event.
"""

from __future__ import annotations

import dataclasses
import linecache
import math
from collections.abc import Generator
from typing import Any

import numpy as np
import pytest
from test_tick_many import _drive, compare_blocks

import apest.core.estimator as estimator_module
from apest.config import PROFILES
from apest.core.estimator import Estimator, FitHook
from apest.core.event import EventResult
from apest.core.inputs import VEHICLE_INPUTS
from apest.core.params import EventParams, WheelSpec

#: the default profile's undisturbed drive 7777 of 1300 rows fits twice: at rows 501
#: (events ending at 54.51 s) and 1094 (at 60.44 s), each fit settled the row after
SEED, N = 7777, 1200
#: blocks cut before, inside and right after the second fit
CUTS = [400, 1000, 1094, 1095, 1096]


class Faulty:
    """The fit, but raising for the events that end after ``t_end`` (the second one):
    at once (``at_call``) or after its first step (``mid_fit``, where a bug in the fit's
    arithmetic would raise). It depends on the window only, so the ticks one by one and
    the blocks meet the same faults."""

    def __init__(self, where: str, t_end: float) -> None:
        self.where, self.t_end, self.calls = where, t_end, 0
        self.real = estimator_module.fit_steps  # type: ignore[attr-defined]

    def __call__(self, t: Any, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        if t[-1] <= self.t_end:
            return self.real(t, *args, **kwargs)
        if self.where == "at_call":
            raise RuntimeError("injected fault at the fit's start")
        return self._broken()

    @staticmethod
    def _broken() -> Generator[None, None, Any]:
        yield
        raise ValueError("operands could not be broadcast together (injected fault)")


def _events(monkeypatch: pytest.MonkeyPatch, where: str) -> tuple[list[EventResult], Faulty]:
    params = PROFILES["default"]
    rows = _drive(Estimator(params), SEED, N + 100, 0)
    faulty = Faulty(where, 57.0)
    monkeypatch.setattr(estimator_module, "fit_steps", faulty)
    return compare_blocks(params, rows, N, CUTS), faulty


@pytest.mark.parametrize(
    ("where", "head", "innermost"),
    [
        ("mid_fit", "ValueError: operands could not be broadcast together (injected fault)",
         "in _broken"),
        ("at_call", "RuntimeError: injected fault at the fit's start", "in __call__"),
    ],
)  # fmt: skip
def test_a_fit_that_raises_drops_its_events_with_the_traceback(
    monkeypatch: pytest.MonkeyPatch, where: str, head: str, innermost: str
) -> None:
    """Every wheel's event of the failed fit is dropped as ``fit_error``, its detail the
    exception and a line per frame from the one that caught it (no source lines: the core
    reads no files), the same ticked one by one and in blocks; the fit before is kept."""
    events, faulty = _events(monkeypatch, where)
    fitted = [e for e in events if e.reason is None or e.reason.startswith("fit_")]
    assert [(e.wheel, e.accepted, e.reason) for e in fitted] == [
        *((w, True, None) for w in ("FL", "FR", "RL", "RR")),
        *((w, False, "fit_error") for w in ("FL", "FR", "RL", "RR")),
    ]
    assert faulty.calls == 4  # two fits, ticked one by one and in blocks
    for e in fitted[4:]:
        assert e.estimate_bar is None
        assert e.detail is not None
        first, *frames = e.detail.splitlines()
        assert first == head
        # where the fault was caught (its name is mangled in a mutation run)
        assert "_guarded" in frames[0].rpartition(", in ")[2]
        assert frames[-1].endswith(innermost)
        assert all(f.startswith('  File "') and ", line " in f for f in frames)
        assert frames[-1].split(", line ")[1].split(",")[0].isdigit()
    assert all(e.detail is None for e in events if e.reason != "fit_error")
    assert len({e.detail for e in fitted[4:]}) == 1


def test_a_fit_that_raises_at_once_fails_every_wheel() -> None:
    """A fit that raises before its first step: one failed fit per wheel, no step taken,
    the exception's type and text first in the detail."""

    def failing() -> Generator[None, None, Any]:
        raise KeyError("boom")
        yield  # a generator, like fit_steps

    job = estimator_module._guarded(failing, 3)
    with pytest.raises(StopIteration) as done:
        next(job)
    fits = done.value.value
    assert len(fits) == 3 and fits[0] is fits[2]
    f = fits[0]
    assert (f.ok, f.why) == (False, "error")
    assert f.detail.splitlines()[0] == "KeyError: 'boom'"


#: the thesis's profile on one axle, the clutch required open
GATED = dataclasses.replace(
    PROFILES["thesis"],
    wheels=(WheelSpec("FL", 1, "left"), WheelSpec("FR", 1, "right")),
    event=EventParams(require_clutch_open=True),
)
#: (the inputs set over 5 ticks, the reason of the event they touch): soft gates 10
#: ticks after its pressure's rise (40 before the event starts, its aligned sample
#: 50 ticks later: they empty the reference, and the short reference names them),
#: hard ones inside it; two at once name the first in ABS, retarder, exhaust brake
#: order; gate states other than 1 (on) pass
GATES: list[tuple[dict[str, float | str], str | None]] = [
    ({"clutch_open": 0.0}, "clutch_closed"),
    ({"clutch_open": math.nan}, "missing_inputs"),
    ({"clutch_open": "stale"}, "stale_inputs"),
    ({"accelerator_pedal": 0.5}, "accelerator_pressed"),
    ({"accelerator_pedal": math.nan}, "missing_inputs"),
    ({"retarder_active": 1.0, "exhaust_brake_active": 1.0}, "retarder_active"),
    ({"abs_active": 1.0, "retarder_active": 1.0}, "abs_active"),
    ({"exhaust_brake_active": 1.0}, "exhaust_brake_active"),
    ({"abs_active": 2.0, "retarder_active": 3.0}, None),
    ({"exhaust_brake_active": math.nan}, "missing_inputs"),
    ({"retarder_active": "stale"}, "stale_inputs"),
]


def test_each_gate_rejects_its_event() -> None:
    """Drive 5 of 7000 rows has 13 events; the 10th and 12th follow the one before too
    closely (short_pre_braking, clean too); each other one gets a gate of :data:`GATES`,
    and is rejected for it alike ticked one by one and in blocks (cut inside events and
    between them)."""
    t, values, times = _drive(Estimator(GATED), 5, 7000, 0)
    idx = Estimator(GATED).store.index
    values[:, idx["clutch_open"]] = 1.0
    p = values[:, idx["pressure_FL"]]
    starts = np.flatnonzero((p[1:] > 0.0) & (p[:-1] == 0.0)) + 1
    assert len(starts) == 13
    gated = [int(s) for j, s in enumerate(starts) if j not in (9, 11)]
    for (gate, reason), s in zip(GATES, gated, strict=True):
        a = s + 52 if reason is not None and reason.endswith("_active") else s + 10
        for name, value in gate.items():
            col = idx[name]
            if value == "stale":
                times[a : a + 5, col] = times[a, col] - 0.5
            else:
                values[a : a + 5, col] = value
    events = compare_blocks(GATED, (t, values, times), 6900, [900, 1410, 3000, 3001, 5170, 6500])
    reasons = [e.reason for e in events if e.wheel == "FL"]
    expected = [r for _, r in GATES]
    assert reasons == [*expected[:9], "short_pre_braking", expected[9], "short_pre_braking",
                       expected[10]]  # fmt: skip
    assert [e.reason for e in events if e.wheel == "FR"] == reasons


def test_the_fit_gets_the_events_window_and_the_wheels_state(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """What each event fit is given, from the drive's rows by hand: the rows from
    ``pre_s`` (3 s) before the first wheel's event started to the last one's end, a
    repeated speed sample once, speeds and pressures wheels x rows; braked the wheels
    whose pressure rose above the threshold (0 bar: all four); the estimates before the
    fit as its start; torque and slope (finite: 0 here); the driven rear wheels; the
    load transfer of the front and rear axles (h/L 0.3, front share 0.4:
    0.3 / (9.81 * 0.4) and -0.3 / (9.81 * 0.6) per m/s^2) and each wheel's learned lag."""
    params = PROFILES["default"]
    est = Estimator(params)
    calls: list[tuple[Any, ...]] = []
    real = estimator_module.fit_steps  # type: ignore[attr-defined]

    def spy(*args: Any) -> Any:
        state = est.state_dict()
        calls.append((*args, [w.estimate for w in est.wheels], [state[w.name]["lag_s"]
                      for w in est.wheels]))  # fmt: skip
        return real(*args)

    monkeypatch.setattr(estimator_module, "fit_steps", spy)
    rows = _drive(est, SEED, N + 100, 0)
    t, values, times = rows
    events: list[EventResult] = []
    for i in range(N):
        est.store.values[:] = values[i].tolist()
        est.store.times[:] = times[i].tolist()
        events.extend(est.tick(float(t[i])))
    assert len(calls) == 2 and len(events) == 8
    idx = est.store.index
    speed = [idx[f"speed_{w.name}"] for w in params.wheels]
    press = [idx[f"pressure_{w.name}"] for w in params.wheels]
    t_row = times[:, speed[0]]
    new = t_row > np.maximum.accumulate(np.concatenate([[-np.inf], t_row[:-1]]))
    g = 9.80665
    for call, fitted in zip(calls, (events[:4], events[4:]), strict=True):
        wt, v, p, braked, theta0, onset, tq, driven, sl, transfer, lags, est0, lag0 = call
        t_from = min(e.t_start for e in fitted) - 3.0
        t_to = max(e.t_end for e in fitted)
        r = np.flatnonzero(new & (t_row >= t_from) & (t_row <= t_to))
        np.testing.assert_array_equal(wt, t_row[r])
        np.testing.assert_array_equal(v, values[r][:, speed].T)
        np.testing.assert_array_equal(p, values[r][:, press].T)
        assert braked.tolist() == [True] * 4
        assert theta0.tolist() == est0 and onset is params.onset
        assert tq is not None and sl is not None
        assert tq.tolist() == [0.0] * len(r) and sl.tolist() == [0.0] * len(r)
        assert driven.tolist() == [False, False, True, True]
        np.testing.assert_allclose(
            transfer, [0.3 / (g * 0.4)] * 2 + [-0.3 / (g * 0.6)] * 2, rtol=1e-3
        )
        assert lags.tolist() == lag0
    assert calls[0][-2] == [0.4] * 4 and calls[0][-1] == [0.0] * 4
    assert calls[1][-2] == [e.estimate_bar for e in events[:4]]
    assert calls[1][-1] != [0.0] * 4  # the first fit's probes moved the lags


@pytest.mark.parametrize(("gap", "reason"), [(579, None), (580, "fit_window_lost"), (580, None)])
def test_a_fit_needs_its_window_from_half_a_second_after_its_start(
    gap: int, reason: str | None
) -> None:
    """A gap in the raw history (a no-value speed at one row) before the second event:
    its fit needs the rows from ``pre_s`` before the event on, less at most 0.5 s. The
    event starts at 58.306 s, its window at 55.306 s; the first row after the gap is at
    55.800 s when the gap is row 579 (the fit runs), 55.810 s when it is row 580 (the
    fit's events are dropped, all four), alike ticked one by one and in blocks; and
    with that row's time set to exactly 0.5 s after the window's start, the fit runs."""
    params = PROFILES["default"]
    idx = Estimator(params).store.index
    t, values, times = _drive(Estimator(params), SEED, N + 100, 0)
    values[gap, idx["speed_RR"]] = math.nan
    if reason is None and gap == 580:
        t_from = min(e.t_start for e in compare_blocks(params, (t, values, times), N, [])[4:])
        times[581, idx["speed_FL"]] = (t_from - 3.0) + 0.5
    events = compare_blocks(params, (t, values, times), N, [gap, gap + 1, 1094, 1095])
    assert [e.reason for e in events] == [None] * 4 + [reason] * 4
    assert all(e.t_start == pytest.approx(58.306, abs=5e-4) for e in events[4:])


def _slow(ticks: dict[int, int]) -> FitHook:
    """A fit hook that makes fit n take ``ticks[n]`` ticks more (a fit's steps as the
    daemon's fault injection wraps them, :mod:`apest.daemon.inject`)."""

    def hook(n: int, job: Generator[None, None, Any]) -> Generator[None, None, Any]:
        for _ in range(ticks.get(n, 0)):
            yield
        return (yield from job)

    return hook


def test_slow_fits_in_blocks() -> None:
    """The undisturbed default drive 3 of 2700 rows fits four times (at rows 597, 1114,
    1569 and 2111, the row its events end). With the first fit taking 600 ticks more,
    the second's events wait until it settles (row 1198) and it starts the row after;
    that one takes 450 more, so the third's wait too (until row 1650); the fourth takes
    400 more, past the block's end. Ticked one by one and in blocks (cut inside the
    long fits, where they settle, where events end, or not at all), the events and the
    state are the same."""
    params = PROFILES["default"]
    rows = _drive(Estimator(params), 3, 2700, 0)
    hook = _slow({1: 600, 2: 450, 4: 400})
    for cuts in ([], [700, 1000, 1198, 1199, 1200, 1570], [1114, 1115, 1650, 1651, 2112, 2399]):
        events = compare_blocks(params, rows, 2400, cuts, hook)
        assert [e.reason for e in events] == [None] * 12  # the fourth settles at 2512


def test_the_fits_after_a_lost_window_in_the_same_block() -> None:
    """Drive 3 (fits at rows 597, 1114, 1569, 2111) with a gap at row 800, 1.5 s into the
    second event's window (from 55.456 s): its events are dropped at once (but RR's,
    the wheel whose speed the gap is: its reference is then too short), and the two
    fits after it run, in one block as tick by tick."""
    params = PROFILES["default"]
    t, values, times = _drive(Estimator(params), 3, 2700, 0)
    values[800, Estimator(params).store.index["speed_RR"]] = math.nan
    events = compare_blocks(params, (t, values, times), 2400, [])
    by_wheel = {w: [e.reason for e in events if e.wheel == w] for w in ("FL", "FR", "RL", "RR")}
    lost = [None, "fit_window_lost", None, None]
    assert by_wheel == {
        "FL": lost,
        "FR": lost,
        "RL": lost,
        "RR": [None, "short_pre_braking", None, None],
    }


def test_the_history_in_blocks() -> None:
    """The event fit's raw history built in blocks as tick by tick: a vehicle without
    torque, slope and accelerator inputs (no vehicle soft gate), a short history (5 s:
    a block's later rows push its oldest out), FR's speed samples 1 ms after FL's (a
    row's time is the first wheel's),
    blocks cut at repeated speed samples (a row kept once) or not at all. Drive 3's four
    fits are all accepted."""
    params = dataclasses.replace(
        PROFILES["default"], onset=dataclasses.replace(PROFILES["default"].onset, buffer_s=5.0)
    )
    inputs = [
        n for n in VEHICLE_INPUTS if n not in ("wheel_torque", "road_slope", "accelerator_pedal")
    ]
    est = Estimator(params, inputs)
    t, values, times = _drive(est, 3, 2700, 0)
    times[:, est.store.index["speed_FR"]] += 0.001
    repeated = [536, 549, 563, 1077, 1083, 2143, 2149]
    speed = times[:, est.store.index["speed_FL"]]
    assert all(speed[r] == speed[r - 1] for r in repeated)
    for cuts in ([], repeated):
        events = compare_blocks(params, (t, values, times), 2400, cuts, inputs=inputs)
        assert [e.reason for e in events] == [None] * 16


def test_the_fit_without_lags_torque_or_slope(monkeypatch: pytest.MonkeyPatch) -> None:
    """What the second fit of drive 7777 is given when RR's pressure stays at 0 in its
    event (RR is not braked: no event of its own), the torque and the slope have a
    no-value row in its window (so neither is given), the lag is not learned (0 for
    each wheel) and the axles' load transfer is off (none given)."""
    base = PROFILES["default"]
    params = dataclasses.replace(
        base, onset=dataclasses.replace(base.onset, lag_probe_s=0.0, load_transfer=False)
    )
    est = Estimator(params)
    calls: list[tuple[Any, ...]] = []
    real = estimator_module.fit_steps  # type: ignore[attr-defined]

    def spy(*args: Any) -> Any:
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(estimator_module, "fit_steps", spy)
    t, values, times = _drive(est, SEED, N + 100, 0)
    idx = est.store.index
    values[700:, idx["pressure_RR"]] = 0.0
    values[900, idx["wheel_torque"]] = math.nan
    values[901, idx["road_slope"]] = math.nan
    events: list[EventResult] = []
    for i in range(N):
        est.store.values[:] = values[i].tolist()
        est.store.times[:] = times[i].tolist()
        events.extend(est.tick(float(t[i])))
    assert [e.wheel for e in events] == ["FL", "FR", "RL", "RR", "FL", "FR", "RL"]
    (_, _, _, braked, _, _, tq, _, sl, transfer, lags), second = calls
    assert braked.tolist() == [True] * 4 and tq is not None and sl is not None
    assert transfer is None and lags.tolist() == [0.0] * 4
    _, _, _, braked, _, _, tq, _, sl, transfer, lags = second
    assert braked.tolist() == [True, True, True, False]
    assert tq is None and sl is None and transfer is None and lags.tolist() == [0.0] * 4
    assert est.fits_started == 2


def test_a_fit_starting_at_a_gap_has_no_window() -> None:
    """A no-value speed at the very row the second fit starts (1094): the history is
    empty there, the fit's events are dropped at once, in blocks as tick by tick (RR's
    event, whose speed it is, ends there as stale_inputs)."""
    params = PROFILES["default"]
    t, values, times = _drive(Estimator(params), SEED, N + 100, 0)
    values[1094, Estimator(params).store.index["speed_RR"]] = math.nan
    for cuts in ([], [1094], [1000, 1095]):
        events = compare_blocks(params, (t, values, times), N, cuts)
        assert [e.reason for e in events[:4]] == [None] * 4
        assert sorted((e.wheel, e.reason) for e in events[4:]) == [
            ("FL", "fit_window_lost"), ("FR", "fit_window_lost"), ("RL", "fit_window_lost"),
            ("RR", "stale_inputs"),
        ]  # fmt: skip


def test_inputs_go_stale_just_after_their_max_age() -> None:
    """On a binary time grid (ticks 1/128 s apart, stale_after_s = 0.125 s: 16 ticks,
    exactly), inputs whose samples stop arriving are fresh up to and including 16
    ticks of age and stale from 17, for a wheel's speed and pressure (the wheel goes
    stale) and for a gate (it is violated), in blocks as tick by tick."""
    params = dataclasses.replace(PROFILES["thesis"], stale_after_s=0.125)
    est = Estimator(params)
    t, values, times = _drive(est, 17, 2700, 0)
    t = 50.0 + np.arange(len(t)) / 128.0
    times = np.repeat(t[:, None], times.shape[1], axis=1)
    idx = est.store.index
    for name, first in (("speed_FL", 1000), ("pressure_FR", 1500), ("abs_active", 1200),
                        ("accelerator_pedal", 1700)):  # fmt: skip
        times[first : first + 40, idx[name]] = t[first]
    one = Estimator(params)
    stale = []
    for i in range(1000, 1040):
        one.store.values[:] = values[i].tolist()
        one.store.times[:] = times[i].tolist()
        one.tick(float(t[i]))
        stale.append(one.wheels[0].stale)
    assert stale == [False] * 17 + [True] * 23
    one.store.times[idx["accelerator_pedal"]] = t[1700]
    assert one._input_problem(idx["accelerator_pedal"], t[1716]) is None
    assert one._input_problem(idx["accelerator_pedal"], t[1717]) == "stale_inputs"
    # the first event (on from row 322): ABS's samples stop for 17 ticks inside it, up
    # to an age of exactly 16 ticks: never stale, the event is accepted
    p = values[:, idx["pressure_FL"]]
    first = int(np.flatnonzero(p > 0.0)[0])
    assert first == 322
    times[first + 60 : first + 77, idx["abs_active"]] = t[first + 60]
    for cuts in ([], [1010, 1017, 1018, 1216, 1217, 1516, 1518, 1716, 1717]):
        events = compare_blocks(params, (t, values, times), 2400, cuts)
        assert events[0].reason is None


def test_a_fits_traceback_reads_no_source(monkeypatch: pytest.MonkeyPatch) -> None:
    """The detail of a fit that raised names file, line and function without reading a
    source line (the core does no I/O)."""

    def no_reading(*args: object) -> str:
        raise AssertionError("a source line was read")

    def fails() -> None:
        raise ValueError("boom")

    try:
        fails()
    except ValueError as exc:
        with monkeypatch.context() as m:
            m.setattr(linecache, "getline", no_reading)
            detail = estimator_module._describe(exc)
    head, *frames = detail.splitlines()
    assert head == "ValueError: boom" and frames[-1].endswith("in fails")


def test_restore_takes_each_known_wheels_state() -> None:
    """Each configured wheel takes its own saved state, an unknown wheel's is ignored, and a
    state no wheel could have is refused."""
    est = Estimator(PROFILES["thesis"])
    state = est.state_dict()
    assert set(state) == {"FL", "FR", "RL", "RR"}
    state["RL"] = {"estimate": 0.7, "count": 3, "var": 0.0, "implausible": 1}
    other = Estimator(PROFILES["thesis"])
    other.restore({**state, "XX": {"estimate": 9.0}})
    assert other.state_dict() == state
    with pytest.raises(ValueError):
        other.restore({"FL": {"estimate": 0.4, "count": 1, "var": 0.0, "implausible": -1}})


def test_the_fit_waits_for_the_last_wheel_in_an_event() -> None:
    """Drive 7777's second event with RR braked 12 rows longer (its event ends at row
    1105, the others' at 1094) and RR's speed missing for a row before it (RR's own
    reference too short: rejected; the raw history lost): the fit of the other three
    starts only when RR's event is over, at row 1105 (and is dropped at once, its window
    lost), also in a block that starts at that row with their events waiting from the
    block before."""
    params = PROFILES["default"]
    idx = Estimator(params).store.index
    t, values, times = _drive(Estimator(params), SEED, N + 100, 0)
    values[1021:1036, idx["pressure_RR"]] = 0.05  # the others' pressure is 0 from 1025
    values[871, idx["speed_RR"]] = math.nan
    for cuts in ([], [1000], [1105], [1094, 1105]):
        events = compare_blocks(params, (t, values, times), N, cuts)
        assert [(e.wheel, e.reason) for e in events[4:]] == [
            ("RR", "short_pre_braking"), ("FL", "fit_window_lost"),
            ("FR", "fit_window_lost"), ("RL", "fit_window_lost"),
        ]  # fmt: skip


def test_the_speed_window_and_turning_at_their_bounds() -> None:
    """Drive 5 (one axle, turning up to a ratio of 0.5: exact in binary) with both
    wheels' speeds set for 4 ticks 40 before an event starts: to 100 km/h and to 10
    km/h (the window's ends: inside), to 60 and 36 km/h (|60 - 36| = 0.5 * 0.5 * 96
    exactly: not turning), to 60 and 35 km/h (turning). The speed jumps empty the
    reference for their 2h samples, no more; the gates in blocks as tick by tick."""
    params = dataclasses.replace(
        GATED, event=dataclasses.replace(GATED.event, turning_max_ratio=0.5)
    )
    est = Estimator(params)
    t, values, times = _drive(est, 5, 7000, 0)
    idx = est.store.index
    values[:, idx["clutch_open"]] = 1.0
    p = values[:, idx["pressure_FL"]]
    starts = np.flatnonzero((p[1:] > 0.0) & (p[:-1] == 0.0)) + 1
    bounds = [(100.0, 100.0), (10.0, 10.0), (60.0, 36.0), (60.0, 35.0)]
    for s, (fl, fr) in zip(starts[:4], bounds, strict=True):
        values[s + 10 : s + 14, idx["speed_FL"]] = fl
        values[s + 10 : s + 14, idx["speed_FR"]] = fr
    events = compare_blocks(params, (t, values, times), 6900, [int(starts[1]) + 12, 3000])
    assert [e.reason for e in events if e.wheel == "FL"][:4] == [None, None, None, "turning"]
