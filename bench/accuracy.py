"""Accuracy benchmark: simulated trucks with known application pressures, replayed.

Every scenario of the matrix is simulated with seeds 1..N (``apest.sim``), each log
replayed with the ``thesis`` and the ``default`` profile (the fast replay that
``apest replay`` uses, or ``--replay stream``), and the reports scored against the
truth (``apest.sim.score``). Prints one markdown table per scenario, the default
profile's observations beside its estimates, and the two sets of targets (named by
the issues that set them). A replay that raises is counted (it would not have exited
0) and named, and the benchmark goes on. ``--holdout`` simulates trucks no test has
seen (``apest simulate --holdout``). A line per finished run (a bar on a terminal)
shows the progress.

``--out`` (by default docs/accuracy.md for the whole matrix and for ``--holdout``; for
any other run, none: its tables go to stdout only) regenerates only its own section
of the file: the part between
``<!-- begin bench/accuracy.py SECTION -->`` and ``<!-- end bench/accuracy.py SECTION -->``
(``--section``: ``main``, or ``holdout`` with ``--holdout``); everything outside the
markers is the writer's and stays as it is. A file without the section gets it at its
end. The file is checked before the runs and replaced atomically after them.

    .venv/bin/python bench/accuracy.py [--seeds 5] [--jobs 2] [--out docs/accuracy.md]
    .venv/bin/python bench/accuracy.py --seeds 5 --jobs 2 --holdout --component-seeds 0 \
        --scenarios realistic_chain,drifting_brake,load_change,single_wheel,hilly_engine_brake
    .venv/bin/python bench/accuracy.py --scenarios realistic_chain --seeds 2 --jobs 1 \
        --component-seeds 0 --out /tmp/chain.md
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any, TextIO

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))  # _foreign, in the worker processes too

import _runs  # noqa: E402

from apest.io.atomic import AtomicOutput  # noqa: E402
from apest.sim.score import (  # noqa: E402
    FINE_TOLERANCE_BAR,
    TOLERANCE_BAR,
    RunScore,
    WheelScore,
    score_run,
)

SCENARIOS = (
    "single_wheel",
    "all_wheels_flat",
    "test_modes",
    "hilly_engine_brake",
    "coarse_pressure",
    "retarder_abs",
    "road_realistic",
    "no_braking",
    "realistic_chain",
    "drifting_brake",
    "load_change",
)
#: each effect of the realistic chain on its own (not in the default matrix: --scenarios)
CHAIN_EFFECTS = (
    "chain_wheel_sensor",
    "chain_pressure_sensor",
    "chain_brake_torque",
    "chain_rates",
    "chain_bus",
)
PROFILES = ("thesis", "default")
#: issue 17's targets for the default profile: (scenario, metric, at most); metrics per
#: wheel over the seeds: "mean_abs_err" of the final estimate, "late_err" of the estimate
#: in force over the run's last third ("late_err_drifting": of the drifting wheel of each
#: run, one value); per run: "false" observations, "raised" replays
TARGETS: tuple[tuple[str, str, float], ...] = (
    ("realistic_chain", "mean_abs_err", 0.02),
    ("realistic_chain", "false", 0.0),
    ("realistic_chain", "raised", 0.0),
    ("drifting_brake", "late_err", 0.012),
    ("drifting_brake", "late_err_drifting", 0.012),
    ("load_change", "mean_abs_err", 0.01),
    ("single_wheel", "mean_abs_err", 0.01),
    ("hilly_engine_brake", "mean_abs_err", 0.02),
)
WHEELS = ("FL", "FR", "RL", "RR")
#: issue 25's targets for the default profile (5 seeds): a steady wheel's final estimate
#: at most this much worse than the mean of its own observations; the mean absolute
#: error of the idealised scenarios and of the realistic chain; no wheel of any seed
#: worse than this; a drifting brake's estimate in force over the last third, and how
#: many events it may follow the drift behind; slow (<= SLOW) and fast (>= FAST bar/s)
#: applications' mean observation errors this close
EXCESS_BAR = 0.003
IDEAL_MEAN_BAR, CHAIN_MEAN_BAR = 0.008, 0.015
WORST_WHEEL_BAR = 0.02
DRIFT_LATE_BAR, DRIFT_LAG_EVENTS = 0.010, 10.0
SLOW_BAR_PER_S, FAST_BAR_PER_S, RATE_GAP_BAR = 3.0, 6.0, 0.005
#: scenarios whose brakes do not change (drifting_brake's does; no_braking has none)
NOT_STEADY = ("drifting_brake", "no_braking")

#: the selectable components, each added to the thesis method on its own (TOML overlays)
COMPONENTS: dict[str, str] = {
    "thesis + observer": "[estimator.derivative]\nmethod = 'observer'\n",
    "thesis + cusum": "[estimator.detector]\nmethod = 'cusum'\n",
    "thesis + event fit": "[estimator.onset]\nmethod = 'fit'\n",
    "thesis + event fit + variance filter": (
        "[estimator.onset]\nmethod = 'fit'\n[estimator.filter]\nkind = 'variance'\n"
        "initial_spread_bar = 0.15\n"
    ),
}
#: the same drive re-encoded onto a foreign bus (bench/_foreign.py's coach:
#: 11-bit ids, Motorola 50 Hz speeds, multiplexed kPa pressures, value-table flags,
#: unrelated traffic), replayed with the default profile and scored like the drive
FOREIGN = "default, coach bus"
FOREIGN_SCENARIOS = ("all_wheels_flat", "realistic_chain")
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


Task = tuple[str, int, float | None, tuple[str, ...], bool, str]


def _raised(exc: BaseException) -> str:
    """One line: the exception and the innermost frame that raised it."""
    frames = traceback.extract_tb(exc.__traceback__)
    where = f" ({Path(frames[-1].filename).name}:{frames[-1].lineno})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")


def run_one(task: Task) -> dict[str, Any]:
    """Simulate one (scenario, seed) and replay it with every variant asked (in a worker)."""
    from apest.replay import fast_replay_log, replay_log
    from apest.sim.output import write_outputs

    scenario, seed, duration, variants, holdout, how = task
    replay = fast_replay_log if how == "fast" else replay_log
    out: dict[str, Any] = {
        "scenario": scenario,
        "seed": seed,
        "scores": {},
        "replay_s": {},
        "raised": {},
    }
    with tempfile.TemporaryDirectory(prefix="apest-bench-") as tmp:
        log, truth_path = Path(tmp) / "run.log", Path(tmp) / "truth.json"
        t0 = time.perf_counter()
        truth = write_outputs(scenario, seed, log, truth_path, duration, holdout=holdout)
        out["sim_s"] = time.perf_counter() - t0
        out["sim_duration_s"] = truth["duration_s"]
        out["drift_wheel"] = truth.get("chain", {}).get("drift", {}).get("wheel")
        for name in variants:
            t0 = time.perf_counter()
            try:
                if name == FOREIGN:
                    from _foreign import coach

                    flog, fcfg = coach(log, Path(tmp), resample="auto")
                    result = replay(flog, fcfg, progress=False)
                else:
                    result = replay(log, variant_config(name), progress=False)
            except Exception as exc:  # a crash is a figure of the benchmark, not its end
                out["raised"][name] = _raised(exc)
                continue
            finally:
                out["replay_s"][name] = time.perf_counter() - t0
            out["scores"][name] = score_run(truth, result.report)
    return out


def _fmt(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _mean(xs: list[float]) -> float | None:
    return statistics.mean(xs) if xs else None


def scenario_table(scenario: str, runs: list[dict[str, Any]]) -> str:
    """The markdown table of one scenario over all its seeds."""
    n = len(runs)
    scored = [r["scores"][p] for r in runs for p in PROFILES if p in r["scores"]]
    events = statistics.mean(s.events for s in scored) if scored else 0.0
    lines = [
        f"### {scenario}",
        "",
        f"{n} seeds, {events:.0f} brake events per run on average.",
        "",
        "| profile | wheel | mean abs err bar | max abs err bar | no estimate | obs/run "
        "| good/run | false/run | in reject-events/run | wrong wheel/run | median delay s "
        f"| events to ±{TOLERANCE_BAR} (median; never) | last-third err bar |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rej_lines = []
    shown = [*PROFILES, *([FOREIGN] if any(FOREIGN in r["scores"] for r in runs) else [])]
    for profile in shown:
        scores: list[RunScore] = [r["scores"][profile] for r in runs if profile in r["scores"]]
        for w in WHEELS:
            ws = [s.wheels[w] for s in scores]
            errs = [x.abs_error for x in ws if x.abs_error is not None]
            delays = [d for x in ws for d in x.delays]
            conv = [x.events_to_tolerance for x in ws if x.events_to_tolerance is not None]
            never = sum(1 for x in ws if x.events_to_tolerance is None)
            late = [x.late_error for x in ws if x.late_error is not None]
            per_run = len(ws) or 1
            lines.append(
                "| "
                + " | ".join(
                    [
                        profile,
                        w,
                        _fmt(_mean(errs)),
                        _fmt(max(errs) if errs else None),
                        str(len(ws) - len(errs)),
                        f"{sum(x.observations for x in ws) / per_run:.1f}",
                        f"{sum(x.good for x in ws) / per_run:.1f}",
                        f"{sum(x.false for x in ws) / per_run:.1f}",
                        f"{sum(x.in_reject for x in ws) / per_run:.1f}",
                        f"{sum(x.unbraked for x in ws) / per_run:.1f}",
                        _fmt(statistics.median(delays) if delays else None, 2),
                        f"{_fmt(statistics.median(conv) if conv else None, 0)}; {never}/{len(ws)}",
                        _fmt(_mean(late)),
                    ]
                )
                + " |"
            )
        rejected: Counter[str] = Counter()
        for s in scores:
            rejected.update(s.rejected)
        rej = ", ".join(f"{k} {v}" for k, v in sorted(rejected.items())) or "none"
        rej_lines.append(f"- {profile}: rejected (wheel-events, all seeds): {rej}")
        raised = [(r["seed"], r["raised"][profile]) for r in runs if profile in r["raised"]]
        if raised:
            rej_lines.append(
                f"- {profile}: **{len(raised)}/{n} replays raised** (the error columns are over "
                "the others): " + "; ".join(f"seed {seed}: {msg}" for seed, msg in raised)
            )
    must: Counter[str] = Counter()
    first = next((s for s in scored), None)
    for r in runs:
        for p in PROFILES:
            if p in r["scores"]:
                must.update(r["scores"][p].must_reject)
                break
    truth_rej = ", ".join(f"{k} {v}" for k, v in sorted(must.items())) or "none"
    if first is None:
        truth_rej += " (no replay finished)"
    lines += ["", f"- truth: wheel-events that must be rejected: {truth_rej}", *rej_lines, ""]
    return "\n".join(lines)


def target_value(runs: list[dict[str, Any]], metric: str, profile: str) -> list[float | None]:
    """The metric per wheel (or, for per-run metrics, one value) for :data:`TARGETS`."""
    scores: list[RunScore] = [r["scores"][profile] for r in runs if profile in r["scores"]]
    if metric == "raised":
        return [float(sum(1 for r in runs if profile in r["raised"]))]
    if metric == "false":
        return [max((float(sum(w.false for w in s.wheels.values())) for s in scores), default=None)]
    if metric == "late_err_drifting":
        late = [
            r["scores"][profile].wheels[r["drift_wheel"]].late_error
            for r in runs
            if profile in r["scores"] and r.get("drift_wheel")
        ]
        if not late or any(v is None for v in late):
            return [None]
        return [statistics.mean(float(v) for v in late if v is not None)]
    out: list[float | None] = []
    for w in WHEELS:
        ws = [s.wheels[w] for s in scores]
        values = [x.abs_error if metric == "mean_abs_err" else x.late_error for x in ws]
        if not ws or any(v is None for v in values):
            out.append(None)  # a run without an estimate misses the target
        else:
            out.append(statistics.mean(float(v) for v in values if v is not None))
    return out


def targets_table(results: list[dict[str, Any]], scenarios: list[str]) -> str:
    """Issue 17's targets for the default profile, and whether each is met."""
    profile = "default"
    lines = [
        "## Targets (issue 17, default profile)",
        "",
        "Per wheel FL, FR, RL, RR over the seeds: *mean_abs_err* of the final estimate, "
        "*late_err* of the estimate in force over the run's last third against the truth "
        "at each time (*late_err_drifting*: of each run's drifting wheel, one mean over the "
        "seeds); per run: the most *false* observations (all wheels) of any run, and "
        "how many replays *raised* (did not exit 0). – : a run ended without an estimate "
        "or no replay finished.",
        "",
        "| scenario | metric | at most | value | met |",
        "|---|---|---|---|---|",
    ]
    for scenario, metric, bound in TARGETS:
        if scenario not in scenarios:
            continue
        runs = [r for r in results if r["scenario"] == scenario]
        values = target_value(runs, metric, profile)
        met = all(v is not None and v <= bound + 1e-12 for v in values)
        digits = 0 if metric in ("false", "raised") else 4
        shown = ", ".join(_fmt(v, digits) for v in values)
        lines.append(f"| {scenario} | {metric} | {bound:g} | {shown} | {'yes' if met else 'no'} |")
    return "\n".join(lines) + "\n"


