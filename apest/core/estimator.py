"""The estimator: all configured wheels and the vehicle-level gates, one tick per sample.

Pure and deterministic: the shell writes decoded inputs into :attr:`Estimator.store`
and calls :meth:`Estimator.tick` every 10 ms with the tick's time; nothing here
reads a clock or does I/O. Live daemon, replay and simulator benchmark all drive
this same object. The fast replay hands it a block of ticks at once
(:meth:`Estimator.tick_many`: the store's rows as arrays), which gives bit for
bit what the ticks one by one give (tests/test_tick_many.py).

Gates (thesis ch. 2.1's simplifications): *hard* ones reject a whole event (ABS,
retarder and exhaust brake active, stale inputs), *soft* ones matter until the
point of deviation (accelerator pressed, clutch closed where required, speed
outside the window, turning). A configured gate input that is missing (J1939 no
value) or stale counts as violated: a gate that cannot be checked does not pass.

>>> from apest.core.params import EstimatorParams
>>> est = Estimator(EstimatorParams())
>>> [w.name for w in est.wheels], est.tick(0.0)
(['FL', 'FR', 'RL', 'RR'], [])
"""

from __future__ import annotations

import itertools
import math
import traceback
from collections.abc import Callable, Generator, Iterable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.core.event import GATE_REASONS, EventResult
from apest.core.history import RawHistory, Window
from apest.core.inputs import VEHICLE_INPUTS, InputName, wheel_inputs
from apest.core.onset_design import load_transfer
from apest.core.onset_fit import WheelFit, fit_steps
from apest.core.params import EstimatorParams
from apest.core.signals import SignalStore
from apest.core.wheel import Snapshot, WheelEstimator

#: gate reasons by the codes :meth:`Estimator.tick_many` works with (0: none)
_REASONS: tuple[str | None, ...] = (None, *GATE_REASONS)
_CODE = {r: i for i, r in enumerate(_REASONS) if r is not None}


@dataclass
class Marks:
    """Where, in a block of :meth:`Estimator.tick_many`, what each wheel publishes changed.

    Per wheel, in row order: (row, :meth:`WheelEstimator.snapshot` after it) wherever
    an emitted event may have changed it (an observation; with the event fit, only a
    settled fit, :meth:`Estimator._fits_many`), and (row, stale after it) wherever
    staleness may have changed; what the wheel publishes after any row is then the
    latest of each at or before it.
    """

    filters: list[list[tuple[int, Snapshot]]]
    stale: list[list[tuple[int, bool]]]

    @classmethod
    def of(cls, est: Estimator) -> Marks:
        """Empty marks with each wheel's state before the block (row -1)."""
        return cls(
            [[(-1, w.snapshot())] for w in est.wheels], [[(-1, w.stale)] for w in est.wheels]
        )

    def note(self, row: int, wheels: Iterable[WheelEstimator], index: Iterable[int]) -> None:
        """What these wheels (at these positions) publish after ``row``."""
        for w, n in zip(wheels, index, strict=True):
            self.filters[n].append((row, w.snapshot()))


_Job = Generator[None, None, list[WheelFit | None]]
#: wraps each event fit the estimator starts: (its number from 1, its steps) -> steps
FitHook = Callable[[int, _Job], _Job]

FloatArray = npt.NDArray[np.float64]

_HARD_GATES = (
    ("abs_active", "abs_active"),
    ("retarder_active", "retarder_active"),
    ("exhaust_brake_active", "exhaust_brake_active"),
)


