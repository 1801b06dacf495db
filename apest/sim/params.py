"""One truck, drawn from a scenario by the run's seed.

:func:`draw_truck` draws today's parameters in a fixed order from one stream;
:func:`draw_chain` draws the realistic chain's (sensors, knee, bus, drift, load
change), each effect from its own stream, and only for the effects a scenario turns
on, so the older scenarios keep their draws and every effect can be used alone.

>>> import numpy as np
>>> from apest.sim.scenarios import load_scenario
>>> t = draw_truck(load_scenario("single_wheel"), np.random.default_rng(1))
>>> 18000.0 <= t.body.mass_kg <= 32000.0, len(t.application_bar)
(True, 4)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from apest.sim.bus import BusTiming
from apest.sim.drift import NO_DRIFT, Drift
from apest.sim.loadchange import LoadPlan
from apest.sim.pressuresensor import PressureSensor
from apest.sim.road import Hills, draw_hills
from apest.sim.scenarios import WHEELS, BusSpec, PressureSensorSpec, Scenario, Spec, draw
from apest.sim.vehicle import Body
from apest.sim.wheelsensor import ToneWheel, draw_tone_wheel

Quad = tuple[float, float, float, float]


@dataclass(frozen=True)
class Truck:
    """Every physical constant of one simulated run."""

    body: Body
    wheel_radius_m: float
    track_m: float
    wheelbase_m: float
    cg_height_m: float
    front_share: float
    max_drive_n: float
    max_power_w: float
    engine_brake_n: float
    engine_brake_n_per_mps: float
    retarder_n: float
    application_bar: Quad
    brake_gain: Quad
    chamber_tau_s: Quad
    chamber_rate: Quad
    slip_stiffness: Quad
    radius_error: Quad
    hills: Hills
    slope_bias_pct: float
    slope_gain_error: float
    slope_noise_pct: float
    wheel_speed_noise_kmh: float
    wheel_speed_filter_s: float
    knee_bar: Quad
    wheel_torque_noise_nm: float


def _quad(rng: np.random.Generator, spec: Spec) -> Quad:
    a, b, c, d = (draw(rng, spec) for _ in range(4))
    return (a, b, c, d)


def draw_truck(sc: Scenario, rng: np.random.Generator) -> Truck:
    """Draw all parameters in a fixed order, so one seed is one truck."""
    v = sc.vehicle
    mass = draw(rng, v.mass_kg)
    body = Body(mass, draw(rng, v.cda_m2), draw(rng, v.air_density), draw(rng, v.rolling_coeff))
    pa_spec = sc.brakes.application_pressure_bar
    if isinstance(pa_spec, dict):
        pa: Quad = (pa_spec["FL"], pa_spec["FR"], pa_spec["RL"], pa_spec["RR"])
        _quad(rng, 0.0)  # keep the stream aligned with the drawn case
    else:
        pa = _quad(rng, pa_spec)
    spread = draw(rng, v.tyre_radius_spread)
    radius_error = _quad(rng, (-spread, spread))
    hill_amp = draw(rng, sc.road.hill_amplitude_pct)
    wavelength = sc.road.hill_wavelength_m
    lam = wavelength if isinstance(wavelength, tuple) else (wavelength, wavelength)
    return Truck(
        body=body,
        wheel_radius_m=draw(rng, v.wheel_radius_m),
        track_m=draw(rng, v.track_m),
        wheelbase_m=draw(rng, v.wheelbase_m),
        cg_height_m=draw(rng, v.cg_height_m),
        front_share=draw(rng, v.front_load_share),
        max_drive_n=mass * draw(rng, v.max_drive_accel),
        max_power_w=draw(rng, v.max_power_w),
        engine_brake_n=draw(rng, v.engine_brake_n),
        engine_brake_n_per_mps=draw(rng, v.engine_brake_n_per_mps),
        retarder_n=draw(rng, v.retarder_n),
        application_bar=pa,
        brake_gain=_quad(rng, v.brake_gain_n_per_bar),
        chamber_tau_s=_quad(rng, sc.brakes.chamber_tau_s),
        chamber_rate=_quad(rng, sc.brakes.chamber_rate_bar_per_s),
        slip_stiffness=_quad(rng, v.slip_stiffness),
        radius_error=radius_error,
        hills=draw_hills(rng, hill_amp, lam),
        slope_bias_pct=draw(rng, sc.road.slope_bias_pct),
        slope_gain_error=draw(rng, sc.road.slope_gain_error),
        slope_noise_pct=draw(rng, sc.road.slope_noise_pct),
        wheel_speed_noise_kmh=draw(rng, sc.measurement.wheel_speed_noise_kmh),
        wheel_speed_filter_s=draw(rng, sc.measurement.wheel_speed_filter_s),
        knee_bar=_quad(rng, sc.brakes.knee_bar),  # last: older scenarios keep their draws
        wheel_torque_noise_nm=draw(rng, sc.measurement.wheel_torque_noise_nm),
    )


@dataclass(frozen=True)
class WheelSensorChain:
    """The ECU's wheel-speed chain of one truck (apest.sim.wheelsensor)."""

    rings: tuple[ToneWheel, ...]
    filter_s: float
    filter_order: int
    min_speed_mps: float