def _rate_class(ramp: float) -> str | None:
    """An application's class by its rate (bar/s): slow, mid, fast; None if unknown."""
    if not math.isfinite(ramp):
        return None
    if ramp <= SLOW_BAR_PER_S:
        return "slow"
    return "fast" if ramp >= FAST_BAR_PER_S else "mid"


def _event_mean(items: list[tuple[Any, float]]) -> tuple[float, float | None, int, int]:
    """Mean of the errors, its standard error over the events' means (the observations
    of one event share its errors), and how many observations and events."""
    by_event: dict[Any, list[float]] = defaultdict(list)
    for key, err in items:
        by_event[key].append(err)
    means = [math.fsum(v) / len(v) for v in by_event.values()]
    se = statistics.stdev(means) / math.sqrt(len(means)) if len(means) > 1 else None
    return math.fsum(e for _, e in items) / len(items), se, len(items), len(means)


def rate_split(
    runs: list[dict[str, Any]], profile: str = "default"
) -> dict[str, tuple[float, float | None, int, int]]:
    """The good observations' error by application rate (:func:`_rate_class`), over
    every wheel and seed: class -> (mean, standard error, observations, events)."""
    items: dict[str, list[tuple[Any, float]]] = defaultdict(list)
    for r in runs:
        score = r["scores"].get(profile)
        if score is None:
            continue
        for ws in score.wheels.values():
            for ramp, err in ws.obs_errors:
                cls = _rate_class(ramp)
                if cls is not None:  # an event is its seed and its drawn rate
                    items[cls].append(((r["seed"], ramp), err))
    return {cls: _event_mean(v) for cls, v in items.items()}


