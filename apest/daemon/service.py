"""The live daemon (:class:`Daemon`), which ``apest run`` starts.

:meth:`Daemon.run` is the whole service on the calling thread: restore the
learned state, open the bus, then cycle: wait until the next core tick is due
(or, while the core idles, for a frame), hand what was received to the engine
(:class:`apest.daemon.ticker.Ticker`: the tick rule runs on the frames' own
receive stamps, as ``apest replay`` runs it on a log's), send what it published
through the :class:`~apest.daemon.guard.OutputGuard`, and keep house: systemd
notifications, the operations log, periodic state saves, ``health`` reports,
bus-fault recovery and configuration reloads. It returns when ``stop`` is set,
after saving the state. :mod:`apest.cli.run` maps signals onto it (SIGTERM/SIGINT
stop, SIGHUP reloads, SIGUSR1 logs a ``health`` report now).

Faults and what the operator sees are in docs/operations.md.
"""

from __future__ import annotations

import gc
import math
import os
import threading
from dataclasses import dataclass
from typing import Any

from apest import __version__
from apest.config import Config, ConfigError, load_config, with_lock_offset
from apest.daemon.bus import (
    RECEIVE_PER_TICK,
    BusFactory,
    BusLink,
    python_can_factory,
    receive_filters,
)
from apest.daemon.clock import Clock, Durations
from apest.daemon.guard import OutputGuard
from apest.daemon.health import HEALTH_EVERY_S, HealthReporter, health_counts
from apest.daemon.inbox import Inbox
from apest.daemon.inject import ENV as INJECT_ENV
from apest.daemon.inject import fit_error_hook, parse_faults
from apest.daemon.notify import SystemdNotifier
from apest.daemon.report import Reporter, status_line
from apest.daemon.saver import StateSaver
from apest.daemon.state import StateFile, differing_parts, fingerprint, resolve_state_dir
from apest.daemon.state import restore as restore_state
from apest.daemon.ticker import GRACE_S, Ticker
from apest.engine import Engine
from apest.logsetup import get_logger

#: the longest wait (s) while the core idles: how soon a stop, a reload or the
#: watchdog is served when no frame comes
IDLE_WAIT_S = 0.05
#: seconds between checks of the input groups (``input_stale`` / ``input_restored``)
CHECK_EVERY_S = 0.1


class DaemonError(Exception):
    """A start-up problem the operator can fix (bad config, unusable state dir)."""


@dataclass(frozen=True, slots=True)
class DaemonOptions:
    """What ``apest run`` was asked for (the command line, minus logging)."""

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int | None = None
    config_path: str | None = None
    state_dir: str | None = None
    #: the tick rule's lock offset instead of the configuration's ``can.lock_offset_s``
    lock_offset_s: float | None = None
    #: how long after a tick's time the daemon waits for the frame that closes it before
    #: its own clock runs the tick (apest.daemon.ticker); None: GRACE_S, 50 ms
    tick_grace_s: float | None = None
    #: seconds between STATUS= updates to systemd
    status_interval_s: float = 5.0
    #: after the bus opens, listen this long for another sender on apest's output ids
    #: before transmitting; None: 1.5 periods of the slowest output (1.5 s at 1 Hz)
    listen_s: float | None = None


