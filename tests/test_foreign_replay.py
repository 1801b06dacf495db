"""A simulated drive on a foreign bus gives the estimates it gives in apest's layout.

The drive (``apest simulate``) is re-encoded onto the coach's buses
(tests/foreign_layout.py: 11-bit ids, Motorola wheel speeds at 50 Hz, multiplexed
kPa pressures, value-table flags, two DBCs, unrelated traffic with a 29-bit
namesake of the pressure id). Against the same drive in apest's layout with the
same speed samples (every other wheel-speed frame), every raw value is the same,
so the estimates are the same to the last bit and every event has the same
outcome; the bulk replay gives the streaming one's report exactly.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from apest.config import load_config, parse_config
from apest.replay.bulk import fast_replay_log
from apest.replay.streaming import replay_log


def _decimated(src: Path, dst: Path, every: int) -> None:
    """``src`` with only every ``every``-th wheel-speed frame (apest's layout)."""
    out, n = [], 0
    for line in src.read_text().splitlines():
        if " 18FF100B#" in line:
            n += 1
            if (n - 1) % every:
                continue
        out.append(line)
    dst.write_text("\n".join(out) + "\n")


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    import foreign_layout  # tests/ helper

    from apest.sim.output import write_outputs

    tmp = tmp_path_factory.mktemp("foreign")
    log = tmp / "drive.log"
    truth = write_outputs("all_wheels_flat", 7, log, tmp / "truth.json", 420.0)
    _decimated(log, tmp / "drive50.log", 2)
    foreign_layout.reencode(log, tmp / "coach.log", speed_every=2)
    return {
        "tmp": tmp,
        "truth": truth,
        "apest50": tmp / "drive50.log",
        "coach": tmp / "coach.log",
        "config": parse_config(foreign_layout.config_text()),
    }


def _events(report: dict[str, Any]) -> dict[str, Any]:
    return {
        w: (
            len(r["observations"]),
            [round(e["t"], 2) for e in r["observations"]],
            [(round(e["t"], 2), e["reason"]) for e in r["rejected_events"]],
        )
        for w, r in report["wheels"].items()
    }


def test_foreign_bus_gives_the_estimates_of_apests_layout(drive: dict[str, Any]) -> None:
    ref = fast_replay_log(drive["apest50"], load_config()).report
    ours = fast_replay_log(drive["coach"], drive["config"]).report
    assert ours["bad_lines"] == 0 and ours["never_seen_messages"] == []
    dec = ours["decode"]
    assert dec["unknown_id"] > 0  # unrelated traffic was there, and ignored
    assert dec["out_of_range"] == 0 and dec["short_dlc"] == 0
    assert dec["missing_values"] == ref["decode"]["missing_values"]
    n_obs = 0
    for w, r in ref["wheels"].items():
        assert r["estimate_bar"] is not None
        n_obs += len(r["observations"])
        # equal: the same raw values in another layout (measured: a difference of 0.0)
        assert ours["wheels"][w]["estimate_bar"] == r["estimate_bar"], w
        assert ours["wheels"][w]["observations"] == r["observations"], w
        assert ours["wheels"][w]["state"] == r["state"]
    assert n_obs >= 20  # enough events for the comparison to mean something
    assert _events(ours) == _events(ref)
    # the estimates are the truth's, too (the decoding did not just agree on garbage):
    # measured within 0.0056 bar (RL, RR; FL 0.0052, FR 0.00003)
    for w, r in ours["wheels"].items():
        truth = drive["truth"]["wheels"][w]["application_pressure_bar"]
        assert abs(r["estimate_bar"] - truth) < 0.012, w


def test_foreign_bus_bulk_equals_streaming(drive: dict[str, Any]) -> None:
    short = drive["tmp"] / "coach_short.log"
    lines = drive["coach"].read_text().splitlines()
    short.write_text("\n".join(lines[: len(lines) // 4]) + "\n")
    a = replay_log(short, drive["config"]).report
    b = fast_replay_log(short, drive["config"]).report
    assert json.dumps(a) == json.dumps(b)
    assert sum(len(w["observations"]) for w in a["wheels"].values()) > 0


def test_hydraulic_car_one_pressure_for_every_wheel(drive: dict[str, Any]) -> None:
    """The hatchback (docs/vehicles.md): m/s speeds at 50 Hz, one master-cylinder pressure
    in psi behind a multiplexer for all four wheels; each wheel still gets its estimate."""
    import foreign_layout

    log = drive["tmp"] / "drive.log"
    car = drive["tmp"] / "car.log"
    foreign_layout.reencode_car(log, car)
    cfg = parse_config(foreign_layout.car_config_text())
    assert {w.pressure for w in cfg.wheels.values()} == {"ESP2.CYL_PRES"}
    report = fast_replay_log(car, cfg).report
    assert report["never_seen_messages"] == [] and report["decode"]["out_of_range"] == 0
    counts = {w: len(r["observations"]) for w, r in report["wheels"].items()}
    assert min(counts.values()) >= 10, counts
    for w, r in report["wheels"].items():
        truth = drive["truth"]["wheels"][w]["application_pressure_bar"]
        # measured: within 0.014 bar (RL; FL 0.011, FR 0.005, RR 0.001)
        assert r["state"] == "valid" and abs(r["estimate_bar"] - truth) < 0.025, w
    # against the same drive in apest's layout with FL's pressure for every wheel (at 100 Hz,
    # where the car has 50 Hz and coarser speeds: close, not equal; measured within 0.014
    # bar: RR 0.0138, RL 0.0131, FL 0.0096, FR 0.0029)
    common = "".join(
        f'[wheels.{w}]\npressure = "EBS_BrakePressures.BrakePressureFL"\n'
        for w in ("FL", "FR", "RL", "RR")
    )
    ref = fast_replay_log(log, parse_config(common)).report
    for w, r in ref["wheels"].items():
        assert abs(report["wheels"][w]["estimate_bar"] - r["estimate_bar"]) < 0.025, w
