"""``apest demo``: simulate a ten-minute all-wheel drive, replay it, plot it.

The figure (:mod:`apest.plots.demo`) follows the thesis's Figures 19-21.

    apest demo --out out/demo --minutes 10
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from apest.cli.usage import UsageError

WHEELS = ("FL", "FR", "RL", "RR")


def register(subparsers: Any) -> None:
    """Add the ``demo`` sub-command (see :mod:`apest.cli`)."""
    p = subparsers.add_parser(
        "demo",
        help="simulate a short drive, replay it and plot the estimate against the truth",
        description=(
            "Simulate an all-wheel brake drive (apest simulate), replay it (apest replay) "
            "and write DIR/demo.log, DIR/truth.json, DIR/report.json and DIR/demo.png."
        ),
    )
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="directory (out/demo)")
    p.add_argument("--minutes", type=float, default=10.0, help="length of the drive (10)")
    p.add_argument("--seed", type=int, default=1, help="simulator seed (1)")
    p.add_argument("--scenario", default="all_wheels_flat", help="scenario (all_wheels_flat)")
    p.add_argument(
        "--profile", choices=["default", "thesis"], help="estimator profile (default: default)"
    )
    p.set_defaults(func=run)


def estimate_table(truth: dict[str, Any], report: dict[str, Any]) -> str:
    """Per-wheel estimate against truth, as an aligned text table.

    >>> t = {"wheels": {w: {"application_pressure_bar": 0.4} for w in WHEELS}, "events": []}
    >>> r = {"wheels": {w: {"estimate_bar": None, "state": "init", "observations": [],
    ...                     "rejected_events": []} for w in WHEELS}}
    >>> print(estimate_table(t, r).splitlines()[2])
    FL     0.400         -      -  init          0         0      0
    """
    from apest.sim.score import score_wheel
    from apest.text import table

    head = ("wheel", "truth", "estimate", "error", "state", "observed", "rejected", "false")
    rows = [head]
    for w in WHEELS:
        rep = report["wheels"][w]
        s = score_wheel(truth, w, rep)
        est = rep["estimate_bar"]
        rows.append(
            (
                w,
                f"{s.truth_bar:.3f}",
                "-" if est is None else f"{est:.3f}",
                "-" if s.abs_error is None else f"{est - s.truth_bar:+.3f}",
                str(rep["state"]),
                str(len(rep["observations"])),
                str(len(rep["rejected_events"])),
                str(s.false + s.unbraked + s.in_reject),
            )
        )
    return table(rows, right={1, 2, 3, 5, 6, 7})


def _directory(out: Path) -> None:
    """``--out``: an existing directory, or one created now (with its parents)."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; the demo writes a directory of files")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create it ({exc.strerror or exc})") from None


def run(args: argparse.Namespace) -> int:
    from apest.config import ConfigError, load_config
    from apest.extras import require
    from apest.io.atomic import AtomicOutput, Output, check_outputs
    from apest.plots.demo import plot
    from apest.replay.streaming import replay_log
    from apest.sim.output import write_outputs
    from apest.sim.scenarios import ScenarioError

    if not (0.0 < args.minutes <= 600.0) or not math.isfinite(args.minutes):
        raise UsageError("--minutes must be in (0, 600]")
    require("matplotlib", "plot")  # the figure comes last: know now that it can be drawn
    try:
        config = load_config(profile=args.profile)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    out: Path = args.out
    _directory(out)
    log, truth_path = out / "demo.log", out / "truth.json"
    report_path, png = out / "report.json", out / "demo.png"
    scenario = Path(args.scenario)
    check_outputs(
        [Output("--out", p) for p in (log, truth_path, report_path, png)],
        [("the scenario", scenario if scenario.is_file() else None)],
    )
    try:
        truth = write_outputs(args.scenario, args.seed, log, truth_path, args.minutes * 60.0)
    except (ScenarioError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    print(
        f"simulated {args.scenario} seed {args.seed}: {len(truth['events'])} brake events -> {log}"
    )
    result = replay_log(log, config, progress=True, trace=True)
    report = result.report
    with AtomicOutput(report_path) as fh:
        fh.write(json.dumps(report, indent=2) + "\n")
    print(estimate_table(truth, report))
    if result.trace is None or len(result.trace["t"]) == 0:
        print("no aligned samples to plot")
        return 0
    plot(png, truth, report, result.trace, "FL")
    print(f"wrote {png}")
    return 0