def _wheel_runs(runs: list[dict[str, Any]], profile: str) -> list[tuple[int, str, WheelScore]]:
    return [
        (r["seed"], w, r["scores"][profile].wheels[w])
        for r in runs
        if profile in r["scores"]
        for w in WHEELS
    ]


def _excess(ws: WheelScore) -> float | None:
    """The final estimate's error less the mean observation error's (bar)."""
    obs = ws.obs_mean_error
    if ws.abs_error is None or obs is None:
        return None
    return ws.abs_error - abs(obs)


def observations_table(scenario: str, runs: list[dict[str, Any]], profile: str = "default") -> str:
    """Issue 25: the default profile's final estimate beside its own observations."""
    lines = [
        f"#### {scenario}: the {profile} profile's estimate beside its observations",
        "",
        "| wheel | final err bar (mean; worst seed) | observation-mean err bar (mean; worst "
        "seed) | final − observation-mean bar (worst) | events to ±"
        f"{FINE_TOLERANCE_BAR} (median; never) | drift followed behind, events |",
        "|---|---|---|---|---|---|",
    ]
    every = _wheel_runs(runs, profile)
    for w in WHEELS:
        ws = [(seed, x) for seed, name, x in every if name == w]
        fin = [(x.abs_error, seed) for seed, x in ws if x.abs_error is not None]
        om = [(abs(m), seed) for seed, x in ws if (m := x.obs_mean_error) is not None]
        ex = [e for _, x in ws if (e := _excess(x)) is not None]
        fine = [x.events_to_fine for _, x in ws if x.events_to_fine is not None]
        lag = [x.drift_lag_events for _, x in ws if x.drift_lag_events is not None]

        def mean_worst(v: list[tuple[float, int]]) -> str:
            if not v:
                return "–"
            top = max(v)
            return f"{_fmt(_mean([a for a, _ in v]))}; {_fmt(top[0])} (seed {top[1]})"

        lines.append(
            "| "
            + " | ".join(
                [
                    w,
                    mean_worst(fin),
                    mean_worst(om),
                    _fmt(max(ex) if ex else None),
                    f"{_fmt(statistics.median(fine) if fine else None, 0)}; "
                    f"{len(ws) - len(fine)}/{len(ws)}",
                    ", ".join(f"{v:.1f}" for v in lag) if lag else "–",
                ]
            )
            + " |"
        )
    split = rate_split(runs, profile)
    parts = []
    for cls, label in (
        ("slow", f"≤ {SLOW_BAR_PER_S:g} bar/s"),
        ("mid", f"{SLOW_BAR_PER_S:g}–{FAST_BAR_PER_S:g}"),
        ("fast", f"≥ {FAST_BAR_PER_S:g}"),
    ):
        if cls in split:
            m, se, n, ne = split[cls]
            parts.append(f"{label}: {m:+.4f} ± {_fmt(se, 4)} ({n} observations, {ne} events)")
    rate_line = "; ".join(parts) or "no good observation"
    if "slow" in split and "fast" in split:
        rate_line += f"; slow − fast {split['slow'][0] - split['fast'][0]:+.4f}"
    worst = max(
        ((x.abs_error, seed, w) for seed, w, x in every if x.abs_error is not None),
        default=None,
    )
    lines += [
        "",
        "- observation error by the application's rate (every wheel and seed; mean ± its "
        f"standard error over the events): {rate_line}",
        "- worst wheel over all seeds: "
        + ("–" if worst is None else f"{worst[2]} of seed {worst[1]}, {worst[0]:.4f} bar"),
        "",
    ]
    return "\n".join(lines)


