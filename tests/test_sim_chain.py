"""The realistic chain of the simulator: each effect does what its doc says."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.io.frames import parse_line
from apest.sim import pressuresensor as ps
from apest.sim import wheelsensor as wsen
from apest.sim.braketorque import TorqueLag, asymptote_intercept, knee_force
from apest.sim.bus import BusTiming, schedule
from apest.sim.drift import Drift
from apest.sim.holdout import holdout_scenario, widen_spec
from apest.sim.loadchange import Load, after_change, wheel_loads_t
from apest.sim.logfile import log_lines
from apest.sim.loop import DT, T0, simulate
from apest.sim.scenarios import WHEELS, load_scenario
from apest.sim.truth import build_truth

PITCH = 2.0 * math.pi * 0.5 / 90  # 90 teeth on a 0.5 m wheel
PERFECT = wsen.ToneWheel(90, (0.0,) * 90, 0.3)


def _sense(v: np.ndarray, ring: wsen.ToneWheel = PERFECT, **kw: float) -> np.ndarray:
    edges = wsen.edge_times(v, DT, PITCH, ring)
    return wsen.cycle_speeds(edges, v.size, DT, PITCH, kw.get("min_speed", 0.0))


# -- wheel-speed sensor --------------------------------------------------------------


def test_a_perfect_ring_at_constant_speed_reads_the_speed() -> None:
    v = np.full(500, 15.0)
    out = _sense(v)
    assert np.allclose(out[5:], 15.0, rtol=1e-9)
    edges = wsen.edge_times(v, DT, PITCH, PERFECT)
    assert abs(edges.size - 15.0 * 4.99 / PITCH) <= 1.0  # one edge per pitch rolled


def test_tooth_errors_make_noise_that_averages_out_over_the_ring() -> None:
    rng = np.random.default_rng(3)
    ring = wsen.draw_tone_wheel(90, 0.01, 0.0, rng)
    e = np.asarray(ring.errors)
    assert abs(e.mean()) < 1e-12 and 0.007 < e.std() < 0.013
    v = np.full(3000, 15.0)
    out = _sense(v, ring)[5:]
    rel = out / 15.0 - 1.0
    per_cycle = 15.0 * DT / PITCH  # 4.3 edges per cycle
    expected = 0.01 * math.sqrt(2.0) / per_cycle  # two edges' errors over the cycle's span
    assert 0.6 * expected < rel.std() < 1.5 * expected
    # but the distance is exact: the mean speed over whole revolutions is the true one
    assert abs(rel.mean()) < 1e-4


def test_runout_ripples_the_speed_once_per_revolution() -> None:
    eps = 0.002
    ring = wsen.draw_tone_wheel(90, 0.0, eps, np.random.default_rng(1))
    v = np.full(4000, 15.0)
    rel = _sense(v, ring)[10:] / 15.0 - 1.0
    t = np.arange(rel.size) * DT
    f = 15.0 / (2.0 * math.pi * 0.5)  # wheel revolutions per second
    c, s = np.cos(2 * math.pi * f * t), np.sin(2 * math.pi * f * t)
    amplitude = 2.0 * math.hypot(float(rel @ c), float(rel @ s)) / rel.size
    assert abs(amplitude - eps) < 0.15 * eps


def test_the_low_pass_filter_delays_a_step_by_order_times_tau() -> None:
    n = 400
    v = np.full((4, n), 10.0)
    v[:, 200:] = 12.0  # a step: the measurement's own delay plus the filter's
    rings = [PERFECT] * 4
    raw = wsen.sense(v, DT, 0.5, rings, 0.0, 1, 0.0)
    for order, tau in ((1, 0.02), (2, 0.015), (3, 0.01)):
        out = wsen.sense(v, DT, 0.5, rings, tau, order, 0.0)

        # the step's centroid delay: the area between the step and the response
        def centroid(y: np.ndarray) -> float:
            return float(np.sum(1.0 - (y[0, 150:] - 10.0) / 2.0) * DT - 0.5)

        delay = centroid(out) - centroid(raw)
        alpha = 1.0 - math.exp(-DT / tau)
        assert math.isclose(delay, order * DT * (1.0 - alpha) / alpha, rel_tol=1e-6)
        assert abs(delay - order * tau) < order * DT  # ~ order x tau: tens of ms


def test_crawling_speed_comes_in_steps_and_ends_at_zero() -> None:
    t = np.arange(600) * DT
    v = np.maximum(0.0, 2.0 - 0.5 * t)  # 7.2 km/h to a stop in 4 s
    out = _sense(v, min_speed=2.0 / 3.6)
    moving = (v > 0.6) & (t > 0.2)
    changes = np.count_nonzero(np.diff(out[moving]) != 0.0)
    assert changes < 0.7 * np.count_nonzero(moving)  # cycles without an edge hold the value
    assert np.all(out[v < 0.8 * 2.0 / 3.6][60:] == 0.0)  # below the minimum speed: 0
    assert np.all(out[moving] <= v[moving] * 1.25 + 0.05)  # and never runs far ahead


@settings(max_examples=60, deadline=None)
@given(
    speeds=st.lists(st.floats(0.0, 40.0), min_size=2, max_size=80),
    teeth=st.integers(8, 120),
    tooth_error=st.floats(0.0, 0.05),
    runout=st.floats(0.0, 0.01),
    seed=st.integers(0, 1000),
)
def test_the_sensor_never_fails_on_any_speed_trace(
    speeds: list[float], teeth: int, tooth_error: float, runout: float, seed: int
) -> None:
    v = np.repeat(np.array(speeds), 5)  # steps, stops and starts
    ring = wsen.draw_tone_wheel(teeth, tooth_error, runout, np.random.default_rng(seed))
    pitch = 2 * math.pi * 0.5 / teeth
    edges = wsen.edge_times(v, DT, pitch, ring)
    assert np.all(np.diff(edges) >= 0.0) and (edges.size == 0 or edges[-1] <= v.size * DT)
    out = wsen.cycle_speeds(edges, v.size, DT, pitch, 0.5)
    assert out.shape == v.shape and np.all(np.isfinite(out)) and np.all(out >= 0.0)


# -- pressure sensor -----------------------------------------------------------------


def test_pressure_delay_lag_gain_offset() -> None:
    t = np.arange(300) * DT
    ramp = np.stack([np.clip(2.0 * (t - 0.5), 0.0, 3.0)])
    rng = np.random.default_rng(0)
    late = ps.read(ramp, [ps.PressureSensor(delay_s=0.015)], DT, rng)
    k = 150  # on the ramp: exactly 1.5 samples late
    assert math.isclose(late[0, k], ramp[0, k] - 2.0 * 0.015, rel_tol=1e-12)
    step = np.stack([np.where(t >= 1.0, 1.0, 0.0)])
    lagged = ps.read(step, [ps.PressureSensor(lag_s=0.05)], DT, rng)[0]
    assert abs(lagged[104] - (1.0 - math.exp(-0.05 / 0.05))) < 1e-9  # 63 % after one tau
    s = ps.PressureSensor(gain_error=0.03, offset_bar=0.02)
    steady = ps.read(np.full((1, 10), 2.0), [s], DT, rng)[0]
    assert np.allclose(steady, 1.03 * 2.0 + 0.02) and math.isclose(s.static(2.0), steady[0])
    low = ps.read(np.array([[0.0, 0.01, 0.04]]), [ps.PressureSensor(offset_bar=-0.02)], DT, rng)
    assert low.tolist() == [[0.0, 0.0, 0.02]]  # never negative
    clamp = ps.PressureSensor(offset_bar=0.015, zero_below_bar=0.03)
    assert ps.read(np.array([[0.0, 0.02]]), [clamp], DT, rng).tolist() == [[0.0, 0.035]]


def test_pressure_quantizers() -> None:
    x = np.array([0.0, 0.0249, 0.0251, 0.4372, 0.449999])
    assert ps.quantize_raw(x, 0.05, "floor").tolist() == [0, 0, 0, 400, 400]
    assert ps.quantize_raw(x, 0.05, "round").tolist() == [0, 0, 50, 450, 450]
    with pytest.raises(ValueError, match="quantizer"):
        ps.quantize_raw(x, 0.05, "ceil")


def test_truth_is_in_the_sensor_scale() -> None:
    run = simulate(load_scenario("chain_pressure_sensor"), seed=2, duration_s=60.0)
    truth = build_truth(run)
    assert run.chain.pressure is not None
    for i, w in enumerate(WHEELS):
        tw, sensor = truth["wheels"][w], run.chain.pressure[i]
        pa = run.truck.application_bar[i]
        assert tw["chamber_application_pressure_bar"] == round(pa, 4)
        assert tw["application_pressure_bar"] == round(
            (1 + sensor.gain_error) * pa + sensor.offset_bar, 4
        )
        assert -0.03 <= sensor.gain_error <= 0.03 and -0.02 <= sensor.offset_bar <= 0.02
    # the sent pressure is the sensor's, floor-truncated to 0.05 bar
    sent = run.raw["EBS_BrakePressures"]["BrakePressureFL"]
    assert np.all(sent % 50 == 0) and sent.max() > 500


# -- brake torque ----------------------------------------------------------------------


@given(
    pa=st.floats(0.2, 0.8),
    width=st.floats(0.005, 0.2),
    gain=st.floats(1000.0, 10000.0),
    shape=st.sampled_from(["quadratic", "softplus"]),
)
def test_the_application_pressure_is_the_asymptote_intercept(
    pa: float, width: float, gain: float, shape: str
) -> None:
    above = [pa + 3.0 * width + 0.1 * k for k in range(10)]
    forces = [knee_force(p, pa, gain, width, shape) for p in above]
    assert abs(asymptote_intercept(above, forces) - pa) < 1e-6
    # smooth, rising, and below the knee (nearly) nothing
    ps_ = [pa - width + 0.002 * width * k for k in range(1000)]
    f = [knee_force(p, pa, gain, width, shape) for p in ps_]
    assert all(a <= b + 1e-9 for a, b in itertools.pairwise(f))
    assert knee_force(pa - width, pa, gain, width, shape) < 1e-3 * gain * width
    assert 0.0 < knee_force(pa, pa, gain, width, shape) <= 0.126 * gain * width
    assert knee_force(pa - 0.51 * width, pa, gain, width, "quadratic") == 0.0


def test_torque_lag_reaches_63_percent_after_tau() -> None:
    lag = TorqueLag(tau_s=0.04, dt=DT)
    values = [lag.update(1000.0) for _ in range(40)]
    assert abs(values[3] - 1000.0 * (1 - math.exp(-0.04 / 0.04))) < 1e-9
    assert values[-1] > 999.9 and TorqueLag(0.0, DT).update(5.0) == 5.0


def test_simulated_onset_is_where_the_chamber_crosses_the_intercept() -> None:
    run = simulate(load_scenario("chain_brake_torque"), seed=1, duration_s=200.0)
    truth = build_truth(run)
    assert run.chain.torque is not None
    assert all(0.04 <= x <= 0.10 for x in run.chain.torque.width_bar)
    assert all(0.02 <= x <= 0.06 for x in run.chain.torque.lag_s)
    for i, w in enumerate(WHEELS):
        assert truth["wheels"][w]["application_pressure_bar"] == round(
            run.truck.application_bar[i], 4
        )
    e = truth["events"][0]
    k = round((e["onset_t"]["FL"] - T0) / DT)
    pa = run.truck.application_bar[0]
    assert run.pressure[0, k] >= pa > run.pressure[0, k - 1]


# -- driver's application rates --------------------------------------------------------


def test_application_rates_from_1_to_10_bar_per_s_log_uniform() -> None:
    events = build_truth(simulate(load_scenario("chain_rates"), seed=1))["events"]
    rates = [e["ramp_bar_per_s"] for e in events]
    assert len(rates) >= 30 and all(1.0 <= r <= 10.0 for r in rates)
    slow = sum(1 for r in rates if r < math.sqrt(10.0))  # the log-uniform median
    assert 0.3 < slow / len(rates) < 0.7
    assert min(rates) < 1.6 and max(rates) > 6.0


# -- bus ---------------------------------------------------------------------------------


def test_bus_jitter_has_the_spread_of_a_uniform_one_millisecond() -> None:
    n, j = 20000, 0.001
    bus = BusTiming(jitter_s=j, first_offset_s=0.0005, frame_spacing_s=0.00055)
    s = schedule(bus, n, 4, T0, DT, np.random.default_rng(7))
    slot = T0 + np.arange(n)[None, :] * DT + 0.0005 + np.arange(4)[:, None] * 0.00055
    jitter = s.stamps - slot
    assert np.abs(jitter).max() <= j + 1e-9
    assert abs(float(jitter.std()) - j / math.sqrt(3.0)) < 0.02 * j  # uniform +-1 ms
    assert abs(float(jitter.mean())) < 0.02 * j


def test_bus_shuffles_each_cycle_loses_and_copies_frames() -> None:
    n = 20000
    bus = BusTiming(
        jitter_s=0.0,
        frame_spacing_s=0.00055,
        shuffle=True,
        loss_fraction=0.004,
        duplicate_fraction=0.002,
    )
    s = schedule(bus, n, 4, T0, DT, np.random.default_rng(7))
    orders = {tuple(np.argsort(s.stamps[:, k])) for k in range(2000)}
    assert len(orders) == 24  # every order of the four messages occurs
    slots = np.rint((s.stamps - T0 - np.arange(n) * DT - 0.0002) / 0.00055)
    assert all(sorted(slots[:, k]) == [0, 1, 2, 3] for k in range(0, n, 97))
    total = 4 * n  # loss and copies at their fractions (binomial, 4 sigma)
    assert abs(s.lost / total - 0.004) < 4 * math.sqrt(0.004 / total)
    assert abs(s.duplicated / total - 0.002) < 4 * math.sqrt(0.002 / total)
    assert s.stamp.size == total - s.lost + s.duplicated
    assert np.all(np.diff(s.stamp) >= 0.0)  # the log is in time order


def test_bus_without_jitter_or_shuffle_keeps_the_cycle_and_drifts_its_clock() -> None:
    s = schedule(BusTiming(jitter_s=0.0, drift_ppm=50.0), 1000, 4, T0, DT, np.random.default_rng(0))
    assert s.message.tolist()[:8] == [0, 1, 2, 3, 0, 1, 2, 3] and s.lost == s.duplicated == 0
    period = (s.stamps[1, -1] - s.stamps[1, 0]) / 999  # stamps near 1.7e9 s: 0.2 us steps
    assert abs(period - DT * (1 + 50e-6)) < 1e-9


def test_simulated_bus_log_has_lost_and_doubled_lines() -> None:
    run = simulate(load_scenario("chain_bus"), seed=3, duration_s=120.0)
    assert run.schedule is not None
    lines = list(log_lines(run))
    assert len(lines) == 4 * run.n_ticks - run.schedule.lost + run.schedule.duplicated
    assert run.schedule.lost > 0 and run.schedule.duplicated > 0
    frames = [parse_line(x) for x in lines]
    stamps = [f.t for f in frames]
    assert stamps == sorted(stamps)
    seen: dict[tuple[int, int], bytes] = {}
    copies = 0
    for f, (j, k) in zip(
        frames, zip(run.schedule.message, run.schedule.tick, strict=True), strict=True
    ):
        key = (int(j), int(k))
        if key in seen:
            copies += 1
            assert seen[key] == f.data  # a copy is the same frame
        seen[key] = f.data
    assert copies == run.schedule.duplicated
    truth = build_truth(run)
    assert truth["chain"]["bus"]["frames_lost"] == run.schedule.lost


# -- drifting brake --------------------------------------------------------------------


def test_drift_moves_one_wheel_at_its_rate() -> None:
    d = Drift(wheel=1, rate_bar_per_h=-0.1)
    assert d.at((0.4, 0.5, 0.3, 0.4), 3600.0) == (0.4, 0.4, 0.3, 0.4)
    run = simulate(load_scenario("drifting_brake"), seed=2, duration_s=900.0)
    truth = build_truth(run)
    drift = truth["chain"]["drift"]
    w = drift["wheel"]
    assert 0.08 <= drift["rate_bar_per_h"] <= 0.12
    track = truth["wheels"][w]["application_pressure_track"]
    slope = (track[-1][1] - track[0][1]) / (track[-1][0] - track[0][0]) * 3600.0
    assert abs(slope - drift["rate_bar_per_h"]) < 1e-3
    assert truth["wheels"][w]["application_pressure_bar"] == round(track[-1][1], 4)
    for other in set(WHEELS) - {w}:
        tw = truth["wheels"][other]
        assert "application_pressure_track" not in tw
        assert tw["application_pressure_bar"] == tw["application_pressure_start_bar"]
    for e in truth["events"]:  # each event carries the truth of its time
        expected = track[0][1] + drift["rate_bar_per_h"] * (e["t_start"] - track[0][0]) / 3600
        assert abs(e["application_pressure_bar"][w] - expected) < 2e-4


# -- load change -----------------------------------------------------------------------


def test_load_change_arithmetic() -> None:
    before = Load(20000.0, 0.4, (0.001, -0.001, 0.0, 0.002))
    after = after_change(before, -8000.0, 0.04, (-0.0015,) * 4)
    w0, w1 = wheel_loads_t(20000.0, 0.4), wheel_loads_t(12000.0, 0.44)
    assert after.mass_kg == 12000.0 and math.isclose(after.front_share, 0.44)
    for i in range(4):
        expected = (1 + before.radius_error[i]) * (1 - 0.0015 * (w1[i] - w0[i])) - 1
        assert math.isclose(after.radius_error[i], expected)
        assert after.radius_error[i] > before.radius_error[i]  # unloaded: larger radius


def test_a_stop_with_a_load_change() -> None:
    run = simulate(load_scenario("load_change"), seed=3)
    truth = build_truth(run)
    lc = truth["load_change"]
    delta = lc["mass_after_kg"] - lc["mass_before_kg"]
    assert 7000.0 - 0.1 <= abs(delta) <= 10000.0 + 0.1 and lc["mass_after_kg"] >= 12000.0
    assert abs(lc["front_share_after"] - lc["front_share_before"]) <= 0.05 + 1e-9
    k = run.load_tick
    stops = [e for e in truth["events"] if e["kind"] == "stop"]
    assert len(stops) == 1 and stops[0]["t_end"] < lc["t"]
    standing = run.speed == 0.0
    assert standing[k - 2000 : k + 2000].all()  # parked for the stand, the load in the middle
    assert set(stops[0]["onset_t"]) == set(WHEELS)
    # brake events go on after the stop, and the brakes are the same
    assert sum(1 for e in truth["events"] if e["t_start"] > lc["t"]) >= 5
    after = [run.raw["EBS_WheelSpeeds"][f"WheelSpeed{w}"] for w in WHEELS]
    assert all(a[k] == 0 for a in after)


# -- holdout, determinism --------------------------------------------------------------


def test_holdout_trucks_are_new_and_drawn_from_wider_ranges() -> None:
    assert widen_spec((0.3, 0.6)) == (0.24, 0.66) and widen_spec(0.05) == 0.05
    sc = load_scenario("realistic_chain")
    wide = holdout_scenario(sc)
    assert wide.brakes.application_pressure_bar == (0.24, 0.66)
    assert wide.wheel_sensor.teeth == (76.0, 104.0) and wide.bus.shuffle
    a = build_truth(simulate(sc, seed=1, duration_s=20.0))
    b = build_truth(simulate(sc, seed=1, duration_s=20.0, holdout=True))
    c = build_truth(simulate(sc, seed=1, duration_s=20.0, holdout=True))
    assert b == c and b["holdout"] and "holdout" not in a
    assert (
        a["wheels"]["FL"]["application_pressure_bar"]
        != b["wheels"]["FL"]["application_pressure_bar"]
    )


def test_realistic_chain_turns_everything_on_and_is_deterministic(tmp_path: Path) -> None:
    from apest.sim.output import write_outputs

    outs = []
    for name, seed in (("a", 4), ("b", 4), ("c", 5)):
        log, tr = tmp_path / f"{name}.log", tmp_path / f"{name}.json"
        write_outputs("realistic_chain", seed, log, tr, 30.0)
        outs.append((log.read_bytes(), tr.read_bytes()))
    assert outs[0] == outs[1] and outs[0][0] != outs[2][0]
    run = simulate(load_scenario("realistic_chain"), seed=4, duration_s=30.0)
    ch = run.chain
    assert ch.wheel_sensor and ch.pressure and ch.torque and ch.bus and ch.load
    assert ch.drift.active and load_scenario("realistic_chain").driver.ramp_scale == "log"
    assert 600.0 <= load_scenario("realistic_chain").duration_s <= 1800.0


@settings(max_examples=15, deadline=None)
@given(
    teeth=st.integers(8, 200),
    tooth_error=st.floats(0.0, 0.05),
    filter_s=st.floats(0.0, 0.05),
    order=st.integers(1, 4),
    lag=st.floats(0.0, 0.1),
    delay=st.floats(0.0, 0.1),
    gain=st.floats(-0.1, 0.1),
    offset=st.floats(-0.1, 0.1),
    quantizer=st.sampled_from(["floor", "round"]),
    width=st.floats(0.0, 0.3),
    shape=st.sampled_from(["quadratic", "softplus"]),
    torque_lag=st.floats(0.0, 0.2),
    jitter=st.floats(0.0, 0.004),
    shuffle=st.booleans(),
    loss=st.floats(0.0, 0.5),
    copies=st.floats(0.0, 0.5),
    ppm=st.floats(-500.0, 500.0),
    wheel=st.sampled_from(["none", "random", "FL", "RR"]),
    rate=st.floats(-1.0, 1.0),
    stop_at=st.floats(0.0, 15.0),
    seed=st.integers(0, 2**32 - 1),
)
def test_any_chain_simulates_and_every_line_parses(
    teeth: int,
    tooth_error: float,
    filter_s: float,
    order: int,
    lag: float,
    delay: float,
    gain: float,
    offset: float,
    quantizer: str,
    width: float,
    shape: str,
    torque_lag: float,
    jitter: float,
    shuffle: bool,
    loss: float,
    copies: float,
    ppm: float,
    wheel: str,
    rate: float,
    stop_at: float,
    seed: int,
) -> None:
    from apest.sim.scenarios import parse_scenario

    sc = parse_scenario(
        {
            "scenario": {"duration_s": 25.0},
            "brakes": {"knee_width_bar": width, "knee_shape": shape, "torque_lag_s": torque_lag},
            "wheel_sensor": {
                "teeth": teeth,
                "tooth_error": tooth_error,
                "filter_s": filter_s,
                "filter_order": order,
            },
            "pressure_sensor": {
                "lag_s": lag,
                "delay_s": delay,
                "gain_error": gain,
                "offset_bar": offset,
                "quantizer": quantizer,
            },
            "bus": {
                "jitter_s": jitter,
                "shuffle": shuffle,
                "loss_fraction": loss,
                "duplicate_fraction": copies,
                "clock_drift_ppm": ppm,
            },
            "drift": {"wheel": wheel, "rate_bar_per_h": rate},
            "load_change": {"at_s": stop_at, "stand_s": 2.0},
            "driver": {"cruise_s": 0.5, "speed_kmh": 35.0},
        }
    )
    run = simulate(sc, seed)
    truth = build_truth(run)
    assert truth["duration_s"] == 25.0
    lines = list(log_lines(run))
    stamps = [parse_line(x).t for x in lines]
    assert stamps == sorted(stamps)
    assert all(len(parse_line(x).data) == 8 for x in lines[:: max(1, len(lines) // 50)])
