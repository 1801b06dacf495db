"""Typed TOML configuration: defaults, profiles, every key checked with a named error."""

from __future__ import annotations

from pathlib import Path

import pytest

from apest.config import (
    BUILTIN_DBC,
    DEFAULT,
    DEFAULT_INPUTS,
    PROFILES,
    THESIS,
    ConfigError,
    load_config,
    parse_config,
)
from apest.core.params import DEFAULT_WHEELS, EstimatorParams, WheelSpec


def _error(text: str) -> str:
    with pytest.raises(ConfigError) as info:
        parse_config(text)
    return str(info.value)


# -- defaults and profiles -------------------------------------------------------------


def test_builtin_defaults() -> None:
    cfg = load_config()
    assert cfg.profile == "default"
    assert cfg.estimator.wheels == DEFAULT_WHEELS
    assert cfg.inputs == DEFAULT_INPUTS
    assert list(cfg.wheels) == ["FL", "FR", "RL", "RR"]
    assert cfg.wheels["RR"].speed == "EBS_WheelSpeeds.WheelSpeedRR"
    assert cfg.wheels["RR"].pressure == "EBS_BrakePressures.BrakePressureRR"
    assert (cfg.wheels["RR"].axle, cfg.wheels["RR"].side) == (2, "right")
    assert cfg.dbc_path() == BUILTIN_DBC
    assert cfg.can.match == "id"
    assert cfg.output.estimate_rate_hz == 10.0
    assert cfg.output.status_rate_hz == 1.0
    assert parse_config("") == parse_config("", source="<string>", base_dir=Path.cwd())


def test_default_profile_values() -> None:
    e = load_config(profile="default").estimator
    assert e == DEFAULT
    assert (e.dt, e.derivative.h, e.derivative.use_timestamps) == (0.01, 50, True)
    assert (e.reference.window, e.reference.min_samples) == (200, 100)
    assert (e.weco.rules, e.weco.side) == ((1, 3), "lower")
    assert e.event.vehicle_braking_freezes_reference is True
    assert e.filter.kd == 0.2


def test_default_profile_averages_and_models_the_force_lag() -> None:
    # the change-aware filter, the force's lag and a window of at least 0.8 s
    e = load_config(profile="default").estimator
    assert (e.filter.kind, e.filter.process_noise_bar) == ("change", 0.003)
    assert (e.filter.change_threshold, e.filter.steady_threshold) == (6.0, 3.0)
    assert (e.onset.lag_model, e.onset.min_window_s, e.onset.lag_dead_zone_s) == (
        "force",
        0.8,
        0.0,
    )
    # the thesis profile keeps ch. 8's fixed kd and the observation at the deviation
    t = load_config(profile="thesis").estimator
    assert (t.filter.kind, t.onset.method, t.onset.min_window_s) == ("fixed", "deviation", 0.0)
    cfg = parse_config(
        '[estimator.filter]\nkind = "variance"\nchange_threshold = 4\n'
        '[estimator.onset]\nlag_model = "delay"\nmin_window_s = 0\n'
    )
    assert cfg.estimator.filter.kind == "variance"
    assert cfg.estimator.filter.change_threshold == 4.0
    assert (cfg.estimator.onset.lag_model, cfg.estimator.onset.min_window_s) == ("delay", 0.0)


def test_bug_no_profile_given_is_not_the_default_profile() -> None:
    # BUG (config.py): without a file and without --profile, load_config() reports
    # profile "default" but builds the estimator from the core's plain
    # EstimatorParams() (weco.side "both", no reference freezing), not from
    # PROFILES["default"]; so `apest replay LOG` does not run the default profile.
    implicit = load_config()
    assert implicit.profile == "default"
    assert implicit.estimator == DEFAULT
    assert parse_config("").estimator == load_config(profile="default").estimator
    assert parse_config("[estimator.filter]\nkd = 0.3\n").estimator.weco.side == "lower"


