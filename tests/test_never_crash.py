"""Never crash, by construction: generated drives through the estimator and both replays.

Hypothesis builds drives from segments of coasting and braking:
events of one sample to longer than the fit's history (``onset.buffer_s``), every
wheel braked or one, pressure that never returns to zero, speeds at zero, crawling
or beyond the DBC's range, and on top of them the disturbances of a real bus: NaN
and out-of-range values, infinite ones in the core, repeated, stale, backwards and
jittered sample times, frames reordered, duplicated and lost, gaps. Each drive goes

* through :class:`~apest.core.estimator.Estimator`, tick by tick and in blocks of
  ticks (``tick_many``, the fast replay's core), and
* as a written candump log through the streaming replay and the fast replay,

and must give: no exception (nor one the estimator caught: no event rejected as
``fit_error``), finite numbers in every event, every estimate inside
the range its filter can reach (the configured initial value and plausible
observations, which the filter only averages), and the same result both ways.
The examples are derandomized and no database is kept, so a run is repeatable.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

import cantools
import numpy as np
import numpy.typing as npt
import pytest
import synthlog
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from apest.config import PROFILES, load_config, parse_config
from apest.core.estimator import Estimator
from apest.core.event import REJECT_REASONS, EventResult
from apest.core.inputs import InputName
from apest.core.params import EstimatorParams
from apest.replay.bulk import fast_replay_log
from apest.replay.streaming import replay_log

FloatArray = npt.NDArray[np.float64]
WHEELS = ("FL", "FR", "RL", "RR")
APP = np.array([0.40, 0.45, 0.35, 0.50])  # the drives' application pressures, bar
SETTINGS = settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@dataclass(frozen=True)
class Segment:
    """A stretch of the drive: ``n`` samples at ``speed`` km/h, braked if ``peak`` > 0
    (the wheels ``braked``: all, one or two) with a ramp of ``ramp`` bar/s, released
    at its end unless ``hold``."""

    n: int
    speed: float
    peak: float
    ramp: float
    braked: tuple[int, ...]
    hold: bool


@st.composite
def segments(draw: st.DrawFn) -> Segment:
    braking = draw(st.booleans())
    return Segment(
        n=draw(st.sampled_from([1, 2, 7, 40, 160, 400, 900, 3300])),
        speed=draw(st.sampled_from([0.0, 0.4, 1.5, 25.0, 60.0, 90.0, 240.0])),
        peak=draw(st.sampled_from([0.05, 0.3, 0.9, 1.6, 8.0])) if braking else 0.0,
        ramp=draw(st.sampled_from([0.3, 1.0, 3.0, 50.0])),
        braked=draw(st.sampled_from([(0, 1, 2, 3), (0,), (3,), (1, 2), (0, 2)])),
        hold=draw(st.booleans()),
    )


@dataclass(frozen=True)
class Drive:
    """Per sample (100 Hz): the wheels' speeds (km/h) and pressures (bar)."""

    speeds: FloatArray  # samples x 4
    pressures: FloatArray  # samples x 4
    step: float  # the pressure's truncation step (bar)
    seed: int


