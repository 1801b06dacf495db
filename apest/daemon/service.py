"""The live daemon (:class:`Daemon`), which ``apest run`` starts.

:meth:`Daemon.run` is the whole service on the calling thread: restore the
learned state, open the bus, then every 10 ms drain the received frames into
the engine, tick it and send what it publishes, exactly as ``apest replay``
does from a log. Around the tick: systemd notifications, the operations log,
periodic state saves, bus-fault recovery and configuration reloads. It returns
when ``stop`` is set, after saving the state. :mod:`apest.cli.run` is the thin
command line around it that maps signals onto it (SIGTERM/SIGINT stop, SIGHUP
reloads).
"""

from __future__ import annotations

import gc
import math
import os
import threading
from dataclasses import dataclass
from typing import Any

from apest import __version__
from apest.config import Config, ConfigError, load_config
from apest.core.event import EventResult
from apest.daemon.bus import BusFactory, BusFault, BusLink, input_filters, python_can_factory
from apest.daemon.clock import Clock, Durations, TickScheduler
from apest.daemon.inbox import Inbox
from apest.daemon.notify import SystemdNotifier
from apest.daemon.report import Reporter, status_line
from apest.daemon.saver import StateSaver
from apest.daemon.state import (
    LoadResult,
    StateFile,
    differing_parts,
    fingerprint,
    resolve_state_dir,
)
from apest.engine import Engine
from apest.logsetup import get_logger