def test_thesis_profile_values() -> None:
    for cfg in (load_config(profile="thesis"), parse_config('[estimator]\nprofile = "thesis"\n')):
        e = cfg.estimator
        assert cfg.profile == "thesis"
        assert e.derivative.h == 50  # eq. 36
        assert e.derivative.use_timestamps is False  # the plain 2 h dt divisor
        assert (e.reference.window, e.reference.min_samples) == (200, 100)
        assert e.weco.rules == (1, 3)  # the modified set, ch. 7.3.3
        assert e.weco.side == "both"
        assert e.event.vehicle_braking_freezes_reference is False
        assert e.filter.kd == 0.2
        assert (e.filter.plausible_min_bar, e.filter.plausible_max_bar) == (0.0, 10.0)
        assert e == THESIS
    assert set(PROFILES) == {"default", "thesis"}


def test_profile_argument_overrides_the_file_but_keeps_its_other_keys(tmp_path: Path) -> None:
    p = tmp_path / "apest.toml"
    p.write_text('[estimator]\nprofile = "default"\n[estimator.filter]\nkd = 0.5\n')
    cfg = load_config(p, profile="thesis")
    assert cfg.profile == "thesis"
    assert cfg.estimator.weco.side == "both"
    assert cfg.estimator.filter.kd == 0.5
    assert cfg.source == str(p)


def test_file_keys_apply_over_the_profile() -> None:
    cfg = parse_config('[estimator]\nprofile = "thesis"\n[estimator.weco]\nrules = [1, 2, 3, 4]\n')
    assert cfg.estimator.weco.rules == (1, 2, 3, 4)
    assert cfg.estimator.derivative.use_timestamps is False


def test_values_are_coerced_to_their_types() -> None:
    cfg = parse_config("[estimator]\ndt = 0.02\nstale_after_s = 1\n[estimator.filter]\nkd = 1\n")
    assert cfg.estimator.stale_after_s == 1.0 and isinstance(cfg.estimator.stale_after_s, float)
    assert isinstance(cfg.estimator.filter.kd, float)
    assert cfg.estimator.dt == 0.02


# -- unknown keys at every level -------------------------------------------------------


@pytest.mark.parametrize(
    "text,key",
    [
        ("colour = 1\n", "colour"),
        ("[estimator]\ncolour = 1\n", "estimator.colour"),
        ("[estimator]\nwheels = []\n", "estimator.wheels"),
        ("[estimator.derivative]\ncolour = 1\n", "estimator.derivative.colour"),
        ("[estimator.reference]\ncolour = 1\n", "estimator.reference.colour"),
        ("[estimator.weco]\ncolour = 1\n", "estimator.weco.colour"),
        ("[estimator.event]\ncolour = 1\n", "estimator.event.colour"),
        ("[estimator.filter]\ncolour = 1\n", "estimator.filter.colour"),
        ("[can]\ncolour = 1\n", "can.colour"),
        ("[output]\ncolour = 1\n", "output.colour"),
        ("[daemon]\ncolour = 1\n", "daemon.colour"),
        ("[wheels.FL]\ncolour = 1\n", "wheels.FL.colour"),
        ('[inputs]\ncolour = "A.B"\n', "inputs.colour"),
    ],
)
def test_unknown_key_is_named(text: str, key: str) -> None:
    msg = _error(text)
    assert key in msg
    assert "unknown" in msg


@pytest.mark.parametrize(
    ("text", "known"),
    [
        # profile is read before the layers, but it is a key of the table all the same
        ('[estimator]\nprofle = "thesis"\n', "profile"),
        ("[estimator]\ncolour = 1\n", "stale_after_s"),
        ("[wheels.FL]\ncolour = 1\n", "speed"),
    ],
)
def test_the_known_keys_are_the_keys_of_the_file(text: str, known: str) -> None:
    names = _error(text).split("(known: ")[1].rstrip(")").split(", ")
    assert known in names
    assert not {"wheels", "source", "base_dir"} & set(names)  # fields no file sets


# -- bad values: wrong type and out of range -------------------------------------------