class Daemon:
    """One vehicle's live estimator on one CAN interface."""

    def __init__(
        self,
        options: DaemonOptions,
        *,
        config: Config | None = None,
        bus_factory: BusFactory | None = None,
        notifier: SystemdNotifier | None = None,
        log: Any = None,
        env: dict[str, str] | None = None,
        clock: Clock | None = None,
    ) -> None:
        """Load the configuration and check it; raises :class:`DaemonError`."""
        self.options = options
        self.log = log if log is not None else get_logger()
        env = dict(os.environ) if env is None else env
        try:
            self.faults = parse_faults(env.get(INJECT_ENV, ""))
            self.config = self._load(config)
            self.engine = Engine(self.config)
        except (ConfigError, ValueError) as exc:
            raise DaemonError(str(exc)) from None
        self.fingerprint = fingerprint(self.config)
        self.state_dir = resolve_state_dir(options.state_dir, self.config, env)
        try:
            self.state = StateFile.open(self.state_dir)
        except ValueError as exc:
            raise DaemonError(str(exc)) from None
        self.state.pause_s = self.faults.get("save_pause_s", 0.0)
        self.clock = clock or Clock()
        self.inbox = Inbox(self.clock.wall)
        e = self.engine
        # socketcan: receive FD frames as well, to count them (the kernel drops them
        # silently on a classic socket)
        extra: dict[str, Any] = {"fd": True} if options.interface == "socketcan" else {}
        factory = bus_factory or python_can_factory(
            options.interface, options.channel, options.bitrate, **extra
        )
        self.link = BusLink(factory, receive_filters(e), self.inbox)
        self.notifier = notifier if notifier is not None else SystemdNotifier()
        self.reporter = Reporter(self.log)
        self.guard = OutputGuard.of(self.log, options.channel, self.config, e.encoder.output_ids)
        if options.listen_s is not None:
            self.guard.listen_s = options.listen_s
        self.ticker = Ticker(
            e,
            self.inbox,
            self.clock,
            own_ids=self.guard.own_ids,
            on_foreign=self.guard.foreign,
            log=self.log,
            grace_s=GRACE_S if options.tick_grace_s is None else options.tick_grace_s,
        )
        self.tick_times = Durations()
        self.health = HealthReporter(self.log, self.tick_times)
        self.restored: Any = None
        #: set once the bus is open and the state loaded (READY=1)
        self.ready = threading.Event()
        self.stop_reason = "stop requested"
        self.reloads = 0
        self._reload = threading.Event()
        self._health = threading.Event()
        self._saver: StateSaver | None = None
        self._every: dict[str, Every] = {}
        self._stale = 0  # the stale input groups, as last checked

    def _load(self, config: Config | None) -> Config:
        cfg = config if config is not None else load_config(self.options.config_path)
        return with_lock_offset(cfg, self.options.lock_offset_s)

    # -- control from other threads / signal handlers ---------------------------------

    def request_reload(self) -> None:
        """Reload the configuration at the end of the current cycle (SIGHUP)."""
        self._reload.set()

    def request_health(self) -> None:
        """Log a ``health`` report at the end of the current cycle (SIGUSR1)."""
        self._health.set()

    # -- the service --------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; the state is saved on the way out, whatever happens."""
        self._saver = StateSaver(self.state, self.log)
        try:
            if self.faults:
                self.log.warning(
                    "fault_injection_armed",
                    faults=self.faults,
                    note=f"{INJECT_ENV} is for tests only",
                )
                if "fit_error" in self.faults:
                    self.engine.set_fit_hook(fit_error_hook(int(self.faults["fit_error"])))
            self.restored = restore_state(self.engine, self.state, self.fingerprint, self.log)
            self._start()
            # READY=1 as soon as the bus is open, not after the loop's first wait (up to
            # IDLE_WAIT_S) nor the heap's collection (tens of ms): frames that arrive
            # meanwhile wait in the socket with their receive stamps
            self._announce_ready(self.clock.monotonic())
            _freeze_heap()
            self._loop(stop)
        finally:
            self._shutdown()

    def _start(self) -> None:
        fault = self.link.open(self.clock.monotonic())
        e = self.engine
        self.log.info(
            "started",
            version=__version__,
            pid=os.getpid(),
            interface=self.options.interface,
            channel=self.options.channel,
            config=self.config.source,
            profile=self.config.profile,
            state_dir=str(self.state_dir),
            state=self.restored.outcome if self.restored else None,
            fingerprint=self.fingerprint,
            input_ids=[f"0x{i:08X}" for i in e.decoder.input_ids],
            output_ids=[f"0x{i:08X}" for i in e.encoder.output_ids],
            match=self.config.can.match,
            lock_offset_s=self.config.can.lock_offset_s,
            watchdog_s=self.notifier.watchdog_s,
        )
        if fault is not None:
            self._bus_fault(fault)

    def _loop(self, stop: threading.Event) -> None:
        clock, ticker, link = self.clock, self.ticker, self.link
        now = clock.monotonic()
        self._every = {
            "check": Every(CHECK_EVERY_S, now, first=now),
            "watchdog": Every(self.notifier.watchdog_s, now, first=now),
            "status": Every(self.options.status_interval_s, now),
            "health": Every(HEALTH_EVERY_S, now),
            "save": Every(self.config.daemon.save_interval_s, now),
        }
        self.health.start(now, self._counts())
        while not stop.is_set():
            # sleep until the next wheel-speed frame is due (the rest of its bus cycle
            # queues meanwhile), then wait for a frame: the first one stamped after a
            # pending tick runs it; if none comes, the tick is run once it is due. With
            # a short grace the clock runs every tick: sleep until it is due, and read
            # its whole cycle then (Ticker.wake: one wake-up per tick)
            wall = clock.wall()
            wake, listen = ticker.wake()
            if wake is not None and wake > wall:
                if stop.wait(min(wake - wall, IDLE_WAIT_S)):
                    break
            else:
                listen = True  # the predicted time has passed (a late frame): wait for it
            if listen:
                due = ticker.deadline()
                link.wait(IDLE_WAIT_S if due is None else min(IDLE_WAIT_S, due - clock.wall()))
            t0 = clock.monotonic()
            drained = link.receive() < RECEIVE_PER_TICK
            cycle = ticker.cycle(drained)
            if cycle.frames:
                self._send(cycle.frames)
            if cycle.events:
                self.reporter.events(self.engine, cycle.events)
            now = clock.monotonic()
            self.tick_times.add(now - t0)
            self._keep_house(now)

    def _keep_house(self, now: float) -> None:
        """Bus faults and reopening, READY=1, the input check, the watchdog, STATUS=,
        the health report, the periodic save and a requested reload, each when due."""
        link, every = self.link, self._every
        for fault in link.poll(now):
            self._bus_fault(fault)
        self._announce_ready(now)
        if every["check"].due(now):
            self._stale = self.reporter.inputs(
                self.engine, self.ticker.stamp_now(self.clock.wall())
            )
        if every["watchdog"].due(now):
            self.notifier.watchdog()
        if every["status"].due(now):
            yielded = self.guard.yielded(now)
            self.notifier.status(status_line(self.engine, self._stale, link.is_open, yielded))
        if every["health"].due(now) or self._health.is_set():
            self._health.clear()
            self.health.report(now, self._counts(), self.guard.yielded(now))
            every["health"].restart(now)
        if every["save"].due(now):
            self._save("interval", background=True)
        if self._reload.is_set():
            self._reload.clear()
            self.reload()
            every["save"].period = self.config.daemon.save_interval_s

    def _announce_ready(self, now: float) -> None:
        """READY=1, once: when the bus is first open (the state was restored before)."""
        if self.link.is_open and not self.ready.is_set():
            self.ready.set()
            self.guard.opened(now)
            self.notifier.ready(status_line(self.engine, 0, True))

    def _send(self, frames: dict[int, bytes]) -> None:
        now = self.clock.monotonic()
        out = self.guard.allow(frames, now)
        if not out:
            return
        sent = self.link.sent
        fault = self.link.send(out, now)
        if fault is not None:
            self._bus_fault(fault)
        elif self.link.sent > sent:
            self.guard.sent(now, self.link.opened - 1)

    def _bus_fault(self, fault: Any) -> None:
        self.engine.bus_errors += 1
        self.guard.fault(fault, self.clock.monotonic())

    def _counts(self) -> dict[str, Any]:
        return health_counts(self.engine, self.inbox, self.link, self.guard)

    def _save(self, why: str, *, background: bool) -> None:
        if self._saver is None:
            return
        state = self.engine.learned_state()
        if background:
            self._saver.submit(state, self.fingerprint, why)
        else:
            self._saver.save_now(state, self.fingerprint, why)

    def reload(self) -> None:
        """Reload the configuration now (SIGHUP asks for it through :meth:`request_reload`).

        Refused, with ``reload_refused``, for a configuration that does not load or whose
        estimator fingerprint differs (a restart applies it); else the engine takes it
        (:meth:`apest.engine.Engine.reconfigure`: everything learned and held carries
        over) and ``config_reloaded`` names the settings that apply only at a restart."""
        path = self.options.config_path
        try:
            cfg = self._load(None)
            if fingerprint(cfg) != self.fingerprint:
                self.log.warning(
                    "reload_refused",
                    config=path,
                    reason="the estimator fingerprint changed: the learned state belongs to "
                    "the running configuration; restart apest to apply the new one (its "
                    "state file will then be moved aside as foreign)",
                    changed=differing_parts(self.config, cfg),
                )
                return
            later = self.engine.reconfigure(cfg)
        except (ConfigError, ValueError) as exc:
            self.log.error("reload_refused", config=path, reason=str(exc))
            return
        self.config = cfg
        self.ticker.configure()
        # the new output ids are watched from here on (the kernel filters keep the ids
        # the bus was opened with until it is reopened)
        self.guard.own_ids = self.ticker.own_ids = frozenset(self.engine.encoder.output_ids)
        self.reloads += 1
        _freeze_heap()
        self.log.info(
            "config_reloaded",
            config=cfg.source,
            estimate_rate_hz=cfg.output.estimate_rate_hz,
            status_rate_hz=cfg.output.status_rate_hz,
            save_interval_s=cfg.daemon.save_interval_s,
            at_next_start=later,
        )

    def _shutdown(self) -> None:
        self.log.info("stopping", reason=self.stop_reason)
        self.notifier.stopping()
        self.link.close()
        if self._saver is not None:
            self._saver.close()
        self._save("exit", background=False)
        self.notifier.close()


class Every:
    """A period on the monotonic clock (None: never): due once it has passed, then again
    a period after that.

    >>> e = Every(5.0, now=0.0)
    >>> e.due(4.0), e.due(5.0), e.due(6.0), e.due(10.0)
    (False, True, False, True)
    """

    def __init__(self, period: float | None, now: float, first: float | None = None) -> None:
        self.period = period
        self.next = math.inf if period is None else (now + period if first is None else first)

    def due(self, now: float) -> bool:
        if now < self.next:
            return False
        self.restart(now)
        return True

    def restart(self, now: float) -> None:
        self.next = math.inf if self.period is None else now + self.period


def _freeze_heap() -> None:
    """Exempt what start-up built (cantools, numpy, the engine) from the cyclic GC.

    A full collection over those objects takes about 10 ms, a whole tick; frozen,
    the collector only scans what the loop allocates since. The collector is on
    afterwards, also when ``apest run`` turned it off for the start-up.
    """
    gc.collect()
    gc.freeze()
    gc.enable()
