"""Shared by the benchmarks: cached 1-hour logs, the simulator's and a synthetic stress drive."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import synthlog  # noqa: E402

CACHE = ROOT / "out" / "bench"


def drive_log(minutes: float, cache: Path = CACHE) -> Path:
    """The stress drive: a candump -l log of about ``minutes`` of all-wheel braking
    every ~9 s (404 four-wheel events an hour; cached)."""
    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"drive_{minutes:g}min.log"
    if not path.exists():
        d = synthlog.Drive(noise_kmh=0.02, pressure_step=0.05)
        event_s = d.quiet_s + 2 * d.peak_bar / d.ramp_bar_s + d.hold_s
        d.events = max(1, int(minutes * 60 / event_s))
        d.v0_kmh = 90.0
        d.coast_decel = 0.0  # keep rolling for an hour: braking alone slows it
        d.gain = 0.05
        tmp = path.with_suffix(".tmp")
        synthlog.write(tmp, d)
        tmp.rename(path)
    return path


def sim_log(scenario: str, minutes: float, seed: int = 1, cache: Path = CACHE) -> Path:
    """``apest simulate --scenario SCENARIO --seed SEED`` for ``minutes`` (cached)."""
    from apest.sim.output import write_outputs

    cache.mkdir(parents=True, exist_ok=True)
    path = cache / f"sim_{scenario}_seed{seed}_{minutes:g}min.log"
    if not path.exists():
        tmp = path.with_suffix(".tmp")
        write_outputs(scenario, seed, tmp, path.with_suffix(".truth.json"), minutes * 60.0)
        tmp.rename(path)
    return path


def resolve_log(name: str, minutes: float, cache: Path = CACHE) -> Path:
    """A ``--logs`` entry: ``stress``, a simulator scenario (``NAME`` or
    ``NAME:SEED``), or the path of a log file."""
    from apest.sim.scenarios import builtin_names

    if name == "stress":
        return drive_log(minutes, cache)
    scenario, _, seed = name.partition(":")
    if scenario in builtin_names() and (not seed or seed.isdigit()):
        return sim_log(scenario, minutes, int(seed or 1), cache)
    path = Path(name)
    if not path.is_file():
        raise SystemExit(f"--logs: {name!r} is neither stress, a scenario nor a file")
    return path
