"""Scoring a replay report against a simulator truth (used by bench/accuracy.py and the demo).

Each accepted observation of a wheel is classified by where it falls in the truth:

- ``good``: inside a brake event that braked this wheel past its application
  pressure and that need not be rejected;
- ``in_reject``: inside an event that must be rejected (retarder, ABS, turning);
- ``unbraked``: inside an event that did not brake this wheel (or not past ``p_a``);
- ``false``: outside every event window.

The delay of a good observation is its ``t`` (the point of deviation) minus the true
onset, when the chamber pressure crossed the application pressure.

A drifting brake's truth is a function of time (:func:`truth_at`, from the truth's
``application_pressure_track``). :func:`in_force_error` compares the estimate *in
force* (each observation's ``estimate_bar`` holds until the next observation) with
the truth at that time, on a 1 s grid over a window; :func:`score_run` does so over
the last third of the run (``WheelScore.late_error``).

Each good observation's error against the truth at its time is kept with its
event's application rate (``WheelScore.obs_errors``: the driver's ``ramp_bar_per_s``),
so that the mean observation error can be set beside the final estimate's and split
by rate. For a drifting wheel, :func:`drift_lag_events` says how many events the
estimate in force follows the moving truth behind.

>>> truth = {"wheels": {"FL": {"application_pressure_bar": 0.4}},
...          "events": [{"t_start": 10.0, "t_end": 14.0, "wheels": ["FL"],
...                      "must_reject": False, "onset_t": {"FL": 10.5}}]}
>>> rep = {"estimate_bar": 0.42, "observations": [
...        {"t": 10.7, "pressure_bar": 0.45, "estimate_bar": 0.42}]}
>>> s = score_wheel(truth, "FL", rep)
>>> s.good, round(s.delays[0], 3), s.events_to_tolerance, round(s.abs_error or 0, 3)
(1, 0.2, 1, 0.02)
"""

from __future__ import annotations

import bisect
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

TOLERANCE_BAR = 0.05
#: the tighter tolerance of ``WheelScore.events_to_fine``
FINE_TOLERANCE_BAR = 0.02
#: an observation this close after an event's end still belongs to it (s)
EVENT_SLACK_S = 0.5
#: the grid on which the estimate in force is compared with the truth (s)
IN_FORCE_STEP_S = 1.0
#: the simulator's logs start here (apest.sim.loop.T0), unless the truth's ``start_t`` says
LOG_START = 1_700_000_000.0


@dataclass
class WheelScore:
    """One wheel of one run."""

    truth_bar: float
    estimate_bar: float | None
    observations: int = 0
    good: int = 0
    false: int = 0
    in_reject: int = 0
    unbraked: int = 0
    delays: list[float] = field(default_factory=list)
    #: accepted observations after which the estimate got and stayed within tolerance
    events_to_tolerance: int | None = None
    #: mean abs error of the estimate in force over the run's last third (None: none
    #: in force), and the fraction of that third with an estimate in force
    late_error: float | None = None
    late_coverage: float = 0.0
    #: (the event's application rate bar/s, observation - truth at its time bar) per good
    #: observation
    obs_errors: list[tuple[float, float]] = field(default_factory=list)
    #: accepted observations after which the estimate got and stayed within
    #: FINE_TOLERANCE_BAR of the truth at each one's time (None: it never did)
    events_to_fine: int | None = None
    #: a drifting wheel's estimate in force over the last third, behind its truth, in
    #: events (None: the wheel does not drift)
    drift_lag_events: float | None = None

    @property
    def obs_mean_error(self) -> float | None:
        """Mean observation error (bar, signed) of the good observations, None if none."""
        if not self.obs_errors:
            return None
        return math.fsum(e for _, e in self.obs_errors) / len(self.obs_errors)

    @property
    def abs_error(self) -> float | None:
        if self.estimate_bar is None:
            return None
        return abs(self.estimate_bar - self.truth_bar)


@dataclass
class RunScore:
    """One replay of one simulated run."""

    wheels: dict[str, WheelScore]
    rejected: Counter[str]
    must_reject: Counter[str]
    events: int


