"""The operations log: what the estimator did, as structlog events, and a status line.

Per tick, the braking events that ended become ``observation_accepted`` (and
``estimate_updated`` with the new estimate) or ``event_rejected`` with the
reason; a ``fit_error`` (a bug in the event fit) is also an error line with the
traceback. At the estimate rate the input groups of APEST_Status are checked:
a group going stale logs ``input_stale``, coming back ``input_restored``, and a
wheel whose published state changes logs ``estimate_updated``.
"""

from __future__ import annotations

from typing import Any

from apest.core.event import EventResult
from apest.engine import STATUS_GROUPS, Engine

#: names of the APEST_Status input-group bits, for the log
GROUP_NAMES: dict[int, str] = {1: "wheel_speeds", 2: "brake_pressures", 4: "driver", 8: "vehicle"}
assert set(GROUP_NAMES) == {bit for bit, _ in STATUS_GROUPS}


def group_names(mask: int) -> list[str]:
    """The group names of an APEST_Status input mask.

    >>> group_names(5)
    ['wheel_speeds', 'driver']
    """
    return [name for bit, name in GROUP_NAMES.items() if mask & bit]


class Reporter:
    """Turns engine results and transitions into log events."""

    def __init__(self, log: Any) -> None:
        self.log = log
        self._stale = 0
        self._first_check = True
        self._wheel_state: dict[str, tuple[int, int]] = {}

    def events(self, engine: Engine, events: list[EventResult]) -> None:
        for e in events:
            if e.accepted:
                self.log.info(
                    "observation_accepted",
                    wheel=e.wheel,
                    t=round(e.t, 3),
                    pressure_bar=_r(e.pressure_bar),
                    estimate_bar=_r(e.estimate_bar),
                    rule=e.rule,
                )
            else:
                self.log.info(
                    "event_rejected",
                    wheel=e.wheel,
                    reason=e.reason,
                    t=round(e.t, 3),
                    t_start=round(e.t_start, 3),
                    t_end=round(e.t_end, 3),
                )
            if e.reason == "fit_error":  # a bug in the event fit: the event was dropped
                self.log.error(
                    "fit_error",
                    wheel=e.wheel,
                    t=round(e.t, 3),
                    t_start=round(e.t_start, 3),
                    t_end=round(e.t_end, 3),
                    traceback=e.detail,
                )
        if events:
            self.wheels(engine)

    def wheels(self, engine: Engine) -> None:
        """Log ``estimate_updated`` for wheels whose estimate count or state changed."""
        for w in engine.wheels:
            key = (w.filter.count, int(w.state))
            if self._wheel_state.get(w.name) != key:
                known = w.name in self._wheel_state
                self._wheel_state[w.name] = key
                if known:
                    self.log.info(
                        "estimate_updated",
                        wheel=w.name,
                        estimate_bar=_r(w.filter.estimate),
                        spread_bar=_r(w.filter.spread),
                        observations=w.filter.count,
                        state=w.state.label,
                    )

    def inputs(self, engine: Engine, t: float) -> int:
        """Check the input groups at time ``t``; log transitions; return the stale mask."""
        stale, _missing = engine.input_masks(t)
        went, back = stale & ~self._stale, self._stale & ~stale
        if went:
            self.log.warning(
                "input_stale",
                groups=group_names(went),
                at_start=self._first_check,
                stale_after_s=engine.config.estimator.stale_after_s,
            )
        if back:
            self.log.info("input_restored", groups=group_names(back))
        self._stale = stale
        self._first_check = False
        self.wheels(engine)
        return stale


def _r(v: float | None) -> float | None:
    return None if v is None else round(v, 4)


def status_line(
    engine: Engine, stale: int, bus_open: bool, yielded: list[int] | None = None
) -> str:
    """One line for systemd's STATUS=: each wheel's state, estimate and observation
    count, then the health counters and what is wrong (stale input groups, the bus
    down, output ids yielded to another sender).

    >>> from apest.config import load_config
    >>> line = status_line(Engine(load_config()), 2, False, [0x18FF2080])
    >>> line.split(" | ")[0].split("; ")[0]
    'FL stale 0.400 bar n=0'
    >>> line.split(" | ")[1]
    'overruns=0 bus_errors=0 decode_errors=0 stale=brake_pressures bus=down yielded=0x18FF2080'
    """
    parts = [
        f"{w.name} {w.state.label} {w.filter.estimate:.3f} bar n={w.filter.count}"
        for w in engine.wheels
    ]
    health = f"overruns={engine.overruns} bus_errors={engine.bus_errors}"
    health += f" decode_errors={engine.decode_counters.errors}"
    if stale:
        health += " stale=" + ",".join(group_names(stale))
    if not bus_open:
        health += " bus=down"
    if yielded:
        health += " yielded=" + ",".join(f"0x{i:08X}" for i in yielded)
    return "; ".join(parts) + " | " + health
