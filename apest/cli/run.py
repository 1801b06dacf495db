"""``apest run``: the live daemon on a CAN interface (docs/daemon.md)."""

from __future__ import annotations

import argparse
import signal
import threading
from types import FrameType
from typing import Any

from apest.cli.usage import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run the live daemon on a CAN interface",
        description=(
            "Listen to the CAN bus, learn each wheel's application pressure and publish "
            "the estimates (docs/interface.md), as a systemd service (Type=notify) or in a "
            "terminal. SIGTERM/SIGINT save the learned state and exit 0; SIGHUP reloads "
            "the configuration. See docs/daemon.md."
        ),
    )
    p.add_argument(
        "--interface", default="socketcan", help="python-can interface (default: socketcan)"
    )
    p.add_argument("--channel", default="can0", help="CAN channel, e.g. can0 (default: can0)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    p.add_argument(
        "--state-dir",
        metavar="DIR",
        help="where the learned state is kept (default: daemon.state_dir, "
        "$STATE_DIRECTORY, /var/lib/apest)",
    )
    p.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (not socketcan)")
    p.add_argument(
        "--log-format",
        choices=["auto", "json", "console"],
        default="auto",
        help="auto: JSON lines unless stderr is a terminal",
    )
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument(
        "--lock-offset-ms",
        type=float,
        default=2.0,
        help="tick this long after the wheel-speed frame (default: 2.0)",
    )
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    """``apest run``: a thin wrapper mapping signals onto :class:`Daemon`."""
    import can

    from apest.daemon.service import Daemon, DaemonError, DaemonOptions
    from apest.logsetup import configure

    fmt = {"auto": None, "json": True, "console": False}[args.log_format]
    configure(json=fmt, level=args.log_level)
    if args.interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise UsageError(f"--interface {args.interface}: unknown (python-can has: {known})")
    options = DaemonOptions(
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        config_path=args.config,
        state_dir=args.state_dir,
        lock_offset_s=args.lock_offset_ms / 1000.0,
    )
    try:
        daemon = Daemon(options)
    except DaemonError as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()

    def on_stop(signum: int, _frame: FrameType | None) -> None:
        daemon.stop_reason = signal.Signals(signum).name
        stop.set()

    def on_hup(_signum: int, _frame: FrameType | None) -> None:
        daemon.request_reload()

    previous = {
        s: signal.signal(s, h)
        for s, h in ((signal.SIGTERM, on_stop), (signal.SIGINT, on_stop), (signal.SIGHUP, on_hup))
    }
    try:
        daemon.run(stop)
    except can.CanInterfaceNotImplementedError as exc:
        raise UsageError(f"--interface {args.interface}: {exc}") from None
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    return 0
