"""Each wheel's application pressure from the whole event: a joint slip hinge fit.

The thesis reads the pressure at one point of deviation (ch. 7.3.3, ch. 8) and
names why that falls short (ch. 9): the derivative smears the onset, the pressure
is truncated, and under all-wheel braking the wheels change each other's
deceleration. This fit answers all three from the wheel speeds and pressures of
the whole event, up to a pressure ``p_hi_bar``. docs/method.md section 2.1 gives
the model and its equations (F1)-(F7):

* a brake makes no force below its application pressure theta_j and a force
  growing linearly above it, through the hinge h_j = (p_j - theta_j)+ (F1,
  thesis eq. 8 linearised); a wheel's slip grows with its own force (linear tyre,
  ch. 4.4.7);
* the relative stream (F2, the wheel speeds less their mean) and the body stream
  (F3, the mean speed: thesis eq. 29-30 integrated) share the thetas, on block
  means (F4); :mod:`apest.core.onset_design` builds them and a theta's columns;
* for fixed thetas the rest is linear least squares (F5, F6):
  :mod:`apest.core.onset_scores`;
* the thetas are found here, by coordinate descent over a grid, and the curvature
  of the residual profile gives each theta's variance (F7), which the
  variance-aware filter uses.

Pressures are first reconstructed below the truncation step
(:mod:`apest.core.dequantize`). The fit runs once per braking event, not per
tick: :func:`fit_steps` is a generator that yields once, so the estimator spreads
it over two ticks.

>>> t = np.arange(430) * 0.01
>>> p = np.tile(np.clip(t - 3.0, 0.0, None), (2, 1))        # two wheels, 1 bar/s
>>> body = 60.0 - 3.6 * np.cumsum(1.2 * np.clip(p[0] - 0.4, 0.0, None)) * 0.01
>>> v = body - 0.5 * np.clip(p - 0.4, 0.0, None) + 0.003 * np.sin(np.arange(430))
>>> fits = fit_event(t, v, p, np.array([True, True]), np.full(2, 0.3), OnsetParams())
>>> [(abs(f.theta - 0.4) < 0.02, f.ok) for f in fits if f is not None]
[(True, True), (True, True)]
"""

from __future__ import annotations

import functools
import math
from collections.abc import Generator
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from apest.core.dequantize import dequantize_rows
from apest.core.onset_design import Columns, EventDesign
from apest.core.onset_scores import eliminate, full_fit, profile
from apest.core.params import OnsetParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class WheelFit:
    """One wheel's result: theta (bar), its variance, slip gain, and where it was crossed.

    ``ok`` False says why not (``why``); ``detail`` is what the estimator adds to a
    fit that raised (``why = "error"``): the exception and its traceback, as text.
    ``probe``: the fit's SS, in noise variances, with this wheel's pressure lagged by
    its lag less, as, and more than the fit took it (F8), each at its best theta;
    empty when not probed. ``rate``: the pressure's rise (bar/s) where it crossed theta,
    which turns an error of the lag into one of theta.
    """

    theta: float
    variance: float
    gain: float
    t_cross: float
    ok: bool
    why: str = ""
    detail: str = ""
    probe: tuple[float, ...] = ()
    rate: float = 0.0


def fit_event(
    t: FloatArray,
    speeds_kmh: FloatArray,
    pressures: FloatArray,
    braked: BoolArray,
    theta0: FloatArray,
    params: OnsetParams,
    torque: FloatArray | None = None,
    driven: BoolArray | None = None,
    slope: FloatArray | None = None,
    transfer: FloatArray | None = None,
    lags: FloatArray | None = None,
) -> list[WheelFit | None]:
    """Fit the thetas of the ``braked`` wheels over one event (see :func:`fit_steps`)."""
    steps = fit_steps(
        t, speeds_kmh, pressures, braked, theta0, params, torque, driven, slope, transfer, lags
    )
    while True:
        try:
            next(steps)
        except StopIteration as done:
            result: list[WheelFit | None] = done.value
            return result


