"""Estimator.tick_many against tick() on a few fixed drives, quick enough for mutmut.

tests/test_tick_many.py draws 40 drives per run (about 10 s): too slow to run once per
mutant of wheel.py and estimator.py. These drives are fixed and cover what its
strategies vary: both profiles (the event fit in the default one), each WECO rule set
and side, the reference frozen and not, disturbances of every kind, and blocks cut
before, inside and right after events, in an event's last samples below the threshold,
and around the tick where an event fit runs (a fit going on into the next block).
"""

from __future__ import annotations

import pytest
from test_tick_many import check_blocks

#: (seed, profile, rules, side, freeze, disturb, cuts)
DRIVES = [
    (0, "default", (1, 3), "lower", True, 6, [1, 350, 510, 523, 524, 1200, 1201, 2000]),
    (17, "thesis", (1, 2, 3, 4), "both", False, 12, [97, 98, 1000, 1500, 1777]),
    (4242, "default", (3,), "both", False, 12, [400, 577, 579, 1300, 1900, 2398]),
    (999, "thesis", (1, 3), "lower", True, 8, [5, 600, 601, 1100, 1650, 2300]),
    (7777, "default", (1, 2, 3, 4), "lower", False, 3, [250, 614, 615, 1681, 1682, 2100]),
    (3, "thesis", (3,), "both", True, 0, [2399]),
]


@pytest.mark.parametrize(("seed", "profile", "rules", "side", "freeze", "disturb", "cuts"), DRIVES)
def test_blocks_equal_ticks_on_fixed_drives(
    seed: int,
    profile: str,
    rules: tuple[int, ...],
    side: str,
    freeze: bool,
    disturb: int,
    cuts: list[int],
) -> None:
    """The blocks give the ticks' events, published states and final state, bit for bit."""
    check_blocks(seed, profile, rules, side, freeze, disturb, cuts)