def targets25_rows(
    results: list[dict[str, Any]], scenarios: list[str], profile: str = "default"
) -> list[tuple[str, str, float, float | None]]:
    """Issue 25's targets: (scenario, metric, at most, value); None: not measured."""
    rows: list[tuple[str, str, float, float | None]] = []
    false_total = 0.0
    for sc in scenarios:
        runs = [r for r in results if r["scenario"] == sc]
        every = _wheel_runs(runs, profile)
        false_total += sum(x.false for _, _, x in every)
        if sc not in NOT_STEADY and every:
            drifting = {(r["seed"], r.get("drift_wheel")) for r in runs}
            ex = [
                e
                for seed, w, x in every
                if (seed, w) not in drifting and (e := _excess(x)) is not None
            ]
            fin = [x.abs_error for _, _, x in every]
            chain = sc == "realistic_chain" or sc.startswith("chain_")
            rows.append(
                (sc, "final − observation-mean (worst wheel)", EXCESS_BAR, max(ex, default=None))
            )
            known = [e for e in fin if e is not None]
            full = known if len(known) == len(fin) else []
            rows.append(
                (sc, "mean abs err", CHAIN_MEAN_BAR if chain else IDEAL_MEAN_BAR, _mean(full))
            )
            rows.append((sc, "worst wheel of any seed", WORST_WHEEL_BAR, max(full, default=None)))
        if sc == "drifting_brake" and every:
            late = [x.late_error for _, _, x in every]
            drifting = [
                r["scores"][profile].wheels[r["drift_wheel"]]
                for r in runs
                if profile in r["scores"] and r.get("drift_wheel")
            ]
            lags = [x.drift_lag_events for x in drifting if x.drift_lag_events is not None]
            known = [v for v in late if v is not None]
            rows.append(
                (
                    sc,
                    "late err (every wheel)",
                    DRIFT_LATE_BAR,
                    _mean(known) if len(known) == len(late) else None,
                )
            )
            dl = [x.late_error for x in drifting if x.late_error is not None]
            rows.append((sc, "late err (drifting wheel)", DRIFT_LATE_BAR, _mean(dl)))
            rows.append((sc, "drift followed behind, events", DRIFT_LAG_EVENTS, _mean(lags)))
        split = rate_split(runs, profile)
        if "slow" in split and "fast" in split:
            gap = abs(split["slow"][0] - split["fast"][0])
            rows.append((sc, "slow against fast, observation err apart", RATE_GAP_BAR, gap))
    rows.append(("every scenario", "false observations", 0.0, false_total))
    return rows


