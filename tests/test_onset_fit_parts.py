"""The event fit's small steps (apest.core.onset_fit) by hand: where the release
begins, and the least of a profile sampled on a grid."""

from __future__ import annotations

import numpy as np

from apest.core.onset_fit import _least, _released


def test_the_release_begins_where_a_wheel_falls_drop_bar_below_its_highest() -> None:
    p = np.array([[0.0, 1.0, 2.0, 2.0, 1.5, 0.5]])
    assert _released(p, 0.3) == 4  # 1.5 < 2.0 - 0.3
    assert _released(p, 0.5) == 5  # 1.5 is not below 1.5; 0.5 is
    assert _released(p, 2.0) == 6  # never: the length
    # the first wheel to fall ends it, whichever it is
    two = np.array([[0.0, 1.0, 2.0, 2.0, 2.0, 2.0], [0.0, 1.0, 1.0, 0.2, 0.0, 0.0]])
    assert _released(two, 0.5) == 3 and _released(two[::-1], 0.5) == 3


def test_the_least_of_a_profile_by_hand() -> None:
    # the vertex of the parabola through the lowest point and its neighbours
    assert _least(np.array([4.0, 1.0, 0.0, 1.0, 4.0]) + 2.0) == 2.0
    assert _least(np.array([3.0, 1.5, 1.0, 2.5])) == 0.9375  # 1 - (2.5 - 1.5)^2 / 8
    assert _least(np.array([1.5, 1.0, 2.5, 3.0])) == 0.9375  # its lowest at index 1
    assert _least(np.array([2.5, 1.0, 1.5])) == 0.9375  # ... and next to the end
    # at an end of the grid, or beside an impossible (infinite) score, the lowest itself
    assert _least(np.array([1.0, 2.0, 3.0])) == 1.0
    assert _least(np.array([3.0, 2.0, 1.0])) == 1.0
    assert _least(np.array([np.inf, 1.0, 2.0])) == 1.0
