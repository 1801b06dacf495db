"""DelayLine: the value given n updates ago, None while filling, reset."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.core.delay import DelayLine


def test_hand_computed() -> None:
    d: DelayLine[int] = DelayLine(3)
    assert [d.update(x) for x in range(1, 8)] == [None, None, None, 1, 2, 3, 4]


def test_zero_delay_is_identity() -> None:
    d: DelayLine[str] = DelayLine(0)
    assert [d.update(x) for x in "abc"] == ["a", "b", "c"]


def test_reset_refills() -> None:
    d: DelayLine[int] = DelayLine(2)
    for x in range(5):
        d.update(x)
    d.reset()
    assert [d.update(x) for x in (10, 11, 12, 13)] == [None, None, 10, 11]


def test_negative_delay_rejected() -> None:
    with pytest.raises(ValueError, match="delay must be >= 0"):
        DelayLine(-1)


@settings(max_examples=50, deadline=None)
@given(n=st.integers(0, 20), xs=st.lists(st.integers(), max_size=80))
def test_is_a_shift_by_n(n: int, xs: list[int]) -> None:
    d: DelayLine[int] = DelayLine(n)
    out = [d.update(x) for x in xs]
    assert out == ([None] * n + xs)[: len(xs)]


def test_history_is_the_last_n_values_given() -> None:
    for n in range(5):
        d: DelayLine[int] = DelayLine(n)
        for k in range(1, 3 * n + 4):
            d.update(k)
            assert d.seen == k
            assert d.history() == (list(range(max(1, k - n + 1), k + 1)) if n else [])
        d.reset()
        assert d.seen == 0 and d.history() == []
        d.update(7)
        assert d.seen == 1 and d.history() == ([7] if n else [])


def test_load_resumes_exactly_where_the_updates_were() -> None:
    """Every delay, every count of values given, distinct values: a line loaded from
    another's history gives the same outputs and history from then on."""
    for n in range(5):
        for seen in range(3 * n + 4):
            a: DelayLine[int] = DelayLine(n)
            for x in range(100, 100 + seen):
                a.update(x)
            b: DelayLine[int] = DelayLine(n)
            b.load(a.history(), a.seen)
            assert b.seen == a.seen and b.history() == a.history(), (n, seen)
            more = range(500, 500 + 2 * n + 3)
            assert [b.update(x) for x in more] == [a.update(x) for x in more], (n, seen)
            assert b.history() == a.history()