@pytest.mark.parametrize(
    "text,expected",
    [
        # wrong type
        ('[estimator]\ndt = "fast"\n', 'estimator.dt = "fast"'),
        ("[estimator.derivative]\nh = 2.5\n", "estimator.derivative.h = 2.5"),
        ("[estimator.derivative]\nh = true\n", "estimator.derivative.h = true"),
        ("[estimator.derivative]\nuse_timestamps = 1\n", "estimator.derivative.use_timestamps = 1"),
        ("[estimator.weco]\nrules = 3\n", "estimator.weco.rules = 3"),
        ('[estimator.weco]\nrules = ["1"]\n', 'estimator.weco.rules = "1"'),
        ('[estimator.filter]\nkd = "0.2"\n', 'estimator.filter.kd = "0.2"'),
        ("[can]\nmatch = 1\n", "can.match = 1"),
        ('[can]\nsource_address = "0x0B"\n', 'can.source_address = "0x0B"'),
        ("[inputs]\nabs_active = 3\n", "inputs.abs_active = 3"),
        ('[wheels.FL]\naxle = "1"\n', 'wheels.FL.axle = "1"'),
        ("estimator = 3\n", "estimator = 3"),
        ("can = 3\n", "can = 3"),
        ("[estimator]\nweco = 1\n", "estimator.weco = 1"),
        # not one of the allowed values
        ('[estimator.weco]\nside = "upper"\n', 'estimator.weco.side = "upper"'),
        ('[can]\nmatch = "name"\n', 'can.match = "name"'),
        ('[wheels.FL]\nside = "middle"\n', 'wheels.FL.side = "middle"'),
        ('[estimator]\nprofile = "fast"\n', 'estimator.profile = "fast"'),
        # out of range
        ("[estimator]\ndt = 0.5\n", "estimator.dt = 0.5"),
        ("[estimator]\nstale_after_s = 0.001\n", "estimator.stale_after_s = 0.001"),
        ("[estimator.derivative]\nh = 0\n", "estimator.derivative.h = 0"),
        ("[estimator.derivative]\nh = 1001\n", "estimator.derivative.h = 1001"),
        ("[estimator.reference]\nwindow = 1\n", "estimator.reference.window = 1"),
        ("[estimator.reference]\nmin_samples = 201\n", "estimator.reference.min_samples = 201"),
        ("[estimator.reference]\nmin_samples = 0\n", "estimator.reference.min_samples = 0"),
        ("[estimator.reference]\nmin_std = 0.0\n", "estimator.reference.min_std = 0.0"),
        ("[estimator.weco]\nrules = [1, 5]\n", "estimator.weco.rules = [1, 5]"),
        ("[estimator.weco]\nrules = []\n", "estimator.weco.rules = []"),
        (
            "[estimator.event]\npressure_threshold_bar = -0.1\n",
            "estimator.event.pressure_threshold_bar = -0.1",
        ),
        ("[estimator.event]\nspeed_min_kmh = 120.0\n", "estimator.event.speed_min_kmh = 120.0"),
        ("[estimator.event]\nturning_max_ratio = 0.0\n", "estimator.event.turning_max_ratio = 0.0"),
        ("[estimator.filter]\nkd = 1.5\n", "estimator.filter.kd = 1.5"),
        ("[estimator.filter]\nkd = 0.0\n", "estimator.filter.kd = 0.0"),
        ("[estimator.filter]\ninitial_bar = 11.0\n", "estimator.filter.initial_bar = 11.0"),
        (
            "[estimator.filter]\ninitial_spread_bar = 0.0\n",
            "estimator.filter.initial_spread_bar = 0.0",
        ),
        (
            "[estimator.filter]\nmin_valid_observations = 0\n",
            "estimator.filter.min_valid_observations = 0",
        ),
        (
            "[estimator.filter]\nplausible_min_bar = 2.0\n",
            "estimator.filter.plausible_min_bar = 2.0",
        ),
        ("[estimator.filter]\nfault_after = 0\n", "estimator.filter.fault_after = 0"),
        ('[estimator.filter]\nkind = "imm"\n', 'estimator.filter.kind = "imm"'),
        (
            "[estimator.filter]\nchange_threshold = 0.0\n",
            "estimator.filter.change_threshold = 0.0",
        ),
        (
            "[estimator.filter]\nsteady_threshold = -1.0\n",
            "estimator.filter.steady_threshold = -1.0",
        ),
        (
            "[estimator.filter]\nchange_threshold = 1000.0\n",
            "estimator.filter.change_threshold = 1000.0",
        ),
        ('[estimator.onset]\nlag_model = "pure"\n', 'estimator.onset.lag_model = "pure"'),
        ("[estimator.onset]\nmin_window_s = -0.1\n", "estimator.onset.min_window_s = -0.1"),
        ("[estimator.onset]\nmin_window_s = 11.0\n", "estimator.onset.min_window_s = 11.0"),
        ("[can]\nsource_address = 254\n", "can.source_address = 254"),
        ("[can]\nsource_address = -2\n", "can.source_address = -2"),
        ("[can]\noutput_priority = 8\n", "can.output_priority = 8"),
        ("[can]\noutput_source_address = 255\n", "can.output_source_address = 255"),
        ("[output]\nestimate_rate_hz = 0.0\n", "output.estimate_rate_hz = 0.0"),
        ("[output]\nstatus_rate_hz = 101.0\n", "output.status_rate_hz = 101.0"),
        ("[daemon]\nsave_interval_s = -1.0\n", "daemon.save_interval_s = -1.0"),
        ('[inputs]\nabs_active = "AbsActive"\n', 'inputs.abs_active = "AbsActive"'),
        ('[wheels.FL]\nspeed = "WheelSpeedFL"\n', 'wheels.FL.speed = "WheelSpeedFL"'),
        ("[wheels.FL]\naxle = 0\n", "wheels.FL.axle = 0"),
    ],
)
def test_bad_value_names_key_and_value(text: str, expected: str) -> None:
    assert expected in _error(text)


