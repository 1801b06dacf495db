"""The driver and the test engineer: a repeating brake cycle (thesis ch. 2.1-2.2).

Each cycle: accelerate to a target speed, cruise, release the accelerator and coast
for a few seconds (clutch open for free rolling, ch. 2.1.4, or closed so the engine
brakes), brake with a ramp and a depth, hold, release, settle, repeat. Before each
cycle the driver plans which wheels the brake event uses (the test modes of ch. 2.2:
one wheel, one axle, all wheels, altered per-wheel pressure) and which disturbance
accompanies it (retarder, ABS on a slippery patch, a curve, or only a light touch of
the pedal that stays below every application pressure).

Application rates are drawn uniformly, or log-uniformly (``ramp_scale = "log"``) so
that a 1-10 bar/s range has as many slow applications as fast ones. A scenario with
a load change (:mod:`apest.sim.loadchange`) has one *stop*: the first cycle after
``stop_at_s`` brakes all wheels to a standstill, the parking brake holds the truck
for ``stand_s`` while the load changes half-way, then the cycles go on from rest.

The driver sees only what a driver sees (speed, time, the resistance it feels) and
answers with a :class:`Command` every 10 ms.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from apest.sim.scenarios import KINDS, DriverSpec, EventMix, Spec, draw, draw_log

IDLE_SPEED_MPS = 15.0 / 3.6
RELEASE_SPEED_MPS = 15.0 / 3.6
PEDAL_FULL_BAR = 7.5
#: a stopping truck counts as stopped (the parking brake takes over) below this speed
STOP_SPEED_MPS = 0.05


@dataclass
class Command:
    """What the driver (and the test laptop) asks for during one 10 ms tick."""

    drive_force_n: float = 0.0
    clutch_open: bool = False
    demand_bar: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    retarder_on: bool = False
    low_mu: float = 0.0
    curvature: float = 0.0
    accel_pedal_pct: float = 0.0
    brake_pedal_pct: float = 0.0
    #: the parking brake holds the truck at a standstill
    parked: bool = False
    #: the load changes during this tick (once, half-way through a stop)
    load_change: bool = False


@dataclass
class Plan:
    """One cycle, decided when the previous one ends."""

    kind: str
    mode: str
    wheels: tuple[int, ...]
    factors: tuple[float, float, float, float]
    target_mps: float
    cruise_s: float
    coast_s: float
    settle_s: float
    clutch_open: bool
    ramp: float
    depth: float
    hold_s: float
    release_rate: float
    retarder_delay_s: float
    curvature: float
    curve_delay_s: float
    mu: float


@dataclass
class Episode:
    """A brake episode as it happened, in ticks (filled in by the driver)."""

    kind: str
    mode: str
    wheels: tuple[int, ...]
    start_tick: int
    peak_demand_bar: float
    ramp_bar_per_s: float
    clutch_open: bool
    end_tick: int = -1


@dataclass
class Driver:
    """The state machine; call :meth:`step` once per tick in time order."""

    spec: DriverSpec
    events: EventMix
    rng: np.random.Generator
    touch_max_bar: float
    max_drive_n: float
    curve_radius: Spec
    turn_radius: Spec
    turn_speed: Spec
    free_curves_per_min: float
    mass_kg: float
    dt: float = 0.01
    state: str = "accel"
    since: float = 0.0
    plan: Plan | None = None
    episodes: list[Episode] = field(default_factory=list)
    _counter: int = 0
    _axle: int = 0
    _demand: float = 0.0
    _peak: float = 0.0
    _held: float = 0.0
    _free_curve: float = 0.0
    _free_curve_left: float = 0.0
    _phase: str = "apply"
    #: the stop of a load change: the first cycle planned after this time (s)
    stop_at_s: float = math.inf
    stand_s: float = 0.0
    stop_depth_bar: float = 1.5
    _t: float = 0.0
    _stop_planned: bool = False
    _parked: bool = False
    _loaded: bool = False

    def _new_plan(self) -> Plan:
        rng, sp = self.rng, self.spec
        kind = KINDS[int(rng.choice(len(KINDS), p=_norm(self.events.weights())))]
        names = [m for m, _ in sp.modes]
        mode = names[int(rng.choice(len(names), p=_norm(tuple(w for _, w in sp.modes))))]
        factors = [1.0, 1.0, 1.0, 1.0]
        if kind in ("abs", "touch"):
            mode = "all_wheels"
        if mode == "one_wheel":
            wheels: tuple[int, ...] = (self._counter % 4,)
            self._counter += 1
        elif mode == "one_axle":
            wheels = (0, 1) if self._axle % 2 == 0 else (2, 3)
            self._axle += 1
        else:
            wheels = (0, 1, 2, 3)
            if mode == "altered":
                full = int(rng.integers(4))
                for i in range(4):
                    factors[i] = 1.0 if i == full else draw(rng, sp.altered_factor)
        draw_ramp = draw_log if sp.ramp_scale == "log" else draw
        ramp, depth = draw_ramp(rng, sp.ramp_bar_per_s), draw(rng, sp.depth_bar)
        if kind == "abs":
            ramp, depth = float(rng.uniform(6.0, 10.0)), float(rng.uniform(3.5, 5.0))
        if kind == "touch":
            depth = float(rng.uniform(0.10, max(0.11, self.touch_max_bar)))
        coast = draw(rng, sp.coast_s)
        curvature = 0.0
        target = draw(rng, sp.speed_kmh) / 3.6
        if kind == "turning":  # a junction or roundabout: slow down, turn in while coasting
            curvature = float(rng.choice([-1.0, 1.0])) / draw(rng, self.turn_radius)
            target = min(target, draw(rng, self.turn_speed) / 3.6)
        plan = Plan(
            kind=kind,
            mode=mode,
            wheels=wheels,
            factors=(factors[0], factors[1], factors[2], factors[3]),
            target_mps=target,
            cruise_s=draw(rng, sp.cruise_s),
            coast_s=coast,
            settle_s=draw(rng, sp.settle_s),
            clutch_open=bool(rng.random() < sp.clutch_open_probability),
            ramp=ramp,
            depth=depth,
            hold_s=draw(rng, sp.hold_s),
            release_rate=draw(rng, sp.release_bar_per_s),
            retarder_delay_s=float(rng.uniform(0.5, coast + 1.0)),
            curvature=curvature,
            curve_delay_s=float(rng.uniform(0.0, coast)),
            mu=float(rng.uniform(0.08, 0.14)) if kind == "abs" else 0.0,
        )
        if not self._stop_planned and self._t >= self.stop_at_s:
            self._stop_planned = True
            plan = dataclasses.replace(
                plan,
                kind="stop",
                mode="all_wheels",
                wheels=(0, 1, 2, 3),
                factors=(1.0, 1.0, 1.0, 1.0),
                depth=self.stop_depth_bar,
                hold_s=math.inf,
                curvature=0.0,
                mu=0.0,
            )
        return plan

    def _go(self, state: str) -> None:
        self.state, self.since = state, 0.0

    def step(self, tick: int, v: float, resist_n: float, chamber_max_bar: float) -> Command:
        """The command for this tick; ``resist_n`` is drag + rolling + slope force now."""
        self._t = tick * self.dt
        if self.plan is None:
            self.plan = self._new_plan()
        plan, dt = self.plan, self.dt
        self.since += dt
        cmd = Command()
        if self.state in ("accel", "cruise"):
            if self.state == "accel":
                err = plan.target_mps - v
                force = resist_n + self.mass_kg * min(0.6, 0.5 * err)
                self._free_curves(cmd)
                if err < 0.15 or self.since > 90.0:
                    self._free_curve_left = 0.0
                    self._go("cruise")
            else:
                force = resist_n + self.mass_kg * 0.5 * (plan.target_mps - v)
                slow_enough = plan.kind != "turning" or v < plan.target_mps + 0.6
                if self.since >= plan.cruise_s and (slow_enough or self.since > 45.0):
                    self._go("coast")
            cmd.drive_force_n = min(max(force, 0.0), self.max_drive_n)
            cmd.accel_pedal_pct = 100.0 * cmd.drive_force_n / self.max_drive_n
        elif self.state == "coast":
            cmd.clutch_open = plan.clutch_open
            cmd.curvature = plan.curvature if self.since >= plan.curve_delay_s else 0.0
            cmd.low_mu = plan.mu
            cmd.retarder_on = plan.kind == "retarder" and self.since >= plan.retarder_delay_s
            if self.since >= plan.coast_s:
                if v < self.spec.min_brake_speed_kmh / 3.6 and plan.kind != "stop":
                    self._go("settle")
                else:
                    self._start_brake(tick, plan)
        elif self.state == "brake":
            self._brake(tick, v, plan, chamber_max_bar, cmd)
        elif self.state == "stand":  # a stop: parked, the load changes half-way
            cmd.parked = True
            if not self._loaded and self.since >= 0.5 * self.stand_s:
                cmd.load_change = self._loaded = True
            if self.since >= self.stand_s:
                self._parked = False
                self.plan = self._new_plan()
                self._go("accel")
        else:  # settle: feet off the pedals, clutch as it was, for a second or two
            cmd.clutch_open = plan.clutch_open
            cmd.curvature = plan.curvature
            if self.since >= plan.settle_s:
                self.plan = self._new_plan()
                self._go("accel")
        return cmd

    def _start_brake(self, tick: int, plan: Plan) -> None:
        self._go("brake")
        self._demand, self._peak, self._held = 0.0, 0.0, 0.0
        self.episodes.append(
            Episode(plan.kind, plan.mode, plan.wheels, tick, 0.0, plan.ramp, plan.clutch_open)
        )
        self._phase = "apply"

    def _brake(self, tick: int, v: float, plan: Plan, chamber_max: float, cmd: Command) -> None:
        dt = self.dt
        if self._phase == "apply":
            self._demand = min(plan.depth, self._demand + plan.ramp * dt)
            if self._demand >= plan.depth:
                self._phase = "hold"
        elif self._phase == "hold":
            self._held += dt
            if self._held >= plan.hold_s:
                self._phase = "release"
        else:
            self._demand = max(0.0, self._demand - plan.release_rate * dt)
        if plan.kind == "stop":  # brake to a standstill, then the parking brake holds
            if self._phase != "release" and v <= STOP_SPEED_MPS:
                self._phase, self._parked = "release", True
        elif self._phase != "release" and v < RELEASE_SPEED_MPS + 2.0:
            self._phase = "release"
        self._peak = max(self._peak, self._demand)
        ep = self.episodes[-1]
        ep.peak_demand_bar = self._peak
        cmd.demand_bar = (
            self._demand * plan.factors[0] if 0 in plan.wheels else 0.0,
            self._demand * plan.factors[1] if 1 in plan.wheels else 0.0,
            self._demand * plan.factors[2] if 2 in plan.wheels else 0.0,
            self._demand * plan.factors[3] if 3 in plan.wheels else 0.0,
        )
        cmd.brake_pedal_pct = min(100.0, 100.0 * self._demand / PEDAL_FULL_BAR)
        cmd.clutch_open = plan.clutch_open
        cmd.curvature = plan.curvature
        cmd.low_mu = plan.mu
        coast_and_brake = plan.coast_s + self.since
        cmd.retarder_on = plan.kind == "retarder" and coast_and_brake >= plan.retarder_delay_s
        cmd.parked = self._parked
        if self._phase == "release" and self._demand <= 0.0 and chamber_max < 0.02:
            ep.end_tick = tick
            cmd.retarder_on = False
            self._go("stand" if plan.kind == "stop" else "settle")

    def _free_curves(self, cmd: Command) -> None:
        """Curves on the open road while accelerating, never near a brake event."""
        if self._free_curve_left > 0.0:
            self._free_curve_left -= self.dt
            cmd.curvature = self._free_curve
            return
        rate = self.free_curves_per_min / 60.0 * self.dt
        if rate > 0.0 and self.rng.random() < rate:
            sign = float(self.rng.choice([-1.0, 1.0]))
            self._free_curve = sign / draw(self.rng, self.curve_radius)
            self._free_curve_left = float(self.rng.uniform(4.0, 12.0))
            cmd.curvature = self._free_curve


def _norm(weights: tuple[float, ...]) -> list[float]:
    total = sum(weights)
    return [w / total for w in weights]
