"""``apest watch``: the estimates and the status a running apest publishes, live.

How a technician looks at a running vehicle without decoding frames by hand: it
listens on a CAN interface (python-can), decodes apest's frames through its output
layout (:mod:`apest.io.published`; ``--config`` for a vehicle whose apest publishes
at another priority or source address, or for other wheels) and shows, per wheel,
the state, the estimate, the last observation, the count and the spread, and the
status frame's counters and input masks. On a terminal the view updates in place
(like ``cantools monitor``, but apest's); otherwise each change is one line, for a
log or a pipe. Ctrl-C stops it (exit 0); ``--duration`` stops it after so many
seconds, and exits 1 if no frame of apest's came by then.

    apest watch --interface socketcan --channel can0
    apest watch --channel can0 --duration 10 > watch.txt
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any, TextIO

from apest.cli.options import add_bus, add_config
from apest.cli.usage import UsageError

#: the terminal view is redrawn at most this often (s)
REDRAW_S = 0.2


def register(sub: Any) -> None:
    p = sub.add_parser(
        "watch",
        help="show the per-wheel estimates and the status apest publishes on a bus, live",
        description=(
            "Listen on a CAN interface and show what apest publishes there, decoded "
            "through its output layout: per wheel the state, the estimate, the last "
            "observation, the observations and the spread; the status frame's counters "
            "and stale or missing inputs. On a terminal the view updates in place; "
            "otherwise every change is one line. Ctrl-C stops it."
        ),
    )
    add_bus(p)
    p.add_argument("--bitrate", type=int, help="bitrate for interfaces that set it (not socketcan)")
    add_config(p)
    p.add_argument(
        "--duration",
        type=float,
        metavar="SECONDS",
        help="stop after this long (exit 1 if no frame of apest's came); default: until Ctrl-C",
    )
    p.set_defaults(func=run)


def _clock(t: float) -> str:
    """A frame's time of day, to the millisecond (local time)."""
    from datetime import datetime

    return datetime.fromtimestamp(t).strftime("%H:%M:%S.%f")[:-3]


