"""Each wheel's application pressure from the whole event: a joint slip hinge fit.

The thesis reads the pressure at one point of deviation (ch. 7.3.3, ch. 8) and
names why that falls short (ch. 9): the derivative smears the onset, the pressure
is truncated, and under all-wheel braking the wheels change each other's
deceleration. This fit answers all three from the wheel speeds and pressures of
the whole event, up to a pressure ``p_hi``.

Model. A wheel's speed is the body's speed B times one minus its longitudinal
slip (linear tyre, ch. 4.4.7): below its application pressure ``theta_j`` a brake
makes no force (eq. 8), above it force and slip grow linearly with the hinge
``h_j = (p_j - theta_j)+``. Two streams of equations share the thetas:

* relative, per wheel (km/h): y_j = v_j - vbar = c_j + vbar sum_k K_k (1/n - [j = k]) h_k
  + Q (d_j - mean d) T. Subtracting the mean removes the body speed, and with it
  slope, drag and every braked wheel's pull on all the others (ch. 9's coupling);
* body (km/h): vbar = B0 + a0 t - G sum_k integral(h_k) - vbar/n sum_k K_k h_k
  + S integral(slope) + R integral(T): eq. 29-30 integrated, with the slope and
  driveline torque signals as regressors whose gains are fitted (the signals are
  biased, ch. 7.3.2), so it also tells *when* the first brake bit. One brake gain
  G serves all wheels: per-wheel gains of nearly identical pressure traces are
  collinear and would overfit; the brakes of one vehicle are alike, their
  thresholds are what differ.

For fixed thetas all of it is linear in (c, Q, B0, a0, S, R, K, G); the thetas are
found by coordinate descent, each wheel's scored over a whole grid at once (the
residual after projecting out the other columns, :meth:`_Design.profile`), then
refined. Pressures are first reconstructed below the truncation step
(:mod:`apest.core.dequantize`). The curvature of the residual profile gives each
theta's variance, which the variance-aware filter uses.

The fit is pure numpy on arrays the estimator buffered; it runs once per
braking event, not per tick, in 1-3 ms (about 1 ms per braked wheel). A score
never builds a column of the full row length (:class:`_Design`), so the time
goes to a few hundred small numpy calls, not to arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.core.dequantize import dequantize_rows
from apest.core.params import OnsetParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class WheelFit:
    """One wheel's result: theta (bar), its variance, slip gain, and where it was crossed."""

    theta: float
    variance: float
    gain: float
    t_cross: float
    ok: bool
    why: str = ""


def _block_mean(x: FloatArray, m: int) -> FloatArray:
    """Average consecutive blocks of m samples along the last axis (tail dropped)."""
    if m <= 1:
        return x
    n = x.shape[-1] // m
    out: FloatArray = np.add.reduce(x[..., : n * m].reshape(*x.shape[:-1], n, m), axis=-1) / m
    return out


def _orthonormal(a: FloatArray) -> FloatArray:
    """An orthonormal basis of the span of ``a``'s columns (dependent columns dropped).

    >>> a = np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 1.0], [1.0, 2.0, 2.0]])
    >>> _orthonormal(a).shape                    # the second column repeats the first
    (3, 2)
    """
    norms = np.sqrt(np.einsum("ij,ij->j", a, a))
    keep = norms > 0.0
    if keep.all():  # the usual case: one QR
        q, r = np.linalg.qr(a)
        if (np.abs(np.diag(r)) > 1e-9 * norms).all():
            out: FloatArray = q
            return out
    while True:
        q, r = np.linalg.qr(a[:, keep])
        indep = np.abs(np.diag(r)) > 1e-9 * norms[keep]
        if indep.all():
            out = q
            return out
        keep[np.flatnonzero(keep)[~indep]] = False


