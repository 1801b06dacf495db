"""Configuration: one typed TOML file over built-in defaults, with profiles as presets.

Layering, later wins: the profile's estimator parameters (``default`` or
``thesis``), an optional ``preset`` file shipped with apest (e.g. ``j1939``), then
the user's file. Every key is checked: an unknown key or a bad value raises
:class:`ConfigError` naming the key and the value. ``docs/configuration.md``
documents every key.

>>> cfg = load_config(profile="thesis")
>>> cfg.profile, cfg.estimator.weco.rules, cfg.estimator.derivative.h
('thesis', (1, 3), 50)
>>> try:
...     parse_config('[estimator.weco]\\nrules = [1, 5]\\n')
... except ConfigError as exc:
...     print(exc)
estimator.weco.rules = [1, 5]: each rule must be 1, 2, 3 or 4
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from apest.core.inputs import VEHICLE_INPUTS
from apest.core.params import (
    DerivativeParams,
    EstimatorParams,
    EventParams,
    FilterParams,
    OnsetParams,
    ReferenceParams,
    WecoParams,
    WheelSpec,
)

DATA_DIR = Path(__file__).parent / "data"
BUILTIN_DBC = DATA_DIR / "apest.dbc"
PRESET_DIR = DATA_DIR / "presets"


class ConfigError(ValueError):
    """A configuration problem; the message names the key and the value."""


#: onto apest's units (km/h, bar): the factor per unit name, as DBCs spell it (matched
#: without case and spaces; docs/vehicles.md)
SPEED_UNITS: dict[str, float] = {
    "km/h": 1.0,
    "kph": 1.0,
    "kmh": 1.0,
    "km/hr": 1.0,
    "kmph": 1.0,
    "m/s": 3.6,
    "mps": 3.6,
    "mph": 1.609344,
    "mi/h": 1.609344,
}
PRESSURE_UNITS: dict[str, float] = {
    "bar": 1.0,
    "mbar": 0.001,
    "hpa": 0.001,
    "kpa": 0.01,
    "mpa": 10.0,
    "pa": 1e-5,
    "psi": 0.06894757293168361,  # 6894.757293168361 Pa
}


def unit_factor(kind: Literal["speed", "pressure"], unit: str) -> float | None:
    """The factor onto km/h (``speed``) or bar (``pressure``); None for an unknown unit.

    >>> unit_factor("pressure", "kPa"), unit_factor("speed", "M/S"), unit_factor("speed", "rpm")
    (0.01, 3.6, None)
    """
    table = SPEED_UNITS if kind == "speed" else PRESSURE_UNITS
    return table.get(unit.replace(" ", "").lower())


@dataclass(frozen=True, slots=True)
class CanConfig:
    dbc: tuple[str, ...] = ()  # () = the built-in dbc/apest.dbc; several: messages merged
    match: Literal["id", "pgn"] = "id"
    #: "no value" rules: "auto" = J1939 codes for J1939 DBCs (declared, or every id 29-bit),
    #: the DBC's own value tables and ranges for the others
    semantics: Literal["auto", "j1939", "dbc"] = "auto"
    #: onto the 100 Hz tick: "hold" every input's latest sample; "linear": wheel speeds
    #: interpolated, the core running resample_delay_s behind (apest.core.resample);
    #: "auto": "linear" for the default profile, "hold" for the thesis's (Config.resample)
    resample: Literal["auto", "hold", "linear"] = "auto"
    resample_delay_s: float = 0.06
    #: each core tick runs this long after its wheel-speed frame's stamp, so that the rest
    #: of that bus cycle's frames are in (apest.tickrule); less than half the tick period
    lock_offset_s: float = 0.002
    source_address: int = -1
    output_priority: int = 6
    output_source_address: int = 0x80
    channel: str = "can0"  # interface name written into output logs


@dataclass(frozen=True, slots=True)
class WheelConfig:
    speed: str
    pressure: str
    axle: int
    side: Literal["left", "right"]
    driven: bool = False
    speed_unit: str = ""  # "" = the DBC's unit
    pressure_unit: str = ""


@dataclass(frozen=True, slots=True)
class OutputConfig:
    estimate_rate_hz: float = 10.0
    status_rate_hz: float = 1.0


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    state_dir: str = ""  # "" = $STATE_DIRECTORY, else /var/lib/apest
    save_interval_s: float = 60.0


DEFAULT_INPUTS: dict[str, str] = {
    "brake_pedal": "EBS_Driver.BrakePedalPosition",
    "accelerator_pedal": "EBS_Driver.AcceleratorPedalPosition",
    "brake_switch": "EBS_Driver.BrakeSwitch",
    "abs_active": "EBS_Driver.AbsActive",
    "retarder_active": "EBS_Driver.RetarderActive",
    "exhaust_brake_active": "EBS_Driver.ExhaustBrakeActive",
    "clutch_open": "EBS_Driver.ClutchOpen",
    "road_slope": "EBS_Vehicle.RoadSlope",
    "wheel_torque": "EBS_Vehicle.WheelTorque",
    "torque_loss": "EBS_Vehicle.TorqueLoss",
}


def _default_wheels() -> dict[str, WheelConfig]:
    layout: tuple[tuple[str, int, Literal["left", "right"]], ...] = (
        ("FL", 1, "left"),
        ("FR", 1, "right"),
        ("RL", 2, "left"),
        ("RR", 2, "right"),
    )
    return {
        w: WheelConfig(
            f"EBS_WheelSpeeds.WheelSpeed{w}",
            f"EBS_BrakePressures.BrakePressure{w}",
            a,
            s,
            driven=a == 2,  # the contract's truck drives its rear axle
        )
        for w, a, s in layout
    }


# -- profiles --------------------------------------------------------------------------

#: ``thesis``: the method exactly as the thesis describes it (ch. 6-8)
THESIS = EstimatorParams(
    derivative=DerivativeParams(h=50, use_timestamps=False),
    reference=ReferenceParams(window=200, min_samples=100),
    weco=WecoParams(rules=(1, 3), side="both"),
    event=EventParams(vehicle_braking_freezes_reference=False),
    # the thesis keeps every observation: no plausibility window
    filter=FilterParams(kd=0.2, plausible_min_bar=0.0, plausible_max_bar=10.0),
)

#: ``default``: the best method apest has (docs/method.md): the same event logic,
#: the onset from a joint slip hinge fit of the whole event, a variance-aware filter
DEFAULT = EstimatorParams(
    derivative=DerivativeParams(h=50, use_timestamps=True),
    reference=ReferenceParams(window=200, min_samples=100),
    weco=WecoParams(rules=(1, 3), side="lower"),
    event=EventParams(vehicle_braking_freezes_reference=True),
    filter=FilterParams(kind="change", initial_spread_bar=0.15, process_noise_bar=0.003),
    # docs/method.md 2.6-2.8: the axles' loads move, each wheel's lag is learned, and
    # the fit takes the event up to 1.6 bar (measured in docs/accuracy.md)
    onset=OnsetParams(
        method="fit",
        p_hi_bar=1.6,
        load_transfer=True,
        lag_probe_s=0.02,
        lag_model="force",
        min_window_s=0.8,
    ),
)

PROFILES: dict[str, EstimatorParams] = {"default": DEFAULT, "thesis": THESIS}


@dataclass(frozen=True, slots=True)
class Config:
    """The whole configuration; ``estimator`` is what the pure core receives."""

    profile: str = "default"
    estimator: EstimatorParams = DEFAULT
    can: CanConfig = field(default_factory=CanConfig)
    inputs: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_INPUTS))
    wheels: dict[str, WheelConfig] = field(default_factory=_default_wheels)
    output: OutputConfig = field(default_factory=OutputConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    source: str = "built-in defaults"
    base_dir: Path = DATA_DIR

    @property
    def resample(self) -> Literal["hold", "linear"]:
        """``can.resample`` with "auto" resolved: wheel speeds interpolated onto the tick
        for the default profile (a speed sample belongs to its frame's time, not the
        tick's: docs/method.md), held as the thesis holds them for its profile."""
        mode = self.can.resample
        if mode == "auto":
            return "hold" if self.profile == "thesis" else "linear"
        return mode

    def dbc_path(self) -> Path:
        """The (first) input DBC: relative to the config file's folder, then apest's data."""
        return self.dbc_paths()[0]

    def dbc_paths(self) -> tuple[Path, ...]:
        """Every input DBC, resolved as :meth:`dbc_path` resolves one."""
        if not self.can.dbc:
            return (BUILTIN_DBC,)
        return tuple(self._resolve(name) for name in self.can.dbc)

    def _resolve(self, name: str) -> Path:
        p = Path(name)
        if p.is_absolute():
            return p
        for base in (self.base_dir, DATA_DIR, Path.cwd()):
            if (base / p).exists():
                return base / p
        return self.base_dir / p


# -- generic typed overlay -------------------------------------------------------------


def _fmt(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return repr(value)


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is Literal:
        if value not in typing.get_args(tp):
            allowed = ", ".join(_fmt(a) for a in typing.get_args(tp))
            raise ConfigError(f"{key} = {_fmt(value)}: must be one of {allowed}")
        return value
    if origin is tuple:
        (item, _ellipsis) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(f"{key} = {_fmt(value)}: must be a list")
        return tuple(_coerce(item, v, key) for v in value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {_fmt(value)}: must be true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {_fmt(value)}: must be an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} = {_fmt(value)}: must be a number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {_fmt(value)}: must be a string")
        return value
    raise TypeError(f"unsupported config type {tp!r} for {key}")  # a bug, not user input


#: fields of the parameter classes that are not keys of the file (set from elsewhere)
_NOT_KEYS = frozenset({"wheels", "source", "base_dir"})


def _overlay(base: Any, table: Any, where: str, also: tuple[str, ...] = ()) -> Any:
    """``base`` (a dataclass instance) with the keys of ``table`` replaced, checked.
    ``also``: keys the table may hold that the caller reads itself (named as known)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where} = {_fmt(table)}: must be a table")
    hints = typing.get_type_hints(type(base))
    names = {f.name for f in dataclasses.fields(base)} - _NOT_KEYS
    changes: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{where}.{key}" if where else key
        if key not in names:
            known = ", ".join(sorted(names | set(also)))
            raise ConfigError(f"unknown key {full} (known: {known})")
        tp = hints[key]
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _overlay(current, value, full)
        else:
            changes[key] = _coerce(tp, value, full)
    return dataclasses.replace(base, **changes)


def _check(ok: bool, key: str, value: Any, why: str) -> None:
    if not ok:
        raise ConfigError(f"{key} = {_fmt(value)}: {why}")


def _validate(cfg: Config) -> None:
    e = cfg.estimator
    _check(0.001 <= e.dt <= 0.1, "estimator.dt", e.dt, "must be between 0.001 and 0.1 s")
    _check(e.stale_after_s >= e.dt, "estimator.stale_after_s", e.stale_after_s, "must be >= dt")
    d = e.derivative
    _check(1 <= d.h <= 1000, "estimator.derivative.h", d.h, "must be between 1 and 1000")
    _check(d.jerk_psd > 0, "estimator.derivative.jerk_psd", d.jerk_psd, "must be > 0")
    _check(
        d.speed_noise_kmh >= 0,
        "estimator.derivative.speed_noise_kmh",
        d.speed_noise_kmh,
        "must be >= 0",
    )
    _check(
        d.observer_memory_s > 0,
        "estimator.derivative.observer_memory_s",
        d.observer_memory_s,
        "must be > 0",
    )
    det = e.detector
    _check(det.cusum_k >= 0, "estimator.detector.cusum_k", det.cusum_k, "must be >= 0")
    _check(
        det.cusum_arl0 > 1, "estimator.detector.cusum_arl0", det.cusum_arl0, "must be > 1 sample"
    )
    _check(
        det.cusum_variance_factor > 0,
        "estimator.detector.cusum_variance_factor",
        det.cusum_variance_factor,
        "must be > 0",
    )
    on = e.onset
    _check(on.pre_s > 0, "estimator.onset.pre_s", on.pre_s, "must be > 0")
    _check(
        0.2 <= on.p_hi_bar <= 10,
        "estimator.onset.p_hi_bar",
        on.p_hi_bar,
        "must be between 0.2 and 10 bar",
    )
    _check(
        1 <= on.downsample <= 50,
        "estimator.onset.downsample",
        on.downsample,
        "must be between 1 and 50",
    )
    _check(
        0 < on.fine_step_bar <= on.coarse_step_bar,
        "estimator.onset.fine_step_bar",
        on.fine_step_bar,
        f"must be > 0 and <= coarse_step_bar ({on.coarse_step_bar})",
    )
    _check(on.sweeps >= 1, "estimator.onset.sweeps", on.sweeps, "must be >= 1")
    _check(on.min_above_s >= 0, "estimator.onset.min_above_s", on.min_above_s, "must be >= 0")
    _check(on.min_evidence >= 0, "estimator.onset.min_evidence", on.min_evidence, "must be >= 0")
    _check(
        on.variance_inflation > 0,
        "estimator.onset.variance_inflation",
        on.variance_inflation,
        "must be > 0",
    )
    _check(on.body_weight >= 0, "estimator.onset.body_weight", on.body_weight, "must be >= 0")
    _check(
        0 <= on.cg_height_over_wheelbase < 1,
        "estimator.onset.cg_height_over_wheelbase",
        on.cg_height_over_wheelbase,
        "must be >= 0 and < 1",
    )
    _check(
        0.1 <= on.front_axle_share <= 0.9,
        "estimator.onset.front_axle_share",
        on.front_axle_share,
        "must be between 0.1 and 0.9",
    )
    _check(
        0 <= on.lag_probe_s <= 0.1,
        "estimator.onset.lag_probe_s",
        on.lag_probe_s,
        "must be between 0 (lags not learned) and 0.1 s",
    )
    _check(
        0 < on.lag_max_s <= 0.5, "estimator.onset.lag_max_s", on.lag_max_s, "must be in (0, 0.5] s"
    )
    _check(on.lag_prior_s > 0, "estimator.onset.lag_prior_s", on.lag_prior_s, "must be > 0")
    _check(0 < on.lag_memory <= 1, "estimator.onset.lag_memory", on.lag_memory, "must be in (0, 1]")
    _check(
        0 <= on.lag_dead_zone_s < on.lag_max_s,
        "estimator.onset.lag_dead_zone_s",
        on.lag_dead_zone_s,
        f"must be >= 0 and < lag_max_s ({on.lag_max_s})",
    )
    _check(
        0 <= on.min_window_s <= 10,
        "estimator.onset.min_window_s",
        on.min_window_s,
        "must be between 0 (the window ends at p_hi_bar) and 10 s",
    )
    _check(
        on.buffer_s > on.pre_s,
        "estimator.onset.buffer_s",
        on.buffer_s,
        f"must be longer than pre_s ({on.pre_s})",
    )
    r = e.reference
    _check(r.window >= 2, "estimator.reference.window", r.window, "must be >= 2")
    _check(
        1 <= r.min_samples <= r.window,
        "estimator.reference.min_samples",
        r.min_samples,
        f"must be between 1 and the window ({r.window})",
    )
    _check(r.min_std > 0, "estimator.reference.min_std", r.min_std, "must be > 0")
    for rule in e.weco.rules:
        _check(
            rule in (1, 2, 3, 4),
            "estimator.weco.rules",
            list(e.weco.rules),
            "each rule must be 1, 2, 3 or 4",
        )
    _check(bool(e.weco.rules), "estimator.weco.rules", [], "must name at least one rule")
    ev = e.event
    _check(
        ev.pressure_threshold_bar >= 0,
        "estimator.event.pressure_threshold_bar",
        ev.pressure_threshold_bar,
        "must be >= 0",
    )
    _check(
        0 <= ev.speed_min_kmh < ev.speed_max_kmh,
        "estimator.event.speed_min_kmh",
        ev.speed_min_kmh,
        f"must be >= 0 and below speed_max_kmh ({ev.speed_max_kmh})",
    )
    _check(
        ev.turning_max_ratio > 0,
        "estimator.event.turning_max_ratio",
        ev.turning_max_ratio,
        "must be > 0",
    )
    _check(
        ev.accelerator_max_pct >= 0,
        "estimator.event.accelerator_max_pct",
        ev.accelerator_max_pct,
        "must be >= 0 (a negative limit would reject every event)",
    )
    _check(
        not ev.require_clutch_open or bool(cfg.inputs.get("clutch_open")),
        "estimator.event.require_clutch_open",
        ev.require_clutch_open,
        "needs inputs.clutch_open to name a signal",
    )
    f = e.filter
    _check(0 < f.kd <= 1, "estimator.filter.kd", f.kd, "must be in (0, 1]")
    _check(
        0 <= f.initial_bar <= 10,
        "estimator.filter.initial_bar",
        f.initial_bar,
        "must be between 0 and 10 bar",
    )
    _check(
        f.initial_spread_bar > 0,
        "estimator.filter.initial_spread_bar",
        f.initial_spread_bar,
        "must be > 0",
    )
    _check(
        f.min_valid_observations >= 1,
        "estimator.filter.min_valid_observations",
        f.min_valid_observations,
        "must be >= 1",
    )
    _check(
        0 <= f.plausible_min_bar < f.plausible_max_bar,
        "estimator.filter.plausible_min_bar",
        f.plausible_min_bar,
        f"must be >= 0 and below plausible_max_bar ({f.plausible_max_bar})",
    )
    _check(f.fault_after >= 1, "estimator.filter.fault_after", f.fault_after, "must be >= 1")
    _check(
        f.process_noise_bar >= 0,
        "estimator.filter.process_noise_bar",
        f.process_noise_bar,
        "must be >= 0",
    )
    _check(f.gate_sigma > 0, "estimator.filter.gate_sigma", f.gate_sigma, "must be > 0")
    for key, value in (
        ("change_threshold", f.change_threshold),
        ("steady_threshold", f.steady_threshold),
    ):
        _check(
            0 < value <= 100,
            f"estimator.filter.{key}",
            value,
            "must be in (0, 100] nats of evidence",
        )
    _check(
        f.min_observation_std_bar > 0,
        "estimator.filter.min_observation_std_bar",
        f.min_observation_std_bar,
        "must be > 0",
    )
    c = cfg.can
    for name in c.dbc:
        _check(bool(name.strip()), "can.dbc", list(c.dbc), "each entry must name a file")
    _check(
        -1 <= c.source_address <= 253,
        "can.source_address",
        c.source_address,
        "must be -1 (any) or 0..253",
    )
    _check(
        0.005 <= c.resample_delay_s <= 0.5,
        "can.resample_delay_s",
        c.resample_delay_s,
        "must be between 0.005 and 0.5 s (a little over the slowest wheel speed's period)",
    )
    _check(
        math.isfinite(c.lock_offset_s) and 0.0 <= c.lock_offset_s < 0.5 * cfg.estimator.dt,
        "can.lock_offset_s",
        c.lock_offset_s,
        f"must be >= 0 and less than half the tick period ({0.5 * cfg.estimator.dt:g} s)",
    )
    _check(0 <= c.output_priority <= 7, "can.output_priority", c.output_priority, "must be 0..7")
    _check(
        0 <= c.output_source_address <= 253,
        "can.output_source_address",
        c.output_source_address,
        "must be 0..253",
    )
    o = cfg.output
    _check(
        0 < o.estimate_rate_hz <= 100,
        "output.estimate_rate_hz",
        o.estimate_rate_hz,
        "must be in (0, 100]",
    )
    _check(
        0 < o.status_rate_hz <= 100,
        "output.status_rate_hz",
        o.status_rate_hz,
        "must be in (0, 100]",
    )
    _check(
        cfg.daemon.save_interval_s > 0,
        "daemon.save_interval_s",
        cfg.daemon.save_interval_s,
        "must be > 0",
    )
    for name, ref in cfg.inputs.items():
        _check(
            name in VEHICLE_INPUTS,
            f"inputs.{name}",
            ref,
            f"unknown input (known: {', '.join(VEHICLE_INPUTS)})",
        )
        _check(
            ref == "" or ref.count(".") == 1,
            f"inputs.{name}",
            ref,
            'must be "Message.Signal" or ""',
        )
    _check(bool(cfg.wheels), "wheels", {}, "at least one wheel is needed")
    for w, wc in cfg.wheels.items():
        for key in ("speed", "pressure"):
            ref = getattr(wc, key)
            _check(ref.count(".") == 1, f"wheels.{w}.{key}", ref, 'must be "Message.Signal"')
        _check(
            wc.axle >= 1,
            f"wheels.{w}.axle",
            wc.axle,
            "must be >= 1 (axles numbered from the front)",
        )
        units: tuple[tuple[Literal["speed", "pressure"], str, dict[str, float]], ...] = (
            ("speed", wc.speed_unit, SPEED_UNITS),
            ("pressure", wc.pressure_unit, PRESSURE_UNITS),
        )
        for kind, unit, table in units:
            _check(
                not unit or unit_factor(kind, unit) is not None,
                f"wheels.{w}.{kind}_unit",
                unit,
                f"unknown {kind} unit (known: {', '.join(table)})",
            )


def _check_profile(value: Any, key: str | None) -> str:
    """``key`` names the config key; None means the ``profile`` argument."""
    if value not in PROFILES:
        allowed = ", ".join(map(_fmt, PROFILES))
        where = f"{key} = {_fmt(value)}" if key else f"profile {_fmt(value)}"
        raise ConfigError(f"{where}: must be one of {allowed}")
    return str(value)


def _apply(cfg: Config, doc: dict[str, Any], source: str, base_dir: Path) -> Config:
    """Overlay one TOML document (a preset or the user's file) on ``cfg``."""
    doc = dict(doc)
    doc.pop("preset", None)
    changes: dict[str, Any] = {"source": source, "base_dir": base_dir}
    est = doc.pop("estimator", None)
    if est is not None:
        if isinstance(est, dict):
            est = {k: v for k, v in est.items() if k != "profile"}  # chosen before the layers
        changes["estimator"] = _overlay(cfg.estimator, est, "estimator", also=("profile",))
    can = doc.get("can")
    if isinstance(can, dict) and isinstance(can.get("dbc"), str):  # one file, or "" = built-in
        doc["can"] = dict(can, dbc=[can["dbc"]] if can["dbc"] else [])
    for section in ("can", "output", "daemon"):
        if section in doc:
            changes[section] = _overlay(getattr(cfg, section), doc.pop(section), section)
    if "inputs" in doc:
        table = doc.pop("inputs")
        if not isinstance(table, dict):
            raise ConfigError(f"inputs = {_fmt(table)}: must be a table")
        inputs = dict(cfg.inputs)
        for k, v in table.items():
            inputs[k] = _coerce(str, v, f"inputs.{k}")
        changes["inputs"] = inputs
    if "wheels" in doc:
        table = doc.pop("wheels")
        if not isinstance(table, dict):
            raise ConfigError(f"wheels = {_fmt(table)}: must be a table of wheels")
        wheels: dict[str, WheelConfig] = {}
        for w, wt in table.items():
            if not isinstance(wt, dict):
                raise ConfigError(f"wheels.{w} = {_fmt(wt)}: must be a table")
            missing = [
                k
                for k in ("speed", "pressure", "axle", "side")
                if k not in wt and w not in cfg.wheels
            ]
            if missing:
                raise ConfigError(f"wheels.{w}: missing {', '.join(missing)}")
            base = cfg.wheels.get(w) or WheelConfig("", "", 1, "left")
            wheels[w] = _overlay(base, wt, f"wheels.{w}")
        changes["wheels"] = wheels
    if doc:
        key = next(iter(doc))
        known = "preset, estimator, can, inputs, wheels, output, daemon"
        raise ConfigError(f"unknown key {key} (known: {known})")
    cfg = dataclasses.replace(cfg, **changes)
    specs = tuple(WheelSpec(n, w.axle, w.side, w.driven) for n, w in cfg.wheels.items())
    return dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, wheels=specs))


def _parse(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None


def parse_config(
    text: str, *, source: str = "<string>", base_dir: Path | None = None, profile: str | None = None
) -> Config:
    """Build a :class:`Config` from TOML text (see :func:`load_config`).

    The profile (``profile`` if given, else the file's or the preset's
    ``estimator.profile``, else ``default``) sets the estimator's starting values;
    the preset's keys, then the file's, are overlaid on it.
    """
    doc = _parse(text, source)
    layers: list[tuple[dict[str, Any], str, Path]] = []
    preset = doc.get("preset")
    if preset is not None:
        names = sorted(p.stem for p in PRESET_DIR.glob("*.toml")) if PRESET_DIR.is_dir() else []
        if preset not in names:
            have = ", ".join(names) or "none"
            raise ConfigError(f"preset = {_fmt(preset)}: no such preset (have: {have})")
        ppath = PRESET_DIR / f"{preset}.toml"
        layers.append((_parse(ppath.read_text(encoding="utf-8"), str(ppath)), str(ppath), DATA_DIR))
    layers.append((doc, source, base_dir or Path.cwd()))
    # the profile argument wins; else the last layer that names one; else "default"
    chosen = None if profile is None else _check_profile(profile, None)
    for layer, _src, _dir in layers:
        est = layer.get("estimator")
        if profile is None and isinstance(est, dict) and "profile" in est:
            chosen = _check_profile(est["profile"], "estimator.profile")
    chosen = chosen or "default"
    cfg = Config(profile=chosen, estimator=PROFILES[chosen])
    for layer, src, folder in layers:
        cfg = _apply(cfg, layer, src, folder)
    _validate(cfg)
    return cfg


def with_lock_offset(cfg: Config, seconds: float | None) -> Config:
    """``cfg`` with the tick rule's lock offset set from ``--lock-offset-ms`` (None: as is).

    >>> with_lock_offset(load_config(), 0.003).can.lock_offset_s
    0.003
    >>> with_lock_offset(load_config(), -0.05)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    apest.config.ConfigError: --lock-offset-ms -50: must be >= 0 and less than half ... (5 ms)
    """
    if seconds is None:
        return cfg
    half = 0.5 * cfg.estimator.dt
    if not (math.isfinite(seconds) and 0.0 <= seconds < half):
        ms = f"{seconds * 1e3:g}"
        raise ConfigError(
            f"--lock-offset-ms {ms}: must be >= 0 and less than half the tick period "
            f"({half * 1e3:g} ms)"
        )
    return dataclasses.replace(cfg, can=dataclasses.replace(cfg.can, lock_offset_s=seconds))


def load_config(path: str | Path | None = None, *, profile: str | None = None) -> Config:
    """Load a TOML file over the defaults (``None``: built-in defaults).

    ``profile`` (``"default"`` or ``"thesis"``) overrides the file's
    ``estimator.profile``; the file's other estimator keys still apply.
    """
    if path is None:
        return parse_config("", source="built-in defaults", base_dir=DATA_DIR, profile=profile)
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config {p}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"cannot read config {p}: not UTF-8 text") from None
    return parse_config(text, source=str(p), base_dir=p.resolve().parent, profile=profile)
