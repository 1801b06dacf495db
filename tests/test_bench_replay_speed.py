"""bench/replay_speed.py runs on every kind of log it takes, and there the fast path
gives the streaming replay's report (the figures themselves are not asserted: a
timed test would measure the machine, not apest)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench" / "replay_speed.py"


def test_replay_speed_bench_runs_on_simulator_stress_and_file_logs(tmp_path: Path) -> None:
    own = tmp_path / "own.log"
    subprocess.run(
        [sys.executable, "-m", "apest", "simulate", "--scenario", "single_wheel", "--seed", "4",
         "--out", str(own), "--truth", str(tmp_path / "own.json"), "--duration", "20"],
        check=True, capture_output=True,
    )  # fmt: skip
    logs = f"all_wheels_flat:2,stress,{own}"
    run = subprocess.run(
        [sys.executable, str(BENCH), "--minutes", "0.3", "--repeat", "1", "--logs", logs,
         "--cache", str(tmp_path / "cache")],
        check=True, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    out = run.stdout
    # every log's stage table says whether the fast report equals the streaming one
    same = re.findall(r"^\| (default|thesis) \|.*\| (True|False) \|$", out, re.M)
    assert [s for _, s in same] == ["True"] * 6, out
    summary = out.split("## Summary")[1]
    rows = [line for line in summary.splitlines() if line.startswith("| ") and "x |" in line]
    assert [r.split(" | ")[0] for r in rows] == ["| all_wheels_flat:2", "| stress", f"| {own}"]
    assert (tmp_path / "cache" / "sim_all_wheels_flat_seed2_0.3min.log").is_file()


def test_replay_speed_bench_names_a_bad_log(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, str(BENCH), "--logs", "no_such_scenario", "--cache", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode != 0
    assert "'no_such_scenario' is neither stress, a scenario nor a file" in run.stderr