@st.composite
def drives(draw: st.DrawFn, max_samples: int = 6000) -> Drive:
    """Free rolling first (so that a reference can form), mostly one ordinary event
    (so that the filters learn), then the segments; each wheel's speed is the body's
    less its slip, with the brakes' pull on the body."""
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    parts = [Segment(draw(st.sampled_from([350, 0])), 60.0, 0.0, 1.0, (0,), False)]
    if draw(st.sampled_from([True, True, False])):
        braked = draw(st.sampled_from([(0, 1, 2, 3), (2,)]))
        # of varied length and ramp, so that the fits see windows of every length
        length, ramp = draw(st.integers(220, 380)), draw(st.sampled_from([0.8, 1.0, 1.6]))
        parts += [
            Segment(length, 60.0, 1.4, ramp, braked, False),
            Segment(500, 60.0, 0, 1, (0,), False),
        ]
    parts += draw(st.lists(segments(), min_size=1, max_size=5))
    speeds, pressures = [], []
    v = parts[0].speed
    p_hold = np.zeros(4)
    total = 0
    for seg in parts:
        n = min(seg.n, max_samples - total)
        if n <= 0:
            continue
        total += n
        k = np.arange(n)
        p = np.tile(p_hold, (n, 1))
        if seg.peak > 0.0:
            level = np.minimum(seg.ramp * 0.01 * (k + 1), seg.peak)
            p[:, list(seg.braked)] = np.maximum(p[:, list(seg.braked)], level[:, None])
            if not seg.hold:
                p[-min(n, 20) :] = 0.0  # released: the event ends
        p_hold = p[-1].copy() if seg.hold else np.zeros(4)
        hinge = np.clip(p - APP, 0.0, None)
        start = seg.speed if abs(v - seg.speed) > 20.0 else v  # a jump, or rolling on
        decel = 0.01 * 3.6 * (0.1 + 0.6 * hinge.sum(axis=1))  # km/h per sample
        body = np.maximum(start - np.cumsum(decel), 0.0)
        v = float(body[-1])
        speeds.append(body[:, None] - 0.5 * hinge + 0.02 * rng.standard_normal((n, 4)))
        pressures.append(p)
    step = draw(st.sampled_from([0.001, 0.05, 0.1]))
    pr = np.floor(np.concatenate(pressures) / step + 1e-9) * step
    return Drive(np.maximum(np.concatenate(speeds), 0.0), pr, step, seed)


# -- the core ---------------------------------------------------------------------------


