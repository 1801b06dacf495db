"""One wheel's event logic on hand-built sample streams (h = 2, see conftest.SMALL).

Timeline of the standard event (conftest.Rig.brake): raw pressure 0.01 bar per sample
from raw sample e0; speed falling from e0 + 10. With h = 2 the sample produced at raw
tick k is the aligned sample k - 2, so the event starts at raw tick e0 + 2 (aligned
sample e0), the first deviating acceleration is that of sample e0 + 8 (it spans raw
samples e0 + 6 .. e0 + 10), and the pressure paired with it is p[e0 + 8] = 0.09 bar.
"""

from __future__ import annotations

import math

import pytest
from conftest import DEV_OFFSET, DEV_PRESSURE, EVENT_LEN, SMALL, Rig, small_params

from apest.core.event import REJECT_REASONS, WheelState
from apest.core.wheel import END_HOLD, WheelEstimator

H = SMALL.derivative.h


def test_event_starts_when_the_aligned_pressure_exceeds_the_threshold(rig: Rig) -> None:
    rig.run(20, v=50.0, p=0.0)
    e0 = rig.k
    rig.step(p=0.01)  # raw e0
    rig.step(p=0.02)
    assert not rig.wheel.in_event  # aligned sample e0 - 1 still at 0
    rig.step(p=0.03)  # raw tick e0 + 2 produces aligned sample e0
    assert rig.wheel.in_event
    assert rig.wheel.last_p == pytest.approx(0.01)
    assert rig.wheel.last_t == pytest.approx(rig.t(e0))


def test_threshold_is_strictly_above() -> None:
    rig = Rig(small_params(event={"pressure_threshold_bar": 0.1}))
    rig.run(20, v=50.0, p=0.1)
    assert not rig.wheel.in_event
    rig.run(H + 1, p=0.1001)
    assert rig.wheel.in_event


def test_observation_is_the_aligned_pressure_at_the_weco_point(rig: Rig) -> None:
    e0, out = rig.brake()
    assert len(out) == 1
    ev = out[0]
    assert ev.accepted and ev.reason is None
    assert ev.wheel == "FL"
    assert ev.rule == 1
    assert ev.pressure_bar == pytest.approx(DEV_PRESSURE)
    assert ev.t == pytest.approx(rig.t(e0 + DEV_OFFSET))
    assert ev.t_start == pytest.approx(rig.t(e0))
    assert ev.estimate_bar == pytest.approx(0.4 + 0.5 * (DEV_PRESSURE - 0.4))
    assert rig.wheel.estimate == ev.estimate_bar
    assert rig.wheel.last_observed == pytest.approx(DEV_PRESSURE)


def test_end_hold_ends_the_event(rig: Rig) -> None:
    e0, _ = rig.brake(after=0)
    # the last pressure sample is raw e0 + 39; raw e0 + 40 on are zero; the event ends
    # at the END_HOLD-th aligned zero sample, aligned e0 + 40 + END_HOLD - 1
    end_aligned = e0 + EVENT_LEN + END_HOLD - 1
    ticks_to_end = end_aligned + H - rig.k  # raw tick producing it
    assert rig.run(ticks_to_end, p=0.0) == []
    assert rig.wheel.in_event
    (ev,) = rig.step(p=0.0)
    assert not rig.wheel.in_event
    assert ev.t_end == pytest.approx(rig.t(end_aligned))


def test_pressure_flicker_shorter_than_end_hold_stays_one_event(rig: Rig) -> None:
    rig.brake(after=0)
    rig.run(END_HOLD - 5, p=0.0)
    rig.run(3, p=0.2)  # back above before END_HOLD zero samples
    rig.run(END_HOLD + 2 * H + 5, p=0.0)
    assert len(rig.events) == 1 and rig.events[0].accepted


def test_no_deviation(rig: Rig) -> None:
    rig.run(20, v=50.0, p=0.0)
    rig.run(30, p=0.3)  # braked, but the wheel does not slow
    (ev,) = rig.run(END_HOLD + 2 * H + 5, p=0.0)
    assert not ev.accepted
    assert ev.reason == "no_deviation"
    assert ev.pressure_bar is None and ev.rule is None
    assert ev.t == ev.t_start
    assert rig.wheel.filter.count == 0


