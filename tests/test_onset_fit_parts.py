"""The event fit's small steps (apest.core.onset_fit) by hand: where the release
begins, the least of a profile sampled on a grid, the rate where theta is crossed."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
from test_onset_fit import APP, _design, _event

from apest.core.onset_design import EventDesign
from apest.core.onset_fit import (
    WheelFit,
    _curvature_variance,
    _least,
    _left_out,
    _released,
    _verdicts,
)
from apest.core.onset_scores import full_fit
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
    # passes those tests (and is then flat, with no profile); the least bit more fails.
    # The time above is the samples above times the window's mean sample step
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
        OnsetParams(method="fit", min_above_s=float(np.nextafter(above, 1.0)), min_rise_bar=rise),
        OnsetParams(method="fit", min_above_s=above, min_rise_bar=float(np.nextafter(rise, 1.0))),
    ):
        fits, _ = _verdicts(des, t, p_hat, theta, current, {}, stricter, params.p_hi_bar)
        assert fits[0].why == "too_little_above_onset"


def _verdicts_at(
    params: OnsetParams,
    theta: list[float],
    p_hat: np.ndarray | None = None,
    hi: float = 1.15,
    ev: dict[str, np.ndarray] | None = None,
) -> tuple[list[WheelFit], float]:
    """The verdicts on the fit of the test event (or ``ev``) at ``theta`` (no profiles:
    a wheel that passes every other test is ``flat_profile``); ``p_hat``: the pressures
    the verdicts read the crossing, the time above and the rise from, if not the
    event's."""
    ev = _event() if ev is None else ev
    des, p_fit = _design(params, ev)
    current = des.columns(range(4), np.array(theta)[:, None]).candidates(0)
    t = ev["t"][: p_fit.shape[1]]
    return _verdicts(des, t, p_fit if p_hat is None else p_hat, theta, current, {}, params, hi)


