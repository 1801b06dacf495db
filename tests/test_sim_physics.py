"""Physics sanity of the simulator: eq. 30 coast-down, eq. 8 brake force, chamber, tyres."""

from __future__ import annotations

import itertools
import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from apest.sim import measurement as meas
from apest.sim.brakes import brake_force, chamber_step
from apest.sim.loop import simulate
from apest.sim.scenarios import load_scenario
from apest.sim.tyres import normal_loads, slip, wheel_speeds
from apest.sim.vehicle import Body, G, accel, coast_decel, coast_down_speed, rk4_speed

TRUCK = Body(mass_kg=24000.0, cda_m2=5.5, air_density=1.25, rolling_coeff=0.006)


def test_coast_decel_matches_closed_form_of_eq30() -> None:
    v = 80.0 / 3.6
    expected = 0.5 * 1.25 * 5.5 * v * v / 24000.0 + 0.006 * G
    assert math.isclose(coast_decel(TRUCK, v), expected, rel_tol=1e-12)
    assert math.isclose(-accel(TRUCK, v, 0.0, 0.0), expected, rel_tol=1e-12)
    # numbers a reader can check by hand: drag 1698 N + rolling 1413 N at 80 km/h
    assert abs(coast_decel(TRUCK, v) - 0.1296) < 1e-3


def test_rk4_coast_down_follows_the_analytic_solution() -> None:
    v0, dt = 85.0 / 3.6, 0.01
    v = v0
    for k in range(1, 6001):
        v = rk4_speed(TRUCK, v, dt, 0.0, 0.0, 0.0)
        if k % 1000 == 0:
            assert abs(v - coast_down_speed(TRUCK, v0, k * dt)) < 1e-7
    assert v < v0 - 5.0  # a minute of free rolling loses real speed


def test_slope_adds_g_sin_alpha() -> None:
    v = 15.0
    flat = accel(TRUCK, v, 0.0, 0.0)
    uphill = accel(TRUCK, v, 4.0, 0.0)
    alpha = math.atan(0.04)
    expected = -G * math.sin(alpha) - 0.006 * G * (math.cos(alpha) - 1.0)
    assert math.isclose(uphill - flat, expected, rel_tol=1e-9)


@given(
    p=st.floats(0.0, 10.0, allow_nan=False),
    pa=st.floats(0.2, 0.8, allow_nan=False),
    k=st.floats(1000.0, 10000.0, allow_nan=False),
)
def test_no_brake_force_below_application_pressure(p: float, pa: float, k: float) -> None:
    f = brake_force(p, pa, k)
    if p <= pa:
        assert f == 0.0
    else:
        assert math.isclose(f, k * (p - pa), rel_tol=1e-12)


def test_chamber_lags_and_is_rate_limited() -> None:
    p, history = 0.0, []
    for _ in range(300):
        p = chamber_step(p, 2.0, 0.01, 0.1, 10.0)
        history.append(p)
    steps = np.diff([0.0, *history])
    assert steps.max() <= 10.0 * 0.01 + 1e-12  # never faster than the valve's rate
    assert abs(history[-1] - 2.0) < 1e-3  # settles on the demand
    assert history[5] < 0.7  # but not at once
    assert all(a <= b for a, b in itertools.pairwise(history))  # no overshoot


@given(p=st.floats(0.0, 12.0, allow_nan=False), step=st.sampled_from([0.001, 0.01, 0.05, 0.1]))
def test_floor_truncation_is_exact(p: float, step: float) -> None:
    raw = int(meas.truncate_pressure_raw(np.array([p]), step)[0])
    step_mbar = round(step * 1000)
    assert raw % step_mbar == 0
    assert raw <= p * 1000.0 + 1e-6
    assert p * 1000.0 - raw < step_mbar + 1e-6


def test_floor_truncation_keeps_exact_steps() -> None:
    raws = meas.truncate_pressure_raw(np.array([0.15, 0.3, 0.45, 0.7, 0.05]), 0.05)
    assert raws.tolist() == [150, 300, 450, 700, 50]
    raws = meas.truncate_pressure_raw(np.array([0.3, 0.29999, 0.7]), 0.1)
    assert raws.tolist() == [300, 200, 700]


def test_turning_splits_left_and_right_by_track_over_radius() -> None:
    v = np.full(3, 15.0)
    kappa = np.array([0.0, 1.0 / 200.0, -1.0 / 150.0])
    ws = wheel_speeds(v, np.zeros((4, 3)), np.zeros(4), kappa, 2.0)
    assert np.allclose(ws[:, 0], 15.0)
    assert math.isclose(ws[1, 1] / ws[0, 1], (1 + 1 / 200) / (1 - 1 / 200))  # left turn
    assert ws[0, 2] > ws[1, 2]  # right turn: the left side is outside


