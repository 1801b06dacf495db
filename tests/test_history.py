"""RawHistory, the ring of raw rows the event fit reads: it holds the last ``size`` rows
whichever way they came (row by row, in blocks, cleared), and ``between`` gives the rows
in a closed time interval, ``after`` rows included, as the fit takes them."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.core.history import RawHistory

WHEELS = 2


def _row(k: int) -> tuple[float, list[float], list[float], float, float]:
    return float(k), [10.0 + k, 20.0 + k], [0.1 * k, 0.2 * k], -k * 1.0, 0.5 * k


def _block(ks: list[int]) -> tuple[np.ndarray, ...]:
    rows = [_row(k) for k in ks]
    return (
        np.array([r[0] for r in rows], dtype=float),
        np.array([r[1] for r in rows], dtype=float).reshape(len(ks), WHEELS),
        np.array([r[2] for r in rows], dtype=float).reshape(len(ks), WHEELS),
        np.array([r[3] for r in rows], dtype=float),
        np.array([r[4] for r in rows], dtype=float),
    )


def _same(got: tuple[np.ndarray, ...], ks: list[int], *, fit: bool = False) -> None:
    want = _block(ks)
    if fit:  # between: speeds and pressures wheels x T
        want = (want[0], want[1].T, want[2].T, want[3], want[4])
    for g, w in zip(got, want, strict=True):
        assert g.shape == w.shape and np.array_equal(g, w), (ks, g, w)


@settings(max_examples=200, deadline=None)
@given(
    size=st.integers(1, 7),
    ops=st.lists(st.one_of(st.integers(0, 9), st.just(-1)), max_size=12),
    t_from=st.integers(-1, 60),
    span=st.integers(0, 10),
    after=st.integers(0, 4),
)
def test_holds_the_last_rows_and_finds_them_by_time(
    size: int, ops: list[int], t_from: int, span: int, after: int
) -> None:
    """``ops``: 0 appends one row, n > 0 extends by a block of n, -1 clears."""
    h = RawHistory(size, WHEELS)
    model: list[int] = []
    k = 0
    for op in ops:
        if op == -1:
            h.clear()
            model = []
        elif op == 0:
            h.append(*_row(k))
            model.append(k)
            k += 1
        else:
            ks = list(range(k, k + op))
            h.extend(_block(ks))
            model += ks
            k += op
        model = model[-size:]
        assert len(h) == len(model)
        assert h.last_t == (float(model[-1]) if model else -np.inf)
        _same(h.rows(), model)
    nxt = list(range(k, k + after))
    inside = [x for x in (model + nxt)[-size:] if t_from <= x <= t_from + span]
    _same(h.between(t_from, t_from + span, _block(nxt) if nxt else None), inside, fit=True)
    _same(
        h.between(t_from, t_from + span),
        [x for x in model if t_from <= x <= t_from + span],
        fit=True,
    )


def test_a_ring_of_one_row() -> None:
    h = RawHistory(1, WHEELS)
    h.append(*_row(3))
    h.append(*_row(4))
    _same(h.rows(), [4])


def test_size_must_be_positive() -> None:
    with pytest.raises(ValueError, match="size must be >= 1, got 0"):
        RawHistory(0, WHEELS)
