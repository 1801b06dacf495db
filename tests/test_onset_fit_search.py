"""The event fit's search (apest.core.onset_fit) at its own choices: the start, the
descent's grids and cache, and the lag probe's grid, each against a plain computation
(the dense least squares of tests/onset_reference.py, or the descent without its cache).

A whole fit usually ends at the same thetas whichever start or grid the search took;
these tests look at each step where the choice shows."""

from __future__ import annotations

import math

import numpy as np
import pytest
from onset_reference import DenseDesign, dense_window
from test_onset_fit import APP, DRIVEN, _design, _event

from apest.core.dequantize import dequantize_rows
from apest.core.onset_design import Columns, EventDesign
from apest.core.onset_fit import _descend, _probe_lag, _start
from apest.core.onset_scores import eliminate, profile
from apest.core.params import OnsetParams


def _search(
    params: OnsetParams, ev: dict[str, np.ndarray], theta0: np.ndarray
) -> tuple[EventDesign, float, np.ndarray, Columns]:
    """What fit_steps hands the search: the design, the highest theta searched, the
    coarse grid (0 to p_hi - 0.05 bar in coarse steps) and every wheel's columns on it
    and, last, at its start theta."""
    des, _ = _design(params, ev)
    hi = params.p_hi_bar - 0.05
    coarse = np.arange(0.0, hi + 1e-9, params.coarse_step_bar)
    grid = des.columns(range(4), np.column_stack([np.tile(coarse, (4, 1)), theta0]))
    return des, hi, coarse, grid


def _dense(params: OnsetParams, ev: dict[str, np.ndarray]) -> DenseDesign:
    window = dense_window(
        ev["t"], ev["v"], ev["p"], np.ones(4, bool), params, ev["torque"], DRIVEN, ev["slope"]
    )
    assert window is not None
    return window[2]


def _best_common(dense: DenseDesign, thetas: np.ndarray) -> float:
    """The common theta of ``thetas`` that fits best with all gains positive (dense)."""
    scores = []
    for c in thetas:
        ss, gains = dense.fit([0, 1, 2, 3], [float(c)] * 4)
        scores.append(ss if (gains > 0.0).all() else math.inf)
    return float(thetas[int(np.argmin(scores))])


def test_the_start_is_the_current_thetas_unless_a_common_theta_fits_better() -> None:
    """The true thetas fit better than any common one and are kept; thetas far off are
    replaced by the best common theta of every other coarse one (0.02 bar steps), and a
    common theta that only fits as well as the current thetas does not replace them."""
    params = OnsetParams(method="fit")
    ev = _event()
    des, _, coarse, grid = _search(params, ev, APP)
    nc = coarse.size
    assert _start(des, grid, coarse, APP, params) == (APP.tolist(), nc)

    best = _best_common(_dense(params, ev), coarse[::2])
    far = np.full(4, 1.0)
    des, _, coarse, grid = _search(params, ev, far)
    theta, start = _start(des, grid, coarse, far, params)
    assert theta == [best] * 4 and coarse[start] == best and start % 2 == 0

    # the current thetas at that common theta: a tie, and the current thetas stay
    at = np.full(4, best)
    des, _, coarse, grid = _search(params, ev, at)
    assert _start(des, grid, coarse, at, params) == ([best] * 4, nc)


def test_at_a_coarse_step_of_005_every_coarse_theta_may_start() -> None:
    """Every other coarse theta is a 0.04 bar grid at the usual 0.02 bar step; at 0.05
    bar, every one: all wheels applying at 0.45 bar start there, not at 0.40 or 0.50."""
    params = OnsetParams(method="fit", coarse_step_bar=0.05)
    ev = _event(app=np.full(4, 0.45), noise=0.003)
    far = np.full(4, 1.0)
    des, _, coarse, grid = _search(params, ev, far)
    theta, start = _start(des, grid, coarse, far, params)
    assert start == 9 and theta == [float(coarse[9])] * 4
    assert theta[0] == pytest.approx(0.45, abs=1e-12)


def test_a_wheel_whose_hinge_never_opens_rules_out_every_common_theta() -> None:
    """A braked wheel with no pressure has gain exactly 0 at every common theta, so no
    common theta has all gains positive: the start stays at the current thetas, even far
    off."""
    params = OnsetParams(method="fit")
    ev = _event(braked=(0, 1, 2))
    far = np.full(4, 1.0)
    des, _, coarse, grid = _search(params, ev, far)
    assert _start(des, grid, coarse, far, params) == (far.tolist(), coarse.size)


def _descent(
    params: OnsetParams, ev: dict[str, np.ndarray], theta: list[float]
) -> tuple[
    EventDesign, np.ndarray, float, list[float], Columns, dict[int, tuple[np.ndarray, np.ndarray]]
]:
    des, hi, coarse, grid = _search(params, ev, np.array(theta))
    current = grid.candidates(coarse.size)
    out = _descend(des, grid, coarse, list(theta), current, params, hi)
    return des, coarse, hi, *out


