"""The event fit's window and its guards (apest.core.onset_fit.fit_steps): which events
it fits at all, where the window ends (the release, eight blocks at the least), what a
wheel that cannot be fitted keeps, and the lag probes over the whole window.

Where the window ends is checked by fitting the event cut there by hand: the fit of
the whole event must be that fit, bit for bit. The pressures rise by at most 2 mbar a
sample, at or below the resolution :mod:`apest.core.dequantize` leaves alone, so
cutting the trace changes none of its samples."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from onset_reference import DenseDesign
from test_onset_fit import APP, DRIVEN, _event
from test_onset_fit_search import _least_by_hand

from apest.core.onset_fit import WheelFit, fit_event
from apest.core.params import OnsetParams


def _fit(ev: dict[str, np.ndarray], params: OnsetParams) -> list[WheelFit | None]:
    """Every wheel braked, starting at 0.4 bar."""
    return fit_event(ev["t"], ev["v"], ev["p"], np.ones(4, bool), np.full(4, 0.4), params)


def test_a_speed_of_1_kmh_is_no_fit_and_the_next_float_up_is() -> None:
    """A wheel at or below 1 km/h anywhere in the event (standing, or its sensor lost)
    stops the fit: no wheel gets one. Just above 1 km/h the event is fitted."""
    params = OnsetParams(method="fit")
    ev = _event()
    ev["v"][2, 100] = 1.0
    assert _fit(ev, params) == [None] * 4
    ev["v"][2, 100] = float(np.nextafter(1.0, 2.0))
    assert all(isinstance(f, WheelFit) for f in _fit(ev, params))


@pytest.mark.parametrize("name", ["t", "speeds_kmh", "pressures", "torque", "slope"])
def test_an_input_that_is_not_finite_is_named(name: str) -> None:
    """NaN in any input is a caller's bug (the history keeps finite rows only): the fit
    raises, naming it."""
    ev = _event()
    arrays = {"t": ev["t"], "speeds_kmh": ev["v"], "pressures": ev["p"]}
    arrays |= {"torque": ev["torque"], "slope": ev["slope"]}
    bad = arrays[name].copy()
    bad.flat[bad.size // 2] = math.nan
    arrays[name] = bad
    with pytest.raises(ValueError, match=f"^fit_steps: {name} is not finite$"):
        fit_event(
            arrays["t"], arrays["speeds_kmh"], arrays["pressures"], np.ones(4, bool),
            np.full(4, 0.4), OnsetParams(method="fit"), arrays["torque"], DRIVEN,
            arrays["slope"],
        )  # fmt: skip


def test_eight_blocks_are_a_window_and_seven_and_three_quarters_are_not() -> None:
    """The window needs 8 blocks (32 samples of 4): 31 samples are a short window, and
    each wheel keeps its start theta as given, with no variance, gain or crossing."""
    params = OnsetParams(method="fit")
    ev = _event()
    cut = {k: v[..., 284:316] for k, v in ev.items()}  # the rise at sample 16 of 32
    fits = _fit(cut, params)
    assert all(f is not None and f.why != "short_window" for f in fits)
    short = {k: v[..., :31] for k, v in cut.items()}
    theta0 = np.array([1.7, -0.2, 0.4, 0.0])
    got = fit_event(short["t"], short["v"], short["p"], np.ones(4, bool), theta0, params)
    t0 = float(short["t"][0])
    assert got == [WheelFit(float(th), math.inf, 0.0, t0, False, "short_window") for th in theta0]


def _ramp_event(
    peak: float = 1.0, hold: int = 50, seed: int = 1, low: float = 0.0, again: float = 0.0
) -> dict[str, np.ndarray]:
    """3 s of coasting, then every wheel's pressure up at 0.2 bar/s to ``peak``, held
    ``hold`` samples, released at 1 bar/s for 1.5 s, down to ``low`` at most, and up
    again at 0.2 bar/s to ``again`` if that is higher; speeds follow the model
    (application pressures APP)."""
    rng = np.random.default_rng(seed)
    up = round(peak / 0.002)
    parts = [
        np.zeros(300), 0.002 * np.arange(1, up + 1), np.full(hold, peak),
        np.clip(peak - 0.01 * np.arange(1, 151), low, None),
    ]  # fmt: skip
    if again > low:
        parts.append(low + 0.002 * np.arange(1, round((again - low) / 0.002) + 1))
    p_one = np.concatenate(parts)
    n_t = p_one.size
    t = 1_700_000_000.0 + np.arange(n_t) * 0.01
    p = np.tile(p_one, (4, 1))
    hinge = np.clip(p - APP[:, None], 0.0, None)
    decel = 0.15 + 2.4 * hinge.sum(axis=0) / 4
    body = 60.0 - 3.6 * np.cumsum(decel * 0.01)
    speeds = body[None, :] - 0.5 * hinge + 0.01 * rng.standard_normal((4, n_t))
    return {"t": t, "v": speeds, "p": p}


def _cut(ev: dict[str, np.ndarray], end: int) -> dict[str, np.ndarray]:
    return {k: v[..., :end] for k, v in ev.items()}


def test_the_fit_takes_the_application_up_to_the_release() -> None:
    """With release_drop_bar the window ends at the first sample a pressure has fallen
    that far below its highest: the fit is that of the event cut there. Without it
    (0) the release is fitted too: the fit of the whole event, as if no release were
    ever seen."""
    ev = _ramp_event()
    # 1.0 bar held until sample 850, then 0.01 bar a sample less: the 31st, 0.69 bar,
    # is the first more than 0.305 bar below it
    release = 850 + 30
    params = OnsetParams(method="fit")
    fits = _fit(ev, replace(params, release_drop_bar=0.305))
    assert fits == _fit(_cut(ev, release), params)
    assert all(f is not None and f.ok for f in fits)
    whole = _fit(ev, params)
    assert whole == _fit(ev, replace(params, release_drop_bar=5.0))
    assert whole != fits


def test_a_release_within_eight_blocks_leaves_eight_blocks() -> None:
    """A release that begins before the eighth block still leaves the 8 blocks a fit
    needs: the fit is that of the first 32 samples."""
    ev = _ramp_event(peak=0.04, hold=0)
    # the rise at sample 10, 0.04 bar at 29, 0.02 bar at 31: 0.015 below the highest
    ev = {k: v[..., 290:] for k, v in ev.items()}
    params = OnsetParams(method="fit")
    fits = _fit(ev, replace(params, release_drop_bar=0.015))
    assert fits == _fit(_cut(ev, 32), params)
    assert fits != _fit(_cut(ev, 36), params)


@pytest.mark.parametrize("again", [0.0, 1.3])
def test_the_lags_are_probed_over_the_whole_window_release_included(again: float) -> None:
    """(F8) The fit takes the application only, but each wheel's lag probes run over the
    whole window (up to p_hi, if the pressure rises past it again after the release):
    the SS there with its pressure taken the probe earlier, as it is, and later, each
    the least over theta +- 0.08 bar in 0.008 bar steps, in noise variances of the
    whole window's fit at the thetas (sigma^2 = SS / (rows - every column)): here
    against the dense fit of each."""
    ev = _ramp_event(low=0.6, again=again)
    probe_s = 0.05
    params = OnsetParams(method="fit", release_drop_bar=0.3, lag_probe_s=probe_s)
    fits = _fit(ev, params)
    assert all(f is not None and f.ok for f in fits)
    thetas = [f.theta for f in fits if f is not None]
    reach = np.flatnonzero(ev["p"][0] >= params.p_hi_bar)
    window = int(reach[0]) if reach.size else ev["t"].size
    assert (window < ev["t"].size) == (again > params.p_hi_bar)
    t, p, v = ev["t"][:window], ev["p"][:, :window], ev["v"][:, :window]

    def dense_at(p_rows: np.ndarray) -> DenseDesign:
        return DenseDesign(t, v, p_rows, params, None, None, None)

    dense = dense_at(p)
    sigma2 = dense.fit([0, 1, 2, 3], thetas)[0] / (dense.rows - (len(dense.fixed) + 2 * 4 + 1))
    assert all(f is not None and len(f.probe) == 3 for f in fits)
    for pos, fit in enumerate(fits if again == 0.0 else fits[:1]):  # the long one: wheel 0
        assert fit is not None
        grid = [th for th in (fit.theta - 0.08 + 0.008 * k for k in range(21)) if th >= 0.0]
        for step, probe in zip((-1.0, 0.0, 1.0), fit.probe, strict=True):
            rows = p.copy()
            rows[pos] = np.interp(ev["t"] - step * probe_s, ev["t"], ev["p"][pos])[:window]
            lagged = dense_at(rows)
            ss = [
                lagged.fit([0, 1, 2, 3], [*thetas[:pos], th, *thetas[pos + 1 :]])[0] for th in grid
            ]
            assert probe == pytest.approx(_least_by_hand(ss) / sigma2, rel=1e-6)


def test_a_braked_wheel_without_pressure_keeps_its_start_clipped_and_no_probe() -> None:
    """A braked wheel whose pressure never rises has no profile (every theta's gain is
    0): it keeps its start theta, clipped to the search range (0 to p_hi - 0.05 bar),
    is no brake, and is not probed; the other wheels are fitted and probed. With
    lag_probe_s 0 no wheel is probed."""
    ev = _event(braked=(1, 2, 3), noise=0.003)
    params = OnsetParams(method="fit", lag_probe_s=0.02)
    hi = params.p_hi_bar - 0.05
    for start, kept in ((-0.5, 0.0), (5.0, hi), (0.3, 0.3)):
        theta0 = np.array([start, 0.4, 0.4, 0.4])
        fits = fit_event(ev["t"], ev["v"], ev["p"], np.ones(4, bool), theta0, params)
        first = fits[0]
        assert first is not None
        assert (first.theta, first.why, first.probe) == (kept, "no_brake_response", ())
        assert all(f is not None and f.ok and len(f.probe) == 3 for f in fits[1:])
    fits = _fit(ev, replace(params, lag_probe_s=0.0))
    assert [f.ok for f in fits if f is not None] == [False, True, True, True]
    assert all(f is not None and f.probe == () for f in fits)


def test_the_window_ends_at_the_first_sample_at_p_hi() -> None:
    """The pressure reaches p_hi_bar (1.0 bar, exactly) at sample 799 and holds it: the
    window ends there, the sample at p_hi left out, and the fit is that of the event
    cut there."""
    ev = _ramp_event()
    assert ev["p"][0, 799] == 1.0 and ev["p"][0, 798] < 1.0
    params = OnsetParams(method="fit", p_hi_bar=1.0)
    fits = _fit(ev, params)
    assert fits == _fit(_cut(ev, 799), params)


def test_a_window_runs_min_window_s_from_the_first_pressure_above_zero() -> None:
    """The pressure leaves zero at sample 300 and reaches p_hi_bar (0.6 bar) at 599; with
    min_window_s 3.985 s the window runs to the first sample that long after sample 300,
    699 (the last of block 174: a sample more or less moves a block), and the fit is
    that of the event cut there."""
    ev = _ramp_event()
    t = ev["t"]
    assert ev["p"][0, 299] == 0.0 < ev["p"][0, 300]
    end = int(np.flatnonzero(t >= t[300] + 3.985)[0])
    assert end == 699
    params = OnsetParams(method="fit", p_hi_bar=0.6, min_window_s=3.985)
    fits = _fit(ev, params)
    assert fits == _fit(_cut(ev, end), params)
    assert fits != _fit(ev, replace(params, min_window_s=3.995))  # to sample 700


def test_min_window_s_with_no_pressure_at_all_is_no_brake() -> None:
    """With min_window_s, an event whose braked wheels never show pressure has no first
    rise to count it from: the window is the event's, and no wheel is a brake."""
    ev = _event(braked=())
    fits = _fit(ev, OnsetParams(method="fit", min_window_s=0.8))
    assert [f.why for f in fits if f is not None] == ["no_brake_response"] * 4
