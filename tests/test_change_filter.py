"""The change-aware filter: it averages a steady brake, tracks a changing one."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.core.change_filter import MAX_EVIDENCE, ChangeAwareFilter
from apest.core.recursive_filter import VarianceAwareFilter

pressures = st.floats(0.2, 0.8, allow_nan=False)
variances = st.floats(1e-4, 4e-3, allow_nan=False)


def _weighted_mean(prior: float, prior_var: float, obs: list[tuple[float, float]]) -> float:
    w = [1.0 / prior_var] + [1.0 / v for _, v in obs]
    x = [prior] + [p for p, _ in obs]
    return math.fsum(a * b for a, b in zip(w, x, strict=True)) / math.fsum(w)


@settings(max_examples=200, deadline=None)
@given(
    level=pressures,
    noise=st.lists(st.tuples(st.floats(-1.0, 1.0), variances), min_size=1, max_size=60),
)
def test_a_steady_brake_gets_the_precision_weighted_mean_of_all_its_observations(
    level: float, noise: list[tuple[float, float]]
) -> None:
    # observations within one standard deviation of a constant: no test finds a change,
    # and the estimate is the prior and every observation weighed by its precision
    f = ChangeAwareFilter(0.4, initial_spread=0.15, process_noise=0.003)
    obs = [(level + z * math.sqrt(v), v) for z, v in noise]
    for p, v in obs:
        f.update(p, v)
        assert not f.changing and not f.last_gated
    assert f.count == len(obs)
    assert f.estimate == pytest.approx(_weighted_mean(0.4, 0.15**2, obs), rel=1e-12, abs=1e-12)
    precision = 1.0 / 0.15**2 + math.fsum(1.0 / v for _, v in obs)
    assert f.spread == pytest.approx(1.0 / math.sqrt(precision), rel=1e-9)


def test_no_false_change_on_a_long_steady_run() -> None:
    rng = random.Random(7)
    f = ChangeAwareFilter(0.4, initial_spread=0.15, process_noise=0.003)
    for _ in range(2000):
        sigma = rng.uniform(0.01, 0.05)
        f.update(0.45 + rng.gauss(0.0, sigma), sigma * sigma)
        assert not f.changing
    assert f.estimate == pytest.approx(0.45, abs=0.002)


def test_a_drift_is_found_and_followed_then_averaged_again() -> None:
    rng = random.Random(3)
    f = ChangeAwareFilter(0.4, initial_spread=0.15, process_noise=0.003)
    fixed = VarianceAwareFilter(0.4, initial_spread=0.15, process_noise=0.0)
    sigma = 0.025
    truth = 0.45
    for _ in range(60):
        p = truth + rng.gauss(0.0, sigma)
        f.update(p, sigma**2)
        fixed.update(p, sigma**2)
    found = None
    for k in range(150):  # 0.1 bar over 150 events, as on drifting_brake
        truth += 0.1 / 150
        p = truth + rng.gauss(0.0, sigma)
        f.update(p, sigma**2)
        fixed.update(p, sigma**2)
        if f.changing and found is None:
            found = k
    assert found is not None and found < 60
    assert abs(f.estimate - truth) < 0.015 < abs(fixed.estimate - truth)
    for _ in range(200):  # steady again: back to averaging
        f.update(truth + rng.gauss(0.0, sigma), sigma**2)
    assert not f.changing
    assert abs(f.estimate - truth) < 0.005


def test_one_observation_adds_at_most_max_evidence() -> None:
    f = ChangeAwareFilter(0.4, initial_spread=0.15, process_noise=0.003, gate_sigma=100.0)
    for _ in range(20):
        f.update(0.45, 0.0004)
    f.update(0.56, 0.0004)  # 5.5 sigma, but gating is off: evidence, clipped
    assert 0.0 < f.evidence <= MAX_EVIDENCE
    assert not f.changing


def test_three_outliers_in_a_row_relearn() -> None:
    f = ChangeAwareFilter(0.4, initial_spread=0.1, process_noise=0.003)
    for _ in range(10):
        f.update(0.45, 0.0004)
    before = f.estimate
    assert f.update(0.9, 0.0004) == before and f.last_gated
    assert f.update(0.9, 0.0004) == before and f.last_gated
    after = f.update(0.9, 0.0004)
    assert not f.last_gated and f.changing
    assert after > 0.85


def test_state_restore_resumes_identically() -> None:
    rng = random.Random(11)
    obs = [(0.45 + 0.002 * k + rng.gauss(0.0, 0.02), 0.0004) for k in range(80)]
    a = ChangeAwareFilter(0.4, 0.15, 0.003)
    for p, v in obs[:50]:
        a.update(p, v)
    b = ChangeAwareFilter(0.4, 0.15, 0.003)
    b.restore(a.state())
    assert b.state() == a.state()
    for p, v in obs[50:]:
        assert b.update(p, v) == a.update(p, v)
        assert (b.spread, b.changing, b.evidence) == (a.spread, a.changing, a.evidence)


def test_a_state_of_another_filter_restores_steady() -> None:
    old = VarianceAwareFilter(0.4, 0.15, 0.002)
    for p in (0.46, 0.44, 0.47):
        old.update(p, 0.0009)
    f = ChangeAwareFilter(0.4, 0.15, 0.003)
    f.restore(old.state())  # no model of its own saved: both start from it
    assert (f.estimate, f.count, f.changing, f.evidence) == (old.estimate, 3, False, 0.0)
    assert f.spread == old.spread
    assert f.update(0.45, 0.0009) == pytest.approx(
        _weighted_mean(old.estimate, old.spread**2, [(0.45, 0.0009)]), rel=1e-12
    )


@pytest.mark.parametrize(
    "key,value",
    [
        ("var", -1.0),
        ("estimate", math.nan),
        ("average_var", 0.0),
        ("track_bar", 11.0),
        ("changing", 2),
        ("changing", 0.5),
        ("evidence", -0.1),
        ("evidence", math.inf),
    ],
)
def test_restore_refuses_a_state_no_filter_could_have(key: str, value: float) -> None:
    f = ChangeAwareFilter(0.4, 0.15, 0.003)
    f.update(0.45, 0.0004)
    state = f.state()
    state[key] = value
    g = ChangeAwareFilter(0.4, 0.15, 0.003)
    with pytest.raises(ValueError, match=key):
        g.restore(state)
    assert g.count == 0  # nothing half-restored


@settings(max_examples=200, deadline=None)
@given(
    obs=st.lists(
        st.tuples(
            st.floats(-10.0, 10.0, allow_nan=False),
            st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
        ),
        max_size=40,
    )
)
def test_never_a_non_finite_estimate(obs: list[tuple[float, float | None]]) -> None:
    f = ChangeAwareFilter(0.4, 0.15, 0.003)
    for p, v in obs:
        e = f.update(p, None if v is None or v < 0 else v)
        assert math.isfinite(e) and math.isfinite(f.spread) and f.spread > 0.0
        assert f.evidence >= 0.0


def test_thresholds_must_be_positive() -> None:
    with pytest.raises(ValueError, match="thresholds"):
        ChangeAwareFilter(0.4, change_threshold=0.0)
