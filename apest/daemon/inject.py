"""Test-only fault injection for the daemon's fault scenarios (docs/operations.md).

``APEST_FAULT_INJECT`` in the daemon's environment, read once at start, arms
faults that cannot be caused from outside the process:

- ``fit_error=N``: an :class:`InjectedFault` is raised inside the N-th
  braking-event fit of this process (the core drops that fit's events with
  reason ``fit_error`` and goes on);
- ``save_pause_s=S``: every state save pauses S seconds with half of its
  temporary file written, so that a ``kill -9`` lands in the middle of a save.

The pure core is not changed for this: it offers a hook that wraps each event
fit it starts (:meth:`apest.engine.Engine.set_fit_hook`), and :func:`fit_error_hook`
is such a wrapper; nothing global is patched. An armed
daemon says so at start (``fault_injection_armed``, a warning).

>>> parse_faults("fit_error=2, save_pause_s=1.5")
{'fit_error': 2.0, 'save_pause_s': 1.5}
>>> parse_faults("")
{}
>>> parse_faults("boom=1")
Traceback (most recent call last):
...
ValueError: APEST_FAULT_INJECT: unknown fault 'boom' (known: fit_error, save_pause_s)
"""

from __future__ import annotations

import math
from collections.abc import Generator
from typing import Any

from apest.core.estimator import FitHook

ENV = "APEST_FAULT_INJECT"
KNOWN = ("fit_error", "save_pause_s")


class InjectedFault(RuntimeError):
    """The exception an armed fault raises."""


def parse_faults(text: str) -> dict[str, float]:
    """``name=value`` pairs, comma separated; raises ValueError naming a bad one."""
    out: dict[str, float] = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, value = item.partition("=")
        name = name.strip()
        if name not in KNOWN:
            raise ValueError(f"{ENV}: unknown fault {name!r} (known: {', '.join(KNOWN)})")
        try:
            number = float(value) if sep else math.nan
        except ValueError:
            number = math.nan
        if not math.isfinite(number) or number < 0:
            raise ValueError(f"{ENV}: {name} needs a number >= 0, not {value.strip()!r}")
        out[name] = number
    return out


def _faulty(job: Generator[None, None, Any], n: int) -> Generator[None, None, Any]:
    """``job``'s steps, with an :class:`InjectedFault` thrown into it at its first
    suspension, i.e. raised inside the fit where it was paused, as a bug there would
    be; whatever guards the fit (or nothing: then it propagates) deals with it."""
    try:
        next(job)  # the fit's first step: it is now paused inside the fit
    except StopIteration as done:
        return done.value  # finished in one step: nothing to throw into
    try:
        job.throw(InjectedFault(f"injected fault in braking-event fit {n} ({ENV})"))
    except StopIteration as done:
        return done.value  # the fit's guard turned the exception into its result
    yield  # it caught the exception and paused again: go on with it
    return (yield from job)


def fit_error_hook(nth: int) -> FitHook:
    """A fit hook (:meth:`apest.engine.Engine.set_fit_hook`) that makes the ``nth`` event
    fit raise an :class:`InjectedFault` at its first step, and leaves the others be."""

    def hook(n: int, job: Generator[None, None, Any]) -> Generator[None, None, Any]:
        return _faulty(job, n) if n == nth else job

    return hook
