"""One wheel's configuration variants, published state and event-fit settling, by hand.

tests/test_wheel.py drives the thesis's configuration (symmetric difference, WECO, the
fixed-gain filter); these pin down the others a wheel can be built with (the observer,
CUSUM, the variance-aware and change-aware filters, a learned lag), what it publishes
and restores, and :meth:`WheelEstimator.resolve`, each against values computed by hand
or by the component alone (conftest.SMALL: h = 2, a 10-sample reference needing 5).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import DEV_PRESSURE, SMALL, Rig, small_params

from apest.core.change_filter import ChangeAwareFilter
from apest.core.event import EventResult, WheelState
from apest.core.observer import AccelerationObserver
from apest.core.onset_fit import WheelFit
from apest.core.recursive_filter import VarianceAwareFilter
from apest.core.wheel import END_HOLD, Snapshot, WheelEstimator

H = SMALL.derivative.h
DT = SMALL.dt


def _feed(w: WheelEstimator, k: int, v: float, p: float, soft: str | None = None) -> list:
    out: list[EventResult] = []
    w.update(DT * k, v, DT * k, p, DT * k, None, soft, False, out)
    return out


# -- the observer -------------------------------------------------------------------------

OBSERVER = small_params(
    derivative={
        "method": "observer",
        "jerk_psd": 0.05,
        "speed_noise_kmh": 0.1,
        "observer_memory_s": 0.05,  # 5 samples
    }
)


def test_the_observer_gives_the_current_samples_acceleration() -> None:
    """With the observer the wheel's acceleration is the observer's own (built with the
    configured jerk density and speed noise), paired with the pressure of the same tick:
    the event starts at the very tick whose pressure exceeds the threshold."""
    w = WheelEstimator("FL", OBSERVER)
    alone = AccelerationObserver(DT, 0.05, 0.1)
    speeds = [50.0 - 0.03 * k + 0.02 * math.sin(k) for k in range(60)]
    for k, v in enumerate(speeds):
        _feed(w, k, v, 0.0)
        alone.update(v, DT * k)
    assert alone.settled
    assert w.last_acc == alone.value
    assert w.last_t == DT * 59 and not w.in_event
    _feed(w, 60, 50.0, 0.05)
    assert w.in_event and w.last_p == 0.05 and w.last_t == DT * 60


def test_the_observer_keeps_a_gate_in_its_memory() -> None:
    """A gate empties the reference for ``observer_memory_s`` (5 samples) after it (the
    observer settles on its steady gain after 43 samples here)."""
    w = WheelEstimator("FL", OBSERVER)
    for k in range(80):
        _feed(w, k, 50.0, 0.0)
    assert w.ref.count == SMALL.reference.window
    _feed(w, 80, 50.0, 0.0, soft="turning")
    for k in range(81, 86):
        _feed(w, k, 50.0, 0.0)
        assert w.ref.count == 0
    _feed(w, 86, 50.0, 0.0)
    assert w.ref.count == 1


# -- CUSUM ------------------------------------------------------------------------------


def test_cusum_finds_the_deviation_of_each_event() -> None:
    """The CUSUM detector's point of deviation is the first changed sample of the event
    (its statistic stays 0 on the undisturbed ones): the same sample WECO's rule 1 finds,
    in each of two events (each starts its own trail), and no WECO rule is named."""
    rig = Rig(small_params(detector={"method": "cusum", "cusum_arl0": 500.0}))
    e0, (first,) = rig.brake()
    assert first.accepted and first.rule is None
    assert first.pressure_bar == pytest.approx(DEV_PRESSURE)
    assert first.t == pytest.approx(rig.t(e0 + 8))
    e1, (second,) = rig.brake(pre=30, slow_from=20)  # deviation at e1 + 18, 0.19 bar
    assert second.accepted and second.rule is None
    assert second.pressure_bar == pytest.approx(0.19)
    assert second.t == pytest.approx(rig.t(e1 + 18))


def test_cusum_without_a_deviation() -> None:
    """CUSUM on an event whose wheel never slows: no alarm, ``no_deviation``."""
    rig = Rig(small_params(detector={"method": "cusum"}))
    rig.run(20, v=50.0, p=0.0)
    rig.run(30, p=0.3)
    (ev,) = rig.run(END_HOLD + 2 * H + 5, p=0.0)
    assert ev.reason == "no_deviation" and ev.pressure_bar is None


# -- the filters and what a wheel publishes -----------------------------------------------


def _observations(
    rig: Rig, slow_froms: tuple[int, ...] = (10, 10, 30, 30, 30, 12, 10)
) -> list[float]:
    """The observations of standard events whose speed falls from these samples on (each
    0.01 bar * (slow_from - 1))."""
    out = []
    for slow_from in slow_froms:
        _, evs = rig.brake(pre=30, slow_from=slow_from)
        assert len(evs) == 1 and evs[0].pressure_bar is not None
        out.append(evs[0].pressure_bar)
    return out


def test_the_variance_filter_is_built_from_the_params() -> None:
    """Each observation updates a variance-aware filter with the configured prior,
    spread, process noise, gate and floor (the same as the filter fed alone)."""
    f = {
        "kind": "variance",
        "initial_bar": 0.2,
        "initial_spread_bar": 0.3,
        "process_noise_bar": 0.02,
        "gate_sigma": 2.5,
        "min_observation_std_bar": 0.05,
    }
    rig = Rig(small_params(filter=f))
    alone = VarianceAwareFilter(0.2, 0.3, 0.02, 2.5, 0.05)
    obs = _observations(rig)
    for p in obs:
        alone.update(p)
    assert rig.wheel.filter.state() == alone.state()
    assert rig.wheel.estimate == alone.estimate


def test_the_change_filter_is_built_from_the_params() -> None:
    """As above, for the change-aware filter and its two thresholds: observations that
    rise by 0.02 bar ten times, then stay at 0.27 bar fifteen times, switch it to
    tracking (evidence 0.7) and back to averaging (0.4); with the default thresholds it
    would not have switched, and with a steady one of 3 it would still be tracking."""
    f = {
        "kind": "change",
        "initial_bar": 0.2,
        "initial_spread_bar": 0.3,
        "process_noise_bar": 0.02,
        "gate_sigma": 10.0,
        "min_observation_std_bar": 0.05,
        "change_threshold": 0.7,
        "steady_threshold": 0.4,
    }
    rig = Rig(small_params(filter=f))
    alone = ChangeAwareFilter(0.2, 0.3, 0.02, 10.0, 0.05, 0.7, 0.4)
    changing = []
    for p in _observations(rig, (10, 12, 14, 16, 18, 20, 22, 24, 26, 28, *[28] * 15)):
        alone.update(p)
        changing.append(alone.changing)
    assert rig.wheel.filter.state() == alone.state()
    assert changing[9] and not changing[-1]


def test_an_outlier_is_rejected_and_not_observed() -> None:
    """A gated observation is emitted as ``outlier``: the filter keeps its estimate and
    count, and the wheel's last observation stays the one before."""
    params = small_params(
        filter={"kind": "variance", "initial_spread_bar": 0.05, "gate_sigma": 1.0}
    )
    rig = Rig(params)
    for _ in range(3):
        rig.brake(pre=30)
    before = rig.wheel.snapshot()
    _, (ev,) = rig.brake(pre=30, slow_from=35)  # the pressure's 0.3 bar, far off 0.09
    assert (ev.accepted, ev.reason) == (False, "outlier")
    assert ev.pressure_bar == 0.3 and ev.estimate_bar is None
    assert rig.wheel.snapshot() == before
    assert rig.wheel.last_observed == pytest.approx(DEV_PRESSURE)


