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

import itertools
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

    Per row, the changes above 0.5 mbar rounded to 0.1 mbar (as np.round(d, 4)
    rounds them), sorted: the first one equal to the next is the smallest seen twice.

    >>> estimate_steps(np.array([[0.0, 0.05, 0.1, 0.1], [0.0, 0.02, 0.07, 0.07]]))
    array([0.05, 0.02])
    """
    d = p[:, 1:] - p[:, :-1]
    up = d > 0.0005
    per_row = np.add.reduce(up, axis=1).tolist()
    changes = (np.rint(d[up] * 10000.0) / 10000.0).tolist()  # np.round(d, 4), its operations
    out, begin = [], 0
    for k in per_row:
        vals = sorted(changes[begin : begin + k])
        begin += k
        twice = next((a for a, b in itertools.pairwise(vals) if a == b), None)
        out.append(twice if twice is not None else vals[0] if vals else 0.001)
    return np.array(out)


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
    count = np.add.reduce(change, axis=1).tolist()
    crossed = [i for i, k in enumerate(count) if k]
    # one row: np.interp's own loop is cheaper than setting up the flat segments
    flat = len(todo) > 1 and len(crossed) == len(todo)
    rec = _flat(t, level, st, change, count) if flat else None
    for i, r in enumerate(todo):
        if rec is not None:
            out[r] = rec[i]
        elif not count[i]:
            out[r] = _no_change(level[i], float(st[i, 0]))
        else:
            out[r] = _interpolated(t, level[i], float(st[i, 0]))
        if count[i] >= 2:
            _peaks(t, level[i], float(st[i, 0]), out[r])
    return out


def _peaks(t: FloatArray, level: FloatArray, step: float, rec: FloatArray) -> None:
    """Raise each peak of ``rec`` (in place) to where the readings put it.

    Where the reading rises to L and later falls from it, the truth went above L and
    came back below it, and stayed below L + step: the crossings alone leave the top
    flat at L, half a step too low on average (a held brake pressure, read a step's
    half low, reads the brake's force as that much later). The top is raised to
    L + step / 2, reached at the slopes of the crossings on either side (a trapezoid;
    a short peak stays a triangle under it).

    >>> t = np.arange(12) * 0.1
    >>> lv = np.array([0, 0, 0.5, 0.5, 1, 1, 1, 1, 0.5, 0.5, 0, 0]) * 0.1
    >>> rec = np.interp(t, [0.15, 0.35, 0.75, 0.95], [0.05, 0.1, 0.1, 0.05])
    >>> _peaks(t, lv, 0.05, rec); rec[4:8].round(4).tolist()
    [0.1125, 0.125, 0.125, 0.1125]
    """
    change = np.flatnonzero(level[1:] != level[:-1]) + 1
    if change.size < 2:
        return
    anchor_t = t[change] - 0.5 * (t[change] - t[change - 1])
    rising = level[change] > level[change - 1]
    for i in range(change.size - 1):
        if not (rising[i] and not rising[i + 1]):
            continue  # a peak: the reading rises to L at change i, falls from it at i + 1
        a, b = int(change[i]), int(change[i + 1])
        s_up = s_down = math.inf  # unknown: the half step alone limits the top
        if i >= 1 and rising[i - 1] and anchor_t[i] > anchor_t[i - 1]:
            s_up = step / float(anchor_t[i] - anchor_t[i - 1])
        if i + 2 < change.size and not rising[i + 2] and anchor_t[i + 2] > anchor_t[i + 1]:
            s_down = step / float(anchor_t[i + 2] - anchor_t[i + 1])
        base, ts = float(level[a]), t[a:b]
        # where a time repeats at the peak's edge, a sample lies at its crossing: an
        # unknown slope times 0 is NaN there, and np.fmin passes over it (that side,
        # unknown, does not limit the top)
        with np.errstate(invalid="ignore"):
            up, down = base + s_up * (ts - anchor_t[i]), base + s_down * (anchor_t[i + 1] - ts)
        top = np.fmin(base + 0.5 * step, np.fmin(up, down))
        rec[a:b] = np.clip(np.maximum(rec[a:b], top), base, base + step * (1.0 - 1e-6))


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

    The samples of all rows, row after row, fall into segments: a row's start
    (before its first anchor) and one from each anchor on. A segment's samples are
    slope (t - anchor_t) + anchor_p of one anchor and slope, np.interp's own
    operations and the row path's extensions': the start extends the first slope
    back (if rising), an anchor interpolates to the next, the last carries the
    last slope on; a row with one anchor is flat.
    """
    n, size = level.shape
    begins = np.empty((n, size), dtype=np.bool_)
    begins[:, 0] = True
    begins[:, 1:] = change
    b = np.flatnonzero(begins)  # each segment's first sample (flat)
    first_seg, total = [], 0  # each row's start segment
    for k in count:
        first_seg.append(total)
        total += k + 1
    per_row = np.array(count) + 1
    starts = np.array(first_seg)
    a = b.copy()
    a[starts] = b[starts + 1]  # a segment's anchor sample; a start takes its row's first
    c = a % size
    tc, tp = t[c], t[c - 1]
    anchor_t = tc - 0.5 * (tc - tp)
    if not (
        float((t[1:] - t[:-1]).min()) > 0.0
        and float(np.minimum(anchor_t - tp, tc - anchor_t).min()) > 0.0
        and math.isfinite(float(level.sum()))
    ):
        return None
    flat = level.ravel()
    lv = flat[a]
    # rising to L: crossed L; falling to L: crossed L + step (the level it left)
    anchor_p = np.where(lv > flat[a - 1], lv, lv + st[:, 0].repeat(per_row))
    slope = np.zeros(b.size)
    span = anchor_t[1:] - anchor_t[:-1]  # zero from a start to its anchor (that slope unused)
    np.divide(anchor_p[1:] - anchor_p[:-1], span, out=slope[:-1], where=span != 0.0)
    lasts = starts + per_row - 1
    several = per_row > 2
    first = slope[starts + 1]
    slope[lasts] = np.where(several, slope[lasts - 1], 0.0)
    slope[starts] = np.where(several & (first > 0.0), first, 0.0)
    lengths = np.empty(b.size, dtype=np.intp)
    np.subtract(b[1:], b[:-1], out=lengths[:-1])
    lengths[-1] = n * size - b[-1]
    rec: FloatArray = slope.repeat(lengths).reshape(n, size)
    rec *= t - anchor_t.repeat(lengths).reshape(n, size)
    rec += anchor_p.repeat(lengths).reshape(n, size)
    # each reading bounds the truth: level <= p < level + step (and p >= 0)
    rec.clip(level, level + st * (1.0 - 1e-6), out=rec)
    np.maximum(rec, 0.0, out=rec)
    return rec