class Estimator:
    """Per-wheel application-pressure estimators behind one 100 Hz ``tick``."""

    def __init__(self, params: EstimatorParams, inputs: Iterable[str] | None = None) -> None:
        """``inputs``: the vehicle-level inputs this vehicle provides (default: all)."""
        self.params = params
        available = set(VEHICLE_INPUTS if inputs is None else inputs)
        unknown = available - set(VEHICLE_INPUTS)
        if unknown:
            raise ValueError(f"unknown inputs: {sorted(unknown)}")
        names = [n for n in VEHICLE_INPUTS if n in available]
        for w in params.wheels:
            names.extend(wheel_inputs(w.name))
        self.store = SignalStore(names)
        idx = self.store.index
        self.wheels = [WheelEstimator(w.name, params) for w in params.wheels]
        self._speed = [idx[str(InputName("speed", w.name))] for w in params.wheels]
        self._press = [idx[str(InputName("pressure", w.name))] for w in params.wheels]
        partner: list[int | None] = []
        for w in params.wheels:
            others = [
                j for j, o in enumerate(params.wheels) if o.axle == w.axle and o.side != w.side
            ]
            partner.append(others[0] if others else None)
        self._partner = partner
        self._hard = [(idx[n], r) for n, r in _HARD_GATES if n in idx]
        e = params.event
        self._accel = idx.get("accelerator_pedal")
        self._clutch = idx.get("clutch_open") if e.require_clutch_open else None
        self._thr = e.pressure_threshold_bar
        self._acc_max = e.accelerator_max_pct
        self._vmin, self._vmax = e.speed_min_kmh, e.speed_max_kmh
        self._turn = e.turning_max_ratio
        self._max_age = params.stale_after_s
        self.ticks = 0
        # the event fit's raw history: (t, speeds, pressures, torque, slope) per tick
        self._fit = params.onset.method == "fit"
        self._raw = RawHistory(max(1, round(params.onset.buffer_s / params.dt)), len(params.wheels))
        self._torque = idx.get("wheel_torque")
        self._slope = idx.get("road_slope")
        self._driven = np.array([w.driven for w in params.wheels])
        on = params.onset
        self._transfer = (
            load_transfer(
                [w.axle for w in params.wheels], on.cg_height_over_wheelbase, on.front_axle_share
            )
            if on.load_transfer
            else None
        )
        # a running fit: its steps and the events it will settle, per wheel
        self._job: _Job | None = None
        self._job_events: list[list[EventResult]] = []
        #: fits started so far, and a wrapper for each new one (the daemon's fault
        #: injection, apest.daemon.inject; None in normal use)
        self.fits_started = 0
        self.fit_hook: FitHook | None = None

    def _input_problem(self, i: int, t: float) -> str | None:
        """'missing_inputs' / 'stale_inputs' when input i cannot be used now."""
        if not math.isfinite(self.store.values[i]):  # NaN: a no-value code
            return "missing_inputs"
        if t - self.store.times[i] > self._max_age:
            return "stale_inputs"
        return None

    def tick(self, t: float) -> list[EventResult]:
        """Run one sample at time ``t``; return the braking events that ended in it."""
        self.ticks += 1
        values, times = self.store.values, self.store.times
        max_age = self._max_age
        hard: str | None = None
        for i, reason in self._hard:
            problem = self._input_problem(i, t)
            if problem is not None or values[i] == 1.0:
                hard = problem or reason
                break
        soft: str | None = None
        if self._accel is not None:
            soft = self._input_problem(self._accel, t)
            if soft is None and values[self._accel] > self._acc_max:
                soft = "accelerator_pressed"
        if soft is None and self._clutch is not None:
            soft = self._input_problem(self._clutch, t)
            if soft is None and values[self._clutch] != 1.0:
                soft = "clutch_closed"
        thr = self._thr
        braking_raw = False
        for i in self._press:
            if values[i] > thr:
                braking_raw = True
                break
        out: list[EventResult] = []
        speed, press, partner = self._speed, self._press, self._partner
        for n, wheel in enumerate(self.wheels):
            si, pi = speed[n], press[n]
            v, p = values[si], values[pi]
            tv, tp = times[si], times[pi]
            if not (math.isfinite(v) and math.isfinite(p)) or t - tv > max_age or t - tp > max_age:
                wheel.go_stale(t, out)
                continue
            wsoft = soft
            if wsoft is None:
                if not self._vmin <= v <= self._vmax:
                    wsoft = "speed_out_of_range"
                else:
                    j = partner[n]
                    if j is not None:
                        vp = values[speed[j]]
                        if vp == vp and abs(v - vp) > self._turn * 0.5 * (v + vp):
                            wsoft = "turning"
            wheel.update(t, v, tv, p, tp, hard, wsoft, braking_raw, out)
        if self._fit:
            self._record(t)
            if self._job is not None:
                self._step(out)
            elif not any(w.in_event for w in self.wheels) and any(w.pending for w in self.wheels):
                self._start_job(out)
        return out

    # -- the event fit (onset.method = "fit") ------------------------------------------

    def _record(self, t: float) -> None:
        values = self.store.values
        speeds = [values[i] for i in self._speed]
        pressures = [values[i] for i in self._press]
        if not all(map(math.isfinite, speeds)) or not all(map(math.isfinite, pressures)):
            self._raw.clear()  # a gap (or a value no fit can use): not contiguous
            return
        torque = values[self._torque] if self._torque is not None else math.nan
        slope = values[self._slope] if self._slope is not None else math.nan
        # the row's time is the speed sample's own (the ECU's clock, not the tick's)
        t_row = self.store.times[self._speed[0]]
        if len(self._raw) and t_row <= self._raw.last_t:
            return  # no new speed sample since the last tick
        self._raw.append(t_row, speeds, pressures, torque, slope)

    def _start_job(self, out: list[EventResult]) -> None:
        """Take the wheels' pending events and start one joint fit over their window.

        The fit advances one step per tick (:meth:`_step`), a few milliseconds each,
        so no tick blocks; events that end meanwhile wait for the next fit.
        """
        taken = [list(w.pending or ()) for w in self.wheels]
        for w in self.wheels:
            if w.pending:
                w.pending.clear()
        t_from, t_to = self._fit_span(taken)
        self._launch(taken, t_from, self._raw.between(t_from, t_to), out)
        if self._job is not None:
            self._step(out)

    def _fit_span(self, taken: list[list[EventResult]]) -> tuple[float, float]:
        """The times the fit of these events needs: from ``pre_s`` before the first on."""
        pending = [ev for evs in taken for ev in evs]
        t_from = min(ev.t_start for ev in pending) - self.params.onset.pre_s
        return t_from, max(ev.t_end for ev in pending)

    def _launch(
        self,
        taken: list[list[EventResult]],
        t_from: float,
        window: Window | None,
        out: list[EventResult],
    ) -> None:
        """Start the fit of ``taken`` on its window (t, speeds, pressures, torque, slope),
        or settle them at once if the history no longer reaches back."""
        self._job_events = taken
        if window is None or not len(window[0]) or window[0][0] > t_from + 0.5:
            lost = WheelFit(math.nan, math.inf, 0.0, 0.0, False, "window_lost")
            self._settle([lost] * len(self.wheels), out)
            return
        t, v, p, tq, sl = window
        self._job = _guarded(
            lambda: fit_steps(
                t,
                v,
                p,
                p.max(axis=1) > self._thr,
                np.array([w.filter.estimate for w in self.wheels]),
                self.params.onset,
                tq if np.isfinite(tq).all() else None,
                self._driven,
                sl if np.isfinite(sl).all() else None,
                self._transfer,
                np.array([0.0 if w.lag is None else w.lag.applied for w in self.wheels]),
            ),
            len(self.wheels),
        )
        self.fits_started += 1
        if self.fit_hook is not None:
            self._job = self.fit_hook(self.fits_started, self._job)

    def _step(self, out: list[EventResult]) -> None:
        assert self._job is not None
        try:
            next(self._job)
        except StopIteration as done:
            self._job = None
            self._settle(done.value, out)

    def _settle(self, fits: list[WheelFit | None], out: list[EventResult]) -> None:
        for w, f, evs in zip(self.wheels, fits, self._job_events, strict=True):
            w.resolve(evs, f, out)
        self._job_events = []

    # -- a block of ticks at once (the fast replay) --------------------------------------

    @property
    def bulk_ok(self) -> bool:
        """Whether :meth:`tick_many` serves this configuration (else tick by tick)."""
        return all(w.bulk_ok for w in self.wheels)

    def tick_many(
        self,
        t: FloatArray,
        values: FloatArray,
        times: FloatArray,
        marks: Marks | None = None,
    ) -> list[tuple[int, list[EventResult]]]:
        """:meth:`tick` at each ``t[i]`` with the store holding ``values[i]``, ``times[i]``.

        Bit for bit what the ticks one by one give (events, learned state, the state
        the next tick starts from), but per wheel the samples between events run as
        arrays. Returns (row, the events of that tick), in the ticks' order. The store
        is left as it was: the caller sets it. ``marks``, if given, receives where
        what each wheel publishes changed (:class:`Marks`).
        """
        n_rows = len(t)
        found: list[tuple[int, int, list[EventResult]]] = []  # (row, order, events)
        if n_rows == 0:
            return []
        hard, soft = self._gate_codes(t, values, times)
        braking_raw = np.any(values[:, self._press] > self._thr, axis=1)
        in_event = np.zeros(n_rows + 1, dtype=np.int64)
        arrivals: list[list[int]] = []
        for n, wheel in enumerate(self.wheels):
            arrivals.append([-1] * len(wheel.pending or ()))
            si, pi = self._speed[n], self._press[n]
            v, p, tv, tp = values[:, si], values[:, pi], times[:, si], times[:, pi]
            with np.errstate(invalid="ignore"):
                fresh = ~(
                    ~np.isfinite(v)
                    | ~np.isfinite(p)
                    | (t - tv > self._max_age)
                    | (t - tp > self._max_age)
                )
                wsoft = self._wheel_soft(n, soft, v, values)
            edges = np.flatnonzero(np.diff(fresh.astype(np.int8))) + 1
            bounds = [0, *edges.tolist(), n_rows]
            for a, b in itertools.pairwise(bounds):
                if marks is not None:
                    marks.stale[n].append((a, not fresh[a]))
                if not fresh[a]:
                    out: list[EventResult] = []
                    wheel.go_stale(float(t[a]), out)
                    if out:
                        found.append((a, n, out))
                        if marks is not None and wheel.observes:
                            marks.note(a, [wheel], [n])
                    continue
                blk = wheel.update_many(
                    v[a:b], tv[a:b], p[a:b], tp[a:b], hard[a:b], wsoft[a:b],
                    braking_raw[a:b], _REASONS,
                )  # fmt: skip
                found.extend((a + q, n, evs) for q, evs in blk.events)
                if marks is not None:
                    marks.filters[n].extend((a + q, snap) for q, snap in blk.marks)
                arrivals[n].extend(a + q for q in blk.pending_at)
                for q0, q1 in blk.spans:
                    in_event[a + q0] += 1
                    in_event[a + q1] -= 1
        if self._fit:
            busy = np.cumsum(in_event[:n_rows]) > 0
            found.extend(self._fits_many(t, values, times, busy, arrivals, marks))
        self.ticks += n_rows
        found.sort(key=lambda x: (x[0], x[1]))
        merged: list[tuple[int, list[EventResult]]] = []
        for row, _, evs in found:
            if merged and merged[-1][0] == row:
                merged[-1][1].extend(evs)
            else:
                merged.append((row, list(evs)))
        return merged

    def _problem_codes(
        self, i: int, t: FloatArray, values: FloatArray, times: FloatArray
    ) -> npt.NDArray[np.int64]:
        """Per row: the code of 'missing_inputs' / 'stale_inputs' for input i, else 0."""
        with np.errstate(invalid="ignore"):
            codes: npt.NDArray[np.int64] = np.where(
                ~np.isfinite(values[:, i]),
                _CODE["missing_inputs"],
                np.where(t - times[:, i] > self._max_age, _CODE["stale_inputs"], 0),
            )
        return codes

    def _gate_codes(
        self, t: FloatArray, values: FloatArray, times: FloatArray
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """Per row: the hard and the soft gate violated (codes of :data:`_REASONS`), as tick()."""
        n_rows = len(t)
        hard = np.zeros(n_rows, dtype=np.int64)
        for i, reason in reversed(self._hard):  # the first in order wins
            problem = self._problem_codes(i, t, values, times)
            code = np.where(problem > 0, problem, np.where(values[:, i] == 1.0, _CODE[reason], 0))
            hard = np.where(code > 0, code, hard)
        soft = np.zeros(n_rows, dtype=np.int64)
        if self._accel is not None:
            problem = self._problem_codes(self._accel, t, values, times)
            with np.errstate(invalid="ignore"):
                pressed = values[:, self._accel] > self._acc_max
            soft = np.where(
                problem > 0, problem, np.where(pressed, _CODE["accelerator_pressed"], 0)
            )
        if self._clutch is not None:
            problem = self._problem_codes(self._clutch, t, values, times)
            closed = values[:, self._clutch] != 1.0
            clutch = np.where(problem > 0, problem, np.where(closed, _CODE["clutch_closed"], 0))
            soft = np.where(soft > 0, soft, clutch)
        return hard, soft

    def _wheel_soft(
        self, n: int, soft: npt.NDArray[np.int64], v: FloatArray, values: FloatArray
    ) -> npt.NDArray[np.int64]:
        """The wheel's soft gate per row: the vehicle's, else speed window, else turning."""
        out = np.where(~((self._vmin <= v) & (v <= self._vmax)), _CODE["speed_out_of_range"], 0)
        j = self._partner[n]
        if j is not None:
            vp = values[:, self._speed[j]]
            turning = ~np.isnan(vp) & (np.abs(v - vp) > self._turn * 0.5 * (v + vp))
            out = np.where(out > 0, out, np.where(turning, _CODE["turning"], 0))
        return np.where(soft > 0, soft, out)

    def _fits_many(
        self,
        t: FloatArray,
        values: FloatArray,
        times: FloatArray,
        busy: npt.NDArray[np.bool_],
        arrivals: list[list[int]],
        marks: Marks | None,
    ) -> list[tuple[int, int, list[EventResult]]]:
        """The event fits of a block: :meth:`_record`, :meth:`_start_job` and :meth:`_step`
        as the ticks one by one would run them, each fit computed in one go."""
        n_rows, n_wheels = len(t), len(self.wheels)
        hist = _History(self, values, times)
        found: list[tuple[int, int, list[EventResult]]] = []

        def emit(row: int, out: list[EventResult]) -> None:
            if out:
                found.append((row, n_wheels, out))
                if marks is not None:
                    marks.note(row, self.wheels, range(n_wheels))

        def settle(row: int, fits: list[WheelFit | None]) -> None:
            out: list[EventResult] = []
            self._settle(fits, out)
            emit(row, out)

        row = 0
        if self._job is not None:
            fits, yields = _drain(self._job)
            if yields >= n_rows:
                self._job = _replay(fits, yields - n_rows)
                hist.store(self)
                return found
            self._job = None
            settle(yields, fits)
            row = yields + 1
        free = np.flatnonzero(~busy)
        while True:
            firsts = [a[0] for a in arrivals if a]
            if not firsts:
                break
            i = int(np.searchsorted(free, max(row, min(firsts), 0)))
            if i == len(free):
                break
            row = int(free[i])
            taken: list[list[EventResult]] = []
            for w, a in zip(self.wheels, arrivals, strict=True):
                cut = sum(1 for x in a if x <= row)
                pend = w.pending if w.pending is not None else []
                taken.append(pend[:cut])
                del pend[:cut], a[:cut]
            t_from, t_to = self._fit_span(taken)
            out: list[EventResult] = []
            self._launch(taken, t_from, hist.window(row, t_from, t_to), out)
            if self._job is None:  # settled at once
                emit(row, out)
                row += 1
                continue
            fits, yields = _drain(self._job)
            if row + yields >= n_rows:
                self._job = _replay(fits, row + yields - n_rows)
                break
            self._job = None
            settle(row + yields, fits)
            row += yields + 1
        hist.store(self)
        return found

    # -- persistence ---------------------------------------------------------------

    def state_dict(self) -> dict[str, dict[str, float]]:
        """Each wheel's learned state (filter and fault counters)."""
        return {w.name: w.state_dict() for w in self.wheels}

    def restore(self, state: dict[str, dict[str, float]]) -> None:
        for w in self.wheels:
            if w.name in state:
                w.restore(state[w.name])


def _guarded(start: Callable[[], _Job], n_wheels: int) -> _Job:
    """The steps of the fit ``start()`` begins, with an unexpected exception turned into
    its result: every wheel's fit fails with ``why = "error"`` and the exception's text
    and traceback as ``detail``, so its events are dropped (``fit_error``) and the
    estimator goes on. Defence in depth: the fit is meant never to raise, and one that
    does must cost one event, not the daemon (tests/test_fit_error.py).
    The traceback starts here, the frame that caught it, so the ticks one by one and
    :meth:`Estimator.tick_many` give the same text."""
    try:
        fits: list[WheelFit | None] = yield from start()
    except Exception as exc:  # any bug in the fit drops one event, never the estimator
        failed = WheelFit(math.nan, math.inf, 0.0, math.nan, False, "error", _describe(exc))
        return [failed] * n_wheels
    return fits


def _describe(exc: BaseException) -> str:
    """The exception and its traceback as text, without reading source files (the core
    does no I/O): ``ValueError: ...`` then a line per frame, innermost last."""
    frames = traceback.StackSummary.extract(
        traceback.walk_tb(exc.__traceback__), lookup_lines=False
    )
    lines = [f'  File "{f.filename}", line {f.lineno}, in {f.name}' for f in frames]
    return "\n".join([f"{type(exc).__name__}: {exc}", *lines])


def _drain(job: _Job) -> tuple[list[WheelFit | None], int]:
    """Run a fit to its end: its result, and how many times it yielded (ticks it spans)."""
    yields = 0
    while True:
        try:
            next(job)
        except StopIteration as done:
            return done.value, yields
        yields += 1


def _replay(fits: list[WheelFit | None], yields: int) -> _Job:
    """A fit already computed that still yields ``yields`` times, as the ticks expect."""
    for _ in range(yields):
        yield
    return fits


class _History:
    """The event fit's raw history over a block: :meth:`Estimator._record` in arrays."""

    def __init__(self, est: Estimator, values: FloatArray, times: FloatArray) -> None:
        speeds, press = values[:, est._speed], values[:, est._press]
        gap = ~np.isfinite(speeds).all(axis=1) | ~np.isfinite(press).all(axis=1)
        valid: npt.NDArray[np.bool_] = np.logical_not(gap)
        n_rows = len(values)
        nan = np.full(n_rows, np.nan)
        torque = values[:, est._torque] if est._torque is not None else nan
        slope = values[:, est._slope] if est._slope is not None else nan
        t_row = times[:, est._speed[0]]
        self.held = est._raw
        # the rows kept before the block go on, unless the first row clears them
        self.carried = bool(n_rows and valid[0] and len(est._raw))
        self.empty = RawHistory(est._raw.size, len(est.wheels))
        kept = np.zeros(n_rows, dtype=np.bool_)
        run_start = np.zeros(n_rows, dtype=np.int64)
        edges = np.flatnonzero(np.diff(valid.astype(np.int8))) + 1
        for a, b in itertools.pairwise([0, *edges.tolist(), n_rows]):
            if not valid[a]:
                continue
            run_start[a:b] = a
            before = est._raw.last_t if a == 0 and self.carried else -np.inf
            tr = t_row[a:b]
            prev = np.maximum(before, np.concatenate([[-np.inf], np.maximum.accumulate(tr)[:-1]]))
            kept[a:b] = tr > prev
        self.valid, self.run_start = valid, run_start
        self.rows = np.flatnonzero(kept)
        r = self.rows
        self.block: Window = (t_row[r], speeds[r], press[r], torque[r], slope[r])

    def _part(self, row: int) -> tuple[RawHistory, Window]:
        """At ``row``: the history kept before the block that still counts, and the block's
        rows kept since (speeds and pressures rows x wheels)."""
        a = int(self.run_start[row])
        lo = int(np.searchsorted(self.rows, a))
        hi = int(np.searchsorted(self.rows, row, side="right"))
        before = self.held if a == 0 and self.carried else self.empty
        return before, tuple(x[lo:hi] for x in self.block)  # type: ignore[return-value]

    def window(self, row: int, t_from: float, t_to: float) -> Window | None:
        """What :meth:`Estimator._start_job` takes from the history at ``row``."""
        if not self.valid[row]:
            return None
        before, since = self._part(row)
        return before.between(t_from, t_to, since)

    def store(self, est: Estimator) -> None:
        """Leave the estimator's history as the last row of the block leaves it."""
        last = len(self.valid) - 1
        if last < 0:
            return
        if not self.valid[last]:
            est._raw.clear()
            return
        before, since = self._part(last)
        if before is not est._raw:
            est._raw.clear()
        est._raw.extend(since)