def test_the_snapshot_is_what_the_wheel_publishes() -> None:
    """Estimate, last observation, count, spread and implausible count, by hand: the
    fixed filter (kd = 0.5) after one observation of 0.09 bar, then an implausible one."""
    rig = Rig(small_params(filter={"plausible_max_bar": 0.15}))
    assert rig.wheel.snapshot() == Snapshot(0.4, None, 0, 0.1, 0)
    rig.brake()
    assert rig.wheel.snapshot() == Snapshot(
        0.4 + 0.5 * (DEV_PRESSURE - 0.4), DEV_PRESSURE, 1, 0.1, 0
    )
    rig.brake(pre=30, slow_from=20)  # 0.19 bar: implausible
    snap = rig.wheel.snapshot()
    assert (snap.observations, snap.implausible) == (1, 1)


@pytest.mark.parametrize("bound", ["plausible_min_bar", "plausible_max_bar"])
def test_an_observation_at_a_plausibility_bound_is_plausible(bound: str) -> None:
    """The plausible window is closed: an observation exactly at either end is taken."""
    _, (ev,) = Rig(small_params(filter={bound: 0.01 * 9})).brake()
    assert ev.pressure_bar == 0.01 * 9 and ev.accepted


def test_reference_mean_and_std_follow_the_window_outside_events() -> None:
    """Outside an event ref_mean and ref_std are the window's (no floor on the std);
    inside they are the reference frozen at the event's start (the std floored)."""
    rig = Rig()
    w = rig.wheel
    v = 50.0
    for _ in range(30):  # slowing at 0.05 km/h per sample: -5 km/h/s
        v -= 0.05
        rig.step(v=v, p=0.0)
    assert w.ref_mean == pytest.approx(-5.0 / 3.6)
    assert w.ref_std == pytest.approx(0.0, abs=1e-9)
    for _ in range(H + 1):  # still slowing as the event starts
        v -= 0.05
        rig.step(v=v, p=0.3)
    assert w.in_event
    rig.run(10, v=v, p=0.3)  # constant speed inside the event: the reference stays
    assert w.ref_mean == pytest.approx(-5.0 / 3.6)
    assert w.ref_std == SMALL.reference.min_std
    rig.run(60, v=v, p=0.0)  # the event ends; the window refills at constant speed
    assert not w.in_event
    assert w.ref_mean == pytest.approx(0.0, abs=1e-9)


