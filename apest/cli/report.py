"""``apest report REPORT.json [--plot FILE.png]``: a replay report's table, or its figure.

apest replay drive.log --json drive.json
apest report drive.json --plot drive.png
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from apest.cli.usage import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help="show a replay report (JSON): the per-wheel table, or --plot a figure",
        description=(
            "Read a report written by 'apest replay --json' and print its per-wheel "
            "table, or draw one panel per wheel: observations, the estimate's path, the "
            "final estimate with its spread, and the rejected events by reason."
        ),
    )
    p.add_argument("report", metavar="REPORT.json", help="a replay report (docs/interface.md)")
    p.add_argument(
        "--plot", metavar="FILE.png", help="draw the per-wheel figure here (.png, .svg or .pdf)"
    )
    p.add_argument("--title", help="figure title (default: the log's name and profile)")
    p.set_defaults(func=run)


#: keys every replay report has (docs/interface.md, Replay report)
REPORT_KEYS = ("apest_version", "frames", "wheels")
#: keys every wheel of one has
WHEEL_KEYS = ("estimate_bar", "state", "observations", "rejected_events")


def _load(path: str) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except IsADirectoryError:
        raise UsageError(f"{path} is a directory, not a report") from None
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path} is not JSON ({exc}); is it a replay report?") from None
    check_report(data, path)
    report: dict[str, Any] = data
    return report


def check_report(data: Any, path: str) -> None:
    """Refuse (one line) a JSON that is not a replay report: a simulator's truth, a
    fleet's or anything else.

    >>> try:
    ...     check_report({"scenario": "x", "seed": 1, "events": [], "wheels": {}}, "t.json")
    ... except UsageError as exc:
    ...     print(exc)  # doctest: +ELLIPSIS
    t.json is a simulator's ground truth, not a replay report (apest replay LOG --json ...)
    """
    hint = "apest replay LOG --json REPORT writes one"
    if isinstance(data, dict) and "scenario" in data and "events" in data:
        raise UsageError(f"{path} is a simulator's ground truth, not a replay report ({hint})")
    if not isinstance(data, dict):
        raise UsageError(f"{path}: not a replay report: a JSON {type(data).__name__} ({hint})")
    missing = [k for k in REPORT_KEYS if k not in data]
    wheels = data.get("wheels")
    if missing or not isinstance(wheels, dict):
        raise UsageError(
            f"{path}: not a replay report (no {', '.join(missing) or 'wheels table'}; {hint})"
        )
    for name, w in wheels.items():
        lacks = [k for k in WHEEL_KEYS if not isinstance(w, dict) or k not in w]
        if lacks:
            raise UsageError(f"{path}: not a replay report (wheel {name} has no {lacks[0]})")


def run(args: argparse.Namespace) -> int:
    from apest.extras import require
    from apest.io.atomic import Output, check_outputs
    from apest.plots import FORMATS

    if args.plot:  # before reading anything: the figure must be possible
        check_outputs(
            [Output("--plot", args.plot, tuple(FORMATS), "a figure")],
            [("the report", args.report)],
        )
        require("matplotlib", "plot")
    report = _load(args.report)
    try:
        if args.plot:
            from apest.plots.report import plot_report

            plot_report(report, args.plot, title=args.title)
            print(f"wrote {args.plot}")
            return 0
        from apest.replay.report import summary_table

        print(summary_table(report))
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{args.report}: malformed report ({exc!r})") from None
    return 0
