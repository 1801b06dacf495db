"""Scenario descriptions: what the simulated truck, road and driver look like.

A scenario is a TOML file (built-in ones live in ``apest/data/scenarios/``). Every
numeric field is either a number or a ``[low, high]`` range that the run's seed
draws from, so one file describes a family of trucks and drives. The test modes
are those of thesis ch. 2.2 (one wheel, one axle, all wheels, altered per-wheel
pressure); the episode kinds cover the disturbances of ch. 2.1 (hills, turning,
engine brake, retarder) plus ABS.

>>> sc = load_scenario("single_wheel")
>>> sc.name, sc.pressure_step_bar
('single_wheel', 0.05)
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

#: A fixed value or an inclusive ``(low, high)`` range drawn uniformly per run.
Spec = float | tuple[float, float]

WHEELS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
MODES: tuple[str, ...] = ("one_wheel", "one_axle", "all_wheels", "altered")
KINDS: tuple[str, ...] = ("normal", "retarder", "abs", "turning", "touch")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the key."""


def draw(rng: np.random.Generator, spec: Spec) -> float:
    """One value of ``spec``: the number itself, or uniform in the range."""
    if isinstance(spec, tuple):
        return float(rng.uniform(spec[0], spec[1]))
    return float(spec)


def draw_log(rng: np.random.Generator, spec: Spec) -> float:
    """One value of ``spec`` (positive): the number itself, or log-uniform in the range."""
    if isinstance(spec, tuple):
        return float(math.exp(rng.uniform(math.log(spec[0]), math.log(spec[1]))))
    return float(spec)


@dataclass(frozen=True)
class VehicleSpec:
    """Truck parameters (thesis ch. 4.4-4.5: eq. 22-30)."""

    mass_kg: Spec = (18000.0, 32000.0)
    cda_m2: Spec = (5.0, 6.0)
    air_density: Spec = 1.25
    rolling_coeff: Spec = (0.005, 0.008)
    wheel_radius_m: Spec = 0.5
    tyre_radius_spread: Spec = 0.005
    track_m: Spec = 2.05
    wheelbase_m: Spec = 4.2
    cg_height_m: Spec = 1.3
    front_load_share: Spec = (0.35, 0.45)
    slip_stiffness: Spec = (8.0, 12.0)
    brake_gain_n_per_bar: Spec = (5000.0, 6500.0)
    max_drive_accel: Spec = 0.8
    max_power_w: Spec = 330000.0
    engine_brake_n: Spec = (1200.0, 2000.0)
    engine_brake_n_per_mps: Spec = (120.0, 220.0)
    retarder_n: Spec = (6000.0, 14000.0)


@dataclass(frozen=True)
class RoadSpec:
    """Hills (thesis ch. 2.1.1, 7.3.2) and the RoadSlope signal's errors."""

    hill_amplitude_pct: Spec = 0.0
    hill_wavelength_m: Spec = (500.0, 2500.0)
    slope_bias_pct: Spec = (-0.3, 0.3)
    slope_gain_error: Spec = (-0.15, 0.15)
    slope_noise_pct: Spec = 0.15
    free_curves_per_min: float = 0.0
    curve_radius_m: Spec = (120.0, 300.0)
    turn_radius_m: Spec = (40.0, 80.0)
    turn_speed_kmh: Spec = (30.0, 45.0)


@dataclass(frozen=True)
class DriverSpec:
    """The drive cycle: accelerate, cruise, release, coast, brake, release."""

    speed_kmh: Spec = (40.0, 80.0)
    cruise_s: Spec = (3.0, 8.0)
    coast_s: Spec = (2.5, 6.0)
    settle_s: Spec = (1.0, 2.5)
    clutch_open_probability: float = 1.0
    ramp_bar_per_s: Spec = (0.5, 3.0)
    depth_bar: Spec = (0.8, 3.0)
    hold_s: Spec = (0.8, 2.5)
    release_bar_per_s: Spec = (4.0, 8.0)
    min_brake_speed_kmh: float = 25.0
    modes: tuple[tuple[str, float], ...] = (("all_wheels", 1.0),)
    altered_factor: Spec = (0.55, 0.95)
    #: how ``ramp_bar_per_s`` is drawn: "linear" (uniform) or "log" (log-uniform: as many
    #: slow applications as fast ones over a 1-10 bar/s range)
    ramp_scale: str = "linear"


