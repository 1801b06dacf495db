"""The signal store: an input never set is missing and infinitely old."""

from __future__ import annotations

import math

from apest.core.signals import SignalStore


def test_an_input_never_set_is_missing_and_infinitely_old() -> None:
    s = SignalStore(["speed_FL", "pressure_FL"])
    assert s.names == ("speed_FL", "pressure_FL")
    assert s.index == {"speed_FL": 0, "pressure_FL": 1}
    assert all(math.isnan(v) for v in s.values)
    assert s.times == [-math.inf, -math.inf]
