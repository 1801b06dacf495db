"""A slow, obviously correct reference of the event fit (apest.core.onset_fit).

The same search as the fast fit, written from docs/method.md section 2.1 alone:
every candidate set of thetas builds the full design of both streams, row by row
(F2, F3 on block means, F4) and is solved by a dense least-squares solve
(np.linalg.lstsq); the thetas are found by the same coordinate descent over the
same grids, and the variance is a least-squares parabola through the fine profile
(F7, np.polyfit). It shares nothing with the fast fit but the pressure
reconstruction (apest.core.dequantize, tested on its own). It takes about a
second per four-wheel event.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from apest.core.dequantize import dequantize_rows
from apest.core.params import OnsetParams

FloatArray = npt.NDArray[np.float64]


class DenseDesign:
    """Both streams of one event as plain matrices: the target, the fixed columns, and
    for given thetas the slip and brake columns (F1-F4)."""

    def __init__(
        self,
        t: FloatArray,
        speeds: FloatArray,
        p_hat: FloatArray,
        params: OnsetParams,
        torque: FloatArray | None,
        driven: npt.NDArray[np.bool_] | None,
        slope: FloatArray | None,
        transfer: list[float] | None = None,
        braked: list[int] | None = None,
    ) -> None:
        n, m, wb = speeds.shape[0], params.downsample, params.body_weight
        nb = t.size // m
        self.n, self.nb, self.wb, self.p_hat = n, nb, wb, p_hat
        self.dt = np.concatenate([[0.0], np.diff(t)])

        def means(x: FloatArray) -> FloatArray:
            """The means of the nb whole blocks of m samples (F4)."""
            means: FloatArray = x[: nb * m].reshape(nb, m).mean(axis=1)
            return means

        self.means = means
        vbar_samples = speeds.mean(axis=0)
        y = np.array([means(speeds[j] - vbar_samples) for j in range(n)])  # n x nb
        self.vbar = means(vbar_samples)
        # (F2') each braked wheel's slip over its load: 1 / (1 + c_k D) per block, D the
        # deceleration from the block means 3 blocks either side (fewer at the ends)
        self.factor = [np.ones(nb) for _ in range(p_hat.shape[0])]
        if transfer is not None and braked is not None:
            block_s = (t[-1] - t[0]) / (t.size - 1) * m
            for b, k in enumerate(braked):
                for i in range(nb):
                    lo, hi = max(i - 3, 0), min(i + 3, nb - 1)
                    decel = (self.vbar[lo] - self.vbar[hi]) / 3.6 / (max(hi - lo, 1) * block_s)
                    self.factor[b][i] = 1.0 / max(1.0 + transfer[k] * decel, 0.1)
        self.target = np.concatenate([y.ravel(), wb * self.vbar])
        zeros_rel, zeros_body = np.zeros(n * nb), np.zeros(nb)
        fixed = []
        for j in range(n):  # each wheel's intercept, relative rows
            e = np.zeros((n, nb))
            e[j] = 1.0
            fixed.append(np.concatenate([e.ravel(), zeros_body]))
        body = [np.ones(nb), means(t - t[0])]
        if torque is not None:
            body.append(means(np.cumsum(torque * self.dt)))
        if slope is not None:
            body.append(means(np.cumsum(slope * self.dt)))
        fixed += [np.concatenate([zeros_rel, wb * c]) for c in body]
        if torque is not None and driven is not None and driven.any():
            d = driven.astype(float) - driven.mean()  # the driven wheels' torque
            fixed.append(np.concatenate([np.outer(d, means(torque)).ravel(), zeros_body]))
        self.fixed = fixed
        self.rows = n * nb + nb

    def columns(self, braked: list[int], thetas: list[float]) -> list[FloatArray]:
        """The slip column of each braked wheel (row of ``p_hat``) at its theta, then the
        brake column (F1-F3): per wheel j's relative rows (1/n - [j = k]) vbar h_k, in
        the body rows -wb vbar h_k / n; the brake -wb sum_k integral(h_k)."""
        n, nb, wb = self.n, self.nb, self.wb
        out = []
        integral = np.zeros(nb)
        for b, th in enumerate(thetas):
            hinge = np.maximum(self.p_hat[b] - th, 0.0)
            hv = self.means(hinge) * self.vbar * self.factor[b]
            rel = np.zeros((n, nb))
            for j in range(n):
                rel[j] = (1.0 / n - (1.0 if j == braked[b] else 0.0)) * hv
            out.append(np.concatenate([rel.ravel(), -wb * hv / n]))
            integral += self.means(np.cumsum(hinge * self.dt))
        out.append(np.concatenate([np.zeros(n * nb), -wb * integral]))
        return out

    def fit(self, braked: list[int], thetas: list[float]) -> tuple[float, FloatArray]:
        """SS and the gains (K_1 ... K_B, G) of the least-squares fit at these thetas. A
        column that is zero (a hinge that never opens) has gain 0, not the solve's
        rounding of it."""
        theta_cols = self.columns(braked, thetas)
        x = np.column_stack(self.fixed + theta_cols)
        scale = np.linalg.norm(x, axis=0)
        zero = scale == 0.0
        scale[zero] = 1.0
        coef, *_ = np.linalg.lstsq(x / scale, self.target, rcond=None)
        coef[zero] = 0.0
        residual = self.target - (x / scale) @ coef
        gains = (coef / scale)[len(self.fixed) :]
        return float(residual @ residual), gains


def dense_window(
    t: FloatArray,
    speeds_kmh: FloatArray,
    pressures: FloatArray,
    braked: npt.NDArray[np.bool_],
    params: OnsetParams,
    torque: FloatArray | None,
    driven: npt.NDArray[np.bool_] | None,
    slope: FloatArray | None,
    transfer: FloatArray | None = None,
    lags: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, DenseDesign] | None:
    """The fit's window: up to the first sample where a braked wheel's reconstructed
    pressure, taken its lag before (F8), reaches p_hi (None if that leaves fewer than 8
    blocks): its times, the braked wheels' pressures and the design."""
    idx = [j for j in range(speeds_kmh.shape[0]) if braked[j]]
    p_hat = dequantize_rows(t, pressures[idx])
    if lags is not None:
        p_hat = np.array(
            [np.interp(t - lags[j], t, row) for j, row in zip(idx, p_hat, strict=True)]
        )
    end = t.size
    for i in range(t.size):
        if p_hat[:, i].max() >= params.p_hi_bar:
            end = i
            break
    if end // params.downsample < 8:
        return None
    dense = DenseDesign(
        t[:end],
        speeds_kmh[:, :end],
        p_hat[:, :end],
        params,
        None if torque is None else torque[:end],
        driven,
        None if slope is None else slope[:end],
        None if transfer is None else [float(c) for c in transfer],
        idx,
    )
    return t[:end], p_hat[:, :end], dense