# -- gates inside an event ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("gate", "reason"),
    [
        ({1: {"accelerator_pedal": 9.0}, 5: {"abs_active": 1.0}}, "accelerator_pressed"),
        ({1: {"abs_active": 1.0}, 5: {"accelerator_pedal": 9.0}}, "abs_active"),
        ({3: {"abs_active": 1.0, "accelerator_pedal": 9.0}}, "abs_active"),
    ],
)
def test_the_first_gate_of_an_event_names_its_rejection(
    gate: dict[int, dict[str, float]], reason: str
) -> None:
    """An event violated by several gates is rejected for the first; a hard and a soft
    one at the same sample: the hard one."""
    _, (ev,) = Rig().brake(gate=gate)
    assert ev.reason == reason


@pytest.mark.parametrize(
    ("fresh", "reason"), [(9, "accelerator_pressed"), (10, "short_pre_braking")]
)
def test_a_short_reference_names_a_recent_gate(fresh: int, reason: str) -> None:
    """An event starting on a short reference names the gate that emptied it while the
    gate's samples could still be in the window (up to ``2h + window`` updates after it),
    else ``short_pre_braking``. Here the gate's update is k = 21 (its samples gone
    after k = 25); ``fresh`` updates later the inputs go stale (the reference is
    emptied), and the 5th update after that is the first with an acceleration: the
    event starts at k = 26 + fresh, within 25 + 10 for fresh = 9, not for 10."""
    w = WheelEstimator("FL", SMALL)
    k = 0
    for _ in range(20):
        k += 1
        _feed(w, k, 50.0, 0.0)
    k += 1
    _feed(w, k, 50.0, 0.0, soft="accelerator_pressed")
    for _ in range(fresh):
        k += 1
        _feed(w, k, 50.0, 0.0)
    out: list[EventResult] = []
    w.go_stale(DT * k, out)
    assert out == []
    for _ in range(5):
        k += 1
        _feed(w, k, 50.0, 0.3)
    assert w.in_event
    for _ in range(END_HOLD + H):
        k += 1
        out += _feed(w, k, 50.0, 0.0)
    assert [e.reason for e in out] == [reason]


# -- persistence ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        {"implausible": 1.5},
        {"implausible": -1},
        {"last_observed": math.nan},
        {"last_observed": -0.001},
        {"last_observed": 64.001},
    ],
)
def test_restore_rejects_a_state_no_wheel_could_have(bad: dict[str, float]) -> None:
    """A fractional or negative implausible count, or a last observation that is no
    pressure (NaN, below 0, above 64 bar), is refused."""
    w = WheelEstimator("FL", SMALL)
    with pytest.raises(ValueError, match=r"^(implausible|last_observed) "):
        w.restore({"estimate": 0.4, "count": 0, "var": 0.0, **bad})


@pytest.mark.parametrize("lo", [0.0, 64.0])
def test_restore_takes_the_counts_and_the_ends_of_the_pressure_range(lo: float) -> None:
    """A saved implausible count comes back (3 = fault_after: the wheel is in FAULT),
    and a last observation at either end of 0 - 64 bar is one."""
    w = WheelEstimator("FL", SMALL)
    w.restore({"estimate": 0.5, "count": 2, "var": 0.0, "implausible": 3, "last_observed": lo})
    w.stale = False
    assert w.state is WheelState.FAULT
    assert w.last_observed == lo and isinstance(w.last_observed, float)
    assert w.state_dict() == {
        "estimate": 0.5,
        "count": 2,
        "var": 0.0,
        "implausible": 3,
        "last_observed": lo,
    }


