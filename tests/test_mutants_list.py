"""The planted-bug list (tests/mutants/bugs.toml) is well formed and every patch applies
to this checkout, so a change that moves a bug's code fails here, at once, and not
only in `make mutants` (docs/testing.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "mutants"))
import plant  # tests/mutants/plant.py

BUGS = plant.load()


@pytest.mark.parametrize("bug", BUGS, ids=[b.name for b in BUGS])
def test_the_planted_bug_applies(bug: plant.Bug) -> None:
    assert plant.problem(bug) is None
    for arg in bug.tests:  # its tests exist
        assert (plant.ROOT / arg.split("::")[0]).exists(), arg


def test_a_gone_text_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "x.py").write_text("a = 1\na = 1\n")
    bug = plant.Bug("b", "x.py", "a = 1", "a = 2", ["tests"], "why")
    assert plant.problem(bug, tmp_path) == "its old text occurs 2 times in x.py (expected once)"
    gone = plant.Bug("b", "x.py", "b = 1", "b = 2", ["tests"], "why")
    assert "occurs 0 times" in str(plant.problem(gone, tmp_path))
    assert "does not exist" in str(plant.problem(plant.Bug("b", "y.py", "", "", [], ""), tmp_path))