@dataclass(frozen=True)
class EventMix:
    """Relative weights of the kinds of brake episode the driver produces."""

    normal: float = 1.0
    retarder: float = 0.0
    abs: float = 0.0
    turning: float = 0.0
    touch: float = 0.0

    def weights(self) -> tuple[float, ...]:
        return (self.normal, self.retarder, self.abs, self.turning, self.touch)


@dataclass(frozen=True)
class BrakeSpec:
    """Per-wheel brake chamber (thesis ch. 3.2, eq. 8)."""

    application_pressure_bar: Spec | dict[str, float] = (0.30, 0.60)
    chamber_tau_s: Spec = (0.06, 0.12)
    chamber_rate_bar_per_s: Spec = (12.0, 20.0)
    #: width of the rounded onset (bar); 0 = the plain hinge of eq. 8 linearised
    knee_bar: Spec = 0.0
    #: width of a smooth knee centred on the application pressure (bar), which is then
    #: the intercept of the force's linear asymptote (apest.sim.braketorque); 0 = none
    knee_width_bar: Spec = 0.0
    #: the smooth knee's shape: "quadratic" (a parabola over the width) or "softplus"
    knee_shape: str = "quadratic"
    #: first-order lag of the brake torque behind the chamber pressure (s), 0 = none
    torque_lag_s: Spec = 0.0


@dataclass(frozen=True)
class MeasurementSpec:
    """Signal quality (thesis ch. 6.3-6.5)."""

    wheel_speed_noise_kmh: Spec = 0.03
    #: the ECU's first-order pre-filter on wheel speeds (ch. 2.1, 6.3), 0 = none
    wheel_speed_filter_s: Spec = 0.0
    wheel_torque_noise_nm: Spec = 20.0


@dataclass(frozen=True)
class WheelSensorSpec:
    """The ECU's wheel-speed chain from a toothed wheel (apest.sim.wheelsensor); off at 0 teeth."""

    #: teeth of the tone wheel, one count per truck (rounded); 0 = off
    teeth: Spec = 0.0
    #: standard deviation of each tooth edge's position error, in tooth pitches
    tooth_error: Spec = 0.0
    #: runout: once-per-revolution angle error amplitude (rad), the relative speed ripple
    runout: Spec = 0.0
    #: time constant of each first-order section of the ECU's low-pass filter (s), 0 = none
    filter_s: Spec = 0.0
    #: number of identical first-order sections (1-4); delay = filter_order x filter_s
    filter_order: float = 1.0
    #: below this speed the ECU reports 0 (km/h)
    min_speed_kmh: Spec = 0.0


@dataclass(frozen=True)
class PressureSensorSpec:
    """Each wheel's pressure sensor (apest.sim.pressuresensor); the defaults are a perfect one."""

    #: first-order lag of the sensor (s)
    lag_s: Spec = 0.0
    #: transport delay (s)
    delay_s: Spec = 0.0
    #: relative gain error, drawn per wheel
    gain_error: Spec = 0.0
    #: offset error (bar), drawn per wheel
    offset_bar: Spec = 0.0
    #: white noise (bar)
    noise_bar: Spec = 0.0
    #: readings below this are sent as 0 (bar): the ECU's zero clamp
    zero_below_bar: Spec = 0.0
    #: "floor" (truncate to [scenario] pressure_step_bar, ch. 6.5) or "round" (to the step)
    quantizer: str = "floor"


@dataclass(frozen=True)
class BusSpec:
    """Frame timing and logging on the CAN bus (apest.sim.bus); the defaults are today's."""

    #: each frame's uniform timing jitter, +- this (s)
    jitter_s: float = 0.00008
    #: the first frame's offset in its 10 ms cycle (s), and the spacing of the next ones
    first_offset_s: float = 0.0002
    frame_spacing_s: float = 0.0002
    #: send the frames of each cycle in a random order
    shuffle: bool = False
    #: fraction of frames lost, and of frames logged twice (drawn per truck)
    loss_fraction: Spec = 0.0
    duplicate_fraction: Spec = 0.0
    #: how much later a frame's second copy is stamped, at most (s)
    duplicate_delay_s: float = 0.0001
    #: the ECU's clock against the logger's (parts per million, drawn per truck)
    clock_drift_ppm: Spec = 0.0


@dataclass(frozen=True)
class DriftSpec:
    """One brake's application pressure drifting in time (apest.sim.drift)."""

    #: the drifting wheel: "none", "random" (drawn per truck) or FL, FR, RL, RR
    wheel: str = "none"
    #: the drift (bar per hour), drawn per truck
    rate_bar_per_h: Spec = 0.0