# -- the event fit's results (resolve) -------------------------------------------------

LAGGED = small_params(
    onset={
        "method": "fit",
        "lag_probe_s": 0.02,
        "lag_prior_s": 0.05,
        "lag_max_s": 0.1,
        "lag_memory": 0.9,
        "variance_inflation": 3.0,
        "lag_dead_zone_s": 0.001,
    },
    filter={"kind": "variance", "initial_spread_bar": 0.2, "process_noise_bar": 0.01},
)
EV = EventResult("FL", t=1.0, t_start=0.5, t_end=2.0, accepted=True, pressure_bar=0.3, rule=1)


def test_resolve_observes_the_fit_with_the_lags_uncertainty() -> None:
    """An accepted fit becomes the observation (its theta at its crossing time), its
    variance widened by the lag's spread times the pressure's rate; then the fit's
    probes update the lag, once per fit. By hand: the lag's spread is its prior's,
    0.05 s, so the variance is 0.0004 + (2 bar/s * 0.05 s)^2 = 0.0104; the prior
    variance 0.2^2 + 0.01^2 = 0.0401, the gain 0.0401 / 0.0505. The probes (5, 1, 3)
    at d = 0.02 s: curvature 15000, slope -50, a step of 1/300 s, weighted 2500 against
    the prior's 400: a lag of round(2500 / 300 / 2900, 4) = 0.0029 s."""
    w = WheelEstimator("FL", LAGGED)
    assert w.state_dict()["lag_s"] == 0.0 and w.state_dict()["lag_n"] == 0
    fit = WheelFit(0.5, 0.0004, 1.0, 1.23, True, probe=(5.0, 1.0, 3.0), rate=2.0)
    out: list[EventResult] = []
    w.resolve([EV, EV], fit, out)
    est = 0.4 + 0.0401 / 0.0505 * (0.5 - 0.4)
    assert out[0].t == 1.23 and out[0].pressure_bar == 0.5 and out[0].accepted
    assert out[0].estimate_bar == pytest.approx(est, rel=1e-12)
    assert len(out) == 2
    state = w.state_dict()
    assert state["lag_s"] == 0.0029 and state["lag_n"] == 1
    assert w.last_observed == 0.5


def test_resolve_without_a_lag_takes_the_fits_variance() -> None:
    """Without a learned lag the observation's variance is the fit's own: the default
    prior 0.1^2 + 0.002^2, the gain p / (p + 0.0004)."""
    w = WheelEstimator("FL", small_params(onset={"method": "fit"}, filter={"kind": "variance"}))
    assert "lag_s" not in w.state_dict()
    out: list[EventResult] = []
    w.resolve([EV], WheelFit(0.5, 0.0004, 1.0, 1.23, True, rate=2.0), out)
    p = 0.1**2 + 0.002**2
    assert out[0].estimate_bar == pytest.approx(0.4 + p / (p + 0.0004) * 0.1, rel=1e-12)


@pytest.mark.parametrize(
    ("fit", "reason", "detail"),
    [
        (None, "fit_no_fit", None),
        (WheelFit(math.nan, math.inf, 0.0, 0.0, False, "window_lost"), "fit_window_lost", None),
        (WheelFit(math.nan, math.inf, 0.0, 0.0, False, "error", "E: x"), "fit_error", "E: x"),
    ],
)
def test_resolve_drops_the_events_of_a_failed_fit(
    fit: WheelFit | None, reason: str, detail: str | None
) -> None:
    """No fit, or one that failed: each event is dropped with the fit's reason (and the
    detail of one that raised), the filter and the lag untouched."""
    w = WheelEstimator("FL", LAGGED)
    out: list[EventResult] = []
    w.resolve([EV, EV], fit, out)
    assert (
        out
        == [
            EventResult("FL", 1.0, 0.5, 2.0, False, reason, 0.3, None, 1, detail),
        ]
        * 2
    )
    assert w.filter.count == 0 and w.state_dict()["lag_n"] == 0


