"""The event fit's design (apest.core.onset_design) piece by piece, by hand: the force
lag, the deceleration, the load transfer, the columns' bookkeeping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from apest.core.onset_design import (
    CHUNK_DECAY,
    MIN_FORCE_LAG_S,
    EventDesign,
    _torque_direction,
    block_means,
    deceleration,
    first_order_lag,
    load_transfer,
    orthonormal,
)
from apest.core.params import OnsetParams


def _lag_by_hand(x: np.ndarray, dt: np.ndarray, tau: float) -> np.ndarray:
    y, out = np.zeros(x.shape[1:]), np.empty_like(x)
    for k in range(x.shape[0]):
        b = math.exp(-dt[k] / tau)
        y = b * y + (1.0 - b) * x[k]
        out[k] = y
    return out


def test_the_force_lag_is_the_recursion_over_many_chunks() -> None:
    # 3000 steps of 0.01 s through 0.02 s: a decay of 1500, so chunks cut at 600
    rng = np.random.default_rng(5)
    x = rng.uniform(0.0, 2.0, (3000, 3))
    dt = rng.uniform(0.005, 0.015, 3000)
    assert dt.sum() / 0.02 > 2 * CHUNK_DECAY
    got = first_order_lag(x, dt, 0.02)
    assert got.shape == x.shape
    assert np.allclose(got, _lag_by_hand(x, dt, 0.02), rtol=1e-9, atol=1e-12)


def test_the_force_lag_across_a_gap_longer_than_a_chunk() -> None:
    # a step of 100 s through 0.1 s (a decay of 1000, more than a chunk): the lag
    # forgets what came before and takes the input held over the gap
    x = np.array([[1.0], [2.0], [3.0], [3.0]])
    dt = np.array([0.01, 100.0, 0.01, 0.01])
    got = first_order_lag(x, dt, 0.1)
    assert np.isfinite(got).all()
    assert np.allclose(got, _lag_by_hand(x, dt, 0.1), rtol=1e-12, atol=0)


def test_the_force_lag_keeps_the_input_shape() -> None:
    dt = np.full(5, 0.01)
    one = first_order_lag(np.ones(5), dt, 0.01)
    assert one.shape == (5,)
    assert one.tolist() == pytest.approx([1 - math.exp(-k) for k in range(1, 6)], rel=1e-12)
    three = first_order_lag(np.ones((5, 2, 2)), dt, 0.01)
    assert three.shape == (5, 2, 2)
    assert np.allclose(three[:, 1, 1], one, rtol=1e-15, atol=0)


def test_the_force_lag_from_its_smallest_tau() -> None:
    x, dt = np.ones((3, 1)), np.full(3, 0.001)
    assert first_order_lag(x, dt, MIN_FORCE_LAG_S / 2) is x  # no lag below the minimum
    at = first_order_lag(x, dt, MIN_FORCE_LAG_S)
    assert at[0, 0] == pytest.approx(1.0 - math.exp(-2.0), rel=1e-12)


def test_the_deceleration_by_hand_at_the_ends() -> None:
    # 4 blocks of 0.1 s, half = 2: block 0 differs 0 and 2, block 1 0 and 3, block 3
    # 1 and 3; a speed that does not fall evenly shows which blocks are taken
    v = np.array([36.0, 35.0, 33.0, 30.0])
    got = deceleration(v, 0.1, half=2)
    kmh = 1.0 / 3.6
    expected = [3.0 * kmh / 0.2, 6.0 * kmh / 0.3, 6.0 * kmh / 0.3, 5.0 * kmh / 0.2]
    assert got.tolist() == pytest.approx(expected, rel=1e-12)
    # two blocks: one block apart either way; one block: no difference at all
    assert deceleration(np.array([36.0, 35.64]), 0.1).tolist() == pytest.approx([1.0, 1.0])
    assert deceleration(np.array([36.0]), 0.1).tolist() == [0.0]


def test_the_load_transfer_by_hand() -> None:
    g = 9.80665
    got = load_transfer([1, 2, 3, 1], 0.3, 0.4).tolist()
    front, rear = 0.3 / (g * 0.4), -0.3 / (g * 0.6)
    assert got == [front, rear, rear, front]


def _design() -> EventDesign:
    t = np.asarray(np.arange(400) * 0.01, dtype=np.float64)
    p = np.clip(t - 3.0, 0.0, None)[None, :]
    v = 50.0 - np.vstack([np.zeros(400), 0.5 * np.clip(p[0] - 0.4, 0.0, None)])
    return EventDesign(t, v, p, [1], OnsetParams(method="fit"), None, None, None)


def test_columns_joined_keeps_the_layout() -> None:
    cols = _design().columns([0], np.array([[0.2, 0.4, 0.6]]))
    one = cols.at(0)  # D x 3: one wheel's three candidates
    both = one.joined(one)
    assert (both.ns, both.ng) == (one.ns, one.ng)
    assert both.entries.shape == (one.entries.shape[0], 6)
    assert np.array_equal(both.slip[:, 3:], one.slip)
    assert np.array_equal(both.brake_r0[:3], one.brake_r0)


def test_shifted_replaces_one_wheels_pressures_only() -> None:
    des = _design()
    before = des.pressures.copy()
    row = np.linspace(0.0, 5.0, 400)
    out = des.shifted(0, row)
    assert out.shape == before.shape
    assert np.array_equal(out[:, 0], row[des.b0 * des.m : des.nb * des.m])
    assert np.array_equal(des.pressures, before)  # a copy: the design is unchanged


def test_block_means_along_the_last_axis() -> None:
    assert block_means(np.arange(10.0), 4).tolist() == [1.5, 5.5]
    x = np.arange(24.0).reshape(2, 3, 4)
    assert block_means(x, 2).tolist() == [[[0.5, 2.5], [4.5, 6.5], [8.5, 10.5]],
                                          [[12.5, 14.5], [16.5, 18.5], [20.5, 22.5]]]  # fmt: skip


def _spans(q: np.ndarray, a: np.ndarray) -> bool:
    return bool(np.allclose(q @ (q.T @ a), a, rtol=0, atol=1e-9 * np.abs(a).max()))


def test_orthonormal_drops_dependent_and_zero_columns_only() -> None:
    a = np.array([[1.0, 2.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.5], [1.0, 2.0, 0.0, 0.25]])
    q = orthonormal(a)  # the second repeats the first, the third is 0
    assert q.shape == (3, 2)
    assert np.allclose(q.T @ q, np.eye(2), rtol=0, atol=1e-12) and _spans(q, a)
    # a column of norm below 1 is a column like any other
    small = np.array([[0.5, 0.0], [0.0, 0.1], [0.0, 0.0]])
    assert orthonormal(small).shape == (3, 2)
    # dependent to 1e-13 of its norm at a scale of 1e3: dropped (relative to the norm)
    big = 1e3 * np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0 + 1e-13]])
    assert orthonormal(big).shape == (3, 1)


def test_the_torque_direction_by_hand_and_when_there_is_none() -> None:
    got = _torque_direction(np.array([False, True]), np.array([1.0, 3.0]))
    assert got is not None
    h = math.sqrt(0.5)
    assert got[0].tolist() == pytest.approx([-h, h]) and got[1].tolist() == pytest.approx([-h, h])
    # every wheel driven (no direction), a torque constant or 0, or one that varies by
    # less than 1e-9 of its size: no torque column
    assert _torque_direction(np.array([True, True]), np.array([1.0, 3.0])) is None
    assert _torque_direction(np.array([False, True]), np.array([0.0, 0.0])) is None
    assert _torque_direction(np.array([False, True]), np.array([2.0, 2.0])) is None
    assert _torque_direction(np.array([False, True]), np.array([1e6, 1e6 + 1e-4])) is None


def test_the_design_keeps_its_params_and_the_columns_their_layout() -> None:
    des = _design()
    assert des.params == OnsetParams(method="fit")
    cols = des.columns([0], np.array([[0.2, 0.4, 0.6]]))
    for sub in (cols.at(0), cols.candidates([0, 2])):
        assert (sub.ns, sub.ng) == (cols.ns, cols.ng) == (des.ns, des.ng)


def _design_with(p: np.ndarray, **kw: object) -> EventDesign:
    t = np.asarray(np.arange(400) * 0.01, dtype=np.float64)
    v = 50.0 - np.vstack([np.zeros(400), 0.5 * np.clip(p[0] - 0.4, 0.0, None)])
    return EventDesign(t, v, p, [1], OnsetParams(method="fit"), None, None, None, **kw)  # type: ignore[arg-type]


def test_the_hinges_open_from_the_first_block_with_pressure() -> None:
    t = np.arange(400) * 0.01
    des = _design_with(np.clip(t - 3.0, 0.0, None)[None, :])
    first = int(np.flatnonzero(np.clip(t - 3.0, 0.0, None) > 0.0)[0])  # sample 301
    assert des.b0 == first // des.m > 0
    assert des.on == des.nb - des.b0 and des.pressures.shape == (des.on * des.m, 1)
    # no pressure at all: every block could open
    none = _design_with(np.zeros((1, 400)))
    assert (none.b0, none.on) == (0, none.nb)


def test_the_force_lags_are_kept_as_floats() -> None:
    t = np.arange(400) * 0.01
    p = np.clip(t - 3.0, 0.0, None)[None, :]
    assert _design_with(p).force_lags.tolist() == [0.0]
    lags = _design_with(p, force_lags=[0])
    assert lags.force_lags.dtype == np.float64 and lags.force_lags.tolist() == [0.0]
    assert _design_with(p, force_lags=[0.05]).force_lags.tolist() == [0.05]


def test_the_force_lag_runs_over_each_samples_own_step() -> None:
    # jittered sample times: sample_dt is each hinge sample's step, the first one's
    # being the step before it, or the second's when the event starts with pressure
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.008, 0.012, 400))
    ramp = np.clip(t - t[0] - 3.0, 0.0, None)[None, :]
    v = 50.0 - np.vstack([np.zeros(400), 0.5 * np.clip(ramp[0] - 0.4, 0.0, None)])
    dt = np.diff(t)
    late = EventDesign(t, v, ramp, [1], OnsetParams(method="fit"), None, None, None)
    start = late.b0 * late.m
    assert start > 0 and late.sample_dt.tolist() == dt[start - 1 : late.nb * late.m - 1].tolist()
    early = EventDesign(t, v, ramp + 0.1, [1], OnsetParams(method="fit"), None, None, None)
    assert early.b0 == 0
    assert early.sample_dt.tolist() == [dt[0], *dt[: early.nb * early.m - 1].tolist()]
    for des in (late, early):
        assert des.sample_dt.shape == (des.on * des.m,)
        lagged = des.columns([0], np.array([[0.2, 0.5]]), force_lags=[0.05])
        assert np.isfinite(lagged.entries).all()


def test_the_columns_take_the_force_lag_from_its_smallest_tau() -> None:
    des = _design()
    thetas = np.array([[0.2, 0.4]])
    plain = des.columns([0], thetas).entries
    assert np.array_equal(des.columns([0], thetas, force_lags=[0.0]).entries, plain)
    below = des.columns([0], thetas, force_lags=[MIN_FORCE_LAG_S * 0.99]).entries
    assert np.array_equal(below, plain)
    at = des.columns([0], thetas, force_lags=[MIN_FORCE_LAG_S]).entries
    assert np.isfinite(at).all() and not np.array_equal(at, plain)
    # a longer lag moves the columns further
    longer = des.columns([0], thetas, force_lags=[0.05]).entries
    assert np.abs(longer - plain).max() > np.abs(at - plain).max() > 0.0


def test_the_columns_take_the_pressures_given() -> None:
    des = _design()
    thetas = np.array([[0.2, 0.4]])
    plain = des.columns([0], thetas).entries
    same = des.columns([0], thetas, pressures=des.pressures.copy()).entries
    assert np.array_equal(same, plain)
    doubled = des.columns([0], thetas, pressures=2.0 * des.pressures).entries
    assert not np.array_equal(doubled, plain)
