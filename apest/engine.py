"""The engine: decoder, estimator core and publisher, driven by replay and daemon alike.

The shell hands it frames (:meth:`Engine.on_frame`) and calls :meth:`Engine.tick`
every 10 ms with the tick's time; it returns the braking events that ended and
the frames to publish (per-wheel estimates at ``output.estimate_rate_hz``, the
status at ``output.status_rate_hz``). Same inputs, same outputs: a replayed log
gives the estimates the live daemon gave.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from apest.config import Config, ConfigError
from apest.core.estimator import Estimator, Marks
from apest.core.event import EventResult
from apest.core.resample import Resampler
from apest.core.signals import VEHICLE_INPUTS
from apest.core.wheel import Snapshot, WheelEstimator
from apest.io.codec import InputDecoder, OutputEncoder

#: input groups of APEST_Status.StaleInputs / MissingInputs (bit -> inputs)
STATUS_GROUPS: tuple[tuple[int, tuple[str, ...]], ...] = (
    (1, ("speed_",)),
    (2, ("pressure_",)),
    (4, VEHICLE_INPUTS[:7]),
    (8, VEHICLE_INPUTS[7:]),
)

Published = tuple[int, bytes]
FloatArray = npt.NDArray[np.float64]


class Engine:
    """One vehicle's estimator with its CAN decoding and publishing."""

    def __init__(self, config: Config) -> None:
        self.config = config
        present = [n for n, ref in config.inputs.items() if ref]
        self.estimator = Estimator(config.estimator, present)
        self.store = self.estimator.store
        self.decoder = InputDecoder(config, self.store.index)
        wheels = [w.name for w in config.estimator.wheels]
        self.encoder = OutputEncoder(config, wheels)
        clash = set(self.encoder.output_ids) & set(self.decoder.extended_ids)  # outputs: 29-bit
        if clash:
            ids = ", ".join(f"0x{i:08X}" for i in sorted(clash))
            raise ConfigError(f"apest would transmit on ids it reads: {ids}; change can.output_*")
        dt = config.estimator.dt
        self._every_estimate = max(1, round(1.0 / (config.output.estimate_rate_hz * dt)))
        self._every_status = max(1, round(1.0 / (config.output.status_rate_hz * dt)))
        self._max_age = config.estimator.stale_after_s
        self._group_idx = [
            (bit, [i for n, i in self.store.index.items() if n.startswith(prefixes)])
            for bit, prefixes in STATUS_GROUPS
        ]
        self._encoded: dict[tuple[str, Snapshot, bool], Published] = {}
        self.t_start: float | None = None
        self.overruns = 0
        self.bus_errors = 0
        self.fit_errors = 0  # events dropped because their fit raised (APEST_Status.FitErrors)
        #: ``can.resample = "linear"``: frames go to the resampler, which fills the store as
        #: of ``resample_delay`` before each tick (apest.core.resample); None: held
        self.resampler: Resampler | None = None
        self.resample_delay = 0.0
        if config.resample == "linear":
            names = self.store.names
            self.resample_delay = config.can.resample_delay_s
            interpolated = [n.startswith("speed_") for n in names]
            self.resampler = Resampler(len(names), interpolated, self.resample_delay)
            self._arrived_v = [math.nan] * len(names)
            self._arrived_t = [math.nan] * len(names)
        #: each input message's store indices (on_frame runs per frame: 400 a second)
        self._target_idx = {id(m): tuple(i for i, _ in m.targets) for m in self.decoder.messages}

    def on_frame(
        self, can_id: int, data: bytes, t: float, extended: bool = True, fd: bool = False
    ) -> str | None:
        """Decode one received frame (an 11-bit id if not ``extended``; CAN FD if ``fd``)
        into the signal store, or the resampler; return its problem or None."""
        if self.resampler is None:
            return self.decoder.decode(
                can_id, data, t, self.store.values, self.store.times, extended, fd
            )
        dec = self.decoder.lookup(can_id, extended)
        arrived_v, arrived_t = self._arrived_v, self._arrived_t
        if dec is None:
            return self.decoder.decode(can_id, data, t, arrived_v, arrived_t, extended, fd)
        idx = self._target_idx.get(id(dec))
        if idx is None:  # a decoder built after this engine (not the case today)
            idx = tuple(i for i, _ in dec.targets)
        for i in idx:
            arrived_t[i] = math.nan  # what the frame does not write stays NaN
        problem = self.decoder.decode(can_id, data, t, arrived_v, arrived_t, extended, fd)
        push = self.resampler.push
        for i in idx:
            if arrived_t[i] == arrived_t[i]:
                push(i, t, arrived_v[i])
        return problem

    def tick(self, t: float) -> tuple[list[EventResult], list[Published]]:
        """One tick at time ``t`` (the core's time is ``t - resample_delay``)."""
        if self.resampler is not None:
            t = t - self.resample_delay
            self.resampler.fill(t, self.store.values, self.store.times)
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

    def estimate_frames(self) -> list[Published]:
        return [self._estimate_frame(w, w.snapshot(), w.stale) for w in self.estimator.wheels]

    def _estimate_frame(self, w: WheelEstimator, snap: Snapshot, stale: bool) -> Published:
        """APEST_Estimate of a wheel in a given state (the same state encodes once)."""
        key = (w.name, snap, stale)
        frame = self._encoded.get(key)
        if frame is None:
            estimate, last_observed, count, spread, implausible = snap
            frame = self.encoder.estimate(
                w.name,
                {
                    "ApplicationPressure": estimate,
                    "LastObservedPressure": last_observed,
                    "ObservationCount": count,
                    "EstimateSpread": spread,
                    "EstimateState": int(w.state_of(stale, implausible, count)),
                },
            )
            if len(self._encoded) > 4096:
                self._encoded.clear()
            self._encoded[key] = frame
        return frame

    def input_masks(self, t: float) -> tuple[int, int]:
        """(stale, missing) bit masks of the input groups, for APEST_Status."""
        values, times, max_age = self.store.values, self.store.times, self._max_age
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
