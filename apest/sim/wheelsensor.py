"""A wheel-speed signal as the brake ECU makes it from a toothed wheel (tone ring).

The thesis's wheel speeds were the ECU's, "subjected to some filtering" (ch. 2.1,
6.3). An ECU does not see a speed: an inductive or Hall sensor gives one edge per
tooth of a tone ring of ``N`` teeth (80-100 on trucks), and the ECU times the edges:

1. **Tooth positions.** Edge ``j`` passes the sensor when the wheel has rolled
   ``pitch (j + phi + e[j mod N])`` (nominal metres, ``pitch = 2 pi r / N``): ``e`` is
   each tooth's spacing error (pitches, mean 0 around the ring) plus the ring's
   **runout**, an eccentricity ``epsilon`` (rad) that shifts tooth ``j`` by
   ``epsilon N / (2 pi) sin(2 pi j / N + psi)`` and so ripples the speed by
   ``+-epsilon`` (relative) once per revolution.
2. **Edge timing per 10 ms cycle.** At the end of each cycle the ECU counts the
   edges since the last edge it used and divides their nominal distance by the time
   between those two edges (period measurement). A cycle with no edge keeps the last
   speed, or ``pitch / (time since the last edge)`` if that is lower (the wheel
   cannot be faster than an edge that has not come), and below ``min_speed`` the ECU
   reports 0. At crawling speed (under about an edge per cycle: 12 km/h with 90
   teeth and r = 0.5 m) the speed comes in steps.
3. **A low-pass filter**: ``order`` identical first-order sections of time constant
   ``tau``; at low frequency it delays the speed by ``order x tau`` (tens of ms).

A measurement is the mean speed between its two edges, so it belongs to about half
a cycle before the cycle's end; until two edges have come (the ECU's start) the speed
reads 0. The rolled distance is the trapezoidal integral of the wheel's speed at
the 10 ms ticks (the speed is linear between ticks).

>>> import numpy as np
>>> v = np.full(300, 10.0)                     # 36 km/h for 3 s
>>> ring = ToneWheel(teeth=90, errors=(0.0,) * 90, phase=0.5)
>>> edges = edge_times(v, 0.01, 2 * np.pi * 0.5 / 90, ring)
>>> len(edges), round(float(np.diff(edges).mean()), 6)   # 29.9 m: 857 edges, 3.49 ms apart
(857, 0.003491)
>>> out = cycle_speeds(edges, 300, 0.01, 2 * np.pi * 0.5 / 90, 0.0)
>>> round(float(out[10]), 9), round(float(out[-1]), 9)
(10.0, 10.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.sim.measurement import first_order_rows

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ToneWheel:
    """One wheel's tone ring: tooth count, each tooth's position error (pitches), phase."""

    teeth: int
    errors: tuple[float, ...]
    #: where the first edge is, as a fraction of a pitch (0-1)
    phase: float


def draw_tone_wheel(
    teeth: int, tooth_error: float, runout: float, rng: np.random.Generator
) -> ToneWheel:
    """A ring with Gaussian spacing errors (mean removed: the ring closes) and runout."""
    e = rng.normal(0.0, tooth_error, size=teeth) if tooth_error > 0.0 else np.zeros(teeth)
    e = e - e.mean()
    psi = float(rng.uniform(0.0, 2.0 * math.pi))
    j = np.arange(teeth)
    e = e + runout * teeth / (2.0 * math.pi) * np.sin(2.0 * math.pi * j / teeth + psi)
    return ToneWheel(teeth, tuple(float(x) for x in e), float(rng.uniform(0.0, 1.0)))


def edge_times(speed_mps: FloatArray, dt: float, pitch_m: float, ring: ToneWheel) -> FloatArray:
    """Time of every tooth edge (s from the first sample) for a wheel speed sampled every dt."""
    n = speed_mps.size
    dist = np.zeros(n)
    if n > 1:
        dist[1:] = np.cumsum(0.5 * (speed_mps[1:] + speed_mps[:-1]) * dt)
    total = float(dist[-1]) if n else 0.0
    count = math.floor(total / pitch_m) + 2
    j = np.arange(count)
    errors = np.asarray(ring.errors)
    target = pitch_m * (j + ring.phase + errors[j % ring.teeth])
    target = target[(target > 0.0) & (target <= total)]
    k = np.searchsorted(dist, target, side="left")  # dist[k-1] < target <= dist[k]
    lo, hi = dist[k - 1], dist[k]
    times: FloatArray = (k - 1 + (target - lo) / (hi - lo)) * dt
    return times


def cycle_speeds(
    edges_s: FloatArray, n: int, dt: float, pitch_m: float, min_speed_mps: float
) -> FloatArray:
    """The ECU's speed (m/s) at the end of each of ``n`` cycles (sample ``k`` at ``k dt``)."""
    t = np.arange(n) * dt
    last = np.searchsorted(edges_s, t, side="right") - 1  # index of the last edge so far
    prev = np.concatenate([[-1], last[:-1]])
    count = last - prev
    measured = (count > 0) & (prev >= 0)
    speed = np.zeros(n)
    span = edges_s[last[measured]] - edges_s[prev[measured]]
    speed[measured] = count[measured] * pitch_m / span
    # a cycle without an edge keeps the last measurement, bounded by the edge not yet seen
    src = np.where(measured, np.arange(n), -1)
    src = np.maximum.accumulate(src)
    held = np.where(src >= 0, speed[np.maximum(src, 0)], 0.0)
    idle = ~measured & (last >= 0)
    since = t[idle] - edges_s[last[idle]]
    bound = np.divide(pitch_m, since, out=np.full(since.shape, np.inf), where=since > 0.0)
    speed[idle] = np.minimum(held[idle], bound)
    speed[speed < min_speed_mps] = 0.0
    return speed


def sense(
    speed_mps: FloatArray,
    dt: float,
    radius_m: float,
    rings: Sequence[ToneWheel],
    filter_s: float,
    filter_order: int,
    min_speed_mps: float,
) -> FloatArray:
    """Each wheel's speed as the ECU reports it (m/s, before the frame's resolution)."""
    rows = []
    for i, ring in enumerate(rings):
        pitch = 2.0 * math.pi * radius_m / ring.teeth
        edges = edge_times(speed_mps[i], dt, pitch, ring)
        rows.append(cycle_speeds(edges, speed_mps.shape[-1], dt, pitch, min_speed_mps))
    out = np.stack(rows)
    for _ in range(filter_order if filter_s > 0.0 else 0):
        out = first_order_rows(out, [filter_s] * len(rings), dt)
    return out
