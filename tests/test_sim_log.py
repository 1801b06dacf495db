"""The simulator's log: contract layout, decodable, deterministic, consistent with truth."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cantools
import numpy as np
import pytest

from apest.cli.simulate import register
from apest.io.frames import parse_line
from apest.sim.frames import INPUT_MESSAGES, packer
from apest.sim.logfile import log_lines
from apest.sim.loop import simulate
from apest.sim.output import write_outputs
from apest.sim.scenarios import WHEELS, load_scenario

DBC = Path(__file__).resolve().parents[1] / "dbc" / "apest.dbc"


@pytest.fixture(scope="module")
def db() -> cantools.database.Database:
    return cantools.database.load_file(str(DBC))


def test_packer_matches_cantools_encode(db: cantools.database.Database) -> None:
    rng = np.random.default_rng(0)
    for name in INPUT_MESSAGES:
        p = packer(name)
        msg = db.get_message_by_name(name)
        raws: dict[str, np.ndarray] = {}
        for s in msg.signals:
            lo, hi = (
                (-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1)
                if s.is_signed
                else (
                    0,
                    (1 << s.length) - 1,
                )
            )
            if s.length == 2:
                hi = 1
            raws[s.name] = rng.integers(lo, hi + 1, size=50)
        frames = p.pack(raws)
        used = ~p.unused_mask & 0xFFFF_FFFF_FFFF_FFFF
        for k, frame in enumerate(frames):
            values = {s: int(raws[s][k]) for s in raws}
            ref = msg.encode(values, scaling=False, strict=False)
            word = int.from_bytes(frame, "little")
            assert word & used == int.from_bytes(ref, "little") & used
            assert word | used == 0xFFFF_FFFF_FFFF_FFFF  # unused bits are sent as 1


def test_unused_bits_are_those_of_the_contract() -> None:
    assert packer("EBS_WheelSpeeds").unused_mask == 0
    assert packer("EBS_BrakePressures").unused_mask == 0
    assert packer("EBS_Driver").unused_mask == ((1 << 64) - 1) ^ ((1 << 26) - 1)
    assert packer("EBS_Vehicle").unused_mask == ((1 << 64) - 1) ^ ((1 << 48) - 1)


def test_every_line_decodes_and_matches_the_run(db: cantools.database.Database) -> None:
    run = simulate(load_scenario("retarder_abs"), seed=5, duration_s=60.0)
    lines = list(log_lines(run))
    assert len(lines) == 4 * run.n_ticks
    ids = [packer(n).frame_id for n in INPUT_MESSAGES]
    last_t = 0.0
    for j, line in enumerate(lines):
        frame = parse_line(line)
        k, m = divmod(j, 4)
        assert frame.extended and frame.can_id == ids[m] and len(frame.data) == 8
        assert frame.t > last_t  # strictly increasing timestamps
        assert 0.0 < (frame.t - 1_700_000_000.0) - k * 0.01 < 0.001  # offset within the period
        last_t = frame.t
        decoded = db.decode_message(frame.can_id, frame.data, decode_choices=False)
        if m == 1:
            for i, w in enumerate(WHEELS):
                truth = run.pressure[i, k]
                got = decoded[f"BrakePressure{w}"]
                assert got <= truth + 1e-9 and truth - got < 0.05 + 1e-9  # floor to 0.05 bar
                assert round(got * 1000) % 50 == 0
        elif m == 0:
            v = run.speed[k] * 3.6
            for w in WHEELS:
                assert abs(decoded[f"WheelSpeed{w}"] - v) < 0.08 * v + 0.5
        elif m == 2:
            assert decoded["AbsActive"] == int(run.abs_active[k])
            assert decoded["RetarderActive"] == int(run.retarder[k])
            assert decoded["ExhaustBrakeActive"] == 0


def test_first_timestamp_and_100_hz() -> None:
    lines = list(log_lines(simulate(load_scenario("single_wheel"), seed=2, duration_s=1.0)))
    stamps = [parse_line(x).t for x in lines[::4]]
    assert 1_700_000_000.0 < stamps[0] < 1_700_000_000.001
    assert np.allclose(np.diff(stamps), 0.01, atol=0.0002)


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path) -> None:
    outs = []
    for name, seed in (("a", 11), ("b", 11), ("c", 12)):
        log, truth = tmp_path / f"{name}.log", tmp_path / f"{name}.json"
        write_outputs("coarse_pressure", seed, log, truth, 40.0)
        outs.append((log.read_bytes(), truth.read_bytes()))
    assert outs[0] == outs[1]
    assert outs[0][0] != outs[2][0] and outs[0][1] != outs[2][1]


def test_cli_writes_both_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    log, truth = tmp_path / "x.log", tmp_path / "x.json"
    args = parser.parse_args(
        [
            "simulate",
            "--scenario",
            "single_wheel",
            "--seed",
            "3",
            "--out",
            str(log),
            "--truth",
            str(truth),
            "--duration",
            "30",
        ]
    )
    assert args.func(args) == 0
    data = json.loads(truth.read_text())
    assert data["scenario"] == "single_wheel" and data["seed"] == 3
    assert data["duration_s"] == 30.0
    assert len(log.read_text().splitlines()) == 4 * 3000
    assert "single_wheel seed 3" in capsys.readouterr().out


@pytest.mark.parametrize("scenario", ["all_wheels_flat", "chain_bus"])
def test_start_moves_every_stamp_and_nothing_else(tmp_path: Path, scenario: str) -> None:
    """``--start``: the same truck on another day. Every line keeps its id and data, every
    stamp moves by the difference (to the microsecond the log prints), and so do the
    truth's times; the truth then says where the log starts."""
    from apest.cli.simulate import start_time
    from apest.sim.loop import T0

    a, b = tmp_path / "a.log", tmp_path / "b.log"
    start = start_time("2026-03-09T08:00")
    write_outputs(scenario, 1, a, tmp_path / "a.json", 60.0)
    truth = write_outputs(scenario, 1, b, tmp_path / "b.json", 60.0, start=start)
    shift = start - T0
    la, lb = a.read_text().splitlines(), b.read_text().splitlines()
    assert len(la) == len(lb) > 0
    for x, y in zip(la, lb, strict=True):
        assert x.split(")")[1] == y.split(")")[1]
        assert abs(float(y[1:18]) - float(x[1:18]) - shift) < 2.5e-6
    before = json.loads((tmp_path / "a.json").read_text())
    assert "start_t" not in before and truth["start_t"] == start == 1773043200.0
    assert len(truth["events"]) == len(before["events"]) > 0
    for e, f in zip(before["events"], truth["events"], strict=True):
        assert abs(f["t_start"] - e["t_start"] - shift) < 2.5e-6
    assert truth["wheels"] == before["wheels"]


