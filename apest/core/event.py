"""What a braking event yields: an accepted observation or a rejection with its reason.

An event starts when the wheel's aligned pressure rises above the threshold and
ends when it has stayed back at or below it (thesis ch. 7.3.3). Its single
observation is the aligned pressure at the point of deviation (ch. 8).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class WheelState(IntEnum):
    """EstimateState of APEST_Estimate* (docs/interface.md)."""

    INIT = 0
    LEARNING = 1
    VALID = 2
    STALE = 3
    FAULT = 4

    @property
    def label(self) -> str:
        return self.name.lower()


#: the gates' reasons (ch. 2.1's simplifications, checked every sample)
GATE_REASONS: tuple[str, ...] = (
    "abs_active",
    "retarder_active",
    "exhaust_brake_active",
    "accelerator_pressed",
    "clutch_closed",
    "speed_out_of_range",
    "turning",
    "stale_inputs",
    "missing_inputs",
)

#: reasons an event can be rejected with (the report's ``rejected_events[].reason``)
REJECT_REASONS: tuple[str, ...] = (
    *GATE_REASONS,
    "short_pre_braking",
    "no_deviation",
    "implausible_observation",
    "outlier",
    # the event fit (onset.method = "fit") could not place the onset:
    "fit_no_brake_response",
    "fit_onset_at_search_limit",
    "fit_too_little_above_onset",
    "fit_flat_profile",
    "fit_short_window",
    "fit_window_lost",
    "fit_no_fit",  # no fit for the wheel: no pressure above the threshold, or a crawl
    # the fit raised: the estimator dropped the event (EventResult.detail says why)
    "fit_error",
)


@dataclass(frozen=True, slots=True)
class EventResult:
    """One finished braking event of one wheel.

    ``accepted`` events carry the observation (``pressure_bar`` at ``t``, the
    point of deviation) and the estimate after it; rejected ones a ``reason``.
    ``detail`` is the exception and its traceback, as text, of an event whose fit
    raised (reason ``fit_error``), for the shell to log.
    """

    wheel: str
    t: float
    t_start: float
    t_end: float
    accepted: bool
    reason: str | None = None
    pressure_bar: float | None = None
    estimate_bar: float | None = None
    rule: int | None = None
    detail: str | None = None
