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
from collections.abc import Callable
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
    ParamError,
    ReferenceParams,
    WecoParams,
    WheelSpec,
    require,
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

    def validate(self) -> None:
        """The own keys; ``lock_offset_s`` is bounded by the estimator's tick period, so
        :func:`_check_across_sections` checks it."""
        ok = all(name.strip() for name in self.dbc)
        require(ok, "dbc", self.dbc, "each entry must name a file")
        require(
            -1 <= self.source_address <= 253,
            "source_address",
            self.source_address,
            "must be -1 (any) or 0..253",
        )
        require(
            0.005 <= self.resample_delay_s <= 0.5,
            "resample_delay_s",
            self.resample_delay_s,
            "must be between 0.005 and 0.5 s (a little over the slowest wheel speed's period)",
        )
        require(
            0 <= self.output_priority <= 7, "output_priority", self.output_priority, "must be 0..7"
        )
        require(
            0 <= self.output_source_address <= 253,
            "output_source_address",
            self.output_source_address,
            "must be 0..253",
        )


@dataclass(frozen=True, slots=True)
class WheelConfig:
    speed: str
    pressure: str
    axle: int
    side: Literal["left", "right"]
    driven: bool = False
    speed_unit: str = ""  # "" = the DBC's unit
    pressure_unit: str = ""

    def validate(self) -> None:
        for key, ref in (("speed", self.speed), ("pressure", self.pressure)):
            require(ref.count(".") == 1, key, ref, 'must be "Message.Signal"')
        require(self.axle >= 1, "axle", self.axle, "must be >= 1 (axles numbered from the front)")
        units: tuple[tuple[Literal["speed", "pressure"], str, dict[str, float]], ...] = (
            ("speed", self.speed_unit, SPEED_UNITS),
            ("pressure", self.pressure_unit, PRESSURE_UNITS),
        )
        for kind, unit, table in units:
            require(
                not unit or unit_factor(kind, unit) is not None,
                f"{kind}_unit",
                unit,
                f"unknown {kind} unit (known: {', '.join(table)})",
            )


@dataclass(frozen=True, slots=True)
class OutputConfig:
    estimate_rate_hz: float = 10.0
    status_rate_hz: float = 1.0

    def validate(self) -> None:
        for key, rate in (
            ("estimate_rate_hz", self.estimate_rate_hz),
            ("status_rate_hz", self.status_rate_hz),
        ):
            require(0 < rate <= 100, key, rate, "must be in (0, 100]")


@dataclass(frozen=True, slots=True)
class DaemonConfig:
    state_dir: str = ""  # "" = $STATE_DIRECTORY, else /var/lib/apest
    save_interval_s: float = 60.0

    def validate(self) -> None:
        require(self.save_interval_s > 0, "save_interval_s", self.save_interval_s, "must be > 0")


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


def _validate_inputs(inputs: dict[str, str]) -> None:
    """The ``[inputs]`` table: known vehicle inputs, each naming a signal or none."""
    known = ", ".join(VEHICLE_INPUTS)
    for name, ref in inputs.items():
        require(name in VEHICLE_INPUTS, name, ref, f"unknown input (known: {known})")
        require(ref == "" or ref.count(".") == 1, name, ref, 'must be "Message.Signal" or ""')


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


def _section(where: str, validate: Callable[[], None]) -> None:
    """Run a section's own checks, a bad value reported under its TOML key ``where.field``."""
    try:
        validate()
    except ParamError as exc:
        raise ConfigError(f"{where}.{exc.field} = {_fmt(exc.value)}: {exc.why}") from None


def _lock_offset_ok(seconds: float, dt: float) -> bool:
    """The tick rule's lock offset: a tick runs before the next wheel-speed frame is due."""
    return math.isfinite(seconds) and 0.0 <= seconds < 0.5 * dt


def _check_across_sections(cfg: Config) -> None:
    """The checks of a key against another section's (no one class holds both)."""
    ev, can = cfg.estimator.event, cfg.can
    _check(
        not ev.require_clutch_open or bool(cfg.inputs.get("clutch_open")),
        "estimator.event.require_clutch_open",
        ev.require_clutch_open,
        "needs inputs.clutch_open to name a signal",
    )
    _check(
        _lock_offset_ok(can.lock_offset_s, cfg.estimator.dt),
        "can.lock_offset_s",
        can.lock_offset_s,
        f"must be >= 0 and less than half the tick period ({0.5 * cfg.estimator.dt:g} s)",
    )


def _validate(cfg: Config) -> None:
    """Each section checks its own keys (its class's ``validate``), then the pairs across."""
    _section("estimator", cfg.estimator.validate)
    _section("can", cfg.can.validate)
    _section("output", cfg.output.validate)
    _section("daemon", cfg.daemon.validate)
    _section("inputs", lambda: _validate_inputs(cfg.inputs))
    _check(bool(cfg.wheels), "wheels", {}, "at least one wheel is needed")
    for w, wc in cfg.wheels.items():
        _section(f"wheels.{w}", wc.validate)
    _check_across_sections(cfg)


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
    if not _lock_offset_ok(seconds, cfg.estimator.dt):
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
