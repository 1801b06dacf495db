"""A steady and a drifting brake through the change-aware filter and the variance-aware one.

Simulates one ``drifting_brake`` truck (an hour; one wheel's application pressure
drifts by about 0.1 bar, the others stay) and replays it twice with the default
profile: as it is (``filter.kind = "change"``) and with the variance-aware
filter (``kind = "variance"``, 0.002 bar of process noise per event). Prints, per
wheel, the final estimate's error, the error of the mean of the wheel's own
observations and the error of the estimate in force over the last third, and
draws (``--plot``, default docs/change_filter.png; needs matplotlib) the drifting
wheel and the first steady one (in FL, FR, RL, RR order): the truth, the
observations, and both estimates in force.

    .venv/bin/python bench/filter_tracks.py [--seed 2] [--plot docs/change_filter.png]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run from a checkout without installing
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import _runs  # noqa: E402

#: the filters compared: the default profile, and the same with the variance-aware filter
FILTERS = {
    "change-aware (default)": "",
    "variance-aware (issue 17)": (
        "[estimator.filter]\nkind = 'variance'\nprocess_noise_bar = 0.002\n"
    ),
}


def replay_both(seed: int) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The truth, and each filter's replay report, of one drifting_brake truck."""
    from apest.config import parse_config
    from apest.replay import fast_replay_log
    from apest.sim.output import write_outputs

    reports = {}
    with tempfile.TemporaryDirectory(prefix="apest-filter-") as tmp:
        log, truth_path = Path(tmp) / "run.log", Path(tmp) / "truth.json"
        truth = write_outputs("drifting_brake", seed, log, truth_path, None)
        for name, overlay in FILTERS.items():
            print(f"replaying with the {name} filter", file=sys.stderr, flush=True)
            reports[name] = fast_replay_log(log, parse_config(overlay)).report
    return truth, reports


def in_force(report_wheel: dict[str, Any]) -> tuple[list[float], list[float]]:
    """The estimate in force as a step function: (times, estimates)."""
    obs = sorted(
        (float(o["t"]), float(o["estimate_bar"]))
        for o in report_wheel["observations"]
        if o.get("estimate_bar") is not None
    )
    return [t for t, _ in obs], [e for _, e in obs]


def plot(
    truth: dict[str, Any], reports: dict[str, dict[str, Any]], wheels: list[str], path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from apest.sim.score import LOG_START, truth_at

    fig, axes = plt.subplots(len(wheels), 1, figsize=(7.5, 2.6 * len(wheels)), sharex=True)
    first = next(iter(reports.values()))
    for ax, w in zip(axes, wheels, strict=True):
        obs = [
            (float(o["t"]), float(o["pressure_bar"])) for o in first["wheels"][w]["observations"]
        ]
        minutes = [(t - LOG_START) / 60.0 for t, _ in obs]
        ax.plot(minutes, [p for _, p in obs], ".", color="0.6", ms=3, label="observations")
        grid = [LOG_START + 10.0 * k for k in range(int(truth["duration_s"] // 10) + 1)]
        ax.plot(
            [(t - LOG_START) / 60 for t in grid],
            [truth_at(truth, w, t) for t in grid],
            "k-",
            lw=1.2,
            label="truth",
        )
        for (name, rep), colour in zip(reports.items(), ("C0", "C3"), strict=True):
            ts, es = in_force(rep["wheels"][w])
            ax.step([(t - LOG_START) / 60 for t in ts], es, where="post", color=colour, label=name)
        moving = bool(truth["wheels"][w].get("application_pressure_track"))
        ax.set_title(f"{w}: {'drifting' if moving else 'steady'}", fontsize=9, loc="left")
        ax.set_ylabel("bar")
        lo = min(truth_at(truth, w, t) for t in grid) - 0.05
        hi = max(truth_at(truth, w, t) for t in grid) + 0.05
        ax.set_ylim(lo, hi)
    axes[-1].set_xlabel("minutes")
    axes[0].legend(loc="upper left", fontsize=7, ncols=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    from apest.sim.score import score_wheel

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=2, help="the drifting_brake seed (default 2)")
    ap.add_argument("--plot", type=Path, default=ROOT / "docs" / "change_filter.png")
    ap.add_argument("--no-plot", action="store_true", help="print the table only")
    args = ap.parse_args(argv)
    refused = None if args.no_plot else _runs.plot_refused(args.plot)
    if refused:
        print(refused, file=sys.stderr)
        return 2
    truth, reports = replay_both(args.seed)
    drifting = truth["chain"]["drift"]["wheel"]
    print(f"drifting_brake seed {args.seed}: {drifting} drifts; errors in bar\n")
    print("| filter | wheel | final err | observation-mean err | last-third err |")
    print("|---|---|---|---|---|")
    for name, rep in reports.items():
        for w in truth["wheels"]:
            s = score_wheel(truth, w, rep["wheels"][w])
            om = s.obs_mean_error
            cells = [
                f"{s.abs_error:.4f}" if s.abs_error is not None else "–",
                f"{abs(om):.4f}" if om is not None else "–",
                f"{s.late_error:.4f}" if s.late_error is not None else "–",
            ]
            mark = " (drifts)" if w == drifting else ""
            print(f"| {name} | {w}{mark} | " + " | ".join(cells) + " |")
    if not args.no_plot:
        steady = next(w for w in truth["wheels"] if w != drifting)  # the first in order
        plot(truth, reports, [drifting, steady], args.plot)
        print(f"\nwrote {args.plot}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