def test_a_pending_event_waits_for_the_fit() -> None:
    """With the event fit an event that found its deviation is queued, not observed."""
    w = WheelEstimator("FL", small_params(onset={"method": "fit"}))
    out: list[EventResult] = []
    v = 50.0
    for k in range(90):  # 20 steady, the standard event (conftest.Rig.brake), 30 at rest
        i = k - 20
        v -= 0.05 if i >= 10 and i < 40 else 0.0
        out += _feed(w, k, v, min(0.01 * (i + 1), 0.3) if 0 <= i < 40 else 0.0)
    assert out == [] and w.filter.count == 0 and not w.in_event
    (ev,) = w.pending or []
    assert ev.accepted and ev.pressure_bar == pytest.approx(DEV_PRESSURE)
    assert ev.t == pytest.approx(DT * 28) and ev.rule == 1
    assert not w.observes


def test_an_empty_block_changes_nothing() -> None:
    """:meth:`WheelEstimator.update_many` of no samples: an empty block, the wheel still
    stale (it has had no fresh input)."""
    w = WheelEstimator("FL", SMALL)
    empty = np.zeros(0)
    codes = np.zeros(0, dtype=np.int64)
    block = w.update_many(empty, empty, empty, empty, codes, codes, np.zeros(0, bool), (None,))
    assert block.events == [] and block.spans == [] and block.marks == []
    assert w.state is WheelState.STALE


# -- update_many against update, on hand-made streams ----------------------------------

#: the gate codes of the streams below: 0 none, then these reasons (any codes will do)
CODES: tuple[str | None, ...] = (None, "accelerator_pressed", "abs_active")
ACC, ABS = 1, 2


def _stream(n: int, events: list[tuple[int, int]], speed_drop_from: int = 10) -> list[list[float]]:
    """Per tick [v, p, hard, soft, braking_raw]: about 50 km/h (a wiggle of 0.01 km/h,
    so that each acceleration in the reference is another, far from a deviation), and
    for each (first, length) the standard event's pressure ramp (0.01 bar per tick up
    to 0.3) and, from its ``speed_drop_from``-th tick, the speed falling 0.05 km/h per
    tick (the deviation then at aligned sample first + speed_drop_from - 2, found at
    tick first + speed_drop_from)."""
    rows = [[50.0, 0.0, 0, 0, 0] for _ in range(n)]
    v = 50.0
    for k in range(n):
        for first, length in events:
            i = k - first
            if 0 <= i < length:
                rows[k][1] = min(0.01 * (i + 1), 0.3)
                if i >= speed_drop_from:
                    v -= 0.05
        rows[k][0] = v + 0.01 * math.sin(k)
    return rows


def _state(w: WheelEstimator) -> tuple[object, ...]:
    return (w.in_event, w._k, w._dirty_until, w._dirty_reason, w._below, w._ev_reason,
            w._dev_t, w.ref.values(), w.snapshot(), w.last_t, w.last_p)  # fmt: skip


def _both(rows: list[list[float]], cuts: list[int]) -> list[tuple[int, EventResult]]:
    """The stream through :meth:`WheelEstimator.update` one tick at a time and through
    :meth:`WheelEstimator.update_many` in blocks cut at ``cuts``: the same events at the
    same ticks, inside an event after the same ticks (the blocks' spans), the same state
    after each block; returns (tick, event) of the ticks'."""
    one, bulk = WheelEstimator("FL", SMALL), WheelEstimator("FL", SMALL)
    expected: list[tuple[int, EventResult]] = []
    inside: list[bool] = []
    states = []
    for k, (v, p, hard, soft, raw) in enumerate(rows):
        out: list[EventResult] = []
        one.update(DT * k, v, DT * k, p, DT * k, CODES[int(hard)], CODES[int(soft)], bool(raw), out)
        expected.extend((k, e) for e in out)
        inside.append(one.in_event)
        states.append(_state(one))
    a = np.array(rows)
    t = DT * np.arange(len(rows))
    got: list[tuple[int, EventResult]] = []
    got_inside: list[bool] = []
    for lo, hi in zip([0, *cuts], [*cuts, len(rows)], strict=True):
        block = bulk.update_many(
            a[lo:hi, 0], t[lo:hi], a[lo:hi, 1], t[lo:hi], a[lo:hi, 2].astype(np.int64),
            a[lo:hi, 3].astype(np.int64), a[lo:hi, 4] > 0, CODES,
        )  # fmt: skip
        got.extend((lo + q, e) for q, evs in block.events for e in evs)
        got_inside.extend(any(a <= q < b for a, b in block.spans) for q in range(hi - lo))
        assert _state(bulk) == states[hi - 1], (lo, hi)
    assert got == expected
    assert got_inside == inside
    return expected


