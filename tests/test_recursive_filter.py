"""The ch. 8 recursive filter: closed form, bounds, spread, persistence."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.core.recursive_filter import RecursiveFilter, VarianceAwareFilter

pressures = st.floats(0.0, 2.0, allow_nan=False)
gains = st.floats(0.01, 1.0, allow_nan=False)


def test_hand_computed() -> None:
    f = RecursiveFilter(initial=0.4, kd=0.5, initial_spread=0.07)
    assert (f.estimate, f.count, f.spread) == (0.4, 0, 0.07)
    assert f.update(0.6) == pytest.approx(0.5)
    assert f.spread == 0.07  # the initial spread until two observations exist
    assert f.update(0.6) == pytest.approx(0.55)
    # innovation 0.1 -> var = 0.5 * 0.1^2; spread = sqrt(0.5 / 1.5 * var)
    assert f.spread == pytest.approx(math.sqrt(0.5 / 1.5 * 0.005))
    assert f.count == 2


@settings(max_examples=100, deadline=None)
@given(p0=pressures, kd=gains, obs=st.lists(pressures, max_size=40))
def test_closed_form_equals_recursion(p0: float, kd: float, obs: list[float]) -> None:
    f = RecursiveFilter(p0, kd)
    for p in obs:
        f.update(p)
    n = len(obs)
    closed = (1 - kd) ** n * p0 + sum(
        kd * (1 - kd) ** (n - i) * p for i, p in enumerate(obs, start=1)
    )
    assert f.estimate == pytest.approx(closed, abs=1e-9)
    assert f.count == n


@settings(max_examples=100, deadline=None)
@given(p0=pressures, kd=gains, obs=st.lists(pressures, min_size=1, max_size=40))
def test_estimate_stays_inside_the_observations(p0: float, kd: float, obs: list[float]) -> None:
    f = RecursiveFilter(p0, kd)
    lo, hi = min(p0, *obs), max(p0, *obs)
    for p in obs:
        e = f.update(p)
        assert lo - 1e-12 <= e <= hi + 1e-12
        assert f.spread >= 0.0
        assert math.isfinite(f.spread)


def test_kd_one_takes_the_latest_observation() -> None:
    f = RecursiveFilter(0.4, 1.0)
    assert [f.update(p) for p in (0.3, 0.7, 0.5)] == [0.3, 0.7, 0.5]


def test_spread_shrinks_for_consistent_and_grows_for_scattered_observations() -> None:
    calm = RecursiveFilter(0.4, 0.2)
    for _ in range(100):
        calm.update(0.45)
    assert calm.spread < 1e-6
    assert calm.estimate == pytest.approx(0.45, abs=1e-6)
    noisy = RecursiveFilter(0.45, 0.2)
    for i in range(100):
        noisy.update(0.45 + (0.1 if i % 2 else -0.1))
    # the innovations are about +-0.1: spread about sqrt(kd / (2 - kd)) * 0.1
    assert noisy.spread == pytest.approx(math.sqrt(0.2 / 1.8) * 0.1, rel=0.25)
    assert noisy.spread > calm.spread


def test_state_restore_resumes_identically() -> None:
    obs = [0.41, 0.5, 0.38, 0.47, 0.44, 0.52]
    a = RecursiveFilter(0.4, 0.2, 0.1)
    for p in obs[:3]:
        a.update(p)
    state = a.state()
    assert set(state) == {"estimate", "count", "var"}
    b = RecursiveFilter(0.4, 0.2, 0.1)
    b.restore(dict(state))
    assert (b.estimate, b.count, b.spread) == (a.estimate, a.count, a.spread)
    for p in obs[3:]:
        assert a.update(p) == b.update(p)
        assert a.spread == b.spread


@pytest.mark.parametrize("kd", [0.0, -0.1, 1.0001])
def test_bad_gain(kd: float) -> None:
    with pytest.raises(ValueError, match="kd must be in"):
        RecursiveFilter(0.4, kd)


def test_defaults_and_attributes() -> None:
    f = RecursiveFilter(0.4, 0.5)
    assert (f.initial, f.kd, f.initial_spread, f.spread) == (0.4, 0.5, 0.1, 0.1)
    assert f.last_gated is False
    f.update(0.6)
    assert f.initial == 0.4  # the initial guess stays known after observations


def test_a_state_after_one_observation_has_var_0_and_restores() -> None:
    # the fixed-gain filter starts its variance at 0 and the first observation leaves
    # it there: a saved state with var 0 is one this filter writes
    a = RecursiveFilter(0.4, 0.5)
    a.update(0.6)
    assert a.state() == {"estimate": 0.5, "count": 1, "var": 0.0}
    b = RecursiveFilter(0.4, 0.5)
    b.restore(a.state())
    assert (b.estimate, b.count, b.spread) == (0.5, 1, 0.1)
    assert b.update(0.7) == a.update(0.7) and b.spread == a.spread


@pytest.mark.parametrize("estimate", [0.0, 10.0])
@pytest.mark.parametrize("count", [0, 5, 5.0])
def test_restore_accepts_the_ends_of_the_ranges(estimate: float, count: float) -> None:
    f = RecursiveFilter(0.4, 0.5)
    f.restore({"estimate": estimate, "count": count, "var": 0.0})
    assert (f.estimate, f.count) == (estimate, int(count))
    assert type(f.count) is int


@pytest.mark.parametrize(
    "key,value",
    [
        ("estimate", -0.001),
        ("estimate", 10.001),
        ("estimate", 10.5),
        ("estimate", 11.0),
        ("estimate", math.nan),
        ("estimate", math.inf),
        ("count", -1),
        ("count", 1.5),
        ("count", -1.5),
        ("count", True),
        ("var", -1e-9),
        ("var", math.inf),
        ("var", math.nan),
    ],
)
def test_restore_refuses_a_state_no_filter_could_have(key: str, value: float) -> None:
    state = {"estimate": 0.45, "count": 3, "var": 0.001}
    state[key] = value
    f = RecursiveFilter(0.4, 0.5)
    with pytest.raises(ValueError, match=f"^{key} "):
        f.restore(state)
    assert (f.estimate, f.count) == (0.4, 0)  # nothing half-restored


# -- the variance-aware filter ----------------------------------------------------------


def test_variance_aware_defaults() -> None:
    f = VarianceAwareFilter(0.4)
    assert (f.initial, f.initial_spread, f.gate_sigma) == (0.4, 0.1, 4.0)
    assert f.q == 0.002 * 0.002 and f.min_var == 0.005 * 0.005
    assert (f.estimate, f.count, f.spread, f.p) == (0.4, 0, 0.1, 0.1 * 0.1)
    assert f.last_gated is False


def test_variance_aware_hand_computed() -> None:
    f = VarianceAwareFilter(0.4, initial_spread=0.1, process_noise=0.02)
    assert f.q == 0.02 * 0.02
    prior = 0.1 * 0.1 + 0.02 * 0.02
    gain = prior / (prior + 0.0025)
    assert f.update(0.5, var=0.0025) == 0.4 + gain * (0.5 - 0.4)
    assert f.p == (1.0 - gain) * prior
    assert f.spread == math.sqrt((1.0 - gain) * prior)
    assert (f.count, f.last_gated) == (1, False)
    assert f.initial == 0.4


@pytest.mark.parametrize("var", [None, math.nan, math.inf, 1e-6, 0.0])
def test_variance_aware_observation_variance_is_at_least_min_var(var: float | None) -> None:
    # no variance, an unusable one or one below min_std^2: the observation weighs as
    # one of min_std
    f = VarianceAwareFilter(0.4, initial_spread=0.1, process_noise=0.0, min_std=0.01)
    gain = 0.01 / (0.01 + 0.0001)
    assert f.update(0.5, var=var) == pytest.approx(0.4 + gain * 0.1, rel=1e-15)
    assert f.p == pytest.approx((1.0 - gain) * 0.01, rel=1e-15)


def _restored(count: int, gate_sigma: float = 2.0) -> VarianceAwareFilter:
    f = VarianceAwareFilter(0.4, initial_spread=0.1, process_noise=0.0, gate_sigma=gate_sigma)
    f.restore({"estimate": 0.5, "count": count, "var": 0.125})
    return f


def test_variance_aware_gate_boundary() -> None:
    # p + q + r = 0.125 + 0 + 0.125 = 0.25; 2 sigma: an innovation of exactly 1.0 is on
    # the gate (v^2 = 4 * 0.25, exactly) and applied, a hair more is gated
    f = _restored(3)
    assert f.update(1.5, var=0.125) == 1.0 and f.last_gated is False
    assert (f.count, f.p) == (4, 0.0625)
    g = _restored(3)
    assert g.update(1.5 + 1e-9, var=0.125) == 0.5 and g.last_gated is True
    assert (g.count, g.p) == (3, 0.125)  # a gated observation changes nothing
    h = _restored(3)
    assert h.update(1.5 - 1e-9, var=0.125) == pytest.approx(1.0) and h.last_gated is False


def test_variance_aware_gate_opens_from_the_fourth_observation() -> None:
    f = _restored(2)
    assert f.update(3.5, var=0.125) == 2.0 and f.last_gated is False  # 3rd: no gate
    f = _restored(3)
    assert f.update(3.5, var=0.125) == 0.5 and f.last_gated is True  # 4th: gated


def test_variance_aware_gate_counts_the_process_noise() -> None:
    # q = 0.25^2 in the predicted variance: 0.125 + 0.0625 + 0.125 = 0.3125, 2 sigma:
    # an innovation of 1.1 (1.21 < 1.25) is applied, 1.15 (1.3225) gated
    f = VarianceAwareFilter(0.4, initial_spread=0.1, process_noise=0.25, gate_sigma=2.0)
    f.restore({"estimate": 0.5, "count": 3, "var": 0.125})
    f.update(1.6, var=0.125)
    assert f.last_gated is False
    g = VarianceAwareFilter(0.4, initial_spread=0.1, process_noise=0.25, gate_sigma=2.0)
    g.restore({"estimate": 0.5, "count": 3, "var": 0.125})
    g.update(1.65, var=0.125)
    assert g.last_gated is True
    # 3 sigma: the gate is sigma^2 = 9 times the variance, 1.5 (2.25 < 2.8125) applied
    k = VarianceAwareFilter(0.4, initial_spread=0.1, process_noise=0.25, gate_sigma=3.0)
    k.restore({"estimate": 0.5, "count": 3, "var": 0.125})
    k.update(2.0, var=0.125)
    assert k.last_gated is False
    k = VarianceAwareFilter(0.4, initial_spread=0.1, process_noise=0.25, gate_sigma=3.0)
    k.restore({"estimate": 0.5, "count": 3, "var": 0.125})
    k.update(2.2, var=0.125)  # 2.89 > 2.8125
    assert k.last_gated is True


def test_variance_aware_three_outliers_in_a_row_relearn_from_the_prior_spread() -> None:
    f = _restored(5)
    assert f.update(3.0, var=0.125) == 0.5 and f.last_gated is True
    assert f.update(1.0, var=0.125) != 0.5 and f.last_gated is False  # not an outlier
    est, p = f.estimate, f.p
    assert f.update(5.0, var=0.125) == est and f.last_gated is True  # one
    assert f.update(5.0, var=0.125) == est and f.last_gated is True  # two
    assert f.count == 6
    # three: the brake changed, the prior spread replaces p (no process noise here)
    gain = 0.01 / (0.01 + 0.125)
    assert f.update(5.0, var=0.125) == est + gain * (5.0 - est) and f.last_gated is False
    assert f.p == pytest.approx((1.0 - gain) * 0.01, rel=1e-12) and f.p != p
    assert f.count == 7
    # and the count of outliers starts again: the next one is gated
    assert f.update(9.0, var=0.0004) == f.estimate and f.last_gated is True


def test_variance_aware_state_restore_resumes_identically() -> None:
    obs = [(0.41, 0.001), (0.5, 0.002), (0.38, None), (0.47, 0.0005), (0.9, 0.0004)]
    obs += [(0.44, 0.001), (0.52, 0.003)]
    a = VarianceAwareFilter(0.4, 0.15, 0.01)
    for p, v in obs[:4]:
        a.update(p, v)
    a.update(*obs[4])
    assert a.last_gated is True
    state = a.state()
    assert state == {"estimate": a.estimate, "count": 4, "var": a.p}
    b = VarianceAwareFilter(0.4, 0.15, 0.01)
    b.restore(dict(state))
    assert (b.estimate, b.count, b.p, b.spread) == (a.estimate, a.count, a.p, a.spread)
    for p, v in obs[5:]:
        assert a.update(p, v) == b.update(p, v)
        assert a.spread == b.spread


@pytest.mark.parametrize("var", [0.0, -0.01, math.inf])
def test_variance_aware_restore_refuses_a_variance_it_cannot_have(var: float) -> None:
    f = VarianceAwareFilter(0.4)
    with pytest.raises(ValueError, match=r"^var "):
        f.restore({"estimate": 0.45, "count": 3, "var": var})
    assert (f.estimate, f.count, f.p) == (0.4, 0, 0.1 * 0.1)


def test_variance_aware_restored_filter_relearns_at_the_third_outlier() -> None:
    # restored past the fourth observation, the gate is open at once: the first two
    # outliers are gated and the third relearns, as in a filter that ran there
    f = _restored(5)
    assert f.update(3.0, var=0.125) == 0.5 and f.last_gated is True
    assert f.update(3.0, var=0.125) == 0.5 and f.last_gated is True
    assert f.update(3.0, var=0.125) > 0.5 and f.last_gated is False