def fit_steps(
    t: FloatArray,
    speeds_kmh: FloatArray,
    pressures: FloatArray,
    braked: BoolArray,
    theta0: FloatArray,
    params: OnsetParams,
    torque: FloatArray | None = None,
    driven: BoolArray | None = None,
    slope: FloatArray | None = None,
    transfer: FloatArray | None = None,
    lags: FloatArray | None = None,
) -> Generator[None, None, list[WheelFit | None]]:
    """Fit the thetas of the ``braked`` wheels over one event (None for the others).

    A generator that returns the fits; it yields once, before the descent (a whole
    fit takes 0.5-2 ms, so each step is well under one 100 Hz tick). ``t`` (T,),
    ``speeds_kmh`` and ``pressures`` (n x T) from ``pre_s`` before the first rise
    on, all finite; the window is cut where a braked wheel reaches ``p_hi_bar``.
    ``theta0`` is one start of the descent (the current estimates; the best common
    theta is the other). ``torque`` (driveline torque at the ``driven`` wheels) and
    ``slope`` (% grade) are optional regressors. ``transfer``: each wheel's load
    transfer per unit deceleration (:func:`apest.core.onset_design.load_transfer`),
    None for static loads (F2'). ``lags``: each wheel's lag from its pressure signal to
    its slip (s, F8): the fit takes the pressure as it was that long before; with
    ``params.lag_probe_s`` each wheel's fit is probed that much either side of it.

    The steps: the window (:func:`_window`); the design and every braked wheel's
    columns on the coarse grid (:mod:`apest.core.onset_design`); the start
    (:func:`_start`); the coordinate descent (:func:`_descend`); the verdicts
    (:func:`_verdicts`).
    """
    n = speeds_kmh.shape[0]
    out: list[WheelFit | None] = [None] * n
    idx_b: list[int] = np.flatnonzero(braked).tolist()
    if not idx_b or np.any(speeds_kmh <= 1.0):
        return out
    _check_finite(t=t, speeds_kmh=speeds_kmh, pressures=pressures, torque=torque, slope=slope)
    lag_b = np.zeros(len(idx_b)) if lags is None else np.asarray(lags, dtype=float)[idx_b]
    split = [split_lag(float(lag), params.lag_model) for lag in lag_b]
    shift_b = np.array([delay for delay, _ in split])
    force_b = np.array([tau for _, tau in split])
    end, p_hat, p_full = _window(t, pressures[idx_b], shift_b, params)
    if end // params.downsample < 8:
        for j in idx_b:
            out[j] = WheelFit(float(theta0[j]), np.inf, 0.0, float(t[0]), False, "short_window")
        return out
    full_end = end
    if params.release_drop_bar > 0.0:  # the application only: up to the release
        end = max(min(end, _released(p_hat, params.release_drop_bar)), 8 * params.downsample)
        end = min(end, full_end)

    def design(stop: int) -> EventDesign:
        return EventDesign(
            t[:stop],
            speeds_kmh[:, :stop],
            p_hat[:, :stop],
            idx_b,
            params,
            None if torque is None else torque[:stop],
            driven,
            None if slope is None else slope[:stop],
            transfer,
            force_b,
        )

    des = design(end)
    hi = params.p_hi_bar - 0.05  # the highest theta searched
    coarse = np.arange(0.0, hi + 1e-9, params.coarse_step_bar)
    theta0_b = np.clip(np.asarray(theta0, dtype=float)[idx_b], 0.0, hi)  # by braked position
    # every braked wheel's columns on the coarse grid and, last, at its start theta:
    # once, since they do not depend on the other wheels
    nbr = len(idx_b)
    grid = des.columns(range(nbr), np.column_stack([np.tile(coarse, (nbr, 1)), theta0_b]))
    theta, start = _start(des, grid, coarse, theta0_b, params)
    current = grid.candidates(start)  # every wheel's column at its theta
    yield
    theta, current, profiles = _descend(des, grid, coarse, theta, current, params, hi)
    fits, sigma2 = _verdicts(des, t[:end], p_hat[:, :end], theta, current, profiles, params, hi)
    if params.lag_probe_s > 0.0 and any(f.ok for f in fits):
        # the lags are probed over the whole window, release included (F8)
        if full_end > end:
            des = design(full_end)
            current = des.columns(range(nbr), np.array(theta)[:, None]).candidates(0)
            trial = Columns(current.entries[:, :, None], des.ns, des.ng)
            ss_full = float(full_fit(des, trial)[0][0])
            sigma2 = ss_full / max(1, des.rows - (des.n_fixed + 2 * nbr + 1))
        for pos, fit in enumerate(fits):
            if fit.ok and sigma2 > 0.0:
                probe = _probe_lag(des, t, p_full[pos], lag_b[pos], pos, fit.theta, current)
                fits[pos] = replace(fit, probe=tuple(float(ss) / sigma2 for ss in probe))
    for pos, k in enumerate(idx_b):
        out[k] = fits[pos]
    return out


