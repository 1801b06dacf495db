"""The tick rule: which received frames go into which core tick, from their stamps alone.

The core takes one sample per 10 ms tick (thesis ch. 6.2: h = 50 samples of
10 ms). On a bus the samples come as frames, and this rule decides, from the
frames' receive stamps and their order and nothing else, when each core tick
falls and which frames are applied before it. The live daemon, the streaming
replay and the bulk replay all run it, so a candump of the live bus replays to
the very ticks the daemon ran:

* **one tick per wheel-speed frame.** A frame that carries the first wheel's
  speed (the *anchor*) makes a tick at its stamp plus the lock offset (2 ms by
  default: the rest of its bus cycle comes in meanwhile). An anchor less than half a
  period after the last accepted one is a repeat (a duplicate, a copy) and makes no
  tick of its own.
* **a tick runs before the first input frame stamped after it**: every input frame
  stamped up to a tick's time is applied before that tick, in receive order.
* **waiting for a late frame, then free-running.** When no anchor comes, the core
  ticks on its own: first 1.5 periods after the last anchor tick (an anchor up to
  half a period late still gets its own tick), then every period, so a lost frame
  costs one held sample, not a tick.
* **stale, then idle.** After ``idle_after`` such ticks (enough for the inputs to
  go stale in the core and for that to be published) the core stops until an
  anchor comes again: a parked truck costs nothing, and a gap of hours in a log
  is not ticked through.
* **clock steps.** A stamp more than :data:`STEP_BACK_S` before the latest one is
  the clock stepped back (or that latest stamp was wrong): the ticks still owed
  run, as after any long silence, and the rule starts again from that frame. The
  core's time then goes back too; it takes that as a break in its histories. A step
  forward is a gap like any other. Stamps are never altered: the core's times are
  the log's own.

:meth:`TickRule.before` and :meth:`TickRule.after` take one frame;
:meth:`TickRule.block` takes a block of frames as arrays and gives exactly what
they give frame by frame (tests/test_tickrule.py). The live daemon also runs a
tick once its clock has passed the tick's time plus a grace (:meth:`TickRule.due`),
so that it publishes without waiting for the next bus cycle: that decides *when*
a tick runs, never *what* it computes, unless an input frame stamped before that
tick arrives after it, which :attr:`TickRule.late` counts.

>>> rule = TickRule(dt=0.01, offset=0.002, idle_after=3)
>>> rule.before(10.000), rule.after(10.000, anchor=True)   # a wheel-speed frame
([], None)
>>> rule.before(10.001)                                     # its cycle's pressures
[]
>>> [round(x, 3) for x in rule.before(10.010)]             # the next cycle: the tick
[10.002]
>>> rule.after(10.010, anchor=True)
>>> [round(x, 3) for x in rule.before(10.100)]             # the speeds stopped
[10.012, 10.027, 10.037, 10.047]
>>> rule.pending() is None                                  # idle until the next one
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

#: a stamp this much (s) before the latest one is a clock step back, not a reordering
STEP_BACK_S = 1.0

#: :attr:`TickRule.index` when no tick is pending (before the first anchor, or idle)
IDLE = -2
#: :attr:`TickRule.index` when the pending tick is the anchor's own
ANCHOR = -1

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(slots=True)
class TickRule:
    """The core's ticks from the input frames' stamps (see the module doc).

    ``dt`` is the core's period, ``offset`` the lock offset (``0 <= offset < dt/2``),
    ``idle_after`` the number of free-running ticks before the core idles.
    """

    dt: float
    offset: float
    idle_after: int
    #: the last accepted anchor's tick time (the free ticks count from it)
    origin: float = math.nan
    #: the pending tick: :data:`ANCHOR`, a free tick's number (0, 1, ...), or :data:`IDLE`
    index: int = IDLE
    last_anchor: float = -math.inf
    #: the latest stamp since the start or the last clock step
    t_max: float = -math.inf
    last_tick: float = -math.inf
    ticks: int = 0
    #: clock steps back met
    steps: int = 0
    #: input frames stamped before a tick that :meth:`due` had already run (live only)
    late: int = 0
    _timed_out: float = math.nan

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be > 0, not {self.dt!r}")
        if not (math.isfinite(self.offset) and 0.0 <= self.offset < 0.5 * self.dt):
            raise ValueError(f"the lock offset must be in [0, dt/2), not {self.offset!r}")
        if self.idle_after < 1:
            raise ValueError(f"idle_after must be >= 1, not {self.idle_after!r}")

    def _at(self, index: int) -> float:
        """The time of tick ``index`` after the last anchor (the same expression as
        :meth:`block`'s, so both round alike)."""
        if index == ANCHOR:
            return self.origin
        return self.origin + (index + 1.5) * self.dt

    def _advance(self, at: float) -> None:
        self.ticks += 1
        self.last_tick = at
        self.index += 1
        if self.index >= self.idle_after:
            self.index = IDLE

    def pending(self) -> float | None:
        """The time of the next tick; None while idle."""
        return None if self.index == IDLE else self._at(self.index)

    def deadline(self, grace: float) -> float | None:
        """When (the stamps' clock) :meth:`due` runs the next tick; None while idle."""
        at = self.pending()
        return None if at is None else at + grace

    def before(self, t: float) -> list[float]:
        """An input frame stamped ``t`` arrived: the times of the ticks to run before it
        is applied."""
        out: list[float] = []
        if t < self.t_max - STEP_BACK_S:  # the clock stepped back
            while self.index != IDLE:  # the ticks a long silence would have run
                at = self._at(self.index)
                out.append(at)
                self._advance(at)
            self.t_max = t
            self.last_anchor = -math.inf
            self.steps += 1
        elif self._timed_out == self._timed_out:
            if t <= self._timed_out:
                self.late += 1  # a replay applies this frame before that tick
            else:
                self._timed_out = math.nan
        while self.index != IDLE:
            at = self._at(self.index)
            if not t > at:
                break
            out.append(at)
            self._advance(at)
        if t > self.t_max:
            self.t_max = t
        return out

    def after(self, t: float, anchor: bool) -> None:
        """The frame stamped ``t`` was applied; ``anchor``: it carried the first wheel's
        speed."""
        if anchor and t - self.last_anchor >= 0.5 * self.dt:
            self.last_anchor = t
            self.origin = t + self.offset
            self.index = ANCHOR

    def due(self, now: float, grace: float) -> list[float]:
        """The live daemon's clock reads ``now`` (the stamps' clock): the ticks whose time
        plus ``grace`` has passed, which no input frame has run yet."""
        out: list[float] = []
        while self.index != IDLE:
            at = self._at(self.index)
            if at + grace > now:
                break
            out.append(at)
            self._advance(at)
            self._timed_out = at
        return out

    def finish(self) -> list[float]:
        """The end of a log: the last anchor's tick, if it has not run (the free ticks
        after it do not: nothing says the inputs stopped)."""
        if self.index != ANCHOR:
            return []
        at = self.origin
        self._advance(at)
        return [at]

    # -- a block of frames at once (the bulk replay) ---------------------------------

    def block(self, t: FloatArray, anchor: BoolArray) -> tuple[FloatArray, IntArray]:
        """:meth:`before` and :meth:`after` for each of a block of input frames.

        Returns the ticks' times and, per tick, the position of the frame it runs
        before: exactly what the frame-by-frame calls give. A frame stamped before
        an earlier one (reordered on the bus, or logged from two interfaces) runs no
        tick: every tick before the latest stamp has run. Unless it is an anchor or
        a clock step, it changes nothing, and the runs are done as arrays on the
        stamps' running maximum. The first frame of each run (the block's, a fallen
        anchor, a clock step) goes through :meth:`before` and :meth:`after` itself.
        """
        n = len(t)
        ticks: list[FloatArray] = []
        bounds: list[IntArray] = []
        if n == 0:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        before_max = np.maximum.accumulate(np.concatenate(([self.t_max], t[:-1])))
        split = (t < before_max) & (anchor | (t < before_max - STEP_BACK_S))
        cuts = (np.flatnonzero(split[1:]) + 1).tolist()
        for a, b in zip([0, *cuts], [*cuts, n], strict=True):
            ta = float(t[a])
            due = self.before(ta)  # the run's first frame: the scalar rules
            if due:
                ticks.append(np.array(due))
                bounds.append(np.full(len(due), a, dtype=np.int64))
            self.after(ta, bool(anchor[a]))
            if b - a > 1:
                # a fallen frame inside the run is no anchor: the run's own running
                # maximum (from its first frame: a fallen anchor's ticks may lie below
                # earlier stamps) places every tick as the frame's stamp would
                upto = np.maximum.accumulate(t[a:b])
                run_t, run_b = self._run(upto[1:], anchor[a + 1 : b])
                ticks.append(run_t)
                bounds.append(run_b + (a + 1))
        if not ticks:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        return np.concatenate(ticks), np.concatenate(bounds)

    def _accepted(self, s: FloatArray, cand: IntArray) -> IntArray:
        """The candidate anchors (positions in ``s``) that :meth:`after` accepts."""
        if not len(cand):
            return cand
        half = 0.5 * self.dt
        gaps = np.diff(s[cand], prepend=self.last_anchor)
        if bool((gaps >= half).all()):
            return cand
        keep: list[int] = []
        last = self.last_anchor
        for i, ti in zip(cand.tolist(), s[cand].tolist(), strict=True):
            if ti - last >= half:
                keep.append(i)
                last = ti
        return np.array(keep, dtype=np.int64)

    def _run(self, s: FloatArray, anchor: BoolArray) -> tuple[FloatArray, IntArray]:
        """Frames stamped ``s`` (not falling, no clock step among them: a run after its
        first frame): their ticks and the position of the frame each runs before."""
        dt, idle = self.dt, self.idle_after
        acc = self._accepted(s, np.flatnonzero(anchor))
        # segments: the pending state, then one per accepted anchor; each runs its ticks
        # from its first index on while they are before the segment's end (the next
        # accepted anchor's stamp, else the run's last stamp: the stamps do not fall)
        origins = np.concatenate(([self.origin], s[acc] + self.offset))
        first = np.concatenate(([self.index], np.full(len(acc), ANCHOR, dtype=np.int64)))
        ends = np.concatenate((s[acc], s[-1:]))
        live = first != IDLE
        # how many ticks each segment runs: indexes first .. last with _at(index) < end
        count = np.zeros(len(origins), dtype=np.int64)
        with np.errstate(invalid="ignore"):
            # the anchor tick itself
            a_run = live & (first == ANCHOR) & (origins < ends)
            # free ticks j = j0 .. while origin + (j + 1.5) dt < end and j < idle
            j0 = np.where(first == ANCHOR, 0, first)
            est = np.floor((ends - origins) / dt - 1.5) + 1  # clipped before it is an int
            est = np.where(np.isfinite(est), est, 0.0)
            j1 = np.clip(est, 0, idle).astype(np.int64)  # first free index not run: a guess
            for _ in range(2):
                below = origins + ((j1 - 1) + 1.5) * dt < ends
                j1 = np.where((j1 > 0) & ~below, j1 - 1, j1)
                above = origins + (j1 + 1.5) * dt < ends
                j1 = np.where((j1 < idle) & above, j1 + 1, j1)
            free_ok = live & ((first != ANCHOR) | a_run)
            n_free = np.where(free_ok, np.maximum(j1 - j0, 0), 0)
            count = a_run.astype(np.int64) + n_free
        total = int(count.sum())
        if total:
            seg = np.repeat(np.arange(len(origins)), count)
            start = np.concatenate(([0], np.cumsum(count)[:-1]))
            k = np.arange(total) - start[seg]  # the tick's rank within its segment
            has_anchor = a_run[seg]
            j = j0[seg] + k - has_anchor.astype(np.int64)  # free index (-1: the anchor's)
            o = origins[seg]
            times = np.where(j < 0, o, o + (j + 1.5) * dt)
            pos = np.searchsorted(s, times, side="right").astype(np.int64)
        else:
            times, pos = np.zeros(0), np.zeros(0, dtype=np.int64)
        # the state after the run: the last segment's
        last = len(origins) - 1
        if len(acc):
            self.last_anchor = float(s[acc[-1]])
        self.origin = float(origins[last])
        if first[last] == ANCHOR and not a_run[last]:
            self.index = ANCHOR  # its anchor tick is still to come
        elif first[last] != IDLE:
            nxt = int(j0[last]) + int(n_free[last])  # the next free tick
            self.index = IDLE if nxt >= idle else nxt
        self.ticks += total
        if total:
            self.last_tick = float(times[-1])
        self.t_max = max(self.t_max, float(s[-1]))
        return times, pos
