"""The pre-braking reference: mean and standard deviation over a rolling window.

Thesis ch. 7.3.3 (method two): while the truck rolls without braking, the mean
of the acceleration is the reference that braking deviates from; ch. 5.1 gives
the mean (eq. 31) and standard deviation (eq. 32) the WECO zones are built on.

An update only stores the value (O(1)); the statistics are computed from the
window when asked for, once per braking event (two passes, exactly rounded sums).
So no rounding accumulates over a months-long run, and the result depends only on
the window's values, however they got there: the bulk path
(:meth:`load`) gives bit for bit what value-by-value updates give. The caller
freezes the reference simply by not updating it while braking.

>>> r = RollingStats(window=3)
>>> for x in (1.0, 2.0, 3.0, 4.0):
...     r.update(x)
>>> r.count, r.mean, round(r.std, 6), r.values()
(3, 3.0, 0.816497, [2.0, 3.0, 4.0])
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def window_stats(values: Sequence[float]) -> tuple[float, float]:
    """Mean and population standard deviation: two passes, exactly rounded sums.

    Exactly rounded (:func:`math.fsum`), so the result depends on the values only,
    not on their order or on how the sums are vectorised.
    """
    n = len(values)
    if n == 0:
        return 0.0, 0.0
    mean = math.fsum(values) / n
    if n < 2:
        return mean, 0.0
    d = np.asarray(values, dtype=np.float64) - mean
    return mean, math.sqrt(math.fsum((d * d).tolist()) / n)


class RollingStats:
    """Mean and population standard deviation of the last ``window`` values."""

    __slots__ = ("_buf", "_i", "count", "window")

    def __init__(self, window: int) -> None:
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        self.window = window
        self._buf = [0.0] * window
        self.reset()

    def reset(self) -> None:
        self._i = 0
        #: values currently in the window (<= window)
        self.count = 0

    def update(self, x: float) -> None:
        self._buf[self._i] = x
        self._i = (self._i + 1) % self.window
        if self.count < self.window:
            self.count += 1

    def values(self) -> list[float]:
        """The window's values, oldest first."""
        if self.count < self.window:
            return self._buf[: self.count]
        i = self._i
        return self._buf[i:] + self._buf[:i]

    def load(self, values: Sequence[float]) -> None:
        """Set the window to the last ``window`` of ``values`` (oldest first)."""
        tail = list(values[-self.window :])
        self.count = len(tail)
        self._buf[: self.count] = tail
        self._i = self.count % self.window

    def stats(self) -> tuple[float, float]:
        """(mean, std) of the window; (0, 0) when empty."""
        return window_stats(self.values())

    @property
    def mean(self) -> float:
        return self.stats()[0]

    @property
    def std(self) -> float:
        return self.stats()[1]
