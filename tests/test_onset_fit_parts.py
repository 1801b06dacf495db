"""The event fit's small steps (apest.core.onset_fit) by hand: where the release
begins, the least of a profile sampled on a grid, the rate where theta is crossed."""

from __future__ import annotations

import numpy as np
import pytest
from test_onset_fit import _design, _event

from apest.core.onset_fit import _least, _released, _verdicts
from apest.core.params import OnsetParams


def test_the_release_begins_where_a_wheel_falls_drop_bar_below_its_highest() -> None:
    p = np.array([[0.0, 1.0, 2.0, 2.0, 1.5, 0.5]])
    assert _released(p, 0.3) == 4  # 1.5 < 2.0 - 0.3
    assert _released(p, 0.5) == 5  # 1.5 is not below 1.5; 0.5 is
    assert _released(p, 2.0) == 6  # never: the length
    # the first wheel to fall ends it, whichever it is
    two = np.array([[0.0, 1.0, 2.0, 2.0, 2.0, 2.0], [0.0, 1.0, 1.0, 0.2, 0.0, 0.0]])
    assert _released(two, 0.5) == 3 and _released(two[::-1], 0.5) == 3


def test_the_least_of_a_profile_by_hand() -> None:
    # the vertex of the parabola through the lowest point and its neighbours
    assert _least(np.array([4.0, 1.0, 0.0, 1.0, 4.0]) + 2.0) == 2.0
    assert _least(np.array([3.0, 1.5, 1.0, 2.5])) == 0.9375  # 1 - (2.5 - 1.5)^2 / 8
    assert _least(np.array([1.5, 1.0, 2.5, 3.0])) == 0.9375  # its lowest at index 1
    assert _least(np.array([2.5, 1.0, 1.5])) == 0.9375  # ... and next to the end
    assert _least(np.array([1.5, 1.0, 1.25])) == 1.0 - 0.0625 / 6.0  # a curvature below 1
    assert _least(np.array([4.0, 2.0, 3.0])) == 2.0 - 1.0 / 24.0  # a lowest SS other than 1
    # at an end of the grid, or beside an impossible (infinite) score, the lowest itself
    assert _least(np.array([1.0, 2.0, 3.0])) == 1.0
    assert _least(np.array([3.0, 2.0, 1.0])) == 1.0
    assert _least(np.array([np.inf, 1.0, 2.0])) == 1.0


def test_the_rate_where_each_wheel_crosses_its_theta() -> None:
    # the rate is the secant over +-2 samples around the crossing (fewer at the ends);
    # on a parabola the secant is the slope at the middle of its two times, by hand
    params = OnsetParams(method="fit")
    ev = _event()
    des, p_fit = _design(params, ev)
    t = ev["t"][: p_fit.shape[1]]
    x = t - t[0]
    n = t.size
    p_hat = np.vstack(
        [
            2.0 * np.clip(x - 3.0, 0.0, None) ** 2,  # crosses 0.5 in the middle
            1.0 + x**2,  # above its theta from the first sample
            10.0 * x**2,  # crosses at the last sample
            np.zeros(n),  # never reaches it
        ]
    )
    theta = [0.5, 0.5, float(10.0 * x[-1] ** 2) - 1e-9, 0.5]
    current = des.columns(range(4), np.array(theta)[:, None]).candidates(0)
    fits, _ = _verdicts(des, t, p_hat, theta, current, {}, params, params.p_hi_bar)
    first = int(np.argmax(p_hat[0] >= 0.5))
    assert 2 < first < n - 3
    lo, top = first - 2, first + 2
    assert fits[0].t_cross == t[first]
    assert fits[0].rate == pytest.approx(4.0 * ((x[lo] + x[top]) / 2 - 3.0), rel=1e-9)
    assert fits[1].t_cross == t[0]
    assert fits[1].rate == pytest.approx(x[2], rel=1e-9)  # over samples 0..2
    assert fits[2].t_cross == t[-1]
    assert fits[2].rate == pytest.approx(10.0 * (x[-3] + x[-1]), rel=1e-9)
    assert fits[3].t_cross == t[-1]  # never crossed: the window's end


def test_a_wheel_without_a_profile_is_flat() -> None:
    # at the true thetas every other test passes; with no profile (no descent) there is
    # no curvature, so no variance: the verdict is flat_profile, named as such
    params = OnsetParams(method="fit")
    ev = _event()
    des, p_hat = _design(params, ev)
    theta = [0.40, 0.45, 0.35, 0.50]
    current = des.columns(range(4), np.array(theta)[:, None]).candidates(0)
    t = ev["t"][: p_hat.shape[1]]
    fits, sigma2 = _verdicts(des, t, p_hat, theta, current, {}, params, params.p_hi_bar)
    assert sigma2 > 0.0
    assert [(f.ok, f.why) for f in fits] == [(False, "flat_profile")] * 4
    assert all(f.gain > 0.0 and f.variance == np.inf for f in fits)


def test_time_and_rise_above_the_onset_at_their_bounds_are_enough() -> None:
    # a wheel exactly min_above_s above its theta and exactly min_rise_bar past it
    # passes those tests (and is then flat, with no profile)
    ev = _event()
    des, p_hat = _design(OnsetParams(method="fit"), ev)
    theta = [0.40, 0.45, 0.35, 0.50]
    t = ev["t"][: p_hat.shape[1]]
    step = float(t[-1] - t[0]) / (t.size - 1)
    above = int(np.count_nonzero(p_hat[0] > 0.40)) * step
    rise = float(p_hat[0].max()) - 0.40
    params = OnsetParams(method="fit", min_above_s=above, min_rise_bar=rise)
    current = des.columns(range(4), np.array(theta)[:, None]).candidates(0)
    fits, _ = _verdicts(des, t, p_hat, theta, current, {}, params, params.p_hi_bar)
    assert fits[0].why == "flat_profile"
    for stricter in (
        OnsetParams(method="fit", min_above_s=above + step, min_rise_bar=rise),
        OnsetParams(method="fit", min_above_s=above, min_rise_bar=rise + 1e-6),
    ):
        fits, _ = _verdicts(des, t, p_hat, theta, current, {}, stricter, params.p_hi_bar)
        assert fits[0].why == "too_little_above_onset"
