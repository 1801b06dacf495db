"""The observation's error against the application's rate: the default onset and a delay-only one.

Simulates ``--scenario`` (default ``realistic_chain``: ramps of 1-10 bar/s through
every sensor and brake effect) with seeds 1..N and replays each log with the
default profile and with delay-only onset settings (the whole learned lag a delay of
the pressure, 15 ms of it held back, the window cut at ``p_hi_bar``; labelled
"issue 17" in the output, the settings the default profile replaced). Every accepted
observation in a brake event is scored against the truth at its time and binned by
its event's application rate (the driver's ramp). Prints, per setting and bin, the
mean observation error with its standard error over the events (an event's wheels
share its errors), and slow (<= 3 bar/s) against fast (>= 6 bar/s) applications;
draws them (``--plot``, default docs/rate_bias.png; needs matplotlib).

``--effects`` runs ``chain_rates`` (the ideal truck with 1-10 bar/s ramps) alone and
with each effect of the realistic chain added on its own (its table from
realistic_chain.toml), and prints slow against fast for each: where the slope comes
from. A line per finished run shows the progress.

    .venv/bin/python bench/rate_bias.py [--seeds 8] [--jobs 2] [--plot docs/rate_bias.png]
    .venv/bin/python bench/rate_bias.py --effects --seeds 4 --no-plot
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
import sys
import tempfile
import time
import tomllib
from collections import defaultdict
from importlib import resources
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import _runs  # noqa: E402

#: the delay-only onset settings, over the default profile (what the force-lag model
#: is measured against)
BEFORE = "[estimator.onset]\nlag_model = 'delay'\nmin_window_s = 0.0\nlag_dead_zone_s = 0.015\n"
SETTINGS = {"issue 17": BEFORE, "default": ""}
#: the bins of the application rate (bar/s), and what counts as slow and as fast
EDGES = (1.0, 1.5, 2.2, 3.3, 4.9, 7.2, 10.5)
SLOW, FAST = 3.0, 6.0
#: each effect of the realistic chain, by the tables it adds to chain_rates
EFFECTS: dict[str, tuple[str, ...]] = {
    "none (chain_rates)": (),
    "smooth knee + torque lag": ("brakes",),
    "pressure sensor": ("pressure_sensor",),
    "toothed wheel + speed filter": ("wheel_sensor", "measurement"),
    "bus": ("bus",),
    "all of them": ("brakes", "pressure_sensor", "wheel_sensor", "measurement", "bus"),
}

Task = tuple[str, int, str]


def _scenario(name: str) -> Any:
    """A built-in scenario, or chain_rates with the tables of one effect (``--effects``)."""
    from apest.sim.scenarios import load_scenario, parse_scenario

    if name not in EFFECTS:
        return load_scenario(name)
    data_dir = resources.files("apest") / "data" / "scenarios"
    base = tomllib.loads((data_dir / "chain_rates.toml").read_text(encoding="utf-8"))
    chain = tomllib.loads((data_dir / "realistic_chain.toml").read_text(encoding="utf-8"))
    for table in EFFECTS[name]:
        base[table] = chain[table]
    return parse_scenario(base, default_name="chain_rates")


def run_one(task: Task) -> dict[str, Any]:
    """Simulate one (scenario, seed) and score every setting's observations (a worker)."""
    from apest.config import parse_config
    from apest.replay import fast_replay_log
    from apest.sim.logfile import log_lines
    from apest.sim.loop import simulate
    from apest.sim.score import score_run
    from apest.sim.truth import build_truth

    scenario, seed, _ = task
    t0 = time.perf_counter()
    run = simulate(_scenario(scenario), seed)
    truth = build_truth(run)
    out: dict[str, Any] = {"scenario": scenario, "seed": seed, "errors": {}}
    with tempfile.TemporaryDirectory(prefix="apest-rate-") as tmp:
        log = Path(tmp) / "run.log"
        with log.open("w", encoding="ascii", newline="\n") as fh:
            for line in log_lines(run):
                fh.write(line + "\n")
        for name, overlay in SETTINGS.items():
            report = fast_replay_log(log, parse_config(overlay)).report
            score = score_run(truth, report)
            out["errors"][name] = [e for ws in score.wheels.values() for e in ws.obs_errors]
    out["seconds"] = time.perf_counter() - t0
    return out