@dataclass(frozen=True)
class LoadChangeSpec:
    """A stop during which the load changes (apest.sim.loadchange); off at ``at_s = 0``."""

    #: the first brake cycle after this time (s) ends in a stop; 0 = no stop
    at_s: Spec = 0.0
    #: how long the truck stands (s); the load changes half-way
    stand_s: Spec = (40.0, 90.0)
    #: size of the mass change (kg); its sign is drawn (+ or -), except where the truck
    #: would end up lighter than ``min_mass_kg``
    mass_change_kg: Spec = (7000.0, 10000.0)
    min_mass_kg: float = 12000.0
    #: change of the front axle's load share
    front_share_change: Spec = (-0.05, 0.05)
    #: relative change of a tyre's loaded rolling radius per tonne more on that wheel
    radius_per_tonne: Spec = (-0.002, -0.001)
    #: the stopping brake's depth (bar)
    stop_depth_bar: Spec = (1.0, 1.8)


@dataclass(frozen=True)
class Scenario:
    """One scenario file, parsed. ``duration_s`` is the default run length."""

    name: str
    description: str
    duration_s: float
    pressure_step_bar: float
    vehicle: VehicleSpec
    road: RoadSpec
    driver: DriverSpec
    events: EventMix
    brakes: BrakeSpec
    measurement: MeasurementSpec
    wheel_sensor: WheelSensorSpec = WheelSensorSpec()
    pressure_sensor: PressureSensorSpec = PressureSensorSpec()
    bus: BusSpec = BusSpec()
    drift: DriftSpec = DriftSpec()
    load_change: LoadChangeSpec = LoadChangeSpec()


#: the TOML tables of a scenario and the dataclass each fills (besides [scenario])
TABLES: dict[str, type[Any]] = {
    "vehicle": VehicleSpec,
    "road": RoadSpec,
    "driver": DriverSpec,
    "events": EventMix,
    "brakes": BrakeSpec,
    "measurement": MeasurementSpec,
    "wheel_sensor": WheelSensorSpec,
    "pressure_sensor": PressureSensorSpec,
    "bus": BusSpec,
    "drift": DriftSpec,
    "load_change": LoadChangeSpec,
}


