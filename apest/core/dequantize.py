"""Pressure below the ECU's truncation step, from the times the steps change.

The ECU floors the chamber pressure to a step about as large as the spread the
thesis wanted to measure (ch. 6.5, Figure 13; ch. 9). But a floored *ramp* still
says exactly when it crossed each level: the sample where the reading rises to L
is the first one at or above L, so the true pressure crossed L in the preceding
sample interval. Interpolating between those crossings and clamping the result to
what each reading allows (L <= p < L + step) recovers the ramp far below the
step. The step itself is estimated from the readings (the frames do not say it).

:func:`dequantize_rows` does it for several traces on one time base at once (the
event fit's braked wheels); :func:`dequantize` is its one-trace form.

>>> import numpy as np
>>> t = np.arange(0.0, 0.5, 0.01)
>>> true = np.clip(2.0 * (t - 0.1), 0.0, None)              # 2 bar/s ramp from t = 0.1
>>> floored = np.floor(true / 0.05 + 1e-9) * 0.05
>>> rec = dequantize(t, floored)
>>> bool(np.max(np.abs(rec - true)[t > 0.15]) < 0.011)   # 5x better than the 0.05 step
True
>>> both = dequantize_rows(t, np.vstack([floored, 0.5 * floored]))
>>> bool(np.array_equal(both[0], rec))                   # row by row the same
True
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: a step at or below this is the frame's own resolution: nothing to reconstruct
FINE_STEP = 0.0025


def estimate_step(p: FloatArray) -> float:
    """The truncation step: the smallest positive change seen at least twice."""
    return float(estimate_steps(np.asarray(p, dtype=np.float64)[None, :])[0])


def estimate_steps(p: FloatArray) -> FloatArray:
    """:func:`estimate_step` of each row of ``p`` (rows x samples).

    The changes above 0.5 mbar, rounded to 0.1 mbar, are sorted per row (the
    others sort last as infinity); the first value equal to its successor is the
    smallest one seen twice.

    >>> estimate_steps(np.array([[0.0, 0.05, 0.1, 0.1], [0.0, 0.02, 0.07, 0.07]]))
    array([0.05, 0.02])
    """
    n, size = p.shape
    if size < 2:
        return np.full(n, 0.001)
    d = p[:, 1:] - p[:, :-1]
    rounded = np.rint(d * 10000.0) / 10000.0  # np.round(d, 4), the same operations
    s = np.where(d > 0.0005, rounded, np.inf)
    s.sort(axis=1)
    smallest = s[:, 0]
    if size >= 3:
        twice = s[:, 1:] == s[:, :-1]  # infinities pair up too, but only after the finite
        at = twice.argmax(axis=1)
        rows = np.arange(n)
        first = s[rows, at]
        smallest = np.where(twice[rows, at] & (first < np.inf), first, smallest)
    out: FloatArray = np.where(smallest < np.inf, smallest, 0.001)
    return out


def dequantize(t: FloatArray, p: FloatArray, step: float | None = None) -> FloatArray:
    """Reconstruct a floor-truncated pressure trace ``p`` sampled at times ``t``."""
    out: FloatArray = dequantize_rows(t, np.asarray(p, dtype=np.float64)[None, :], step)[0]
    return out


def dequantize_rows(t: FloatArray, p: FloatArray, step: float | None = None) -> FloatArray:
    """:func:`dequantize` of each row of ``p`` (rows x samples, all sampled at ``t``).

    Each row's step is estimated from that row unless ``step`` is given.
    """
    p = np.asarray(p, dtype=np.float64)
    n, size = p.shape
    steps = estimate_steps(p) if step is None else np.full(n, float(step))
    out = p.copy()
    if size < 3:
        return out
    todo = [i for i, s in enumerate(steps.tolist()) if s > FINE_STEP]
    if not todo:
        return out
    rows = p if len(todo) == n else p[todo]
    st = steps[todo, None] if len(todo) < n else steps[:, None]
    level = np.rint(rows / st) * st  # np.round(p / step) * step
    change = level[:, 1:] != level[:, :-1]  # a change at sample c is change[:, c - 1]
    count = np.count_nonzero(change, axis=1).tolist()
    crossed = [i for i, k in enumerate(count) if k]
    rec = _flat(t, level, st, change, count) if len(crossed) == len(todo) else None
    for i, r in enumerate(todo):
        if rec is not None:
            out[r] = rec[i]
        elif not count[i]:
            out[r] = _no_change(level[i], float(st[i, 0]))
        else:
            out[r] = _interpolated(t, level[i], float(st[i, 0]))
    return out


def _no_change(level: FloatArray, step: float) -> FloatArray:
    """A trace that never changes level: the middle of its step (0 if at zero)."""
    out: FloatArray = np.minimum(level + 0.5 * step, np.where(level > 0, level + 0.5 * step, 0.0))
    return out


def _interpolated(t: FloatArray, level: FloatArray, step: float) -> FloatArray:
    """One trace's reconstruction from its levels (at least one change)."""
    change = np.flatnonzero(np.diff(level) != 0.0) + 1
    half = 0.5 * (t[change] - t[change - 1])
    rising = level[change] > level[change - 1]
    # rising to L: crossed L; falling to L: crossed L + step (the level it left)
    anchor_p = np.where(rising, level[change], level[change] + step)
    anchor_t = t[change] - half
    rec = np.interp(t, anchor_t, anchor_p)
    # before the first crossing: extend the first slope back (a ramp from zero)
    first = anchor_t[0]
    if anchor_t.size >= 2 and anchor_t[1] > first:
        slope = (anchor_p[1] - anchor_p[0]) / (anchor_t[1] - anchor_t[0])
    else:
        slope = 0.0
    before = t < first
    if slope > 0:
        rec[before] = anchor_p[0] - slope * (first - t[before])
    # after the last crossing: carry the last slope on (the clamp below stops it)
    last = anchor_t[-1]
    if anchor_t.size >= 2 and last > anchor_t[-2]:
        tail = (anchor_p[-1] - anchor_p[-2]) / (last - anchor_t[-2])
        after = t > last
        rec[after] = anchor_p[-1] + tail * (t[after] - last)
    # each reading bounds the truth: level <= p < level + step (and p >= 0)
    out: FloatArray = np.maximum(np.clip(rec, level, level + step * (1.0 - 1e-6)), 0.0)
    return out


