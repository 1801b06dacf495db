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
    p.add_argument("--plot", metavar="FILE.png", help="draw the per-wheel figure here")
    p.add_argument("--title", help="figure title (default: the log's name and profile)")
    p.set_defaults(func=run)


def _load(path: str) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path} is not JSON: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("wheels"), dict):
        raise UsageError(f"{path}: not a replay report (no 'wheels' table)")
    return data


def run(args: argparse.Namespace) -> int:
    from apest.plots.report import plot_report

    report = _load(args.report)
    try:
        if args.plot:
            plot_report(report, args.plot, title=args.title)
            print(f"wrote {args.plot}")
            return 0
        for name, w in report["wheels"].items():
            est = w.get("estimate_bar")
            print(
                f"{name}  {w.get('state', '?'):8}  "
                f"{'-' if est is None else f'{est:.3f}':>6} bar  "
                f"{len(w.get('observations', []))} observations, "
                f"{len(w.get('rejected_events', []))} rejected"
            )
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{args.report}: malformed report ({exc!r})") from None
    return 0
