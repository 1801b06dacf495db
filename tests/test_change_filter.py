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


def test_defaults_and_one_update_by_hand() -> None:
    f = ChangeAwareFilter(0.4)
    assert (f.initial, f.initial_spread, f.gate_sigma, f.min_var) == (0.4, 0.1, 4.0, 0.005**2)
    assert (f.change_threshold, f.steady_threshold) == (6.0, 3.0)
    assert (f.estimate, f.spread, f.count, f.evidence) == (0.4, 0.1, 0, 0.0)
    assert f.changing is False and f.last_gated is False
    f.update(0.45, 0.0004)
    # both models from the prior spread 0.1; the tracking one adds 0.003^2 per event
    var0 = 0.1 * 0.1
    g_avg = var0 / (var0 + 0.0004)
    prior = var0 + 0.003 * 0.003
    g_track = prior / (prior + 0.0004)
    s = f.state()
    assert (s["average_bar"], s["average_var"]) == (0.4 + g_avg * 0.05, (1.0 - g_avg) * var0)
    assert (s["track_bar"], s["track_var"]) == (0.4 + g_track * 0.05, (1.0 - g_track) * prior)
    assert f.last_gated is False and f.initial == 0.4


def test_the_evidence_of_one_observation_by_hand() -> None:
    # l = -(log S + v^2 / S) / 2 with S = P + q + R for each model; the first test adds
    # l_T - l_A (clipped to +-1) to a statistic that starts at 0
    q = 0.05 * 0.05
    f = ChangeAwareFilter(0.4, initial_spread=0.1, process_noise=0.05)
    f.update(0.7, 0.0004)
    s_avg, s_track = 0.01 + 0.0004, 0.01 + q + 0.0004
    l_avg = -0.5 * (math.log(s_avg) + 0.09 / s_avg)
    l_track = -0.5 * (math.log(s_track) + 0.09 / s_track)
    assert 0.0 < l_track - l_avg < MAX_EVIDENCE
    assert f.evidence == pytest.approx(l_track - l_avg, rel=1e-12)
    assert f.changing is False


def test_threshold_validation_edges() -> None:
    assert ChangeAwareFilter(0.4, change_threshold=0.5).change_threshold == 0.5
    assert ChangeAwareFilter(0.4, steady_threshold=0.5).steady_threshold == 0.5
    for kw in ({"steady_threshold": 0.0}, {"change_threshold": -1.0}):
        with pytest.raises(ValueError, match="thresholds"):
            ChangeAwareFilter(0.4, **kw)


def _state(
    *,
    changing: int,
    average: tuple[float, float] = (0.5, 0.001),
    track: tuple[float, float] = (0.6, 0.001),
    count: int = 10,
    evidence: float = 0.0,
    stale: float = 0.0,
) -> dict[str, float]:
    """A state as state() writes it: estimate and var are those of the model in force."""
    est, var = track if changing else average
    return {
        "estimate": est,
        "count": count,
        "var": var,
        "average_bar": average[0],
        "average_var": average[1],
        "track_bar": track[0],
        "track_var": track[1],
        "changing": changing,
        "evidence": evidence,
        "stale_evidence": stale,
    }


@pytest.mark.parametrize(
    "state",
    [
        _state(changing=1, count=17, evidence=1.25, stale=2.5),
        _state(changing=0, average=(0.0, 0.002), track=(10.0, 0.003), evidence=0.75, stale=0.5),
        _state(changing=1, average=(10.0, 0.002), track=(0.0, 0.003), count=0),
    ],
)
def test_every_field_of_a_state_survives_a_round_trip(state: dict[str, float]) -> None:
    f = ChangeAwareFilter(0.4, 0.15, 0.003)
    f.restore(dict(state))
    assert f.state() == state
    assert f.changing is bool(state["changing"]) and f.last_gated is False


def test_changing_saved_as_a_float_restores() -> None:
    for changing in (0.0, 1.0):
        state = _state(changing=int(changing))
        state["changing"] = changing
        f = ChangeAwareFilter(0.4)
        f.restore(state)
        assert f.changing is bool(changing)


@pytest.mark.parametrize(
    "key,value",
    [("var", 0.0), ("average_bar", -0.001), ("track_bar", 10.001), ("track_var", math.inf)],
)
def test_restore_refuses_more_states(key: str, value: float) -> None:
    state = _state(changing=0)
    state[key] = value
    with pytest.raises(ValueError, match=f"^{key} "):
        ChangeAwareFilter(0.4).restore(state)


def test_steady_again_at_the_steady_threshold() -> None:
    # changing, T at 0.6 and A at 0.5: an observation at 0.5 is a clipped nat for A,
    # which lifts the test's 2.5 to 3.5, over the steady threshold 3 (not the change
    # threshold 6): the brake is steady again and A's estimate is in force
    f = ChangeAwareFilter(0.4)
    f.restore(_state(changing=1, evidence=2.5))
    f.update(0.5, 0.0004)
    assert f.changing is False and f.last_gated is False
    assert f.estimate == f.state()["average_bar"]
    assert f.state()["changing"] == 0 and f.evidence == 0.0
    g = ChangeAwareFilter(0.4)
    g.restore(_state(changing=1, evidence=1.5))
    g.update(0.5, 0.0004)
    assert g.changing is True and g.evidence == 2.5


