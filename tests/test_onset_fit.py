"""The joint slip hinge fit (apest.core.onset_fit): its scores are least squares.

The fit scores candidates through a compressed form of the normal equations
(reduced columns, the other wheels eliminated: apest.core.onset_design and
onset_scores); these tests check it against a plain least-squares solve of the
full design built straight from the model of docs/method.md 2.1, the whole fit
against a slow reference that scores every candidate that way
(tests/onset_reference.py) on generated events, and the fit's outcome on a
synthetic event with known onsets.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from onset_reference import dense_window, reference_fit

from apest.core.dequantize import dequantize_rows
from apest.core.onset_design import MIN_FORCE_LAG_S, EventDesign, first_order_lag, load_transfer
from apest.core.onset_fit import WheelFit, _left_out, fit_event, fit_steps
from apest.core.onset_scores import eliminate, full_fit, profile, whiten
from apest.core.params import OnsetParams

APP = np.array([0.40, 0.45, 0.35, 0.50])  # true application pressures, bar
DRIVEN = np.array([False, False, True, True])


def _event(
    seed: int = 1,
    braked: tuple[int, ...] = (0, 1, 2, 3),
    noise: float = 0.01,
    peak: float = 1.3,
    app: np.ndarray = APP,
) -> dict[str, np.ndarray]:
    """3 s of coasting, then a 1 bar/s ramp on the braked wheels: speeds follow the model
    (application pressures ``app``)."""
    rng = np.random.default_rng(seed)
    dt = 0.01
    n_t = int((3.0 + peak) / dt)
    t = 1_700_000_000.0 + np.arange(n_t) * dt + rng.uniform(-1e-4, 1e-4, n_t)
    ramp = np.clip(t - t[0] - 3.0, 0.0, None)
    p = np.zeros((4, n_t))
    for j in braked:
        p[j] = np.floor(ramp / 0.05) * 0.05  # truncated to a 0.05 bar step
    hinge = np.clip(np.where(p > 0, ramp[None, :], 0.0) - app[:, None], 0.0, None)
    hinge[[j for j in range(4) if j not in braked]] = 0.0
    slope = 0.5 + 0.2 * np.sin(0.7 * (t - t[0]))
    torque = -300.0 - 100.0 * np.cos(0.5 * (t - t[0]))
    decel = 0.15 + 0.02 * slope + 0.0002 * torque + 2.4 * hinge.sum(axis=0) / 4  # m/s^2
    body = 60.0 - 3.6 * np.cumsum(decel * np.diff(t, prepend=t[0]))
    slip = 0.5 * hinge + 0.0005 * DRIVEN[:, None] * torque[None, :]
    speeds = body[None, :] - slip + noise * rng.standard_normal((4, n_t))
    return {"t": t, "v": speeds, "p": p, "slope": slope, "torque": torque}


def _dense_ss(
    des: EventDesign,
    ev: dict[str, np.ndarray],
    p_hat: np.ndarray,
    theta: np.ndarray,
    params: OnsetParams,
) -> float:
    """SS of the full design at ``theta`` (one per braked wheel), by np.linalg.lstsq."""
    m, wb, n = params.downsample, params.body_weight, 4
    t, v = ev["t"][: p_hat.shape[1]], ev["v"][:, : p_hat.shape[1]]
    nb = t.size // m

    def bm(x: np.ndarray) -> np.ndarray:
        means: np.ndarray = x[..., : nb * m].reshape(*x.shape[:-1], nb, m).mean(axis=-1)
        return means

    dt = np.diff(t, prepend=t[0])
    vbar_full = v.mean(axis=0)
    y, vbar = bm(v - vbar_full), bm(vbar_full)
    torque, slope = ev["torque"][: t.size], ev["slope"][: t.size]
    rel_cols = [np.outer(np.eye(n)[j], np.ones(nb)) for j in range(n)]
    d = DRIVEN - DRIVEN.mean()
    rel_cols.append(np.outer(d, bm(torque)))
    body_cols = [np.ones(nb), bm(t - t[0]), bm(np.cumsum(torque * dt)), bm(np.cumsum(slope * dt))]
    cols = [np.concatenate([c.ravel(), np.zeros(nb)]) for c in rel_cols]
    cols += [np.concatenate([np.zeros(n * nb), wb * c]) for c in body_cols]
    contrast = 1.0 / n - np.eye(n)
    integ = np.zeros(nb)
    braked = [j for j in range(n) if p_hat[j].any()]
    for k, th in zip(braked, theta, strict=True):
        h = np.maximum(p_hat[k] - th, 0.0)
        hb = bm(h) * vbar
        cols.append(np.concatenate([np.outer(contrast[:, k], hb).ravel(), -wb * hb / n]))
        integ += bm(np.cumsum(h * dt))
    cols.append(np.concatenate([np.zeros(n * nb), -wb * integ]))
    x = np.stack(cols, axis=1)
    x /= np.linalg.norm(x, axis=0)
    target = np.concatenate([y.ravel(), wb * vbar])
    coef, *_ = np.linalg.lstsq(x, target, rcond=None)
    r = target - x @ coef
    return float(r @ r)


def _design(params: OnsetParams, ev: dict[str, np.ndarray]) -> tuple[EventDesign, np.ndarray]:
    end = int(np.flatnonzero(ev["p"].max(axis=0) >= params.p_hi_bar)[0])
    p_hat = dequantize_rows(ev["t"], ev["p"])[:, :end]
    des = EventDesign(
        ev["t"][:end],
        ev["v"][:, :end],
        p_hat,
        [0, 1, 2, 3],
        params,
        ev["torque"][:end],
        DRIVEN,
        ev["slope"][:end],
    )
    return des, p_hat


def test_profile_scores_are_the_least_squares_of_the_full_design() -> None:
    params = OnsetParams(method="fit")
    ev = _event()
    des, p_hat = _design(params, ev)
    theta = np.array([0.41, 0.44, 0.36, 0.49])
    cols = des.columns([0, 1, 2, 3], theta[:, None]).candidates(0)  # each wheel at its theta
    pos = 2
    grid = np.array([0.30, 0.34, 0.35, 0.37, 0.42])
    ss = profile(des.columns([pos], grid[None, :]).at(0), eliminate(des, cols, pos))
    for th, s in zip(grid, ss, strict=True):
        at = theta.copy()
        at[pos] = th
        dense = _dense_ss(des, ev, p_hat, at, params)
        assert s == pytest.approx(dense, rel=1e-9)
    # and with every theta given (the start and the final fit)
    ss_all, coef = full_fit(des, des.columns([0, 1, 2, 3], theta[:, None]))
    assert ss_all[0] == pytest.approx(_dense_ss(des, ev, p_hat, theta, params), rel=1e-9)
    assert np.all(coef[0] > 0)


def test_a_wheel_left_out_is_the_fit_without_its_brake() -> None:
    params = OnsetParams(method="fit")
    ev = _event()
    des, p_hat = _design(params, ev)
    theta = np.array([0.41, 0.44, 0.36, 0.49])
    cols = des.columns([0, 1, 2, 3], theta[:, None]).candidates(0)
    ss, coef = full_fit(des, _left_out(cols))  # trial 1 + 2: wheel 2 left out
    p_without = p_hat.copy()
    p_without[2] = 0.0  # no hinge: no slip and no share of the brake column
    kept = theta[[0, 1, 3]]
    assert ss[3] == pytest.approx(_dense_ss(des, ev, p_without, kept, params), rel=1e-9)
    assert coef[3, 2] == pytest.approx(0.0, abs=1e-6)
    assert ss[0] == pytest.approx(_dense_ss(des, ev, p_hat, theta, params), rel=1e-9)


def test_whitening_drops_what_the_other_slips_cannot_tell_apart() -> None:
    m = np.array([[4.0, 2.0, 1.0], [2.0, 5.0, 3.0], [1.0, 3.0, 6.0]])
    w = whiten(m)
    assert np.allclose(w.T @ w, np.linalg.inv(m))
    singular = np.array([[1.0, 1.0], [1.0, 1.0]])  # two identical slips: only their sum is seen
    w = whiten(singular)
    assert np.allclose(w.T @ w, np.linalg.pinv(singular))


def test_fit_finds_the_application_pressures() -> None:
    params = OnsetParams(method="fit")
    ev = _event(noise=0.003)
    fits = fit_event(
        ev["t"], ev["v"], ev["p"], np.ones(4, bool), np.full(4, 0.4), params,
        ev["torque"], DRIVEN, ev["slope"],
    )  # fmt: skip
    for f, app in zip(fits, APP, strict=True):
        assert isinstance(f, WheelFit)
        assert f.ok, f.why
        assert abs(f.theta - app) < 0.01
        assert 0.0 < f.variance < 1e-3
        assert f.gain > 0


def test_only_the_braked_wheels_are_fitted_and_the_result_is_deterministic() -> None:
    params = OnsetParams(method="fit")
    ev = _event(braked=(1,), noise=0.003)
    braked = np.array([False, True, False, False])
    args = (ev["t"], ev["v"], ev["p"], braked, np.full(4, 0.4), params)
    kw: dict[str, Any] = {"torque": ev["torque"], "driven": DRIVEN, "slope": ev["slope"]}
    fits = fit_event(*args, **kw)
    assert fits[0] is None and fits[2] is None and fits[3] is None
    assert fits[1] is not None and fits[1].ok and abs(fits[1].theta - APP[1]) < 0.01
    assert fit_event(*args, **kw) == fits  # bitwise: dataclass equality of floats


def test_fits_stepped_in_turns_come_out_as_alone() -> None:
    """Two fits advanced alternately (the daemon's and a replay's could) equal each alone."""
    params = OnsetParams(method="fit")
    evs = [_event(seed=4), _event(seed=5, braked=(0, 2))]
    args = [
        (ev["t"], ev["v"], ev["p"], ev["p"].max(axis=1) > 0, np.full(4, 0.4), params,
         ev["torque"], DRIVEN, ev["slope"])
        for ev in evs
    ]  # fmt: skip
    alone = [fit_event(*a) for a in args]
    gens = [fit_steps(*a) for a in args]
    done: list[object] = [None, None]
    while any(d is None for d in done):
        for i, g in enumerate(gens):
            if done[i] is None:
                try:
                    next(g)
                except StopIteration as stop:
                    done[i] = stop.value
    assert done == alone


def test_fit_steps_yields_a_few_times_and_returns_what_fit_event_does() -> None:
    params = OnsetParams(method="fit")
    ev = _event(seed=3)
    args = (ev["t"], ev["v"], ev["p"], np.ones(4, bool), np.full(4, 0.4), params)
    steps = fit_steps(*args, ev["torque"], DRIVEN, ev["slope"])
    n_yields = 0
    while True:
        try:
            next(steps)
            n_yields += 1
        except StopIteration as done:
            result = done.value
            break
    assert n_yields <= 2
    assert result == fit_event(*args, ev["torque"], DRIVEN, ev["slope"])


def test_a_pedal_touch_below_the_onset_is_no_brake_response() -> None:
    params = OnsetParams(method="fit")
    ev = _event(peak=0.3)  # never reaches the application pressures
    fits = fit_event(
        ev["t"], ev["v"], ev["p"], np.ones(4, bool), np.full(4, 0.4), params,
        ev["torque"], DRIVEN, ev["slope"],
    )  # fmt: skip
    assert all(f is not None and not f.ok for f in fits)


def test_a_short_window_is_rejected() -> None:
    params = OnsetParams(method="fit")
    ev = _event()
    cut = slice(0, 20)
    fits = fit_event(
        ev["t"][cut], ev["v"][:, cut], ev["p"][:, cut], np.ones(4, bool), np.full(4, 0.4), params
    )
    assert all(f is not None and f.why == "short_window" for f in fits)


@pytest.mark.parametrize("steps", [1, 2, 4, 8, 12])
def test_a_pressure_that_jumps_past_p_hi_is_fitted_without_crashing(steps: int) -> None:
    """A pressure that rises from zero past p_hi within a few blocks (a fast apply, a
    lagged sensor catching up) leaves fewer blocks above zero than the body
    coordinates plus one: a scratch buffer sized for the hinges would overflow there
    (ValueError: operands could not be broadcast)."""
    params = OnsetParams(method="fit")
    ev = _event(seed=7)
    p = np.zeros_like(ev["p"])
    rise = 300
    for k in range(steps):
        p[:, rise + k :] = 0.1 * (k + 1)
    p[:, rise + steps :] = 1.3
    fits = fit_event(
        ev["t"], ev["v"], p, np.ones(4, bool), np.full(4, 0.4), params,
        ev["torque"], DRIVEN, ev["slope"],
    )  # fmt: skip
    for f in fits:
        assert f is not None and math.isfinite(f.theta) and 0.0 <= f.theta <= 1.15
        assert not f.ok or f.variance > 0.0


@st.composite
def _generated(draw: st.DrawFn) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """An event of 1..4 braked wheels, short or long ramps, pressures truncated to a
    step (or not), with or without the torque and slope regressors."""
    braked = draw(st.lists(st.booleans(), min_size=4, max_size=4).filter(any))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    dt = 0.01
    pre = draw(st.sampled_from([0.4, 1.0, 2.0]))
    ramp = draw(st.sampled_from([0.4, 1.0, 3.0, 8.0]))  # bar/s
    peak = draw(st.sampled_from([0.25, 0.7, 1.3]))
    step = draw(st.sampled_from([0.0, 0.01, 0.05, 0.1]))
    noise = draw(st.sampled_from([0.002, 0.01, 0.04]))
    app = rng.uniform(0.1, 0.7, 4)
    lag = rng.uniform(0.0, 0.08, 4)  # each wheel's pressure a little behind the others
    n_t = int((pre + peak / ramp + 0.3) / dt)
    t = 1_700_000_000.0 + np.arange(n_t) * dt + rng.uniform(-2e-4, 2e-4, n_t)
    p = np.zeros((4, n_t))
    for j in range(4):
        if braked[j]:
            p[j] = np.clip(ramp * (t - t[0] - pre - lag[j]), 0.0, peak)
    hinge = np.clip(p - app[:, None], 0.0, None)
    if step:
        p = np.floor(p / step + 1e-9) * step
    torque = -300.0 - 100.0 * np.cos(0.5 * (t - t[0]))
    slope = 0.5 + 0.2 * np.sin(0.7 * (t - t[0]))
    decel = 0.1 + 0.02 * slope + 0.0002 * torque + 2.0 * hinge.sum(axis=0) / 4
    body = 50.0 - 3.6 * np.cumsum(decel * dt)
    speeds = (
        body
        - 0.5 * hinge
        - 0.0005 * DRIVEN[:, None] * torque
        + noise * rng.standard_normal((4, n_t))
    )
    regressors = draw(st.sampled_from(["both", "torque", "none"]))
    args = (t, speeds, p, np.array(braked), rng.uniform(0.0, 1.2, 4), OnsetParams(method="fit"))
    kw = {
        "torque": torque if regressors != "none" else None,
        "driven": DRIVEN,
        "slope": slope if regressors == "both" else None,
        # the axles' loads moving (F2') and each wheel's pressure taken its lag before (F8)
        "transfer": load_transfer([1, 1, 2, 2], 0.3, 0.4) if draw(st.booleans()) else None,
        "lags": np.round(rng.uniform(-0.05, 0.08, 4), 3) if draw(st.booleans()) else None,
    }
    return args, kw


#: how closely a score (an SS) agrees between the fast fit and the dense solve,
#: relative to the SS of the fixed columns alone: both reach a score by taking what
#: the theta columns explain from that, so their rounding is relative to it. Measured
#: on generated events: 3e-9 at most
SCORE_EPS = 1e-8


def _variance_tolerance(fine: list[float], ss: list[float], ss_min: float, err: float) -> float:
    """How far the two variances may differ, relative, where each score may be off by
    ``err`` (see the test)."""
    i = int(np.argmin(ss))
    lo, hi = max(0, i - 5), min(len(ss), i + 6)
    u = np.arange(hi - lo, dtype=float)
    weights = np.linalg.pinv(np.column_stack([u * u, u, np.ones(hi - lo)]))[0]
    h = (fine[hi - 1] - fine[lo]) / (hi - lo - 1)
    curvature = float(weights @ (np.array(ss[lo:hi]) - ss[i])) / h**2
    return err / ss_min + 2.0 * err * float(np.abs(weights).sum()) / (curvature * h**2)


@settings(
    max_examples=40, deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow],
)  # fmt: skip
@given(ev=_generated())
def test_the_fast_fit_is_the_slow_reference(ev: tuple[tuple[Any, ...], dict[str, Any]]) -> None:
    """fit_event gives what the dense reference gives: the same thetas (grid values,
    exactly), verdicts and crossing times; gains to 1e-6 relative; variances to the
    rounding the curvature amplifies.

    Each fast score is within err = SCORE_EPS ss0 of the dense one (ss0: the SS of the
    fixed columns alone). The variance is sigma^2 / a, sigma^2 = SS_min / dof and a =
    sum_i w_i (SS_i - SS_min) / h^2 over the up to 11 fine points around the
    minimum: so sigma^2 may be off by err / SS_min relative, and a by 2 err sum|w_i|
    / h^2, relative to a (:func:`_variance_tolerance`). Two thetas whose scores are
    within 2 err of each other are a tie, and either is right."""
    args, kw = ev
    t, speeds, pressures, braked_mask, theta0, params = args
    fast = fit_event(t, speeds, pressures, braked_mask, theta0, params, **kw)
    trace: dict[str, Any] = {}
    slow = reference_fit(t, speeds, pressures, braked_mask, theta0, params, **kw, trace=trace)
    assert [f is None for f in fast] == [r is None for r in slow]
    window = dense_window(t, speeds, pressures, braked_mask, params, **kw)
    if window is None:  # too short a window: the fit says so and keeps the start
        assert fast == [
            None if r is None else WheelFit(r[0], r[1], r[2], r[3], r[4], r[5]) for r in slow
        ]
        return
    dense = window[2]
    braked = [j for j in range(4) if braked_mask[j]]
    err = SCORE_EPS * dense.fit(braked, [math.inf] * len(braked))[0]  # the hinges all shut
    got = [(f.theta, f.why) for f in fast if f is not None]
    want = [(r[0], r[5]) for r in slow if r is not None]
    assert [why for _, why in got] == [why for _, why in want]
    if got != want:
        # a tie: where a brake explains (next to) nothing, its profile is flat and which
        # of its thetas scores lowest is rounding (the other wheels may follow it). Such
        # a wheel's fit is rejected, and its theta never reaches the filter
        ss_fast = dense.fit(braked, [th for th, _ in got])[0]
        ss_slow = dense.fit(braked, [th for th, _ in want])[0]
        assert abs(ss_fast - ss_slow) <= 2 * err
        moved = [why for (th, why), (th_ref, _) in zip(got, want, strict=True) if th != th_ref]
        assert "" not in moved  # an accepted fit's theta is never a tie
        return
    profiles, ss_min = trace["profiles"], trace["ss_min"]
    for j, (f, r) in enumerate(zip(fast, slow, strict=True)):
        if r is None or f is None:
            continue
        _, var, gain, t_cross, ok, _ = r
        assert (f.ok, f.t_cross) == (ok, t_cross), j
        assert f.gain == pytest.approx(gain, rel=1e-6, abs=1e-9)
        if not math.isfinite(var):
            assert not math.isfinite(f.variance)
            continue
        fine, ss = profiles[braked.index(j)]
        assert f.variance == pytest.approx(var, rel=_variance_tolerance(fine, ss, ss_min, err))


# -- the force's lag (F9) and the window of a fast application ----------------------------


@settings(max_examples=100, deadline=None)
@given(
    steps=st.lists(st.floats(0.001, 0.05), min_size=1, max_size=300),
    tau=st.floats(0.0, 0.2),
    seed=st.integers(0, 1000),
)
def test_first_order_lag_is_the_recursion(steps: list[float], tau: float, seed: int) -> None:
    """The chunked cumulative form gives the plain recursion y = b y + (1 - b) x."""
    dt = np.array(steps)
    x = np.random.default_rng(seed).normal(size=(dt.size, 3))
    got = first_order_lag(x, dt, tau)
    if tau < MIN_FORCE_LAG_S:
        assert got is x
        return
    y = np.zeros(3)
    for k in range(dt.size):
        b = math.exp(-dt[k] / tau)
        y = b * y + (1.0 - b) * x[k]
        assert got[k] == pytest.approx(y, rel=1e-9, abs=1e-12)


def test_a_long_gap_resets_nothing_and_overflows_nothing() -> None:
    dt = np.array([0.01, 0.01, 30.0, 0.01, 0.01])  # a 30 s step: e^-30000 of decay
    y = first_order_lag(np.ones((5, 1)), dt, 0.001)
    assert np.all(np.isfinite(y)) and np.allclose(y[2:], 1.0)


def _fast(rate: float, peak: float, seed: int = 1) -> dict[str, np.ndarray]:
    """All four wheels on one fast ramp to ``peak``, held: speeds follow the model."""
    rng = np.random.default_rng(seed)
    dt = 0.01
    t = 1_700_000_000.0 + np.arange(600) * dt
    ramp = np.clip(rate * (t - t[0] - 3.0), 0.0, peak)
    p = np.tile(np.floor(ramp / 0.05) * 0.05, (4, 1))
    hinge = np.clip(ramp[None, :] - APP[:, None], 0.0, None)
    body = 60.0 - 3.6 * np.cumsum(0.6 * hinge.sum(axis=0) / 4) * dt
    speeds = body[None, :] * (1.0 - 0.01 * hinge) + 0.01 * rng.standard_normal((4, t.size))
    return {"t": t, "v": speeds, "p": p}


def test_a_fast_application_gets_a_window_long_enough_to_read_it() -> None:
    """At 8 bar/s the pressure passes p_hi 0.15 s after the onsets: cut there, too little
    lies above them; a window of at least 0.8 s from the rise reads them."""
    ev = _fast(8.0, 3.0)
    args = (ev["t"], ev["v"], ev["p"], np.ones(4, bool), np.full(4, 0.4))
    cut = fit_event(*args, OnsetParams(method="fit", p_hi_bar=1.6))
    assert any(f is not None and f.why == "too_little_above_onset" for f in cut)
    long = fit_event(*args, OnsetParams(method="fit", p_hi_bar=1.6, min_window_s=0.8))
    errors = []
    for f, truth in zip(long, APP, strict=True):
        assert f is not None and f.ok
        errors.append(abs(f.theta - truth))
        assert f.rate == pytest.approx(8.0, rel=0.3)  # the rise where it crossed theta
    assert max(errors) < 0.04  # 5 ms at 8 bar/s, under one step of the 0.05 bar pressure
    slow = fit_event(*args, OnsetParams(method="fit", p_hi_bar=1.6, min_window_s=0.8))
    assert [f.theta for f in slow if f] == [f.theta for f in long if f]  # deterministic