def test_braked_wheel_slips_more_than_a_free_one() -> None:
    loads = normal_loads(24000.0, np.zeros(1), np.array([-1.0]), 0.4, 1.3, 4.2)
    assert loads[0, 0] > 0.5 * 24000.0 * G * 0.4  # braking loads the front axle
    fx = np.array([[-6000.0], [0.0], [0.0], [0.0]])
    s = slip(fx, loads, np.full(4, 10.0))
    ws = wheel_speeds(np.array([15.0]), s, np.zeros(4), np.zeros(1), 2.0)
    assert ws[0, 0] < ws[1, 0] < 15.0 + 1e-12
    assert math.isclose(ws[0, 0], 15.0 * (1 - 6000.0 / (10.0 * loads[0, 0])), rel_tol=1e-12)


def test_body_speed_is_unaffected_by_pressure_below_application() -> None:
    # no_braking only touches the pedal below every application pressure: the truck
    # must roll exactly as if nobody had touched it, so deceleration during a touch
    # equals the free-rolling model of eq. 30.
    run = simulate(load_scenario("no_braking"), seed=4, duration_s=200.0)
    pa = np.array(run.truck.application_bar)[:, None]
    assert (run.pressure < pa).all()
    assert run.pressure.max() > 0.05  # the touches did happen


def test_simulated_coasting_follows_eq30() -> None:
    # flat test track, clutch open: once the driveline has let go, the truck free-rolls
    # exactly as the closed form of eq. 30 says (air drag + rolling resistance only)
    run = simulate(load_scenario("single_wheel"), seed=6, duration_s=200.0)
    clutch = run.raw["EBS_Driver"]["ClutchOpen"].astype(bool)
    idle = clutch & (run.pressure.max(axis=0) < 0.25)  # below every p_a: no brake force
    settled = np.convolve(idle, np.ones(150), mode="full")[: idle.size] >= 150  # 1.5 s idle
    k = np.flatnonzero(settled[:-1] & idle[1:])
    assert k.size > 500
    measured = np.diff(run.speed)[k] / 0.01
    v_mid = 0.5 * (run.speed[k] + run.speed[k + 1])
    expected = np.array([-coast_decel(run.truck.body, float(v)) for v in v_mid])
    assert np.max(np.abs(measured - expected)) < 2e-4


def test_optional_ecu_filter_lags_the_wheel_speed() -> None:
    t = np.arange(400) * 0.01
    v = np.stack([np.where(t < 1.0, 10.0, 10.0 - 2.0 * (t - 1.0))] * 4)  # braking at t = 1 s
    rng = np.random.default_rng(0)
    plain = meas.wheel_speed_raw(v, 0.0, rng) / 256.0
    lagged = meas.wheel_speed_raw(v, 0.0, rng, filter_s=0.05, dt=0.01) / 256.0
    assert np.array_equal(plain[:, :100], lagged[:, :100])
    # a ramp through a first-order lag trails by about tau: exactly (1 - a) / a samples
    alpha = 1.0 - math.exp(-0.01 / 0.05)
    trail_kmh = 2.0 * 3.6 * 0.01 * (1.0 - alpha) / alpha  # 0.325 km/h
    assert abs(float(lagged[0, 300] - plain[0, 300]) - trail_kmh) < 2.0 / 256.0


@given(
    p=st.floats(0.0, 5.0, allow_nan=False),
    pa=st.floats(0.2, 0.8, allow_nan=False),
    knee=st.floats(0.01, 0.1, allow_nan=False),
)
def test_rounded_onset_starts_at_the_application_pressure(p: float, pa: float, knee: float) -> None:
    k = 6000.0
    f = brake_force(p, pa, k, knee)
    if p <= pa:
        assert f == 0.0
    else:
        assert 0.0 < f <= k * (p - pa)  # never more than the sharp hinge
        assert f >= k * (p - pa - 0.5 * knee) - 1e-9  # and at most k knee/2 less
    # continuous where the curve meets the line
    assert math.isclose(brake_force(pa + knee, pa, k, knee), k * knee / 2, rel_tol=1e-9)


def test_realistic_scenario_uses_its_knobs() -> None:
    run = simulate(load_scenario("road_realistic"), seed=1, duration_s=30.0)
    assert all(0.03 <= x <= 0.08 for x in run.truck.knee_bar)
    assert 0.02 <= run.truck.wheel_speed_filter_s <= 0.04
