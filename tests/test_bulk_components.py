"""The bulk methods of the streaming pieces give bit for bit what one update at a time gives.

The fast replay runs blocks of samples through ``update_many`` / ``scan`` / ``load``;
these properties are what makes its report equal the streaming replay's.
"""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.core.delay import DelayLine
from apest.core.derivative import SymmetricDifference
from apest.core.reference import RollingStats, window_stats
from apest.core.weco import WecoRules

speeds = st.lists(st.floats(0.0, 120.0, allow_nan=False), min_size=0, max_size=60)


def _same(a: float | None, b: float) -> bool:
    return (a is None and math.isnan(b)) or (a is not None and a == b)


#: runs of timestamp steps: regular, jittered, and none at all (the speed frames
#: stopped) for up to 14 samples, which gives spans of zero over the 2h window
steps = st.lists(st.tuples(st.sampled_from([0.0, 0.01, 0.013]), st.integers(1, 14)), min_size=1)


@settings(max_examples=120, deadline=None)
@given(
    h=st.integers(1, 6),
    use_t=st.booleans(),
    blocks=st.lists(speeds, min_size=1, max_size=4),
    runs=steps,
)
def test_derivative_update_many_equals_updates(
    h: int, use_t: bool, blocks: list[list[float]], runs: list[tuple[float, int]]
) -> None:
    one = SymmetricDifference(h, 0.01, use_timestamps=use_t)
    bulk = SymmetricDifference(h, 0.01, use_timestamps=use_t)
    deltas = [d for d, n in runs for _ in range(n)]
    k, t = 0, 0.0
    for block in blocks:
        ts = []
        for i in range(len(block)):
            t += deltas[(k + i) % len(deltas)]
            ts.append(t)
        k += len(block)
        expected = [one.update(v, t) for v, t in zip(block, ts, strict=True)]
        got = bulk.update_many(np.array(block, dtype=float), np.array(ts, dtype=float))
        assert all(_same(e, g) for e, g in zip(expected, got.tolist(), strict=True))
        assert bulk.value == one.value and bulk.settled == one.settled
    tail = [70.0 + i for i in range(2 * h + 2)]
    for i, v in enumerate(tail):
        assert one.update(v, 100.0 + i) == bulk.update(v, 100.0 + i)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 5), xs=st.lists(st.integers(0, 99), max_size=30), cut=st.integers(0, 30))
def test_delay_load_resumes_from_history(n: int, xs: list[int], cut: int) -> None:
    a: DelayLine[int] = DelayLine(n)
    for x in xs[:cut]:
        a.update(x)
    b: DelayLine[int] = DelayLine(n)
    b.load(a.history(), a.seen)
    assert [a.update(x) for x in xs[cut:]] == [b.update(x) for x in xs[cut:]]


@settings(max_examples=60, deadline=None)
@given(
    window=st.integers(2, 12),
    xs=st.lists(st.floats(-5.0, 5.0, allow_nan=False), max_size=40),
    extra=st.lists(st.floats(-5.0, 5.0, allow_nan=False), max_size=20),
)
def test_reference_load_equals_updates(window: int, xs: list[float], extra: list[float]) -> None:
    a = RollingStats(window)
    for x in xs:
        a.update(x)
    b = RollingStats(window)
    b.load(xs)
    assert a.values() == b.values() == xs[-window:] and a.stats() == b.stats()
    for x in extra:
        a.update(x)
        b.update(x)
    tail = (xs + extra)[-window:]
    assert a.values() == b.values() == tail and a.stats() == b.stats()
    # against an independent oracle (statistics: exact rational arithmetic), to rounding
    mean, std = a.stats()
    assert mean == pytest.approx(statistics.fmean(tail) if tail else 0.0, abs=1e-12)
    assert std == pytest.approx(statistics.pstdev(tail) if tail else 0.0, abs=1e-12)
    assert window_stats(tail) == (mean, std)


zs = st.lists(st.floats(-4.0, 4.0, allow_nan=False), max_size=40)


@settings(max_examples=150, deadline=None)
@given(
    rules=st.sets(st.integers(1, 4), min_size=1),
    side=st.sampled_from(["both", "lower"]),
    before=zs,
    block=zs,
    after=zs,
)
def test_weco_scan_equals_updates(
    rules: set[int], side: str, before: list[float], block: list[float], after: list[float]
) -> None:
    one, bulk = WecoRules(rules, side), WecoRules(rules, side)
    for z in before:
        one.update(z)
        bulk.update(z)
    expected = None
    for i, z in enumerate(block):
        rule = one.update(z)
        if rule is not None:
            expected = (i, rule)
            break
    assert bulk.scan(np.array(block, dtype=float)) == expected
    assert [one.update(z) for z in after] == [bulk.update(z) for z in after]