def _check_finite(**arrays: FloatArray | None) -> None:
    """Raise ValueError naming the first input that holds NaN or infinity (the
    estimator's history keeps only finite rows, so this is a caller's bug)."""
    for name, a in arrays.items():
        if a is not None and not np.all(np.isfinite(a)):
            raise ValueError(f"fit_steps: {name} is not finite")


def _window(
    t: FloatArray, pressures: FloatArray, lags: FloatArray, params: OnsetParams
) -> tuple[int, FloatArray, FloatArray]:
    """The braked wheels' pressures below the truncation step (:mod:`dequantize`), each
    as it was its lag before (F8: :func:`lagged`), and the window's end: the first
    sample where one reaches ``p_hi_bar``, above which the brake is no longer linear
    (F1), but no earlier than ``min_window_s`` after the first pressure above zero (a
    fast application passes ``p_hi_bar`` a few blocks after its onset, before the slip
    has shown its slope; cutting it there leaves a fit that only passes
    ``min_above_s`` when its theta came out low). Returns the end, the pressures up to
    it, and the dequantised pressures whole (for the lag probes)."""
    p_hat = dequantize_rows(t, pressures)  # row b: the b-th braked wheel
    shifted = np.array([lagged(t, row, lag) for row, lag in zip(p_hat, lags, strict=True)])
    top = np.max(shifted, axis=0)
    reach = np.flatnonzero(top >= params.p_hi_bar)
    end = int(reach[0]) if reach.size else t.size
    rise = np.flatnonzero(top > 0.0)
    if params.min_window_s > 0.0 and rise.size:
        at_least = int(np.searchsorted(t, t[rise[0]] + params.min_window_s))
        end = min(t.size, max(end, at_least))
    return end, shifted[:, :end], p_hat


def split_lag(lag: float, model: str) -> tuple[float, float]:
    """A wheel's learned lag (s) as what the fit applies: (the pressure's delay (F8), the
    force's lag (F9)). ``model`` ``"delay"``: all of it a delay of the pressure signal;
    ``"force"``: a positive lag is the force building up behind the pressure (the
    torque's lag, the wheel-speed filter: a first-order lag of the hinge), a negative
    one the pressure signal's own delay.

    >>> split_lag(0.03, "delay"), split_lag(0.03, "force"), split_lag(-0.02, "force")
    ((0.03, 0.0), (0.0, 0.03), (-0.02, 0.0))
    """
    if model == "force" and lag > 0.0:
        return 0.0, lag
    return lag, 0.0


def _released(p: FloatArray, drop_bar: float) -> int:
    """The first sample at which a braked wheel's pressure has fallen ``drop_bar`` below
    the highest it had reached (the release has begun); the length if none has."""
    down = np.flatnonzero(np.any(p < np.maximum.accumulate(p, axis=1) - drop_bar, axis=0))
    return int(down[0]) if down.size else p.shape[1]


