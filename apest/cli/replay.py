"""``apest replay LOG``: replay a recorded log and report each wheel's estimate."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from apest.cli.options import (
    LOG_SUFFIXES,
    add_config,
    add_lock_offset,
    add_log_format,
    add_profile,
    config_inputs,
    lock_offset_s,
)
from apest.cli.usage import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a recorded CAN log and report each wheel's estimate",
        description=(
            "Replay a CAN log (candump -l and other formats) through the estimator, "
            "exactly as the live daemon would run, and print a per-wheel summary. "
            "Bad lines are counted and reported with their line numbers. No output may "
            "be one of the inputs; each is written whole or not at all."
        ),
        epilog=(
            "Decode the published frames with apest's output DBC: apest dbc --out apest.dbc, "
            "then python -m cantools decode apest.dbc < FRAMES"
        ),
    )
    p.add_argument(
        "log",
        metavar="LOG",
        help="the log file (candump -l: '(t) can0 18FF100B#...'), or - for standard input "
        "(candump -L can0 | apest replay -)",
    )
    add_config(p)
    add_profile(p)
    p.add_argument(
        "--json", metavar="REPORT", help="write the report (docs/interface.md) here; - for stdout"
    )
    p.add_argument(
        "--out-log",
        metavar="FRAMES",
        help="write the published frames as a candump -l log (.log, .txt; .gz, .xz or .bz2 "
        "compressed); - for stdout",
    )
    add_log_format(p)
    p.add_argument("--strict", action="store_true", help="stop at the first bad line (exit 1)")
    p.add_argument(
        "--no-fast",
        action="store_true",
        help="use the streaming reader instead of the bulk one (same results, slower)",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no summary table, no progress bar")
    add_lock_offset(p)
    p.add_argument(
        "--state",
        metavar="STATE_JSON",
        help="start from this learned state (the daemon's state.json), as the daemon did",
    )
    p.add_argument(
        "--verify",
        action="store_true",
        help="the log is a candump of a bus apest ran on: check that every estimate frame "
        "the daemon sent is one this replay publishes (per wheel: matched, differing); "
        "exit 1 at a difference, naming its time, wheel and both values",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from apest.config import ConfigError, load_config, with_lock_offset
    from apest.io.atomic import AtomicOutput, Output, check_outputs, is_stdio
    from apest.replay.bulk import fast_replay_log
    from apest.replay.report import no_speed_frames, nothing_read, summary_table
    from apest.replay.streaming import StrictError, replay_log
    from apest.text import group_digits

    try:
        config = load_config(args.config, profile=args.profile)
        config = with_lock_offset(config, lock_offset_s(args))
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    check_outputs(
        [
            Output("--json", args.json, stdout=True),
            Output(
                "--out-log",
                args.out_log,
                LOG_SUFFIXES,
                "apest writes a candump -l log here",
                stdout=True,
                compressed=True,
            ),
        ],
        [
            ("the log", args.log),
            *([("the state", args.state)] if args.state else []),
            *config_inputs(args.config, config),
        ],
    )
    state = _state(args.state, config) if args.state else None
    if args.verify:
        return _verify(args, config, state)
    #: stdout carries the report or the frames: the table stays out of it
    table = not args.quiet and not (is_stdio(args.json) or is_stdio(args.out_log))
    try:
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
    except ValueError as exc:  # a format standard input cannot take
        raise UsageError(str(exc)) from None
    except StrictError as exc:
        print(f"apest replay: {exc}", file=sys.stderr)
        return 1
    report = result.report
    if args.json:
        with AtomicOutput(args.json) as fh:
            json.dump(report, fh, indent=2)
            fh.write("\n")
    first = result.bad_lines[0] if result.bad_lines else None
    problem = nothing_read(
        args.log,
        format_read(result.log_format, args.log, args.log_format),
        result.frames,
        result.bad_line_count,
        result.meta_lines,
        first,
    )
    if problem is not None:
        raise UsageError(problem)
    if (problem := no_speed_frames(report)) is not None:
        raise UsageError(problem)  # the config does not fit the log: one line, exit 2
    if table:
        print(summary_table(report))
        rate = result.frames / result.elapsed_s if result.elapsed_s > 0 else 0.0
        span = 0.0 if result.span is None else result.span[1] - result.span[0]
        print(
            f"\n{group_digits(result.frames)} frames over {span:.1f} s of log, "
            f"{group_digits(result.ticks)} ticks in {result.elapsed_s:.1f} s "
            f"({rate:,.0f} frames/s); {group_digits(result.published)} frames published"
        )
    for note in result.notes:
        print(f"apest replay: warning: {note}", file=sys.stderr)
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


def _state(path: str, config: Any) -> dict[str, dict[str, float]]:
    """The learned state of a daemon's state file, for this configuration."""
    import json
    from pathlib import Path

    from apest.daemon.state import fingerprint, valid_wheels

    try:
        doc = json.loads(Path(path).read_bytes().decode("utf-8"))
    except OSError as exc:
        raise UsageError(f"--state {path}: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise UsageError(f"--state {path}: not JSON: {exc}") from None
    wheels = valid_wheels(doc.get("wheels")) if isinstance(doc, dict) else None
    if wheels is None:
        raise UsageError(f"--state {path}: not an apest state file (no wheels)")
    fp = fingerprint(config)
    if doc.get("fingerprint") != fp:
        raise UsageError(
            f"--state {path}: saved under another configuration (fingerprint "
            f"{doc.get('fingerprint')!r}, this one's is {fp!r})"
        )
    return wheels


def _verify(args: argparse.Namespace, config: Any, state: Any) -> int:
    from apest.replay.verify import verify_log, verify_table

    result = verify_log(args.log, config, state=state, fmt=args.log_format, progress=not args.quiet)
    print(verify_table(result))
    print(
        f"\n{sum(w['sent'] for w in result.wheels.values())} estimate frames of the daemon "
        f"checked against {result.replay_frames} frames the replay published; "
        f"{result.status_frames} status frames not compared"
    )
    if not any(w["sent"] for w in result.wheels.values()):
        print(f"apest replay: {args.log} holds no estimate frame of apest's", file=sys.stderr)
        return 1
    for d in result.differences[:5]:
        replay = "nothing yet" if d.replay is None else f"{_values(d.replay)} (t={d.replay_t:.6f})"
        print(
            f"apest replay: t={d.t:.6f} {d.wheel}: the daemon sent {_values(d.daemon)}, "
            f"the replay published {replay}",
            file=sys.stderr,
        )
    if result.differences:
        print(f"apest replay: {len(result.differences)} frames differ", file=sys.stderr)
        return 1
    return 0


def _values(sig: dict[str, float]) -> str:
    keys = ("ApplicationPressure", "LastObservedPressure", "ObservationCount", "EstimateState")
    return " ".join(f"{k}={sig[k]:g}" for k in keys if k in sig)


def format_read(told: str, log: str, fmt: str) -> str:
    """The format a log was read in: ``told`` (from standard input's first lines), the
    one named (``--format``), or the one detected from the file."""
    from pathlib import Path

    from apest.io.logformats import detect_format

    if told:
        return told
    if fmt != "auto":
        return fmt
    try:
        return detect_format(Path(log))
    except OSError:
        return "auto"
