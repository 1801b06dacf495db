"""The event fit's equations for one braking event, and its candidate columns.

docs/method.md section 2.1 gives the model; its equations are cited here as (F1)-(F7).
Per braked wheel k the hinge (F1), thesis eq. 8 linearised, is

    h_k(t) = (p_k(t) - theta_k)+

and two streams of equations share the thetas, on block means of ``downsample``
samples (F4):

* relative, per wheel j (F2): y_j = v_j - vbar
  = c_j + vbar sum_k K_k (1/n - [j = k]) h_k + Q (d_j - mean d) T;
* body (F3), thesis eq. 29-30 integrated:
  wb vbar = wb (B0 + a0 t + S int(slope) + R int(T) - vbar/n sum_k K_k h_k - G sum_k int(h_k)),

with ``wb`` the body stream's weight. A brake's force builds up behind its pressure
(the torque's own lag, the ECU's wheel-speed filter): with a force lag tau_k the hinge
enters both streams through a first-order lag, L_k h_k with L_k y = h_k - tau_k dy/dt
(F9, :func:`first_order_lag`). Under braking the load moves forward, onto the
front axle and off the others, and a wheel's slip is its force over its load (F2'):
with ``load_transfer`` each slip column's hinge is scaled per block by
1 / (1 + c_k D), D the body's deceleration and c_k the wheel's load transfer
(:func:`slip_factors`). The *fixed* columns (a wheel's intercept c_j,
the driven wheels' torque, and the body's 1, t, int(T), int(slope)) do not depend on
any theta; the columns a theta drives are wheel k's *slip* column (K_k) and its
*share* of the one brake column (G).

Least squares on the fixed columns alone leave the residual r0 (the projection P
removes the fixed columns' span), and every score needs only products of
projected columns. P splits by stream: it centres each wheel's relative rows and
removes the torque direction there, and removes span(qb) from the body rows, qb an
orthonormal basis of the body columns. So for raw columns a, b (F5):

    <P a, P b> = a . b - (Q'a) . (Q'b),   Q orthonormal over the fixed columns.

A candidate's hinge is zero before the first pressure above zero, so a column
is kept *raw*, as its ``on`` blocks from there and its few coordinates along Q:
:class:`Columns`. Every product is a weighted dot product of two such vectors
(:class:`EventDesign`'s weights), and no column of the full row length is built.

>>> import numpy as np
>>> from apest.core.params import OnsetParams
>>> t = np.arange(400) * 0.01
>>> p = np.clip(t - 3.0, 0.0, None)[None, :]                 # one wheel's 1 bar/s ramp
>>> v = 50.0 - np.vstack([np.zeros(400), 0.5 * np.clip(p[0] - 0.4, 0.0, None)])
>>> des = EventDesign(t, v, p, [1], OnsetParams(method="fit"), None, None, None)
>>> des.nb, des.on                                          # blocks, blocks from the rise
(100, 25)
>>> cols = des.columns([0], np.array([[0.2, 0.4, 0.6]]))
>>> cols.slip.shape                                         # slip entries x wheel x candidate
(29, 1, 3)
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.core.params import OnsetParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


#: a lag below this (s) is none: a twentieth of a 10 ms sample, whose response is the
#: step itself to e^-20
MIN_FORCE_LAG_S = 0.0005
#: the first-order lag runs as a cumulative sum within chunks over which the decay
#: stays below e^CHUNK_DECAY (well inside the float range), carrying the state across
CHUNK_DECAY = 600.0


def first_order_lag(x: FloatArray, dt: FloatArray, tau: float) -> FloatArray:
    """(F9) Each column of ``x`` (samples first) through a first-order lag of ``tau`` s,
    from rest: y_k = b_k y_(k-1) + (1 - b_k) x_k, b_k = exp(-dt_k / tau), with ``dt`` each
    sample's step. That is the exact response to an input held over each step (the
    simulator's torque lag, apest.sim.braketorque). A ``tau`` below
    :data:`MIN_FORCE_LAG_S` returns ``x`` itself.

    Within a chunk from sample s, with D_k the decay from s to k (sum of dt / tau),
    y_k = exp(-D_k) (b_s y_(s-1) + sum_j exp(D_j) (1 - b_j) x_j): one cumulative sum per
    chunk, chunks cut where D reaches :data:`CHUNK_DECAY`.

    >>> y = first_order_lag(np.ones((4, 1)), np.full(4, 0.01), 0.01)
    >>> y[:, 0].round(6).tolist()
    [0.632121, 0.864665, 0.950213, 0.981684]
    >>> first_order_lag(np.ones((2, 1)), np.full(2, 0.01), 0.0).tolist()
    [[1.0], [1.0]]
    """
    if tau < MIN_FORCE_LAG_S or x.shape[0] == 0:
        return x
    decay = dt / tau
    beta = np.exp(-decay)
    weighted = (1.0 - beta)[:, None] * x.reshape(x.shape[0], -1)
    cum = np.cumsum(decay)
    out = np.empty_like(weighted)
    carry = np.zeros(weighted.shape[1])
    start, n = 0, x.shape[0]
    while start < n:
        rel = cum[start:] - cum[start]
        stop = start + max(1, int(np.searchsorted(rel, CHUNK_DECAY)))
        scale = np.exp(rel[: stop - start])[:, None]
        y = (np.cumsum(weighted[start:stop] * scale, axis=0) + beta[start] * carry) / scale
        out[start:stop] = y
        carry = y[-1]
        start = stop
    lagged_x: FloatArray = out.reshape(x.shape)
    return lagged_x


def block_means(x: FloatArray, m: int) -> FloatArray:
    """(F4): the means of ``m`` consecutive samples along the last axis (a partial
    last block dropped).

    >>> block_means(np.arange(10.0), 4)
    array([1.5, 5.5])
    """
    nb = x.shape[-1] // m
    means: FloatArray = x[..., : nb * m].reshape(*x.shape[:-1], nb, m) @ np.full(m, 1.0 / m)
    return means


#: blocks on either side of the deceleration's difference (F2'): 3 blocks of 4 samples
#: at 100 Hz span 0.24 s, long against the speed noise, short against a brake's rise
DECEL_HALF_SPAN = 3
KMH = 1.0 / 3.6  # m/s per km/h


def deceleration(vbar: FloatArray, block_s: float, half: int = DECEL_HALF_SPAN) -> FloatArray:
    """(F2') The body's deceleration (m/s^2, positive when braking) per block: the
    difference of the mean wheel speed's block means ``half`` blocks either side (fewer
    at the ends), over their time apart.

    >>> deceleration(np.array([36.0, 35.64, 35.28, 34.92]), 0.1, half=1).round(6).tolist()
    [1.0, 1.0, 1.0, 1.0]
    """
    nb = vbar.size
    idx = np.arange(nb)
    lo, hi = np.maximum(idx - half, 0), np.minimum(idx + half, nb - 1)
    span = np.maximum(hi - lo, 1) * block_s
    decel: FloatArray = (vbar[lo] - vbar[hi]) * KMH / span
    return decel


def slip_factors(decel: FloatArray, transfer: FloatArray) -> FloatArray:
    """(F2') Each wheel's slip against its static load, per block (blocks x wheels):
    1 / (1 + c_k D), with c_k the wheel's load transfer per unit deceleration (s^2/m:
    positive on the front axle, which gains load, negative behind) and D the body's
    deceleration, clipped so that no axle goes below a tenth of its load.

    >>> slip_factors(np.array([0.0, 2.0]), np.array([0.08, -0.05])).round(4).tolist()
    [[1.0, 1.0], [0.8621, 1.1111]]
    """
    load: FloatArray = np.maximum(1.0 + decel[:, None] * transfer[None, :], 0.1)
    return 1.0 / load


def load_transfer(axles: Sequence[int], cg_over_wheelbase: float, front_share: float) -> FloatArray:
    """(F2') c_k per wheel from its axle number (1: the front axle): the static load
    moves forward by m D h / L under a deceleration D, so the front axle's load
    changes by h / (L g share) per unit D and the rest's by -h / (L g (1 - share)).

    >>> load_transfer([1, 1, 2, 2], 0.3, 0.4).round(4).tolist()
    [0.0765, 0.0765, -0.051, -0.051]
    """
    g = 9.80665
    front = cg_over_wheelbase / (g * front_share)
    rear = -cg_over_wheelbase / (g * (1.0 - front_share))
    return np.array([front if a == 1 else rear for a in axles], dtype=np.float64)


def orthonormal(a: FloatArray) -> FloatArray:
    """An orthonormal basis of the span of ``a``'s columns (dependent columns dropped).

    Householder QR: the residual on the fixed columns is small next to the body
    stream itself, so the basis must span them to working precision (Cholesky QR
    on the Gram matrix would not, for columns this unlike in scale).

    >>> a = np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 1.0], [1.0, 2.0, 2.0]])
    >>> orthonormal(a).shape                     # the second column repeats the first
    (3, 2)
    """
    norms = np.sqrt(np.einsum("ij,ij->j", a, a))
    keep = norms > 0.0
    while True:
        q, r = np.linalg.qr(a[:, keep])
        independent = np.abs(np.diag(r)) > 1e-9 * norms[keep]
        if independent.all():
            basis: FloatArray = q
            return basis
        keep[np.flatnonzero(keep)[~independent]] = False


#: a column's products, after its slip and brake entries (:class:`Columns`)
SCALARS = ("slip_slip", "brake_brake", "slip_brake", "slip_r0", "brake_r0")


@dataclass(frozen=True, slots=True)
class Columns:
    """Candidate columns, reduced (F5): ``entries`` (D x ...) holds one column per
    position of its trailing axes (wheel x candidate from :meth:`EventDesign.columns`,
    or one of them).

    A column's entries are, in order: its *slip* (``ns``): the slip column's raw
    blocks hb (the hinge's block means times vbar, ``on`` of them), their
    coordinates along qb (the body part), along the intercept (the relative part,
    sum(hb) / sqrt(nb)) and the torque feature (-d_k tau . hb, the relative part
    along the torque direction); its *brake* share (``ng``): ub = -wb times the
    block means of the hinge's running integral, and its coordinates along qb;
    then the products a score needs (:data:`SCALARS`): |P slip|^2, |P brake|^2,
    <P slip, P brake>, <P slip, r0>, <P brake, r0>.
    Keeping them in one array makes every number linear in a column one dot
    product (:func:`apest.core.onset_scores.profile`).
    """

    entries: FloatArray
    ns: int
    ng: int

    @property
    def slip(self) -> FloatArray:
        return self.entries[: self.ns]

    @property
    def brake(self) -> FloatArray:
        return self.entries[self.ns : self.ns + self.ng]

    def scalar(self, name: str) -> FloatArray:
        """One of the :data:`SCALARS`, per column."""
        out: FloatArray = self.entries[self.ns + self.ng + SCALARS.index(name)]
        return out

    @property
    def slip_slip(self) -> FloatArray:
        return self.scalar("slip_slip")

    @property
    def slip_r0(self) -> FloatArray:
        return self.scalar("slip_r0")

    @property
    def brake_r0(self) -> FloatArray:
        return self.scalar("brake_r0")

    def at(self, index: int | list[int] | npt.NDArray[np.intp]) -> Columns:
        """These columns indexed along the first trailing axis (``cols.at(pos)``: one
        wheel's)."""
        return Columns(self.entries[:, index], self.ns, self.ng)

    def candidates(self, index: int | list[int] | npt.NDArray[np.intp]) -> Columns:
        """These columns indexed along the second trailing axis (the candidates)."""
        return Columns(self.entries[:, :, index], self.ns, self.ng)

    def joined(self, other: Columns) -> Columns:
        """These columns followed by ``other``'s (of one wheel: D x C each)."""
        return Columns(np.concatenate([self.entries, other.entries], axis=1), self.ns, self.ng)

    def with_column(self, pos: int, col: Columns) -> Columns:
        """These columns (D x B) with column ``pos`` replaced by ``col`` (D)."""
        entries = self.entries.copy()
        entries[:, pos] = col.entries
        return Columns(entries, self.ns, self.ng)


@dataclass(frozen=True, slots=True)
class ProductWeights:
    """The diagonal weights of the products of :class:`Columns` (:class:`EventDesign`),
    over a slip's entries (``ns``) and a brake share's (``ng``)."""

    slip_self: FloatArray  # a slip with itself
    slip_cross: FloatArray  # two wheels' slips
    slip_brake: FloatArray  # a slip's first ng entries with a brake share
    brake: FloatArray  # two brake shares


@functools.lru_cache(maxsize=64)
def product_weights(on: int, q: int, n: int, wb: float) -> ProductWeights:
    """:class:`ProductWeights` for ``on`` blocks, q body coordinates, n wheels and body
    weight wb (every event with as many blocks shares them; read-only).

    >>> product_weights(2, 1, 4, 3.0).slip_cross.tolist()
    [0.3125, 0.3125, -0.5625, 0.25, -1.0]
    """
    c_self, c_cross, c_body = 1.0 - 1.0 / n, -1.0 / n, (wb / n) ** 2
    ones_on, ones_q = np.ones(on), np.ones(q)
    out = ProductWeights(
        slip_self=np.concatenate([(c_self + c_body) * ones_on, -c_body * ones_q, [-c_self, -1.0]]),
        slip_cross=np.concatenate(
            [(c_cross + c_body) * ones_on, -c_body * ones_q, [-c_cross, -1.0]]
        ),
        slip_brake=np.concatenate([(-wb / n) * ones_on, (wb / n) * ones_q]),
        brake=np.concatenate([ones_on, -ones_q]),
    )
    for w in (out.slip_self, out.slip_cross, out.slip_brake, out.brake):
        w.flags.writeable = False
    return out


def _torque_direction(
    driven: BoolArray, tau_blocks: FloatArray
) -> tuple[FloatArray, FloatArray] | None:
    """(F2)'s torque column Q (d_j - mean d) T as a unit wheel direction d and a unit
    block direction tau (the block means ``tau_blocks`` of the torque less their part
    in the intercepts); None for a torque constant over the event.

    >>> d, tau = _torque_direction(np.array([False, True]), np.array([1.0, 3.0]))
    >>> d.round(6).tolist(), tau.round(6).tolist()
    ([-0.707107, 0.707107], [-0.707107, 0.707107])
    """
    tau_centred = tau_blocks - tau_blocks.sum() / tau_blocks.size
    d = driven.astype(np.float64) - np.count_nonzero(driven) / driven.size
    norm_d, norm_tau = math.sqrt(d @ d), math.sqrt(tau_centred @ tau_centred)
    if not (norm_d > 0.0 and norm_tau > 1e-9 * math.sqrt(tau_blocks @ tau_blocks)):
        return None
    return d / norm_d, tau_centred / norm_tau


class EventDesign:
    """One event's two streams (F2, F3) on block means (F4), the fixed columns
    projected out (F5), and the weights of the products of :class:`Columns`.

    The product weights follow from (F5) and the streams' structure. Wheel k's slip
    column has the relative part contrast_k (outer) hb with contrast_k[j] = 1/n -
    [j = k] and the body part -wb hb / n; the brake share is ub in the body rows.
    With contrast_j . contrast_k = [j = k] - 1/n and the torque direction
    d (outer) tau (d . contrast_k = -d_k):

    * slip_j . slip_k = ([j = k] - 1/n) (hb_j . hb_k - const_j const_k)
      + (wb/n)^2 (hb_j . hb_k - qh_j . qh_k) - tq_j tq_k;
    * slip_j . brake_k = -wb/n (hb_j . ub_k - qh_j . qu_k);
    * brake_j . brake_k = ub_j . ub_k - qu_j . qu_k;

    (qh, qu: coordinates along qb; const, tq: the intercept and torque entries).
    """

    def __init__(
        self,
        t: FloatArray,
        speeds: FloatArray,
        p_hat: FloatArray,
        braked: Sequence[int],
        params: OnsetParams,
        torque: FloatArray | None,
        driven: BoolArray | None,
        slope: FloatArray | None,
        transfer: FloatArray | None = None,
        force_lags: FloatArray | None = None,
    ) -> None:
        """``t`` (T,), ``speeds`` (n x T, km/h), ``p_hat`` (B x T): the braked wheels'
        pressures, row b of wheel ``braked[b]``; ``torque``, ``slope`` optional (T,);
        ``transfer`` each wheel's load transfer c_k (:func:`load_transfer`), None for
        loads that do not move (F2 as it stands); ``force_lags`` each braked wheel's
        force lag tau_k (s, F9), None for none."""
        n = speeds.shape[0]
        m = params.downsample
        wb = params.body_weight
        nb = t.size // m
        self.params = params
        self.n, self.m, self.nb = n, m, nb
        self.rows = n * nb + nb
        dt = np.zeros(t.size)  # the sample's time step (0 for the first)
        dt[1:] = np.diff(t)
        # (F4) the block means of the relative streams (F2's left side), of vbar, of t,
        # of the running integrals of torque and slope and of the torque, at once
        vbar_samples = speeds.sum(axis=0) / n
        samples = [speeds - vbar_samples, vbar_samples[None], (t - t[0])[None]]
        if torque is not None:
            samples += [np.cumsum(torque * dt)[None], torque[None]]
        if slope is not None:
            samples.append(np.cumsum(slope * dt)[None])
        means = block_means(np.concatenate(samples), m)
        y, vbar, t_mean = means[:n], means[n], means[n + 1]
        body_columns = [np.ones(nb), t_mean]
        if torque is not None:
            body_columns.append(means[n + 2])
        if slope is not None:
            body_columns.append(means[-1])
        qb = orthonormal(np.column_stack(body_columns))
        # the fixed columns: the intercepts, the body's, and the driven wheels' torque
        # (counted when it is given, even if constant over the event)
        has_driven = torque is not None and driven is not None and bool(np.any(driven))
        self.n_fixed = n + len(body_columns) + int(has_driven)

        # r0: the streams' residual on the fixed columns (F5): the body target wb vbar
        # less its part in span(qb), the relative rows centred per wheel and less their
        # part along the torque direction
        target_body = wb * vbar
        r0_body = target_body - qb @ (qb.T @ target_body)
        r0_rel = y - (y.sum(axis=1) / nb)[:, None]
        direction = None
        if has_driven:
            assert driven is not None
            direction = _torque_direction(driven, means[n + 3])
        d_unit, tau = direction if direction is not None else (np.zeros(n), None)
        if tau is not None:
            r0_rel -= np.outer(d_unit, tau) * float(d_unit @ r0_rel @ tau)
        self.ss0 = float(np.sum(r0_rel * r0_rel) + r0_body @ r0_body)

        # the first block in which a braked wheel's hinge can open (theta >= 0)
        rising = np.flatnonzero(np.max(p_hat, axis=0) > 0.0)
        b0 = min(int(rising[0]) // m, nb) if rising.size else 0
        on = nb - b0
        q = qb.shape[1]
        self.b0, self.on, self.q = b0, on, q
        self.ns, self.ng = on + q + 2, on + q  # a column's slip and brake entries
        # where hinges can open, samples first (so every hinge of :meth:`columns` is one
        # contiguous matrix): (on m) x B
        self.pressures = np.ascontiguousarray(p_hat[:, b0 * m : nb * m].T)
        # (F9) each braked wheel's force lag and the steps of the samples it runs over
        # (the first sample's step is the one before it, or the second's)
        self.force_lags = (
            np.zeros(len(braked)) if force_lags is None else np.asarray(force_lags, dtype=float)
        )
        steps = dt[max(b0 * m, 1) : nb * m]
        self.sample_dt = steps if b0 * m else np.concatenate([dt[1:2], steps])

        # per block from b0 and per sample r of its m: the weights of three sums of the
        # hinge (:meth:`columns`): hb (the block mean times vbar); the block mean of the
        # running integral's part from this block (sample r is in m - r of the block's
        # m partial sums); the block's integral step; the brake's -wb in the last two
        block_dt = dt[b0 * m : nb * m].reshape(on, m)
        self.block_weights = np.empty((on, 3, m))
        self.block_weights[:, 0] = (vbar[b0:] / m)[:, None]
        self.block_weights[:, 1] = block_dt * (np.arange(m, 0, -1) * (-wb / m))
        self.block_weights[:, 2] = block_dt * -wb
        # (F2') each braked wheel's slip factor per block from b0, or None (all ones)
        self.slip_factor: FloatArray | None = None
        if transfer is not None and on:
            block_s = float(t[-1] - t[0]) / max(1, t.size - 1) * m
            decel = deceleration(vbar, block_s)[b0:]
            self.slip_factor = slip_factors(decel, np.asarray(transfer, dtype=float)[list(braked)])
        self.qb_on = qb[b0:]  # the blocks' rows of the body basis, on x q
        # a slip's coordinates: along qb, then along the intercept's unit column
        self.slip_coordinates = np.vstack([self.qb_on.T, np.full((1, on), 1.0 / math.sqrt(nb))])
        self.tau_on = None if tau is None else tau[b0:]
        self.torque_weight = np.array([-d_unit[k] for k in braked])  # d . contrast_k
        self.weights = product_weights(on, q, n, float(wb))

        # r0's products: with wheel k's slip (its relative part: the contrast of the
        # blocks' residuals; its body part; its torque feature, zero but for rounding)
        # and with a brake share (the body rows only)
        r0_on = r0_rel[:, b0:]
        self.r0_slip = np.zeros((len(braked), self.ns))
        self.r0_slip[:, :on] = r0_on.sum(axis=0) / n - r0_on[list(braked)] - (wb / n) * r0_body[b0:]
        if tau is not None:
            self.r0_slip[:, -1] = -float(d_unit @ r0_rel @ tau)
        self.r0_brake = np.zeros(self.ng)
        self.r0_brake[:on] = r0_body[b0:]

    def shifted(self, pos: int, row: FloatArray) -> FloatArray:
        """The samples :meth:`columns` takes of braked wheel ``pos`` if its whole
        pressure trace were ``row`` (T,), for a probe of its lag (F8)."""
        out = self.pressures.copy()
        out[:, pos] = row[self.b0 * self.m : self.nb * self.m]
        return out

    def columns(
        self,
        wheels: Sequence[int],
        thetas: FloatArray,
        pressures: FloatArray | None = None,
        force_lags: Sequence[float] | None = None,
    ) -> Columns:
        """The columns (:class:`Columns`, D x wheel x candidate) of the braked wheels at
        positions ``wheels``, each at its row of ``thetas`` (len(wheels) x C).

        (F1) every hinge, samples first, through its wheel's force lag (F9;
        ``force_lags``: one per wheel of ``wheels`` instead of the design's); (F4) each
        block's three weighted sums of its m samples, one batched matrix product for all
        hinges; the running integral's
        block means, the block's own part plus the steps of the blocks before (a
        cumulative sum); (F5) the coordinates along qb and the intercept, and the
        torque feature; then the products with themselves and with r0. ``pressures``:
        the samples to take instead of the event's (:meth:`shifted`).
        """
        wheels = list(wheels)
        nw, n_cand = len(wheels), thetas.shape[-1]
        on, q, m, ns, ng = self.on, self.q, self.m, self.ns, self.ng
        x = nw * n_cand
        p = (self.pressures if pressures is None else pressures)[:, wheels, None]
        hinge = np.maximum(p - thetas.reshape(nw, n_cand), 0.0)  # (F1), (on m) x nw x C
        lags = self.force_lags[wheels] if force_lags is None else force_lags
        for i, tau in enumerate(lags):  # (F9) the force builds up behind the hinge
            if tau >= MIN_FORCE_LAG_S:
                hinge[:, i] = first_order_lag(hinge[:, i], self.sample_dt, float(tau))
        sums = np.matmul(self.block_weights, hinge.reshape(on, m, x))  # on x 3 x X
        hb, own_part, steps = sums[:, 0], sums[:, 1], sums[:, 2]
        if self.slip_factor is not None:  # (F2') each wheel's slip against its load
            hb = hb * np.repeat(self.slip_factor[:, wheels], n_cand, axis=1)
        entries = np.empty((ns + ng + len(SCALARS), x))
        slip, brake = entries[:ns], entries[ns : ns + ng]
        slip[:on] = hb
        slip[on : on + q + 1] = self.slip_coordinates @ hb  # along qb, the intercept
        if self.tau_on is None:
            slip[on + q + 1] = 0.0
        else:
            along_tau = (self.tau_on @ hb).reshape(nw, n_cand)
            slip[on + q + 1] = (along_tau * self.torque_weight[wheels, None]).ravel()
        brake[:on] = own_part + (np.cumsum(steps, axis=0) - steps)  # + the blocks before
        brake[on:] = self.qb_on.T @ brake[:on]
        w = self.weights
        products = entries[ns + ng :]  # SCALARS
        products[0] = w.slip_self @ np.square(slip)
        products[1] = w.brake @ np.square(brake)
        products[2] = w.slip_brake @ (slip[:ng] * brake)
        # each wheel's slips with its own r0 weights: one product per wheel, batched
        by_wheel = slip.reshape(ns, nw, n_cand).transpose(1, 0, 2)  # nw x ns x C
        products[3] = np.matmul(self.r0_slip[wheels][:, None, :], by_wheel).ravel()
        products[4] = self.r0_brake @ brake
        return Columns(entries.reshape(-1, nw, n_cand), ns, ng)