def _bar(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def _names(groups: tuple[str, ...]) -> str:
    return ", ".join(groups) or "none"


def estimate_line(e: Any) -> str:
    """One wheel's frame as a line (the lines view)."""
    last = "none yet" if e.last_bar is None else f"{e.last_bar:.3f} bar"
    return (
        f"{e.wheel} {e.state}: estimate {_bar(e.estimate_bar)} bar, last observation "
        f"{last}, {e.count} observations, spread {_bar(e.spread_bar)} bar"
    )


def status_line(s: Any) -> str:
    """The status frame as a line."""
    return (
        f"status: up {s.uptime_s} s, tick overruns {s.tick_overruns}, decode errors "
        f"{s.decode_errors}, bus errors {s.bus_errors}, fit errors {s.fit_errors}; "
        f"stale: {_names(s.stale)}; missing: {_names(s.missing)}"
    )


class Lines:
    """Not a terminal: one line per change (the status's uptime alone is no change)."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self._last: dict[str, Any] = {}
        self.frames = 0

    def update(self, item: Any, t: float) -> None:
        from apest.io.published import Status

        self.frames += 1
        key = "" if isinstance(item, Status) else item.wheel
        value = _rest(item) if isinstance(item, Status) else item
        if self._last.get(key) == value:
            return
        self._last[key] = value
        text = status_line(item) if isinstance(item, Status) else estimate_line(item)
        self.out.write(f"{_clock(t)} {text}\n")
        self.out.flush()

    def refresh(self, now: float) -> None:
        """Nothing to redraw: lines are written as they come."""

    def close(self) -> None:
        self.out.flush()


def _rest(s: Any) -> tuple[Any, ...]:
    """A status's fields but its uptime."""
    return (
        s.tick_overruns,
        s.decode_errors,
        s.bus_errors,
        s.fit_errors,
        s.stale,
        s.missing,
    )


class LiveView:
    """A terminal: the whole view redrawn in place, at most every :data:`REDRAW_S`."""

    def __init__(self, out: TextIO, wheels: list[str], where: str, ids: list[int]) -> None:
        self.out = out
        self.wheels = wheels
        self.where = where
        self.ids = ids
        self.estimates: dict[str, Any] = {}
        self.status: Any = None
        self.frames = 0
        self.t_last: float | None = None
        self._drawn = 0  # lines on the screen now
        self._next = 0.0
        self._dirty = True

    def update(self, item: Any, t: float) -> None:
        from apest.io.published import Status

        self.frames += 1
        self.t_last = time.monotonic()
        if isinstance(item, Status):
            self.status = item
        else:
            self.estimates[item.wheel] = item
        self._dirty = True

    def lines(self, now: float) -> list[str]:
        """The view as text (also what the tests read)."""
        from apest.text import table

        if self.t_last is None:
            ids = ", ".join(f"0x{i:08X}" for i in self.ids)
            head = f"apest watch on {self.where}: waiting for apest's frames ({ids})"
        else:
            head = (
                f"apest watch on {self.where}: {self.frames} frames, the latest "
                f"{max(0.0, now - self.t_last):.1f} s ago"
            )
        rows = [("wheel", "state", "estimate bar", "last obs. bar", "observations", "spread bar")]
        for w in self.wheels:
            e = self.estimates.get(w)
            if e is None:
                rows.append((w, "-", "-", "-", "-", "-"))
            else:
                rows.append(
                    (
                        w,
                        e.state,
                        _bar(e.estimate_bar),
                        _bar(e.last_bar),
                        str(e.count),
                        _bar(e.spread_bar),
                    )
                )
        s = self.status
        status = (
            ["status: none yet"]
            if s is None
            else [
                f"status: up {s.uptime_s} s; tick overruns {s.tick_overruns}, decode errors "
                f"{s.decode_errors}, bus errors {s.bus_errors}, fit errors {s.fit_errors}",
                f"inputs stale: {_names(s.stale)}; missing: {_names(s.missing)}",
            ]
        )
        return [head, "", *table(rows).splitlines(), "", *status, "Ctrl-C stops"]

    def refresh(self, now: float) -> None:
        """Redraw if something changed (or a second passed: the age), not too often."""
        if now < self._next:
            return
        if not self._dirty and now - self._next < 1.0:
            return
        text = self.lines(now)
        up = f"\x1b[{self._drawn}F" if self._drawn else ""
        self.out.write(up + "\x1b[J" + "\n".join(text) + "\n")
        self.out.flush()
        self._drawn = len(text)
        self._next = now + REDRAW_S
        self._dirty = False

    def close(self) -> None:
        self.out.flush()


def run(args: argparse.Namespace) -> int:
    import can

    from apest.config import ConfigError, load_config
    from apest.io.published import PublishedDecoder

    if args.interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise UsageError(f"--interface {args.interface}: unknown (python-can has: {known})")
    if args.duration is not None and not (0 < args.duration < math.inf):
        raise UsageError(f"--duration {args.duration:g}: must be a number of seconds > 0")
    try:
        config = load_config(args.config)
        decoder = PublishedDecoder(config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    filters = [{"can_id": i, "can_mask": 0x03FFFFFF, "extended": True} for i in decoder.ids]
    extra = {} if args.bitrate is None else {"bitrate": args.bitrate}
    where = f"{args.interface} {args.channel}"
    try:
        bus = can.Bus(interface=args.interface, channel=args.channel, can_filters=filters, **extra)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise UsageError(f"cannot open {where}: {exc}") from None
    out = sys.stdout
    view: Lines | LiveView = (
        LiveView(out, decoder.wheels, where, decoder.ids) if out.isatty() else Lines(out)
    )
    start = time.monotonic()
    end = math.inf if args.duration is None else start + args.duration
    try:
        while (now := time.monotonic()) < end:
            view.refresh(now)
            msg = bus.recv(timeout=min(REDRAW_S, end - now))
            if msg is None or msg.is_error_frame or not msg.is_extended_id:
                continue
            item = decoder.decode(msg.arbitration_id, bytes(msg.data))
            if item is not None:
                view.update(item, msg.timestamp)
        view.refresh(math.inf)
    except KeyboardInterrupt:
        return 0  # the way to stop it
    except can.CanError as exc:
        raise UsageError(f"{where}: {exc}") from None
    finally:
        bus.shutdown()
        view.close()
    if not view.frames:
        print(
            f"apest watch: no frame of apest's on {where} in {args.duration:g} s "
            f"(ids {', '.join(f'0x{i:08X}' for i in decoder.ids)})",
            file=sys.stderr,
        )
        return 1
    return 0