def test_short_pre_braking() -> None:
    rig = Rig()
    # 5 raw samples before e0: the reference saw aligned samples 2..4, 3 < min_samples
    _, (ev,) = rig.brake(pre=5)
    assert not ev.accepted
    assert ev.reason == "short_pre_braking"
    assert ev.pressure_bar == pytest.approx(DEV_PRESSURE)  # still reported where found


def test_just_enough_pre_braking() -> None:
    rig = Rig()
    # aligned samples 2 .. e0 - 1 feed the reference: e0 = 7 gives exactly min_samples
    _, (ev,) = rig.brake(pre=7)
    assert ev.accepted


@pytest.mark.parametrize("p_min,p_max", [(0.1, 1.5), (0.0, 0.08)])
def test_implausible_observation(p_min: float, p_max: float) -> None:
    rig = Rig(small_params(filter={"plausible_min_bar": p_min, "plausible_max_bar": p_max}))
    _, (ev,) = rig.brake()
    assert not ev.accepted
    assert ev.reason == "implausible_observation"
    assert ev.pressure_bar == pytest.approx(DEV_PRESSURE)
    assert rig.wheel.filter.count == 0
    assert rig.wheel.last_observed is None


def test_reference_emptied_by_a_gate_and_refilled_after_2h_samples(rig: Rig) -> None:
    rig.run(30, v=50.0, p=0.0)
    w = rig.wheel
    assert w.ref.count == SMALL.reference.window
    rig.step({"accelerator_pedal": 10.0})  # one tick with a soft gate violated
    assert w.ref.count == 0
    for _ in range(2 * H):  # the next 2h samples still span the gated raw sample
        rig.step()
        assert w.ref.count == 0
    for n in range(1, 4):
        rig.step()
        assert w.ref.count == n


def test_reference_dirty_after_an_accepted_event(rig: Rig) -> None:
    rig.brake(after=0)
    w = rig.wheel
    while not rig.events:
        rig.step(p=0.0)
    assert rig.events[0].accepted
    for _ in range(2 * H):
        rig.step(p=0.0)
        assert w.ref.count == 0
    rig.step(p=0.0)
    assert w.ref.count == 1


def test_reference_frozen_while_braking() -> None:
    # the reference is not updated inside an event: mean/std stay those of pre-braking
    rig = Rig()
    rig.run(20, v=50.0, p=0.0)
    w = rig.wheel
    rig.run(H + 1, p=0.3)
    assert w.in_event
    count, mean, std = w.ref.count, w.ref_mean, w.ref_std
    rig.run(20, p=0.3, v=45.0)
    assert (w.ref.count, w.ref_mean, w.ref_std) == (count, mean, std)
    assert std == SMALL.reference.min_std  # noise-free: the floor


def test_states_init_learning_valid() -> None:
    rig = Rig()  # min_valid_observations = 2
    assert rig.wheel.state is WheelState.STALE  # nothing received yet
    rig.step(v=50.0, p=0.0)
    assert rig.wheel.state is WheelState.INIT
    rig.brake()
    assert rig.wheel.state is WheelState.LEARNING
    rig.brake()
    assert rig.wheel.state is WheelState.VALID
    assert rig.wheel.filter.count == 2
    assert [e.accepted for e in rig.events] == [True, True]


def test_fault_after_repeated_implausible_observations_and_recovery() -> None:
    params = small_params(filter={"plausible_min_bar": 0.1})
    rig = Rig(params)
    for n in range(1, 4):
        rig.brake()
        assert rig.events[-1].reason == "implausible_observation"
        expected = WheelState.FAULT if n >= 3 else WheelState.INIT
        assert rig.wheel.state is expected
    # a plausible observation clears the fault counter
    rig.brake(slow_from=20)
    assert rig.events[-1].accepted
    assert rig.events[-1].pressure_bar == pytest.approx(0.19)
    assert rig.wheel.state is WheelState.LEARNING