def lagged(t: FloatArray, p: FloatArray, lag: float) -> FloatArray:
    """(F8) The pressure trace ``p`` as it was ``lag`` seconds before (after, for a
    negative lag), linearly interpolated; the ends held.

    >>> lagged(np.arange(5) * 0.01, np.arange(5.0), 0.02).round(9).tolist()
    [0.0, 0.0, 0.0, 1.0, 2.0]
    """
    if lag == 0.0:
        return p
    moved: FloatArray = np.interp(t - lag, t, p)
    return moved


#: the probe's theta grid around the fitted theta: +-PROBE_SPAN_BAR in steps of
#: PROBE_STEP_BAR, its least refined by the parabola through it and its neighbours
PROBE_SPAN_BAR, PROBE_STEP_BAR = 0.08, 0.008


def _probe_lag(
    des: EventDesign,
    t: FloatArray,
    p_full: FloatArray,
    lag: float,
    pos: int,
    theta: float,
    current: Columns,
) -> list[float]:
    """(F8, F9) The fit's SS with braked wheel ``pos``'s lag ``lag`` less the probe,
    ``lag``, and ``lag`` plus the probe (``des``'s params; each applied as
    :func:`split_lag` says), each the least over a grid of thetas around ``theta`` (the
    lag and the theta trade off), the other wheels as fitted."""
    elim = eliminate(des, current, pos)
    grid = np.arange(theta - PROBE_SPAN_BAR, theta + PROBE_SPAN_BAR + 1e-9, PROBE_STEP_BAR)
    grid = grid[grid >= 0.0][None, :]
    out = []
    for step in (-1.0, 0.0, 1.0):
        delay, tau = split_lag(lag + step * des.params.lag_probe_s, des.params.lag_model)
        row = lagged(t, p_full, delay)
        cols = des.columns([pos], grid, des.shifted(pos, row), [tau]).at(0)
        out.append(_least(profile(cols, elim)))
    return out


def _least(ss: FloatArray) -> float:
    """The least of a profile sampled on an even grid: at its lowest point, lowered to
    the vertex of the parabola through it and its neighbours where that is convex.

    >>> _least(np.array([4.0, 1.0, 0.0, 1.0, 4.0]) + 2.0), _least(np.array([3.0, 1.5, 1.0, 2.5]))
    (2.0, 0.9375)
    """
    i = int(ss.argmin())
    low = float(ss[i])
    if 0 < i < ss.size - 1:
        a, b, c = float(ss[i - 1]), low, float(ss[i + 1])
        curvature = a - 2.0 * b + c
        if curvature > 0.0 and math.isfinite(curvature):
            return b - (c - a) ** 2 / (8.0 * curvature)
    return low


def _start(
    des: EventDesign,
    grid: Columns,
    coarse: FloatArray,
    theta0: FloatArray,
    params: OnsetParams,
) -> tuple[list[float], int]:
    """The descent's start: the current thetas, or the best common theta if it fits
    better (F6 with every wheel at one theta; every other coarse theta, whose gains
    must all be positive). Returns the thetas and their candidate in ``grid``."""
    nc = coarse.size
    sub = [*range(0, nc, max(1, round(0.05 / params.coarse_step_bar))), nc]
    ss, gains = full_fit(des, grid.candidates(sub))
    common_ss = np.where((gains[:-1] > 0.0).all(axis=1), ss[:-1], np.inf)
    best = int(common_ss.argmin())
    nbr = theta0.size
    if common_ss[best] < ss[-1]:
        return [float(coarse[sub[best]])] * nbr, sub[best]
    return theta0.tolist(), nc


