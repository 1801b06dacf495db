"""The event fit's least squares for fixed thetas, on reduced columns.

docs/method.md section 2.1, (F5)-(F6). For fixed thetas the model of
:mod:`apest.core.onset_design` is linear in the gains: each braked wheel's slip
gain K_k and the shared brake gain G, after the fixed columns are projected out.
With X the projected slip and brake columns and r0 the residual on the fixed
columns, the residual sum of squares is (F6)

    SS = |r0|^2 - b' M^-1 b,   M = X'X,  b = X'r0,

and every entry of M and b is a product of :class:`~apest.core.onset_design.Columns`
(:class:`~apest.core.onset_design.EventDesign`'s weights, F5).

* :func:`full_fit` solves (F6) for every braked wheel's column given (the descent's
  start and its final fit).
* :func:`profile` scores a whole grid of one wheel's thetas with the other wheels'
  thetas fixed. Only that wheel's slip column and the brake column change with its
  theta, so the other slips are eliminated once (:func:`eliminate`, a Schur
  complement) and each candidate solves a 2 x 2 system in closed form.

>>> import numpy as np
>>> from apest.core.onset_design import EventDesign
>>> from apest.core.params import OnsetParams
>>> t = np.arange(400) * 0.01
>>> p = np.clip(t - 3.0, 0.0, None)[None, :]
>>> v = 50.0 - np.vstack([np.zeros(400), 0.5 * np.clip(p[0] - 0.4, 0.0, None)])
>>> des = EventDesign(t, v, p, [1], OnsetParams(method="fit"), None, None, None)
>>> cols = des.columns([0], np.array([[0.2, 0.4, 0.6]]))
>>> ss = profile(cols.at(0), eliminate(des, cols.candidates(1), 0))
>>> int(np.argmin(ss))                                        # theta = 0.4 fits best
1
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from apest.core.onset_design import SCALARS, Columns, EventDesign

FloatArray = npt.NDArray[np.float64]

#: Tikhonov regularisation of the normal equations, scaled to each column: its
#: square norm is raised by this fraction, which keeps columns that are collinear to
#: working precision solvable (four wheels at one theta with one pressure trace:
#: an eigenvalue 1e-21 of the largest) and moves no score by more than
#: this fraction of what the column explains ...
RIDGE = 1e-14
#: ... and by this much, so that a column that is zero (a hinge that never opens)
#: keeps them solvable, with gain 0. The floor is tiny because an absolute ridge as
#: large as 1e-12 biases the small columns of a hinge that opens at the end of the
#: window: 7 % of the square norm of a brake share of 1.4e-11, enough to flip a verdict
RIDGE_FLOOR = 1e-150


def ridged(square_norm: FloatArray) -> FloatArray:
    """A column's square norm as the normal equations take it (:data:`RIDGE`).

    >>> ridged(np.array([0.0, 2.0])).tolist()
    [1e-150, 2.00000000000002]
    """
    out: FloatArray = square_norm * (1.0 + RIDGE) + RIDGE_FLOOR
    return out


def inverse_factor(m: list[list[float]]) -> list[list[float]] | None:
    """The inverse W of m's Cholesky factor L (m = L L', so W'W = m^-1; lower
    triangular), or None if a column of L keeps less than 1e-6 of its norm (m is
    nearly singular). m small, symmetric; its lower triangle is read. Plain loops:
    for the 1 x 1 to 3 x 3 matrices of :func:`eliminate` they take a few
    microseconds, less than one numpy call on them.

    >>> inverse_factor([[4.0, 2.0], [2.0, 5.0]])
    [[0.5, 0.0], [-0.25, 0.5]]
    >>> inverse_factor([[1.0, 1.0], [1.0, 1.0]]) is None
    True
    """
    k = len(m)
    low = [[0.0] * k for _ in range(k)]  # L, row by row: m[i][j] = sum_s L[i][s] L[j][s]
    for i in range(k):
        for j in range(i):
            acc = m[i][j]
            for s in range(j):
                acc -= low[i][s] * low[j][s]
            low[i][j] = acc / low[j][j]
        d = m[i][i]
        for s in range(i):
            d -= low[i][s] * low[i][s]
        if not d > 1e-12 * m[i][i]:
            return None
        low[i][i] = math.sqrt(d)
    inv = [[0.0] * k for _ in range(k)]  # W = L^-1 by forward substitution
    for i in range(k):
        inv[i][i] = 1.0 / low[i][i]
        for j in range(i):
            acc = 0.0
            for s in range(j, i):
                acc -= low[i][s] * inv[s][j]
            inv[i][j] = acc * inv[i][i]
    return inv


def whiten(m: FloatArray) -> FloatArray:
    """W with W'W = m^-1 (m small, symmetric positive definite; :func:`inverse_factor`).
    Where m is singular to working precision, the pseudo-inverse's (the directions
    m cannot tell apart are dropped).

    >>> whiten(np.array([[4.0, 2.0], [2.0, 5.0]])).tolist()
    [[0.5, 0.0], [-0.25, 0.5]]
    """
    w = inverse_factor(m.tolist())
    if w is not None:
        return np.array(w).reshape(m.shape)
    vals, vecs = np.linalg.eigh(m)
    keep = vals > 1e-12 * max(float(vals.max()), 0.0)
    pseudo: FloatArray = (vecs[:, keep] / np.sqrt(vals[keep])).T
    return np.concatenate([pseudo, np.zeros((m.shape[0] - pseudo.shape[0], m.shape[0]))])


def full_fit(des: EventDesign, cols: Columns) -> tuple[FloatArray, FloatArray]:
    """(F6) for C candidates, each a column of every braked wheel (``cols``: D x B x C):
    SS (C,) and the gains (C x (B + 1): K_1 ... K_B, G).

    The normal matrix M: the slips' products with each other (the diagonal their
    own squares), with the brake column (all wheels' shares summed) and the brake
    column's square; b: the products with r0.
    """
    _, nbr, n_cand = cols.entries.shape
    w = des.weights
    slips = cols.slip.transpose(2, 1, 0)  # C x B x ns
    brake = cols.brake.sum(axis=1).T  # C x ng: the brake column, all wheels' shares
    m = np.empty((n_cand, nbr + 1, nbr + 1))
    m[:, :nbr, :nbr] = (slips * w.slip_cross) @ slips.transpose(0, 2, 1)
    m[:, np.arange(nbr), np.arange(nbr)] = ridged(cols.slip_slip.T)
    slip_brake = (slips[:, :, : des.ng] * w.slip_brake) @ brake[:, :, None]  # C x B x 1
    m[:, :nbr, nbr] = m[:, nbr, :nbr] = slip_brake[:, :, 0]
    m[:, nbr, nbr] = ridged(np.square(brake) @ w.brake)
    b = np.empty((n_cand, nbr + 1))
    b[:, :nbr] = cols.slip_r0.T
    b[:, nbr] = cols.brake_r0.sum(axis=0)
    gains: FloatArray = np.linalg.solve(m, b[:, :, None])[:, :, 0]
    ss: FloatArray = des.ss0 - (b * gains).sum(axis=1)
    return ss, gains


@dataclass(frozen=True, slots=True)
class Elimination:
    """What :func:`profile` needs of the other braked wheels, their thetas fixed.

    Every number of a candidate's 2 x 2 system is linear in its column's entries
    (:class:`~apest.core.onset_design.Columns`), so it is a row of ``rows`` (dotted
    with them) plus its entry of ``offsets``. The rows, in order:

    * z_slip = W y_slip (nf rows): the candidate slip's products y with the other
      slips, whitened (W'W = M^-1, M the other slips' normal matrix);
    * z_brake = W y_brake (nf rows): the same for the brake column, which is the
      candidate's share plus the rest (the other wheels' shares);
    * s_hh, s_hg, s_gg: the products of the candidate's slip h and the brake
      column g (the rest's part included);
    * r_h - u'y_slip, r_g - u'y_brake: their products with r0, less those the
      other slips explain (u = M^-1 b, b the other slips' products with r0).

    ``const`` = |r0|^2 - b'M^-1 b: the fit of the other wheels alone (F6).
    """

    nf: int
    rows: FloatArray  # (2 nf + 5) x D
    offsets: FloatArray  # 2 nf + 5
    const: float


@functools.lru_cache(maxsize=64)
def _row_template(nf: int, ns: int, ng: int) -> FloatArray:
    """:class:`Elimination`'s rows before the other wheels fill them: each of s_hh,
    s_hg, s_gg, c_h and c_g starts from the candidate's own product (read-only)."""
    scalar = ns + ng  # where a column's products start (SCALARS)
    rows = np.zeros((2 * nf + 5, scalar + len(SCALARS)))
    for row, name in enumerate(["slip_slip", "slip_brake", "brake_brake", "slip_r0", "brake_r0"]):
        rows[2 * nf + row, scalar + SCALARS.index(name)] = 1.0
    rows.flags.writeable = False
    return rows


def eliminate(des: EventDesign, current: Columns, pos: int) -> Elimination:
    """:class:`Elimination` of every braked wheel but ``pos`` (``current``: D x B, each
    wheel's column at its theta). With W'W = M^-1 and u = M^-1 b, u'y = (W b).(W y):
    the rows of c_h and c_g are those of z_slip and z_brake weighted by W b."""
    nbr = current.entries.shape[1]
    others = [f for f in range(nbr) if f != pos]
    nf, ns, ng = len(others), des.ns, des.ng
    w = des.weights
    theirs = current.entries[:, others]  # D x nf: the other wheels' columns
    own = theirs[ns + ng :]  # their products (SCALARS)
    slips = theirs[:ns].T  # nf x ns
    slip_for_slip = slips * w.slip_cross  # a product with a candidate's slip
    slip_for_brake = slips[:, :ng] * w.slip_brake  # ... with a candidate's brake share
    m = slip_for_slip @ slips.T  # the other slips' normal matrix
    m.flat[:: nf + 1] = ridged(own[SCALARS.index("slip_slip")])  # its diagonal
    white = whiten(m)
    white_b = white @ own[SCALARS.index("slip_r0")]
    rest = theirs[ns : ns + ng].sum(axis=1)  # the others' part of the brake column
    rest_for_brake = rest * w.brake
    z_slip = white @ slip_for_slip
    z_brake = white @ slip_for_brake
    z_brake_rest = white @ (slip_for_brake @ rest)  # the rest's part of z_brake
    rows = _row_template(nf, ns, ng).copy()
    offsets = np.zeros(2 * nf + 5)
    s_hh, s_hg, s_gg, c_h, c_g = range(2 * nf, 2 * nf + 5)
    rows[:nf, :ns] = z_slip
    rows[nf:s_hh, ns : ns + ng] = z_brake
    offsets[nf:s_hh] = z_brake_rest
    rows[s_hg, :ng] = rest * w.slip_brake
    rows[s_gg, ns : ns + ng] = 2.0 * rest_for_brake
    offsets[s_gg] = rest @ rest_for_brake
    rows[c_h, :ns] = -(white_b @ z_slip)
    rows[c_g, ns : ns + ng] = -(white_b @ z_brake)
    offsets[c_g] = own[SCALARS.index("brake_r0")].sum() - white_b @ z_brake_rest
    return Elimination(nf, rows, offsets, des.ss0 - float(white_b @ white_b))


def profile(cand: Columns, elim: Elimination) -> FloatArray:
    """SS (F6) for each of one wheel's candidate columns ``cand`` (D x C), the other
    wheels fixed (``elim``).

    The 2 x 2 system of the candidate's slip h and the brake column g, with the other
    slips eliminated (a Schur complement: a = s - z'z; c = r - u'y), solved in closed
    form. A candidate whose two gains are not both positive is physically impossible
    (a brake cannot speed a wheel up) and scores infinity.
    """
    nf = elim.nf
    linear = elim.rows @ cand.entries + elim.offsets[:, None]
    z = linear[: 2 * nf].reshape(2, nf, linear.shape[1])  # z_slip, z_brake
    zz = np.einsum("ifc,jfc->ijc", z, z)  # zz[i, j] = z_i . z_j, per candidate
    s_hh, s_hg, s_gg = linear[2 * nf : 2 * nf + 3]
    a_hh, a_hg, a_gg = ridged(s_hh) - zz[0, 0], s_hg - zz[0, 1], ridged(s_gg) - zz[1, 1]
    c_h, c_g = linear[2 * nf + 3 :]
    det = a_hh * a_gg - a_hg * a_hg
    k_h = (a_gg * c_h - a_hg * c_g) / det
    k_g = (a_hh * c_g - a_hg * c_h) / det
    ss = elim.const - (k_h * c_h + k_g * c_g)
    out: FloatArray = np.where((k_h > 0.0) & (k_g > 0.0), ss, np.inf)
    return out