def test_cli_rejects_unknown_scenario(tmp_path: Path) -> None:
    from apest.cli.usage import UsageError

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "simulate",
            "--scenario",
            "nope",
            "--seed",
            "1",
            "--out",
            str(tmp_path / "a"),
            "--truth",
            str(tmp_path / "b"),
        ]
    )
    with pytest.raises(UsageError, match="unknown scenario"):
        args.func(args)


#: sha256 (first 16 hex digits) of the 60 s log and truth of seed 1 of each scenario
#: older than the realistic chain, made by the code of commit 3d240ac: the chain must
#: leave them byte for byte as they were. road_realistic's truth differs on purpose: its
#: one-sided knee's application pressure is its asymptote's intercept (p_a + knee / 2,
#: the definition test_one_sided_knee_truth_is_the_asymptote checks)
BEFORE_THE_CHAIN = {
    "all_wheels_flat": ("0b15ca4eaeab756b", "5a10f85e9ebcb446"),
    "coarse_pressure": ("47bf03d5b59ccbbc", "eba2862e0a75862d"),
    "hilly_engine_brake": ("51d0c4f837fe4d88", "3110353502be8966"),
    "no_braking": ("f3b52ae0578fb302", "161fb4e9c2bfea40"),
    "retarder_abs": ("89896930afed86f0", "3a4c74057a2194a0"),
    "road_realistic": ("3f415a0d85d3a821", "e7c7af255f7b3b02"),
    "single_wheel": ("5edd3b095c6752c4", "5bbb51cca1f45a75"),
    "test_modes": ("9487a02b4b7ebe6c", "eb34411dc58f0262"),
}


