"""Accuracy benchmark: simulated trucks with known application pressures, replayed.

Every scenario of the matrix is simulated with seeds 1..N (``apest.sim``), each log
replayed with the ``thesis`` and the ``default`` profile, and the reports scored
against the truth (``apest.sim.score``). Prints one markdown table per scenario and
writes them to ``--out``.

    .venv/bin/python bench/accuracy.py [--seeds 5] [--jobs 2] [--out docs/accuracy.md]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections import Counter
from multiprocessing import Pool
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))

from apest.sim.score import TOLERANCE_BAR, RunScore, score_run  # noqa: E402

SCENARIOS = (
    "single_wheel",
    "all_wheels_flat",
    "test_modes",
    "hilly_engine_brake",
    "coarse_pressure",
    "retarder_abs",
    "road_realistic",
    "no_braking",
)
PROFILES = ("thesis", "default")
WHEELS = ("FL", "FR", "RL", "RR")

#: issue 6's components, each added to the thesis method on its own (TOML overlays)
COMPONENTS: dict[str, str] = {
    "thesis + observer": "[estimator.derivative]\nmethod = 'observer'\n",
    "thesis + cusum": "[estimator.detector]\nmethod = 'cusum'\n",
    "thesis + event fit": "[estimator.onset]\nmethod = 'fit'\n",
    "thesis + event fit + variance filter": (
        "[estimator.onset]\nmethod = 'fit'\n[estimator.filter]\nkind = 'variance'\n"
        "initial_spread_bar = 0.15\n"
    ),
}
COMPONENT_SCENARIOS = (
    "single_wheel",
    "all_wheels_flat",
    "hilly_engine_brake",
    "coarse_pressure",
    "road_realistic",
)


def variant_config(name: str) -> Any:
    """A profile by name, or the thesis profile with one component's overlay."""
    from apest.config import load_config, parse_config

    if name in PROFILES:
        return load_config(profile=name)
    return parse_config("[estimator]\nprofile = 'thesis'\n" + COMPONENTS[name])


def run_one(task: tuple[str, int, float | None, tuple[str, ...]]) -> dict[str, Any]:
    """Simulate one (scenario, seed) and replay it with every variant asked (in a worker)."""
    from apest.replay import replay_log
    from apest.sim.output import write_outputs

    scenario, seed, duration, variants = task
    out: dict[str, Any] = {"scenario": scenario, "seed": seed, "scores": {}, "replay_s": {}}
    with tempfile.TemporaryDirectory(prefix="apest-bench-") as tmp:
        log, truth_path = Path(tmp) / "run.log", Path(tmp) / "truth.json"
        t0 = time.perf_counter()
        truth = write_outputs(scenario, seed, log, truth_path, duration)
        out["sim_s"] = time.perf_counter() - t0
        out["sim_duration_s"] = truth["duration_s"]
        for name in variants:
            t0 = time.perf_counter()
            result = replay_log(log, variant_config(name))
            out["replay_s"][name] = time.perf_counter() - t0
            out["scores"][name] = score_run(truth, result.report)
    return out


