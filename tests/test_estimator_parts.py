"""The estimator's event fit when it fails, without replays or the daemon.

tests/test_fit_error.py checks a fault in the fit through both replays, the status
frames and the daemon's log (a few seconds); these check the same in the estimator
alone, on a fixed drive of tests/test_tick_many.py, ticked one by one and in blocks:
what a mutation run of estimator.py needs, quickly.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

import pytest
from test_tick_many import _drive, compare_blocks

import apest.core.estimator as estimator_module
from apest.config import PROFILES
from apest.core.estimator import Estimator
from apest.core.event import EventResult

#: the default profile's undisturbed drive 7777 of 1300 rows fits twice: at rows 501
#: (events ending at 54.51 s) and 1094 (at 60.44 s), each fit settled the row after
SEED, N = 7777, 1200
#: blocks cut before, inside and right after the second fit
CUTS = [400, 1000, 1094, 1095, 1096]


class Faulty:
    """The fit, but raising for the events that end after ``t_end`` (the second one):
    at once (``at_call``) or after its first step (``mid_fit``, where a bug in the fit's
    arithmetic would raise). It depends on the window only, so the ticks one by one and
    the blocks meet the same faults."""

    def __init__(self, where: str, t_end: float) -> None:
        self.where, self.t_end, self.calls = where, t_end, 0
        self.real = estimator_module.fit_steps  # type: ignore[attr-defined]

    def __call__(self, t: Any, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        if t[-1] <= self.t_end:
            return self.real(t, *args, **kwargs)
        if self.where == "at_call":
            raise RuntimeError("injected fault at the fit's start")
        return self._broken()

    @staticmethod
    def _broken() -> Generator[None, None, Any]:
        yield
        raise ValueError("operands could not be broadcast together (injected fault)")


def _events(monkeypatch: pytest.MonkeyPatch, where: str) -> tuple[list[EventResult], Faulty]:
    params = PROFILES["default"]
    rows = _drive(Estimator(params), SEED, N + 100, 0)
    faulty = Faulty(where, 57.0)
    monkeypatch.setattr(estimator_module, "fit_steps", faulty)
    return compare_blocks(params, rows, N, CUTS), faulty


@pytest.mark.parametrize(
    ("where", "head", "innermost"),
    [
        ("mid_fit", "ValueError: operands could not be broadcast together (injected fault)",
         "in _broken"),
        ("at_call", "RuntimeError: injected fault at the fit's start", "in __call__"),
    ],
)  # fmt: skip
def test_a_fit_that_raises_drops_its_events_with_the_traceback(
    monkeypatch: pytest.MonkeyPatch, where: str, head: str, innermost: str
) -> None:
    """Every wheel's event of the failed fit is dropped as ``fit_error``, its detail the
    exception and a line per frame from the one that caught it (no source lines: the core
    reads no files), the same ticked one by one and in blocks; the fit before is kept."""
    events, faulty = _events(monkeypatch, where)
    fitted = [e for e in events if e.reason is None or e.reason.startswith("fit_")]
    assert [(e.wheel, e.accepted, e.reason) for e in fitted] == [
        *((w, True, None) for w in ("FL", "FR", "RL", "RR")),
        *((w, False, "fit_error") for w in ("FL", "FR", "RL", "RR")),
    ]
    assert faulty.calls == 4  # two fits, ticked one by one and in blocks
    for e in fitted[4:]:
        assert e.estimate_bar is None
        assert e.detail is not None
        first, *frames = e.detail.splitlines()
        assert first == head
        assert frames[0].endswith("in _guarded")  # where the fault was caught
        assert frames[-1].endswith(innermost)
        assert all(f.startswith('  File "') and ", line " in f for f in frames)
        assert frames[-1].split(", line ")[1].split(",")[0].isdigit()
    assert all(e.detail is None for e in events if e.reason != "fit_error")
    assert len({e.detail for e in fitted[4:]}) == 1


def test_a_fit_that_raises_at_once_fails_every_wheel() -> None:
    """A fit that raises before its first step: one failed fit per wheel, no step taken,
    the exception's type and text first in the detail."""

    def failing() -> Generator[None, None, Any]:
        raise KeyError("boom")
        yield  # a generator, like fit_steps

    job = estimator_module._guarded(failing, 3)
    with pytest.raises(StopIteration) as done:
        next(job)
    fits = done.value.value
    assert len(fits) == 3 and fits[0] is fits[2]
    f = fits[0]
    assert (f.ok, f.why) == (False, "error")
    assert f.detail.splitlines()[0] == "KeyError: 'boom'"