def _flat(
    t: FloatArray,
    level: FloatArray,
    st: FloatArray,
    change: npt.NDArray[np.bool_],
    count: list[int],
) -> FloatArray | None:
    """:func:`_interpolated` of every row at once (each with a change), or None if the
    times are not strictly increasing or an anchor does not lie strictly inside its
    sample interval (then np.interp's search could differ; the row path serves).

    Every row's anchors in one flat array, row after row. A sample's segment is
    the number of changes at or before it: before the first anchor it extends the
    first slope back (if rising), between two it interpolates, after the last it
    carries the last slope on; each as anchor_p + slope (t - anchor_t), the same
    operations as np.interp and the row path's extensions.
    """
    n, size = level.shape
    r, c = np.nonzero(change)
    c += 1
    tc, tp = t[c], t[c - 1]
    anchor_t = tc - 0.5 * (tc - tp)
    if not (
        bool((t[1:] > t[:-1]).all())
        and bool((anchor_t > tp).all())
        and bool((anchor_t < tc).all())
        and math.isfinite(float(level.sum()))
    ):
        return None
    lv = level[r, c]
    anchor_p = np.where(lv > level[r, c - 1], lv, lv + st[r, 0])
    if c.size < 2:
        slope = np.zeros(1)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):  # pairs across rows: unused
            slope = (anchor_p[1:] - anchor_p[:-1]) / (anchor_t[1:] - anchor_t[:-1])
    k = np.array(count)
    off = np.cumsum(k) - k  # each row's first anchor
    seg = np.zeros((n, size), dtype=np.intp)
    np.cumsum(change, axis=1, out=seg[:, 1:])  # changes at or before each sample
    ja = np.maximum(seg - 1, 0)
    ja += off[:, None]
    js = np.minimum(ja, (off + k - 2)[:, None])  # the segment's slope: the last pair's after
    s = slope.take(js, mode="wrap")
    # before the first anchor only a rising slope extends back; one anchor: flat
    flat_rows = k < 2
    s[(seg == 0) & ~(s > 0.0) | flat_rows[:, None]] = 0.0
    rec: FloatArray = s * (t - anchor_t.take(ja))
    rec += anchor_p.take(ja)
    np.clip(rec, level, level + st * (1.0 - 1e-6), out=rec)
    np.maximum(rec, 0.0, out=rec)
    return rec