def classify(truth: dict[str, Any], wheel: str, t: float) -> str:
    """Where an observation at ``t`` for ``wheel`` falls in the truth (see module doc)."""
    for e in truth["events"]:
        if e["t_start"] <= t <= e["t_end"] + EVENT_SLACK_S:
            if e["must_reject"]:
                return "in_reject"
            return "good" if wheel in e["onset_t"] else "unbraked"
    return "false"


def _event(truth: dict[str, Any], t: float) -> dict[str, Any] | None:
    for e in truth["events"]:
        if e["t_start"] <= t <= e["t_end"] + EVENT_SLACK_S:
            return e  # type: ignore[no-any-return]
    return None


def _onset(truth: dict[str, Any], wheel: str, t: float) -> float | None:
    e = _event(truth, t)
    if e is None:
        return None
    onset = e["onset_t"].get(wheel)
    return float(onset) if onset is not None else None


def truth_at(truth: dict[str, Any], wheel: str, t: float) -> float:
    """The wheel's true application pressure at log time ``t`` (a drift track, or a constant).

    >>> tr = {"wheels": {"RL": {"application_pressure_bar": 0.5,
    ...                         "application_pressure_track": [[0.0, 0.4], [3600.0, 0.5]]}}}
    >>> truth_at(tr, "RL", 1800.0), truth_at(tr, "RL", -5.0), truth_at(tr, "RL", 4000.0)
    (0.45, 0.4, 0.5)
    """
    w = truth["wheels"][wheel]
    track = w.get("application_pressure_track")
    if not track:
        return float(w["application_pressure_bar"])
    times = [float(x[0]) for x in track]
    i = bisect.bisect_right(times, t)
    if i == 0:
        return float(track[0][1])
    if i == len(track):
        return float(track[-1][1])
    (t0, v0), (t1, v1) = track[i - 1], track[i]
    return float(v0) + (float(v1) - float(v0)) * (t - float(t0)) / (float(t1) - float(t0))


def in_force_error(
    truth: dict[str, Any],
    wheel: str,
    report_wheel: dict[str, Any],
    t_from: float,
    t_to: float,
    step_s: float = IN_FORCE_STEP_S,
) -> tuple[float | None, float]:
    """Mean abs error of the estimate in force against the truth then, over a window.

    Returns the mean over the grid points of ``[t_from, t_to]`` that have an estimate
    in force (None if none has), and the fraction of the grid points that have one.
    """
    obs = [
        (float(o["t"]), float(o["estimate_bar"]))
        for o in report_wheel.get("observations", [])
        if o.get("estimate_bar") is not None
    ]
    obs.sort()
    times = [t for t, _ in obs]
    n = max(1, math.floor((t_to - t_from) / step_s) + 1)
    errors = []
    for k in range(n):
        t = t_from + k * step_s
        i = bisect.bisect_right(times, t)
        if i:
            errors.append(abs(obs[i - 1][1] - truth_at(truth, wheel, t)))
    if not errors:
        return None, 0.0
    return math.fsum(errors) / len(errors), len(errors) / n


def events_to_tolerance(
    estimates: list[float], truth_bar: float | list[float], tol: float
) -> int | None:
    """Smallest n such that the estimate after observation n and all later ones is in tol
    (of one truth, or of each estimate's own)."""
    truths = truth_bar if isinstance(truth_bar, list) else [truth_bar] * len(estimates)
    n: int | None = None
    for k, (est, tr) in enumerate(zip(estimates, truths, strict=True), start=1):
        if abs(est - tr) <= tol + 1e-12:
            if n is None:
                n = k
        else:
            n = None
    return n