def test_a_change_at_the_change_threshold() -> None:
    # steady: an observation at T's 0.6 is a clipped nat for T; 3.5 + 1 stays under the
    # change threshold 6 (the steady threshold 3 is for going back), 5.5 + 1 is over it
    f = ChangeAwareFilter(0.4)
    f.restore(_state(changing=0, evidence=3.5))
    f.update(0.6, 0.0004)
    assert f.changing is False and f.evidence == 4.5
    g = ChangeAwareFilter(0.4)
    g.restore(_state(changing=0, evidence=5.5))
    g.update(0.6, 0.0004)
    s = g.state()
    assert g.changing is True and s["changing"] == 1
    assert (s["average_bar"], s["average_var"]) == (s["track_bar"], s["track_var"])
    assert (s["evidence"], s["stale_evidence"]) == (0.0, 0.0)


def test_a_stale_average_restarts_from_the_tracking_model_and_stays_changing() -> None:
    # changing, an observation at T's 0.6: the steady test gains nothing, the stale test
    # a clipped nat; 5.5 + 1 is over the change threshold: A restarts from T
    f = ChangeAwareFilter(0.4)
    f.restore(_state(changing=1, stale=5.5))
    f.update(0.6, 0.0004)
    s = f.state()
    assert f.changing is True and s["changing"] == 1
    assert (s["average_bar"], s["average_var"]) == (s["track_bar"], s["track_var"])
    assert (s["evidence"], s["stale_evidence"]) == (0.0, 0.0)
    g = ChangeAwareFilter(0.4)
    g.restore(_state(changing=1, stale=4.5))
    g.update(0.6, 0.0004)
    assert g.changing is True and g.state()["stale_evidence"] == 5.5
    assert g.state()["average_bar"] != g.state()["track_bar"]


def test_the_gate_is_gate_sigma_squared_times_the_predicted_variance() -> None:
    # changing: the tracking model's P + q + R = 0.01 + 0.01 + 0.01 = 0.03; at 4 sigma
    # an innovation of 0.6 (0.36 < 0.48) is applied and one of 0.75 (0.5625) gated
    def changed() -> ChangeAwareFilter:
        f = ChangeAwareFilter(0.4, process_noise=0.1)
        f.restore(_state(changing=1, track=(0.5, 0.01)))
        return f

    f = changed()
    f.update(1.1, 0.01)
    assert f.last_gated is False and f.count == 11
    g = changed()
    assert g.update(1.25, 0.01) == 0.5 and g.last_gated is True and g.count == 10


def test_the_gate_boundary_is_applied() -> None:
    # steady: A's P + R = 0.125 + 0.125 = 0.25 (no process noise); at 2 sigma an
    # innovation of exactly 1.0 is on the gate (1.0 = 4 * 0.25, exactly): applied
    f = ChangeAwareFilter(0.4, gate_sigma=2.0)
    f.restore(_state(changing=0, average=(0.5, 0.125)))
    assert f.update(1.5, 0.125) == 1.0 and f.last_gated is False


def test_the_gate_opens_from_the_fourth_observation() -> None:
    f = ChangeAwareFilter(0.4)
    f.restore(_state(changing=0, count=2))
    f.update(3.0, 0.0004)
    assert f.last_gated is False and f.count == 3
    g = ChangeAwareFilter(0.4)
    g.restore(_state(changing=0, count=3))
    assert g.update(3.0, 0.0004) == 0.5 and g.last_gated is True


def test_relearning_starts_both_models_from_the_prior_spread() -> None:
    f = ChangeAwareFilter(0.4, initial_spread=0.1, process_noise=0.003)
    for _ in range(10):
        f.update(0.45, 0.0004)
    est = f.estimate
    for _ in range(3):
        f.update(0.9, 0.0004)
    assert f.changing is True and f.last_gated is False
    var0 = 0.1 * 0.1
    g_avg = var0 / (var0 + 0.0004)
    prior = var0 + 0.003 * 0.003
    g_track = prior / (prior + 0.0004)
    s = f.state()
    assert s["average_var"] == pytest.approx((1.0 - g_avg) * var0, rel=1e-12)
    assert s["track_var"] == pytest.approx((1.0 - g_track) * prior, rel=1e-12)
    assert s["track_bar"] == pytest.approx(est + g_track * (0.9 - est), rel=1e-12)


def test_a_restore_forgets_the_outliers_before_the_save() -> None:
    # a saved filter that had just gated one outlier: the restored one gates two more
    # before it relearns, as a filter that had seen none
    a = ChangeAwareFilter(0.4)
    for _ in range(10):
        a.update(0.45, 0.0004)
    a.update(0.9, 0.0004)
    assert a.last_gated is True
    b = ChangeAwareFilter(0.4)
    b.restore(a.state())
    assert b.last_gated is False
    est = b.estimate
    assert b.update(0.9, 0.0004) == est and b.last_gated is True
    assert b.update(0.9, 0.0004) == est and b.last_gated is True
    assert b.update(0.9, 0.0004) > 0.85 and b.last_gated is False and b.changing is True
