"""The joint slip hinge fit (apest.core.onset_fit): its scores are least squares.

The fit scores candidates through a compressed form of the normal equations
(per-column features, the other wheels eliminated); these tests check it against a
plain least-squares solve of the full design built straight from the model of the
module docstring, and the fit's outcome on a synthetic event with known onsets.
"""

from __future__ import annotations

import numpy as np
import pytest

from apest.core import onset_fit
from apest.core.dequantize import dequantize_rows
from apest.core.onset_fit import WheelFit, fit_event, fit_steps
from apest.core.params import OnsetParams

APP = np.array([0.40, 0.45, 0.35, 0.50])  # true application pressures, bar
DRIVEN = np.array([False, False, True, True])


def _event(
    seed: int = 1, braked: tuple[int, ...] = (0, 1, 2, 3), noise: float = 0.01, peak: float = 1.3
) -> dict[str, np.ndarray]:
    """3 s of coasting, then a 1 bar/s ramp on the braked wheels: speeds follow the model."""
    rng = np.random.default_rng(seed)
    dt = 0.01
    n_t = int((3.0 + peak) / dt)
    t = 1_700_000_000.0 + np.arange(n_t) * dt + rng.uniform(-1e-4, 1e-4, n_t)
    ramp = np.clip(t - t[0] - 3.0, 0.0, None)
    p = np.zeros((4, n_t))
    for j in braked:
        p[j] = np.floor(ramp / 0.05) * 0.05  # truncated to a 0.05 bar step
    hinge = np.clip(np.where(p > 0, ramp[None, :], 0.0) - APP[:, None], 0.0, None)
    hinge[[j for j in range(4) if j not in braked]] = 0.0
    slope = 0.5 + 0.2 * np.sin(0.7 * (t - t[0]))
    torque = -300.0 - 100.0 * np.cos(0.5 * (t - t[0]))
    decel = 0.15 + 0.02 * slope + 0.0002 * torque + 2.4 * hinge.sum(axis=0) / 4  # m/s^2
    body = 60.0 - 3.6 * np.cumsum(decel * np.diff(t, prepend=t[0]))
    slip = 0.5 * hinge + 0.0005 * DRIVEN[:, None] * torque[None, :]
    speeds = body[None, :] - slip + noise * rng.standard_normal((4, n_t))
    return {"t": t, "v": speeds, "p": p, "slope": slope, "torque": torque}


def _dense_ss(
    des: onset_fit._Design,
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
        return x[..., : nb * m].reshape(*x.shape[:-1], nb, m).mean(axis=-1)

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


def _design(params: OnsetParams, ev: dict[str, np.ndarray]) -> tuple[onset_fit._Design, np.ndarray]:
    end = int(np.flatnonzero(ev["p"].max(axis=0) >= params.p_hi_bar)[0])
    p_hat = dequantize_rows(ev["t"], ev["p"])[:, :end]
    des = onset_fit._Design(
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
    cols = des.columns([0, 1, 2, 3], theta[:, None])[:, :, 0]  # D x B: each wheel at its theta
    cur = onset_fit._Current(des, cols)
    pos = 2
    grid = np.array([0.30, 0.34, 0.35, 0.37, 0.42])
    ss = des.profile(des.columns([pos], grid)[:, 0], *cur.eliminate(pos), 3)
    for th, s in zip(grid, ss, strict=True):
        at = theta.copy()
        at[pos] = th
        dense = _dense_ss(des, ev, p_hat, at, params)
        assert s == pytest.approx(dense, rel=1e-9)
    # and with every theta given (the start and the final fit)
    ss_all, coef = des.full(cols[:, :, None])
    assert ss_all[0] == pytest.approx(_dense_ss(des, ev, p_hat, theta, params), rel=1e-9)
    assert np.all(coef[0] > 0)


def test_a_wheel_left_out_is_the_fit_without_its_brake() -> None:
    params = OnsetParams(method="fit")
    ev = _event()
    des, p_hat = _design(params, ev)
    theta = np.array([0.41, 0.44, 0.36, 0.49])
    cols = des.columns([0, 1, 2, 3], theta[:, None])[:, :, 0]
    keep = np.array([1.0, 1.0, 0.0, 1.0])[:, None]
    xs = cols[:, :, None] * keep
    xs[des.nf + onset_fit._HH] += (1.0 - keep) * des.ridge
    ss, coef = des.full(xs)
    p_without = p_hat.copy()
    p_without[2] = 0.0  # no hinge: no slip and no share of the brake column
    kept = theta[[0, 1, 3]]
    assert ss[0] == pytest.approx(_dense_ss(des, ev, p_without, kept, params), rel=1e-9)
    assert coef[0, 2] == pytest.approx(0.0, abs=1e-6)


def test_whitening_drops_what_the_other_slips_cannot_tell_apart() -> None:
    w = np.array(onset_fit._whiten([[4.0, 2.0, 1.0], [2.0, 5.0, 3.0], [1.0, 3.0, 6.0]]))
    m = np.array([[4.0, 2.0, 1.0], [2.0, 5.0, 3.0], [1.0, 3.0, 6.0]])
    assert np.allclose(w.T @ w, np.linalg.inv(m))
    singular = [[1.0, 1.0], [1.0, 1.0]]  # two identical slips: only their sum is seen
    w = np.array(onset_fit._whiten(singular))
    assert np.allclose(w.T @ w, np.linalg.pinv(np.array(singular)))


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
    kw = {"torque": ev["torque"], "driven": DRIVEN, "slope": ev["slope"]}
    fits = fit_event(*args, **kw)
    assert fits[0] is None and fits[2] is None and fits[3] is None
    assert fits[1] is not None and fits[1].ok and abs(fits[1].theta - APP[1]) < 0.01
    assert fit_event(*args, **kw) == fits  # bitwise: dataclass equality of floats


def test_fits_stepped_in_turns_come_out_as_alone() -> None:
    """Two fits advanced alternately (the scratch memory is shared) equal each alone."""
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
