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
braking event, not per tick, in about 0.6 ms with one braked wheel, 1.1 ms with
two and 1.8-2.0 ms with four (2 shared cores). A score never builds a column of
the full row length (:class:`_Design`): a column is a short vector of block sums,
and a wheel's whole grid is scored by one small matrix product and a closed form
on a few rows (:meth:`_Design.profile`), so the time goes to moving the coarse
grid's columns through memory and to the number of numpy calls.
"""

from __future__ import annotations

import functools
import math
import operator
import threading
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.core.dequantize import dequantize_rows
from apest.core.params import OnsetParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

#: the scalars after a column's features (:meth:`_Design.columns`): 1, then the
#: products slip.slip and brake.brake (with the ridge), slip.brake, and the products
#: of the slip and of the brake with the residual r0 on the fixed columns
_ONE, _HH, _II, _HI, _BH, _BI = range(6)

#: the running integral's block sums by a triangular matrix product up to this many
#: blocks (fast), by a cumulative sum beyond (its cost grows only linearly)
_TRI_MAX = 64

_SCRATCH = threading.local()


def _scratch(size: int) -> FloatArray:
    """A scratch array of at least ``size`` floats, this thread's own, kept between
    fits: fresh memory of this size costs the kernel a page fault per 4 kB. A user
    writes all it reads (no state is kept in it)."""
    buf: FloatArray | None = getattr(_SCRATCH, "buf", None)
    if buf is None or buf.size < size:
        buf = _SCRATCH.buf = np.empty(max(size, 1 << 16))
    return buf


@dataclass(frozen=True, slots=True)
class WheelFit:
    """One wheel's result: theta (bar), its variance, slip gain, and where it was crossed."""

    theta: float
    variance: float
    gain: float
    t_cross: float
    ok: bool
    why: str = ""


def _orthonormal(a: FloatArray) -> FloatArray:
    """An orthonormal basis of the span of ``a``'s columns (dependent columns dropped).

    Householder QR: the residual on the fixed columns is small next to the body
    stream itself, so the basis must span them to working precision (Cholesky QR
    on the Gram matrix would not, for columns this unlike in scale).

    >>> a = np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 1.0], [1.0, 2.0, 2.0]])
    >>> _orthonormal(a).shape                    # the second column repeats the first
    (3, 2)
    """
    norms = np.sqrt(np.einsum("ij,ij->j", a, a))
    keep = norms > 0.0
    while True:
        q, r = np.linalg.qr(a if keep.all() else a[:, keep])
        indep = np.abs(np.diag(r)) > 1e-9 * norms[keep]
        if indep.all():
            out: FloatArray = q
            return out
        keep[np.flatnonzero(keep)[~indep]] = False


def _inverse_factor(m: list[list[float]]) -> list[list[float]] | None:
    """The inverse W of m's Cholesky factor L (m = L L', so W'W = m^-1; lower
    triangular), or None if a column of L keeps less than 1e-6 of its norm (m is
    nearly singular). m small, symmetric; its lower triangle is read.

    >>> _inverse_factor([[4.0, 2.0], [2.0, 5.0]])
    [[0.5, 0.0], [-0.25, 0.5]]
    >>> _inverse_factor([[1.0, 1.0], [1.0, 1.0]]) is None
    True
    """
    k = len(m)
    low = [[0.0] * k for _ in range(k)]
    for i in range(k):
        row, mi = low[i], m[i]
        for j in range(i):
            rj, acc = low[j], mi[j]
            for t in range(j):
                acc -= row[t] * rj[t]
            row[j] = acc / rj[j]
        d = mi[i]
        for t in range(i):
            d -= row[t] * row[t]
        if not d > 1e-12 * mi[i]:
            return None
        row[i] = math.sqrt(d)
    inv = [[0.0] * k for _ in range(k)]
    for i in range(k):
        li, wi = low[i], inv[i]
        wi[i] = 1.0 / li[i]
        for j in range(i):
            acc = 0.0
            for t in range(j, i):
                acc -= li[t] * inv[t][j]
            wi[j] = acc * wi[i]
    return inv


@dataclass(frozen=True, slots=True)
class _Layout:
    """Where things are in a column (:class:`_Design`) for ``on`` blocks and q body
    coordinates, and the weights that depend on nothing else (read-only arrays)."""

    rows: IntArray  # the features' rows in the working layout (:meth:`_Design.columns`)
    own: FloatArray  # the squares' weights in slip.slip and brake.brake
    hi: FloatArray  # the weights of hb's and ub's products in slip.brake
    cross: FloatArray  # two wheels' columns: their products' weights in slip.slip
    mix_perm: IntArray  # the shuffled and scaled copies of a column (:class:`_Current`)
    mix_scale: FloatArray
    tri: FloatArray | None  # the running sum over the blocks before, if a product


