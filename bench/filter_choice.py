"""Which recursive filter: candidates replayed over the same observations.

Each scenario is simulated with seeds 1..N and replayed once with the default
profile; the (observation, variance) pairs every wheel's filter receives are
recorded (by wrapping ``WheelEstimator._observe`` in the worker: the observations
do not depend on the filter but for the fit's starting point). Each candidate filter
then runs over the recorded sequences alone, in milliseconds:

- ``variance q=0.002``: the variance-aware filter, a random walk of 0.002 bar
  per event (``filter.kind = "variance"``);
- ``variance q=0``: the same without process noise, the precision-weighted mean of
  all observations (it cannot follow a drift);
- ``IMM``: an interacting-multiple-model filter of a constant and a random walk of
  0.004 bar per event, switching with probability 0.01 and back with 0.1 per event
  (Blom and Bar-Shalom's mixing, written here for the comparison only);
- ``change-aware``: apest.core.change_filter, the default profile's.

Prints per scenario, for the wheels whose brake is steady, the final estimate's mean
absolute error and its worst wheel, and for drifting brakes the mean absolute error
of the estimate in force over the run's last third. A line per finished run shows
the progress.

    .venv/bin/python bench/filter_choice.py [--seeds 3] [--jobs 2] [--scenarios ...]
"""

from __future__ import annotations

import argparse
import bisect
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import _runs  # noqa: E402
import accuracy  # noqa: E402

from apest.core.change_filter import ChangeAwareFilter  # noqa: E402
from apest.core.recursive_filter import VarianceAwareFilter  # noqa: E402

#: accuracy.py's matrix, but the drive that never brakes (it gives a filter nothing)
SCENARIOS = tuple(s for s in accuracy.SCENARIOS if s != "no_braking")


class Filter(Protocol):
    estimate: float
    last_gated: bool

    def update(self, p_obs: float, var: float | None = None) -> float: ...


class Imm:
    """A two-model IMM of a constant (model 0) and a random walk (model 1), gated as the
    variance-aware filter gates (4 sigma of the mixed prediction; three in a row relearn)."""

    def __init__(self, q1: float = 0.004, p01: float = 0.01, p10: float = 0.1) -> None:
        self.q = (0.0, q1 * q1)
        self.trans = ((1.0 - p01, p01), (p10, 1.0 - p10))
        self.m = [0.4, 0.4]
        self.p = [0.15**2, 0.15**2]
        self.mu = [p10 / (p01 + p10), p01 / (p01 + p10)]
        self.estimate, self.count, self.outliers, self.last_gated = 0.4, 0, 0, False

    def update(self, z: float, var: float | None = None) -> float:
        r = max(var if var is not None and math.isfinite(var) else 2.5e-5, 2.5e-5)
        c = [sum(self.trans[i][j] * self.mu[i] for i in range(2)) for j in range(2)]
        mix = [[self.trans[i][j] * self.mu[i] / c[j] for i in range(2)] for j in range(2)]
        m0 = [sum(mix[j][i] * self.m[i] for i in range(2)) for j in range(2)]
        p0 = [
            sum(mix[j][i] * (self.p[i] + (self.m[i] - m0[j]) ** 2) for i in range(2))
            for j in range(2)
        ]
        prior = [p0[j] + self.q[j] for j in range(2)]
        mc = c[0] * m0[0] + c[1] * m0[1]
        pc = sum(c[j] * (prior[j] + (m0[j] - mc) ** 2) for j in range(2))
        if self.count >= 3 and (z - mc) ** 2 > 16.0 * (pc + r):
            self.outliers += 1
            self.last_gated = self.outliers < 3
            if self.last_gated:
                return self.estimate
            prior, m0 = [0.15**2, 0.15**2], [mc, mc]
        self.outliers, self.last_gated = 0, False
        like = []
        for j in range(2):
            s = prior[j] + r
            v = z - m0[j]
            like.append(math.exp(-0.5 * v * v / s) / math.sqrt(s))
            gain = prior[j] / s
            self.m[j] = m0[j] + gain * v
            self.p[j] = (1.0 - gain) * prior[j]
        total = like[0] * c[0] + like[1] * c[1]
        self.mu = [like[j] * c[j] / total for j in range(2)] if total > 0.0 else c
        self.estimate = self.mu[0] * self.m[0] + self.mu[1] * self.m[1]
        self.count += 1
        return self.estimate


