"""``apest run``: the live daemon on a CAN interface (docs/daemon.md)."""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import threading
import time
from types import FrameType
from typing import Any

from apest.cli.options import add_bus, add_config, add_lock_offset, lock_offset_s
from apest.cli.usage import UsageError


def register(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="run the live daemon on a CAN interface",
        description=(
            "Listen to the CAN bus, learn each wheel's application pressure and publish "
            "the estimates (docs/interface.md), as a systemd service (Type=notify) or in a "
            "terminal. SIGTERM/SIGINT save the learned state and exit 0; SIGHUP reloads "
            "the configuration; SIGUSR1 logs a health report. See docs/daemon.md and "
            "docs/operations.md."
        ),
    )
    add_bus(p)
    add_config(p)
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
    add_lock_offset(p)
    p.add_argument(
        "--tick-grace-ms",
        type=float,
        metavar="MS",
        help="how long after a tick's time to wait for the frame that closes it before "
        "the daemon's own clock runs the tick (default 50: the next bus cycle's frames "
        "close it, so what the daemon computes is a replay's whatever the load; 2 publishes "
        "about 7 ms sooner, and a frame the kernel delivers later than that is counted, "
        "frames_late, and doubles the grace)",
    )
    p.set_defaults(func=run_command)


class _PythonCanLog(logging.Handler):
    """python-can's own log lines as ``python_can`` events, the same text at most once
    a minute: a bus that stays missing makes python-can log the same error at every
    reopen attempt, and apest already reports each outage itself (``bus_error``)."""

    EVERY_S = 60.0

    def __init__(self, log: object) -> None:
        super().__init__(logging.WARNING)
        self._log = log
        self._last: dict[str, float] = {}

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        now = time.monotonic()
        if now - self._last.get(text, -self.EVERY_S) < self.EVERY_S:
            return
        if len(self._last) > 256:
            self._last.clear()
        self._last[text] = now
        level = "error" if record.levelno >= logging.ERROR else "warning"
        getattr(self._log, level)("python_can", logger=record.name, message=text)


def run_command(args: argparse.Namespace) -> int:
    """``apest run``: a thin wrapper mapping signals onto :class:`Daemon`.

    The cyclic garbage collector is off while the daemon's modules load and it starts
    (a sixth of the start-up's CPU, docs/performance.md): start-up makes no garbage
    cycles worth collecting, and the daemon collects once, freezes what it built and
    turns the collector on again before its first tick
    (:func:`apest.daemon.service._freeze_heap`)."""
    gc.disable()
    try:
        return _run(args)
    finally:
        gc.enable()


def _run(args: argparse.Namespace) -> int:
    import can

    from apest.daemon.service import Daemon, DaemonError, DaemonOptions
    from apest.logsetup import configure, get_logger

    fmt = {"auto": None, "json": True, "console": False}[args.log_format]
    configure(json=fmt, level=args.log_level)
    can_log = logging.getLogger("can")
    can_log.addHandler(_PythonCanLog(get_logger()))
    can_log.propagate = False
    if args.interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise UsageError(f"--interface {args.interface}: unknown (python-can has: {known})")
    options = DaemonOptions(
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        config_path=args.config,
        state_dir=args.state_dir,
        lock_offset_s=lock_offset_s(args),
        tick_grace_s=_grace(args.tick_grace_ms),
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

    def on_usr1(_signum: int, _frame: FrameType | None) -> None:
        daemon.request_health()

    handlers = (
        (signal.SIGTERM, on_stop),
        (signal.SIGINT, on_stop),
        (signal.SIGHUP, on_hup),
        (signal.SIGUSR1, on_usr1),
    )
    previous = {s: signal.signal(s, h) for s, h in handlers}
    try:
        daemon.run(stop)
    except can.CanInterfaceNotImplementedError as exc:
        raise UsageError(f"--interface {args.interface}: {exc}") from None
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    return 0


def _grace(ms: float | None) -> float | None:
    """``--tick-grace-ms`` in seconds; a bad value is a usage error."""
    import math

    if ms is None:
        return None
    if not (math.isfinite(ms) and 0.0 < ms <= 1000.0):
        raise UsageError(f"--tick-grace-ms {ms:g}: must be more than 0 and at most 1000")
    return ms / 1000.0