def test_a_fit_without_residual_has_no_evidence_and_divides_by_nothing() -> None:
    """Four wheels at one constant speed, and no body stream (weight 0): the fit leaves
    no residual at all, sigma^2 = 0, and every wheel's evidence is 0, not 0 / 0 (a
    warning, an error here) or infinite."""
    params = OnsetParams(method="fit", body_weight=0.0)
    ev = _event()
    _, p_fit = _design(params, ev)
    t = ev["t"][: p_fit.shape[1]]
    speeds = np.full((4, t.size), 50.0)
    des = EventDesign(t, speeds, p_fit, [0, 1, 2, 3], params, None, None, None)
    theta = APP.tolist()
    current = des.columns(range(4), APP[:, None]).candidates(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fits, sigma2 = _verdicts(des, t, p_fit, theta, current, {}, params, 1.15)
    assert sigma2 == 0.0
    assert [f.why for f in fits] == ["no_brake_response"] * 4


def test_a_brake_gain_of_exactly_zero_is_no_brake_response() -> None:
    """Without the body stream (weight 0) the brake column is zero and its gain exactly
    0: the slips alone show every brake, but a brake must also slow the body, so no
    wheel counts."""
    fits, _ = _verdicts_at(OnsetParams(method="fit", body_weight=0.0), APP.tolist())
    assert all(f.gain > 0.0 for f in fits)
    assert [f.why for f in fits] == ["no_brake_response"] * 4


def test_a_slip_gain_of_exactly_zero_is_no_brake_response() -> None:
    """Wheel 0 braked but without pressure: its hinge never opens, its gain is exactly 0
    (and so is its evidence, which min_evidence 0 lets through), and it is no brake;
    the others, the brake gain positive, pass."""
    params = OnsetParams(method="fit", min_evidence=0.0)
    fits, _ = _verdicts_at(params, APP.tolist(), ev=_event(braked=(1, 2, 3)))
    assert fits[0].gain == 0.0
    assert [f.why for f in fits] == ["no_brake_response"] + ["flat_profile"] * 3


def test_evidence_of_exactly_min_evidence_is_enough() -> None:
    """A wheel's evidence is how much its brake lowers the SS, in noise variances
    (sigma^2 = SS / dof, dof the rows less every column); exactly min_evidence passes,
    the least bit more does not."""
    params = OnsetParams(method="fit")
    ev = _event()
    des, _ = _design(params, ev)
    current = des.columns(range(4), APP[:, None]).candidates(0)
    ss, _ = full_fit(des, _left_out(current))
    sigma2 = float(ss[0]) / (des.rows - (des.n_fixed + 4 + 1) - 4)
    evidence = float((ss[1] - ss[0]) / sigma2)
    fits, _ = _verdicts_at(replace(params, min_evidence=evidence), APP.tolist())
    assert fits[0].why == "flat_profile"
    fits, _ = _verdicts_at(
        replace(params, min_evidence=float(np.nextafter(evidence, np.inf))), APP.tolist()
    )
    assert fits[0].why == "no_brake_response"


def test_a_pressure_at_theta_is_not_above_it_and_the_rise_is_the_wheels_own() -> None:
    """Wheel 0 holds exactly its theta and passes it only in the last 5 samples: 0.05 s
    above it, too little; wheel 3 stays above its theta but rises only 0.05 bar past it,
    too little, though the other wheels rise further."""
    ev = _event()
    _, p_fit = _design(OnsetParams(method="fit"), ev)
    x = ev["t"][: p_fit.shape[1]] - ev["t"][0]
    p_hat = np.vstack(
        [np.where(x >= 1.0, 0.40, 0.0), 0.5 + x, 0.5 + x, np.where(x >= 1.0, 0.55, 0.0)]
    )
    p_hat[0, -5:] = 0.60
    fits, _ = _verdicts_at(OnsetParams(method="fit"), [0.40, 0.45, 0.35, 0.50], p_hat)
    assert [f.why for f in fits] == [
        "too_little_above_onset", "flat_profile", "flat_profile", "too_little_above_onset"
    ]  # fmt: skip


def test_a_theta_within_1e9_of_the_search_limits_is_at_them() -> None:
    """theta <= 1e-9 and theta >= hi - 1e-9 (the grids' ends, to their rounding) are at
    the search limits; the next floats inside are not."""
    hi = 0.6
    low, high = 1e-9, hi - 1e-9
    inside = [float(np.nextafter(low, 1.0)), float(np.nextafter(high, 0.0))]
    ev = _event(app=np.array([0.0, hi, 0.0, hi]))  # brakes that apply there
    fits, _ = _verdicts_at(OnsetParams(method="fit"), [low, high, *inside], hi=hi, ev=ev)
    assert [f.why for f in fits] == ["onset_at_search_limit"] * 2 + ["flat_profile"] * 2


def test_the_curvature_of_a_profile_of_three_or_four_points_by_hand() -> None:
    """(F7) var = sigma^2 / a, a the leading coefficient of the least-squares parabola
    through the up to 11 points around the minimum: three points (a grid's end, with
    fine steps as large as the coarse ones) and four are enough. A grid without
    spacing has no curvature."""
    grid = np.array([0.0, 0.02, 0.04])
    # 1, 2, 5: u^2 + 1 in grid steps u, so a = 1 / 0.02^2 = 2500
    assert _curvature_variance(grid, np.array([1.0, 2.0, 5.0]), 2.0) == pytest.approx(2.0 / 2500)
    four = np.array([0.0, 0.02, 0.04, 0.06])
    # 5, 2, 1, 2: (u - 2)^2 + 1 through all four, a = 2500 again
    got = _curvature_variance(four, np.array([5.0, 2.0, 1.0, 2.0]), 2.0)
    assert got == pytest.approx(2.0 / 2500)
    assert _curvature_variance(np.zeros(3), np.array([1.0, 2.0, 5.0]), 2.0) == np.inf