@pytest.mark.parametrize("scenario", sorted(BEFORE_THE_CHAIN))
def test_older_scenarios_are_unchanged_byte_for_byte(scenario: str, tmp_path: Path) -> None:
    import hashlib

    log, truth = tmp_path / "x.log", tmp_path / "x.json"
    write_outputs(scenario, 1, log, truth, 60.0)
    got = (
        hashlib.sha256(log.read_bytes()).hexdigest()[:16],
        hashlib.sha256(truth.read_bytes()).hexdigest()[:16],
    )
    assert got == BEFORE_THE_CHAIN[scenario]


def test_one_sided_knee_truth_is_the_asymptote(tmp_path: Path) -> None:
    """road_realistic's brakes make force from p_a and grow linearly from p_a + knee
    (quadratic between): the linear part's intercept, the truth, is p_a + knee / 2."""
    import json

    from apest.sim.brakes import brake_force

    write_outputs("road_realistic", 1, tmp_path / "x.log", tmp_path / "x.json", 60.0)
    truth = json.loads((tmp_path / "x.json").read_text())
    for w in truth["wheels"].values():
        knee, theta = w["knee_bar"], w["application_pressure_bar"]
        p_a = theta - knee / 2
        assert knee > 0
        assert brake_force(p_a, p_a, 1000.0, knee) == 0.0
        # two points on the linear part: their line meets zero force at the truth
        f1, f2 = (brake_force(p, p_a, 1000.0, knee) for p in (p_a + knee + 0.1, p_a + knee + 0.3))
        intercept = (p_a + knee + 0.1) - f1 / ((f2 - f1) / 0.2)
        assert intercept == pytest.approx(theta, abs=1e-4)


def test_every_chain_table_at_its_defaults_changes_nothing(tmp_path: Path) -> None:
    base = (
        Path(__file__).resolve().parents[1] / "apest/data/scenarios/test_modes.toml"
    ).read_text()
    spelled = tmp_path / "test_modes.toml"
    spelled.write_text(
        base
        + """
[wheel_sensor]
teeth = 0
tooth_error = 0
runout = 0
filter_s = 0
filter_order = 1
min_speed_kmh = 0
[pressure_sensor]
lag_s = 0
delay_s = 0
gain_error = 0
offset_bar = 0
noise_bar = 0
zero_below_bar = 0
quantizer = "floor"
[bus]
jitter_s = 0.00008
first_offset_s = 0.0002
frame_spacing_s = 0.0002
shuffle = false
loss_fraction = 0
duplicate_fraction = 0
duplicate_delay_s = 0.0001
clock_drift_ppm = 0
[drift]
wheel = "none"
rate_bar_per_h = 0
[load_change]
at_s = 0
"""
    )
    a = [tmp_path / "a.log", tmp_path / "a.json"]
    b = [tmp_path / "b.log", tmp_path / "b.json"]
    write_outputs("test_modes", 6, a[0], a[1], 40.0)
    write_outputs(str(spelled), 6, b[0], b[1], 40.0)
    assert a[0].read_bytes() == b[0].read_bytes() and a[1].read_bytes() == b[1].read_bytes()


def test_cli_holdout_writes_another_truck(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    common = ["simulate", "--scenario", "load_change", "--seed", "2", "--duration", "20"]
    for name, extra in (("plain", []), ("held", ["--holdout"])):
        argv = [
            *common,
            "--out",
            str(tmp_path / f"{name}.log"),
            "--truth",
            str(tmp_path / f"{name}.json"),
        ]
        args = parser.parse_args(argv + extra)
        assert args.func(args) == 0
    plain = json.loads((tmp_path / "plain.json").read_text())
    held = json.loads((tmp_path / "held.json").read_text())
    assert held["holdout"] is True and "holdout" not in plain
    assert held["scenario"] == "load_change+holdout"
    assert held["vehicle"]["mass_kg"] != plain["vehicle"]["mass_kg"]