#: ticks between input-staleness checks (and STATUS/watchdog bookkeeping)
CHECK_EVERY = 10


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
    #: the tick runs this long after the wheel-speed frame is expected (phase lock)
    lock_offset_s: float = 0.002
    #: seconds between STATUS= updates to systemd
    status_interval_s: float = 5.0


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
    ) -> None:
        """Load the configuration and check it; raises :class:`DaemonError`."""
        self.options = options
        self.log = log if log is not None else get_logger()
        try:
            self.config = config if config is not None else load_config(options.config_path)
            self.engine = Engine(self.config)
        except ConfigError as exc:
            raise DaemonError(str(exc)) from None
        self.fingerprint = fingerprint(self.config)
        self.state_dir = resolve_state_dir(options.state_dir, self.config, env)
        try:
            self.state_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DaemonError(f"state directory {self.state_dir}: {exc.strerror or exc}") from None
        if not os.access(self.state_dir, os.W_OK | os.X_OK):
            raise DaemonError(f"state directory {self.state_dir}: not writable")
        self.state = StateFile(self.state_dir)
        self.clock = Clock()
        self.inbox = Inbox(self.clock.now)
        dec = self.engine.decoder
        filters = input_filters(
            dec.input_ids, match_pgn=dec.match_pgn, source_address=dec.source_address
        )
        factory = bus_factory or python_can_factory(
            options.interface, options.channel, options.bitrate
        )
        self.link = BusLink(factory, filters, self.inbox)
        self.notifier = notifier if notifier is not None else SystemdNotifier()
        self.reporter = Reporter(self.log)
        self.tick_times = Durations()
        self.restored: LoadResult | None = None
        #: set once the bus is open and the state loaded (READY=1)
        self.ready = threading.Event()
        self.stop_reason = "stop requested"
        self.reloads = 0
        self._reload = threading.Event()
        self._saver: StateSaver | None = None
        first = self.config.estimator.wheels[0].name
        self._anchor_msg = dec.input_message.get(f"speed_{first}", "")
        #: per received id: the wheel-speed message's length, or -1 for other messages
        self._anchor_len: dict[int, int] = {}
        self._core_t = -math.inf  # the time of the last core tick
        #: core ticks run for bus cycles that a late tick found queued (see _tick)
        self.catchup_ticks = 0
        #: ticks that left the core alone because the wheel-speed frame was late
        self.waited_ticks = 0
        self._last_anchor = -math.inf

    # -- control from other threads / signal handlers ---------------------------------

    def request_reload(self) -> None:
        """Reload the configuration at the end of the current tick (SIGHUP)."""
        self._reload.set()

    # -- the service --------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set; the state is saved on the way out, whatever happens."""
        self._saver = StateSaver(self.state, self.log)
        try:
            self._restore()
            self._start()
            _freeze_heap()
            self._loop(stop)
        finally:
            self._shutdown()

    def _restore(self) -> None:
        res = self.state.load(self.fingerprint)
        if res.outcome == "restored" and res.wheels is not None:
            try:
                self.engine.estimator.restore(res.wheels)
            except (KeyError, ValueError, TypeError) as exc:
                self.engine = Engine(self.config)
                res = self.state.set_aside("corrupt", f"cannot restore it: {exc}")
        self.restored = res
        path = str(self.state.path)
        if res.outcome == "restored":
            self.log.info(
                "state_restored",
                path=path,
                saved_at=res.saved_at,
                wheels={
                    w.name: {"estimate_bar": round(w.filter.estimate, 4), "n": w.filter.count}
                    for w in self.engine.estimator.wheels
                },
            )
        elif res.outcome == "absent":
            self.log.info("state_absent", path=path, note="starting from the configured values")
        else:
            self.log.warning(
                "state_moved_aside",
                path=path,
                kind=res.outcome,
                reason=res.reason,
                moved_to=str(res.moved_to) if res.moved_to else None,
                note="starting from the configured values",
            )

    def _start(self) -> None:
        now = self.clock.now()
        fault = self.link.open(now)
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
            watchdog_s=self.notifier.watchdog_s,
        )
        if fault is not None:
            self._bus_fault(fault)
        else:
            self._became_ready()

    def _became_ready(self) -> None:
        if not self.ready.is_set():
            self.ready.set()
            self.notifier.ready(status_line(self.engine, 0, True))

    def _loop(self, stop: threading.Event) -> None:
        clock = self.clock
        dt = self.config.estimator.dt
        sched = TickScheduler(dt, clock.now() + dt, lock_offset=self.options.lock_offset_s)
        now = clock.now()
        next_save = now + self.config.daemon.save_interval_s
        next_status = now + self.options.status_interval_s
        wd = self.notifier.watchdog_s
        next_wd = now
        stale = 0
        k = 0
        while not stop.is_set():
            delay = sched.next - clock.now()
            if delay > 0 and stop.wait(delay):
                break
            t = clock.now()
            self._tick(t, sched)
            k += 1
            if k % CHECK_EVERY == 0:
                stale = self.reporter.inputs(self.engine, t)
            for fault in self.link.poll(t):
                self._bus_fault(fault)
            if self.link.is_open:
                self._became_ready()
            if wd is not None and t >= next_wd:
                self.notifier.watchdog()
                next_wd = t + wd
            if t >= next_status:
                self.notifier.status(status_line(self.engine, stale, self.link.is_open))
                next_status = t + self.options.status_interval_s
            if t >= next_save:
                self._save("interval", background=True)
                next_save = t + self.config.daemon.save_interval_s
            if self._reload.is_set():
                self._reload.clear()
                self._do_reload()
            end = clock.now()
            self.tick_times.add(end - t)
            sched.advance(end)

    def _tick(self, t: float, sched: TickScheduler) -> None:
        """Drain, decode, run the core once per bus cycle, publish.

        The core takes one sample per tick, so the daemon ticks it once per
        wheel-speed frame, as replay's grid does: a drain that holds several bus
        cycles (after a stall) first gets the core the ticks it missed, each at
        ``lock offset`` after its frame; a tick that finds no new wheel-speed frame
        while one is due (the last one came less than 1.5 periods ago) leaves the
        core alone rather than feed it the previous sample twice. When the frames
        stop, the core ticks on the clock (inputs go stale). Only the newest frame
        per id of those core ticks is sent, so the bus sees no burst; missed
        deadlines without data are not caught up.
        """
        engine = self.engine
        on_frame = engine.on_frame
        counters = engine.decoder.counters
        cache = self._anchor_len
        half = 0.5 * self.config.estimator.dt
        offset = self.options.lock_offset_s
        prev = -math.inf  # the last wheel-speed frame of this drain
        events: list[EventResult] = []
        out: dict[int, bytes] = {}
        for ta, can_id, data, extended in self.inbox.drain():
            if not extended:
                counters.unknown_id += 1
                continue
            need = cache.get(can_id)
            if need is None:
                m = engine.decoder.lookup(can_id)
                need = m.length if m is not None and m.name == self._anchor_msg else -1
                if len(cache) < 1024:
                    cache[can_id] = need
            if need >= 0 and len(data) >= need:  # a well-formed wheel-speed frame
                if ta - prev > half:
                    t_missed = min(prev + offset, ta)
                    if t_missed > self._core_t:
                        self._catch_up(t_missed, events, out)
                        self.catchup_ticks += 1
                prev = ta
                sched.anchor(ta)
            on_frame(can_id, data, ta)
        engine.overruns = sched.overruns
        if prev != -math.inf:
            self._last_anchor = prev
            self._catch_up(max(t, self._core_t + 1e-6), events, out)
        elif t - self._last_anchor < 3 * half:
            self.waited_ticks += 1  # the frame is late: its tick comes when it does
        else:
            self._catch_up(max(t, self._core_t + 1e-6), events, out)  # free-running
        if out:
            fault = self.link.send(list(out.items()), self.clock.now())
            if fault is not None:
                self._bus_fault(fault)
        if events:
            self.reporter.events(engine, events)

    def _catch_up(self, t: float, events: list[EventResult], out: dict[int, bytes]) -> None:
        """One core tick at ``t``; its events and frames join this tick's."""
        evs, frames = self.engine.tick(t)
        self._core_t = t
        events.extend(evs)
        for can_id, data in frames:
            out.pop(can_id, None)  # keep the send order of the newest tick
            out[can_id] = data

    def _bus_fault(self, fault: BusFault) -> None:
        self.engine.bus_errors += 1
        self.log.warning(
            "bus_error",
            op=fault.op,
            error=fault.error,
            retry_in_s=round(fault.retry_in_s, 3),
            count=self.engine.bus_errors,
            channel=self.options.channel,
        )

    def _save(self, why: str, *, background: bool) -> None:
        state = self.engine.estimator.state_dict()
        if background and self._saver is not None:
            self._saver.submit(state, self.fingerprint, why)
        elif self._saver is not None:
            self._saver.save_now(state, self.fingerprint, why)

    def _do_reload(self) -> None:
        path = self.options.config_path
        try:
            cfg = load_config(path)
            new = Engine(cfg)
        except ConfigError as exc:
            self.log.error("reload_refused", config=path, reason=str(exc))
            return
        fp = fingerprint(cfg)
        if fp != self.fingerprint or new.store.index != self.engine.store.index:
            self.log.warning(
                "reload_refused",
                config=path,
                reason="the estimator fingerprint changed: the learned state belongs to the "
                "running configuration; restart apest to apply the new one (its state file "
                "will then be moved aside as foreign)",
                changed=differing_parts(self.config, cfg),
            )
            return
        old = self.engine
        # same fingerprint: same wheels, mapping, inputs and estimator parameters, so the
        # running estimator (learned state, reference windows, an event in progress) and
        # its signal store carry over; output rates, ids and daemon settings are new
        new.estimator = old.estimator
        new.store = old.store
        new.decoder.counters = old.decoder.counters
        new.decoder.seen = old.decoder.seen
        new.t_start, new.overruns, new.bus_errors = old.t_start, old.overruns, old.bus_errors
        self.engine, self.config = new, cfg
        self.reloads += 1
        _freeze_heap()
        self.log.info(
            "config_reloaded",
            config=cfg.source,
            estimate_rate_hz=cfg.output.estimate_rate_hz,
            status_rate_hz=cfg.output.status_rate_hz,
            save_interval_s=cfg.daemon.save_interval_s,
        )

    def _shutdown(self) -> None:
        self.log.info("stopping", reason=self.stop_reason)
        self.notifier.stopping()
        self.link.close()
        if self._saver is not None:
            self._saver.close()
        self._save("exit", background=False)
        self.notifier.close()


def _freeze_heap() -> None:
    """Exempt what start-up built (cantools, numpy, the engine) from the cyclic GC.

    A full collection over those objects takes about 10 ms, a whole tick; frozen,
    the collector only scans what the loop allocates since.
    """
    gc.collect()
    gc.freeze()
