"""The lower CUSUM: hand-computed statistics, alarm and change index, Siegmund calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from apest.core.cusum import LowerCusum, arl, threshold_for_arl, variance_factor


def _feed(c: LowerCusum, zs: list[float]) -> tuple[list[bool], list[float]]:
    alarms, stats = [], []
    for z in zs:
        alarms.append(c.update(z))
        stats.append(c.statistic)
    return alarms, stats


def _run_lengths(c: LowerCusum, zs: list[float]) -> list[int]:
    """Samples to each alarm, restarting after each one (the in-control run lengths)."""
    out, start = [], 0
    for i, z in enumerate(zs):
        if c.update(z):
            out.append(i - start + 1)
            start = i + 1
            c.reset()
    return out


def test_hand_computed_sequence() -> None:
    # k = 0.5, h = 2: S_n = max(0, S_{n-1} - z_n - 0.5)
    c = LowerCusum(k=0.5, h=2.0)
    zs = [0.2, -1.0, -1.5, 0.5, -0.25, -1.75, -0.7, 3.0]
    alarms, stats = _feed(c, zs)
    assert stats == pytest.approx([0.0, 0.5, 1.5, 0.5, 0.25, 1.5, 1.7, 0.0])
    assert not any(alarms)  # 1.7 < 2
    c.reset()
    zs = [0.2, -1.0, -1.5, 0.5, -2.0, -0.7, 5.0]
    alarms, stats = _feed(c, zs)
    assert stats == pytest.approx([0.0, 0.5, 1.5, 0.5, 2.0, 2.2, 0.0])
    assert alarms == [False, False, False, False, False, True, True]  # S = h is not above
    assert c.alarm_index == 5
    assert c.change_index == 1  # S was last 0 at sample 0: the drop began at sample 1


def test_change_index_is_after_the_last_zero_before_the_alarm() -> None:
    c = LowerCusum(k=0.0, h=3.0)
    zs = [-1.0, -1.0, 2.5, -0.5, 0.1, -1.0, -1.0, -1.0, -1.0]
    #    S: 1    2    0    0.5  0.4  1.4  2.4  3.4 -> alarm at 7, last zero at 2
    alarms, stats = _feed(c, zs)
    assert stats[:8] == pytest.approx([1.0, 2.0, 0.0, 0.5, 0.4, 1.4, 2.4, 3.4])
    assert alarms.index(True) == 7
    assert (c.alarm_index, c.change_index) == (7, 3)
    # latched: later samples move the statistic but not the indices
    c.update(10.0)
    assert c.statistic == 0.0 and (c.alarm_index, c.change_index) == (7, 3)


def test_change_index_is_zero_when_the_statistic_never_returned_to_zero() -> None:
    c = LowerCusum(k=0.5, h=1.0)
    assert [c.update(z) for z in (-1.0, -1.0, -1.0)] == [False, False, True]
    assert (c.alarm_index, c.change_index) == (2, 0)


def test_reset_clears_everything() -> None:
    c = LowerCusum(k=0.5, h=1.0)
    for z in (-3.0, -3.0):
        c.update(z)
    c.reset()
    assert c.statistic == 0.0 and c.alarm_index is None and c.change_index is None
    assert c.update(-1.0) is False and c.statistic == 0.5


@given(st.lists(st.floats(min_value=-0.5, max_value=1e6), max_size=300))
def test_never_alarms_on_deviations_above_minus_k(zs: list[float]) -> None:
    c = LowerCusum(k=0.5, h=0.0)  # even at h = 0: a brake only slows the wheel
    assert not any(c.update(z) for z in zs)
    assert c.statistic == 0.0 and c.alarm_index is None


def test_never_alarms_on_a_positive_shift() -> None:
    rng = np.random.default_rng(3)
    c = LowerCusum(k=0.5, arl0=1000.0)
    zs = (rng.standard_normal(200_000) + 1.0).tolist()  # the wheel speeding up
    assert not any(c.update(z) for z in zs)
    # the same shift downwards alarms at once (Siegmund ARL1 of about 10 samples)
    c.reset()
    assert any(c.update(-z) for z in zs[:200])


def test_siegmund_formula_and_its_inverse() -> None:
    assert arl(0.0, 0.0) == pytest.approx(1.166**2)
    assert arl(4.0, 0.0) == pytest.approx(5.166**2)
    b = 5.0 + 1.166
    assert arl(5.0, 0.5) == pytest.approx((math.exp(b) - b - 1) / 0.5)
    for target, k in ((200.0, 0.5), (1e4, 0.25), (1e6, 1.0)):
        h = threshold_for_arl(target, k)
        assert arl(h, k) == pytest.approx(target, rel=1e-9)
    assert threshold_for_arl(1.5, 0.5) == 0.0  # h = 0 already lasts longer
    assert LowerCusum(k=0.5).arl0 == pytest.approx(10_000.0)  # the default calibration
    assert arl(5.0, 0.5, shift=-1.0) < 12.0 < arl(5.0, 0.5)  # detects a 1 sigma drop fast


@pytest.mark.parametrize(("k", "target"), [(0.5, 500.0), (1.0, 300.0)])
def test_calibrated_threshold_gives_the_requested_arl0_on_iid_normal(
    k: float, target: float
) -> None:
    rng = np.random.default_rng(20261212)
    c = LowerCusum(k=k, arl0=target)
    rl = _run_lengths(c, rng.standard_normal(int(300 * target)).tolist())
    assert len(rl) > 200
    measured = sum(rl) / len(rl)
    assert 0.85 < measured / target < 1.15  # stated factor: 15 %


def test_out_of_control_run_length_matches_siegmund() -> None:
    rng = np.random.default_rng(11)
    c = LowerCusum(k=0.5, h=4.0)
    rl = _run_lengths(c, (rng.standard_normal(40_000) - 1.0).tolist())
    assert sum(rl) / len(rl) == pytest.approx(arl(4.0, 0.5, shift=-1.0), rel=0.1)


def _moving_average(rng: np.random.Generator, n: int, w: int) -> list[float]:
    """Unit-variance z from overlapping windows of w iid samples: variance factor w."""
    e = rng.standard_normal(n + w - 1)
    z: list[float] = (np.convolve(e, np.ones(w), "valid") / math.sqrt(w)).tolist()
    return z


def test_variance_factor_estimate() -> None:
    rng = np.random.default_rng(5)
    assert variance_factor(rng.standard_normal(20_000).tolist(), 20) == pytest.approx(1.0, abs=0.1)
    assert variance_factor(_moving_average(rng, 30_000, 20), 60) == pytest.approx(20.0, rel=0.15)
    # differences of white noise telescope (long-run variance 0): the worst scale is 1 sample
    e = rng.standard_normal(20_001)
    assert variance_factor((e[1:] - e[:-1]).tolist(), 40) == pytest.approx(1.0, abs=0.02)
    # a smoothed difference: positive correlation over ~10 samples, long-run variance 0
    sm = np.convolve(e[1:] - e[:-1], np.ones(10), "valid")  # = e[k] - e[k - 10]
    sm = np.convolve(sm, np.ones(5), "valid")
    vf = variance_factor(sm.tolist(), 60)
    assert 3.0 < vf < 6.0  # peaks near the smoothing length, not at the long-run 0


def test_correlation_correction_keeps_arl0_on_overlapping_windows() -> None:
    rng = np.random.default_rng(12)
    w, target = 20, 2000.0  # target >= 50 w, the documented range
    zs = _moving_average(rng, 600_000, w)
    rl = _run_lengths(LowerCusum(k=0.5, arl0=target, variance_factor=w), zs)
    measured = sum(rl) / len(rl)
    assert len(rl) > 150
    assert 0.7 < measured / target < 1.5  # stated factor
    # without the correction the false alarms come two orders of magnitude too often
    naive = _run_lengths(LowerCusum(k=0.5, arl0=target), zs[:100_000])
    assert sum(naive) / len(naive) < 0.05 * target


@pytest.mark.parametrize(
    "kwargs",
    [{"k": -0.1}, {"h": -1.0}, {"h": 1.0, "arl0": 100.0}, {"variance_factor": 0.0}],
)
def test_rejects_bad_parameters(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        LowerCusum(**kwargs)


# -- the calibration functions' contracts, at their boundaries ----------------------------


def test_arl_at_its_edges() -> None:
    # b = h + 1.166 with tau = 1; mu = -k; at mu = 0 the ARL is b^2
    assert arl(2.0, 0.0) == pytest.approx((2.0 + 1.166) ** 2, rel=1e-12)
    assert arl(2.0, 1e-9) == pytest.approx((2.0 + 1.166) ** 2, rel=1e-6)  # |mu| at 1e-9
    # a factor below 1 counts as 1; the formula, written out, for k = 0.5, h = 3
    b, mu = 3.0 + 1.166, -0.5
    exact = (math.exp(-2 * mu * b) + 2 * mu * b - 1) / (2 * mu * mu)
    assert arl(3.0, 0.5, 0.0, 0.25) == arl(3.0, 0.5) == pytest.approx(exact, rel=1e-12)
    # tau = 2: h / tau and 1.166 tau
    b, mu = 3.0 / 2 + 1.166 * 2, -0.5 / 2
    exact = (math.exp(-2 * mu * b) + 2 * mu * b - 1) / (2 * mu * mu)
    assert arl(3.0, 0.5, 0.0, 4.0) == pytest.approx(exact, rel=1e-12)
    # a shift of z (a drop) shortens it; an in-control ARL beyond exp(700) is infinite
    assert arl(3.0, 0.5, -1.0) < arl(3.0, 0.5)
    assert arl(700.0, 0.5) == math.inf and math.isfinite(arl(348.0, 1.0))
    assert arl(0.0, 0.5) > 0.0 and arl(3.0, 0.5, 0.0, 1.0) == arl(3.0, 0.5)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: arl(-0.1, 0.5), r"need h >= 0 and variance_factor > 0, got -0.1, 1.0"),
        (lambda: arl(1.0, 0.5, 0.0, 0.0), r"got 1.0, 0.0"),
        (lambda: arl(1.0, 0.5, 0.0, -1.0), r"got 1.0, -1.0"),
        (lambda: threshold_for_arl(1.0, 0.5), r"arl0 must be > 1 sample, got 1.0"),
        (lambda: threshold_for_arl(100.0, -0.1), r"k must be >= 0, got -0.1"),
        (
            lambda: variance_factor([1.0], 0),
            r"need 2 <= len\(z\) and 0 <= max_lag < len\(z\), got 1, 0",
        ),
        (lambda: variance_factor([1.0, 2.0], 2), r"got 2, 2"),
        (lambda: variance_factor([1.0, 2.0], -1), r"got 2, -1"),
        (lambda: variance_factor([3.0, 3.0, 3.0], 1), r"^z has no variance$"),
    ],
)
def test_the_functions_name_what_is_wrong(call: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        call()  # type: ignore[operator]


def test_the_edges_that_are_allowed() -> None:
    assert arl(0.0, 0.5) > 0.0  # h = 0
    assert threshold_for_arl(1.5, 0.0) >= 0.0  # k = 0 with a short target
    assert variance_factor([1.0, 2.0], 0) == 1.0  # max_lag 0: no lag
    assert variance_factor([1.0, 2.0], 1) >= 1.0  # the largest lag allowed


def test_threshold_for_arl_inverts_arl_to_twelve_digits() -> None:
    for target, k, vf in ((50.0, 0.5, 1.0), (1000.0, 0.25, 1.0), (10_000.0, 0.5, 30.0)):
        h = threshold_for_arl(target, k, vf)
        assert arl(h, k, 0.0, vf) == pytest.approx(target, rel=1e-9), (target, k, vf)
    # a target the threshold 0 already reaches: 0; one just above it: just above 0
    at_zero = arl(0.0, 0.5)
    assert threshold_for_arl(at_zero, 0.5) == 0.0
    assert 0.0 < threshold_for_arl(at_zero * 1.01, 0.5) < 0.1
    assert threshold_for_arl(1e6, 0.5) > 2.0  # far beyond the first bracket [0, 1]


def test_variance_factor_by_hand() -> None:
    """z = 1, 2, 3, 4 (mean 2.5, deviations -1.5 -0.5 0.5 1.5, c0 = 1.25): rho(1) =
    (0.75 - 0.25 + 0.75) / (4 * 1.25) = 0.25, rho(2) = (-0.75 - 0.75) / 5 = -0.3; the
    Bartlett factors are 1 + 2 (0.25 - 0.25 / 2) = 1.25 at L = 1 and 1 + 2 (-0.05 -
    (0.25 - 0.6) / 3) = 1.1333 at L = 2: the largest is 1.25."""
    z = [1.0, 2.0, 3.0, 4.0]
    assert variance_factor(z, 1) == pytest.approx(1.25, rel=1e-12)
    assert variance_factor(z, 2) == pytest.approx(1.25, rel=1e-12)
    assert variance_factor([x + 100.0 for x in z], 2) == pytest.approx(1.25, rel=1e-9)
    assert variance_factor([1.0, -1.0] * 4, 1) == 1.0  # anticorrelated: never below 1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": -0.1}, r"^k must be >= 0, got -0.1$"),
        ({"h": -1.0}, r"^h must be >= 0, got -1.0$"),
        ({"h": 1.0, "arl0": 100.0}, r"^give h or arl0, not both$"),
        ({"variance_factor": 0.0}, r"^variance_factor must be > 0, got 0.0$"),
    ],
)
def test_the_detector_names_what_is_wrong(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LowerCusum(**kwargs)


def test_the_detector_keeps_its_parameters() -> None:
    c = LowerCusum(h=3.0)
    assert (c.k, c.h, c.variance_factor) == (0.5, 3.0, 1.0)
    w = LowerCusum(h=3.0, variance_factor=4.0)
    assert w.variance_factor == 4.0
    assert w.arl0 == arl(3.0, 0.5, 0.0, 4.0) != c.arl0


def test_a_statistic_of_exactly_0_is_a_zero_for_the_change_index() -> None:
    # k = 0.5: 1.0 after -1.5, then 1.0 - 0.5 - 0.5 = 0.0 exactly at sample 1; the
    # change begins after it, at sample 2, though the alarm is at 3
    c = LowerCusum(k=0.5, h=3.0)
    assert [c.update(z) for z in (-1.5, 0.5, -3.0, -3.0)] == [False, False, False, True]
    assert (c.alarm_index, c.change_index) == (3, 2)