@functools.lru_cache(maxsize=64)
def _layout(on: int, q: int, n: int, wb: float) -> _Layout:
    """:class:`_Layout`; every event with as many blocks shares one.

    A column: hb's blocks and its coordinates along qb (``on`` + q: the slip's
    part), ub's likewise (the brake's), hb's coordinate along the constant, the
    torque feature, the scalars.
    """
    lt = on + 1 + q  # working layout: triples (hb, ub, scratch) per block and coordinate
    pair = on + q
    rows = np.concatenate(
        [
            np.arange(0, 3 * on, 3),
            np.arange(3 * on + 3, 3 * lt, 3),
            np.arange(1, 3 * on, 3),
            np.arange(3 * on + 4, 3 * lt, 3),
            [3 * on],
        ]
    )
    nf = 2 * pair + 2
    d = nf + 6
    bounds = [(0, on), (on, pair), (pair, pair + on), (pair + on, 2 * pair)]
    hb, kh, ub, kb = (np.arange(a, b) for a, b in bounds)
    k0, tq = 2 * pair, 2 * pair + 1
    c_self, c_body = 1.0 - 1.0 / n, (wb / n) ** 2
    own = np.zeros((2, nf))
    own[0, hb] = c_self + c_body
    own[0, k0] = -c_self
    own[0, kh] = -c_body
    own[0, tq] = -1.0
    own[1, ub] = 1.0
    own[1, kb] = -1.0
    hi = np.full(pair, wb / n)
    hi[:on] = -wb / n
    cross = np.zeros(d)
    cross[hb] = -1.0 / n + c_body
    cross[k0] = 1.0 / n
    cross[kh] = -c_body
    cross[tq] = -1.0
    perm = np.zeros((4, d), dtype=np.intp)
    scale = np.zeros((4, d))
    perm[0] = np.arange(d)
    scale[0] = cross
    for r, (dst, src, sb, dst_k, src_k, sk) in enumerate(
        [
            (ub, hb, -wb / n, kb, kh, wb / n),  # the slip with a brake
            (hb, ub, -wb / n, kh, kb, wb / n),  # the brake with a slip
            (ub, ub, 1.0, kb, kb, -1.0),  # the brake with a brake
        ],
        start=1,
    ):
        perm[r, dst], scale[r, dst] = src, sb
        perm[r, dst_k], scale[r, dst_k] = src_k, sk
    tri = np.tri(on, on, -1) if on <= _TRI_MAX else None
    out = _Layout(rows, own, hi, cross, perm, scale, tri)
    for arr in (rows, own, hi, cross, perm, scale, tri):
        if arr is not None:
            arr.flags.writeable = False
    return out


