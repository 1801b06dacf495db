"""Inputs onto the 100 Hz tick: held, or wheel speeds interpolated linearly, a fixed delay back.

The method runs on a 100 Hz tick (thesis ch. 6.2: h = 50 samples of 10 ms), but
a bus may send wheel speeds at 20 to 100 Hz. Held onto the tick, a 20 Hz speed
repeats each value five times: the tick-based steps (eq. 36 with timestamps, the
reference window, WECO) still mean the same seconds, but the event fit takes one
row per new speed sample, so at 20 Hz it sees a fifth of the rows and rejects
half the events for lack of evidence (docs/vehicles.md has the figures).
Interpolated, every tick gets a speed of its own and every parameter means what
it means at 100 Hz.

Interpolation needs the sample after the tick, so the core runs ``delay_s`` behind
the bus: at tick time t it sees every input as of t - delay_s, the held inputs
(pressures, gates) as the latest sample stamped up to then, the interpolated ones
(wheel speeds) on the straight line between that sample and the next one, once
the next one has arrived (else held). One rule, the same for both forms:

- an input's samples come in arrival order; a sample is *eligible* once it has
  arrived and its stamp is not after t - delay_s;
- the input's value is that of the latest-arrived eligible sample, its time that
  sample's stamp; for an interpolated input, if the sample that arrived right after
  it has arrived too (its stamp is then later than t - delay_s), the value on the
  line between the two at t - delay_s, and the time t - delay_s.

:class:`Resampler` does it sample by sample, :func:`resample_block` for a block of
ticks as arrays, bit for bit the same (tests/test_resample.py).

>>> r = Resampler(2, interpolated=[True, False], delay_s=0.02)
>>> for t, v in ((0.00, 10.0), (0.02, 12.0), (0.04, 14.0)):
...     r.push(0, t, v)
...     r.push(1, t, v)
>>> values, times = [0.0, 0.0], [0.0, 0.0]
>>> r.fill(0.03, values, times)  # the tick at 0.05, 0.02 s back
>>> values, times
([13.0, 12.0], [0.03, 0.02])
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(slots=True)
class _Input:
    """One input's latest eligible sample and the samples arrived after it
    (``ordered``: their stamps never fall, as on a bus that does not reorder)."""

    held_t: float = -math.inf
    held_v: float = math.nan
    pending_t: list[float] = field(default_factory=list)
    pending_v: list[float] = field(default_factory=list)
    ordered: bool = True


class Resampler:
    """The store as of ``t - delay_s`` from every input's samples (see the module doc)."""

    __slots__ = ("delay_s", "inputs", "interpolated")

    def __init__(self, n: int, interpolated: Sequence[bool], delay_s: float) -> None:
        self.delay_s = delay_s
        self.interpolated = list(interpolated)
        self.inputs = [_Input() for _ in range(n)]

    def push(self, i: int, t: float, v: float) -> None:
        """A sample of input ``i``, stamped ``t``, arrived."""
        s = self.inputs[i]
        pt = s.pending_t
        if pt and not t >= pt[-1]:
            s.ordered = False
        pt.append(t)
        s.pending_v.append(v)

    def fill(self, tau: float, values: list[float], times: list[float]) -> None:
        """Write every input as of ``tau`` (the tick's time minus the delay)."""
        for i, s in enumerate(self.inputs):
            pt = s.pending_t
            if not pt:
                values[i] = s.held_v
                times[i] = s.held_t
                continue
            if s.ordered:  # the eligible samples are a prefix: one C-level search
                # (a scan back from the newest took half the streaming tick's time)
                j = bisect.bisect_right(pt, tau) - 1
            else:  # the latest-arrived sample stamped by then
                j = len(pt) - 1
                while j >= 0 and not pt[j] <= tau:
                    j -= 1
            if j >= 0:
                s.held_t, s.held_v = pt[j], s.pending_v[j]
                del pt[: j + 1], s.pending_v[: j + 1]
                if not pt:
                    s.ordered = True
            v0, t0 = s.held_v, s.held_t
            if self.interpolated[i] and pt and t0 > -math.inf:
                t1, v1 = pt[0], s.pending_v[0]
                values[i] = v0 + (v1 - v0) * ((tau - t0) / (t1 - t0))
                times[i] = tau
            else:
                values[i] = v0
                times[i] = t0

    def state(self, i: int) -> tuple[float, float, list[float], list[float]]:
        """Input i's held sample and pending samples (for the bulk twin to carry on)."""
        s = self.inputs[i]
        return s.held_t, s.held_v, list(s.pending_t), list(s.pending_v)

    def set_state(
        self, i: int, held_t: float, held_v: float, pending_t: list[float], pending_v: list[float]
    ) -> None:
        s = self.inputs[i]
        s.held_t, s.held_v, s.pending_t, s.pending_v = held_t, held_v, pending_t, pending_v
        s.ordered = all(b >= a for a, b in itertools.pairwise(pending_t))