def _fmt(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def scenario_table(scenario: str, runs: list[dict[str, Any]]) -> str:
    """The markdown table of one scenario over all its seeds."""
    n = len(runs)
    events = statistics.mean(r["scores"][PROFILES[0]].events for r in runs)
    lines = [
        f"### {scenario}",
        "",
        f"{n} seeds, {events:.0f} brake events per run on average.",
        "",
        "| profile | wheel | mean abs err bar | max abs err bar | no estimate | obs/run "
        "| good/run | false/run | in reject-events/run | wrong wheel/run | median delay s "
        f"| events to ±{TOLERANCE_BAR} (median; never) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rej_lines = []
    for profile in PROFILES:
        scores: list[RunScore] = [r["scores"][profile] for r in runs]
        for w in WHEELS:
            ws = [s.wheels[w] for s in scores]
            errs = [x.abs_error for x in ws if x.abs_error is not None]
            delays = [d for x in ws for d in x.delays]
            conv = [x.events_to_tolerance for x in ws if x.events_to_tolerance is not None]
            never = sum(1 for x in ws if x.events_to_tolerance is None)
            lines.append(
                "| "
                + " | ".join(
                    [
                        profile,
                        w,
                        _fmt(statistics.mean(errs) if errs else None),
                        _fmt(max(errs) if errs else None),
                        str(n - len(errs)),
                        f"{statistics.mean(x.observations for x in ws):.1f}",
                        f"{statistics.mean(x.good for x in ws):.1f}",
                        f"{statistics.mean(x.false for x in ws):.1f}",
                        f"{statistics.mean(x.in_reject for x in ws):.1f}",
                        f"{statistics.mean(x.unbraked for x in ws):.1f}",
                        _fmt(statistics.median(delays) if delays else None, 2),
                        f"{_fmt(statistics.median(conv) if conv else None, 0)}; {never}/{n}",
                    ]
                )
                + " |"
            )
        rejected: Counter[str] = Counter()
        for s in scores:
            rejected.update(s.rejected)
        rej = ", ".join(f"{k} {v}" for k, v in sorted(rejected.items())) or "none"
        rej_lines.append(f"- {profile}: rejected (wheel-events, all seeds): {rej}")
    must: Counter[str] = Counter()
    for r in runs:
        must.update(r["scores"][PROFILES[0]].must_reject)
    truth_rej = ", ".join(f"{k} {v}" for k, v in sorted(must.items())) or "none"
    lines += ["", f"- truth: wheel-events that must be rejected: {truth_rej}", *rej_lines, ""]
    return "\n".join(lines)


HEADER = """# Accuracy benchmark

Simulated trucks (`apest simulate`, docs/simulator.md) with known per-wheel
application pressures, replayed with the `thesis` and the `default` profile and
scored against the truth (`apest/sim/score.py`). Regenerate with

    {command}

Columns, per wheel over all seeds: the final estimate's mean and max absolute
error against the true application pressure (bar), runs that ended with no
estimate, accepted observations per run split into *good* (in a brake event that
braked this wheel past its application pressure), *false* (outside every event
window), *in reject-events* (in an event with the retarder on, ABS active or in a
curve) and *wrong wheel* (in an event that did not brake this wheel past its
application pressure), the median delay from the true onset (chamber pressure
crossing the application pressure) to the reported point of deviation (negative:
the point lies before the onset, so the observation reads too low), and how many
accepted observations the estimate needed to get and stay within ±{tol} bar (median
over the runs that did; "never" counts the runs that did not).
"""


def components_table(results: list[dict[str, Any]], scenarios: list[str]) -> str:
    """Mean and max absolute error over wheels and seeds, per scenario and variant."""
    names = [*PROFILES[:1], *COMPONENTS, *PROFILES[1:]]
    lines = [
        "## Components (issue 6), each added to the thesis method on its own",
        "",
        "Final estimate's absolute error against the truth (bar), over all wheels of the "
        "seeds that ran every variant; false = accepted observations outside every event.",
        "",
        "| scenario | variant | mean abs err | max abs err | obs/run | false/run |",
        "|---|---|---|---|---|---|",
    ]
    for sc in scenarios:
        runs = [r for r in results if r["scenario"] == sc and all(n in r["scores"] for n in names)]
        if not runs:
            continue
        for name in names:
            errs = [
                e
                for r in runs
                for w in r["scores"][name].wheels.values()
                if (e := w.abs_error) is not None
            ]
            obs = statistics.mean(
                sum(w.observations for w in r["scores"][name].wheels.values()) for r in runs
            )
            false = statistics.mean(
                sum(w.false for w in r["scores"][name].wheels.values()) for r in runs
            )
            mean = _fmt(statistics.mean(errs)) if errs else "–"
            worst = _fmt(max(errs)) if errs else "–"
            lines.append(f"| {sc} | {name} | {mean} | {worst} | {obs:.1f} | {false:.1f} |")
    return "\n".join(lines) + "\n"


def code_version() -> str:
    """apest's version and the checkout's commit, flagged when apest/ has local changes."""
    import subprocess

    from apest import __version__

    def git(*args: str) -> str:
        try:
            done = subprocess.run(
                ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10, check=False
            )
        except (OSError, subprocess.SubprocessError):
            return ""
        return done.stdout.strip() if done.returncode == 0 else ""

    commit = git("rev-parse", "--short", "HEAD") or "unknown commit"
    dirty = " with local changes in apest/" if git("status", "--porcelain", "--", "apest") else ""
    return f"apest {__version__}, {commit}{dirty}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 1..N per scenario (default 5)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "accuracy.md")
    ap.add_argument("--duration", type=float, default=None, help="override every run's length")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated names")
    ap.add_argument(
        "--component-seeds",
        type=int,
        default=3,
        help="seeds per scenario that also run each issue-6 component on its own (0: none)",
    )
    args = ap.parse_args(argv)
    scenarios = [s for s in args.scenarios.split(",") if s]

    def variants(scenario: str, seed: int) -> tuple[str, ...]:
        extra = scenario in COMPONENT_SCENARIOS and seed <= args.component_seeds
        return PROFILES + (tuple(COMPONENTS) if extra else ())

    tasks = [
        (s, seed, args.duration, variants(s, seed))
        for s in scenarios
        for seed in range(1, args.seeds + 1)
    ]
    t0 = time.perf_counter()
    with Pool(processes=max(1, args.jobs)) as pool:
        results = list(pool.imap(run_one, tasks))
    wall = time.perf_counter() - t0
    command = ".venv/bin/python bench/accuracy.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    parts = [HEADER.format(command=command.strip(), tol=TOLERANCE_BAR)]
    for s in scenarios:
        table = scenario_table(s, [r for r in results if r["scenario"] == s])
        print(table)
        parts.append(table)
    if args.component_seeds > 0:
        comp = components_table(results, [s for s in scenarios if s in COMPONENT_SCENARIOS])
        print(comp)
        parts.append(comp)
    sim_rate = sum(r["sim_duration_s"] for r in results) / sum(r["sim_s"] for r in results)
    replay = {
        p: sum(r["sim_duration_s"] for r in results) / sum(r["replay_s"][p] for r in results)
        for p in PROFILES
    }
    footer = (
        f"Simulated {len(results)} runs ({sum(r['sim_duration_s'] for r in results) / 3600:.1f} h "
        f"of driving): simulator {sim_rate:.0f}x real time, replay "
        + ", ".join(f"{p} {v:.0f}x" for p, v in replay.items())
        + f" real time (one core each); {wall:.0f} s wall with {args.jobs} jobs. "
        f"Code: {code_version()}."
    )
    print(footer)
    parts.append(footer + "\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(parts), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