def test_a_gate_at_an_events_last_tick_rejects_it_and_one_after_does_not() -> None:
    """A hard gate at the tick that ends an event (its END_HOLD-th sample at or below the
    threshold, aligned tick 20 + 40 + 19, produced at tick 81) rejects the event; one at
    the tick after is outside it: the event is accepted, the gate empties the reference."""
    for gate, reason in ((81, "abs_active"), (82, None)):
        rows = _stream(140, [(20, 40)])
        rows[gate][2] = ABS
        for cuts in ([], [60], [81], [82], [83]):
            ((k, ev),) = _both(rows, cuts)
            assert k == 81 and ev.reason == reason


def test_a_block_starting_with_a_gate_names_it() -> None:
    """ABS at tick 25, then the accelerator at tick 33 only, at a block's first sample:
    the next event, on a reference they emptied (4 samples after the accelerator's
    2h, 5 needed), is rejected for the later gate (the block knows which gate was
    last, also when it is its first sample)."""
    rows = _stream(140, [(40, 40)])
    rows[25][2] = ABS
    rows[33][3] = ACC
    for cuts in ([], [33], [34], [32, 33], [33, 34]):
        ((_, ev),) = _both(rows, cuts)
        assert ev.reason == "accelerator_pressed"


def test_a_flicker_across_blocks_stays_one_event() -> None:
    """The pressure back above the threshold for one sample 15 samples after the release
    (raw tick 75, aligned at tick 77): the event goes on, and ends END_HOLD samples
    after that one (aligned 95, at tick 97), also when a block starts with that sample."""
    rows = _stream(200, [(20, 40)])
    rows[75][1] = 0.2
    for cuts in ([], [76], [77], [78], [74, 77, 78]):
        evs = _both(rows, cuts)
        assert [(k, e.accepted) for k, e in evs] == [(75 + END_HOLD + H, True)]


def test_going_stale_ends_the_event_at_that_time() -> None:
    """Inputs going stale inside an event end it as ``stale_inputs`` at that time."""
    w = WheelEstimator("FL", SMALL)
    for k, (v, p, *_) in enumerate(_stream(40, [(20, 40)])):
        _feed(w, k, v, p)
    assert w.in_event
    out: list[EventResult] = []
    w.go_stale(0.75, out)
    (ev,) = out
    assert (ev.reason, ev.t_end, ev.t_start) == ("stale_inputs", 0.75, DT * 20)


def test_restore_of_an_older_state_and_of_a_learned_lag() -> None:
    """A state without an implausible count (an older apest's) starts with none; a
    learned lag comes back as it was saved."""
    w = WheelEstimator("FL", SMALL)
    w.restore({"estimate": 0.5, "count": 1, "var": 0.0})
    assert w.snapshot().implausible == 0 and w.state_dict()["implausible"] == 0
    lagged = WheelEstimator("FL", LAGGED)
    saved = {"estimate": 0.5, "count": 1, "var": 0.01, "lag_s": 0.02, "lag_h": 3.0,
             "lag_hu": 0.06, "lag_n": 2, "implausible": 0}  # fmt: skip
    lagged.restore(saved)
    assert lagged.state_dict() == saved


@pytest.mark.parametrize(
    ("gates", "reason"),
    [
        ({50: (0, ACC)}, "accelerator_pressed"),  # a soft gate at the deviation's tick
        ({51: (0, ACC)}, None),  # ... at the tick after: too late to matter
        ({44: (ABS, 0), 45: (0, ACC), 47: (ABS, 0)}, "abs_active"),  # the first gate names it
        ({44: (0, ACC), 45: (ABS, 0), 47: (ABS, 0)}, "accelerator_pressed"),
        ({43: (0, ACC), 46: (ABS, ACC)}, "accelerator_pressed"),
        ({46: (ABS, ACC)}, "abs_active"),  # hard and soft at one tick: the hard one
        ({55: (0, ACC), 58: (0, ACC)}, None),  # soft ones after the deviation
        ({55: (ABS, 0)}, "abs_active"),  # a hard one: the whole event
    ],
)
def test_gates_inside_an_event_in_blocks(gates: dict[int, tuple[int, int]], reason: str) -> None:
    """The event of ticks 40 - 79 (on at tick 42) finds its deviation at tick 50: a soft
    gate up to that tick rejects it, a hard one anywhere in it; the first gate names it,
    alike in blocks cut before, at and after the gates and the deviation."""
    rows = _stream(140, [(40, 40)])
    for k, (hard, soft) in gates.items():
        rows[k][2], rows[k][3] = hard, soft
    for cuts in ([], [45], [46], [47], [50], [51], [52], [44, 46, 56]):
        ((_, ev),) = _both(rows, cuts)
        assert ev.reason == reason