def test_stale_beats_fault() -> None:
    rig = Rig(small_params(filter={"plausible_min_bar": 0.1, "fault_after": 1}))
    rig.brake()
    assert rig.wheel.state is WheelState.FAULT
    rig.frozen.add("speed_FL")
    rig.run(12)
    assert rig.wheel.state is WheelState.STALE


def test_stale_inputs_end_an_event_and_set_state_stale(rig: Rig) -> None:
    rig.run(20, v=50.0, p=0.0)
    rig.run(H + 5, p=0.2)
    assert rig.wheel.in_event
    rig.frozen.add("pressure_FL")
    # stale once older than stale_after_s = 0.1 s: 10 ticks of age still count as fresh
    assert rig.run(10, p=0.2) == []
    assert rig.wheel.state is not WheelState.STALE
    (ev,) = rig.step()
    assert ev.reason == "stale_inputs"
    assert rig.wheel.state is WheelState.STALE
    assert not rig.wheel.in_event
    # history dropped: back to filling the derivative
    assert rig.wheel.deriv.value is None and rig.wheel.ref.count == 0
    rig.frozen.clear()
    rig.step(p=0.0)
    assert rig.wheel.state is WheelState.INIT


def test_missing_wheel_input_is_stale(rig: Rig) -> None:
    rig.run(20, v=50.0, p=0.0)
    rig.step(speed_FL=math.nan)
    assert rig.wheel.state is WheelState.STALE
    rig.step(speed_FL=50.0)
    assert rig.wheel.state is WheelState.INIT


def test_state_dict_restore() -> None:
    rig = Rig()
    rig.brake()
    rig.brake()
    state = rig.est.state_dict()
    assert set(state) == {"FL"}
    assert state["FL"]["count"] == 2
    assert state["FL"]["last_observed"] == pytest.approx(DEV_PRESSURE)
    fresh = Rig()
    fresh.est.restore(state)
    w = fresh.wheel
    assert (w.estimate, w.filter.count, w.last_observed) == (
        rig.wheel.estimate,
        2,
        rig.wheel.last_observed,
    )
    fresh.step()
    assert w.state is WheelState.VALID
    fresh.est.restore({"XX": {"estimate": 1.0, "count": 1, "var": 0.0}})  # other wheels: ignored
    assert w.filter.count == 2


def test_change_filter_state_round_trip_and_an_older_state() -> None:
    params = small_params(filter={"kind": "change", "initial_spread_bar": 0.15})
    rig = Rig(params)
    rig.brake()
    rig.brake()
    state = rig.est.state_dict()
    saved = state["FL"]
    assert {"average_bar", "track_bar", "changing", "evidence"} <= set(saved)
    fresh = Rig(params)
    fresh.est.restore(state)
    assert fresh.est.state_dict() == state
    # a state file with the variance filter's keys only (an older apest's) restores
    older = {k: v for k, v in saved.items() if k in ("estimate", "count", "var", "implausible")}
    again = Rig(params)
    again.est.restore({"FL": older})
    w = again.wheel
    assert (w.estimate, w.filter.count, w.filter.spread) == (
        saved["estimate"],
        2,
        math.sqrt(saved["var"]),
    )
    bad = dict(saved, changing=3)
    with pytest.raises(ValueError, match="changing"):
        Rig(params).est.restore({"FL": bad})


def test_every_reason_is_a_known_reason() -> None:
    assert len(set(REJECT_REASONS)) == len(REJECT_REASONS)
    for r in (
        "abs_active",
        "retarder_active",
        "exhaust_brake_active",
        "accelerator_pressed",
        "turning",
        "speed_out_of_range",
        "short_pre_braking",
        "stale_inputs",
        "missing_inputs",
        "no_deviation",
        "implausible_observation",
    ):
        assert r in REJECT_REASONS


def test_wheel_estimator_direct_use() -> None:
    w = WheelEstimator("FL", SMALL)
    out: list = []
    for k in range(30):
        w.update(0.01 * k, 50.0, 0.01 * k, 0.0, 0.01 * k, None, None, False, out)
    assert out == [] and w.ref.count == 10 and w.state is WheelState.INIT
    w.go_stale(0.3, out)
    assert w.state is WheelState.STALE and w.ref.count == 0
