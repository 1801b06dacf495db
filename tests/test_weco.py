"""The Western Electric rules one point at a time: each rule on both sides, boundaries."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apest.core.weco import WecoRules


def _feed(w: WecoRules, zs: list[float]) -> list[int | None]:
    return [w.update(z) for z in zs]


def _mirror(zs: list[float]) -> list[float]:
    return [-z for z in zs]


# -- rule 1: one point beyond 3 sigma --------------------------------------------------


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["upper", "lower"])
def test_rule1_boundary(sign: float) -> None:
    w = WecoRules(rules=(1,))
    assert w.update(sign * 3.0) is None  # exactly 3 sigma is not beyond
    assert w.update(sign * 2.9) is None
    assert w.update(sign * 3.0001) == 1


def test_rule1_lower_side_only() -> None:
    w = WecoRules(rules=(1,), side="lower")
    assert _feed(w, [3.0001, 50.0, 1e9]) == [None, None, None]
    assert w.update(-3.0001) == 1


# -- rule 2: two of the last three beyond 2 sigma, same side ---------------------------


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["upper", "lower"])
def test_rule2_fires(sign: float) -> None:
    w = WecoRules(rules=(2,))
    assert _feed(w, [sign * z for z in (2.5, 0.0, 2.1)]) == [None, None, 2]
    w.reset()
    assert _feed(w, [sign * z for z in (2.5, 2.5)]) == [None, 2]


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["upper", "lower"])
def test_rule2_does_not_fire(sign: float) -> None:
    w = WecoRules(rules=(2,))
    # exactly 2 sigma is not beyond; points four apart are not two of three
    assert _feed(w, [sign * z for z in (2.0, 2.0, 2.0, 2.5, 0.0, 0.0, 2.5)]) == [None] * 7


def test_rule2_needs_the_same_side() -> None:
    w = WecoRules(rules=(2,))
    assert _feed(w, [2.5, -2.5, 0.0, 2.5, -2.5]) == [None] * 5


def test_rule2_lower_side_only() -> None:
    w = WecoRules(rules=(2,), side="lower")
    assert _feed(w, [2.5, 2.5, 2.5]) == [None] * 3
    assert _feed(w, [-2.5, -2.5]) == [None, 2]


# -- rule 3: four of the last five beyond 1 sigma, same side ---------------------------


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["upper", "lower"])
def test_rule3_fires(sign: float) -> None:
    w = WecoRules(rules=(3,))
    zs = [sign * z for z in (1.5, 1.5, 0.0, 1.5, 1.01)]
    assert _feed(w, zs) == [None, None, None, None, 3]


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["upper", "lower"])
def test_rule3_does_not_fire(sign: float) -> None:
    w = WecoRules(rules=(3,))
    # exactly 1 sigma is not beyond; three of five is not four
    zs = [sign * z for z in (1.0, 1.0, 1.0, 1.0, 1.0, 1.5, 1.5, 0.0, 0.0, 1.5, 1.5)]
    assert _feed(w, zs) == [None] * len(zs)


def test_rule3_needs_the_same_side() -> None:
    w = WecoRules(rules=(3,))
    assert _feed(w, [1.5, 1.5, -1.5, -1.5, 1.5, -1.5]) == [None] * 6


def test_rule3_lower_side_only() -> None:
    w = WecoRules(rules=(3,), side="lower")
    assert _feed(w, [1.5] * 8) == [None] * 8
    assert _feed(w, [-1.5] * 4) == [None, None, None, 3]


# -- rule 4: nine in a row on one side of the mean -------------------------------------


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["upper", "lower"])
def test_rule4_fires_on_the_ninth(sign: float) -> None:
    w = WecoRules(rules=(4,))
    assert _feed(w, [sign * 0.1] * 9) == [None] * 8 + [4]


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["upper", "lower"])
def test_rule4_run_broken_by_zero_or_other_side(sign: float) -> None:
    w = WecoRules(rules=(4,))
    zs = [sign * 0.1] * 8 + [0.0] + [sign * 0.1] * 8 + [-sign * 0.1] + [sign * 0.1] * 8
    assert _feed(w, zs) == [None] * len(zs)


def test_rule4_lower_side_only() -> None:
    w = WecoRules(rules=(4,), side="lower")
    assert _feed(w, [0.5] * 20) == [None] * 20
    assert _feed(w, [-0.5] * 9) == [None] * 8 + [4]


# -- the modified set, precedence, reset -----------------------------------------------


def test_modified_set_ignores_rule2_and_rule4_patterns() -> None:
    w = WecoRules(rules=(1, 3))
    assert _feed(w, [2.5, 0.0, 2.5]) == [None] * 3  # rule 2 pattern
    w.reset()
    assert _feed(w, [-2.5, 0.0, -2.5]) == [None] * 3
    w.reset()
    assert _feed(w, [0.5] * 12) == [None] * 12  # rule 4 pattern
    w.reset()
    assert _feed(w, [-0.5] * 12) == [None] * 12
    w.reset()
    assert _feed(w, [-1.5] * 4) == [None, None, None, 3]
    w.reset()
    assert w.update(-3.5) == 1


def test_all_rules_same_patterns_do_fire() -> None:
    w = WecoRules(rules=(1, 2, 3, 4))
    assert _feed(w, [2.5, 0.0, 2.5]) == [None, None, 2]
    w.reset()
    assert _feed(w, [0.5] * 9) == [None] * 8 + [4]


def test_lowest_rule_number_wins() -> None:
    w = WecoRules(rules=(1, 3))
    assert _feed(w, [-1.5, -1.5, -1.5, -3.5]) == [None, None, None, 1]


def test_lower_side_ignores_every_upper_deviation() -> None:
    w = WecoRules(rules=(1, 2, 3, 4), side="lower")
    ups = [3.5, 2.5, 2.5, 1.5, 1.5, 1.5, 1.5, 0.5, 0.5, 0.5, 0.5, 0.5, 9.0]
    assert _feed(w, ups) == [None] * len(ups)


def test_docstring_example() -> None:
    w = WecoRules(rules=(1, 3))
    assert _feed(w, [0.5, -1.5, -1.2, -0.2, -1.1, -1.3]) == [None] * 5 + [3]


def test_reset_forgets_history() -> None:
    w = WecoRules(rules=(2, 3, 4))
    _feed(w, [-1.5, -2.5, -1.5] + [-0.5] * 5)
    w.reset()
    assert w.update(-2.5) is None  # would be rule 2 without the reset
    w.reset()
    assert _feed(w, [-1.5] * 3) == [None] * 3
    w.reset()
    assert _feed(w, [-0.5] * 8) == [None] * 8


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"rules": ()}, "non-empty subset"),
        ({"rules": (1, 5)}, "non-empty subset"),
        ({"rules": (0,)}, "non-empty subset"),
        ({"side": "upper"}, "side must be"),
    ],
)
def test_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        WecoRules(**kwargs)


# -- the block scan against the point updates, on runs and at the zone boundaries ------

#: the zone boundaries themselves (where > and >= differ), both sides, and zero
_LEVELS = st.sampled_from([-4.0, -3.0, -2.5, -2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0])
#: runs of one value: long ones make rule 4 and the zone counts fire mid-block
_RUNS = st.lists(
    st.tuples(_LEVELS | st.floats(-4.0, 4.0, allow_nan=False), st.integers(1, 12)), max_size=10
)


def _points(runs: list[tuple[float, int]]) -> list[float]:
    return [z for z, k in runs for _ in range(k)]


def _state(w: WecoRules) -> tuple[int, ...]:
    return (w._hi1, w._lo1, w._hi2, w._lo2, w._run)


@settings(max_examples=400, deadline=None)
@given(
    rules=st.sets(st.integers(1, 4), min_size=1),
    side=st.sampled_from(["both", "lower"]),
    before=_RUNS,
    block=_RUNS,
    after=_RUNS,
)
def test_scan_equals_updates_on_runs_and_boundaries(
    rules: set[int],
    side: str,
    before: list[tuple[float, int]],
    block: list[tuple[float, int]],
    after: list[tuple[float, int]],
) -> None:
    """scan gives the first firing the updates give, and leaves the very state they
    leave (bit histories and the run), whatever came before."""
    one, bulk = WecoRules(rules, side), WecoRules(rules, side)
    for z in _points(before):
        assert one.update(z) == bulk.update(z)
    zs = _points(block)
    expected = None
    for i, z in enumerate(zs):
        rule = one.update(z)
        if rule is not None:
            expected = (i, rule)
            break
    assert bulk.scan(np.array(zs, dtype=float)) == expected
    assert _state(bulk) == _state(one)
    assert [one.update(z) for z in _points(after)] == [bulk.update(z) for z in _points(after)]


def _scan_as_updates(rules: set[int], side: str, before: list[float], block: list[float]) -> None:
    one, bulk = WecoRules(rules, side), WecoRules(rules, side)
    for z in before:
        one.update(z)
        bulk.update(z)
    expected = None
    for i, z in enumerate(block):
        if (rule := one.update(z)) is not None:
            expected = (i, rule)
            break
    assert bulk.scan(np.array(block, dtype=float)) == expected, (before, block)
    assert _state(bulk) == _state(one), (before, block)


@pytest.mark.parametrize("rule", [2, 3])
def test_scan_counts_every_point_before_the_block(rule: int) -> None:
    """Every pattern of the last four points before the block and the first four in it
    (beyond the rule's zone or not): the zone counts straddle the block's start."""
    beyond = -2.5 if rule == 2 else -1.5
    for k in range(256):
        pts = [beyond if k >> b & 1 else 0.0 for b in range(8)]
        _scan_as_updates({rule}, "both", [0.0, *pts[:4]], pts[4:])


@pytest.mark.parametrize(
    ("before", "block"),
    [
        ([], [0.5] * 5 + [0.0] + [0.5] * 4),  # a zero breaks a run of 9 (rule 4)
        ([], [-0.5] * 5 + [0.0] + [-0.5] * 4),
        ([0.5], [0.5] * 8),  # a run of one before the block goes on in it: 9
        ([-0.5], [-0.5] * 8),
        ([-0.5], [0.5] * 8),  # the other side: the run starts anew
        ([0.5] * 3, [0.3, 0.2, 0.1, 0.4, 0.2, 0.1, 0.0]),  # the block ends on the mean
        ([], [0.5, -0.5] * 4 + [0.0]),
        ([0.5] * 3, [0.5] * 5 + [-0.5, 0.5]),  # the point before the block's last breaks it
        ([-0.5] * 3, [-0.5] * 5 + [0.0, -0.5]),
    ],
)
def test_scan_carries_the_run_across_the_block(before: list[float], block: list[float]) -> None:
    for side in ("both", "lower"):
        _scan_as_updates({4}, side, before, block)
        _scan_as_updates({1, 4}, side, before, block)
