"""The ramp GLR: hand-computed statistic, exact change point and slope, one-sidedness, ARL."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from apest.core.glr import RampGlr


def _brute(zs: list[float], window: int) -> tuple[float, int]:
    """max over starts of max(0, -T)^2 / (2 X), straight from the definition."""
    n = len(zs) - 1
    best, best_tau = 0.0, -1
    for tau in range(max(0, n - window + 1), n + 1):
        t = sum((i - tau + 1) * zs[i] for i in range(tau, n + 1))
        x = sum((i - tau + 1) ** 2 for i in range(tau, n + 1))
        g = max(0.0, -t) ** 2 / (2 * x)
        if g > best:
            best, best_tau = g, tau
    return best, best_tau


def test_hand_computed_statistic() -> None:
    g = RampGlr(window=3, h=100.0)
    g.update(0.0)
    assert g.statistic == 0.0
    g.update(-1.0)  # tau = 1: T = -1, X = 1 -> 0.5; tau = 0: T = -2, X = 5 -> 0.4
    assert g.statistic == pytest.approx(0.5)
    g.update(-2.0)  # tau = 1: T = -1 - 4 = -5, X = 5 -> 2.5
    assert g.statistic == pytest.approx(2.5)
    assert g.slope == pytest.approx(1.0)  # -T / X


def test_matches_the_definition_on_random_data() -> None:
    rng = np.random.default_rng(4)
    zs = (rng.standard_normal(120) - 0.02 * np.arange(120)).tolist()
    g = RampGlr(window=15, h=1e9)
    for n in range(len(zs)):
        g.update(zs[n])
        best, _ = _brute(zs[: n + 1], 15)
        assert g.statistic == pytest.approx(best, rel=1e-9, abs=1e-12)


def test_noise_free_ramp_gives_its_start_and_slope() -> None:
    g = RampGlr(window=50, h=5.0)
    zs = [0.0] * 30 + [-0.1 * (i + 1) for i in range(40)]  # ramp from sample 30
    alarm = [g.update(z) for z in zs]
    assert g.change_index == 30
    assert g.alarm_index is not None and alarm.index(True) == g.alarm_index > 30
    assert g.slope == pytest.approx(0.1)


@given(st.lists(st.floats(min_value=0.0, max_value=1e6), max_size=200))
def test_never_alarms_on_upward_deviations(zs: list[float]) -> None:
    g = RampGlr(window=20, h=0.0)
    assert not any(g.update(z) for z in zs)
    assert g.statistic == 0.0


def test_window_one_is_a_shewhart_chart_with_exact_arl() -> None:
    h = 2.0  # alarm when z < -2
    rng = np.random.default_rng(21)
    zs = rng.standard_normal(60_000).tolist()
    g = RampGlr(window=1, h=h)
    runs, start = [], 0
    for i, z in enumerate(zs):
        assert g.update(z) == (z < -math.sqrt(2 * h))
        if g.alarm_index is not None:
            runs.append(i - start + 1)
            start = i + 1
            g.reset()
    expected = 1.0 / (0.5 * math.erfc(math.sqrt(2 * h) / math.sqrt(2)))  # 1 / Phi(-2)
    assert sum(runs) / len(runs) == pytest.approx(expected, rel=0.1)


def test_reset_and_latch() -> None:
    g = RampGlr(window=5, h=1.0)
    for z in (-2.0, -2.0, 5.0, 5.0):
        g.update(z)
    assert g.alarm_index == 0 and g.change_index == 0  # -2: T = -2, X = 1 -> 2 > 1
    assert g.update(0.0) is True  # latched
    g.reset()
    assert g.alarm_index is None and g.change_index is None and g.statistic == 0.0
    assert g.slope == 0.0
    assert g.update(0.0) is False


def test_no_downward_ramp_has_no_slope() -> None:
    g = RampGlr(window=5, h=1.0)
    for z in (0.5, 1.0, 0.0, 2.0):
        assert g.update(z) is False
        assert g.statistic == 0.0 and g.slope == 0.0


def test_the_defaults() -> None:
    """A 0.5 s window at 100 Hz; h = 8.25, the threshold docs/observer.md measured."""
    g = RampGlr()
    assert (g.window, g.h) == (50, 8.25)


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"window": 0}, "window must be >= 1, got 0"), ({"h": -1.0}, "h must be")]
)
def test_rejects_bad_parameters(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RampGlr(**kwargs)  # type: ignore[arg-type]
