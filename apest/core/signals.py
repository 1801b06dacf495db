"""The signal store: the latest value of each input and when it arrived.

The CAN listener (or a log reader) writes decoded values with :meth:`SignalStore.set`;
the 100 Hz tick reads them. Its names are those of :mod:`apest.core.inputs`. A value
is *missing* when it is NaN (a J1939 "not available" or "error" code) and *stale* when
it is older than the configured age. Inputs not configured for a vehicle are simply
absent from the store.

>>> s = SignalStore(["speed_FL"])
>>> s.set(s.index["speed_FL"], 42.0, t=10.00)
>>> s.fresh(s.index["speed_FL"], now=10.05, max_age=0.1), s.fresh(0, now=10.2, max_age=0.1)
(True, False)
"""

from __future__ import annotations

import math
from collections.abc import Iterable


class SignalStore:
    """Latest value and arrival time per input; plain lists for a fast tick."""

    __slots__ = ("index", "names", "times", "updates", "values")

    def __init__(self, names: Iterable[str]) -> None:
        self.names: tuple[str, ...] = tuple(names)
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.names)}
        self.values: list[float] = [math.nan] * len(self.names)
        self.times: list[float] = [-math.inf] * len(self.names)
        self.updates = 0

    def set(self, i: int, value: float, t: float) -> None:
        self.values[i] = value
        self.times[i] = t
        self.updates += 1

    def fresh(self, i: int, now: float, max_age: float) -> bool:
        """Present, not missing, and not older than ``max_age`` seconds."""
        v = self.values[i]
        return v == v and now - self.times[i] <= max_age
