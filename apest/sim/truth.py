"""The ground truth of a run, as the JSON that ``apest simulate --truth`` writes.

Times are the log's own timestamps: an event's ``t_start`` is the BrakePressures
frame of the first tick with a brake demand, ``t_end`` that of the tick at which
every braked chamber is empty again, and ``onset_t[wheel]`` that of the first tick
whose true (untruncated) chamber pressure is at or above the wheel's application
pressure. ``must_reject`` events happened with the retarder on, ABS active or in a
curve whose left/right speed ratio exceeds 2 %; ``reject_reason`` names the first of
abs, retarder, turning that applies.

With the realistic chain more keys are added, and only then (the older scenarios'
truth is byte for byte what it was):

- the application pressure is the intercept of the brake force's linear asymptote
  (:mod:`apest.sim.braketorque`): with a smooth knee, force begins below it;
- with pressure sensors, ``application_pressure_bar`` is in the sensor's own scale,
  ``(1 + g) p_a + o`` (:mod:`apest.sim.pressuresensor`), the chamber's own value is
  ``chamber_application_pressure_bar``;
- with a drifting brake, ``application_pressure_bar`` is the value at the end of the
  run, ``application_pressure_start_bar`` the one at its start, the drifting wheel has
  an ``application_pressure_track`` of ``[t, bar]`` pairs (every minute and at the
  end) and every event the true ``application_pressure_bar`` of each wheel at its start;
- ``chain`` lists the chain's drawn parameters, ``load_change`` the stop's load.

The older one-sided knee (``[brakes] knee_bar``, road_realistic: force from p_a, its
linear part from p_a + knee) is defined the same way: its application pressure is
p_a + knee / 2, and ``onset_t`` is where force begins.

See docs/simulator.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from apest.sim.loop import DT, Run
from apest.sim.pressuresensor import PressureSensor
from apest.sim.scenarios import WHEELS

PRESSURE_FRAME = 1  # index of EBS_BrakePressures in INPUT_MESSAGES
#: a curve whose left/right wheel-speed ratio differs from 1 by more than this counts as
#: turning (tyre radius spread alone gives up to 1 %, so gentler curves are indistinguishable)
TURNING_RATIO = 0.02
#: curves listed in ``episodes``: tighter than 2 km radius
LISTED_CURVATURE = 1.0 / 2000.0
#: how long before an event's start a curve or the retarder still spoils it (s)
LOOKBACK_S = 3.0
#: the drifting wheel's track: one point per this many seconds, and the run's end
TRACK_STEP_S = 60.0


def _stamp(run: Run, tick: int) -> float:
    return round(float(run.stamps[PRESSURE_FRAME, tick]), 6)


def _intervals(mask: np.ndarray[Any, np.dtype[np.bool_]]) -> list[tuple[int, int]]:
    """(first, last) tick of each run of True values."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def build_truth(run: Run) -> dict[str, Any]:
    """The truth dictionary (JSON-ready, rounded to fixed digits)."""
    truck = run.truck
    pa = truck.application_bar
    track = truck.track_m
    events: list[dict[str, Any]] = []
    touches: list[dict[str, Any]] = []
    back = round(LOOKBACK_S / DT)
    for ep in run.episodes:
        a, b = ep.start_tick, ep.end_tick
        if ep.kind == "touch":
            touches.append(
                {
                    "t_start": _stamp(run, a),
                    "t_end": _stamp(run, b),
                    "peak_demand_bar": round(ep.peak_demand_bar, 4),
                    "peak_pressure_bar": round(float(run.pressure[:, a : b + 1].max()), 4),
                }
            )
            continue
        lo = max(0, a - back)
        reason = None
        if run.abs_active[a : b + 1].any():
            reason = "abs"
        elif run.retarder[lo : b + 1].any():
            reason = "retarder"
        elif (np.abs(run.curvature[lo : b + 1]) * track > TURNING_RATIO).any():
            reason = "turning"
        onset: dict[str, float] = {}
        for i in ep.wheels:
            level = pa[i] if run.application is None else run.application[i, a : b + 1]
            above = np.flatnonzero(run.pressure[i, a : b + 1] >= level)
            if above.size:
                onset[WHEELS[i]] = _stamp(run, a + int(above[0]))
        events.append(
            {
                "t_start": _stamp(run, a),
                "t_end": _stamp(run, b),
                "wheels": [WHEELS[i] for i in ep.wheels],
                "must_reject": reason is not None,
                "reject_reason": reason,
                "onset_t": onset,
                "kind": ep.kind,
                "mode": ep.mode,
                "peak_demand_bar": round(ep.peak_demand_bar, 4),
                "ramp_bar_per_s": round(ep.ramp_bar_per_s, 4),
                "clutch_open": ep.clutch_open,
                "speed_kmh": round(float(run.speed[a]) * 3.6, 2),
            }
        )
        if run.application is not None:
            events[-1]["application_pressure_bar"] = {
                w: round(_sensed(run, i, float(run.application[i, a])), 4)
                for i, w in enumerate(WHEELS)
            }
    episodes = [
        {"kind": "retarder", "t_start": _stamp(run, s), "t_end": _stamp(run, e)}
        for s, e in _intervals(run.retarder)
    ]
    episodes += [
        {"kind": "abs", "t_start": _stamp(run, s), "t_end": _stamp(run, e)}
        for s, e in _intervals(run.abs_active)
    ]
    episodes += [
        {"kind": "curve", "t_start": _stamp(run, s), "t_end": _stamp(run, e)}
        for s, e in _intervals(np.abs(run.curvature) > LISTED_CURVATURE)
    ]
    episodes.sort(key=lambda d: (d["t_start"], d["kind"]))
    body = truck.body
    truth: dict[str, Any] = {
        "scenario": run.scenario.name,
        "seed": run.seed,
        "duration_s": round(run.duration_s, 3),
        "pressure_step_bar": run.scenario.pressure_step_bar,
        "wheels": {
            w: {
                # a one-sided knee (``knee_bar``: force from p_a, linear from p_a + knee)
                # has its asymptote's intercept at p_a + knee / 2 (``onset_t``: p_a)
                "application_pressure_bar": round(pa[i] + 0.5 * truck.knee_bar[i], 4),
                "brake_gain_n_per_bar": round(truck.brake_gain[i], 1),
                "tyre_radius_error": round(truck.radius_error[i], 6),
                "knee_bar": round(truck.knee_bar[i], 4),
            }
            for i, w in enumerate(WHEELS)
        },
        "vehicle": {
            "mass_kg": round(body.mass_kg, 1),
            "cda_m2": round(body.cda_m2, 4),
            "air_density": round(body.air_density, 4),
            "rolling_coeff": round(body.rolling_coeff, 6),
            "wheel_radius_m": round(truck.wheel_radius_m, 4),
            "track_m": round(truck.track_m, 4),
        },
        "events": events,
        "touches": touches,
        "episodes": episodes,
    }
    _add_chain(run, truth)
    return truth


