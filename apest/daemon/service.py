"""The live daemon (:class:`Daemon`), which ``apest run`` starts.

:meth:`Daemon.run` is the whole service on the calling thread: restore the
learned state, open the bus, then every 10 ms drain the received frames into
the engine, tick it and send what it publishes, exactly as ``apest replay``
does from a log. Around the tick: systemd notifications, the operations log,
periodic state saves, bus-fault recovery and configuration reloads. It returns
when ``stop`` is set, after saving the state. :mod:`apest.cli.run` is the thin
command line around it that maps signals onto it (SIGTERM/SIGINT stop, SIGHUP
reloads, SIGUSR1 logs a ``health`` report now).

Faults and what the operator sees are in docs/operations.md: a bus fault is one
``bus_error`` warning per outage (then one a minute while it lasts) and
``bus_recovered`` when sending works again; another sender on apest's own
output ids (a second apest) makes it yield those ids (``output_id_in_use``).
"""

from __future__ import annotations

import gc
import math
import os
import random
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

from apest import __version__
from apest.config import Config, ConfigError, load_config
from apest.core.event import EventResult
from apest.daemon.bus import BusFactory, BusFault, BusLink, input_filters, python_can_factory
from apest.daemon.clock import Clock, Durations, TickScheduler
from apest.daemon.inbox import Inbox
from apest.daemon.inject import ENV as INJECT_ENV
from apest.daemon.inject import arm_fit_error, parse_faults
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
#: while a bus outage lasts, one ``bus_error`` line per this many seconds
BUS_LOG_EVERY_S = 60.0
#: an outage is over once frames have been sent this long without a fault (a bus that
#: passes some frames and refuses others, e.g. a full transmit queue, stays one outage)
BUS_RECOVERED_AFTER_S = 10.0
#: apest yields an output id for this long (plus up to YIELD_JITTER_S, at random, so
#: two instances that yielded together do not come back together) after another
#: sender's last frame on it
YIELD_HOLD_S = 10.0
YIELD_JITTER_S = 5.0
#: seconds between periodic ``health`` reports (SIGUSR1 asks for one at once)
HEALTH_EVERY_S = 600.0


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
    #: after the bus opens, listen this long for another sender on apest's output ids
    #: before transmitting (a second apest already publishing is detected before a
    #: single frame collides); None: 1.5 periods of the slowest output (1.5 s with the
    #: 1 Hz status frame)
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
    ) -> None:
        """Load the configuration and check it; raises :class:`DaemonError`."""
        self.options = options
        self.log = log if log is not None else get_logger()
        env = dict(os.environ) if env is None else env
        try:
            self.faults = parse_faults(env.get(INJECT_ENV, ""))
        except ValueError as exc:
            raise DaemonError(str(exc)) from None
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
        self.state.pause_s = self.faults.get("save_pause_s", 0.0)
        self.clock = Clock()
        self.inbox = Inbox(self.clock.now)
        dec = self.engine.decoder
        filters = input_filters(
            dec.input_ids,
            match_pgn=dec.match_pgn,
            source_address=dec.source_address,
            standard_ids=dec.standard_ids,
        )
        # apest's own output ids too: another sender on them is detected (our own
        # frames are not received back)
        filters += [
            {"can_id": i, "can_mask": 0x1FFFFFFF, "extended": True}
            for i in self.engine.encoder.output_ids
        ]
        # socketcan: receive FD frames as well, to count them (the kernel drops them
        # silently on a classic socket)
        extra: dict[str, Any] = {"fd": True} if options.interface == "socketcan" else {}
        factory = bus_factory or python_can_factory(
            options.interface, options.channel, options.bitrate, **extra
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
        self._anchor_fd = False  # whether the wheel-speed message is CAN FD (its DBC's say)
        #: core ticks run for bus cycles that a late tick found queued (see _tick)
        self.catchup_ticks = 0
        #: ticks that left the core alone because the wheel-speed frame was late
        self.waited_ticks = 0
        self._last_anchor = -math.inf
        # bus outages, for the operations log (one line per outage, see _bus_fault)
        self._outage_since: float | None = None
        self._outage_faults = 0
        self._outage_logged_at = -math.inf
        self._outage_unlogged = 0
        self._last_fault_t = -math.inf
        #: the latest faults, logged or not (for tests and post-mortems)
        self.recent_faults: deque[BusFault] = deque(maxlen=32)
        # another sender on our output ids: id -> time until which apest yields it
        self._own_ids = frozenset(self.engine.encoder.output_ids)
        self._yield_until: dict[int, float] = {}
        self.foreign_frames = 0
        self.held_frames = 0
        self._send_after = math.inf  # the listen window: no sending before this time
        self._rng = random.Random()
        out = self.config.output
        slowest = 1.0 / min(out.estimate_rate_hz, out.status_rate_hz)
        self.listen_s = options.listen_s if options.listen_s is not None else 1.5 * slowest
        # health reports: what the last one saw, to report the window since
        self._health = threading.Event()
        self._health_mark: dict[str, Any] = {}

    # -- control from other threads / signal handlers ---------------------------------

    def request_reload(self) -> None:
        """Reload the configuration at the end of the current tick (SIGHUP)."""
        self._reload.set()

    def request_health(self) -> None:
        """Log a ``health`` report at the end of the current tick (SIGUSR1)."""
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
                    arm_fit_error(self.engine.estimator, int(self.faults["fit_error"]))
            self._restore()
            self._start()
            _freeze_heap()
            self._loop(stop)
        finally:
            self._shutdown()

    def _restore(self) -> None:
        leftovers = self.state.remove_temporaries()
        if leftovers:
            self.log.warning(
                "state_temp_removed",
                dir=str(self.state_dir),
                files=leftovers,
                note="an unfinished save (apest was killed while saving); state.json is whole",
            )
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
            self._send_after = self.clock.now() + self.listen_s
            self.notifier.ready(status_line(self.engine, 0, True))

    def _loop(self, stop: threading.Event) -> None:
        clock = self.clock
        dt = self.config.estimator.dt
        sched = TickScheduler(dt, clock.now() + dt, lock_offset=self.options.lock_offset_s)
        now = clock.now()
        next_save = now + self.config.daemon.save_interval_s
        next_status = now + self.options.status_interval_s
        next_health = now + HEALTH_EVERY_S
        self._health_mark = self._health_counts(now)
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
                self.notifier.status(
                    status_line(self.engine, stale, self.link.is_open, self._yielded(t))
                )
                next_status = t + self.options.status_interval_s
            if t >= next_health or self._health.is_set():
                self._health.clear()
                self._report_health(t)
                next_health = t + HEALTH_EVERY_S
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
        cache = self._anchor_len
        half = 0.5 * self.config.estimator.dt
        offset = self.options.lock_offset_s
        prev = -math.inf  # the last wheel-speed frame of this drain
        events: list[EventResult] = []
        out: dict[int, bytes] = {}
        own = self._own_ids
        anchor_fd = self._anchor_fd
        self.link.receive()  # what the socket holds now (see apest.daemon.bus)
        for ta, can_id, data, extended, fd in self.inbox.drain():
            if extended and can_id in own:  # another sender on our output ids
                self._foreign(can_id, ta)
                continue
            key = can_id if extended else ~can_id  # 11-bit and 29-bit ids apart
            need = cache.get(key)
            if need is None:
                m = engine.decoder.lookup(can_id, extended)
                need = m.length if m is not None and m.name == self._anchor_msg else -1
                if need >= 0 and m is not None:
                    anchor_fd = self._anchor_fd = m.fd
                if len(cache) < 1024:
                    cache[key] = need
            # a well-formed wheel-speed frame (an FD frame of a classic message is not)
            if need >= 0 and fd is anchor_fd and len(data) >= need:
                if ta - prev > half:
                    t_missed = min(prev + offset, ta)
                    if t_missed > self._core_t:
                        self._catch_up(t_missed, events, out)
                        self.catchup_ticks += 1
                prev = ta
                sched.anchor(ta)
            on_frame(can_id, data, ta, extended, fd)
        engine.overruns = sched.overruns
        if prev != -math.inf:
            self._last_anchor = prev
            self._catch_up(max(t, self._core_t + 1e-6), events, out)
        elif t - self._last_anchor < 3 * half:
            self.waited_ticks += 1  # the frame is late: its tick comes when it does
        else:
            self._catch_up(max(t, self._core_t + 1e-6), events, out)  # free-running
        if out:
            self._send(out)
        if events:
            self.reporter.events(engine, events)
            for e in events:
                if e.reason == "fit_error":  # a bug in the event fit: the event was dropped
                    self.log.error(
                        "fit_error",
                        wheel=e.wheel,
                        t=round(e.t, 3),
                        t_start=round(e.t_start, 3),
                        t_end=round(e.t_end, 3),
                        traceback=e.detail,
                    )

    def _catch_up(self, t: float, events: list[EventResult], out: dict[int, bytes]) -> None:
        """One core tick at ``t``; its events and frames join this tick's."""
        evs, frames = self.engine.tick(t)
        self._core_t = t
        events.extend(evs)
        for can_id, data in frames:
            out.pop(can_id, None)  # keep the send order of the newest tick
            out[can_id] = data

    def _send(self, out: dict[int, bytes]) -> None:
        """Send a tick's frames, but none in the listen window or on a yielded id."""
        now = self.clock.now()
        if now < self._send_after:
            self.held_frames += len(out)
            return
        if self._yield_until:
            for can_id in list(self._yield_until):
                if now >= self._yield_until[can_id]:
                    del self._yield_until[can_id]
                    self.log.info(
                        "output_id_released",
                        id=f"0x{can_id:08X}",
                        note="no other sender on it any more: apest transmits on it again",
                    )
                elif can_id in out:
                    del out[can_id]
                    self.held_frames += 1
            if not out:
                return
        sent = self.link.sent
        fault = self.link.send(list(out.items()), now)
        if fault is not None:
            self._bus_fault(fault)
        elif (
            self._outage_since is not None
            and self.link.sent > sent
            and now - self._last_fault_t >= BUS_RECOVERED_AFTER_S
        ):
            self.log.info(
                "bus_recovered",
                channel=self.options.channel,
                down_s=round(self._last_fault_t - self._outage_since, 3),
                faults=self._outage_faults,
                reopened=self.link.opened - 1,
            )
            self._outage_since = None

    def _foreign(self, can_id: int, t: float) -> None:
        """A frame on one of apest's output ids that apest did not send: yield the id."""
        self.foreign_frames += 1
        first = can_id not in self._yield_until
        self._yield_until[can_id] = t + YIELD_HOLD_S + self._rng.uniform(0.0, YIELD_JITTER_S)
        if first:
            self.log.error(
                "output_id_in_use",
                id=f"0x{can_id:08X}",
                channel=self.options.channel,
                foreign_frames=self.foreign_frames,
                note="another sender (a second apest?) transmits on this output id: apest "
                f"does not transmit on it until that sender has been silent for "
                f"{YIELD_HOLD_S:.0f} s; run one apest per bus, or give the other "
                "can.output_source_address another value",
            )

    def _yielded(self, t: float) -> list[int]:
        return sorted(i for i, until in self._yield_until.items() if until > t)

    def _bus_fault(self, fault: BusFault) -> None:
        """Count every fault; log the first of an outage, then one line a minute."""
        self.engine.bus_errors += 1
        self.recent_faults.append(fault)
        t = self.clock.now()
        self._last_fault_t = t
        since = self._outage_since
        first = since is None
        if since is None:
            since = self._outage_since = t
            self._outage_faults = 0
        self._outage_faults += 1
        if not first and t - self._outage_logged_at < BUS_LOG_EVERY_S:
            self._outage_unlogged += 1
            return
        self.log.warning(
            "bus_error",
            op=fault.op,
            error=fault.error,
            retry_in_s=round(fault.retry_in_s, 3),
            count=self.engine.bus_errors,
            channel=self.options.channel,
            outage_s=round(t - since, 3),
            not_logged=self._outage_unlogged,
        )
        self._outage_logged_at = t
        self._outage_unlogged = 0

    def _health_counts(self, t: float) -> dict[str, Any]:
        e = self.engine
        return {
            "t": t,
            "ticks": self.tick_times.count,
            "core_ticks": e.estimator.ticks,
            "overruns": e.overruns,
            "inbox": self.inbox.counts(),
            "decode": e.decoder.counters.as_dict(),
            "bus_errors": e.bus_errors,
            "sent": self.link.sent,
            "send_dropped": self.link.send_dropped,
            "held_frames": self.held_frames,
            "foreign_frames": self.foreign_frames,
        }

    def _report_health(self, t: float) -> None:
        """Log ``health``: tick times and counters over the window since the last one."""
        now = self._health_counts(t)
        was = self._health_mark or now
        durations = sorted(self.tick_times.since(was["ticks"]))

        def ms(q: float) -> float:
            if not durations:
                return 0.0
            return round(1e3 * durations[min(len(durations) - 1, int(q * len(durations)))], 3)

        def delta(key: str) -> Any:
            a, b = now[key], was[key]
            if isinstance(a, dict):
                return {k: a[k] - b.get(k, 0) for k in a}
            return a - b

        self.log.info(
            "health",
            window_s=round(t - was["t"], 3),
            ticks=delta("ticks"),
            core_ticks=delta("core_ticks"),
            tick_ms_p50=ms(0.5),
            tick_ms_p99=ms(0.99),
            tick_ms_max=round(1e3 * durations[-1], 3) if durations else 0.0,
            overruns=delta("overruns"),
            frames=delta("inbox"),
            decode=delta("decode"),
            bus_errors=delta("bus_errors"),
            sent=delta("sent"),
            send_dropped=delta("send_dropped"),
            held_frames=delta("held_frames"),
            foreign_frames=delta("foreign_frames"),
            yielded_ids=[f"0x{i:08X}" for i in self._yielded(t)],
            totals={k: v for k, v in now.items() if k != "t"},
        )
        self._health_mark = now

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
        # the new output ids are watched from here on (the kernel filters keep the ids
        # the bus was opened with until it is reopened)
        self._own_ids = frozenset(new.encoder.output_ids)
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
