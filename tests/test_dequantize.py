"""Pressure below the truncation step (apest.core.dequantize): the batched rows.

dequantize_rows runs every braked wheel's trace through one set of array
operations; each row must come out exactly as the one-trace reconstruction built
on np.interp (the module's row path), whatever the traces do.
"""

from __future__ import annotations

import numpy as np
import pytest

from apest.core import dequantize as dq


def _traces(seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Floored traces of several kinds on one jittered time base."""
    rng = np.random.default_rng(seed)
    size = int(rng.integers(3, 400))
    t = 1_700_000_000.0 * (seed % 2) + np.cumsum(rng.uniform(0.005, 0.015, size))
    step = float(rng.choice([0.05, 0.02, 0.1]))
    rel = t - t[0]
    kinds = [
        np.clip(rng.uniform(0.5, 3.0) * (rel - rng.uniform(0.0, 1.0)), 0.0, None),  # ramp
        np.abs(np.sin(rng.uniform(0.5, 5.0) * rel)) * 1.5,  # up and down
        np.clip(1.2 - rel, -0.01, None),  # release, a little below zero
        rng.uniform(-0.1, 1.0, size),  # noise
    ]
    rows = [kinds[int(k)] for k in rng.integers(0, len(kinds), int(rng.integers(1, 5)))]
    return t, np.floor(np.array(rows) / step + 1e-9) * step, step


def _row_path(t: np.ndarray, p: np.ndarray, step: float | None) -> np.ndarray:
    if step is None:
        step = dq.estimate_step(p)
    if step <= dq.FINE_STEP or p.size < 3:
        return p.copy()
    level = np.round(p / step) * step
    if not np.any(np.diff(level)):
        return dq._no_change(level, step)
    rec = dq._interpolated(t, level, step)
    dq._peaks(t, level, step, rec)  # the row path too raises the peaks
    return rec


@pytest.mark.parametrize("seed", range(40))
def test_rows_are_the_one_trace_reconstruction_bit_for_bit(seed: int) -> None:
    t, p, step = _traces(seed)
    for given in (None, step):
        rows = dq.dequantize_rows(t, p, given)
        for j in range(p.shape[0]):
            assert np.array_equal(rows[j], _row_path(t, p[j], given))
            assert np.array_equal(dq.dequantize(t, p[j], given), rows[j])


def test_rows_with_no_change_or_a_fine_step_and_odd_times() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    ramp = np.floor(np.clip(t - 0.2, 0.0, None) / 0.05) * 0.05
    p = np.vstack([ramp, np.full(t.size, 0.3), np.zeros(t.size), 0.001 * np.arange(t.size)])
    rows = dq.dequantize_rows(t, p)
    for j in range(p.shape[0]):
        assert np.array_equal(rows[j], _row_path(t, p[j], None))
    assert np.array_equal(rows[3], p[3])  # a 1 mbar step is the frame's own resolution
    t_odd = t.copy()
    t_odd[50] = t_odd[49]  # a repeated time: the row path serves
    rows = dq.dequantize_rows(t_odd, p)
    assert np.array_equal(rows[0], _row_path(t_odd, p[0], None))


def test_estimate_steps_per_row() -> None:
    p = np.array([[0.0, 0.05, 0.1, 0.1, 0.15], [0.0, 0.02, 0.07, 0.07, 0.07], [0.3] * 5])
    assert dq.estimate_steps(p).tolist() == [0.05, 0.02, 0.001]
    assert [dq.estimate_step(row) for row in p] == [0.05, 0.02, 0.001]


def test_a_held_peak_is_read_at_the_middle_of_its_step() -> None:
    """A ramp to a hold inside a step, and back: the hold is read at L + step / 2, not at
    L as the crossings alone read it, and the ramps on either side are untouched."""
    t = np.arange(0.0, 3.0, 0.01)
    true = np.clip(np.minimum(2.0 * (t - 0.5), 0.83 - 2.0 * (t - 2.0)), 0.0, 0.83)
    floored = np.floor(true / 0.05 + 1e-9) * 0.05
    rec = dq.dequantize(t, floored)
    hold = (t > 1.0) & (t < 1.9)
    assert np.abs(rec[hold] - 0.825).max() < 1e-9  # 0.80 + 0.025: the truth is 0.83
    ramp = (t > 0.6) & (t < 0.85)
    assert np.abs(rec[ramp] - true[ramp]).max() < 0.011
