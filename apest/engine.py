"""The engine: decoder, tick rule, estimator core and publisher, the same for daemon and replay.

A shell hands it every received frame with its receive stamp
(:meth:`Engine.feed`). The tick rule (:mod:`apest.tickrule`) decides from the
stamps alone when the core ticks and which frames go before each tick, so what
the engine computes depends on the frames and their stamps only, never on when
a shell happens to call it. Each core tick returns the braking events that
ended and the frames to publish (per-wheel estimates at
``output.estimate_rate_hz``, the status at ``output.status_rate_hz``):

* the live daemon calls :meth:`feed` for each frame it read and :meth:`due`
  with its clock, so a tick also runs once its time has passed without waiting
  for the next bus cycle;
* the streaming replay calls :meth:`feed` for each frame of the log and
  :meth:`finish` at its end;
* the bulk replay runs the rule over arrays (:meth:`apest.tickrule.TickRule.block`)
  and the core's block form (:meth:`tick_many`), bit for bit the same.

A recording of the live bus therefore replays to the estimate frames the daemon
published (docs/daemon.md, ``apest replay --verify``).

>>> from apest.config import load_config
>>> e = Engine(load_config())
>>> e.feed(0x18FF100B, bytes(8), 100.000) is None   # a wheel-speed frame: a tick at +2 ms
True
>>> [round(tick.t, 3) for tick in e.feed(0x18FF100B, bytes(8), 100.010)]
[100.002]
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from apest.config import Config, ConfigError
from apest.core.estimator import Estimator, FitHook, Marks
from apest.core.event import EventResult
from apest.core.inputs import InputName
from apest.core.resample import Resampler
from apest.core.wheel import Snapshot, WheelEstimator
from apest.io.codec import DecodeCounters, InputDecoder, MessageDecoder, OutputEncoder
from apest.tickrule import TickRule

#: input groups of APEST_Status.StaleInputs / MissingInputs (bit -> the inputs' kinds,
#: docs/interface.md): wheel speeds, brake pressures, the driver's, the vehicle's
STATUS_GROUPS: tuple[tuple[int, tuple[str, ...]], ...] = (
    (1, ("speed",)),
    (2, ("pressure",)),
    (
        4,
        (
            "brake_pedal",
            "accelerator_pedal",
            "brake_switch",
            "abs_active",
            "retarder_active",
            "exhaust_brake_active",
            "clutch_open",
        ),
    ),
    (8, ("road_slope", "wheel_torque", "torque_loss")),
)

Published = tuple[int, bytes]
FloatArray = npt.NDArray[np.float64]


class Tick(NamedTuple):
    """One core tick: its time, the braking events that ended in it, what it publishes."""

    t: float
    events: list[EventResult]
    frames: list[Published]


@dataclass(frozen=True, slots=True)
class Counters:
    """What the engine has counted, for the report, the status frame and the health log."""

    decode: dict[str, int]
    core_ticks: int
    rule_steps: int
    late_frames: int
    fit_errors: int


class Engine:
    """One vehicle's estimator with its CAN decoding, its tick rule and its publishing."""

    def __init__(self, config: Config) -> None:
        self.config = config
        present = [n for n, ref in config.inputs.items() if ref]
        self.estimator = Estimator(config.estimator, present)
        self._store = self.estimator.store
        self.decoder = InputDecoder(config, self._store.index)
        self._wheel_names = [w.name for w in config.estimator.wheels]
        self._outputs(config)
        dt = config.estimator.dt
        self._max_age = config.estimator.stale_after_s
        delay = config.can.resample_delay_s if config.resample == "linear" else 0.0
        stale_ticks = math.ceil((config.estimator.stale_after_s + delay) / dt) + 2
        #: which frames go into which core tick (apest.tickrule): the core idles once the
        #: inputs have gone stale in it (it runs ``delay`` behind) and an estimate frame
        #: said so
        self.rule = TickRule(dt, config.can.lock_offset_s, stale_ticks + self._every_estimate)
        self._group_idx = [
            (bit, [i for n, i in self._store.index.items() if InputName.parse(n).kind in kinds])
            for bit, kinds in STATUS_GROUPS
        ]
        self.t_start: float | None = None
        self.overruns = 0
        self.bus_errors = 0
        self.fit_errors = 0  # events dropped because their fit raised (APEST_Status.FitErrors)
        #: ``can.resample = "linear"``: frames go to the resampler, which fills the store as
        #: of ``resample_delay`` before each tick (apest.core.resample); None: held
        self._resampler: Resampler | None = None
        self.resample_delay = 0.0
        names = self._store.names
        self._arrived_v = [math.nan] * len(names)
        self._arrived_t = [math.nan] * len(names)
        if config.resample == "linear":
            self.resample_delay = config.can.resample_delay_s
            interpolated = [InputName.parse(n).kind == "speed" for n in names]
            self._resampler = Resampler(len(names), interpolated, self.resample_delay)
        #: each input message's store indices (feed runs per frame: 400 a second)
        self._target_idx = {id(m): tuple(i for i, _ in m.targets) for m in self.decoder.messages}
        #: the anchor of the tick rule: the first wheel's speed (its store index, message)
        self._anchor = self._store.index[str(InputName("speed", self._wheel_names[0]))]
        self._anchor_msg = next(
            (m for m in self.decoder.messages if any(i == self._anchor for i, _ in m.targets)),
            None,
        )
        self._lookup_cache: dict[int, MessageDecoder | None] = {}

    def _outputs(self, config: Config) -> None:
        """The encoder and the publishing periods of ``config`` (also on a reload)."""
        encoder = OutputEncoder(config, self._wheel_names)
        clash = set(encoder.output_ids) & set(self.decoder.extended_ids)  # outputs: 29-bit
        if clash:
            ids = ", ".join(f"0x{i:08X}" for i in sorted(clash))
            raise ConfigError(f"apest would transmit on ids it reads: {ids}; change can.output_*")
        dt = config.estimator.dt
        self.encoder = encoder
        self._every_estimate = max(1, round(1.0 / (config.output.estimate_rate_hz * dt)))
        self._every_status = max(1, round(1.0 / (config.output.status_rate_hz * dt)))
        self._encoded: dict[tuple[str, Snapshot, bool], Published] = {}

    # -- frames in, ticks out -------------------------------------------------------------

    def lookup(self, can_id: int, extended: bool = True) -> MessageDecoder | None:
        """The input message a frame id carries, or None (cached per id)."""
        key = can_id if extended else ~can_id  # 11-bit and 29-bit ids apart
        try:
            return self._lookup_cache[key]
        except KeyError:
            dec = self.decoder.lookup(can_id, extended)
            if len(self._lookup_cache) < 4096:
                self._lookup_cache[key] = dec
            return dec

    def feed(
        self, can_id: int, data: bytes, t: float, extended: bool = True, fd: bool = False
    ) -> list[Tick] | None:
        """One received frame (an 11-bit id if not ``extended``; CAN FD if ``fd``) stamped
        ``t``: the core ticks it is the first frame after, then its signals into the
        store. Returns those ticks (None: none). A frame of no input message, or one the
        decoder refuses whole (too short, CAN FD against its message), is counted and
        changes nothing else: the rule ignores it too, so a damaged frame's stamp moves
        no tick."""
        dec = self.lookup(can_id, extended)
        if dec is None:
            self.decoder.counters.unknown_id += 1
            return None
        if fd is not dec.fd or len(data) < dec.length:  # counted by the decoder, not decoded
            self.decoder.decode_message(dec, data, t, self._store.values, self._store.times, fd)
            return None
        rule = self.rule
        due = rule.before(t)
        out = [self._core_tick(at) for at in due] if due else None
        rule.after(t, self._apply(dec, data, t, fd))
        return out

    def _apply(self, dec: MessageDecoder, data: bytes, t: float, fd: bool) -> bool:
        """Decode a frame of a known input message; return whether it wrote the anchor."""
        anchor = dec is self._anchor_msg
        if self._resampler is None:
            values, times = self._store.values, self._store.times
            if not anchor:
                self.decoder.decode_message(dec, data, t, values, times, fd)
                return False
            a = self._anchor
            before = times[a]
            times[a] = math.nan
            self.decoder.decode_message(dec, data, t, values, times, fd)
            if times[a] == times[a]:
                return True
            times[a] = before  # the frame did not carry it (too short, another mux page)
            return False
        arrived_v, arrived_t = self._arrived_v, self._arrived_t
        idx = self._target_idx[id(dec)]
        for i in idx:
            arrived_t[i] = math.nan  # what the frame does not write stays NaN
        self.decoder.decode_message(dec, data, t, arrived_v, arrived_t, fd)
        push = self._resampler.push
        for i in idx:
            if arrived_t[i] == arrived_t[i]:
                push(i, t, arrived_v[i])
        return anchor and arrived_t[self._anchor] == arrived_t[self._anchor]

    def due(self, now: float, grace: float) -> list[Tick] | None:
        """The live daemon's clock reads ``now`` (the receive stamps' clock): the ticks
        whose time plus ``grace`` has passed (:meth:`apest.tickrule.TickRule.due`)."""
        due = self.rule.due(now, grace)
        return [self._core_tick(at) for at in due] if due else None

    def finish(self, until: float | None = None) -> list[Tick]:
        """The end of a log: the last wheel-speed frame's tick, if it has not run; with
        ``until`` (the recording's last stamp), every tick due by then, as the live
        daemon ran them once the frames stopped."""
        due = self.rule.finish() if until is None else self.rule.due(until, 0.0)
        return [self._core_tick(at) for at in due]

    def deadline(self, grace: float) -> float | None:
        """When (the stamps' clock) :meth:`due` runs the next tick; None while the core idles."""
        return self.rule.deadline(grace)

    def _core_tick(self, t: float) -> Tick:
        events, frames = self.tick(t)
        return Tick(t, events, frames)

    def tick(self, t: float) -> tuple[list[EventResult], list[Published]]:
        """One core tick at time ``t`` (the core's time is ``t - resample_delay``). The
        tick rule decides when: only the rule's drivers (:meth:`feed`, :meth:`due`,
        :meth:`finish`, the bulk replay) call it."""
        if self._resampler is not None:
            t = t - self.resample_delay
            self._resampler.fill(t, self._store.values, self._store.times)
        if self.t_start is None:
            self.t_start = t
        events = self.estimator.tick(t)
        self.fit_errors += sum(1 for e in events if e.reason == "fit_error")
        k = self.estimator.ticks
        frames: list[Published] = []
        if k % self._every_estimate == 0:
            frames.extend(self.estimate_frames())
        if k % self._every_status == 0:
            frames.append(self.status_frame(t))
        return events, frames

    def tick_many(
        self,
        t: FloatArray,
        values: FloatArray,
        times: FloatArray,
        at_row: Callable[[int], None] | None = None,
    ) -> tuple[list[tuple[int, list[EventResult]]], int, list[tuple[int, list[Published]]]]:
        """:meth:`tick` at each ``t[i]`` with the store at ``values[i]``, ``times[i]`` (as of
        ``t[i] - resample_delay``)
        (:meth:`Estimator.tick_many`): the events by row, how many frames the ticks
        publish, and, if ``at_row`` is given, the frames by row. ``at_row(i)`` sets the
        store and the decoder's counters as they were at row i (the status frame
        reads them); without it no frame is built, only counted."""
        if not len(t):
            return [], 0, []
        t = t - self.resample_delay  # the core's times (the rows are the store then)
        if self.t_start is None:
            self.t_start = float(t[0])
        est = self.estimator
        k0 = est.ticks
        marks = Marks.of(est) if at_row is not None else None
        events = est.tick_many(t, values, times, marks)
        k1 = est.ticks
        fit_errors = self.fit_errors  # before the block; then by row, as tick() counts
        error_rows = [r for r, evs in events for e in evs if e.reason == "fit_error"]
        self.fit_errors += len(error_rows)

        def multiples(every: int) -> int:
            return k1 // every - k0 // every

        published = len(est.wheels) * multiples(self._every_estimate)
        published += multiples(self._every_status)
        if marks is None or at_row is None:
            return events, published, []
        k = k0 + 1 + np.arange(len(t))
        on_estimate = k % self._every_estimate == 0
        on_status = k % self._every_status == 0
        f_rows = [np.array([r for r, _ in m]) for m in marks.filters]
        s_rows = [np.array([r for r, _ in m]) for m in marks.stale]
        frames: list[tuple[int, list[Published]]] = []
        for i in np.flatnonzero(on_estimate | on_status).tolist():
            out: list[Published] = []
            if on_estimate[i]:
                for n, w in enumerate(est.wheels):
                    snap = marks.filters[n][int(np.searchsorted(f_rows[n], i, "right")) - 1][1]
                    stale = marks.stale[n][int(np.searchsorted(s_rows[n], i, "right")) - 1][1]
                    out.append(self._estimate_frame(w, snap, stale))
            if on_status[i]:
                at_row(i)
                self.fit_errors = fit_errors + bisect.bisect_right(error_rows, i)
                out.append(self.status_frame(float(t[i])))
            frames.append((i, out))
        self.fit_errors = fit_errors + len(error_rows)
        return events, published, frames

    # -- what is published ----------------------------------------------------------------

    def estimate_frames(self) -> list[Published]:
        return [self._estimate_frame(w, w.snapshot(), w.stale) for w in self.estimator.wheels]

    def _estimate_frame(self, w: WheelEstimator, snap: Snapshot, stale: bool) -> Published:
        """APEST_Estimate of a wheel in a given state (the same state encodes once)."""
        key = (w.name, snap, stale)
        frame = self._encoded.get(key)
        if frame is None:
            frame = self.encoder.estimate(
                w.name,
                {
                    "ApplicationPressure": snap.estimate,
                    "LastObservedPressure": snap.last_observed,
                    "ObservationCount": snap.observations,
                    "EstimateSpread": snap.spread,
                    "EstimateState": int(w.state_of(stale, snap.implausible, snap.observations)),
                },
            )
            if len(self._encoded) > 4096:
                self._encoded.clear()
            self._encoded[key] = frame
        return frame

    def input_masks(self, t: float) -> tuple[int, int]:
        """(stale, missing) bit masks of the input groups, for APEST_Status."""
        values, times, max_age = self._store.values, self._store.times, self._max_age
        stale = missing = 0
        for bit, idx in self._group_idx:
            if any(values[i] != values[i] and times[i] > -1e300 for i in idx):
                missing |= bit
            if any(t - times[i] > max_age for i in idx):
                stale |= bit
        return stale, missing

    def status_frame(self, t: float) -> Published:
        """APEST_Status; counters saturate at their DBC maximum, below the no-value codes."""
        stale, missing = self.input_masks(t)
        uptime = 0.0 if self.t_start is None else t - self.t_start
        return self.encoder.status_frame(
            {
                "Uptime": uptime,
                "TickOverruns": self.overruns,
                "DecodeErrors": self.decoder.counters.errors,
                "StaleInputs": stale,
                "MissingInputs": missing,
                "BusErrors": self.bus_errors,
                "FitErrors": self.fit_errors,
            }
        )

    # -- what the shells read and set --------------------------------------------------

    @property
    def wheels(self) -> list[WheelEstimator]:
        """The per-wheel estimators, in the configuration's order."""
        return self.estimator.wheels

    @property
    def core_ticks(self) -> int:
        return self.estimator.ticks

    @property
    def decode_counters(self) -> DecodeCounters:
        return self.decoder.counters

    def counters(self) -> Counters:
        """A copy of every counter, for reports and the health log."""
        return Counters(
            decode=self.decoder.counters.as_dict(),
            core_ticks=self.estimator.ticks,
            rule_steps=self.rule.steps,
            late_frames=self.rule.late,
            fit_errors=self.fit_errors,
        )

    def learned_state(self) -> dict[str, dict[str, float]]:
        """Each wheel's learned state, for the state file (:meth:`Estimator.state_dict`)."""
        return self.estimator.state_dict()

    def restore(self, state: Mapping[str, dict[str, float]]) -> None:
        """Resume a learned state (raises KeyError/ValueError/TypeError on a bad one)."""
        self.estimator.restore(dict(state))

    def set_fit_hook(self, hook: FitHook | None) -> None:
        """Wrap every event fit the core starts (fault injection: apest.daemon.inject)."""
        self.estimator.fit_hook = hook

    def input_report(self) -> dict[str, dict[str, Any]]:
        """Per configured input: where it comes from and how often it was seen."""
        return self.decoder.role_report()

    @property
    def input_messages(self) -> list[MessageDecoder]:
        """Every input message's decoder (the bulk replay decodes them as arrays)."""
        return self.decoder.messages

    @property
    def anchor_message(self) -> MessageDecoder | None:
        """The message of the tick rule's anchor (the first wheel's speed), if configured."""
        return self._anchor_msg

    @property
    def anchor_index(self) -> int:
        """The store index of the anchor input."""
        return self._anchor

    # -- the bulk replay's access to the state a block leaves ---------------------------

    @property
    def input_width(self) -> int:
        return len(self._store.values)

    @property
    def bulk_ok(self) -> bool:
        """Whether blocks of ticks (:meth:`tick_many`) serve this configuration."""
        return self.estimator.bulk_ok

    @property
    def interpolated(self) -> list[bool] | None:
        """Per input, whether the resampler interpolates it; None: inputs are held."""
        return None if self._resampler is None else list(self._resampler.interpolated)

    def set_inputs(self, values: list[float], times: list[float]) -> None:
        """Put the store as a block of frames left it (bulk replay)."""
        self._store.values[:] = values
        self._store.times[:] = times

    def set_resampled(
        self, i: int, held_t: float, held_v: float, pending_t: list[float], pending_v: list[float]
    ) -> None:
        """Put input i's resampler state as a block of frames left it (bulk replay)."""
        assert self._resampler is not None
        self._resampler.set_state(i, held_t, held_v, pending_t, pending_v)

    def set_decode_counts(self, row: list[int]) -> None:
        """The decoder's counters, in :data:`apest.io.codec.COUNTER_FIELDS` order."""
        self.decoder.counters.set_all(row)

    def add_seen(self, message: str, n: int) -> None:
        self.decoder.seen[message] += n

    # -- a reload -------------------------------------------------------------------

    def reconfigure(self, config: Config) -> list[str]:
        """Take a new configuration whose estimator fingerprint is this one's.

        Everything the engine has learned and holds carries over: the estimator (learned
        state, reference windows, an event or fit in progress), the signal store, the
        resampler, the tick rule, the decoder and every counter. What is published (ids,
        rates) is the new configuration's; the encoded-frame cache carries over if that
        is unchanged. Returns the settings that differ but apply only at the next start.
        """
        old = self.config
        if (config.output, config.can.output_priority, config.can.output_source_address) != (
            old.output,
            old.can.output_priority,
            old.can.output_source_address,
        ):
            self._outputs(config)  # raises ConfigError on a clash; nothing changed then
        self.config = config
        later = [
            f"can.{k}"
            for k in ("resample", "resample_delay_s", "lock_offset_s", "semantics")
            if getattr(config.can, k) != getattr(old.can, k)
        ]
        return later