def _sensor(run: Run, i: int) -> PressureSensor:
    return PressureSensor() if run.chain.pressure is None else run.chain.pressure[i]


def _sensed(run: Run, i: int, chamber_bar: float) -> float:
    """A chamber pressure in wheel ``i``'s sensor scale (the static reading)."""
    return _sensor(run, i).static(chamber_bar)


def _add_chain(run: Run, truth: dict[str, Any]) -> None:
    """The realistic chain's keys, each only where its effect is on."""
    chain, truck = run.chain, run.truck
    wheels = truth["wheels"]
    info: dict[str, Any] = {}
    if run.holdout:
        truth["holdout"] = True
    end_pa: tuple[float, ...] = truck.application_bar
    if run.application is not None:  # a drifting brake: its value at the end of the run
        end_pa = tuple(float(x) for x in run.application[:, -1])
    if chain.pressure is not None or run.application is not None:
        for i, w in enumerate(WHEELS):
            wheels[w]["application_pressure_bar"] = round(_sensed(run, i, end_pa[i]), 4)
    if chain.pressure is not None:
        info["pressure_quantizer"] = chain.quantizer
        for i, w in enumerate(WHEELS):
            s = chain.pressure[i]
            wheels[w]["chamber_application_pressure_bar"] = round(end_pa[i], 4)
            wheels[w]["pressure_sensor"] = {
                "lag_s": round(s.lag_s, 4),
                "delay_s": round(s.delay_s, 4),
                "gain_error": round(s.gain_error, 5),
                "offset_bar": round(s.offset_bar, 4),
                "noise_bar": round(s.noise_bar, 4),
                "zero_below_bar": round(s.zero_below_bar, 4),
            }
    if chain.torque is not None:
        info["knee_shape"] = chain.torque.shape
        for i, w in enumerate(WHEELS):
            wheels[w]["knee_width_bar"] = round(chain.torque.width_bar[i], 4)
            wheels[w]["torque_lag_s"] = round(chain.torque.lag_s[i], 4)
    if run.application is not None:
        drift = chain.drift
        name = WHEELS[drift.wheel]
        info["drift"] = {"wheel": name, "rate_bar_per_h": round(drift.rate_bar_per_h, 5)}
        for i, w in enumerate(WHEELS):
            start = float(run.application[i, 0])
            wheels[w]["application_pressure_start_bar"] = round(_sensed(run, i, start), 4)
        step = round(TRACK_STEP_S / DT)
        ticks = [*range(0, run.n_ticks, step), run.n_ticks - 1]
        wheels[name]["application_pressure_track"] = [
            [
                _stamp(run, k),
                round(_sensed(run, drift.wheel, float(run.application[drift.wheel, k])), 5),
            ]
            for k in sorted(set(ticks))
        ]
    if chain.wheel_sensor is not None:
        ws = chain.wheel_sensor
        info["wheel_sensor"] = {
            "teeth": ws.rings[0].teeth,
            "filter_s": round(ws.filter_s, 4),
            "filter_order": ws.filter_order,
            "min_speed_kmh": round(ws.min_speed_mps * 3.6, 3),
        }
        for i, w in enumerate(WHEELS):
            errors = np.asarray(ws.rings[i].errors)
            wheels[w]["tooth_error_rms"] = round(float(np.sqrt(np.mean(errors**2))), 5)
    if chain.bus is not None and run.schedule is not None:
        bus = chain.bus
        info["bus"] = {
            "jitter_s": bus.jitter_s,
            "frame_spacing_s": bus.frame_spacing_s,
            "shuffle": bus.shuffle,
            "loss_fraction": round(bus.loss_fraction, 6),
            "duplicate_fraction": round(bus.duplicate_fraction, 6),
            "clock_drift_ppm": round(bus.drift_ppm, 3),
            "frames_lost": run.schedule.lost,
            "frames_duplicated": run.schedule.duplicated,
        }
    if run.load_after is not None:
        after, k = run.load_after, run.load_tick
        truth["load_change"] = {
            "t": _stamp(run, k),
            "mass_before_kg": round(truck.body.mass_kg, 1),
            "mass_after_kg": round(after.mass_kg, 1),
            "front_share_before": round(truck.front_share, 4),
            "front_share_after": round(after.front_share, 4),
            "radius_error_after": {
                w: round(after.radius_error[i], 6) for i, w in enumerate(WHEELS)
            },
        }
    if info:
        truth["chain"] = info
