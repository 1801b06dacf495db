"""eq. 36 made causal: SymmetricDifference's value, its alignment with DelayLine, reset."""

from __future__ import annotations

import random
import warnings

import numpy as np
import pytest

from apest.core.delay import DelayLine
from apest.core.derivative import SymmetricDifference


def _run(d: SymmetricDifference, speeds: list[float], times: list[float]) -> list[float | None]:
    return [d.update(v, t) for v, t in zip(speeds, times, strict=True)]


def test_hand_computed_values() -> None:
    # h = 2, dt = 0.1: a[k - 2] = (v[k] - v[k - 4]) / (3.6 * 0.4)
    d = SymmetricDifference(h=2, dt=0.1)
    v = [0.0, 1.44, 2.88, 1.44, 7.2, 0.0, 5.76]
    out = _run(d, v, [0.1 * k for k in range(len(v))])
    assert out[:4] == [None, None, None, None]
    assert out[4] == pytest.approx((7.2 - 0.0) / 1.44)  # 5.0
    assert out[5] == pytest.approx((0.0 - 1.44) / 1.44)  # -1.0
    assert out[6] == pytest.approx((5.76 - 2.88) / 1.44)  # 2.0
    assert d.value == out[6]


def test_first_value_after_exactly_2h_plus_1_samples() -> None:
    h = 50
    d = SymmetricDifference(h=h, dt=0.01)
    out = [d.update(10.0, 0.01 * k) for k in range(2 * h + 1)]
    assert all(a is None for a in out[: 2 * h])
    assert out[2 * h] == 0.0
    assert d.value == 0.0


def test_alignment_quadratic_speed_gives_derivative_at_sample_k_minus_h() -> None:
    # v(t) = 3.6 t^2 km/h, i.e. t^2 m/s: the centred difference of a parabola is exact,
    # a = 2 t at the centre. The value produced at sample k must be 2 t[k - h].
    h, dt = 3, 0.05
    d = SymmetricDifference(h=h, dt=dt)
    t = [dt * k for k in range(20)]
    out = _run(d, [3.6 * x * x for x in t], t)
    for k in range(2 * h, 20):
        assert out[k] == pytest.approx(2 * t[k - h], abs=1e-9)
        assert out[k] != pytest.approx(2 * t[k], abs=1e-3)  # not the newest sample's


def test_delay_line_pairs_the_pressure_of_sample_k_minus_h() -> None:
    h, dt = 4, 0.01
    d = SymmetricDifference(h=h, dt=dt)
    delay: DelayLine[tuple[float, float]] = DelayLine(h)
    t = [dt * k for k in range(30)]
    pressure = [0.1 * k for k in range(30)]
    pairs = []
    for k in range(30):
        a = d.update(3.6 * t[k] ** 2, t[k])
        p = delay.update((t[k], pressure[k]))
        if a is not None:
            assert p is not None
            pairs.append((k, a, p))
    assert pairs and pairs[0][0] == 2 * h
    for k, a, (tp, pp) in pairs:
        assert tp == t[k - h]
        assert pp == pressure[k - h]
        assert a == pytest.approx(2 * tp, abs=1e-9)  # the same sample's acceleration


def test_use_timestamps_with_jitter_gives_true_slope_of_linear_speed() -> None:
    rng = random.Random(7)
    a_true = -1.7  # m/s^2
    t = [0.01 * k + rng.uniform(-0.004, 0.004) for k in range(400)]
    v = [50.0 + 3.6 * a_true * x for x in t]
    with_t = _run(SymmetricDifference(h=50, dt=0.01, use_timestamps=True), v, t)
    for a in with_t[100:]:
        assert a == pytest.approx(a_true, rel=1e-9)
    # the fixed divisor 2 h dt is wrong under jitter: the test data does exercise it
    fixed = _run(SymmetricDifference(h=50, dt=0.01), v, t)
    assert max(abs(a - a_true) for a in fixed[100:]) > 1e-3


def test_use_timestamps_equals_fixed_divisor_for_regular_sampling() -> None:
    rng = random.Random(3)
    t = [0.01 * k for k in range(300)]
    v = [60 + rng.uniform(-1, 1) for _ in t]
    a = _run(SymmetricDifference(h=10, dt=0.01, use_timestamps=True), v, t)
    b = _run(SymmetricDifference(h=10, dt=0.01), v, t)
    for x, y in zip(a, b, strict=True):
        assert (x is None and y is None) or x == pytest.approx(y, rel=1e-6, abs=1e-9)


def test_use_timestamps_zero_span_gives_zero_not_division_error() -> None:
    d = SymmetricDifference(h=1, dt=0.01, use_timestamps=True)
    out = [d.update(v, 5.0) for v in (10.0, 20.0, 30.0)]
    assert out == [None, None, 0.0]


def test_reset_forgets_history() -> None:
    d = SymmetricDifference(h=2, dt=0.1)
    for k in range(10):
        d.update(100.0 * k, 0.1 * k)
    assert d.value is not None
    d.reset()
    assert d.value is None
    out = [d.update(7.2, 0.1 * k) for k in range(5)]
    assert out == [None, None, None, None, 0.0]  # no span across the reset


def test_h_must_be_positive() -> None:
    with pytest.raises(ValueError, match="h must be >= 1"):
        SymmetricDifference(h=0)


def test_the_defaults_are_eq_36s() -> None:
    """h = 50 samples at dt = 0.01 s (100 Hz): a speed rising 3.6 km/h per second
    (1 m/s^2) gives 1.0 once 2h + 1 samples are in, and not before."""
    d = SymmetricDifference()
    assert d.h == 50 and not d.settled and d.value is None
    out = [d.update(0.036 * k, 0.01 * k) for k in range(101)]
    assert out[99] is None and out[100] == pytest.approx(1.0, abs=1e-12)
    assert d.settled


def test_a_stalled_input_gives_zero_without_a_warning() -> None:
    """The same timestamp for the whole window (the speed frames stopped): 0, in both
    paths, and numpy does not warn of the division by the zero span."""
    one = SymmetricDifference(h=2, dt=0.01, use_timestamps=True)
    bulk = SymmetricDifference(h=2, dt=0.01, use_timestamps=True)
    v, t = [10.0] * 5 + [11.0], [1.0] * 6  # a span of 0 with dv = 0 (0/0), then dv != 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        expected = [one.update(a, b) for a, b in zip(v, t, strict=True)]
        got = bulk.update_many(np.array(v), np.array(t)).tolist()
    assert expected == [None] * 4 + [0.0, 0.0]
    assert got[4:] == [0.0, 0.0]
