"""The simulator against the estimator: what a correct estimator must (not) do."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from apest.config import load_config
from apest.replay import replay_log
from apest.sim.output import write_outputs
from apest.sim.score import classify, score_run


def _simulate(tmp_path: Path, scenario: str, seed: int, duration: float) -> tuple[Path, Any]:
    log = tmp_path / f"{scenario}-{seed}.log"
    truth = write_outputs(scenario, seed, log, tmp_path / f"{scenario}-{seed}.json", duration)
    return log, truth


@pytest.mark.parametrize("profile", ["thesis", "default"])
def test_retarder_and_abs_events_are_rejected(tmp_path: Path, profile: str) -> None:
    log, truth = _simulate(tmp_path, "retarder_abs", 1, 300.0)
    must = [e for e in truth["events"] if e["must_reject"]]
    assert {e["reject_reason"] for e in must} == {"abs", "retarder"}
    report = replay_log(log, load_config(profile=profile)).report
    for wheel, rep in report["wheels"].items():
        for obs in rep["observations"]:
            assert classify(truth, wheel, obs["t"]) != "in_reject", (wheel, obs)
        for e in must:
            if wheel not in e["wheels"]:
                continue
            reasons = [
                str(r["reason"])
                for r in rep["rejected_events"]
                if e["t_start"] - 1.0 <= r["t"] <= e["t_end"] + 1.0
            ]
            assert any(e["reject_reason"] in r for r in reasons), (wheel, e["t_start"], reasons)
    # the normal events in between still give observations
    assert sum(s.good for s in score_run(truth, report).wheels.values()) >= 4


def test_no_braking_records_no_observation(tmp_path: Path) -> None:
    log, truth = _simulate(tmp_path, "no_braking", 1, 240.0)
    assert truth["events"] == [] and truth["touches"]
    report = replay_log(log, load_config(profile="default")).report
    counts = {w: len(rep["observations"]) for w, rep in report["wheels"].items()}
    assert counts == {"FL": 0, "FR": 0, "RL": 0, "RR": 0}