def targets25_table(results: list[dict[str, Any]], scenarios: list[str]) -> str:
    """Issue 25's targets for the default profile, and whether each is met."""
    lines = [
        "## Targets (issue 25, default profile)",
        "",
        "Per scenario over its seeds and wheels: the final estimate's error less the "
        "error of the mean of the wheel's own good observations (the worst wheel of any "
        "seed whose brake does not drift); the mean absolute error (idealised scenarios: "
        f"{IDEAL_MEAN_BAR:g} bar, the realistic chain {CHAIN_MEAN_BAR:g} bar); the worst wheel "
        "of any seed; a drifting brake's estimate in force over the last third and how many "
        "events it follows the drift behind; slow (≤ "
        f"{SLOW_BAR_PER_S:g} bar/s) against fast (≥ {FAST_BAR_PER_S:g} bar/s) applications' "
        "mean observation errors, where a scenario has both; the false observations of every "
        "run. – : a run ended without an estimate.",
        "",
        "| scenario | metric | at most | value | met |",
        "|---|---|---|---|---|",
    ]
    for sc, metric, bound, value in targets25_rows(results, scenarios):
        met = value is not None and value <= bound + 1e-12
        digits = 0 if metric == "false observations" else 4
        lines.append(
            f"| {sc} | {metric} | {bound:g} | {_fmt(value, digits)} | {'yes' if met else 'no'} |"
        )
    return "\n".join(lines) + "\n"