def test_docstring_example_message() -> None:
    assert _error("[estimator.weco]\nrules = [1, 5]\n") == (
        "estimator.weco.rules = [1, 5]: each rule must be 1, 2, 3 or 4"
    )


def test_bad_profile_argument() -> None:
    with pytest.raises(ConfigError, match='profile "fast"'):
        load_config(profile="fast")


def test_invalid_toml() -> None:
    msg = _error("[estimator\n")
    assert "<string>" in msg and "not valid TOML" in msg


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "missing.toml")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(binary)


# -- presets ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text,expected",
    [
        ('preset = "no-such-preset"\n', 'preset = "no-such-preset": no such preset'),
        ("preset = 3\n", "preset = 3: no such preset"),
        ('preset = "../config"\n', 'preset = "../config": no such preset'),
    ],
)
def test_preset_errors(text: str, expected: str) -> None:
    msg = _error(text)
    assert expected in msg
    assert "(have: " in msg


# -- wheels ----------------------------------------------------------------------------


SIX_WHEELS = """
[wheels.FL]
[wheels.FR]
[wheels.ML]
speed = "EBS_WheelSpeeds.WheelSpeedRL"
pressure = "EBS_BrakePressures.BrakePressureRL"
axle = 2
side = "left"
[wheels.MR]
speed = "EBS_WheelSpeeds.WheelSpeedRR"
pressure = "EBS_BrakePressures.BrakePressureRR"
axle = 2
side = "right"
[wheels.RL]
axle = 3
[wheels.RR]
axle = 3
"""


def test_wheels_table_replaces_the_wheel_set() -> None:
    cfg = parse_config(SIX_WHEELS)
    assert list(cfg.wheels) == ["FL", "FR", "ML", "MR", "RL", "RR"]
    assert cfg.estimator.wheels == (
        WheelSpec("FL", 1, "left"),
        WheelSpec("FR", 1, "right"),
        WheelSpec("ML", 2, "left"),
        WheelSpec("MR", 2, "right"),
        # known wheels keep their defaults for the keys not given, driven included
        WheelSpec("RL", 3, "left", driven=True),
        WheelSpec("RR", 3, "right", driven=True),
    )
    # known wheels keep their defaults for the keys not given
    assert cfg.wheels["RL"].speed == "EBS_WheelSpeeds.WheelSpeedRL"
    assert cfg.wheels["ML"].pressure == "EBS_BrakePressures.BrakePressureRL"


def test_wheel_specs_survive_a_profile_switch() -> None:
    cfg = parse_config('[estimator]\nprofile = "thesis"\n' + SIX_WHEELS)
    assert [w.name for w in cfg.estimator.wheels] == ["FL", "FR", "ML", "MR", "RL", "RR"]
    cfg = parse_config(SIX_WHEELS, profile="thesis")
    assert [w.name for w in cfg.estimator.wheels] == ["FL", "FR", "ML", "MR", "RL", "RR"]
    assert cfg.estimator.weco.side == "both"