@dataclass(frozen=True, slots=True)
class _Columns:
    """Braked wheels' two columns for some of their thetas (the last axis: theta).

    ``feat[0]`` and ``feat[1]`` hold the features (:class:`_Design`, one per row)
    of a wheel's slip column and of its share of the brake column; ``hh``, ``hi``,
    ``ii`` are their products with each other (slip.slip and brake.brake with the
    ridge), ``b_h`` and ``b_i`` their products with the residual r0 on the fixed
    columns. With several wheels, the wheel is the axis before the feature one.
    """

    feat: FloatArray
    hh: FloatArray
    hi: FloatArray
    ii: FloatArray
    b_h: FloatArray
    b_i: FloatArray

    def wheel(self, b: int) -> _Columns:
        """Wheel b's thetas (a view)."""
        return _Columns(self.feat[:, b], *(getattr(self, f)[b] for f in _SCALARS))

    def thetas(self, cols: list[int] | slice) -> _Columns:
        """These thetas of every wheel (a copy)."""
        feat = np.array(self.feat[..., cols])
        return _Columns(feat, *(np.array(getattr(self, f)[:, cols]) for f in _SCALARS))

    def join(self, other: _Columns) -> _Columns:
        """One wheel's thetas, then ``other``'s (a copy)."""
        return _Columns(
            np.concatenate([self.feat, other.feat], axis=-1),
            *(np.concatenate([getattr(self, f), getattr(other, f)]) for f in _SCALARS),
        )

    def put(self, b: int, other: _Columns, i: int) -> None:
        """Set wheel b's (only) theta to ``other``'s theta i."""
        self.feat[:, b, :, 0] = other.feat[:, :, i]
        for f in _SCALARS:
            getattr(self, f)[b, 0] = getattr(other, f)[i]


_SCALARS = ("hh", "hi", "ii", "b_h", "b_i")


