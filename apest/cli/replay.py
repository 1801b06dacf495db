"""``apest replay LOG``: replay a recorded log and report each wheel's estimate."""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from apest.cli.options import add_config, add_log_format, add_profile
from apest.cli.usage import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a recorded CAN log and report each wheel's estimate",
        description=(
            "Replay a CAN log (candump -l and other formats) through the estimator, "
            "exactly as the live daemon would run, and print a per-wheel summary. "
            "Bad lines are counted and reported with their line numbers."
        ),
        epilog=(
            "Decode the published frames with the DBC apest dbc writes: apest dbc --out "
            "apest.dbc; python -m cantools decode apest.dbc < FRAMES"
        ),
    )
    p.add_argument("log", metavar="LOG", help="the log file (candump -l: '(t) can0 18FF100B#...')")
    add_config(p)
    add_profile(p)
    p.add_argument("--json", metavar="REPORT", help="write the report (docs/interface.md) here")
    p.add_argument(
        "--out-log", metavar="FRAMES", help="write the published frames as a candump -l log"
    )
    add_log_format(p)
    p.add_argument("--strict", action="store_true", help="stop at the first bad line (exit 1)")
    p.add_argument(
        "--no-fast",
        action="store_true",
        help="use the streaming reader instead of the bulk one (same results, slower)",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no summary table, no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from apest.config import ConfigError, load_config
    from apest.replay.bulk import fast_replay_log
    from apest.replay.report import summary_table
    from apest.replay.streaming import StrictError, replay_log

    try:
        config = load_config(args.config, profile=args.profile)
        result = (replay_log if args.no_fast else fast_replay_log)(
            args.log,
            config,
            out_log=args.out_log,
            progress=not args.quiet,
            strict=args.strict,
            fmt=args.log_format,
        )
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    except FileNotFoundError as exc:
        raise UsageError(str(exc).replace("[Errno 2] ", "")) from None
    except IsADirectoryError as exc:
        raise UsageError(str(exc)) from None
    except (PermissionError, UnicodeDecodeError) as exc:
        raise UsageError(f"cannot read {args.log}: {exc}") from None
    except StrictError as exc:
        print(f"apest replay: {exc}", file=sys.stderr)
        return 1
    report = result.report
    if args.json:
        tmp = f"{args.json}.tmp{os.getpid()}"
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=2)
            fh.write("\n")
        os.replace(tmp, args.json)
    from apest.io.codec import no_speed_frames

    if (problem := no_speed_frames(report)) is not None:
        raise UsageError(problem)  # the config does not fit the log: one line, exit 2
    if not args.quiet:
        print(summary_table(report))
        rate = result.frames / result.elapsed_s if result.elapsed_s > 0 else 0.0
        print(
            f"\n{result.frames} frames, {result.ticks} ticks in {result.elapsed_s:.1f} s "
            f"({rate:,.0f} frames/s); {result.published} frames published"
        )
    if result.bad_line_count:
        first = result.bad_lines[0]
        print(
            f"apest replay: {result.bad_line_count} bad lines skipped "
            f"(first: line {first.lineno}: {first.reason})",
            file=sys.stderr,
        )
    missing = report["never_seen_messages"]
    if missing:
        print(
            f"apest replay: these input messages were never seen: {', '.join(missing)}",
            file=sys.stderr,
        )
    return 0
