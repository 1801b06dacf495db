"""The event fit's small linear algebra (apest.core.onset_scores) on matrices and
systems made by hand: the ridge, the whitening, and the sign rule of the profile."""

from __future__ import annotations

import numpy as np
import pytest

from apest.core.onset_design import Columns
from apest.core.onset_scores import (
    RIDGE,
    RIDGE_FLOOR,
    Elimination,
    inverse_factor,
    profile,
    ridged,
    whiten,
)


def test_ridged_raises_a_square_norm_by_its_fraction_and_the_floor() -> None:
    out = ridged(np.array([0.0, 2.0, 1e6]))
    assert out.tolist() == [RIDGE_FLOOR, 2.0 * (1.0 + RIDGE) + RIDGE_FLOOR, 1e6 * (1.0 + RIDGE)]
    assert out[0] > 0.0 and out[1] > 2.0 and out[2] > 1e6


def test_inverse_factor_by_hand() -> None:
    # m = L L' with L = [[2, 0], [1, 2]]: W = L^-1 = [[1/2, 0], [-1/4, 1/2]]
    assert inverse_factor([[4.0, 2.0], [2.0, 5.0]]) == [[0.5, 0.0], [-0.25, 0.5]]
    # 3 x 3, L = [[1, 0, 0], [2, 1, 0], [3, 4, 2]]
    low = np.array([[1.0, 0.0, 0.0], [2.0, 1.0, 0.0], [3.0, 4.0, 2.0]])
    w = inverse_factor((low @ low.T).tolist())
    assert w is not None
    assert np.allclose(np.array(w), np.linalg.inv(low), rtol=0, atol=1e-12)
    assert inverse_factor([[1e-6]]) == [[1e3]]


def test_inverse_factor_gives_up_relative_to_the_diagonal() -> None:
    # a pivot of 1e-8 against a diagonal of 1e6 keeps 1e-14 of its norm: singular
    assert inverse_factor([[1e6, 1e6], [1e6, 1e6 + 1e-8]]) is None
    assert inverse_factor([[1.0, 1.0], [1.0, 1.0]]) is None
    # the same shape at a small scale is not: its pivot keeps 1e-3 of the diagonal
    assert inverse_factor([[1e-6, 0.0], [0.0, 1e-9]]) is not None


def test_whiten_of_a_singular_matrix_is_the_pseudo_inverses() -> None:
    # eigenvalues 2e6 (along (1, 1)) and about 5e-8, below 1e-12 of the largest:
    # dropped; W is square, its second row 0, and W'W = v v' / 2e6
    m = 1e6 * np.array([[1.0, 1.0], [1.0, 1.0 + 1e-13]])
    w = whiten(m)
    assert w.shape == (2, 2) and w[1].tolist() == [0.0, 0.0]
    assert np.allclose(w.T @ w, np.full((2, 2), 0.25e-6), rtol=1e-9, atol=0)


def test_whiten_keeps_an_eigenvalue_above_1e_12_of_the_largest() -> None:
    # eigenvalues 0, 7.5e-13 and 0.5: 7.5e-13 > 1e-12 * 0.5 is kept (a threshold of
    # 1e-12 absolute would drop it), 0 is dropped
    m = 0.25 * np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 3e-12]])
    assert inverse_factor(m.tolist()) is None
    w = whiten(m)
    assert w.shape == (3, 3)
    ww = w.T @ w
    assert ww[2, 2] == pytest.approx(1.0 / 7.5e-13, rel=1e-9)
    assert np.allclose(ww[:2, :2], np.ones((2, 2)), rtol=1e-9, atol=0)


def test_whiten_of_zero_drops_every_direction() -> None:
    assert whiten(np.zeros((2, 2))).tolist() == [[0.0, 0.0], [0.0, 0.0]]


def _alone(s_hh: float, s_hg: float, s_gg: float, c_h: float, c_g: float) -> float:
    """The profile of one candidate with no other wheel: its five numbers are given
    directly (the elimination's rows the identity, its offsets 0)."""
    elim = Elimination(nf=0, rows=np.eye(5), offsets=np.zeros(5), const=10.0)
    cand = Columns(np.array([[s_hh], [s_hg], [s_gg], [c_h], [c_g]]), 0, 0)
    return float(profile(cand, elim)[0])


def test_the_profile_by_hand_and_its_sign_rule() -> None:
    # a = [[2, 1], [1, 2]], c = (3, 3): gains (1, 1), SS = 10 - 6 (to the ridge)
    assert _alone(2.0, 1.0, 2.0, 3.0, 3.0) == pytest.approx(4.0, rel=1e-12)
    # a slip that explains everything and a brake gain of exactly 0: not positive,
    # so the candidate is impossible (inf), as is one with a negative gain
    assert _alone(1.0, 0.0, 1.0, 1.0, 0.0) == np.inf
    assert _alone(1.0, 0.0, 1.0, 0.0, 1.0) == np.inf
    assert _alone(1.0, 0.0, 1.0, 1.0, -1.0) == np.inf
    assert _alone(1.0, 0.0, 1.0, 1.0, 1e-9) == pytest.approx(9.0, rel=1e-12)


def test_a_pivot_of_exactly_1e_12_of_its_diagonal_is_singular() -> None:
    # found by search: c - b^2 rounds to exactly 1e-12 c, the pivot test's bound
    b, c = 1.0000444493028002, 1.000088900582341
    assert c - b * b == 1e-12 * c
    assert inverse_factor([[1.0, b], [b, c]]) is None
    assert inverse_factor([[1.0, b], [b, c * (1.0 + 1e-15)]]) is not None