def _descend(
    des: EventDesign,
    grid: Columns,
    coarse: FloatArray,
    theta: list[float],
    current: Columns,
    params: OnsetParams,
    hi: float,
) -> tuple[list[float], Columns, dict[int, tuple[FloatArray, FloatArray]]]:
    """Coordinate descent: ``params.sweeps`` times, each braked wheel's theta moves to
    the best of its profile (F6, the others fixed), first over the coarse grid, then
    over a fine grid of +-2 coarse steps around the coarse minimum.

    A wheel's profile depends only on the other wheels' thetas, so it is recomputed
    only if one of them moved since its last one (it would come out the same).
    Its coarse grid is scored together with the fine grid around its last coarse
    minimum, which usually stays where it was. Returns the thetas, their columns
    and each wheel's last fine profile (grid, SS) for the variance (F7).
    """
    nbr, nc = len(theta), coarse.size
    profiles: dict[int, tuple[FloatArray, FloatArray]] = {}
    seen: dict[int, list[float]] = {}  # the others' thetas at a wheel's last profile
    fines: dict[tuple[int, int], tuple[FloatArray, Columns]] = {}
    joined: dict[tuple[int, int], Columns] = {}
    last: dict[int, int] = {}  # a wheel's last coarse minimum

    def fine_grid(pos: int, i: int) -> tuple[FloatArray, Columns]:
        """The fine grid around coarse theta i and its columns (cached)."""
        if (pos, i) not in fines:
            step = params.coarse_step_bar
            lo, top = max(0.0, coarse[i] - 2 * step), min(hi, coarse[i] + 2 * step)
            fine = np.arange(lo, top + 1e-9, params.fine_step_bar)
            fines[pos, i] = (fine, des.columns([pos], fine[None, :]).at(0))
        return fines[pos, i]

    def coarse_and_fine(pos: int, i: int) -> Columns:
        """The coarse grid's columns (with the start theta's) and then the fine grid's."""
        if (pos, i) not in joined:
            joined[pos, i] = grid.at(pos).joined(fine_grid(pos, i)[1])
        return joined[pos, i]

    for _sweep in range(params.sweeps):
        for pos in range(nbr):
            others = theta[:pos] + theta[pos + 1 :]
            if seen.get(pos) == others:
                continue
            seen[pos] = others
            elim = eliminate(des, current, pos)
            again = pos in last  # the fine grid of the last coarse minimum too
            ss = profile(coarse_and_fine(pos, last[pos]) if again else grid.at(pos), elim)
            i_best = int(ss[:nc].argmin())
            if not math.isfinite(ss[i_best]):
                continue
            fine, cols = fine_grid(pos, i_best)
            scored = again and i_best == last[pos]  # with the coarse grid, just now
            ss_fine = ss[nc + 1 :] if scored else profile(cols, elim)
            last[pos] = i_best
            i_fine = int(ss_fine.argmin())
            theta[pos] = float(fine[i_fine])
            current = current.with_column(pos, cols.at(i_fine))
            profiles[pos] = (fine, ss_fine)
    return theta, current, profiles


