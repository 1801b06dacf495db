"""One wheel's estimator: derivative, alignment, reference, WECO, event logic, filter.

Per 100 Hz sample k (thesis ch. 7.3.3 and 8):

1. the causal symmetric difference gives the acceleration of sample k - h, and
   the pressure of sample k - h is delayed to pair with it (eq. 36, ch. 6.4);
2. while the wheel is not braked and no gate is violated, that acceleration
   feeds the rolling pre-braking reference; a violated gate (ABS, retarder,
   turning, ...) empties it, since its samples do not describe free rolling;
3. when the aligned pressure rises above the threshold an event starts: the
   reference is frozen and each aligned sample is standardised against it and fed
   to the WECO rules; the first rule firing is the point of deviation and the
   aligned pressure there the event's observation;
4. when the pressure has been back at the threshold for ``END_HOLD`` samples the
   event ends: an accepted observation updates the recursive filter.

Gate timing: the acceleration produced at tick k spans raw samples k - 2h .. k,
so a condition seen at raw tick k first touches the sample produced at that very
tick and keeps touching the next 2h samples; that is how long the reference stays
empty after a gate clears.

:meth:`WheelEstimator.update_many` does the same for a block of samples: steps 1-3
between events as arrays, and at each event the very transitions :meth:`update`
uses (``_start``, ``_finish``), so both give the same results bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from apest.core.change_filter import ChangeAwareFilter
from apest.core.cusum import LowerCusum
from apest.core.delay import DelayLine
from apest.core.derivative import SymmetricDifference
from apest.core.event import EventResult, WheelState
from apest.core.lag import LagEstimator
from apest.core.observer import AccelerationObserver
from apest.core.onset_fit import WheelFit
from apest.core.params import EstimatorParams
from apest.core.recursive_filter import RecursiveFilter, VarianceAwareFilter
from apest.core.reference import RollingStats
from apest.core.weco import WecoRules

#: aligned samples at or below the threshold that end an event (0.2 s at 100 Hz);
#: a pressure flickering at its first truncation step stays one event
END_HOLD = 20

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


class Snapshot(NamedTuple):
    """What a wheel publishes, but for staleness (:meth:`WheelEstimator.snapshot`)."""

    estimate: float
    last_observed: float | None
    observations: int  # the filter's count ("count" is a tuple method's name)
    spread: float
    #: implausible observations in a row
    implausible: int


@dataclass
class WheelBlock:
    """What :meth:`WheelEstimator.update_many` did, by sample index within the block."""

    #: (sample, the events that sample emitted)
    events: list[tuple[int, list[EventResult]]] = field(default_factory=list)
    #: samples that added an event to :attr:`WheelEstimator.pending`
    pending_at: list[int] = field(default_factory=list)
    #: [first, end) samples after which the wheel is inside an event (end = len: still in one)
    spans: list[tuple[int, int]] = field(default_factory=list)
    #: (sample, :meth:`WheelEstimator.snapshot` after it) where an emitted event may have
    #: changed it (:attr:`WheelEstimator.observes`)
    marks: list[tuple[int, Snapshot]] = field(default_factory=list)


class WheelEstimator:
    """Streaming estimator of one wheel's application pressure."""

    __slots__ = (
        "_below",
        "_dev_p",
        "_dev_rule",
        "_dev_t",
        "_dirty_reason",
        "_dirty_until",
        "_ev_reason",
        "_ev_start",
        "_fault_after",
        "_freeze_raw",
        "_h2",
        "_implausible",
        "_k",
        "_min_samples",
        "_min_std",
        "_min_valid",
        "_p_max",
        "_p_min",
        "_thr",
        "_trail",
        "_z_mean",
        "_z_std",
        "cusum",
        "deriv",
        "filter",
        "in_event",
        "lag",
        "last_acc",
        "last_observed",
        "last_p",
        "last_t",
        "name",
        "pdelay",
        "pending",
        "ref",
        "stale",
        "weco",
    )

    def __init__(self, name: str, params: EstimatorParams) -> None:
        d, r, e, f = params.derivative, params.reference, params.event, params.filter
        self.name = name
        self.deriv: SymmetricDifference | AccelerationObserver
        if d.method == "observer":
            # the acceleration of the current sample: pair it with the current pressure
            self.deriv = AccelerationObserver(params.dt, d.jerk_psd, d.speed_noise_kmh)
            self.pdelay: DelayLine[tuple[float, float]] = DelayLine(0)
            memory = round(d.observer_memory_s / params.dt)
        else:
            self.deriv = SymmetricDifference(d.h, params.dt, use_timestamps=d.use_timestamps)
            self.pdelay = DelayLine(d.h)
            memory = 2 * d.h
        det = params.detector
        self.cusum = (
            LowerCusum(det.cusum_k, arl0=det.cusum_arl0, variance_factor=det.cusum_variance_factor)
            if det.method == "cusum"
            else None
        )
        #: the event's aligned (t, p) until its point of deviation (CUSUM looks back)
        self._trail: list[tuple[float, float]] = []
        self.ref = RollingStats(r.window)
        self.weco = WecoRules(params.weco.rules, params.weco.side)
        self.filter: RecursiveFilter | VarianceAwareFilter | ChangeAwareFilter
        if f.kind == "change":
            self.filter = ChangeAwareFilter(
                f.initial_bar,
                f.initial_spread_bar,
                f.process_noise_bar,
                f.gate_sigma,
                f.min_observation_std_bar,
                f.change_threshold,
                f.steady_threshold,
            )
        elif f.kind == "variance":
            self.filter = VarianceAwareFilter(
                f.initial_bar,
                f.initial_spread_bar,
                f.process_noise_bar,
                f.gate_sigma,
                f.min_observation_std_bar,
            )
        else:
            self.filter = RecursiveFilter(f.initial_bar, f.kd, f.initial_spread_bar)
        on = params.onset
        #: the wheel's lag from its pressure signal to its slip (F8), if it is learned
        self.lag = (
            LagEstimator(
                on.lag_probe_s,
                on.lag_max_s,
                on.lag_prior_s,
                on.lag_memory,
                on.variance_inflation,
                on.lag_dead_zone_s,
            )
            if on.method == "fit" and on.lag_probe_s > 0.0
            else None
        )
        #: events waiting for the event fit (``onset.method = "fit"``), else unused
        self.pending: list[EventResult] | None = [] if params.onset.method == "fit" else None
        self._thr = e.pressure_threshold_bar
        self._min_samples = r.min_samples
        self._min_std = r.min_std
        self._h2 = memory  # samples a disturbance stays in the acceleration
        self._freeze_raw = e.vehicle_braking_freezes_reference
        self._p_min, self._p_max = f.plausible_min_bar, f.plausible_max_bar
        self._fault_after = f.fault_after
        self._min_valid = f.min_valid_observations
        self._k = 0
        self._dirty_until = -1
        self._dirty_reason: str | None = None
        self._implausible = 0
        self._ev_start = 0.0
        self._ev_reason: str | None = None
        self._dev_t: float | None = None
        self._dev_p = 0.0
        self._dev_rule: int | None = None
        self._below = 0
        self.in_event = False
        self.stale = True
        self.last_observed: float | None = None
        # the latest aligned sample, for traces and plots
        self.last_t = 0.0
        self.last_acc = 0.0
        self.last_p = 0.0
        # the reference frozen at the event's start, that its samples are scored against
        self._z_mean = 0.0
        self._z_std = 1.0

    # -- public surface -------------------------------------------------------------

    @property
    def state(self) -> WheelState:
        return self.state_of(self.stale, self._implausible, self.filter.count)

    def state_of(self, stale: bool, implausible: int, count: int) -> WheelState:
        """The state a wheel with these flags and counts is in."""
        if stale:
            return WheelState.STALE
        if implausible >= self._fault_after:
            return WheelState.FAULT
        if count == 0:
            return WheelState.INIT
        return WheelState.LEARNING if count < self._min_valid else WheelState.VALID

    def snapshot(self) -> Snapshot:
        """What the wheel publishes, but for staleness."""
        f = self.filter
        return Snapshot(
            estimate=f.estimate,
            last_observed=self.last_observed,
            observations=f.count,
            spread=f.spread,
            implausible=self._implausible,
        )

    @property
    def observes(self) -> bool:
        """Whether an event this wheel emits may change what it publishes (:meth:`snapshot`).
        Not with an event fit: the wheel's own events are then rejections or wait in
        :attr:`pending`, and only the fit's result (:meth:`resolve`) moves the filter."""
        return self.pending is None

    @property
    def estimate(self) -> float:
        return self.filter.estimate

    @property
    def ref_mean(self) -> float:
        """The reference mean: frozen inside an event, else the window's now (traces)."""
        return self._z_mean if self.in_event else self.ref.mean

    @property
    def ref_std(self) -> float:
        return self._z_std if self.in_event else self.ref.std

    def go_stale(self, t: float, out: list[EventResult]) -> None:
        """Inputs are stale or missing: drop the history (it would span a gap)."""
        if self.in_event:
            self._finish(t, out, "stale_inputs")
        if not self.stale:
            self.stale = True
            self.deriv.reset()
            self.pdelay.reset()
            self.ref.reset()

    def update(
        self,
        t: float,
        v_kmh: float,
        t_v: float,
        p_bar: float,
        t_p: float,
        hard: str | None,
        soft: str | None,
        braking_raw: bool,
        out: list[EventResult],
    ) -> None:
        """One 100 Hz sample with fresh inputs.

        ``hard`` names a gate that rejects a whole event (ABS, retarder, ...),
        ``soft`` one that matters until the point of deviation (accelerator,
        turning, speed window); ``braking_raw`` says some wheel's raw pressure is
        above the threshold (freezes the reference when so configured).
        """
        self.stale = False
        k = self._k = self._k + 1
        reason = hard or soft
        if reason is not None:
            self._dirty_until = k + self._h2
            self._dirty_reason = reason
        acc = self.deriv.update(v_kmh, t_v)
        aligned = self.pdelay.update((t_p, p_bar))
        if acc is None or aligned is None or not self.deriv.settled:
            return
        ta, pa = aligned
        self.last_t, self.last_acc, self.last_p = ta, acc, pa
        if not self.in_event:
            if pa > self._thr:
                self._start(ta, k)
            else:
                if k <= self._dirty_until:
                    self.ref.reset()
                elif not (self._freeze_raw and braking_raw):
                    self.ref.update(acc)
                return
        # inside an event
        if hard is not None and self._ev_reason is None:
            self._ev_reason = hard
        if self._dev_t is None:
            if soft is not None and self._ev_reason is None:
                self._ev_reason = soft
            z = (acc - self._z_mean) / self._z_std
            if self.cusum is None:
                rule = self.weco.update(z)
                if rule is not None:
                    self._dev_t, self._dev_p, self._dev_rule = ta, pa, rule
            else:
                self._trail.append((ta, pa))
                if self.cusum.update(z):
                    i = self.cusum.change_index or 0
                    self._dev_t, self._dev_p = self._trail[min(i, len(self._trail) - 1)]
        if pa > self._thr:
            self._below = 0
        else:
            self._below += 1
            if self._below >= END_HOLD and self._finish(ta, out, None):
                # the samples after a brake that bit are not free rolling
                self._dirty_until = k + self._h2
                self._dirty_reason = None

    @property
    def bulk_ok(self) -> bool:
        """Whether :meth:`update_many` serves this wheel (symmetric difference and WECO)."""
        return isinstance(self.deriv, SymmetricDifference) and self.cusum is None

    def update_many(
        self,
        v_kmh: FloatArray,
        t_v: FloatArray,
        p_bar: FloatArray,
        t_p: FloatArray,
        hard: IntArray,
        soft: IntArray,
        braking_raw: BoolArray,
        reasons: tuple[str | None, ...],
    ) -> WheelBlock:
        """:meth:`update` for each of a block of samples with fresh inputs, bit for bit.

        ``hard`` and ``soft`` are codes into ``reasons`` (0: no gate violated). The
        per-sample work (derivative, alignment, reference, WECO) runs on arrays; the
        event logic itself (:meth:`_start`, :meth:`_finish`) runs once per event.
        """
        assert isinstance(self.deriv, SymmetricDifference) and self.cusum is None
        block = WheelBlock()
        m = len(v_kmh)
        if m == 0:
            return block
        self.stale = False
        h, h2 = self.pdelay.n, self._h2
        k_first = self._k + 1
        self._k += m
        q = np.arange(m)
        code = np.where(hard > 0, hard, soft)
        last_gate = np.maximum.accumulate(np.where(code > 0, q, -1))
        gate_until = np.where(last_gate >= 0, k_first + last_gate + h2, -1)
        held = self.pdelay.history()
        seen = self.pdelay.seen
        ext_tp = np.concatenate([np.array([x[0] for x in held]), t_p])
        ext_p = np.concatenate([np.array([x[1] for x in held]), p_bar])
        self.pdelay.load(
            list(zip(ext_tp[-h:].tolist(), ext_p[-h:].tolist(), strict=True)), seen + m
        )
        acc = self.deriv.update_many(v_kmh, t_v)
        qf = min(m, max(0, 2 * self.deriv.h - seen))  # the first sample with an output
        last_bite = -1
        if qf < m:
            a = acc[qf:]
            j = len(held) + np.arange(qf, m) - h
            ta, pa = ext_tp[j], ext_p[j]
            self.last_t, self.last_acc, self.last_p = float(ta[-1]), float(a[-1]), float(pa[-1])
            last_bite = self._events_many(
                block, qf, a, ta, pa, k_first + qf, hard[qf:], soft[qf:], braking_raw[qf:],
                gate_until[qf:], last_gate[qf:], code, reasons,
            )  # fmt: skip
        self._dirty_until = max(self._dirty_until, int(gate_until[-1]))
        if last_gate[-1] > last_bite:
            self._dirty_reason = reasons[int(code[last_gate[-1]])]
        return block

    def _events_many(
        self,
        block: WheelBlock,
        qf: int,
        a: FloatArray,
        ta: FloatArray,
        pa: FloatArray,
        k0: int,
        hard: IntArray,
        soft: IntArray,
        braking_raw: BoolArray,
        gate_until: IntArray,
        last_gate: IntArray,
        code: IntArray,
        reasons: tuple[str | None, ...],
    ) -> int:
        """The event logic over a block's outputs (index r = sample - qf); returns the last
        sample whose event's brake bit (-1: none). ``last_gate`` holds sample indices, as
        ``code`` is indexed by them."""
        n = len(a)
        r_all = np.arange(n)
        ks = k0 + r_all
        above = pa > self._thr
        starts = np.flatnonzero(above)
        last_above = np.maximum.accumulate(np.where(above, r_all, -1))
        run_below = r_all - last_above  # samples at or below the threshold, in a row
        holds = np.flatnonzero(run_below == END_HOLD)  # where such a run reaches END_HOLD
        win = np.array(self.ref.values())
        last_bite = -1
        pos = 0
        span_from = 0
        while pos < n:
            if not self.in_event:
                i = int(np.searchsorted(starts, pos))
                s = int(starts[i]) if i < len(starts) else n
                if s > pos:
                    win = self._reference_many(win, a[pos:s], ks[pos:s], gate_until[pos:s],
                                               braking_raw[pos:s])  # fmt: skip
                if s == n:
                    break
                self._dirty_until = max(self._dirty_until, int(gate_until[s]))
                if last_gate[s] > last_bite:
                    self._dirty_reason = reasons[int(code[last_gate[s]])]
                self.ref.load(win.tolist())
                self._start(float(ta[s]), int(ks[s]))
                pos = span_from = s
            # inside an event from pos (just started, or going on from the last block)
            # the end: END_HOLD samples at or below the threshold, counting those before pos
            e = None
            early = pos + END_HOLD - self._below - 1
            if self._below and early < n and last_above[early] < pos:
                e = early
            else:
                i = int(np.searchsorted(holds, pos))
                e = int(holds[i]) if i < len(holds) else None
            stop = n if e is None else e + 1
            looking = self._dev_t is None
            dev = None
            if looking:
                dev = self.weco.scan((a[pos:stop] - self._z_mean) / self._z_std)
            if self._ev_reason is None:
                first_hard = np.flatnonzero(hard[pos:stop] > 0)
                soft_stop = stop if dev is None else pos + dev[0] + 1
                first_soft = np.flatnonzero(soft[pos:soft_stop] > 0) if looking else first_hard[:0]
                h1 = int(first_hard[0]) if first_hard.size else n
                s1 = int(first_soft[0]) if first_soft.size else n
                if h1 < n and h1 <= s1:
                    self._ev_reason = reasons[int(hard[pos + h1])]
                elif s1 < n:
                    self._ev_reason = reasons[int(soft[pos + s1])]
            if dev is not None:
                d = pos + dev[0]
                self._dev_t, self._dev_p, self._dev_rule = float(ta[d]), float(pa[d]), dev[1]
            if e is None:
                self._below = int(run_below[-1]) + (self._below if last_above[-1] < pos else 0)
                block.spans.append((qf + span_from, qf + n))
                break
            out: list[EventResult] = []
            queued = len(self.pending) if self.pending is not None else 0
            if self._finish(float(ta[e]), out, None):
                self._dirty_until = int(ks[e]) + self._h2
                self._dirty_reason = None
                last_bite = qf + e
            if out:
                block.events.append((qf + e, out))
                if self.observes:
                    block.marks.append((qf + e, self.snapshot()))
            if self.pending is not None and len(self.pending) > queued:
                block.pending_at.append(qf + e)
            block.spans.append((qf + span_from, qf + e))
            pos = e + 1
        if not self.in_event:
            self.ref.load(win.tolist())
        return last_bite

    def _reference_many(
        self,
        win: FloatArray,
        a: FloatArray,
        ks: IntArray,
        gate_until: IntArray,
        braking_raw: BoolArray,
    ) -> FloatArray:
        """The reference window after a stretch of samples outside events."""
        dirty = ks <= np.maximum(self._dirty_until, gate_until)
        take = ~dirty & ~braking_raw if self._freeze_raw else ~dirty
        resets = np.flatnonzero(dirty)
        if resets.size:
            r = int(resets[-1]) + 1
            kept: FloatArray = a[r:][take[r:]][-self.ref.window :]
            return kept
        out: FloatArray = np.concatenate([win, a[take]])[-self.ref.window :]
        return out

    def resolve(
        self, events: list[EventResult], fit: WheelFit | None, out: list[EventResult]
    ) -> None:
        """Settle events taken from :attr:`pending` with the event fit's result (a fit
        that raised drops them as ``fit_error``, its ``detail`` carried along)."""
        for ev in events:
            if fit is None or not fit.ok:
                why = "no_fit" if fit is None else fit.why
                detail = (fit.detail or None) if fit is not None else None
                out.append(
                    replace(
                        ev, accepted=False, reason=f"fit_{why}", estimate_bar=None, detail=detail
                    )
                )
            else:
                var = fit.variance
                if self.lag is not None:  # theta is only as sharp as the lag it was taken at
                    var += (fit.rate * self.lag.spread) ** 2
                self._observe(replace(ev, t=fit.t_cross, pressure_bar=fit.theta), var, out)
        if self.lag is not None and fit is not None and fit.ok and fit.probe:
            self.lag.update(self.lag.applied, fit.probe)

    def _observe(self, ev: EventResult, var: float | None, out: list[EventResult]) -> None:
        """Check an observation's plausibility, feed the filter, emit the result."""
        p = ev.pressure_bar if ev.pressure_bar is not None else 0.0
        if not self._p_min <= p <= self._p_max:
            self._implausible += 1
            out.append(replace(ev, accepted=False, reason="implausible_observation"))
            return
        self._implausible = 0
        est = self.filter.update(p, var)
        if self.filter.last_gated:
            out.append(replace(ev, accepted=False, reason="outlier"))
            return
        self.last_observed = p
        out.append(replace(ev, estimate_bar=est))

    # -- persistence ------------------------------------------------------------------

    def state_dict(self) -> dict[str, float]:
        d = self.filter.state()
        if self.lag is not None:
            d.update(self.lag.state())
        d["implausible"] = self._implausible
        if self.last_observed is not None:
            d["last_observed"] = self.last_observed
        return d

    def restore(self, d: dict[str, float]) -> None:
        """Resume a learned state; ValueError if it is not one this wheel could have."""
        implausible = d.get("implausible", 0)
        lo = d.get("last_observed")
        if not float(implausible).is_integer() or implausible < 0:
            raise ValueError(f"implausible {implausible!r} is not a count")
        if lo is not None and not (lo == lo and 0.0 <= float(lo) <= 64.0):
            raise ValueError(f"last_observed {lo!r} is not a pressure")
        if self.lag is not None:
            self.lag.restore(d)
        self.filter.restore(d)
        self._implausible = int(implausible)
        self.last_observed = None if lo is None else float(lo)

    # -- internals --------------------------------------------------------------------

    def _clear_event(self) -> None:
        self._ev_start = 0.0
        self._ev_reason = None
        self._dev_t = None
        self._dev_p = 0.0
        self._dev_rule = None
        self._below = 0

    def _start(self, ta: float, k: int) -> None:
        self.in_event = True
        self._ev_start = ta
        self.weco.reset()
        if self.cusum is not None:
            self.cusum.reset()
            self._trail.clear()
        if self.ref.count < self._min_samples:
            recent = self._dirty_reason if k <= self._dirty_until + self.ref.window else None
            self._ev_reason = recent or "short_pre_braking"
        mean, std = self.ref.stats()
        self._z_mean, self._z_std = mean, max(std, self._min_std)

    def _finish(self, t_end: float, out: list[EventResult], forced: str | None) -> bool:
        """Emit the event's result; return whether the brake bit (a deviation was found)."""
        reason = forced or self._ev_reason
        dev_t = self._dev_t
        t = dev_t if dev_t is not None else self._ev_start
        if reason is None and dev_t is None:
            reason = "no_deviation"
        p = self._dev_p
        if reason is None:
            found = EventResult(
                wheel=self.name,
                t=t,
                t_start=self._ev_start,
                t_end=t_end,
                accepted=True,
                pressure_bar=p,
                rule=self._dev_rule,
            )
            if self.pending is not None:
                # the observation comes from the event fit once no wheel brakes (resolve)
                self.pending.append(found)
            else:
                self._observe(found, None, out)
        else:
            out.append(
                EventResult(
                    wheel=self.name,
                    t=t,
                    t_start=self._ev_start,
                    t_end=t_end,
                    accepted=False,
                    reason=reason,
                    pressure_bar=p if dev_t is not None else None,
                    rule=self._dev_rule,
                )
            )
        self.in_event = False
        self._clear_event()
        return dev_t is not None