@dataclass(frozen=True)
class TorqueModel:
    """Each wheel's smooth knee and torque lag (apest.sim.braketorque)."""

    width_bar: Quad
    shape: str
    lag_s: Quad


@dataclass(frozen=True)
class Chain:
    """The realistic chain of one truck; ``None`` (or no drift) where the scenario has none."""

    wheel_sensor: WheelSensorChain | None = None
    pressure: tuple[PressureSensor, ...] | None = None
    quantizer: str = "floor"
    torque: TorqueModel | None = None
    bus: BusTiming | None = None
    drift: Drift = NO_DRIFT
    load: LoadPlan | None = None


#: a truck with none of the chain (every older scenario)
NO_CHAIN = Chain()

#: the order of the chain's random streams after the four of :func:`apest.sim.loop.simulate`
CHAIN_STREAMS = ("wheel_sensor", "pressure_sensor", "torque", "bus", "drift", "load_change")


def draw_chain(sc: Scenario, truck: Truck, streams: dict[str, np.random.Generator]) -> Chain:
    """The chain's parameters, each effect from its own stream (named as in CHAIN_STREAMS).

    A load change's sign is drawn, but a truck that would end up lighter than
    ``min_mass_kg`` is loaded instead.
    """
    ws, ps, br = sc.wheel_sensor, sc.pressure_sensor, sc.brakes
    wheel_sensor = None
    if ws.teeth != 0.0:
        rng = streams["wheel_sensor"]
        teeth = round(draw(rng, ws.teeth))
        errs = _quad(rng, ws.tooth_error)
        runout = _quad(rng, ws.runout)
        rings = tuple(draw_tone_wheel(teeth, errs[i], runout[i], rng) for i in range(4))
        wheel_sensor = WheelSensorChain(
            rings,
            draw(rng, ws.filter_s),
            round(ws.filter_order),
            draw(rng, ws.min_speed_kmh) / 3.6,
        )
    pressure = None
    if ps != PressureSensorSpec():
        rng = streams["pressure_sensor"]
        pressure = tuple(
            PressureSensor(
                lag_s=draw(rng, ps.lag_s),
                delay_s=draw(rng, ps.delay_s),
                gain_error=draw(rng, ps.gain_error),
                offset_bar=draw(rng, ps.offset_bar),
                noise_bar=draw(rng, ps.noise_bar),
                zero_below_bar=draw(rng, ps.zero_below_bar),
            )
            for _ in WHEELS
        )
    torque = None
    if br.knee_width_bar != 0.0 or br.torque_lag_s != 0.0:
        rng = streams["torque"]
        width = _quad(rng, br.knee_width_bar)
        torque = TorqueModel(width, br.knee_shape, _quad(rng, br.torque_lag_s))
    bus = None
    if sc.bus != BusSpec():
        rng, b = streams["bus"], sc.bus
        bus = BusTiming(
            jitter_s=b.jitter_s,
            first_offset_s=b.first_offset_s,
            frame_spacing_s=b.frame_spacing_s,
            shuffle=b.shuffle,
            loss_fraction=draw(rng, b.loss_fraction),
            duplicate_fraction=draw(rng, b.duplicate_fraction),
            duplicate_delay_s=b.duplicate_delay_s,
            drift_ppm=draw(rng, b.clock_drift_ppm),
        )
    drift = NO_DRIFT
    if sc.drift.wheel != "none":
        rng = streams["drift"]
        wheel = int(rng.integers(4)) if sc.drift.wheel == "random" else WHEELS.index(sc.drift.wheel)
        drift = Drift(wheel, draw(rng, sc.drift.rate_bar_per_h))
    load = None
    lc = sc.load_change
    if lc.at_s != 0.0:
        rng = streams["load_change"]
        at_s, stand_s = draw(rng, lc.at_s), draw(rng, lc.stand_s)
        size = draw(rng, lc.mass_change_kg)
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if truck.body.mass_kg - size < lc.min_mass_kg:
            sign = 1.0
        load = LoadPlan(
            at_s=at_s,
            stand_s=stand_s,
            delta_kg=sign * size,
            share_change=draw(rng, lc.front_share_change),
            radius_per_tonne=_quad(rng, lc.radius_per_tonne),
            stop_depth_bar=draw(rng, lc.stop_depth_bar),
        )
    return Chain(wheel_sensor, pressure, sc.pressure_sensor.quantizer, torque, bus, drift, load)
