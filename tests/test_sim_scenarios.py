"""Scenarios: the built-in set, custom TOML files, and what each run's truth holds."""

from __future__ import annotations

from pathlib import Path

import pytest

from apest.sim.loop import simulate
from apest.sim.scenarios import WHEELS, ScenarioError, builtin_names, load_scenario
from apest.sim.truth import build_truth

REQUIRED = (
    "single_wheel",
    "all_wheels_flat",
    "hilly_engine_brake",
    "coarse_pressure",
    "no_braking",
    "retarder_abs",
)


def test_required_scenarios_are_shipped() -> None:
    names = builtin_names()
    for name in REQUIRED:
        assert name in names
        sc = load_scenario(name)
        assert sc.name == name
        assert 1200.0 <= sc.duration_s <= 1800.0
    assert load_scenario("coarse_pressure").pressure_step_bar == 0.1
    assert load_scenario("single_wheel").pressure_step_bar == 0.05


@pytest.mark.parametrize(
    "name", [n for n in REQUIRED if n != "no_braking"] + ["test_modes", "road_realistic"]
)
def test_enough_brake_events_per_run(name: str) -> None:
    # 300 s is a fifth of a default run: 7 events here means 35 in the default run
    truth = build_truth(simulate(load_scenario(name), seed=1, duration_s=300.0))
    events = truth["events"]
    assert len(events) >= 7
    for e in events:
        assert e["t_start"] < e["t_end"]
        assert set(e["onset_t"]) <= set(e["wheels"])
        for t in e["onset_t"].values():
            assert e["t_start"] <= t <= e["t_end"]
        assert e["must_reject"] == (e["reject_reason"] is not None)
    pa = [truth["wheels"][w]["application_pressure_bar"] for w in ("FL", "FR", "RL", "RR")]
    assert all(0.30 <= p <= 0.60 for p in pa) and len(set(pa)) == 4


def test_single_wheel_rotates_one_wheel_per_event() -> None:
    events = build_truth(simulate(load_scenario("single_wheel"), 2, 300.0))["events"]
    wheels = [e["wheels"] for e in events]
    assert all(len(w) == 1 for w in wheels)
    assert [w[0] for w in wheels[:4]] == ["FL", "FR", "RL", "RR"]
    assert not any(e["must_reject"] for e in events)


def test_retarder_abs_has_both_kinds_to_reject() -> None:
    truth = build_truth(simulate(load_scenario("retarder_abs"), seed=3, duration_s=600.0))
    reasons = [e["reject_reason"] for e in truth["events"]]
    assert reasons.count("abs") >= 2 and reasons.count("retarder") >= 2
    assert reasons.count(None) >= 5
    kinds = {e["kind"] for e in truth["episodes"]}
    assert {"abs", "retarder"} <= kinds


def test_hilly_has_turning_events_and_no_braking_has_none() -> None:
    run = simulate(load_scenario("hilly_engine_brake"), seed=1, duration_s=900.0)
    hilly = build_truth(run)
    turns = [e for e in hilly["events"] if e["reject_reason"] == "turning"]
    assert turns
    for e in turns:  # a real junction: slow, and left/right speeds 2 % apart or more
        assert e["speed_kmh"] < 50.0
        k = round((e["t_end"] - 1_700_000_000.0) / 0.01)
        assert abs(run.curvature[k]) * run.truck.track_m > 0.02
    assert not any(e["clutch_open"] for e in hilly["events"])
    quiet = build_truth(simulate(load_scenario("no_braking"), seed=1, duration_s=300.0))
    assert quiet["events"] == []
    assert len(quiet["touches"]) >= 5
    low = min(w["application_pressure_bar"] for w in quiet["wheels"].values())
    assert all(t["peak_pressure_bar"] < low for t in quiet["touches"])


def test_custom_toml_with_fixed_pressures(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        """
[scenario]
name = "mine"
duration_s = 100
pressure_step_bar = 0.02
[brakes]
application_pressure_bar = { FL = 0.31, FR = 0.42, RL = 0.53, RR = 0.44 }
[vehicle]
mass_kg = 20000
[driver]
modes = { one_axle = 1.0 }
"""
    )
    sc = load_scenario(str(path))
    truth = build_truth(simulate(sc, seed=9))
    assert truth["scenario"] == "mine" and truth["duration_s"] == 100.0
    assert truth["pressure_step_bar"] == 0.02
    assert truth["wheels"]["RL"]["application_pressure_bar"] == 0.53
    assert truth["vehicle"]["mass_kg"] == 20000.0
    assert all(len(e["wheels"]) == 2 for e in truth["events"])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[vehicle]\nmass = 3\n", "unknown key 'mass'"),
        ("[vehicle]\nmass_kg = [3, 1]\n", "low <= high"),
        ("[driver]\nmodes = { two_wheels = 1 }\n", "two_wheels"),
        ("[events]\nnormal = 0\n", "at least one weight"),
        ("[nonsense]\n", "unknown table"),
        ("[scenario]\npressure_step_bar = 0\n", "pressure_step_bar"),
        ("[brakes]\nknee_bar = 0.05\nknee_width_bar = 0.05\n", "not both"),
        ("[brakes]\nknee_shape = 'cubic'\n", "'cubic' \\(known: quadratic, softplus\\)"),
        ("[bus]\nshuffle = 1\n", "shuffle: expected true or false"),
        ("[bus]\nloss_fraction = [0.1, 0.9]\n", "loss_fraction: at most 0.5"),
        ("[bus]\njitter_s = -1\n", "jitter_s: expected a number >= 0"),
        ("[pressure_sensor]\nquantizer = 'ceil'\n", "quantizer: 'ceil'"),
        ("[wheel_sensor]\nfilter_order = 5\n", "1, 2, 3 or 4"),
        ("[wheel_sensor]\nteeth = 3\n", "teeth: expected 0 \\(off\\) or 8 to 500"),
        ("[drift]\nwheel = 'XL'\n", "wheel: 'XL'"),
        ("[driver]\nramp_scale = 'log'\nramp_bar_per_s = [0, 3]\n", "log scale"),
        ("[load_change]\nspeed = 3\n", "\\[load_change\\] unknown key 'speed'"),
    ],
)
def test_bad_scenarios_name_the_problem(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(str(path))


CHAIN = (
    "realistic_chain",
    "drifting_brake",
    "load_change",
    "chain_wheel_sensor",
    "chain_pressure_sensor",
    "chain_brake_torque",
    "chain_rates",
    "chain_bus",
)


@pytest.mark.parametrize("name", CHAIN)
def test_chain_scenarios_are_shipped_and_brake(name: str) -> None:
    assert name in builtin_names()
    sc = load_scenario(name)
    assert sc.name == name and 600.0 <= sc.duration_s <= 3600.0
    run = simulate(sc, seed=1, duration_s=300.0)
    truth = build_truth(run)
    assert len(truth["events"]) >= 7
    for e in truth["events"]:
        assert e["t_start"] < e["t_end"] and not e["must_reject"]
        assert set(e["onset_t"]) == set(e["wheels"]) == {"FL", "FR", "RL", "RR"}
        for t in e["onset_t"].values():
            assert e["t_start"] <= t <= e["t_end"]
    chamber = [truth["wheels"][w].get("chamber_application_pressure_bar") for w in WHEELS]
    physical = [run.truck.application_bar[i] for i in range(4)]
    assert all(0.30 <= p <= 0.60 for p in physical)
    assert all(
        c is None or abs(c - p) < 0.12 * 300 / 3600 + 1e-4
        for c, p in zip(chamber, physical, strict=True)
    )