class _Design:
    """The event's two streams of equations, reduced to small features (module doc).

    The columns the thetas drive are the braked wheels' slip columns, wheel k's
    with relative part contrast[:, k] (outer) hb_k and body part -wb hb_k / n
    (hb_k: the block means of wheel k's hinge, times vbar), and the shared brake
    column, body rows only, -wb times the summed block means of the hinge
    integrals: each is one nb-long vector u with fixed weights in the two streams.
    The fixed columns are relative (a wheel's intercept, the driven wheels'
    torque) or body columns (1, t, the integrals of torque and slope), so the
    projection that removes them splits too: in the relative rows it centres u
    and removes its part along the centred torque, in the body rows it removes
    u's part in the span of the body columns.

    So each column becomes one feature vector [centred u | projected u | u . the
    centred torque], in coordinates in which the projected columns' inner
    products (the normal matrix M) are dot products weighted by ``mask`` (the
    relative parts of two wheels' slips meet with weight -1/n, of one wheel's
    with 1 - 1/n) and their products with the residual r0 on the fixed columns
    (b) are dot products with r0's own coordinates. A score never builds a
    column of the full length. The hinges are zero before the first pressure
    above zero, so the coordinates are the blocks from there on (``on``) and one
    or a few for the blocks before.
    """

    def __init__(
        self,
        t: FloatArray,
        speeds: FloatArray,
        p_hat: FloatArray,
        params: OnsetParams,
        torque: FloatArray | None,
        driven: BoolArray | None,
        slope: FloatArray | None,
    ) -> None:
        """``p_hat``: the braked wheels' pressures only (row b: the b-th braked wheel)."""
        n = speeds.shape[0]
        m = params.downsample
        wb = params.body_weight
        self.m, self.n = m, n
        dt = np.zeros(t.size)
        np.subtract(t[1:], t[:-1], out=dt[1:])
        nb = t.size // m
        vbar_full = np.add.reduce(speeds, axis=0) / n
        y = _block_mean(speeds - vbar_full, m)  # n x nb relative streams
        # the block means of vbar, t, and of the running integrals of torque and slope
        series = [vbar_full, t - t[0]]
        if torque is not None:
            series += [np.cumsum(torque * dt), torque]
        if slope is not None:
            series.append(np.cumsum(slope * dt))
        means = _block_mean(np.stack(series), m)
        vbar = means[0]
        body = [np.ones(nb), means[1]]
        if torque is not None:
            body.append(means[2])
        if slope is not None:
            body.append(means[-1])
        self.nb, self.rows = nb, n * nb + nb
        self.n_fixed = n + len(body)  # with the intercepts (and the driven torque, below)
        qb = _orthonormal(np.column_stack(body))
        r0_body = wb * vbar - qb @ (qb.T @ (wb * vbar))
        r0_rel = y - (np.add.reduce(y, axis=1) / nb)[:, None]
        d_hat, tau = np.zeros(n), np.zeros(nb)
        if torque is not None and driven is not None and np.any(driven):
            self.n_fixed += 1
            d = driven.astype(float) - driven.mean()
            tau_b = means[3]
            tau_c = tau_b - tau_b.sum() / nb  # the torque column less its part in the intercepts
            nd, nt = math.sqrt(float(d @ d)), math.sqrt(float(tau_c @ tau_c))
            if nd > 0.0 and nt > 1e-9 * math.sqrt(float(tau_b @ tau_b)):
                d_hat, tau = d / nd, tau_c / nt
                r0_rel -= np.outer(d_hat, tau) * float(d_hat @ r0_rel @ tau)
        self.ss0 = float(np.sum(r0_rel * r0_rel) + r0_body @ r0_body)  # SS on the fixed alone
        # the first block where a braked wheel's hinge can be nonzero (theta >= 0)
        rise = np.flatnonzero(np.max(p_hat, axis=0) > 0.0)
        b0 = min(int(rise[0]) // m, nb) if rise.size else 0
        self.on = on = nb - b0
        self.p = p_hat[:, b0 * m : nb * m]
        # per block, three weightings of its m samples: the sum, the integral (dt), and the
        # integral's block mean (sample r is in m - r of the block's m partial sums)
        block_dt = dt[b0 * m : nb * m].reshape(on, m)
        partial = np.arange(m, 0, -1) / m
        self.weights = np.stack([np.ones((on, m)), block_dt, block_dt * partial], axis=1)
        self.vbar_m = (vbar[b0:] / m)[:, None]
        self.work = np.empty(0)
        self.qb = qb[b0:]
        self.qb_t = np.ascontiguousarray(self.qb.T)
        # the blocks before: a centred u is -mean there (one coordinate, -sqrt(b0) mean),
        # a projected u lies in span(qb[:b0]) = span(q_pre) (coordinates -r_pre qb' u)
        if b0:
            q_pre, r_pre = np.linalg.qr(qb[:b0])
        else:
            q_pre, r_pre = np.zeros((0, 0)), np.zeros((0, qb.shape[1]))
        self.r_pre_neg = -r_pre
        self.sqrt_b0 = float(np.sqrt(b0))
        # the feature vector: [centred u (on + 1) | projected u (on + k) | u . tau]
        self.rel = on + 1
        self.body = slice(self.rel, self.rel + on + r_pre.shape[0])
        self.width = self.body.stop + 1
        self.mask = np.ones(self.width)  # weights of a dot product of two wheels' features
        self.mask[: self.rel] = -1.0 / n
        self.mask[-1] = -1.0
        self.tau = tau[b0:]
        self.tq_weight = -d_hat  # a slip's torque feature: (1/n - e_k) . d_hat = -d_hat[k]
        self.w_kinds = np.array([-wb / n, -wb])[:, None, None, None]  # body: slip, brake
        # r0 in the same coordinates (b = features . these); the relative part per wheel
        pre = r0_rel[:, :b0].sum(axis=1, keepdims=True) / max(self.sqrt_b0, 1.0)
        self.r0_rel = (1.0 / n - np.eye(n)) @ np.hstack([r0_rel[:, b0:], pre])
        self.r0_body = np.concatenate([r0_body[b0:], q_pre.T @ r0_body[:b0]])
        self.r0_tau = float(d_hat @ r0_rel @ tau)  # zero but for rounding
        self.ridge = 1e-12

    def columns(self, wheels: list[int], ps: list[int], th: FloatArray) -> _Columns:
        """The two columns of each braked wheel in ``wheels`` (``ps``: those wheels'
        indices among all n) for each theta in ``th`` (C, or one row of C per wheel).

        Time runs along the first axis of the hinge and features along the first
        of the columns, so every sum is a vector operation over the thetas; a
        block's mean of the running integral is the sum of the blocks before plus
        its own samples, each weighted by how many of the block's partial sums
        include it.
        """
        nw, on, m, c = len(wheels), self.on, self.m, th.shape[-1]
        size = nw * on * m * c
        if self.work.size < size:  # the hinges of every (wheel, theta), reused
            self.work = np.empty(size)
        h = self.work[:size].reshape(nw, on * m, c)
        p = self.p[wheels[0] : wheels[0] + 1] if nw == 1 else self.p[wheels]
        np.subtract(p[:, :, None], th.reshape(-1, 1, c), out=h)
        np.maximum(h, 0.0, out=h)
        s = np.matmul(self.weights, h.reshape(nw, on, m, c))  # nw x on x 3 x c
        u = np.empty((2, nw, on, c))  # hb, then the block means of the integral
        np.multiply(s[:, :, 0], self.vbar_m, out=u[0])
        u[1] = s[:, :, 2]
        u[1, :, 1:] += np.cumsum(s[:, :-1, 1], axis=1)
        hb = u[0]
        k = np.matmul(self.qb_t, u)  # 2 x nw x q x c: the parts in the body columns
        rel, body = self.rel, self.body
        f = np.zeros((2, nw, self.width, c))  # slip features, then brake features
        mean = hb.sum(axis=1) / self.nb
        np.subtract(hb, mean[:, None], out=f[0, :, :on])
        np.multiply(mean, -self.sqrt_b0, out=f[0, :, on])
        np.multiply(self.tq_weight[ps][:, None], self.tau @ hb, out=f[0, :, -1])
        np.multiply(u - self.qb @ k, self.w_kinds, out=f[:, :, rel : rel + on])
        np.multiply(self.r_pre_neg @ k, self.w_kinds, out=f[:, :, rel + on : body.stop])
        rho, tq = f[0, :, :rel], f[0, :, -1]
        g = np.einsum("awlc,bwlc->abwc", f[:, :, body], f[:, :, body])  # body products
        hh = (1.0 - 1.0 / self.n) * np.einsum("wlc,wlc->wc", rho, rho) + (g[0, 0] + self.ridge)
        hh -= tq * tq
        rb = self.r0_body @ f[:, :, body]  # 2 x nw x C
        b_h = np.einsum("wlc,wl->wc", rho, self.r0_rel[ps]) + rb[0] - self.r0_tau * tq
        return _Columns(f, hh, g[0, 1], g[1, 1] + self.ridge, b_h, rb[1])

    def full(self, cols: _Columns, keep: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """SS and gains (K..., G) with every braked wheel's theta given, for C candidates.

        ``cols`` holds each braked wheel's columns per candidate (B x L x C, or
        B x L x 1 for the same columns in all); a candidate's wheel b takes part as
        ``keep[c, b]`` (1, or 0: no brake at all; None: all 1).
        """
        nbr = cols.feat.shape[1]
        if keep is None:
            slip, brake = cols.feat[0].transpose(2, 0, 1), cols.feat[1].sum(axis=0).T
            hh, b_h, b_i = cols.hh, cols.b_h, cols.b_i.sum(axis=0)
        else:
            kt = keep.T  # B x C
            slip = (cols.feat[0] * kt[:, None, :]).transpose(2, 0, 1)  # C x B x L
            brake = (cols.feat[1] * kt[:, None, :]).sum(axis=0).T  # C x L: the brake column
            hh, b_h = cols.hh * kt + (1.0 - kt) * self.ridge, cols.b_h * kt
            b_i = (cols.b_i * kt).sum(axis=0)
        c = slip.shape[0]
        m = np.empty((c, nbr + 1, nbr + 1))
        m[:, :nbr, :nbr] = np.matmul(slip * self.mask, slip.transpose(0, 2, 1))
        diag = np.arange(nbr)
        m[:, diag, diag] = hh.T  # (with the ridge)
        m[:, :nbr, nbr] = m[:, nbr, :nbr] = np.einsum("cbl,cl->cb", slip, brake)
        m[:, nbr, nbr] = np.einsum("cl,cl->c", brake, brake) + self.ridge
        b = np.empty((c, nbr + 1))
        b[:, :nbr] = b_h.T
        b[:, nbr] = b_i
        coef: FloatArray = np.linalg.solve(m, b[..., None])[..., 0]
        ss: FloatArray = self.ss0 - np.einsum("cs,cs->c", b, coef)
        return ss, coef

    def others(
        self, pos: int, cur: _Columns
    ) -> tuple[FloatArray, FloatArray, FloatArray, tuple[float, float, float]]:
        """The other braked wheels' columns at their thetas (``cur``, row b: braked wheel
        b), eliminated for wheel ``pos``'s profiles (:meth:`profile`).

        Returns ``psi`` ((f + 1) x L), ``g`` (f x (f + 1)), ``off`` (2 x f x 1) and
        ``const``. A candidate's slip and brake features times psi are their
        products with the f other slips and with the others' share of the brake
        column (rest); with ``off`` added (rest's products with the other slips),
        the products of the candidate's two columns with the other slips, y. g'y
        is M^-1 y (M: the other slips' normal matrix), then b'M^-1 y.
        ``const``: [rest . r0, rest . rest, b' M^-1 b].
        """
        f = [i for i in range(cur.hh.shape[0]) if i != pos]
        nf = len(f)
        sel = cur.feat[..., 0][:, f]  # 2 x f x L
        slip, rest = sel[0], sel[1].sum(axis=0)  # rest: the others' share of the brake column
        psi = np.concatenate([slip * self.mask, rest[None]])  # (f + 1) x L
        a = (slip @ psi.T).tolist()  # the other slips' normal matrix, then products with rest
        hh_all, bh_all, bi_all = (x[:, 0].tolist() for x in (cur.hh, cur.b_h, cur.b_i))
        b_f = [bh_all[i] for i in f]
        for i, o in enumerate(f):
            a[i][i] = hh_all[o]
        inv = _small_inverse([row[:nf] for row in a])
        z = [sum(v * w for v, w in zip(row, b_f, strict=True)) for row in inv]  # M^-1 b
        g = np.array([[*row, zi] for row, zi in zip(inv, z, strict=True)]).reshape(nf, nf + 1)
        off = np.array([[0.0] * nf, [row[nf] for row in a]]).reshape(2, nf, 1)
        q = sum(v * w for v, w in zip(b_f, z, strict=True))
        return psi, g, off, (sum(bi_all[i] for i in f), float(rest @ rest), q)

    def profile(
        self,
        cand: _Columns,
        psi: FloatArray,
        g: FloatArray,
        off: FloatArray,
        const: tuple[float, float, float],
    ) -> FloatArray:
        """SS for each of ``cand``'s thetas of one wheel, the others fixed (:meth:`others`).

        Only that wheel's slip column and the brake column change with its theta:
        the other slips are eliminated (a Schur complement) and the 2 x 2 normal
        equations of the two are solved in closed form. A candidate whose two gains
        are not both positive is physically impossible (a brake cannot speed a
        wheel up) and scores infinity.
        """
        nf = psi.shape[0] - 1
        x = np.matmul(psi, cand.feat)  # 2 x (f + 1) x C: with the other slips, then rest
        y = x[:, :nf] + off  # products with the other slips (of the slip; of the brake)
        v = np.matmul(g.T, y)  # y M^-1, then y M^-1 b
        e = np.einsum("afc,bfc->abc", v[:, :nf], y)
        s_hh = cand.hh - e[0, 0]
        s_hg = cand.hi + x[0, nf] - e[0, 1]
        b_rest, gg, q = const
        s_gg = cand.ii + 2.0 * x[1, nf] + gg - e[1, 1]
        r_h = cand.b_h - v[0, nf]
        r_g = cand.b_i + b_rest - v[1, nf]
        det = s_hh * s_gg - s_hg * s_hg
        k_h = (s_gg * r_h - s_hg * r_g) / det
        k_g = (s_hh * r_g - s_hg * r_h) / det
        ss = (self.ss0 - q) - (k_h * r_h + k_g * r_g)
        out: FloatArray = np.where(np.minimum(k_h, k_g) > 0.0, ss, np.inf)
        return out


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
) -> list[WheelFit | None]:
    """Fit the thetas of the ``braked`` wheels over one event (see :func:`fit_steps`)."""
    steps = fit_steps(t, speeds_kmh, pressures, braked, theta0, params, torque, driven, slope)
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
) -> Generator[None, None, list[WheelFit | None]]:
    """Fit the thetas of the ``braked`` wheels over one event (None for the others).

    A generator that returns the fits; it yields once, before the descent (the
    whole fit takes 1-3 ms, so each step is well under one 100 Hz tick). ``t``
    (T,), ``speeds_kmh`` and ``pressures`` (n x T) from ``pre_s`` before the
    first rise on; the window is cut where a braked wheel reaches ``p_hi_bar``.
    ``theta0`` is one start of the descent (the current estimates; the best
    common theta is the other). ``torque`` (driveline torque at the
    ``driven`` wheels) and ``slope`` (% grade) are optional regressors.
    """
    n, _ = speeds_kmh.shape
    out: list[WheelFit | None] = [None] * n
    idx_b = [int(i) for i in np.flatnonzero(braked)]
    if not idx_b or np.any(speeds_kmh <= 1.0):
        return out
    p_hat = dequantize_rows(t, pressures[idx_b])  # row b: wheel idx_b[b]
    reach = np.flatnonzero(np.max(p_hat, axis=0) >= params.p_hi_bar)
    end = int(reach[0]) if reach.size else t.size
    if end // params.downsample < 8:
        for j in idx_b:
            out[j] = WheelFit(float(theta0[j]), np.inf, 0.0, float(t[0]), False, "short_window")
        return out
    tt, ph = t[:end], p_hat[:, :end]
    des = _Design(
        tt,
        speeds_kmh[:, :end],
        ph,
        params,
        None if torque is None else torque[:end],
        driven,
        None if slope is None else slope[:end],
    )
    nbr = len(idx_b)
    wheels = list(range(nbr))
    hi = params.p_hi_bar - 0.05
    coarse = np.arange(0.0, hi + 1e-9, params.coarse_step_bar)
    nc = coarse.size
    theta = np.clip(np.asarray(theta0, dtype=float)[idx_b], 0.0, hi)  # by braked position
    # every braked wheel's columns on the coarse grid (and, last, at its start theta), once:
    # they do not depend on the other wheels
    grid = des.columns(
        wheels, idx_b, np.hstack([np.broadcast_to(coarse, (nbr, nc)), theta[:, None]])
    )
    # the better start: the current thetas, or the best common theta (every other coarse
    # theta for all wheels at once, all gains > 0)
    sub = [*range(0, nc, max(1, round(0.05 / params.coarse_step_bar))), nc]
    ss_c, coef_c = des.full(grid.thetas(sub))
    ss_c[:-1] = np.where(np.all(coef_c[:-1] > 0.0, axis=1), ss_c[:-1], np.inf)
    i_c = int(np.argmin(ss_c[:-1]))
    start = nc
    if ss_c[i_c] < ss_c[-1]:
        theta[:] = float(coarse[sub[i_c]])
        start = sub[i_c]
    cur = grid.thetas(slice(start, start + 1))  # B x 1: every wheel at its theta
    coarse_cols = [grid.wheel(b) for b in wheels]
    yield
    # coordinate descent; a wheel's profile depends only on the others' thetas, so it is
    # recomputed only if one of them moved since (it would come out the same). A later
    # sweep scores the coarse grid and the last refined grid at once: the coarse
    # minimum usually stays where it was
    profiles: dict[int, tuple[FloatArray, FloatArray]] = {}
    seen: dict[int, list[float]] = {}
    fines: dict[tuple[int, int], tuple[FloatArray, _Columns, _Columns]] = {}
    last: dict[int, int] = {}
    for _sweep in range(params.sweeps):
        for pos in wheels:
            others = theta.tolist()
            del others[pos]
            if seen.get(pos) == others:
                continue
            seen[pos] = others
            elim = des.others(pos, cur)
            before = fines.get((pos, last[pos])) if pos in last else None
            ss = des.profile(coarse_cols[pos] if before is None else before[2], *elim)
            i_best = int(np.argmin(ss[:nc]))
            if not math.isfinite(ss[i_best]):
                continue
            if before is not None and i_best == last[pos]:
                fine, cand, _ = before
                ss_f = ss[nc + 1 :]
            else:
                if (pos, i_best) not in fines:
                    best = coarse[i_best]
                    fine = np.arange(
                        max(0.0, best - 2 * params.coarse_step_bar),
                        min(hi, best + 2 * params.coarse_step_bar) + 1e-9,
                        params.fine_step_bar,
                    )
                    cand = des.columns([pos], [idx_b[pos]], fine).wheel(0)
                    joined = coarse_cols[pos].join(cand) if nbr > 1 else cand
                    fines[pos, i_best] = (fine, cand, joined)
                fine, cand, _ = fines[pos, i_best]
                ss_f = des.profile(cand, *elim)
            last[pos] = i_best
            i_f = int(np.argmin(ss_f))
            theta[pos] = fine[i_f]
            cur.put(pos, cand, i_f)
            profiles[pos] = (fine, ss_f)
    # the fit at the thetas (row 0), and without each wheel's brake at all (row 1 + its
    # position): the evidence is how much worse the fit gets without it
    keep = np.ones((nbr + 1, nbr))
    keep[np.arange(1, nbr + 1), wheels] = 0.0
    ss_all, coef_all = des.full(cur, keep)
    ss_min = float(ss_all[0])
    dof = max(1, des.rows - (des.n_fixed + nbr + 1) - nbr)
    sigma2 = ss_min / dof
    g_body = float(coef_all[0, -1])
    step = float(tt[-1] - tt[0]) / max(1, tt.size - 1)
    at = ph >= theta[:, None]
    first = np.argmax(at, axis=1)  # the sample each wheel first reached its theta at
    t_cross = np.where(at[wheels, first], tt[first], tt[-1]).tolist()
    above_s = (np.count_nonzero(ph > theta[:, None], axis=1) * step).tolist()
    rise = (ph.max(axis=1) - theta).tolist()
    evidence = ((ss_all[1:] - ss_min) / sigma2).tolist() if sigma2 > 0 else [0.0] * nbr
    k_slips = coef_all[0, :nbr].tolist()
    for pos, k in enumerate(idx_b):
        th = float(theta[pos])
        fine, ss_f = profiles.get(pos, (np.array([th]), np.array([np.inf])))
        var = _curvature_variance(fine, ss_f, th, sigma2) * params.variance_inflation
        ok, why = True, ""
        if k_slips[pos] <= 0 or g_body <= 0 or evidence[pos] < params.min_evidence:
            ok, why = False, "no_brake_response"
        elif th <= 1e-9 or th >= hi - 1e-9:
            ok, why = False, "onset_at_search_limit"
        elif above_s[pos] < params.min_above_s or rise[pos] < params.min_rise_bar:
            ok, why = False, "too_little_above_onset"
        elif not np.isfinite(var):
            ok, why = False, "flat_profile"
        out[k] = WheelFit(th, var, k_slips[pos], t_cross[pos], ok, why)
    return out