def _rows(est: Estimator, drive: Drive, disturb: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The tick times and the store's values and times per tick, disturbed: NaN, infinite
    and out-of-range values, sample times repeated (no new sample), stale, backwards
    and jumping ahead."""
    rng = np.random.default_rng(drive.seed + 1)
    idx = est.store.index
    n = len(drive.speeds)
    t = 1000.0 + 0.01 * np.arange(n) + rng.uniform(-0.002, 0.002, n)
    values = np.zeros((n, len(idx)))
    values[:, idx["clutch_open"]] = 1.0
    values[:, idx["wheel_torque"]] = -200.0 + 50.0 * np.sin(0.1 * t)
    values[:, idx["road_slope"]] = 0.5
    times = np.repeat((t - 0.003)[:, None], len(idx), axis=1)
    for j, w in enumerate(WHEELS):
        values[:, idx[str(InputName("speed", w))]] = drive.speeds[:, j]
        values[:, idx[str(InputName("pressure", w))]] = drive.pressures[:, j]
    cols = [idx[f"{kind}_{w}"] for kind in ("speed", "pressure") for w in WHEELS]
    cols += [idx["wheel_torque"], idx["road_slope"]]
    for _ in range(disturb):
        a = int(rng.integers(0, n))
        b = min(n, a + int(rng.choice([1, 3, 30, 200])))
        col = int(rng.choice(cols))
        kind = int(rng.integers(0, 7))
        if kind == 0:
            values[a:b, col] = np.nan
        elif kind == 1:
            values[a:b, col] = float(rng.choice([np.inf, -np.inf, -3.0, 1e6, 64.255]))
        elif kind == 2:
            times[a:b, col] = times[a, col]  # the input stops arriving: stale
        elif kind == 3:
            times[a:b, col] -= float(rng.choice([0.02, 0.5, 5.0]))  # backwards
        elif kind == 4:
            times[a:b, col] += float(rng.choice([0.02, 0.5]))  # ahead of the tick
        elif kind == 5:  # repeated samples: no new one now and then
            for i in range(max(a, 1), b, 2):
                values[i, col], times[i, col] = values[i - 1, col], times[i - 1, col]
        else:
            values[a:b, idx["abs_active"]] = 1.0
    return t, values, times


def _check_events(events: list[EventResult], params: EstimatorParams) -> None:
    f = params.filter
    for e in events:
        # the estimator's guard turns an exception in the event fit into a rejected event
        # (reason fit_error) so that the daemon goes on; here it is a crash all the same
        assert e.reason != "fit_error", e.detail
        assert math.isfinite(e.t) and math.isfinite(e.t_start) and math.isfinite(e.t_end), e
        if e.accepted:
            assert e.pressure_bar is not None and e.estimate_bar is not None
            assert f.plausible_min_bar <= e.pressure_bar <= f.plausible_max_bar, e
            assert math.isfinite(e.estimate_bar), e
        else:
            assert e.reason in REJECT_REASONS, e
            assert e.pressure_bar is None or math.isfinite(e.pressure_bar), e


def _check_estimates(est: Estimator) -> None:
    """Every filter stays where its observations and start can take it."""
    f = est.params.filter
    lo, hi = min(f.initial_bar, f.plausible_min_bar), max(f.initial_bar, f.plausible_max_bar)
    for w in est.wheels:
        assert lo <= w.filter.estimate <= hi, (w.name, w.filter.estimate)
        assert math.isfinite(w.filter.spread) and w.filter.spread >= 0.0


def _state(est: Estimator) -> list[object]:
    return [est.ticks, est.state_dict(), [(w.snapshot(), w.stale) for w in est.wheels]]


@SETTINGS
@given(
    drive=drives(),
    profile=st.sampled_from(["default", "default", "thesis"]),
    disturb=st.sampled_from([0, 3, 12]),
    cuts=st.lists(st.integers(1, 5999), max_size=5),
)
def test_the_estimator_never_crashes_and_both_ways_agree(
    drive: Drive, profile: str, disturb: int, cuts: list[int]
) -> None:
    params = PROFILES[profile]
    one, bulk = Estimator(params), Estimator(params)
    t, values, times = _rows(one, drive, disturb)
    n = len(t)
    expected: list[EventResult] = []
    for i in range(n):
        one.store.values[:] = values[i].tolist()
        one.store.times[:] = times[i].tolist()
        expected.extend(one.tick(float(t[i])))
    got: list[EventResult] = []
    bounds = sorted({c for c in cuts if c < n})
    for a, b in zip([0, *bounds], [*bounds, n], strict=True):
        for _, evs in bulk.tick_many(t[a:b], values[a:b], times[a:b]):
            got.extend(evs)
    assert got == expected
    assert _state(bulk) == _state(one)
    _check_events(expected, params)
    _check_estimates(one)


# -- the whole replay, from a written log -----------------------------------------------


def _frames(drive: Drive) -> list[tuple[float, int, bytes]]:
    """The drive as the brake ECU sends it: raw speeds and pressures (0xFFFF where NaN,
    the DBC's maxima where out of range), the driver's and vehicle messages."""
    db = cantools.database.load_file(str(synthlog.DBC))
    driver = db.get_message_by_name("EBS_Driver").encode(
        {
            "BrakePedalPosition": 0, "AcceleratorPedalPosition": 0, "BrakeSwitch": 0,
            "AbsActive": 0, "RetarderActive": 0, "ExhaustBrakeActive": 0, "ClutchOpen": 1,
        }
    )  # fmt: skip
    vehicle = db.get_message_by_name("EBS_Vehicle").encode(
        {"RoadSlope": 0.5, "WheelTorque": -200, "TorqueLoss": 10}
    )
    speed_raw = np.clip(np.nan_to_num(drive.speeds * 256.0, nan=65535.0), 0, 0xFAFF)
    press_raw = np.clip(np.nan_to_num(drive.pressures * 1000.0, nan=65535.0), 0, 0xFAFF)
    out = []
    for i in range(len(drive.speeds)):
        t = synthlog.T0 + 0.01 * i
        out.append((t, 0x18FF100B, np.round(speed_raw[i]).astype("<u2").tobytes()))
        out.append((t + 0.0002, 0x18FF110B, np.round(press_raw[i]).astype("<u2").tobytes()))
        out.append((t + 0.0004, 0x18FF120B, bytes(driver)))
        out.append((t + 0.0006, 0x18FF130B, bytes(vehicle)))
    return out


def _disturbed(frames: list[tuple[float, int, bytes]], seed: int, disturb: int) -> list[str]:
    """Log lines with jittered, reordered, duplicated and lost frames, a run of no-value
    codes, a backwards jump of the clock and a gap."""
    rng = np.random.default_rng(seed)
    lines = [(t + rng.uniform(-0.002, 0.002), i, d) for t, i, d in frames]
    n = len(lines)
    for _ in range(disturb):
        if n == 0:
            break
        a = int(rng.integers(0, n))
        b = min(n, a + int(rng.choice([4, 40, 400])))
        kind = int(rng.integers(0, 6))
        if kind == 0 and b > a + 1:  # reordered
            lines[a], lines[a + 1] = lines[a + 1], lines[a]
        elif kind == 1:  # duplicated
            lines[a:a] = lines[a:b]
        elif kind == 2:  # lost
            del lines[a:b:2]
        elif kind == 3:  # the clock jumps back
            back = float(rng.choice([0.05, 2.0]))
            lines[a:b] = [(t - back, i, d) for t, i, d in lines[a:b]]
        elif kind == 4:  # no value: the sensor's error code
            lines[a:b] = [
                (t, i, b"\xff\xff" + d[2:] if i < 0x18FF120B else d) for t, i, d in lines[a:b]
            ]
        else:  # a gap
            del lines[a:b]
        n = len(lines)
    return [f"({t:.6f}) can0 {i:08X}#{d.hex().upper()}" for t, i, d in lines]


@settings(SETTINGS, max_examples=40)
@given(drive=drives(max_samples=3500), disturb=st.sampled_from([0, 4, 15]))
def test_both_replays_never_crash_and_agree(
    drive: Drive, disturb: int, tmp_path_factory: pytest.TempPathFactory
) -> None:
    path = tmp_path_factory.mktemp("never_crash") / "drive.log"
    path.write_text("\n".join(_disturbed(_frames(drive), drive.seed, disturb)) + "\n")
    for cfg in (load_config(), parse_config('[estimator]\nprofile = "thesis"\n')):
        streaming = replay_log(path, cfg)
        fast = fast_replay_log(path, cfg)
        assert json.dumps(streaming.report) == json.dumps(fast.report)
        assert streaming.events == fast.events
        _check_events(streaming.events, cfg.estimator)
        _check_report(streaming.report, cfg.estimator)


def _check_report(report: dict[str, Any], params: EstimatorParams) -> None:
    f = params.filter
    lo, hi = min(f.initial_bar, f.plausible_min_bar), max(f.initial_bar, f.plausible_max_bar)
    for wheel in report["wheels"].values():
        if wheel["estimate_bar"] is not None:
            assert lo <= wheel["estimate_bar"] <= hi
        assert lo <= wheel["published_bar"] <= hi
        assert math.isfinite(wheel["spread_bar"])
        for o in wheel["observations"]:
            assert f.plausible_min_bar <= o["pressure_bar"] <= f.plausible_max_bar
        for e in wheel["rejected_events"]:
            assert e["reason"] in REJECT_REASONS and e["reason"] != "fit_error", e


def test_the_drives_make_what_the_properties_need() -> None:
    """The generator does give accepted observations, fits of windows of many lengths
    and rejections of many kinds (the properties above would hold vacuously otherwise)."""
    seen: set[str] = set()
    accepted = 0
    lengths: set[float] = set()  # of the accepted (fitted) events: the fit's windows vary

    @settings(max_examples=25, deadline=None, derandomize=True, database=None)
    @given(drive=drives(), disturb=st.sampled_from([0, 3, 12]))
    def collect(drive: Drive, disturb: int) -> None:
        nonlocal accepted
        est = Estimator(PROFILES["default"])
        t, values, times = _rows(est, drive, disturb)
        for _, evs in est.tick_many(t, values, times):
            accepted += sum(e.accepted for e in evs)
            lengths.update(round(e.t_end - e.t_start, 2) for e in evs if e.accepted)
            seen.update(e.reason for e in evs if e.reason)

    collect()
    assert accepted > 0
    assert len(lengths) >= 3, lengths
    assert len(seen) >= 4, seen
