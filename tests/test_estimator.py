"""The vehicle-level gates of Estimator.tick, with the hand-driven rig (conftest.Rig).

Raw tick e0 + i of the standard event produces aligned sample e0 + i - 2; the point
of deviation (aligned e0 + 8) is found at raw tick e0 + 10. A soft gate matters
only until then, a hard gate for the whole event.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from conftest import DEV_PRESSURE, SMALL, Rig, small_params
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apest.core.estimator import Estimator
from apest.core.event import REJECT_REASONS, WheelState
from apest.core.inputs import VEHICLE_INPUTS
from apest.core.params import EstimatorParams, WheelSpec

BEFORE_DEV = 3  # event tick i before the point of deviation
AFTER_DEV = 25  # event tick i after it (the event is still on)
AXLE = (WheelSpec("FL", 1, "left"), WheelSpec("FR", 1, "right"))


def _reason(rig: Rig, gate: dict[int, dict[str, float]], **kw: object) -> str | None:
    _, out = rig.brake(gate=gate, **kw)  # type: ignore[arg-type]
    assert len(out) == 1
    return out[0].reason


def test_clean_event_is_accepted(rig: Rig) -> None:
    _, (ev,) = rig.brake()
    assert ev.accepted and ev.pressure_bar == pytest.approx(DEV_PRESSURE)


# -- hard gates: the whole event -------------------------------------------------------


@pytest.mark.parametrize("name", ["abs_active", "retarder_active", "exhaust_brake_active"])
@pytest.mark.parametrize("i", [0, BEFORE_DEV, AFTER_DEV, 38])
def test_hard_gate_rejects_the_whole_event(rig: Rig, name: str, i: int) -> None:
    assert _reason(rig, {i: {name: 1.0}}) == name


@pytest.mark.parametrize("name", ["abs_active", "retarder_active", "exhaust_brake_active"])
def test_hard_gate_just_before_the_event_rejects_it(rig: Rig, name: str) -> None:
    # the gated raw sample is inside the next event's first differences: the
    # reference was emptied, and the event names the gate rather than "short"
    rig.run(20, v=50.0, p=0.0)
    rig.step({name: 1.0})
    assert _reason(rig, {}, pre=0) == name


def test_hard_gate_long_before_the_event_is_forgotten(rig: Rig) -> None:
    rig.run(20, v=50.0, p=0.0)
    rig.step({"abs_active": 1.0})
    # 2h samples to clear plus a full reference window (> min_samples)
    _, (ev,) = rig.brake(pre=2 * SMALL.derivative.h + SMALL.reference.window + 1)
    assert ev.accepted


def test_hard_gate_between_events_does_not_leak_into_the_next(rig: Rig) -> None:
    _, (ev,) = rig.brake(gate={AFTER_DEV: {"abs_active": 1.0}})
    assert ev.reason == "abs_active"
    _, (ev,) = rig.brake(pre=30)
    assert ev.accepted


def test_gate_state_values_other_than_on_pass(rig: Rig) -> None:
    # the store holds decoded values: only 1.0 (on) is active; 2 and 3 arrive as NaN
    _, (ev,) = rig.brake(gate={BEFORE_DEV: {"abs_active": 0.0}})
    assert ev.accepted


# -- soft gates: until the point of deviation ------------------------------------------


def test_accelerator_pressed_before_the_deviation(rig: Rig) -> None:
    assert _reason(rig, {BEFORE_DEV: {"accelerator_pedal": 2.0}}) == "accelerator_pressed"


def test_accelerator_pressed_after_the_deviation_is_accepted(rig: Rig) -> None:
    assert _reason(rig, {AFTER_DEV: {"accelerator_pedal": 2.0}}) is None


def test_accelerator_threshold() -> None:
    rig = Rig(small_params(event={"accelerator_max_pct": 5.0}))
    assert _reason(rig, {BEFORE_DEV: {"accelerator_pedal": 5.0}}) is None
    assert _reason(rig, {BEFORE_DEV: {"accelerator_pedal": 5.4}}, pre=30) == ("accelerator_pressed")


def test_accelerator_during_pre_braking_names_the_gate(rig: Rig) -> None:
    rig.run(20, v=50.0, p=0.0)
    rig.step({"accelerator_pedal": 30.0})
    assert _reason(rig, {}, pre=3) == "accelerator_pressed"


def test_clutch_closed_when_required() -> None:
    rig = Rig(small_params(event={"require_clutch_open": True}))
    assert _reason(rig, {BEFORE_DEV: {"clutch_open": 0.0}}) == "clutch_closed"
    assert _reason(rig, {AFTER_DEV: {"clutch_open": 0.0}}, pre=30) is None
    # not required: ignored
    assert _reason(Rig(), {BEFORE_DEV: {"clutch_open": 0.0}}) is None


@pytest.mark.parametrize("v0", [8.0, 120.0, 9.99, 100.5])
def test_speed_out_of_range(v0: float) -> None:
    assert _reason(Rig(), {}, v0=v0) == "speed_out_of_range"


@pytest.mark.parametrize("v0", [10.0 + 10 * 0.05 + 0.01, 100.0])
def test_speed_window_inclusive_and_soft(v0: float) -> None:
    # 10.51 km/h falls below 10 only after the point of deviation: accepted
    assert _reason(Rig(), {}, v0=v0) is None


def test_speed_out_of_range_before_deviation_mid_event(rig: Rig) -> None:
    assert _reason(rig, {BEFORE_DEV: {"speed_FL": 5.0}}) in ("speed_out_of_range",)


def test_turning() -> None:
    rig = Rig(small_params(wheels=AXLE))
    # |50 - 51.5| = 1.5 > 0.02 * 50.75: turning, before the deviation
    rig.brake(gate={BEFORE_DEV: {"speed_FR": 51.5}})
    assert {e.wheel: e.reason for e in rig.events} == {"FL": "turning", "FR": "turning"}


def test_not_turning_within_the_ratio() -> None:
    rig = Rig(small_params(wheels=AXLE))
    rig.run(20, v=50.0, p=0.0)
    # 1.0 km/h on 50.5 mean is 1.98 %: straight on, the reference keeps filling
    rig.run(3, speed_FR=51.0)
    assert rig.est.wheels[0].ref.count == SMALL.reference.window
    rig.run(1, speed_FR=51.2)  # 2.37 %
    assert rig.est.wheels[0].ref.count == 0


def test_turning_needs_a_partner_on_the_same_axle() -> None:
    wheels = (WheelSpec("FL", 1, "left"), WheelSpec("RR", 2, "right"))
    rig = Rig(small_params(wheels=wheels))
    rig.brake(gate={BEFORE_DEV: {"speed_RR": 45.0}})
    assert rig.events[0].wheel == "FL" and rig.events[0].accepted


# -- missing and stale gate inputs -----------------------------------------------------


@pytest.mark.parametrize("name", ["abs_active", "accelerator_pedal", "retarder_active"])
def test_missing_gate_input(rig: Rig, name: str) -> None:
    assert _reason(rig, {BEFORE_DEV: {name: math.nan}}) == "missing_inputs"


def test_missing_hard_gate_input_after_deviation(rig: Rig) -> None:
    assert _reason(rig, {AFTER_DEV: {"exhaust_brake_active": math.nan}}) == "missing_inputs"


def test_missing_soft_gate_input_after_deviation_is_accepted(rig: Rig) -> None:
    assert _reason(rig, {AFTER_DEV: {"accelerator_pedal": math.nan}}) is None


def test_stale_gate_input_rejects_but_the_wheel_is_not_stale(rig: Rig) -> None:
    rig.run(20, v=50.0, p=0.0)
    rig.run(5, p=0.05)
    rig.frozen.add("abs_active")
    rig.run(15, p=0.1)
    assert rig.wheel.state is not WheelState.STALE
    rig.frozen.clear()
    rig.run(60, p=0.0)
    (ev,) = rig.events
    assert ev.reason == "stale_inputs"


def test_unconfigured_inputs_are_no_gates() -> None:
    present = [n for n in VEHICLE_INPUTS if n not in ("abs_active", "accelerator_pedal")]
    rig = Rig(SMALL, present)
    assert "abs_active" not in rig.store.index
    rig.brake()
    assert rig.events[-1].accepted


def test_unknown_input_rejected() -> None:
    with pytest.raises(ValueError, match="unknown inputs"):
        Estimator(SMALL, ["abs_active", "warp_drive"])


# -- reference freezing on vehicle braking ---------------------------------------------


@pytest.mark.parametrize("freeze", [True, False])
def test_vehicle_braking_freezes_other_wheels_reference(freeze: bool) -> None:
    wheels = (WheelSpec("FL", 1, "left"), WheelSpec("RL", 2, "left"))
    rig = Rig(small_params(wheels=wheels, event={"vehicle_braking_freezes_reference": freeze}))
    rig.run(8, v=50.0, p=0.0)
    fl = rig.est.wheels[0]
    before = fl.ref.count
    rig.run(4, pressure_RL=0.3)  # only RL braked
    assert not fl.in_event
    assert fl.ref.count == (before if freeze else before + 4)


# -- states and results on the estimator surface ---------------------------------------


def test_tick_returns_events_of_all_wheels() -> None:
    rig = Rig(small_params(wheels=AXLE))
    rig.brake()
    assert sorted(e.wheel for e in rig.events) == ["FL", "FR"]
    assert all(e.accepted for e in rig.events)
    assert rig.est.ticks == rig.k


def test_one_wheel_stale_the_other_runs() -> None:
    rig = Rig(small_params(wheels=AXLE))
    rig.run(20, v=50.0, p=0.0)
    rig.frozen.add("speed_FR")
    rig.run(15)
    fl, fr = rig.est.wheels
    assert fr.state is WheelState.STALE
    assert fl.state is WheelState.INIT


# -- properties ------------------------------------------------------------------------

_values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=False),
    st.floats(-5.0, 120.0),
    st.sampled_from([0.0, 1.0, 0.3, 50.0, math.nan]),
)
_segment = st.tuples(
    st.integers(1, 40),
    st.dictionaries(
        st.sampled_from(
            [*VEHICLE_INPUTS, "speed_FL", "speed_FR", "pressure_FL", "pressure_FR", "v", "p"]
        ),
        _values,
        max_size=4,
    ),
    st.booleans(),  # freeze the speed (it goes stale)
)


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(
    segments=st.lists(_segment, max_size=12), rules=st.sampled_from([(1,), (1, 3), (1, 2, 3, 4)])
)
def test_never_raises_never_nan(
    segments: list[tuple[int, dict[str, float], bool]], rules: tuple[int, ...]
) -> None:
    rig = Rig(small_params(wheels=AXLE, weco={"rules": rules}))
    lo = hi = SMALL.filter.initial_bar
    for n, values, freeze in segments:
        rig.frozen = {"speed_FL"} if freeze else set()
        for _ in range(n):
            rig.step(**values)
            for w in rig.est.wheels:
                assert math.isfinite(w.estimate)
                assert math.isfinite(w.filter.spread)
                assert isinstance(w.state, WheelState)
    f = SMALL.filter
    for e in rig.events:
        assert e.reason is None or e.reason in REJECT_REASONS
        if e.accepted:
            assert e.pressure_bar is not None
            assert f.plausible_min_bar <= e.pressure_bar <= f.plausible_max_bar
            lo, hi = min(lo, e.pressure_bar), max(hi, e.pressure_bar)
            assert lo - 1e-12 <= e.estimate_bar <= hi + 1e-12  # type: ignore[operator]


_brake = st.fixed_dictionaries(
    {
        "pre": st.integers(0, 30),
        "v0": st.floats(5.0, 110.0),
        "decel": st.floats(-0.2, 0.3),
        "slow_from": st.integers(0, 39),
        "after": st.integers(0, 40),
        "gate": st.dictionaries(
            st.integers(0, 39),
            st.dictionaries(st.sampled_from(VEHICLE_INPUTS), _values, max_size=2),
            max_size=3,
        ),
    }
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(brakes=st.lists(_brake, min_size=1, max_size=6))
def test_estimate_stays_between_initial_and_observations(brakes: list[dict]) -> None:
    rig = Rig(small_params(filter={"plausible_min_bar": 0.0, "plausible_max_bar": 10.0}))
    for b in brakes:
        rig.brake(**b)
    obs = [e.pressure_bar for e in rig.events if e.accepted]
    w = rig.wheel
    assert w.filter.count == len(obs)
    values = [SMALL.filter.initial_bar, *obs]
    assert min(values) - 1e-12 <= w.estimate <= max(values) + 1e-12  # type: ignore[type-var]
    for e in rig.events:
        assert e.t_start <= e.t <= e.t_end


def test_an_input_is_fresh_up_to_and_including_its_max_age() -> None:
    est = Estimator(dataclasses.replace(EstimatorParams(), stale_after_s=0.125), ["abs_active"])
    s, i = est.store, est.store.index["abs_active"]
    assert est._input_problem(i, 0.0) == "missing_inputs"  # never received
    s.values[i], s.times[i] = 0.0, 1.0
    assert est._input_problem(i, 1.125) is None  # exactly max_age old: still fresh
    assert est._input_problem(i, 1.25) == "stale_inputs"
    s.values[i], s.times[i] = math.nan, 1.25
    assert est._input_problem(i, 1.25) == "missing_inputs"