def test_a_flicker_inside_a_block_restarts_the_count() -> None:
    """Blocks that hold the one-sample flicker of the test above (or start with it) and
    end before the event does: the count of samples below restarts after it."""
    rows = _stream(200, [(20, 40)])
    rows[75][1] = 0.2
    for cuts in ([70, 85], [77, 85], [70, 77, 90], [77, 78, 96]):
        evs = _both(rows, cuts)
        assert [(k, e.accepted) for k, e in evs] == [(75 + END_HOLD + H, True)]


def test_the_reference_after_an_event_without_deviation() -> None:
    """An event that never deviates leaves the reference clean: it refills from the
    sample after the event's last (blocks cut a few samples after it, at tick 81)."""
    rows = _stream(140, [(20, 40)], speed_drop_from=99)
    for cuts in ([], [84], [82, 86], [81, 83]):
        ((k, ev),) = _both(rows, cuts)
        assert (k, ev.reason) == (81, "no_deviation")


def test_the_reference_refills_after_a_gate_in_a_block() -> None:
    """A gate at tick 30 outside events: the reference refills from tick 35 on; blocks
    that end a few samples later hold just those."""
    rows = _stream(60, [])
    rows[30][3] = ACC
    for cuts in ([36], [37, 39], [31, 40], [30, 35]):
        assert _both(rows, cuts) == []


def test_a_gate_in_a_block_without_accelerations_is_remembered() -> None:
    """A gate at tick 1, in a first block of two samples (no acceleration yet): the event
    starting at tick 7 on a short reference is rejected for it."""
    rows = _stream(80, [(5, 30)])
    rows[1][3] = ACC
    for cuts in ([2], [1, 2], [3]):
        ((_, ev),) = _both(rows, cuts)
        assert ev.reason == "accelerator_pressed"


# -- how the configuration reaches the wheel's parts -------------------------------------


def test_the_derivative_divides_by_the_speed_samples_times() -> None:
    """With ``use_timestamps`` the acceleration divides by the two speed samples' own
    times (jittered here); without, by 2 h dt (dt = 0.02 s here)."""
    stamped = WheelEstimator("FL", small_params(derivative={"h": 2, "use_timestamps": True}))
    fixed = WheelEstimator("FL", small_params(dt=0.02, stale_after_s=0.2))
    v = [50.0 - 0.05 * k for k in range(12)]
    t = [0.01 * k + 0.001 * (k % 3) for k in range(12)]  # 11 - 7: 0.041 s
    out: list[EventResult] = []
    for k in range(12):
        stamped.update(t[k], v[k], t[k], 0.0, t[k], None, None, False, out)
        fixed.update(t[k], v[k], t[k], 0.0, t[k], None, None, False, out)
    assert stamped.last_acc == pytest.approx((v[11] - v[7]) / (3.6 * (t[11] - t[7])), rel=1e-12)
    assert fixed.last_acc == pytest.approx((v[11] - v[7]) / (3.6 * 4 * 0.02), rel=1e-12)


@pytest.mark.parametrize(
    ("start", "ramp", "reason", "dev"), [(40, 9, None, 38), (40, 6, "no_deviation", None),
                                         (32, 9, None, 30)]
)  # fmt: skip
def test_cusum_alarms_at_its_configured_threshold(
    start: int, ramp: int, reason: str | None, dev: int | None
) -> None:
    """CUSUM with k = 0.2 and arl0 = 50 at a variance factor of 3: h = 6.15 (Siegmund).
    The reference is noise-free (std floored at 1 m/s^2, mean 0); inside the event (on
    at aligned sample 30) the speed falls 0.036 km/h per tick for ``ramp`` ticks from
    tick ``start``: the aligned accelerations are -0.25, -0.5, -0.75 (ramping in), -1
    (ramp - 3 times), -0.75, -0.5, -0.25 m/s^2 from aligned sample start - 2 on, so S
    reaches 1.8 + 0.8 (ramp - 3): 6.6 for 9 ticks (an alarm, the change at that first
    falling sample; from tick 32 it is the event's first, and the alarm comes 7 samples
    later), 4.2 for 6 (none). With the default arl0 (h = 38.6) or k (0.5: S 3.5 < h =
    3.91) the first would not alarm, with the default variance factor (h = 3.68) the
    second would."""
    det = {"method": "cusum", "cusum_k": 0.2, "cusum_arl0": 50.0, "cusum_variance_factor": 3.0}
    w = WheelEstimator("FL", small_params(detector=det, reference={"min_std": 1.0}))
    out: list[EventResult] = []
    v = 50.0
    for k in range(100):
        if start <= k < start + ramp:
            v -= 0.036
        out += _feed(w, k, v, 0.3 if 30 <= k < 70 else 0.0)
    (ev,) = out
    assert ev.reason == reason
    if dev is not None:
        assert ev.t == DT * dev and ev.pressure_bar == 0.3


