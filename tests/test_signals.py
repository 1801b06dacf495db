"""The signal store: an input never set is missing and infinitely old; fresh is inclusive."""

from __future__ import annotations

import math

from apest.core.signals import SignalStore


def test_an_input_never_set_is_missing_and_infinitely_old() -> None:
    s = SignalStore(["speed_FL", "pressure_FL"])
    assert all(math.isnan(v) for v in s.values)
    assert s.times == [-math.inf, -math.inf] and s.updates == 0
    assert not s.fresh(0, now=0.0, max_age=math.inf)


def test_fresh_up_to_and_including_max_age() -> None:
    s = SignalStore(["speed_FL"])
    s.set(0, 42.0, t=1.0)
    assert s.updates == 1
    assert s.fresh(0, now=1.125, max_age=0.125)  # exactly max_age old: still fresh
    assert not s.fresh(0, now=1.25, max_age=0.125)
    s.set(0, math.nan, t=1.25)
    assert not s.fresh(0, now=1.25, max_age=0.125)  # missing
