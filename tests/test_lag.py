"""Each wheel's lag from its pressure signal to its slip (apest.core.lag, method F8).

The estimator alone on parabolas with a known minimum, and the event fit on
synthetic events whose slip lags the pressure by a known time: the probes point
to the lag, the learned lag converges on it, and with it the fit reads the
application pressure the lag would have pushed up.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import pytest

from apest.core.lag import LagEstimator
from apest.core.onset_design import first_order_lag
from apest.core.onset_fit import fit_event
from apest.core.params import OnsetParams


def parabola(lag: float, best: float, curvature: float, d: float = 0.02) -> tuple[float, ...]:
    """SS (noise variances) at lag - d, lag, lag + d of a parabola with its minimum at best."""
    return tuple(100.0 + curvature * (x - best) ** 2 for x in (lag - d, lag, lag + d))


def test_the_lag_converges_on_the_events_minimum() -> None:
    est = LagEstimator(probe_s=0.02, prior_s=0.03)
    for _ in range(40):
        est.update(est.value, parabola(est.value, 0.045, 2e5))
    assert est.value == pytest.approx(0.045, abs=0.002)


def test_the_prior_holds_a_weakly_determined_lag_near_zero() -> None:
    weak, strong = LagEstimator(probe_s=0.02), LagEstimator(probe_s=0.02)
    for _ in range(5):
        weak.update(weak.value, parabola(weak.value, 0.06, 5e2))
        strong.update(strong.value, parabola(strong.value, 0.06, 5e5))
    assert abs(weak.value) < 0.5 * abs(strong.value)


def test_memory_lets_the_lag_follow_a_change() -> None:
    est = LagEstimator(probe_s=0.02, memory=0.9)
    for _ in range(60):
        est.update(est.value, parabola(est.value, 0.05, 2e5))
    for _ in range(60):
        est.update(est.value, parabola(est.value, -0.02, 2e5))
    assert est.value == pytest.approx(-0.02, abs=0.005)


def test_a_probe_that_is_not_convex_or_not_finite_says_nothing() -> None:
    est = LagEstimator(probe_s=0.02)
    assert est.update(0.0, (1.0, 2.0, 1.0)) == 0.0  # concave
    assert est.update(0.0, (1.0, math.nan, 1.0)) == 0.0
    assert est.update(0.0, ()) == 0.0
    assert est.count == 0


def test_the_lag_is_clipped_and_a_step_trusted_only_near_the_probe() -> None:
    est = LagEstimator(probe_s=0.02, max_s=0.05, prior_s=1.0)
    est.update(0.0, parabola(0.0, 0.5, 1e7))  # a minimum far outside: one step of 2 d
    assert est.value == pytest.approx(0.04, abs=1e-4)
    for _ in range(20):
        est.update(est.value, parabola(est.value, 0.5, 1e7))
    assert est.value == 0.05


def test_the_dead_zone_applies_only_what_exceeds_it() -> None:
    est = LagEstimator(probe_s=0.02, dead_zone=0.015)
    est.value = 0.01
    assert est.applied == 0.0
    est.value = 0.04
    assert est.applied == pytest.approx(0.025)
    est.value = -0.04
    assert est.applied == pytest.approx(-0.025)


def test_state_round_trip_and_bad_states() -> None:
    est = LagEstimator(probe_s=0.02)
    for _ in range(5):
        est.update(est.value, parabola(est.value, 0.03, 1e5))
    again = LagEstimator(probe_s=0.02)
    again.restore(est.state())
    assert again.state() == est.state()
    LagEstimator(probe_s=0.02).restore({})  # nothing learned yet: the defaults
    for bad in ({"lag_s": 9.0}, {"lag_h": -1.0}, {"lag_n": 1.5}, {"lag_s": math.nan}):
        with pytest.raises(ValueError):
            LagEstimator(probe_s=0.02).restore(bad)


def lagged_event(lag: float, theta: float, rate: float, seed: int) -> tuple[np.ndarray, ...]:
    """One wheel braked on a 100 Hz track: its pressure ramps at ``rate`` to a hold,
    its slip (and the body's deceleration) follows the hinge of the pressure ``lag``
    seconds late; a second wheel rolls unbraked."""
    rng = np.random.default_rng(seed)
    t = np.arange(700) * 0.01
    p = np.clip(rate * (t - 3.0), 0.0, 1.4)
    p_late = np.interp(t - lag, t, p)
    hinge = np.clip(p_late - theta, 0.0, None)
    body = 60.0 - 3.6 * np.cumsum(0.8 * hinge) * 0.01
    braked_speed = body - 0.6 * hinge
    v = np.vstack([braked_speed, body]) + rng.normal(0.0, 0.01, (2, t.size))
    return t, v, np.vstack([p, np.zeros_like(p)])


def test_the_fit_learns_a_lag_and_then_reads_the_application_pressure() -> None:
    params = OnsetParams(method="fit", p_hi_bar=1.6, lag_probe_s=0.02)
    est = LagEstimator(probe_s=0.02)
    braked = np.array([True, False])
    first = None
    for seed in range(12):
        t, v, p = lagged_event(0.06, 0.4, 2.0, seed)
        lags = np.array([est.applied, 0.0])
        (fit, _) = fit_event(t, v, p, braked, np.full(2, 0.4), params, lags=lags)
        assert fit is not None and fit.ok and len(fit.probe) == 3
        if first is None:
            first = fit.theta
            assert fit.probe[2] < fit.probe[0]  # a longer lag fits better
        est.update(est.applied, fit.probe)
    assert first is not None and first > 0.45  # late by about rate x lag
    assert est.value == pytest.approx(0.06, abs=0.015)
    assert abs(fit.theta - 0.4) < abs(first - 0.4) / 3


def force_lagged_event(
    tau: float, theta: float, rate: float, seed: int, peak: float = 1.4
) -> tuple[np.ndarray, ...]:
    """As :func:`lagged_event`, but the brake's force builds up behind the hinge of the
    pressure through a first-order lag ``tau`` (the torque's build-up, the ECU's speed
    filter), the simulator's exact discretisation; the pressure ramps to ``peak``."""
    rng = np.random.default_rng(seed)
    t = np.arange(700) * 0.01
    p = np.clip(rate * (t - 3.0), 0.0, peak)
    hinge = np.clip(p - theta, 0.0, None)
    p = np.floor(p / 0.01) * 0.01  # as a frame carries it, floor-truncated
    force = first_order_lag(hinge[:, None], np.full(t.size, 0.01), tau)[:, 0]
    body = 60.0 - 3.6 * np.cumsum(0.8 * force) * 0.01
    slipping = body * (1.0 - 0.01 * force)  # 1 % slip per bar of force, as a tyre slips
    v = np.vstack([slipping, body]) + rng.normal(0.0, 0.01, (2, t.size))
    return t, v, np.vstack([p, np.zeros_like(p)])


def _theta(
    model: Literal["delay", "force"], tau: float, rate: float, seed: int, peak: float = 1.4
) -> float:
    params = OnsetParams(method="fit", p_hi_bar=1.6, lag_model=model, min_window_s=0.8)
    t, v, p = force_lagged_event(tau, 0.4, rate, seed, peak)
    (fit, _) = fit_event(
        t, v, p, np.array([True, False]), np.full(2, 0.4), params, lags=np.array([tau, 0.0])
    )
    assert fit is not None and fit.ok
    return fit.theta


def test_a_force_lag_read_as_one_reads_every_rate_alike() -> None:
    """A first-order lag of the force taken as a delay of the pressure is right
    on a slow ramp's asymptote, but not at the knee, and a fast application is mostly
    knee. Taken as what it is, the lag is gone at every rate: the fit reads what it
    reads of the same brake without it."""
    for seed in range(3):
        for rate, peak in ((1.0, 1.4), (2.0, 1.4), (4.0, 3.0), (8.0, 3.0)):
            without = _theta("force", 0.0, rate, seed, peak)
            assert abs(without - 0.4) < 0.025
            assert _theta("force", 0.05, rate, seed, peak) == pytest.approx(without, abs=0.003)
        slow, fast = _theta("delay", 0.05, 1.0, seed), _theta("delay", 0.05, 8.0, seed, 3.0)
        assert slow - fast > 0.1  # as a delay: 0.1 bar lower at 8 bar/s than at 1


def test_the_force_lag_is_learned_and_then_reads_the_application_pressure() -> None:
    params = OnsetParams(method="fit", p_hi_bar=1.6, lag_probe_s=0.02, lag_model="force")
    est = LagEstimator(probe_s=0.02)
    for seed in range(12):
        t, v, p = force_lagged_event(0.05, 0.4, 2.0 + seed % 3, seed)
        (fit, _) = fit_event(
            t, v, p, np.array([True, False]), np.full(2, 0.4), params,
            lags=np.array([est.applied, 0.0]),
        )  # fmt: skip
        assert fit is not None and fit.ok
        est.update(est.applied, fit.probe)
    assert est.value == pytest.approx(0.05, abs=0.012)
    assert abs(fit.theta - 0.4) < 0.015


def test_the_lag_spread_starts_at_the_prior_and_shrinks() -> None:
    est = LagEstimator(probe_s=0.02, prior_s=0.03)
    assert est.spread == pytest.approx(0.03)
    before = est.spread
    for _ in range(5):
        est.update(est.applied, parabola(est.applied, 0.04, 4000.0))
        assert est.spread < before
        before = est.spread
    restored = LagEstimator(probe_s=0.02, prior_s=0.03)
    restored.restore(est.state())
    assert restored.spread == est.spread
