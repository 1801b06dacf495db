"""The signal store: the latest value of each input and when it arrived.

The CAN decoder (or a log reader) writes decoded values and their arrival times
straight into :attr:`SignalStore.values` and :attr:`SignalStore.times`, by the
:attr:`SignalStore.index` of the input's name (:mod:`apest.core.inputs`); the 100 Hz
tick reads them there (plain lists: a tick touches each a few times). A value is
*missing* when it is NaN (a J1939 "not available" or "error" code) and *stale* when
it is older than the configured age (the estimator decides both). Inputs not
configured for a vehicle are simply absent from the store.

>>> s = SignalStore(["speed_FL", "pressure_FL"])
>>> s.values[s.index["speed_FL"]], s.times[s.index["speed_FL"]] = 42.0, 10.0
>>> s.values, s.times
([42.0, nan], [10.0, -inf])
"""

from __future__ import annotations

import math
from collections.abc import Iterable


class SignalStore:
    """Latest value and arrival time per input; plain lists for a fast tick."""

    __slots__ = ("index", "names", "times", "values")

    def __init__(self, names: Iterable[str]) -> None:
        self.names: tuple[str, ...] = tuple(names)
        self.index: dict[str, int] = {n: i for i, n in enumerate(self.names)}
        self.values: list[float] = [math.nan] * len(self.names)
        self.times: list[float] = [-math.inf] * len(self.names)