#: what a new ``--out`` file starts with (an existing one keeps its own text)
INTRO = """# Accuracy benchmark

Simulated trucks (`apest simulate`, docs/simulator.md) with known per-wheel
application pressures, replayed with the `thesis` and the `default` profile and
scored against the truth (`apest/sim/score.py`).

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
over the runs that did; "never" counts the runs that did not), and the mean absolute
error of the estimate in force over the run's last third against the truth at each
time (a drifting brake's truth moves; `score.py`'s `in_force_error`). A replay that
raised is named under its table and left out of the columns. The truth of the
realistic-chain scenarios is in the pressure sensor's scale and, for a drifting
brake, the value at the end of the run (docs/simulator.md). The rows *default, coach
bus* are the same drive re-encoded onto a foreign bus (two DBCs, 11-bit ids, Motorola
wheel speeds at 50 Hz, multiplexed kPa pressures, value-table flags, unrelated
traffic: tests/foreign_layout.py) and replayed with the default profile.

Under each scenario, the default profile's estimate beside its own observations
(issue 25), per wheel over the seeds: the final estimate's absolute error and the
absolute error of the mean of the wheel's good observations (each against the truth
at its time), their mean and the worst seed; the final error less the observation
mean's, at its worst; how many accepted observations the estimate needed to get and
stay within ±{fine} bar of the truth at each one's time; for a drifting brake, how
many events its estimate in force follows the truth behind over the run's last
third. Then the observations' error split by the application's rate (the driver's
ramp), and the worst wheel of any seed.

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


def _markers(section: str) -> tuple[str, str]:
    """The lines that open and close ``section`` in the output file."""
    return (
        f"<!-- begin bench/accuracy.py {section}: generated, edit outside these markers -->",
        f"<!-- end bench/accuracy.py {section} -->",
    )


def section_span(text: str, section: str) -> tuple[int, int] | None:
    """Where ``section``'s generated part lies in ``text``: [start, end) of what lies
    between its markers, or None if it has none; ValueError for markers out of order.

    >>> b, e = _markers("main")
    >>> text = f"intro\\n{b}\\nold\\n{e}\\nnotes\\n"
    >>> a, z = section_span(text, "main"); text[a:z]
    '\\nold\\n'
    """
    begin, end = _markers(section)
    i, j = text.find(begin), text.find(end)
    if i < 0 and j < 0:
        return None
    if i < 0 or j < i or text.count(begin) > 1 or text.count(end) > 1:
        raise ValueError(f"the markers of section {section!r} are missing, doubled or out of order")
    return i + len(begin), j


def spliced(old: str | None, section: str, body: str, intro: str) -> str:
    """The output file's text: ``old`` with ``section``'s generated part replaced by
    ``body`` (appended, markers and all, if it has none); ``intro`` then the section for
    a new file.

    >>> once = spliced(None, "main", "A", "# T\\n")
    >>> twice = spliced(once.replace("# T", "# T, edited"), "main", "B", "")
    >>> twice.startswith("# T, edited") and "\\nB\\n" in twice and "A" not in twice
    True
    """
    begin, end = _markers(section)
    block = f"\n{body.strip()}\n"
    if old is None:
        return f"{intro}{begin}{block}{end}\n"
    span = section_span(old, section)
    if span is None:
        return f"{old.rstrip()}\n\n{begin}{block}{end}\n"
    return old[: span[0]] + block + old[span[1] :]


def check_out(path: Path, section: str) -> str | None:
    """Why ``--out`` cannot take the section (one line), checked before any run."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        return f"--out {path}: the folder {folder} does not exist"
    if not os.access(folder, os.W_OK):
        return f"--out {path}: the folder {folder} is not writable"
    if path.exists():
        if not path.is_file():
            return f"--out {path}: not a file"
        try:
            section_span(path.read_text(encoding="utf-8"), section)
        except (OSError, UnicodeDecodeError) as exc:
            return f"--out {path}: cannot read it ({exc})"
        except ValueError as exc:
            return f"--out {path}: {exc}"
    return None