class _Design:
    """The event's two streams of equations, reduced to short columns (module doc).

    The columns the thetas drive are the braked wheels' slip columns, wheel k's
    with relative part contrast[:, k] (outer) hb_k and body part -wb hb_k / n
    (hb_k: the block means of wheel k's hinge, times vbar), and the shared brake
    column, body rows only, ub: -wb times the summed block means of the hinge
    integrals. The fixed columns are relative (a wheel's intercept, the driven
    wheels' torque) or body columns (1, t, the integrals of torque and slope), so
    the projection P that removes them splits too: in the relative rows it
    centres, in the body rows it removes the part in span(qb) (orthonormal).

    The least squares need only products of projected columns, and
    <P a, P b> = a . b - (Q'a) . (Q'b) for Q orthonormal: so a column is kept raw,
    as its blocks from the first pressure above zero on (``on``; the hinges are
    zero before) and its few coordinates along the constant (relative) and along
    qb (body). Every product is then a weighted dot product of two such columns
    (``cross``: a slip with another wheel's slip), or of one with a shuffled copy
    of the other (a slip with a brake); a product with the residual r0 on the
    fixed columns is a dot product with r0's blocks (r0 is projected already). A
    score never builds a column of the full length.

    A column (:meth:`columns`) is D numbers: hb's blocks, ub's, hb's coordinates
    (the constant, qb), ub's (qb), the slip's product with the centred torque, then
    the scalars ``_ONE`` ... ``_BI`` (its products).
    """

    def __init__(
        self,
        t: FloatArray,
        speeds: FloatArray,
        p_hat: FloatArray,
        braked: list[int],
        params: OnsetParams,
        torque: FloatArray | None,
        driven: BoolArray | None,
        slope: FloatArray | None,
    ) -> None:
        """``p_hat``: the braked wheels' pressures only (row b: wheel ``braked[b]``)."""
        n = speeds.shape[0]
        m = params.downsample
        wb = params.body_weight
        self.m, self.n = m, n
        size = t.size
        dt = np.zeros(size)
        np.subtract(t[1:], t[:-1], out=dt[1:])
        nb = size // m
        # the block means of the relative streams, of vbar, t, and of the running
        # integrals of torque and slope (and of the torque)
        rows = n + 2 + (0 if torque is None else 2) + (0 if slope is None else 1)
        x = np.empty((rows, size))
        vbar_full = np.add.reduce(speeds, axis=0) / n
        np.subtract(speeds, vbar_full, out=x[:n])
        x[n] = vbar_full
        np.subtract(t, t[0], out=x[n + 1])
        if torque is not None:
            np.multiply(torque, dt, out=x[n + 2])
            np.cumsum(x[n + 2], out=x[n + 2])
            x[n + 3] = torque
        if slope is not None:
            np.multiply(slope, dt, out=x[-1])
            np.cumsum(x[-1], out=x[-1])
        means = np.dot(x[:, : nb * m].reshape(rows * nb, m), np.full(m, 1.0 / m)).reshape(rows, nb)
        y, vbar = means[:n], means[n]
        body = [np.ones(nb), means[n + 1]]
        if torque is not None:
            body.append(means[n + 2])
        if slope is not None:
            body.append(means[-1])
        self.nb, self.rows = nb, n * nb + nb
        self.n_fixed = n + len(body)  # with the intercepts (and the driven torque, below)
        qb = _orthonormal(np.column_stack(body))
        wv = wb * vbar
        r0_body = wv - qb @ (qb.T @ wv)
        r0_rel = y - (np.add.reduce(y, axis=1) / nb)[:, None]
        d_hat, tau = [0.0] * n, np.zeros(nb)
        if torque is not None and driven is not None and np.any(driven):
            self.n_fixed += 1
            on_d = driven.tolist()
            mean_d = sum(on_d) / n
            d = [float(v) - mean_d for v in on_d]
            tau_b = means[n + 3]
            tau_c = tau_b - tau_b.sum() / nb  # the torque column less its part in the intercepts
            nd, nt = math.sqrt(sum(v * v for v in d)), math.sqrt(float(tau_c @ tau_c))
            if nd > 0.0 and nt > 1e-9 * math.sqrt(float(tau_b @ tau_b)):
                d_hat, tau = [v / nd for v in d], tau_c / nt
                dh = np.array(d_hat)
                r0_rel -= np.outer(dh, tau) * float(dh @ r0_rel @ tau)
        self.ss0 = float(np.sum(r0_rel * r0_rel) + r0_body @ r0_body)  # SS on the fixed alone
        # the first block where a braked wheel's hinge can be nonzero (theta >= 0)
        rise = np.flatnonzero(np.max(p_hat, axis=0) > 0.0)
        b0 = min(int(rise[0]) // m, nb) if rise.size else 0
        self.on = on = nb - b0
        # the braked wheels' pressures from there
        self.p_t = np.ascontiguousarray(p_hat[:, b0 * m : nb * m])  # wheels x samples
        # per block, three weightings of its m samples: the mean times vbar (hb), the
        # integral's block mean (sample r is in m - r of the block's m partial sums) and
        # the integral's sum (dt), the brake's -wb in both
        block_dt = dt[b0 * m : nb * m].reshape(on, m)
        self.weights = w = np.empty((on, 3, m))
        w[:, 0] = (vbar[b0:] / m)[:, None]
        np.multiply(block_dt, np.arange(m, 0, -1) * (-wb / m), out=w[:, 1])
        np.multiply(block_dt, -wb, out=w[:, 2])
        # the coordinates: along the constant over all nb blocks, then along qb
        q = qb.shape[1]
        self.qx_t = np.empty((1 + q, on))
        self.qx_t[0] = 1.0 / math.sqrt(nb)
        self.qx_t[1:] = qb[b0:].T
        self.lay = _layout(on, q, n, float(wb))
        self.lt = on + 1 + q
        self.nf = nf = 2 * (on + q) + 2  # the features; the scalars follow
        self.d = nf + 6
        self.tau = tau[b0:]
        self.torque_feature = any(d_hat)
        self.tq_weight = np.array([-d_hat[j] for j in braked])  # (1/n - e_k) . d_hat = -d_hat[k]
        # r0's products: with a slip (hb's blocks: the relative and the body part; the
        # torque feature) and with the brake (ub's blocks), per braked wheel
        self.r0 = np.zeros((len(braked), 2, nf))
        r0_on = r0_rel[:, b0:]
        slip_r0 = self.r0[:, 0, :on]
        np.subtract(np.add.reduce(r0_on, axis=0) / n, r0_on[braked], out=slip_r0)  # contrasts
        slip_r0 += (-wb / n) * r0_body[b0:]
        if self.torque_feature:  # zero but for rounding
            self.r0[:, 0, nf - 1] = -float(np.array(d_hat) @ r0_rel @ tau)
        self.r0[:, 1, on + q : 2 * on + q] = r0_body[b0:]
        self.ridge = 1e-12

    def columns(self, wheels: list[int], th: FloatArray) -> FloatArray:
        """The columns (D x nw x C) of each braked wheel in ``wheels`` for its thetas
        ``th`` (nw x C, or C for one wheel).

        The hinges of every (wheel, theta) are one matrix (samples first), so every
        sum is one product over them: each block's three weightings, the running
        integral's block means (the blocks before plus the block's own), the
        coordinates (worked out in triples: hb, ub, scratch per block and per
        coordinate), the squares' weighted sums.
        """
        nw, c = len(wheels), th.shape[-1]
        on, m, lt, nf, lay = self.on, self.m, self.lt, self.nf, self.lay
        x = nw * c
        n_h, n_f = max(on * m, 4 * on) * x, 3 * lt * x
        work = _scratch(n_h + n_f)  # the hinges, then the triples; all written before read
        h = work[: on * m * x].reshape(on * m, x)
        spare = work[:n_h].reshape(-1, x)  # once the hinges are summed
        # p - theta for every (sample; wheel, theta)
        p = self.p_t[wheels[0] : wheels[0] + 1] if nw == 1 else self.p_t[wheels]
        np.subtract(p.T[:, :, None], th.reshape(nw, c), out=h.reshape(-1, nw, c))
        np.maximum(h, 0.0, out=h)
        f = work[n_h : n_h + n_f].reshape(lt, 3, x)
        np.matmul(self.weights, h.reshape(on, m, x), out=f[:on])  # hb, ub's own part, dt sums
        if lay.tri is not None:  # the running integral's block means
            f[:on, 1] += np.dot(lay.tri, f[:on, 2], out=spare[:on])
        else:
            f[1:on, 1] += np.cumsum(f[: on - 1, 2], axis=0, out=spare[: on - 1])
        np.matmul(self.qx_t, f[:on].reshape(on, 3 * x), out=f[on:].reshape(lt - on, 3 * x))
        out = np.empty((nf + 6, nw, c))
        feat = out[:nf].reshape(nf, x)
        np.take(f.reshape(3 * lt, x), lay.rows, axis=0, out=feat[:-1])
        if self.torque_feature:
            w = self.tq_weight[wheels[0] : wheels[0] + 1] if nw == 1 else self.tq_weight[wheels]
            np.multiply((self.tau @ f[:on, 0]).reshape(nw, c), w[:, None], out=out[nf - 1])
        else:
            out[nf - 1] = 0.0
        own = out[nf + _HH : nf + _II + 1].reshape(2, x)
        np.dot(lay.own, np.square(feat, out=spare[:nf]), out=own)
        own += self.ridge
        pair = lt - 1  # hb's blocks and coordinates along qb; ub's
        hi = np.multiply(feat[:pair], feat[pair : 2 * pair], out=spare[:pair])
        np.dot(lay.hi, hi, out=out[nf + _HI].reshape(x))
        out[nf + _ONE] = 1.0
        r0 = self.r0[wheels[0] : wheels[0] + 1] if nw == 1 else self.r0[wheels]
        np.matmul(
            r0, out[:nf].transpose(1, 0, 2), out=out[nf + _BH : nf + _BI + 1].transpose(1, 0, 2)
        )
        return out

    def full(self, xs: FloatArray) -> tuple[FloatArray, FloatArray]:
        """SS and gains (K..., G) for C candidates, each a column of every braked wheel
        (``xs``: D x B x C). A wheel whose brake a candidate leaves out has zero
        features and products (and the ridge for slip.slip)."""
        _, nbr, c = xs.shape
        nf, lay = self.nf, self.lay
        if nbr == 1:  # the 2 x 2 normal equations in closed form
            hh, bh, bi = xs[nf + _HH, 0], xs[nf + _BH, 0], xs[nf + _BI, 0]
            slip_brake, brake_brake = xs[:nf, 0] * lay.mix_scale[1:4:2, :nf, None]
            sb = np.einsum("dc,dc->c", slip_brake, xs[lay.mix_perm[1, :nf], 0])
            bb = np.einsum("dc,dc->c", brake_brake, xs[:nf, 0]) + self.ridge
            det = hh * bb - sb * sb
            gains = np.empty((c, 2))
            gains[:, 0] = (bb * bh - sb * bi) / det
            gains[:, 1] = (hh * bi - sb * bh) / det
            return self.ss0 - (bh * gains[:, 0] + bi * gains[:, 1]), gains
        xt = np.ascontiguousarray(xs[:nf].transpose(2, 1, 0))  # C x B x features
        m = np.empty((c, nbr + 1, nbr + 1))
        m[:, :nbr, :nbr] = np.matmul(xt * lay.cross[:nf], xt.transpose(0, 2, 1))
        diag = np.arange(nbr)
        m[:, diag, diag] = xs[nf + _HH].T  # (with the ridge)
        brake = np.add.reduce(xt, axis=1)  # the brake column: all wheels' shares (ub's rows)
        slip_brake = xt.take(lay.mix_perm[1, :nf], axis=2)
        slip_brake *= lay.mix_scale[1, :nf]
        m[:, :nbr, nbr] = m[:, nbr, :nbr] = np.einsum("cbd,cd->cb", slip_brake, brake)
        brake_brake = brake.take(lay.mix_perm[3, :nf], axis=1)
        brake_brake *= lay.mix_scale[3, :nf]
        m[:, nbr, nbr] = np.einsum("cd,cd->c", brake_brake, brake) + self.ridge
        b = np.empty((c, nbr + 1))
        b[:, :nbr] = xs[nf + _BH].T
        b[:, nbr] = np.add.reduce(xs[nf + _BI], axis=0)
        coef: FloatArray = np.linalg.solve(m, b[..., None])[..., 0]
        ss: FloatArray = self.ss0 - np.einsum("cs,cs->c", b, coef)
        return ss, coef

    def profile(self, cand: FloatArray, elim: FloatArray, const: float, nf: int) -> FloatArray:
        """SS for each of one wheel's columns ``cand`` (D x C), the other nf braked
        wheels fixed (``elim``, ``const``: :meth:`_Current.eliminate`).

        Only that wheel's slip column and the brake column change with its theta:
        the other slips are eliminated (a Schur complement) and the 2 x 2 normal
        equations of the two are solved in closed form. One product gives every
        number that is linear in a candidate's column: its products with the other
        slips whitened by M (z, for the brake and the slip), and the linear parts of
        the 2 x 2 system s and of its right-hand side r; then e = z'z, and one
        product gives every term of the gains and of the determinant. A candidate
        whose two gains are not both positive is physically impossible (a brake
        cannot speed a wheel up) and scores infinity.
        """
        return _scores(np.dot(elim, cand), const, nf)


def _scores(r: FloatArray, const: float, nf: int) -> FloatArray:
    """:meth:`_Design.profile` from the products ``r`` (rows x C)."""
    x = r[2 * nf :]  # the linear parts of s_gg s_hh s_hg r_h r_g
    if nf:  # less e: z_brake.z_brake, z_slip.z_slip, z_brake.z_slip
        left, right = _e_rows(nf)
        e = r.take(left, axis=0)
        e *= r.take(right, axis=0)
        x[:3] -= np.add.reduce(e.reshape(3, nf, r.shape[1]), axis=1)
    x = x.take(_TERMS, axis=0)  # s_gg s_hh s_hg s_hg s_hh s_hg | r_h r_g r_g r_h s_gg s_hg
    p = x[:6] * x[6:]
    k = p[:2] - p[2:4]  # the gains times the determinant
    k /= p[4] - p[5]
    k_h, k_g = k
    ss = const - (k_h * x[6] + k_g * x[7])
    out: FloatArray = np.where(np.minimum(k_h, k_g) > 0.0, ss, np.inf)
    return out


@functools.lru_cache(maxsize=16)
def _e_rows(nf: int) -> tuple[IntArray, IntArray]:
    """For nf other wheels, the rows of z whose products make e (:func:`_scores`)."""
    return (
        np.array([*range(nf), *range(nf, 2 * nf), *range(nf)]),
        np.array([*range(nf), *range(nf, 2 * nf), *range(nf, 2 * nf)]),
    )


#: the closed form's factors (:func:`_scores`)
_TERMS = np.array([0, 1, 2, 2, 1, 2, 3, 4, 4, 3, 0, 2])


class _Current:
    """The braked wheels' columns at their current thetas, and their elimination.

    ``mixed`` holds, per wheel f, four rows that a candidate's column dots into its
    products with f (the candidate's slip with f's slip, its brake with f's slip, its
    slip with f's brake, its brake with f's brake; :class:`_Design`), then a unit
    row per scalar. An elimination is a combination of these rows
    (:meth:`eliminate`).
    """

    def __init__(self, des: _Design, cols: FloatArray) -> None:
        """``cols``: D x B, column b the b-th braked wheel's column."""
        nbr = cols.shape[1]
        self.des = des
        self.cols = np.array(cols.T)  # row b: the b-th braked wheel's column
        self.mixed = np.zeros((4 * nbr + 6, des.d))
        self.mixed[4 * nbr :, des.nf :] = np.eye(6)
        self.own: list[list[float]] = [[] for _ in range(nbr)]
        for b in range(nbr):
            self._mix(b)

    def put(self, b: int, col: FloatArray) -> None:
        """Wheel b's column is now ``col``."""
        self.cols[b] = col
        self._mix(b)

    def _mix(self, b: int) -> None:
        x, lay = self.cols[b], self.des.lay
        np.multiply(x.take(lay.mix_perm), lay.mix_scale, out=self.mixed[4 * b : 4 * b + 4])
        self.own[b] = x[self.des.nf :].tolist()

    def gram(self) -> list[list[float]]:
        """Every product of the current columns: row 4 f + r, column o: mixed row r of
        wheel f with wheel o's column."""
        out: list[list[float]] = (self.mixed @ self.cols.T).tolist()
        return out

    def eliminate(self, pos: int, g: list[list[float]] | None = None) -> tuple[FloatArray, float]:
        """What :meth:`_Design.profile` needs to score wheel ``pos``'s columns.

        With M the other slips' normal matrix (W'W = M^-1), b their products with r0,
        rest the others' share of the brake column: the rows giving a candidate's
        z = W y (brake, slip; y its products with the other slips), then the linear
        parts of s_gg (ii + 2 rest.brake + rest.rest), s_hh (hh), s_hg (hi +
        rest.slip) and of the right-hand side (r_h = b_h - u'y_slip, r_g = b_i +
        rest.r0 - u'y_brake; u = M^-1 b), and ss0 - b'M^-1 b. ``g``: :meth:`gram`,
        if at hand.
        """
        template, at, others = _elimination_rows(len(self.own), pos)
        own = self.own
        coef = np.array(template)
        q = 0.0
        if others:
            if g is None:
                g = self.gram()
            m = [[g[4 * f][o] for o in others] for f in others]
            for i, f in enumerate(others):
                m[i][i] = own[f][_HH]
            w = _whiten(m)
            b_f = [own[f][_BH] for f in others]
            off = [sum([g[4 * f + 1][o] for o in others]) for f in others]  # slip_f . rest
            rest_rest = sum([g[4 * f + 3][o] for f in others for o in others])
            wb = [sum(map(operator.mul, row, b_f)) for row in w]
            u = [-sum(map(operator.mul, col, wb)) for col in zip(*w, strict=True)]  # -M^-1 b
            flat = [v for row in w for v in row]
            b_rest = sum([own[f][_BI] for f in others]) + sum(map(operator.mul, u, off))
            w_off = [sum(map(operator.mul, row, off)) for row in w]
            coef.reshape(-1)[at] = [*flat, *w_off, *flat, rest_rest, *u, *u, b_rest]
            q = sum(map(operator.mul, wb, wb))
        return coef @ self.mixed, self.des.ss0 - q


@functools.lru_cache(maxsize=32)
def _elimination_rows(nbr: int, pos: int) -> tuple[FloatArray, IntArray, list[int]]:
    """The fixed part of :meth:`_Current.eliminate`'s combination (rows x mixed rows),
    the flat positions its values go to (in the order it lists them), the others."""
    others = [f for f in range(nbr) if f != pos]
    nf = len(others)
    one = 4 * nbr + _ONE  # the unit rows
    c = np.zeros((2 * nf + 5, 4 * nbr + 6))
    at: list[tuple[int, int]] = []
    at += [(i, 4 * f + 1) for i in range(nf) for f in others]  # z (brake): W on slip_f
    at += [(i, one) for i in range(nf)]  # ... and W rest . slip_f
    at += [(nf + i, 4 * f) for i in range(nf) for f in others]  # z (slip)
    s = 2 * nf  # s_gg s_hh s_hg r_h r_g
    for row, scalar in enumerate([_II, _HH, _HI, _BH, _BI]):
        c[s + row, 4 * nbr + scalar] = 1.0
    for f in others:
        c[s, 4 * f + 3] = 2.0  # s_gg: 2 rest . brake
        c[s + 2, 4 * f + 2] = 1.0  # s_hg: rest . slip
    at += [(s, one)]  # rest . rest
    at += [(s + 3, 4 * f) for f in others]  # -u'y (slip)
    at += [(s + 4, 4 * f + 1) for f in others]  # -u'y (brake)
    at += [(s + 4, one)]  # rest . r0 - u' rest . slip
    c.flags.writeable = False
    flat = np.array([i * c.shape[1] + j for i, j in at], dtype=np.intp)
    flat.flags.writeable = False
    return c, flat, others


def _whiten(m: list[list[float]]) -> list[list[float]]:
    """W with W'W = m^-1 (m small, symmetric positive definite; :func:`_inverse_factor`).
    Where m is singular to working precision, the pseudo-inverse's (the directions
    m cannot tell apart are dropped).

    >>> _whiten([[4.0, 2.0], [2.0, 5.0]])
    [[0.5, 0.0], [-0.25, 0.5]]
    """
    w = _inverse_factor(m)
    if w is not None:
        return w
    vals, vecs = np.linalg.eigh(np.array(m))
    keep = vals > 1e-12 * max(float(vals.max()), 0.0)
    pseudo: list[list[float]] = (vecs[:, keep] / np.sqrt(vals[keep])).T.tolist()
    return pseudo + [[0.0] * len(m) for _ in range(len(m) - len(pseudo))]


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
    whole fit takes 0.6-2 ms, so each step is well under one 100 Hz tick).
    ``t`` (T,), ``speeds_kmh`` and ``pressures`` (n x T) from ``pre_s`` before the
    first rise on; the window is cut where a braked wheel reaches ``p_hi_bar``.
    ``theta0`` is one start of the descent (the current estimates; the best
    common theta is the other). ``torque`` (driveline torque at the ``driven``
    wheels) and ``slope`` (% grade) are optional regressors.
    """
    n, _ = speeds_kmh.shape
    out: list[WheelFit | None] = [None] * n
    idx_b: list[int] = np.flatnonzero(braked).tolist()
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
        idx_b,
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
    theta0_b = np.clip(np.asarray(theta0, dtype=float)[idx_b], 0.0, hi)  # by braked position
    # every braked wheel's columns on the coarse grid (and, last, at its start theta), once:
    # they do not depend on the other wheels
    th = np.empty((nbr, nc + 1))
    th[:, :nc] = coarse
    th[:, nc] = theta0_b
    grid = des.columns(wheels, th)  # D x B x (nc + 1)
    # the better start: the current thetas, or the best common theta (every other coarse
    # theta for all wheels at once, all gains > 0)
    sub = [*range(0, nc, max(1, round(0.05 / params.coarse_step_bar))), nc]
    ss_c, coef_c = des.full(grid[:, :, sub])
    ss_c[:-1] = np.where(np.all(coef_c[:-1] > 0.0, axis=1), ss_c[:-1], np.inf)
    i_c = int(np.argmin(ss_c[:-1]))
    theta: list[float] = theta0_b.tolist()
    start = nc
    if ss_c[i_c] < ss_c[-1]:
        theta = [float(coarse[sub[i_c]])] * nbr
        start = sub[i_c]
    cur = _Current(des, grid[:, :, start])  # every wheel at its theta
    yield
    # coordinate descent; a wheel's profile depends only on the others' thetas, so it is
    # recomputed only if one of them moved since (it would come out the same). A wheel's
    # coarse grid is scored together with the refined grid around its last coarse
    # minimum: that minimum usually stays where it was
    profiles: dict[int, tuple[FloatArray, FloatArray]] = {}
    seen: dict[int, list[float]] = {}
    fines: dict[tuple[int, int], tuple[FloatArray, FloatArray, FloatArray]] = {}
    last: dict[int, int] = {}

    def refined(i: int) -> FloatArray:
        best = coarse[i]
        return np.arange(
            max(0.0, best - 2 * params.coarse_step_bar),
            min(hi, best + 2 * params.coarse_step_bar) + 1e-9,
            params.fine_step_bar,
        )

    for _sweep in range(params.sweeps):
        for pos in wheels:
            others = theta[:pos] + theta[pos + 1 :]
            if seen.get(pos) == others:
                continue
            seen[pos] = others
            elim, const = cur.eliminate(pos)
            before = fines.get((pos, last[pos])) if pos in last else None
            ss = des.profile(grid[:, pos] if before is None else before[2], elim, const, nbr - 1)
            i_best = int(ss[:nc].argmin())
            if not math.isfinite(ss[i_best]):
                continue
            if before is not None and i_best == last[pos]:
                fine, cand, _ = before
                ss_f = ss[nc + 1 :]
            else:
                if (pos, i_best) not in fines:
                    fine = refined(i_best)
                    cand = des.columns([pos], fine)[:, 0]
                    joined = np.concatenate([grid[:, pos], cand], axis=1) if nbr > 1 else cand
                    fines[pos, i_best] = (fine, cand, joined)
                fine, cand, _ = fines[pos, i_best]
                ss_f = des.profile(cand, elim, const, nbr - 1)
            last[pos] = i_best
            i_f = int(ss_f.argmin())
            theta[pos] = float(fine[i_f])
            cur.put(pos, cand[:, i_f])
            profiles[pos] = (fine, ss_f)
    # the fit at the thetas (row 0), and without each wheel's brake at all (row 1 + its
    # position): the evidence is how much worse the fit gets without it
    keep = np.ones((nbr, nbr + 1))
    keep[wheels, np.arange(1, nbr + 1)] = 0.0
    xs = cur.cols.T[:, :, None] * keep
    xs[des.nf + _HH] += (1.0 - keep) * des.ridge
    ss_all, coef_all = des.full(xs)
    ss_min = float(ss_all[0])
    dof = max(1, des.rows - (des.n_fixed + nbr + 1) - nbr)
    sigma2 = ss_min / dof
    g_body = float(coef_all[0, -1])
    step = float(tt[-1] - tt[0]) / max(1, tt.size - 1)
    th_b = np.array(theta)
    at = ph >= th_b[:, None]
    first = np.argmax(at, axis=1)  # the sample each wheel first reached its theta at
    t_cross = np.where(at[wheels, first], tt[first], tt[-1]).tolist()
    above_s = (np.count_nonzero(ph > th_b[:, None], axis=1) * step).tolist()
    rise = (ph.max(axis=1) - th_b).tolist()
    evidence = ((ss_all[1:] - ss_min) / sigma2).tolist() if sigma2 > 0 else [0.0] * nbr
    k_slips = coef_all[0, :nbr].tolist()
    for pos, k in enumerate(idx_b):
        th_k = theta[pos]
        fine, ss_f = profiles.get(pos, (np.array([th_k]), np.array([np.inf])))
        var = _curvature_variance(fine, ss_f, sigma2) * params.variance_inflation
        ok, why = True, ""
        if k_slips[pos] <= 0 or g_body <= 0 or evidence[pos] < params.min_evidence:
            ok, why = False, "no_brake_response"
        elif th_k <= 1e-9 or th_k >= hi - 1e-9:
            ok, why = False, "onset_at_search_limit"
        elif above_s[pos] < params.min_above_s or rise[pos] < params.min_rise_bar:
            ok, why = False, "too_little_above_onset"
        elif not np.isfinite(var):
            ok, why = False, "flat_profile"
        out[k] = WheelFit(th_k, var, k_slips[pos], t_cross[pos], ok, why)
    return out


def _curvature_variance(grid: FloatArray, ss: FloatArray, sigma2: float) -> float:
    """var(theta) = sigma^2 / a for SS(theta) ~ a (theta - theta*)^2 + SS_min near the minimum.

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
    ys = ss[lo:hi].tolist()
    if not all(map(math.isfinite, ys)):
        return math.inf
    step = (float(grid[hi - 1]) - float(grid[lo])) / (hi - lo - 1)
    if not step > 0.0:
        return math.inf
    y0 = ys[i - lo]
    a = sum(map(operator.mul, _leading(hi - lo), [y - y0 for y in ys])) / (step * step)
    return sigma2 / a if a > 0 else math.inf


@functools.lru_cache(maxsize=16)
def _leading(k: int) -> list[float]:
    """The weights that give the least-squares quadratic's leading coefficient from
    its values at k evenly spaced points 0, 1, ..., k - 1.

    >>> [round(v, 12) for v in _leading(3)]                     # the second difference / 2
    [0.5, -1.0, 0.5]
    """
    u = np.arange(k, dtype=np.float64)
    out: list[float] = np.linalg.pinv(np.column_stack([u * u, u, np.ones(k)]))[0].tolist()
    return out