def _curvature_variance(grid: FloatArray, ss: FloatArray, theta: float, sigma2: float) -> float:
    """var(theta) = sigma^2 / a for SS(theta) ~ a (theta - theta*)^2 + SS_min near the minimum.

    The quadratic is fitted by least squares to the up to 11 grid points around the
    minimum (the 3 x 3 normal equations on a scaled abscissa, in plain floats: they
    are tiny); a non-finite SS among them leaves the curvature undefined.

    >>> g = np.linspace(0.39, 0.41, 11)
    >>> round(_curvature_variance(g, 4e4 * (g - 0.4) ** 2 + 7.0, 0.4, 2.0), 9)
    5e-05
    """
    i = int(np.argmin(ss))
    lo, hi = max(0, i - 5), min(ss.size, i + 6)
    if hi - lo < 3:
        return float(np.inf)
    ys = ss[lo:hi].tolist()
    if not all(math.isfinite(v) for v in ys):
        return float(np.inf)
    xs = (grid[lo:hi] - theta).tolist()
    scale = max(abs(v) for v in xs)
    if scale <= 0.0:
        return float(np.inf)
    y0 = min(ys)
    s = [0.0] * 5  # sums of u^k, k = 0..4
    r = [0.0] * 3  # sums of u^k (y - y0), k = 0..2
    for xv, yv in zip(xs, ys, strict=True):
        u, w = xv / scale, yv - y0
        uk = 1.0
        for k in range(5):
            s[k] += uk
            if k < 3:
                r[k] += uk * w
            uk *= u
    # the normal equations of y - y0 ~ a u^2 + b u + c, solved for a (Cramer's rule)
    det = _det3(s[4], s[3], s[2], s[3], s[2], s[1], s[2], s[1], s[0])
    if det <= 0.0:
        return float(np.inf)
    a = _det3(r[2], s[3], s[2], r[1], s[2], s[1], r[0], s[1], s[0]) / det / scale**2
    return sigma2 / a if a > 0 else float(np.inf)