def builtin_names() -> list[str]:
    """Names of the scenarios shipped in ``apest/data/scenarios``."""
    root = resources.files("apest") / "data" / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a TOML file by path."""
    if name_or_path.endswith(".toml") or "/" in name_or_path:
        path = Path(name_or_path)
        if not path.is_file():
            raise ScenarioError(f"no scenario file {name_or_path}")
        text = path.read_text(encoding="utf-8")
        default_name = path.stem
    else:
        res = resources.files("apest") / "data" / "scenarios" / f"{name_or_path}.toml"
        if not res.is_file():
            known = ", ".join(builtin_names())
            raise ScenarioError(f"unknown scenario {name_or_path!r} (known: {known})")
        text = res.read_text(encoding="utf-8")
        default_name = name_or_path
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{name_or_path}: {exc}") from None
    return parse_scenario(data, default_name=default_name)


def _spec(section: str, key: str, value: Any) -> Spec:
    if isinstance(value, bool):
        raise ScenarioError(f"[{section}] {key}: expected a number or [low, high]")
    if isinstance(value, int | float):
        return float(value)
    if (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and value[0] <= value[1]
    ):
        return (float(value[0]), float(value[1]))
    raise ScenarioError(f"[{section}] {key}: expected a number or [low, high] with low <= high")


def _section(data: dict[str, Any], name: str, cls: type[Any]) -> Any:
    raw = data.get(name, {})
    if not isinstance(raw, dict):
        raise ScenarioError(f"[{name}] must be a table")
    fields = cls.__dataclass_fields__
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in fields:
            raise ScenarioError(f"[{name}] unknown key {key!r}")
        kwargs[key] = _field_value(name, key, value)
    return cls(**kwargs)


_SCALAR_KEYS = frozenset(
    {
        "clutch_open_probability",
        "free_curves_per_min",
        "min_brake_speed_kmh",
        "jitter_s",
        "first_offset_s",
        "frame_spacing_s",
        "duplicate_delay_s",
        "min_mass_kg",
    }
    | set(EventMix.__dataclass_fields__)
)
#: keys that take one of a few words
_CHOICES: dict[str, tuple[str, ...]] = {
    "ramp_scale": ("linear", "log"),
    "knee_shape": ("quadratic", "softplus"),
    "quantizer": ("floor", "round"),
    "wheel": ("none", "random", *WHEELS),
}
#: upper bounds of keys that have one
_AT_MOST: dict[str, float] = {
    "clutch_open_probability": 1.0,
    "jitter_s": 0.004,
    "first_offset_s": 0.009,
    "frame_spacing_s": 0.002,
    "duplicate_delay_s": 0.001,
    "loss_fraction": 0.5,
    "duplicate_fraction": 0.5,
}


def _field_value(section: str, key: str, value: Any) -> Any:
    if key in _CHOICES:
        if value not in _CHOICES[key]:
            raise ScenarioError(f"[{section}] {key}: {value!r} (known: {', '.join(_CHOICES[key])})")
        return str(value)
    if key == "shuffle":
        if not isinstance(value, bool):
            raise ScenarioError(f"[{section}] {key}: expected true or false")
        return value
    if key == "filter_order":
        if isinstance(value, bool) or value not in (1, 2, 3, 4):
            raise ScenarioError(f"[{section}] {key}: expected 1, 2, 3 or 4")
        return float(value)
    if key == "modes":
        if not isinstance(value, dict) or not value:
            raise ScenarioError(f"[{section}] modes: expected a table of mode = weight")
        for mode, weight in value.items():
            if mode not in MODES or not isinstance(weight, int | float) or weight < 0:
                raise ScenarioError(f"[{section}] modes: {mode!r} (known: {', '.join(MODES)})")
        return tuple((str(m), float(w)) for m, w in value.items())
    if key == "application_pressure_bar" and isinstance(value, dict):
        if sorted(value) != sorted(WHEELS):
            raise ScenarioError(f"[{section}] {key}: give all of {', '.join(WHEELS)}")
        return {w: float(value[w]) for w in WHEELS}
    if key in _SCALAR_KEYS:
        if not isinstance(value, int | float) or isinstance(value, bool) or value < 0:
            raise ScenarioError(f"[{section}] {key}: expected a number >= 0")
        return _at_most(section, key, float(value))
    spec = _spec(section, key, value)
    if key in _AT_MOST:
        low = spec[0] if isinstance(spec, tuple) else spec
        if low < 0:
            raise ScenarioError(f"[{section}] {key}: expected values >= 0")
        _at_most(section, key, spec[1] if isinstance(spec, tuple) else spec)
    return spec


def _at_most(section: str, key: str, value: float) -> float:
    limit = _AT_MOST.get(key)
    if limit is not None and value > limit:
        raise ScenarioError(f"[{section}] {key}: at most {limit:g}, got {value:g}")
    return value


def parse_scenario(data: dict[str, Any], *, default_name: str = "custom") -> Scenario:
    """Build a :class:`Scenario` from parsed TOML, checking every key."""
    top = data.get("scenario", {})
    for key in data:
        if key != "scenario" and key not in TABLES:
            raise ScenarioError(f"unknown table [{key}]")
    for key in top:
        if key not in ("name", "description", "duration_s", "pressure_step_bar"):
            raise ScenarioError(f"[scenario] unknown key {key!r}")
    duration = float(top.get("duration_s", 1500.0))
    step = float(top.get("pressure_step_bar", 0.05))
    if duration <= 0:
        raise ScenarioError("[scenario] duration_s must be > 0")
    if not 0.001 <= step <= 1.0:
        raise ScenarioError("[scenario] pressure_step_bar must be in [0.001, 1]")
    tables = {name: _section(data, name, cls) for name, cls in TABLES.items()}
    if sum(tables["events"].weights()) <= 0:
        raise ScenarioError("[events] at least one weight must be > 0")
    brakes: BrakeSpec = tables["brakes"]
    if brakes.knee_bar != 0.0 and brakes.knee_width_bar != 0.0:
        raise ScenarioError("[brakes] knee_bar and knee_width_bar: give one of them, not both")
    ws: WheelSensorSpec = tables["wheel_sensor"]
    teeth = ws.teeth if isinstance(ws.teeth, tuple) else (ws.teeth, ws.teeth)
    if teeth != (0.0, 0.0) and not (teeth[0] >= 8.0 and teeth[1] <= 500.0):
        raise ScenarioError("[wheel_sensor] teeth: expected 0 (off) or 8 to 500")
    ramp = tables["driver"].ramp_bar_per_s
    if tables["driver"].ramp_scale == "log" and (ramp[0] if isinstance(ramp, tuple) else ramp) <= 0:
        raise ScenarioError("[driver] ramp_bar_per_s: a log scale needs values > 0")
    return Scenario(
        name=str(top.get("name", default_name)),
        description=str(top.get("description", "")),
        duration_s=duration,
        pressure_step_bar=step,
        **tables,
    )
