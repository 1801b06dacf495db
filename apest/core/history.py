"""The event fit's raw history: the last samples of every wheel, in a ring of arrays.

The joint slip hinge fit (:mod:`apest.core.onset_fit`) needs the raw speeds and
pressures of all wheels, with torque and slope, from ``pre_s`` before an event
until it ends. The estimator keeps the last ``size`` rows (one per new speed
sample) here; a gap in the inputs clears it, since a window across a gap would
not be contiguous. Rows go in one at a time (:meth:`RawHistory.append`, the
100 Hz tick) or a block at once (:meth:`RawHistory.extend`, the bulk replay),
and both leave the same arrays.

>>> h = RawHistory(size=3, wheels=1)
>>> for k in range(5):
...     h.append(float(k), [50.0 + k], [0.1 * k], 0.0, 0.0)
>>> t, v, p, _, _ = h.between(2.5, 9.0)
>>> t.tolist(), v.tolist(), len(h), h.last_t
([3.0, 4.0], [[53.0, 54.0]], 3, 4.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
#: (t, speeds (wheels x T), pressures (wheels x T), torque, slope)
Window = tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]


class RawHistory:
    """The last ``size`` rows of (time, speeds, pressures, torque, slope)."""

    __slots__ = ("_head", "_n", "_p", "_sl", "_t", "_tq", "_v", "size")

    def __init__(self, size: int, wheels: int) -> None:
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        self.size = size
        self._t = np.zeros(size)
        self._v = np.zeros((size, wheels))
        self._p = np.zeros((size, wheels))
        self._tq = np.zeros(size)
        self._sl = np.zeros(size)
        self._head = 0  # the slot the next row goes to
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def last_t(self) -> float:
        """Time of the newest row (-inf when empty)."""
        return float(self._t[self._head - 1]) if self._n else -math.inf

    def clear(self) -> None:
        self._head = self._n = 0

    def append(
        self, t: float, speeds: Sequence[float], pressures: Sequence[float], torque: float,
        slope: float,
    ) -> None:  # fmt: skip
        h = self._head
        self._t[h] = t
        self._v[h] = speeds
        self._p[h] = pressures
        self._tq[h] = torque
        self._sl[h] = slope
        self._head = (h + 1) % self.size
        self._n = min(self._n + 1, self.size)

    def extend(self, rows: Window) -> None:
        """Append rows given as arrays (speeds and pressures here T x wheels)."""
        t, v, p, tq, sl = (x[-self.size :] for x in rows)
        m = len(t)
        if not m:
            return
        slots = (self._head + np.arange(m)) % self.size
        self._t[slots], self._v[slots], self._p[slots] = t, v, p
        self._tq[slots], self._sl[slots] = tq, sl
        self._head = int(slots[-1] + 1) % self.size
        self._n = min(self._n + m, self.size)

    def rows(self) -> Window:
        """All rows, oldest first (speeds and pressures T x wheels; views while the ring
        has not wrapped)."""
        h, n = self._head, self._n
        cols = (self._t, self._v, self._p, self._tq, self._sl)
        if n < self.size:  # not wrapped yet: the rows are slots 0 .. n - 1
            return tuple(c[h - n : h] for c in cols)  # type: ignore[return-value]
        return tuple(np.concatenate([c[h:], c[:h]]) for c in cols)  # type: ignore[return-value]

    def between(self, t_from: float, t_to: float, after: Window | None = None) -> Window:
        """The rows with ``t_from <= t <= t_to``, speeds and pressures wheels x T, as the fit
        takes them; ``after``: rows not appended yet that come next (the bulk replay).

        Row times increase (a row is kept only if later than the last), so the rows
        are found by bisection.
        """
        rows = self.rows()
        if after is not None and len(after[0]):
            rows = tuple(  # type: ignore[assignment]
                np.concatenate([a, b])[-self.size :] for a, b in zip(rows, after, strict=True)
            )
        t, v, p, tq, sl = rows
        lo = int(np.searchsorted(t, t_from, side="left"))
        hi = int(np.searchsorted(t, t_to, side="right"))
        # copies: the ring's slots are reused while a fit may still hold its window
        return (
            t[lo:hi].copy(), v[lo:hi].T.copy(order="K"), p[lo:hi].T.copy(order="K"),
            tq[lo:hi].copy(), sl[lo:hi].copy(),
        )  # fmt: skip