def test_new_wheel_must_give_every_key() -> None:
    msg = _error('[wheels.ML]\nspeed = "A.B"\n')
    assert msg == "wheels.ML: missing pressure, axle, side"


@pytest.mark.parametrize(
    "text,expected",
    [
        ("wheels = 3\n", "wheels = 3: must be a table"),
        ("[wheels]\nFL = 3\n", "wheels.FL = 3: must be a table"),
        ("wheels = {}\n", "at least one wheel"),
        ("inputs = 3\n", "inputs = 3: must be a table"),
    ],
)
def test_bad_tables(text: str, expected: str) -> None:
    assert expected in _error(text)


def test_input_can_be_switched_off() -> None:
    cfg = parse_config('[inputs]\nclutch_open = ""\n')
    assert cfg.inputs["clutch_open"] == ""
    assert cfg.inputs["abs_active"] == DEFAULT_INPUTS["abs_active"]


def test_dbc_path_relative_to_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "my.dbc").write_text('VERSION ""\n')
    p = tmp_path / "apest.toml"
    p.write_text('[can]\ndbc = "my.dbc"\n')
    assert load_config(p).dbc_path() == tmp_path / "my.dbc"


def test_estimator_params_defaults_match_the_default_profile_where_documented() -> None:
    # the core's plain defaults are what the default profile builds on
    assert EstimatorParams().derivative == DEFAULT.derivative
    assert EstimatorParams().weco.rules == DEFAULT.weco.rules


# -- any vehicle's bus ----------------------------------------------------------------


def test_dbc_may_be_one_file_a_list_or_the_builtin(tmp_path: Path) -> None:
    for name in ("a.dbc", "b.dbc"):
        (tmp_path / name).write_text('VERSION ""\n')
    p = tmp_path / "apest.toml"
    p.write_text('[can]\ndbc = "a.dbc"\n')
    assert load_config(p).dbc_paths() == (tmp_path / "a.dbc",)
    p.write_text('[can]\ndbc = ["a.dbc", "b.dbc"]\n')
    cfg = load_config(p)
    assert cfg.can.dbc == ("a.dbc", "b.dbc")
    assert cfg.dbc_paths() == (tmp_path / "a.dbc", tmp_path / "b.dbc")
    assert cfg.dbc_path() == tmp_path / "a.dbc"
    p.write_text('[can]\ndbc = ""\n')
    assert load_config(p).dbc_paths() == (BUILTIN_DBC,)
    assert _error('[can]\ndbc = ["a.dbc", " "]\n') == (
        'can.dbc = ["a.dbc", " "]: each entry must name a file'
    )
    assert _error("[can]\ndbc = 3\n") == "can.dbc = 3: must be a list"


@pytest.mark.parametrize(
    "text,expected",
    [
        (
            '[wheels.FL]\nspeed_unit = "furlong/fortnight"\n',
            'wheels.FL.speed_unit = "furlong/fortnight": unknown speed unit (known: km/h,',
        ),
        ('[wheels.RR]\npressure_unit = "atm"\n', 'wheels.RR.pressure_unit = "atm": unknown'),
        ('[can]\nsemantics = "canopen"\n', 'can.semantics = "canopen": must be one of'),
    ],
)
def test_units_and_semantics_are_checked(text: str, expected: str) -> None:
    assert _error(text).startswith(expected)


def test_units_are_matched_without_case_or_spaces() -> None:
    cfg = parse_config('[wheels.FL]\nspeed_unit = "KM / H"\npressure_unit = "kPa"\n')
    assert (cfg.wheels["FL"].speed_unit, cfg.wheels["FL"].pressure_unit) == ("KM / H", "kPa")


def test_several_wheels_may_share_one_pressure() -> None:
    text = "".join(
        f'[wheels.{w}]\npressure = "EBS_BrakePressures.BrakePressureFL"\n'
        for w in ("FL", "FR", "RL", "RR")
    )
    cfg = parse_config(text)
    assert {w.pressure for w in cfg.wheels.values()} == {"EBS_BrakePressures.BrakePressureFL"}