def reference_fit(
    t: FloatArray,
    speeds_kmh: FloatArray,
    pressures: FloatArray,
    braked: npt.NDArray[np.bool_],
    theta0: FloatArray,
    params: OnsetParams,
    torque: FloatArray | None = None,
    driven: npt.NDArray[np.bool_] | None = None,
    slope: FloatArray | None = None,
    transfer: FloatArray | None = None,
    lags: FloatArray | None = None,
    trace: dict[str, object] | None = None,
) -> list[tuple[float, float, float, float, bool, str] | None]:
    """What fit_event returns, as (theta, variance, gain, t_cross, ok, why) per wheel.
    ``trace``, if given, receives each wheel's last fine profile (``profiles``, by
    braked position) and the SS at the thetas (``ss_min``)."""
    n = speeds_kmh.shape[0]
    out: list[tuple[float, float, float, float, bool, str] | None] = [None] * n
    idx = [j for j in range(n) if braked[j]]
    if not idx or (speeds_kmh <= 1.0).any():
        return out
    window = dense_window(
        t, speeds_kmh, pressures, braked, params, torque, driven, slope, transfer, lags
    )
    if window is None:
        for j in idx:
            out[j] = (float(theta0[j]), math.inf, 0.0, float(t[0]), False, "short_window")
        return out
    t, p_hat, dense = window
    nbr = len(idx)
    hi = params.p_hi_bar - 0.05
    coarse = np.arange(0.0, hi + 1e-9, params.coarse_step_bar).tolist()
    start = [min(max(float(theta0[j]), 0.0), hi) for j in idx]

    # the start: the current thetas, or the best common theta (every other coarse one,
    # all gains positive) if it fits better
    best_ss, best_theta = math.inf, 0.0
    for c in coarse[:: max(1, round(0.05 / params.coarse_step_bar))]:
        ss, gains = dense.fit(idx, [c] * nbr)
        if (gains > 0).all() and ss < best_ss:
            best_ss, best_theta = ss, c
    theta = [best_theta] * nbr if best_ss < dense.fit(idx, start)[0] else list(start)

    def score(pos: int, c: float) -> float:
        """SS with wheel pos at c and the others where they are; infinite unless its
        slip gain and the brake gain are both positive (a hinge that never opens has
        gain 0)."""
        trial = list(theta)
        trial[pos] = c
        ss, gains = dense.fit(idx, trial)
        return ss if gains[pos] > 0 and gains[-1] > 0 else math.inf

    # the coordinate descent
    profiles: dict[int, tuple[list[float], list[float]]] = {}
    seen: dict[int, list[float]] = {}
    for _sweep in range(params.sweeps):
        for pos in range(nbr):
            others = theta[:pos] + theta[pos + 1 :]
            if seen.get(pos) == others:
                continue
            seen[pos] = others
            ss_coarse = [score(pos, c) for c in coarse]
            i = int(np.argmin(ss_coarse))
            if not math.isfinite(ss_coarse[i]):
                continue
            step = params.coarse_step_bar
            lo, top = max(0.0, coarse[i] - 2 * step), min(hi, coarse[i] + 2 * step)
            fine = np.arange(lo, top + 1e-9, params.fine_step_bar).tolist()
            ss_fine = [score(pos, c) for c in fine]
            theta[pos] = fine[int(np.argmin(ss_fine))]
            profiles[pos] = (fine, ss_fine)

    # the verdicts
    ss_min, gains = dense.fit(idx, theta)
    if trace is not None:
        trace.update(profiles=profiles, ss_min=ss_min)
    dof = max(1, dense.rows - (len(dense.fixed) + nbr + 1) - nbr)
    sigma2 = ss_min / dof
    step_s = float(t[-1] - t[0]) / max(1, t.size - 1)
    for pos, j in enumerate(idx):
        th = theta[pos]
        without = list(theta)
        without[pos] = math.inf  # a hinge that never opens: no slip, no brake share
        evidence = (dense.fit(idx, without)[0] - ss_min) / sigma2 if sigma2 > 0 else 0.0
        reached = [i for i in range(t.size) if p_hat[pos, i] >= th]
        t_cross = float(t[reached[0]]) if reached else float(t[-1])
        above_s = sum(1 for i in range(t.size) if p_hat[pos, i] > th) * step_s
        rise = float(p_hat[pos].max()) - th
        fine, ss_fine = profiles.get(pos, ([th], [math.inf]))
        var = curvature_variance(fine, ss_fine, sigma2) * params.variance_inflation
        why = ""
        if gains[pos] <= 0 or gains[-1] <= 0 or evidence < params.min_evidence:
            why = "no_brake_response"
        elif th <= 1e-9 or th >= hi - 1e-9:
            why = "onset_at_search_limit"
        elif above_s < params.min_above_s or rise < params.min_rise_bar:
            why = "too_little_above_onset"
        elif not math.isfinite(var):
            why = "flat_profile"
        out[j] = (th, var, float(gains[pos]), t_cross, not why, why)
    return out


def curvature_window(ss: list[float]) -> tuple[int, int, int]:
    """The minimum of a profile and the up to 11 points around it (lo, hi)."""
    i = int(np.argmin(ss))
    return i, max(0, i - 5), min(len(ss), i + 6)


def curvature_variance(grid: list[float], ss: list[float], sigma2: float) -> float:
    """(F7) sigma^2 / a, a the leading coefficient of the least-squares parabola through
    the up to 11 points around the profile's minimum; infinite if fewer than 3, any
    infinite, or a <= 0."""
    i, lo, hi = curvature_window(ss)
    if hi - lo < 3 or not all(math.isfinite(s) for s in ss[lo:hi]):
        return math.inf
    x = np.array(grid[lo:hi]) - grid[i]
    y = np.array(ss[lo:hi]) - ss[i]
    a = float(np.polyfit(x, y, 2)[0])
    return sigma2 / a if a > 0 else math.inf
