"""The 100 Hz simulation loop: driver, brakes, body, then the ECU's signals.

Per 10 ms tick the driver commands, each chamber follows its demand
(:func:`apest.sim.brakes.chamber_step`), the brake forces of eq. 8 (linearised, or
with a smooth knee and a torque lag: :mod:`apest.sim.braketorque`; at a drifting
application pressure: :mod:`apest.sim.drift`) and the driveline, retarder and
resistance forces drive eq. 29-30, integrated with RK4
(:func:`apest.sim.vehicle.rk4_speed`). A stop may change the load
(:mod:`apest.sim.loadchange`). Wheel speeds, normal loads and the bus signals are
computed afterwards for the whole run at once: through the wheel-speed and
pressure sensors (:mod:`apest.sim.wheelsensor`, :mod:`apest.sim.pressuresensor`)
where the scenario has them, and timed on the bus (:mod:`apest.sim.bus`).

>>> from apest.sim.scenarios import load_scenario
>>> run = simulate(load_scenario("all_wheels_flat"), seed=3, duration_s=30.0)
>>> run.n_ticks, sorted(run.raw)[:2]
(3000, ['EBS_BrakePressures', 'EBS_Driver'])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.sim import measurement as meas
from apest.sim import pressuresensor, wheelsensor
from apest.sim.brakes import brake_force, chamber_step
from apest.sim.braketorque import TorqueLag, knee_force
from apest.sim.bus import Schedule, schedule
from apest.sim.driver import Driver, Episode
from apest.sim.frames import INPUT_MESSAGES
from apest.sim.holdout import holdout_scenario, root_rng
from apest.sim.loadchange import Load, after_change
from apest.sim.params import CHAIN_STREAMS, NO_CHAIN, Chain, Truck, draw_chain, draw_truck
from apest.sim.road import slope_signal
from apest.sim.scenarios import Scenario
from apest.sim.tyres import normal_loads, slip, wheel_speeds
from apest.sim.vehicle import Body, G, accel, air_drag, grade_forces, rk4_speed

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

DT = 0.01
T0 = 1_700_000_000.0
#: each input message's fixed offset within the 10 ms period (s), in INPUT_MESSAGES order
OFFSETS_S = (0.0002, 0.0004, 0.0006, 0.0008)
JITTER_S = 0.00008
DRIVELINE_TAU_S = 0.2
RETARDER_TAU_S = 0.4
CURVATURE_RATE = 0.008  # 1/m per s: a 50 m turn is entered in 2.5 s, a 200 m curve in 0.6 s
ABS_HZ = 2.5
START_SPEED_MPS = 40.0 / 3.6


@dataclass(frozen=True)
class Run:
    """Everything one simulation produced; :mod:`apest.sim.truth` and the log use it."""

    scenario: Scenario
    seed: int
    duration_s: float
    truck: Truck
    n_ticks: int
    #: per input message (INPUT_MESSAGES order), each frame's log timestamp
    stamps: FloatArray
    #: true chamber pressure per wheel (bar), shape (4, n)
    pressure: FloatArray
    #: true body speed (m/s)
    speed: FloatArray
    retarder: npt.NDArray[np.bool_]
    abs_active: npt.NDArray[np.bool_]
    curvature: FloatArray
    episodes: tuple[Episode, ...]
    #: raw integer values per message and signal
    raw: dict[str, dict[str, IntArray]]
    #: the realistic chain's parameters (all off for the older scenarios)
    chain: Chain = NO_CHAIN
    #: each wheel's true (chamber) application pressure per tick, shape (4, n); only
    #: when one drifts (else it is ``truck.application_bar`` throughout)
    application: FloatArray | None = None
    #: the tick at which the load changed, and the load after it (None: no change)
    load_tick: int = -1
    load_after: Load | None = None
    #: the bus's frame schedule; None: the fixed order of every tick, nothing lost
    schedule: Schedule | None = None
    holdout: bool = False


def _lag(x: float, target: float, tau: float) -> float:
    return x + (target - x) * (1.0 - math.exp(-DT / tau))


def _static_loads(mass_kg: float, front_share: float) -> tuple[float, float, float, float]:
    return (
        0.5 * mass_kg * G * front_share,
        0.5 * mass_kg * G * front_share,
        0.5 * mass_kg * G * (1.0 - front_share),
        0.5 * mass_kg * G * (1.0 - front_share),
    )


def simulate(
    sc: Scenario,
    seed: int,
    duration_s: float | None = None,
    *,
    holdout: bool = False,
    t0: float = T0,
) -> Run:
    """Run ``sc`` with ``seed`` for ``duration_s`` (default: the scenario's).

    ``holdout`` draws from the seed's holdout stream and widens the scenario's ranges
    (:mod:`apest.sim.holdout`): trucks no ordinary seed gives. ``t0`` is the log's first
    stamp (epoch seconds; :data:`T0` by default): the same truck on another day.
    """
    if holdout:
        sc = holdout_scenario(sc)
    duration = sc.duration_s if duration_s is None else float(duration_s)
    n = max(1, round(duration / DT))
    streams = root_rng(seed, holdout).spawn(4 + len(CHAIN_STREAMS))
    r_truck, r_driver, r_meas, r_abs = streams[:4]
    chain_rngs = dict(zip(CHAIN_STREAMS, streams[4:], strict=True))
    truck = draw_truck(sc, r_truck)
    chain = draw_chain(sc, truck, chain_rngs)
    body = truck.body
    m = body.mass_kg
    pa, gain, knee = truck.application_bar, truck.brake_gain, truck.knee_bar
    static_n = _static_loads(m, truck.front_share)
    pa0, drift, torque, plan = pa, chain.drift, chain.torque, chain.load
    lags = [TorqueLag(torque.lag_s[i], DT) for i in range(4)] if torque is not None else None
    abs_phase = r_abs.uniform(0.0, 2.0 * math.pi, size=4).tolist()
    driver = Driver(
        spec=sc.driver,
        events=sc.events,
        rng=r_driver,
        touch_max_bar=min(pa) - 0.08,
        max_drive_n=truck.max_drive_n,
        curve_radius=sc.road.curve_radius_m,
        turn_radius=sc.road.turn_radius_m,
        turn_speed=sc.road.turn_speed_kmh,
        free_curves_per_min=sc.road.free_curves_per_min,
        mass_kg=m,
        dt=DT,
    )
    if plan is not None:
        driver.stop_at_s, driver.stand_s = plan.at_s, plan.stand_s
        driver.stop_depth_bar = plan.stop_depth_bar
    application = np.empty((4, n)) if drift.active else None
    load_tick, load_after = -1, None

    speed = np.empty(n)
    grade = np.empty(n)
    body_acc = np.empty(n)
    pressure = np.empty((4, n))
    fbrake = np.empty((4, n))
    dip = np.zeros((4, n))
    f_dl = np.empty(n)
    f_ret = np.empty(n)
    kappa = np.empty(n)
    clutch = np.zeros(n, dtype=bool)
    ret_on = np.zeros(n, dtype=bool)
    abs_on = np.zeros(n, dtype=bool)
    acc_pedal = np.empty(n)
    brk_pedal = np.empty(n)

    def static_force(i: int, p_i: float, pa_i: float) -> float:
        if torque is None:
            return brake_force(p_i, pa_i, gain[i], knee[i])
        return knee_force(p_i, pa_i, gain[i], torque.width_bar[i], torque.shape)

    v, x, curv, dl, ret = START_SPEED_MPS, 0.0, 0.0, 0.0, 0.0
    p = [0.0, 0.0, 0.0, 0.0]
    latched = False
    for k in range(n):
        t = k * DT
        if application is not None:
            pa = drift.at(pa0, t)
            application[:, k] = pa
        g = truck.hills.grade_at(x)
        roll, slope_n = grade_forces(body, g)
        cmd = driver.step(k, v, air_drag(body, v) + roll + slope_n, max(p))
        if cmd.load_change and plan is not None and load_after is None:
            before = Load(m, truck.front_share, truck.radius_error)
            load_after = after_change(
                before, plan.delta_kg, plan.share_change, plan.radius_per_tonne
            )
            load_tick, m = k, load_after.mass_kg
            body = Body(m, body.cda_m2, body.air_density, body.rolling_coeff)
            static_n = _static_loads(m, load_after.front_share)
            driver.max_drive_n = truck.max_drive_n / truck.body.mass_kg * m
            driver.mass_kg = m
        demand = list(cmd.demand_bar)
        mu = cmd.low_mu
        if lags is None:
            fb_start = [static_force(i, p[i], pa[i]) for i in range(4)]
        else:
            fb_start = [lag.value for lag in lags]
        # ABS on a slippery patch: the tyre carries at most mu N; once a wheel's brake
        # force reaches that, the modulator cycles its pressure around lock-up.
        if mu > 0.0 and not latched:
            latched = any(fb_start[i] > mu * static_n[i] for i in range(4))
        if latched:
            for i in range(4):
                if demand[i] > 0.0:
                    lock = pa[i] + mu * static_n[i] / gain[i]
                    wave = 0.75 + 0.25 * math.sin(2.0 * math.pi * ABS_HZ * t + abs_phase[i])
                    demand[i] = min(demand[i], lock * wave)
                if p[i] > pa[i]:
                    wave = 0.5 + 0.5 * math.sin(2.0 * math.pi * ABS_HZ * t + abs_phase[i])
                    dip[i, k] = 0.04 + 0.08 * wave
            abs_on[k] = max(demand) > 0.0
            if max(demand) <= 0.0 and max(p) < 0.1:
                latched = False
        # driveline (eq. 23, 28): drive, or the engine brake with the clutch closed
        if cmd.drive_force_n > 0.0:
            dl_target = min(cmd.drive_force_n, truck.max_power_w / max(v, 1.0))
        elif cmd.clutch_open:
            dl_target = 0.0
        else:
            dl_target = -(truck.engine_brake_n + truck.engine_brake_n_per_mps * v)
        dl = _lag(dl, dl_target, DRIVELINE_TAU_S)
        ret_target = truck.retarder_n * min(1.0, v / 8.0) if cmd.retarder_on else 0.0
        ret = _lag(ret, ret_target, RETARDER_TAU_S)
        step_c = CURVATURE_RATE * DT
        curv += max(-step_c, min(step_c, cmd.curvature - curv))

        fb0 = fb_start
        if mu > 0.0:
            fb0 = [min(fb0[i], mu * static_n[i]) for i in range(4)]
        speed[k], grade[k], kappa[k], f_dl[k], f_ret[k] = v, g, curv, dl, ret
        clutch[k], ret_on[k] = cmd.clutch_open, cmd.retarder_on
        acc_pedal[k], brk_pedal[k] = cmd.accel_pedal_pct, cmd.brake_pedal_pct
        for i in range(4):
            pressure[i, k] = p[i]
            fbrake[i, k] = fb0[i]
        ext0 = dl - ret - sum(fb0)
        body_acc[k] = accel(body, v, g, ext0)

        p = [
            chamber_step(p[i], demand[i], DT, truck.chamber_tau_s[i], truck.chamber_rate[i])
            for i in range(4)
        ]
        if lags is None:
            fb1 = [static_force(i, p[i], pa[i]) for i in range(4)]
        else:
            fb1 = [lags[i].update(static_force(i, p[i], pa[i])) for i in range(4)]
        if mu > 0.0:
            fb1 = [min(fb1[i], mu * static_n[i]) for i in range(4)]
        v_next = rk4_speed(body, v, DT, g, ext0, dl - ret - sum(fb1))
        if cmd.parked:  # the parking brake holds the truck while it stands
            v_next = 0.0
        x += 0.5 * (v + v_next) * DT
        v = v_next

    load = None
    if load_after is not None:
        load = (load_tick, load_after)
    raw = _signals(
        truck,
        r_meas,
        speed,
        grade,
        body_acc,
        pressure,
        fbrake,
        dip,
        f_dl,
        f_ret,
        kappa,
        sc,
        chain=chain,
        chain_rngs=chain_rngs,
        load=load,
    )
    raw["EBS_Driver"] = {
        "BrakePedalPosition": meas.scaled_raw(brk_pedal, 0.4, 0, 250),
        "AcceleratorPedalPosition": meas.scaled_raw(acc_pedal, 0.4, 0, 250),
        "BrakeSwitch": (brk_pedal > 0.25).astype(np.int64),
        "AbsActive": abs_on.astype(np.int64),
        "RetarderActive": ret_on.astype(np.int64),
        "ExhaustBrakeActive": np.zeros(n, dtype=np.int64),
        "ClutchOpen": clutch.astype(np.int64),
    }
    frames = None
    if chain.bus is None:
        ticks = t0 + np.arange(n) * DT
        jitter = r_meas.uniform(-JITTER_S, JITTER_S, size=(len(INPUT_MESSAGES), n))
        stamps = ticks[None, :] + np.array(OFFSETS_S)[:, None] + jitter
    else:
        frames = schedule(chain.bus, n, len(INPUT_MESSAGES), t0, DT, chain_rngs["bus"])
        stamps = frames.stamps
    episodes = tuple(e for e in driver.episodes if e.end_tick >= 0)
    return Run(
        scenario=sc,
        seed=seed,
        duration_s=n * DT,
        truck=truck,
        n_ticks=n,
        stamps=stamps,
        pressure=pressure,
        speed=speed,
        retarder=ret_on,
        abs_active=abs_on,
        curvature=kappa,
        episodes=episodes,
        raw=raw,
        chain=chain,
        application=application,
        load_tick=load_tick,
        load_after=load_after,
        schedule=frames,
        holdout=holdout,
    )


def _signals(
    truck: Truck,
    rng: np.random.Generator,
    speed: FloatArray,
    grade: FloatArray,
    body_acc: FloatArray,
    pressure: FloatArray,
    fbrake: FloatArray,
    dip: FloatArray,
    f_dl: FloatArray,
    f_ret: FloatArray,
    kappa: FloatArray,
    sc: Scenario,
    *,
    chain: Chain,
    chain_rngs: dict[str, np.random.Generator],
    load: tuple[int, Load] | None,
) -> dict[str, dict[str, IntArray]]:
    """Wheel speeds and the ECU's view of pressure, slope and torque, as raw values."""
    mass: float | FloatArray = truck.body.mass_kg
    share: float | FloatArray = truck.front_share
    if load is not None:  # the load from its tick on
        after = np.arange(speed.size) >= load[0]
        mass = np.where(after, load[1].mass_kg, truck.body.mass_kg)
        share = np.where(after, load[1].front_share, truck.front_share)
    loads = normal_loads(mass, grade, body_acc, share, truck.cg_height_m, truck.wheelbase_m)
    rear_drive = 0.5 * (f_dl - f_ret)
    fx = -fbrake + np.stack([np.zeros_like(f_dl), np.zeros_like(f_dl), rear_drive, rear_drive])
    s = slip(fx, loads, np.array(truck.slip_stiffness)) - dip
    ws = wheel_speeds(speed, s, np.array(truck.radius_error), kappa, truck.track_m)
    if load is not None:  # each tyre's new loaded radius
        old = 1.0 + np.array(truck.radius_error)
        new = 1.0 + np.array(load[1].radius_error)
        ws[:, load[0] :] *= (old / new)[:, None]
    if chain.wheel_sensor is not None:
        sensor = chain.wheel_sensor
        ws = wheelsensor.sense(
            ws,
            DT,
            truck.wheel_radius_m,
            sensor.rings,
            sensor.filter_s,
            sensor.filter_order,
            sensor.min_speed_mps,
        )
    ws_raw = meas.wheel_speed_raw(
        ws, truck.wheel_speed_noise_kmh, rng, filter_s=truck.wheel_speed_filter_s, dt=DT
    )
    if load is not None or chain.wheel_sensor is not None:
        # a wheel that stands still gives no edges: exactly 0, not noise around it (the
        # older scenarios never stop, so they keep their bytes)
        ws_raw[ws <= 0.0] = 0
    if chain.pressure is None:
        p_raw = meas.truncate_pressure_raw(pressure, sc.pressure_step_bar)
    else:
        reading = pressuresensor.read(pressure, chain.pressure, DT, chain_rngs["pressure_sensor"])
        p_raw = pressuresensor.quantize_raw(reading, sc.pressure_step_bar, chain.quantizer)
    slope = slope_signal(
        grade,
        DT,
        rng,
        bias_pct=truck.slope_bias_pct,
        gain_error=truck.slope_gain_error,
        noise_pct=truck.slope_noise_pct,
    )
    torque = f_dl * truck.wheel_radius_m
    torque_meas = torque + rng.normal(0.0, truck.wheel_torque_noise_nm, size=torque.shape)
    loss = 40.0 + 0.03 * np.abs(torque)
    return {
        "EBS_WheelSpeeds": {f"WheelSpeed{w}": ws_raw[i] for i, w in enumerate(WHEEL_NAMES)},
        "EBS_BrakePressures": {f"BrakePressure{w}": p_raw[i] for i, w in enumerate(WHEEL_NAMES)},
        "EBS_Vehicle": {
            "RoadSlope": meas.scaled_raw(slope, 0.01, -32767, 32766),
            "WheelTorque": meas.scaled_raw(torque_meas, 2.0, -32767, 32766),
            "TorqueLoss": meas.scaled_raw(loss, 1.0, 0, meas.MAX_U16),
        },
    }


WHEEL_NAMES = ("FL", "FR", "RL", "RR")