@dataclass
class BlockState:
    """What :func:`resample_block` carries from block to block for one input."""

    held_t: float = -math.inf
    held_v: float = math.nan
    pending_t: FloatArray = field(default_factory=lambda: np.zeros(0))
    pending_v: FloatArray = field(default_factory=lambda: np.zeros(0))


def place(
    arrived: IntArray, stamps: FloatArray, bounds: IntArray, tau: FloatArray
) -> tuple[IntArray, IntArray]:
    """For each of a block's samples, the first tick it has arrived by and the first
    tick whose ``tau`` is not before its stamp (:func:`resample_block`'s two searches;
    one message's signals share them, which saves a replay of the contract layout
    about a tenth of its fill time)."""
    return (
        np.searchsorted(bounds, arrived, side="right"),
        np.searchsorted(tau, stamps, side="left"),
    )


def resample_block(
    state: BlockState,
    arrived: IntArray,
    stamps: FloatArray,
    samples: FloatArray,
    bounds: IntArray,
    tau: FloatArray,
    interpolated: bool,
    placed: tuple[IntArray, IntArray] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """:meth:`Resampler.fill` at each ``tau[k]`` for one input, as arrays.

    ``arrived[j]`` is the position of sample j among the block's frames (increasing),
    ``bounds[k]`` how many of the block's frames arrived before tick k, ``tau`` the
    ticks' times minus the delay (increasing). Returns (values, times) per tick and
    leaves ``state`` as the block leaves the input. ``placed``, if given, is
    :func:`place` of (arrived, stamps): the signals of one message share it.
    """
    n_old = len(state.pending_t)
    all_t = np.concatenate(([state.held_t], state.pending_t, stamps))
    all_v = np.concatenate(([state.held_v], state.pending_v, samples))
    n_ticks = len(tau)
    # the first tick at which each sample is eligible: arrived, and stamped by then
    arrive_new, due_new = place(arrived, stamps, bounds, tau) if placed is None else placed
    arrive = np.concatenate((np.zeros(1 + n_old, dtype=np.int64), arrive_new))
    due = np.concatenate((np.searchsorted(tau, all_t[: 1 + n_old], side="left"), due_new))
    due[0] = 0  # the held sample is eligible already
    eligible = np.minimum(np.maximum(arrive, due), n_ticks)
    best = np.full(n_ticks + 1, -1, dtype=np.int64)
    np.maximum.at(best, eligible, np.arange(len(all_t)))
    j = np.maximum.accumulate(best)[:n_ticks]
    t0, v0 = all_t[j], all_v[j]
    values, times = v0, t0
    if interpolated and n_ticks:
        nxt = j + 1
        has = nxt < len(all_t)
        nxt = np.minimum(nxt, len(all_t) - 1)
        has &= (arrive[nxt] <= np.arange(n_ticks)) & (t0 > -np.inf)
        t1, v1 = all_t[nxt], all_v[nxt]
        with np.errstate(invalid="ignore", divide="ignore"):
            line = v0 + (v1 - v0) * ((tau - t0) / (t1 - t0))
        values = np.where(has, line, v0)
        times = np.where(has, tau, t0)
    last = int(j[-1]) if n_ticks else 0
    state.held_t, state.held_v = float(all_t[last]), float(all_v[last])
    state.pending_t, state.pending_v = all_t[last + 1 :].copy(), all_v[last + 1 :].copy()
    return values, times
