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


@pytest.mark.filterwarnings("error")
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


#: the top of a step's clamp, level + step * (1 - 1e-6), for step 0.05 above level 0
_BELOW = 0.05 * (1.0 - 1e-6)


def _both_paths(t: np.ndarray, p: np.ndarray, step: float | None = None) -> list[np.ndarray]:
    """``p`` reconstructed alone (the row path) and as both rows of a pair (the bulk path)."""
    pair = dq.dequantize_rows(t, np.vstack([p, p]), step)
    return [dq.dequantize(t, p, step), pair[0], pair[1]]


@pytest.mark.parametrize("steps_up", [2, 3])
def test_a_ramp_to_a_hold_and_back_is_its_crossings_topped_at_half_a_step(steps_up: int) -> None:
    """A 0.25 bar/s ramp in 0.05 bar steps (a level every 0.2 s) to a hold and down again:
    each crossing is half a sample before its step, the line through them is the ramp
    (0.25 t + 0.0125, and its mirror), extended back to the start and on to the end, and
    the hold's top is raised to L + step / 2 along the slopes of the crossings on either
    side of it (the peak's neighbours, one and two crossings away, decide them)."""
    t = np.arange(4 * steps_up + 4) * 0.1
    up = [0.05 * (k // 2) for k in range(2 * steps_up)]
    hold = 0.05 * steps_up
    p = np.array([*up, hold, hold, hold, hold, *up[::-1]])
    ramp = np.minimum(0.25 * t + 0.0125, 0.25 * (t[-1] - t) + 0.0125)
    want = np.minimum(ramp, hold + 0.025)
    for rec in _both_paths(t, p):
        assert rec == pytest.approx(want, abs=1e-12)


@pytest.mark.parametrize(
    ("levels", "want"),
    [
        # one sample at 0.05: the two crossings alone leave it flat at 0.05
        ([0, 0, 1, 1, 0, 0], [_BELOW, _BELOW, 0.075, 0.075, _BELOW, _BELOW]),
        # two spikes: the second one's rise follows a fall, whose slope is not its own
        ([0, 0, 1, 0, 0, 1, 0, 0], [_BELOW, _BELOW, 0.075, _BELOW, _BELOW, 0.075, _BELOW, _BELOW]),
        # a spike at the second sample, and a last step up that is no peak
        ([0, 1, 0, 0, 0, 1, 1], [_BELOW, 0.075, _BELOW, _BELOW, _BELOW, 0.05, 0.05]),
    ],
)
def test_a_peak_with_no_slope_beside_it_is_read_at_the_middle_of_its_step(
    levels: list[int], want: list[float]
) -> None:
    """A reading up one step and straight back down (no crossing of the same direction
    next to it gives a slope) is read at L + step / 2; the other samples at what their
    crossings, all at 0.05, say: 0.05, or just under it where the reading is 0."""
    t = np.arange(len(levels)) * 0.1
    p = 0.05 * np.array(levels, dtype=np.float64)
    for rec in _both_paths(t, p, 0.05):
        assert rec == pytest.approx(want, abs=1e-12)


@pytest.mark.filterwarnings("error")
def test_crossings_at_one_repeated_time_leave_their_slope_unknown() -> None:
    """Two steps up at one time (the time repeats three times) and two down at another:
    the slope between each pair is unknown (not infinite, not a division by zero), so
    nothing is extended before the first or after the last crossing, and the hold
    between them is read at L + step / 2 all along, also at its two edges, whose
    samples lie at a crossing (no NaN, no warning)."""
    t = np.array([0.0, 0.1, 0.2, 0.2, 0.2, 0.3, 0.4, 0.4, 0.4, 0.5, 0.6])
    p = 0.05 * np.array([0, 0, 0, 1, 2, 2, 2, 1, 0, 0, 0], dtype=np.float64)
    for rec in _both_paths(t, p, 0.05):
        assert np.isfinite(rec).all()
        assert rec[:3] == pytest.approx([_BELOW] * 3, abs=1e-12)
        assert rec[4:7] == pytest.approx([0.125] * 3, abs=1e-12)
        assert rec[8:] == pytest.approx([_BELOW] * 3, abs=1e-12)


def test_three_samples_are_enough_and_two_crossings_extend_back() -> None:
    """Three samples, 0.05 bar steps up at each: the crossings at 0.05 s and 0.15 s give
    0.5 bar/s, which carries back to the first sample and on to the last."""
    t = np.array([0.0, 0.1, 0.2])
    p = np.array([0.0, 0.05, 0.1])
    for rec in _both_paths(t, p, 0.05):
        assert rec == pytest.approx([0.025, 0.075, 0.125], abs=1e-12)
    assert np.array_equal(dq.dequantize(t[:2], p[:2], 0.05), p[:2])  # two: left as read


def test_a_step_at_the_frames_own_resolution_is_left_as_read() -> None:
    """A step of FINE_STEP (2.5 mbar) or less is the frame's resolution: the readings are
    returned as they are; just above it they are reconstructed."""
    t = np.arange(20) * 0.01
    p = np.floor(np.arange(20) * 0.0011 / dq.FINE_STEP) * dq.FINE_STEP
    assert np.array_equal(dq.dequantize(t, p, dq.FINE_STEP), p)
    assert np.array_equal(dq.dequantize(t, p), p)  # its estimate: 2.5 mbar
    assert not np.array_equal(dq.dequantize(t, p, 1.01 * dq.FINE_STEP), p)


def test_a_trace_that_never_changes_is_read_at_the_middle_of_its_step() -> None:
    """No crossing: the middle of the step, L + step / 2; at zero, zero (a released
    brake); below zero, the middle too but not above zero."""
    t = np.arange(10) * 0.01
    flat = np.ones(10)
    assert dq.dequantize(t, 0.3 * flat, 0.05) == pytest.approx(0.325 * flat, abs=1e-12)
    assert dq.dequantize(t, 4.0 * flat, 2.0) == pytest.approx(5.0 * flat, abs=1e-12)
    assert np.array_equal(dq.dequantize(t, 0.0 * flat, 0.05), 0.0 * flat)
    assert dq.dequantize(t, -0.05 * flat, 0.05) == pytest.approx(-0.025 * flat, abs=1e-12)
    rows = dq.dequantize_rows(t, np.vstack([0.3 * flat, 0.0 * flat]), 0.05)
    assert rows == pytest.approx(np.vstack([0.325 * flat, 0.0 * flat]), abs=1e-12)


def test_rows_of_other_steps_and_shapes_are_each_as_alone() -> None:
    """A single 0.05 bar step up beside a 0.1 bar ramp to a hold: the step has one
    crossing and no slope (flat at 0.05 from it, just under before it), whatever the
    row after it crosses; the ramp is the 0.05 bar one of the test above, doubled."""
    t = np.arange(12) * 0.1
    step_up = np.array([0.0] + [0.05] * 11)
    ramp = 0.1 * np.array([0, 0, 1, 1, 2, 2, 2, 2, 1, 1, 0, 0], dtype=np.float64)
    rows = dq.dequantize_rows(t, np.vstack([step_up, ramp]))
    assert rows[0] == pytest.approx([_BELOW] + [0.05] * 11, abs=1e-12)
    want = 2.0 * np.minimum(np.minimum(0.25 * t + 0.0125, 0.25 * (1.1 - t) + 0.0125), 0.125)
    assert rows[1] == pytest.approx(want, abs=1e-12)


def test_float32_readings_are_read_as_float64() -> None:
    """Readings decoded as float32 give the step and the reconstruction of the same
    values as float64 (a float32 step would be 0.0500000007, not 0.05)."""
    p32 = np.array([0.0, 0.05, 0.1, 0.1, 0.15, 0.15, 0.15, 0.1], dtype=np.float32)
    assert dq.estimate_step(p32) == 0.05
    t = np.arange(8) * 0.01
    for got, want in (
        (dq.dequantize(t, p32), dq.dequantize(t, p32.astype(np.float64))),
        (dq.dequantize_rows(t, p32[None, :]), dq.dequantize_rows(t, p32[None, :].astype(float))),
    ):
        assert got.dtype == np.float64 and np.array_equal(got, want)


@pytest.mark.parametrize(
    ("trace", "step"),
    [
        ([0.0, 0.05, 0.1, 0.13], 0.05),  # 0.03 once, 0.05 twice: the step is 0.05
        ([0.0, 1.0, 2.0, 2.0], 1.0),  # a 1 bar step rounds to 1 bar, not 1.0001
        ([0.0, 0.0005, 0.001, 0.001], 0.001),  # half a millibar is no change: the default
        ([0.0, 0.0006, 0.0012, 0.0012], 0.0006),  # just over it is
    ],
)
def test_the_step_is_the_smallest_change_seen_twice(trace: list[float], step: float) -> None:
    """The step estimate at its edges: a smaller change seen once does not count, changes
    above half a millibar count (rounded to 0.1 mbar), and none leaves 1 mbar."""
    assert dq.estimate_step(np.array(trace)) == step


def test_each_rows_step_is_its_own() -> None:
    """Three rows, each with changes, of three steps: each row's estimate is its own."""
    p = np.array([[0.0, 0.05, 0.1, 0.15], [0.0, 0.02, 0.04, 0.06], [0.0, 0.1, 0.2, 0.3]])
    assert dq.estimate_steps(p).tolist() == [0.05, 0.02, 0.1]


def test_the_bulk_path_serves_rows_that_all_cross_on_strictly_increasing_times(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The route (the values are the same either way: the bulk path exists for speed,
    the event fit's wheels at once): two or more rows that all cross, on strictly
    increasing times with every crossing strictly inside its sample interval, take the
    bulk path; one row, a repeated or a backward time, or a crossing that rounds onto a
    sample (times one float apart) take the row path (np.interp's search could differ)."""
    calls: list[int] = []
    row_path = dq._interpolated

    def counted(t: np.ndarray, level: np.ndarray, step: float) -> np.ndarray:
        calls.append(1)
        return row_path(t, level, step)

    monkeypatch.setattr(dq, "_interpolated", counted)

    def row_path_calls(t: np.ndarray, p: np.ndarray) -> int:
        calls.clear()
        dq.dequantize_rows(t, p, 0.05)
        return len(calls)

    t = np.arange(10) * 0.1
    ramp = 0.05 * np.array([0, 0, 1, 1, 2, 2, 3, 3, 4, 4], dtype=np.float64)
    three = np.vstack([ramp, ramp[::-1], 2.0 * ramp])  # all change at samples 2, 4, 6, 8
    assert row_path_calls(t, three) == 0
    assert row_path_calls(t, three[:2]) == 0
    assert row_path_calls(t, three[:1]) == 1
    for k, dt in ((4, 0.0), (3, 0.0), (3, -0.01)):  # a repeated time, at a change or not
        bent = t.copy()
        bent[k] = bent[k - 1] + dt
        assert row_path_calls(bent, three) == 3
    one = float(np.nextafter(1.0, 2.0))
    for before, at in ((1.0, one), (one, float(np.nextafter(one, 2.0)))):
        close = t.copy()
        close[1], close[2] = before, at  # the change at sample 2, one float after sample 1
        close[3:] += 1.0
        anchor = at - 0.5 * (at - before)
        assert anchor in (before, at)  # the crossing rounds onto one of the two samples
        assert row_path_calls(close, three) == 3