def test_cusum_finds_a_change_at_the_events_first_sample() -> None:
    """The speed falling from the event's first sample on: the change is its first."""
    rig = Rig(small_params(detector={"method": "cusum"}, filter={"plausible_min_bar": 0.0}))
    e0, (ev,) = rig.brake(slow_from=2)
    assert ev.accepted and ev.t == pytest.approx(rig.t(e0)) and ev.t == ev.t_start
    assert ev.pressure_bar == pytest.approx(0.01)


@pytest.mark.parametrize(("side", "reason"), [("lower", "no_deviation"), ("both", None)])
def test_weco_side_lower_ignores_a_wheel_speeding_up(side: str, reason: str | None) -> None:
    """The configured WECO side reaches the rules: a wheel that speeds up while braked
    deviates on both sides only."""
    rig = Rig(small_params(weco={"rules": (1,), "side": side}))
    _, (ev,) = rig.brake(decel=-0.05)
    assert ev.reason == reason


def test_the_fixed_filter_starts_from_the_configured_spread() -> None:
    """The fixed filter's spread is the configured initial one until two observations."""
    rig = Rig(small_params(filter={"initial_spread_bar": 0.25}))
    assert rig.wheel.snapshot().spread == 0.25
    rig.brake()
    assert rig.wheel.snapshot().spread == 0.25


def test_the_second_fit_takes_the_lag_less_its_dead_zone() -> None:
    """After the first fit the lag is 0.0029 s (above); the second fit was taken at that
    less the dead zone, 0.0019 s, with the same probes: the step 1/300 s again, the sums
    decayed by the memory 0.9: curvature 0.9 * 2500 + 2500 = 4750 and
    0.9 * 2500 / 300 + 2500 * (0.0019 + 1/300) = 20.583, so the lag is
    round(20.583 / (4750 + 400), 4) = 0.004 s (0.0045 without the dead zone)."""
    w = WheelEstimator("FL", LAGGED)
    fit = WheelFit(0.5, 0.0004, 1.0, 1.23, True, probe=(5.0, 1.0, 3.0), rate=2.0)
    out: list[EventResult] = []
    w.resolve([EV], fit, out)
    w.resolve([EV], fit, out)
    assert w.state_dict()["lag_s"] == 0.004 and w.state_dict()["lag_n"] == 2


def test_a_new_wheel_before_any_sample() -> None:
    """What a wheel shows before its first aligned sample: not in an event, the trace
    values at 0 (the observer's: nothing while it has not settled)."""
    for params in (SMALL, OBSERVER):
        w = WheelEstimator("FL", params)
        assert w.in_event is False
        assert (w.last_t, w.last_acc, w.last_p) == (0.0, 0.0, 0.0)
    w = WheelEstimator("FL", OBSERVER)
    for k in range(30):  # not settled yet (43 samples)
        _feed(w, k, 50.0 - 0.01 * k, 0.0)
    assert w.ref.count == 0 and (w.last_t, w.last_acc) == (0.0, 0.0)


def test_rejected_events_say_so_and_name_their_rule() -> None:
    """Rejected events are ``accepted is False`` (not merely falsy), an implausible or a
    short-reference one still with the rule that found its deviation; the wheel is out
    of the event after each."""
    rig = Rig(small_params(filter={"plausible_max_bar": 0.05}))
    _, (short,) = rig.brake(pre=5)
    _, (implausible,) = rig.brake(pre=30)
    assert (short.reason, implausible.reason) == ("short_pre_braking", "implausible_observation")
    for ev in (short, implausible):
        assert ev.accepted is False and ev.rule == 1
    assert rig.wheel.in_event is False