def _small_inverse(a: list[list[float]]) -> list[list[float]]:
    """The inverse of a small symmetric positive definite matrix (cofactors up to 3 x 3).

    >>> _small_inverse([[4.0, 2.0], [2.0, 3.0]])
    [[0.375, -0.25], [-0.25, 0.5]]
    """
    n = len(a)
    if n == 0:
        return []
    if n == 1:
        return [[1.0 / a[0][0]]]
    if n == 2:
        (p, q), (_, s) = a
        d = 1.0 / (p * s - q * q)
        return [[s * d, -q * d], [-q * d, p * d]]
    if n == 3:
        (a00, a01, a02), (_, a11, a12), (_, _, a22) = a
        c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
        c11, c12, c22 = a00 * a22 - a02 * a02, a02 * a01 - a00 * a12, a00 * a11 - a01 * a01
        d = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
        return [
            [c00 * d, c01 * d, c02 * d],
            [c01 * d, c11 * d, c12 * d],
            [c02 * d, c12 * d, c22 * d],
        ]
    inverse: list[list[float]] = np.linalg.inv(np.array(a)).tolist()
    return inverse


def _det3(
    a: float, b: float, c: float, d: float, e: float, f: float, g: float, h: float, i: float
) -> float:
    """The determinant of [[a, b, c], [d, e, f], [g, h, i]]."""
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