def run_all(tasks: list[Task], jobs: int, stream: TextIO) -> list[dict[str, Any]]:
    """Every task in ``jobs`` worker processes, in the tasks' order (progress as
    :func:`_runs.run_all` shows it)."""

    def note(r: dict[str, Any]) -> str:
        raised = f" ({len(r['raised'])} replays raised)" if r["raised"] else ""
        return f"{r['scenario']} seed {r['seed']}{raised}"

    order = {(t[0], t[1]): i for i, t in enumerate(tasks)}
    done = _runs.run_all(
        run_one,
        tasks,
        jobs,
        label="accuracy",
        note=note,
        seconds=lambda r: sum(r["replay_s"].values()) + r["sim_s"],
        stream=stream,
    )
    done.sort(key=lambda r: order[r["scenario"], r["seed"]])
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds 1..N per scenario (default 5)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the file whose section this run regenerates (default: docs/accuracy.md for "
        "the whole matrix or --holdout; none, the tables on stdout only, for other runs)",
    )
    ap.add_argument(
        "--section",
        default=None,
        help="the section of --out this run owns (default: main, or holdout with --holdout)",
    )
    ap.add_argument("--duration", type=float, default=None, help="override every run's length")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated names")
    ap.add_argument(
        "--component-seeds",
        type=int,
        default=3,
        help="seeds per scenario that also run each issue-6 component on its own (0: none)",
    )
    ap.add_argument(
        "--holdout",
        action="store_true",
        help="trucks no test has seen (apest simulate --holdout): other streams, wider ranges",
    )
    ap.add_argument(
        "--no-foreign",
        action="store_true",
        help=f"leave out the foreign-bus replay of {', '.join(FOREIGN_SCENARIOS)}",
    )
    ap.add_argument(
        "--replay",
        choices=("fast", "stream"),
        default="fast",
        help="the fast replay of apest replay (default) or the streaming one (--no-fast)",
    )
    args = ap.parse_args(argv)
    scenarios = [s for s in args.scenarios.split(",") if s]
    section = args.section or ("holdout" if args.holdout else "main")
    if not section.replace("_", "").replace("-", "").isalnum():
        print(f"--section {section!r}: letters, digits, - and _ only", file=sys.stderr)
        return 2
    out: Path | None = args.out
    if out is None and (args.holdout or scenarios == list(SCENARIOS)):
        out = ROOT / "docs" / "accuracy.md"  # the documented runs
    if out is not None:
        problem = check_out(out, section)
        if problem is not None:
            print(problem, file=sys.stderr)
            return 2

    def variants(scenario: str, seed: int) -> tuple[str, ...]:
        extra = scenario in COMPONENT_SCENARIOS and seed <= args.component_seeds
        foreign = (FOREIGN,) if scenario in FOREIGN_SCENARIOS and not args.no_foreign else ()
        return PROFILES + foreign + (tuple(COMPONENTS) if extra else ())

    tasks: list[Task] = [
        (s, seed, args.duration, variants(s, seed), args.holdout, args.replay)
        for s in scenarios
        for seed in range(1, args.seeds + 1)
    ]
    t0 = time.perf_counter()
    results = run_all(tasks, args.jobs, sys.stderr)
    wall = time.perf_counter() - t0
    command = ".venv/bin/python bench/accuracy.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    parts = [f"Regenerate this section with\n\n    {command.strip()}\n"]
    for s in scenarios:
        runs = [r for r in results if r["scenario"] == s]
        table = scenario_table(s, runs) + "\n" + observations_table(s, runs)
        print(table)
        parts.append(table)
    if any(sc in scenarios for sc, _, _ in TARGETS):
        targets = targets_table(results, scenarios)
        print(targets)
        parts.append(targets)
    targets = targets25_table(results, scenarios)
    print(targets)
    parts.append(targets)
    if args.component_seeds > 0:
        comp = components_table(results, [s for s in scenarios if s in COMPONENT_SCENARIOS])
        print(comp)
        parts.append(comp)
    sim_rate = sum(r["sim_duration_s"] for r in results) / sum(r["sim_s"] for r in results)
    replay = {
        p: sum(r["sim_duration_s"] for r in results) / sum(r["replay_s"][p] for r in results)
        for p in PROFILES
    }
    raised = sum(len(r["raised"]) for r in results)
    footer = (
        f"Simulated {len(results)} runs ({sum(r['sim_duration_s'] for r in results) / 3600:.1f} h "
        f"of driving{', holdout trucks' if args.holdout else ''}): simulator {sim_rate:.0f}x "
        f"real time, {args.replay} replay "
        + ", ".join(f"{p} {v:.0f}x" for p, v in replay.items())
        + f" real time (one core each); {raised} replays raised; {wall:.0f} s wall with "
        f"{args.jobs} jobs. Code: {code_version()}."
    )
    print(footer)
    parts.append(footer + "\n")
    if out is None:
        print("not the whole matrix and no --out: the tables are on stdout only", file=sys.stderr)
        return 0
    old = out.read_text(encoding="utf-8") if out.exists() else None
    intro = INTRO.format(tol=TOLERANCE_BAR, fine=FINE_TOLERANCE_BAR)
    with AtomicOutput(out, newline="\n") as fh:  # the old file stays whole until then
        fh.write(spliced(old, section, "\n".join(parts), intro))
    print(f"wrote section {section} of {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