def _plain_descent(
    des: EventDesign, coarse: np.ndarray, theta: list[float], params: OnsetParams, hi: float
) -> list[float]:
    """The coordinate descent without a cache: every wheel's profile computed anew at
    every step, over the coarse grid and then +-2 coarse steps around its minimum."""
    theta = list(theta)
    step = params.coarse_step_bar
    for _ in range(params.sweeps):
        for pos in range(len(theta)):
            current = des.columns(range(len(theta)), np.array(theta)[:, None]).candidates(0)
            elim = eliminate(des, current, pos)
            ss = profile(des.columns([pos], coarse[None, :]).at(0), elim)
            i = int(ss.argmin())
            if not math.isfinite(ss[i]):
                continue
            lo, top = max(0.0, coarse[i] - 2 * step), min(hi, coarse[i] + 2 * step)
            fine = np.arange(lo, top + 1e-9, params.fine_step_bar)
            theta[pos] = float(
                fine[int(profile(des.columns([pos], fine[None, :]).at(0), elim).argmin())]
            )
    return theta


def test_each_fine_grid_is_two_coarse_steps_either_side_of_a_coarse_theta() -> None:
    """The profile the variance is read from (F7) is the fine grid from two coarse steps
    below a coarse theta to two above, both ends included, with the theta on it."""
    params = OnsetParams(method="fit")
    _, coarse, _, theta, _, profiles = _descent(params, _event(), APP.tolist())
    for pos in range(4):
        fine, ss = profiles[pos]
        mid = float(fine[20])
        assert np.min(np.abs(coarse - mid)) < 1e-12
        assert fine.size == 41
        assert fine == pytest.approx(mid + 0.002 * np.arange(-20, 21), abs=1e-12)
        assert theta[pos] == fine[int(ss.argmin())]


def test_the_descent_with_its_cache_is_the_descent_without() -> None:
    """A wheel's profile is reused only while no other wheel's theta moved: from a start
    with two wheels far off (wheel 0 must move again after wheel 1 does,
    while the last wheel stays), the descent ends where the plain one does."""
    params = OnsetParams(method="fit")
    ev = _event()
    start = [0.40, 1.0, 1.0, 0.50]
    des, coarse, hi, theta, _, _ = _descent(params, ev, start)
    assert theta == _plain_descent(des, coarse, start, params, hi)


def _least_by_hand(ss: list[float]) -> float:
    """The lowest SS, lowered to the vertex of the parabola through it and its
    neighbours where it is inside the grid and that parabola is convex."""
    i = int(np.argmin(ss))
    if 0 < i < len(ss) - 1:
        a, b, c = ss[i - 1], ss[i], ss[i + 1]
        if a - 2.0 * b + c > 0.0:
            return b - (c - a) ** 2 / (8.0 * (a - 2.0 * b + c))
    return ss[i]


@pytest.mark.parametrize(
    ("theta", "lag", "probe_s"),
    [
        (0.30, 0.1, 0.1),  # taken 0.1 s earlier its best theta, 0.40, lies past the grid's top
        (0.08, 0.25, 0.2),  # the grid starts at theta 0; taken 0.45 s later, the best is below
    ],
)
def test_the_lag_probe_is_the_least_over_theta_plus_minus_008(
    theta: float, lag: float, probe_s: float
) -> None:
    """(F8) Each probe is the least SS over thetas theta +- 0.08 bar in 0.008 bar steps
    (both ends, and theta 0, included; none below 0), with the wheel's pressure taken
    its lag less, as, and more than the probe before: here against the dense fit of
    each, the other wheels at their thetas."""
    params = OnsetParams(method="fit", lag_probe_s=probe_s)
    ev = _event()
    des, p_hat = _design(params, ev)
    end = p_hat.shape[1]
    t = ev["t"]
    p_full = dequantize_rows(t, ev["p"])
    current = des.columns(range(4), APP[:, None]).candidates(0)
    got = _probe_lag(des, t, p_full[0], lag, 0, theta, current)
    grid = [theta - 0.08 + 0.008 * k for k in range(21)]
    grid = [th for th in grid if th >= 0.0]
    assert grid[0] == 0.0 or theta - 0.08 > 0.0
    for step, probe in zip((-1.0, 0.0, 1.0), got, strict=True):
        p_lagged = p_hat.copy()
        p_lagged[0] = np.interp(t - (lag + step * probe_s), t, p_full[0])[:end]
        dense = DenseDesign(
            t[:end], ev["v"][:, :end], p_lagged, params, ev["torque"][:end], DRIVEN,
            ev["slope"][:end],
        )  # fmt: skip
        ss = [dense.fit([0, 1, 2, 3], [th, *APP[1:].tolist()])[0] for th in grid]
        assert probe == pytest.approx(_least_by_hand(ss), rel=1e-7)