def _verdicts(
    des: EventDesign,
    t: FloatArray,
    p_hat: FloatArray,
    theta: list[float],
    current: Columns,
    profiles: dict[int, tuple[FloatArray, FloatArray]],
    params: OnsetParams,
    hi: float,
) -> tuple[list[WheelFit], float]:
    """Each braked wheel's :class:`WheelFit`, and the noise variance sigma^2.

    The fit at the thetas and, per wheel, the fit without its brake at all (its hinge
    zero: no slip and no share of the brake column); the evidence for a wheel's
    brake is how much worse the fit gets without it, in noise variances sigma^2 =
    SS / dof. A wheel counts only if its gain and the brake gain are positive and
    the evidence reaches ``min_evidence`` (a pedal touch below the application
    pressure records nothing), its theta is inside the search range, its pressure
    spent ``min_above_s`` above theta and rose ``min_rise_bar`` past it, and its
    profile is curved (F7).
    """
    th = np.array(theta)
    nbr = th.size
    ss, gains = full_fit(des, _left_out(current))
    ss_min = float(ss[0])
    dof = max(1, des.rows - (des.n_fixed + nbr + 1) - nbr)
    sigma2 = ss_min / dof
    evidence = (ss[1:] - ss_min) / sigma2 if sigma2 > 0 else np.zeros(nbr)
    k_slips, g_body = gains[0, :nbr], float(gains[0, -1])
    step = float(t[-1] - t[0]) / max(1, t.size - 1)
    reached = p_hat >= th[:, None]
    first = np.argmax(reached, axis=1)  # the sample each wheel first reached its theta at
    t_cross = np.where(reached[np.arange(nbr), first], t[first], t[-1])
    # the rise where each crossed its theta: +-2 samples (+-20 ms at 100 Hz) around it
    lo, top = np.maximum(first - 2, 0), np.minimum(first + 2, t.size - 1)
    rows = np.arange(nbr)
    span = np.maximum(t[top] - t[lo], 1e-9)
    rates = np.where(top > lo, (p_hat[rows, top] - p_hat[rows, lo]) / span, 0.0)
    above_s = np.count_nonzero(p_hat > th[:, None], axis=1) * step
    rise = p_hat.max(axis=1) - th
    fits = []
    for pos in range(nbr):
        fine, ss_fine = profiles.get(pos, (th[pos : pos + 1], np.array([np.inf])))
        var = _curvature_variance(fine, ss_fine, sigma2) * params.variance_inflation
        why = ""
        if k_slips[pos] <= 0 or g_body <= 0 or evidence[pos] < params.min_evidence:
            why = "no_brake_response"
        elif th[pos] <= 1e-9 or th[pos] >= hi - 1e-9:
            why = "onset_at_search_limit"
        elif above_s[pos] < params.min_above_s or rise[pos] < params.min_rise_bar:
            why = "too_little_above_onset"
        elif not math.isfinite(var):
            why = "flat_profile"
        fits.append(
            WheelFit(
                theta[pos],
                var,
                float(k_slips[pos]),
                float(t_cross[pos]),
                not why,
                why,
                rate=float(rates[pos]),
            )
        )
    return fits, sigma2


def _left_out(current: Columns) -> Columns:
    """D x B x (B + 1) trials of every wheel's column: 0, each at its theta; 1 + pos,
    with wheel pos's brake left out (its column that of a hinge that never opens:
    zero, with gain 0)."""
    nbr = current.entries.shape[1]
    keep = np.concatenate([np.ones((nbr, 1)), 1.0 - np.eye(nbr)], axis=1)  # B x (B + 1)
    return Columns(current.entries[:, :, None] * keep, current.ns, current.ng)


def _curvature_variance(grid: FloatArray, ss: FloatArray, sigma2: float) -> float:
    """(F7) var(theta) = sigma^2 / a for SS(theta) ~ a (theta - theta*)^2 + SS_min near
    the minimum.

    The quadratic is fitted by least squares to the up to 11 points of the (evenly
    spaced) grid around the minimum; its leading coefficient is then a fixed
    combination of their SS, one per number of points (:func:`_leading`), over the
    spacing squared. A non-finite SS among them leaves the curvature undefined.

    >>> g = np.linspace(0.39, 0.41, 11)
    >>> round(_curvature_variance(g, 4e4 * (g - 0.4) ** 2 + 7.0, 2.0), 9)
    5e-05
    """
    i = int(ss.argmin())
    lo, hi = max(0, i - 5), min(ss.size, i + 6)
    if hi - lo < 3:
        return math.inf
    near = ss[lo:hi]
    if not np.isfinite(near).all():
        return math.inf
    step = (float(grid[hi - 1]) - float(grid[lo])) / (hi - lo - 1)
    if not step > 0.0:
        return math.inf
    a = float(_leading(hi - lo) @ (near - ss[i])) / (step * step)
    return sigma2 / a if a > 0 else math.inf


@functools.lru_cache(maxsize=16)
def _leading(k: int) -> FloatArray:
    """The weights that give the least-squares quadratic's leading coefficient from
    its values at k evenly spaced points 0, 1, ..., k - 1.

    >>> [round(v, 12) for v in _leading(3).tolist()]           # the second difference / 2
    [0.5, -1.0, 0.5]
    """
    u = np.arange(k, dtype=np.float64)
    weights: FloatArray = np.linalg.pinv(np.column_stack([u * u, u, np.ones(k)]))[0]
    weights.flags.writeable = False
    return weights