CANDIDATES: dict[str, Callable[[], Filter]] = {
    "variance q=0.002": lambda: VarianceAwareFilter(0.4, 0.15, 0.002),
    "variance q=0": lambda: VarianceAwareFilter(0.4, 0.15, 0.0),
    "IMM": Imm,
    "change-aware": lambda: ChangeAwareFilter(0.4, 0.15, 0.003),
}


def record(task: tuple[str, int]) -> dict[str, Any]:
    """Simulate and replay one (scenario, seed); each wheel's filter inputs (a worker)."""
    import apest.core.wheel as wheel_module
    from apest.config import load_config
    from apest.replay import fast_replay_log
    from apest.sim.output import write_outputs

    scenario, seed = task
    seen: dict[str, list[tuple[float, float, float | None]]] = {}
    original = wheel_module.WheelEstimator._observe

    def observe(self: Any, ev: Any, var: float | None, out: list[Any]) -> None:
        seen.setdefault(self.name, []).append((ev.t, ev.pressure_bar, var))
        original(self, ev, var, out)

    wheel_module.WheelEstimator._observe = observe  # type: ignore[method-assign]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="apest-filter-") as tmp:
        log, truth_path = Path(tmp) / "run.log", Path(tmp) / "truth.json"
        truth = write_outputs(scenario, seed, log, truth_path, None)
        fast_replay_log(log, load_config(profile="default"))
    return {"scenario": scenario, "seed": seed, "truth": truth, "seen": seen,
            "seconds": time.perf_counter() - t0}  # fmt: skip


def evaluate(run: dict[str, Any], make: Callable[[], Filter]) -> list[tuple[str, bool, float]]:
    """(wheel, whether it drifts, its error) per wheel: the final estimate's absolute
    error for a steady brake, the estimate in force over the last third's for a drifting
    one."""
    from apest.sim.score import LOG_START, truth_at

    truth = run["truth"]
    end = LOG_START + float(truth["duration_s"])
    out = []
    for w, seq in run["seen"].items():
        f = make()
        steps = []
        for t, p, var in seq:
            steps.append((t, f.update(p, var)))
        drifts = bool(truth["wheels"][w].get("application_pressure_track"))
        if not drifts:
            out.append((w, False, abs(f.estimate - truth_at(truth, w, end))))
            continue
        times = [t for t, _ in steps]
        errors = []
        for k in range(int(truth["duration_s"] / 3.0)):
            t = end - k
            i = bisect.bisect_right(times, t)
            if i:
                errors.append(abs(steps[i - 1][1] - truth_at(truth, w, t)))
        out.append((w, True, statistics.mean(errors)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 1..N per scenario (default 3)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated names")
    args = ap.parse_args(argv)
    scenarios = [s for s in args.scenarios.split(",") if s]
    tasks = [(s, seed) for s in scenarios for seed in range(1, args.seeds + 1)]
    runs = _runs.run_all(record, tasks, args.jobs, label="filter_choice")
    print(f"{args.seeds} seeds per scenario; bar. Steady brakes: the final estimate's mean")
    print("absolute error (worst wheel); drifting brakes: the estimate in force over the")
    print("last third.\n")
    print("| scenario | " + " | ".join(CANDIDATES) + " |")
    print("|---|" + "---|" * len(CANDIDATES))
    for sc in scenarios:
        cells = []
        for make in CANDIDATES.values():
            rows = [x for r in runs if r["scenario"] == sc for x in evaluate(r, make)]
            steady = [e for _, d, e in rows if not d]
            drift = [e for _, d, e in rows if d]
            cell = f"{statistics.mean(steady):.4f} ({max(steady):.4f})" if steady else "–"
            if drift:
                cell += f"; drifting {statistics.mean(drift):.4f}"
            cells.append(cell)
        print(f"| {sc} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