def drift_lag_events(
    truth: dict[str, Any],
    wheel: str,
    report_wheel: dict[str, Any],
    t_from: float,
    t_to: float,
    step_s: float = IN_FORCE_STEP_S,
) -> float | None:
    """How far a drifting wheel's estimate in force follows its truth behind, in events.

    On the grid of :func:`in_force_error`: (truth - estimate) over the truth's slope is
    the time the estimate is behind (negative: ahead), and the run's events per second
    turn it into events; the mean over the grid points with an estimate in force. None
    for a wheel without a drift track, or a track that does not move.

    >>> tr = {"duration_s": 3600.0, "events": [{}] * 100, "wheels": {"RL": {
    ...     "application_pressure_bar": 0.5,
    ...     "application_pressure_track": [[LOG_START, 0.4], [LOG_START + 3600.0, 0.5]]}}}
    >>> rep = {"observations": [{"t": LOG_START + 2000.0, "estimate_bar": 0.45}]}
    >>> round(drift_lag_events(tr, "RL", rep, LOG_START + 2000.0, LOG_START + 2000.0), 3)
    5.556
    """
    track = truth["wheels"][wheel].get("application_pressure_track")
    duration = truth.get("duration_s")
    if not track or not duration:
        return None
    (t0, v0), (t1, v1) = track[0], track[-1]
    slope = (float(v1) - float(v0)) / (float(t1) - float(t0)) if t1 != t0 else 0.0
    if slope == 0.0:
        return None
    rate = len(truth["events"]) / float(duration)  # events per second
    obs = sorted(
        (float(o["t"]), float(o["estimate_bar"]))
        for o in report_wheel.get("observations", [])
        if o.get("estimate_bar") is not None
    )
    times = [t for t, _ in obs]
    lags = []
    n = max(1, math.floor((t_to - t_from) / step_s) + 1)
    for k in range(n):
        t = t_from + k * step_s
        i = bisect.bisect_right(times, t)
        if i:
            lags.append((truth_at(truth, wheel, t) - obs[i - 1][1]) / slope * rate)
    return math.fsum(lags) / len(lags) if lags else None


def score_wheel(
    truth: dict[str, Any], wheel: str, report_wheel: dict[str, Any], tol: float = TOLERANCE_BAR
) -> WheelScore:
    """Score one wheel of a replay report (docs/interface.md) against the truth."""
    truth_bar = float(truth["wheels"][wheel]["application_pressure_bar"])
    est = report_wheel.get("estimate_bar")
    score = WheelScore(truth_bar, None if est is None else float(est))
    obs = report_wheel.get("observations", [])
    score.observations = len(obs)
    for o in obs:
        t = float(o["t"])
        kind = classify(truth, wheel, t)
        setattr(score, kind, getattr(score, kind) + 1)
        if kind == "good":
            onset = _onset(truth, wheel, t)
            if onset is not None:
                score.delays.append(t - onset)
            event = _event(truth, t) or {}
            error = float(o["pressure_bar"]) - truth_at(truth, wheel, t)
            score.obs_errors.append((float(event.get("ramp_bar_per_s", math.nan)), error))
    placed = [o for o in obs if o.get("estimate_bar") is not None]
    after = [float(o["estimate_bar"]) for o in placed]
    score.events_to_tolerance = events_to_tolerance(after, truth_bar, tol)
    at = [truth_at(truth, wheel, float(o["t"])) for o in placed]
    score.events_to_fine = events_to_tolerance(after, at, FINE_TOLERANCE_BAR)
    duration = truth.get("duration_s")
    if duration is not None:
        end = float(truth.get("start_t", LOG_START)) + float(duration)
        window = (end - float(duration) / 3.0, end)
        score.late_error, score.late_coverage = in_force_error(truth, wheel, report_wheel, *window)
        score.drift_lag_events = drift_lag_events(truth, wheel, report_wheel, *window)
    return score


def score_run(truth: dict[str, Any], report: dict[str, Any]) -> RunScore:
    """Score a whole report: every wheel, and the rejected events by reason."""
    wheels = {w: score_wheel(truth, w, report["wheels"][w]) for w in truth["wheels"]}
    rejected: Counter[str] = Counter()
    for w in report["wheels"].values():
        for r in w.get("rejected_events", []):
            rejected[str(r.get("reason"))] += 1
    must: Counter[str] = Counter()
    for e in truth["events"]:
        if e["must_reject"]:
            must[str(e["reject_reason"])] += len(e["wheels"])
    return RunScore(wheels, rejected, must, len(truth["events"]))