def summary(items: list[tuple[Any, float]]) -> tuple[float, float, int, int]:
    """Mean, its standard error over the events, observations and events."""
    by_event: dict[Any, list[float]] = defaultdict(list)
    for key, err in items:
        by_event[key].append(err)
    means = [math.fsum(v) / len(v) for v in by_event.values()]
    se = statistics.stdev(means) / math.sqrt(len(means)) if len(means) > 1 else math.nan
    return math.fsum(e for _, e in items) / len(items), se, len(items), len(means)


def classes(results: list[dict[str, Any]], setting: str) -> dict[str, list[tuple[Any, float]]]:
    """The observations by rate bin and by slow / fast; an event is its seed and rate."""
    out: dict[str, list[tuple[Any, float]]] = defaultdict(list)
    for r in results:
        for ramp, err in r["errors"][setting]:
            if not math.isfinite(ramp):
                continue
            key = (r["scenario"], r["seed"], ramp)
            for lo, hi in itertools.pairwise(EDGES):
                if lo <= ramp < hi:
                    out[f"{lo:g}-{hi:g}"].append((key, err))
            if ramp <= SLOW:
                out["slow"].append((key, err))
            elif ramp >= FAST:
                out["fast"].append((key, err))
    return out


def gap(c: dict[str, list[tuple[Any, float]]]) -> str:
    """Slow less fast, with its standard error."""
    if not c.get("slow") or not c.get("fast"):
        return "–"
    s, f = summary(c["slow"]), summary(c["fast"])
    return f"{s[0] - f[0]:+.4f} ± {math.hypot(s[1], f[1]):.4f}"


def plot(results: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    for k, (setting, style) in enumerate(zip(SETTINGS, ("o--", "s-"), strict=True)):
        c = classes(results, setting)
        xs, ys, es = [], [], []
        for lo, hi in itertools.pairwise(EDGES):
            items = c.get(f"{lo:g}-{hi:g}")
            if items:
                m, se, _, _ = summary(items)
                xs.append(math.sqrt(lo * hi) * (0.97 + 0.06 * k))
                ys.append(m)
                es.append(se)
        ax.errorbar(xs, ys, yerr=es, fmt=style, capsize=3, label=f"{setting}: slow − fast {gap(c)}")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_xscale("log")
    ax.set_xticks([1, 2, 3, 5, 7, 10], labels=["1", "2", "3", "5", "7", "10"])
    ax.set_xlabel("application rate (driver's ramp), bar/s")
    ax.set_ylabel("observation − truth, bar")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8, help="seeds 1..N (default 8)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--scenario", default="realistic_chain", help="the scenario (by name)")
    ap.add_argument(
        "--effects", action="store_true", help="chain_rates with each chain effect alone"
    )
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "rate_bias.png")
    ap.add_argument("--no-plot", action="store_true", help="print the tables only")
    args = ap.parse_args(argv)
    refused = None if args.no_plot else _runs.plot_refused(args.plot)
    if refused:
        print(refused, file=sys.stderr)
        return 2
    scenarios = list(EFFECTS) if args.effects else [args.scenario]
    tasks: list[Task] = [(s, seed, "") for s in scenarios for seed in range(1, args.seeds + 1)]
    results = _runs.run_all(run_one, tasks, args.jobs, label="rate_bias")
    if args.effects:
        print("| effect added to chain_rates | " + " | ".join(SETTINGS) + " |")
        print("|---|" + "---|" * len(SETTINGS))
        for s in scenarios:
            runs = [r for r in results if r["scenario"] == s]
            print(f"| {s} | " + " | ".join(gap(classes(runs, k)) for k in SETTINGS) + " |")
        print(f"\nslow (≤ {SLOW:g} bar/s) less fast (≥ {FAST:g} bar/s) mean observation error,")
        print(f"bar, ± its standard error over the events; {args.seeds} seeds each.")
        return 0
    print(f"{args.scenario}, {args.seeds} seeds: observation − truth, bar (± standard error)\n")
    print(
        "| setting | "
        + " | ".join(f"{a:g}-{b:g}" for a, b in itertools.pairwise(EDGES))
        + " | slow − fast |"
    )
    print("|---|" + "---|" * len(EDGES))
    for setting in SETTINGS:
        c = classes(results, setting)
        cells = []
        for lo, hi in itertools.pairwise(EDGES):
            items = c.get(f"{lo:g}-{hi:g}")
            if items:
                m, se, n, _ = summary(items)
                cells.append(f"{m:+.4f} ± {se:.4f} ({n})")
            else:
                cells.append("–")
        print(f"| {setting} | " + " | ".join(cells) + f" | {gap(c)} |")
    if not args.no_plot:
        plot(results, args.plot, f"{args.scenario}, {args.seeds} seeds, every wheel")
        print(f"\nwrote {args.plot}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
