"""The benchmark's scoring of a report against the simulator truth."""

from __future__ import annotations

from typing import Any

from apest.sim.score import (
    classify,
    events_to_tolerance,
    in_force_error,
    score_run,
    score_wheel,
    truth_at,
)

TRUTH: dict[str, Any] = {
    "wheels": {w: {"application_pressure_bar": 0.40} for w in ("FL", "FR", "RL", "RR")},
    "events": [
        {"t_start": 10.0, "t_end": 14.0, "wheels": ["FL"], "must_reject": False,
         "reject_reason": None, "onset_t": {"FL": 10.5}},
        {"t_start": 20.0, "t_end": 24.0, "wheels": ["FL", "FR"], "must_reject": True,
         "reject_reason": "abs", "onset_t": {"FL": 20.2, "FR": 20.3}},
    ],
}  # fmt: skip


def test_classify_each_kind() -> None:
    assert classify(TRUTH, "FL", 10.6) == "good"
    assert classify(TRUTH, "FL", 14.3) == "good"  # just after the end still counts
    assert classify(TRUTH, "FR", 10.6) == "unbraked"
    assert classify(TRUTH, "FL", 21.0) == "in_reject"
    assert classify(TRUTH, "RR", 17.0) == "false"


def test_events_to_tolerance_needs_to_stay_inside() -> None:
    assert events_to_tolerance([0.1, 0.38, 0.2, 0.41, 0.42], 0.40, 0.05) == 4
    assert events_to_tolerance([0.39, 0.40], 0.40, 0.05) == 1
    assert events_to_tolerance([0.39, 0.2], 0.40, 0.05) is None
    assert events_to_tolerance([], 0.40, 0.05) is None


def test_score_run_counts_and_delays() -> None:
    def wheel(obs: list[tuple[float, float, float]], rejected: list[str]) -> dict[str, Any]:
        return {
            "estimate_bar": obs[-1][2] if obs else None,
            "observations": [{"t": t, "pressure_bar": p, "estimate_bar": e} for t, p, e in obs],
            "rejected_events": [{"t": 21.0, "reason": r} for r in rejected],
        }

    report = {
        "wheels": {
            "FL": wheel([(10.4, 0.35, 0.37), (21.0, 0.5, 0.45), (30.0, 0.1, 0.3)], []),
            "FR": wheel([], ["abs_active"]),
            "RL": wheel([], []),
            "RR": wheel([], []),
        }
    }
    s = score_run(TRUTH, report)
    fl = s.wheels["FL"]
    assert (fl.observations, fl.good, fl.in_reject, fl.false) == (3, 1, 1, 1)
    assert [round(d, 3) for d in fl.delays] == [-0.1]
    assert fl.abs_error is not None and abs(fl.abs_error - 0.1) < 1e-9
    assert fl.events_to_tolerance is None  # it left the band again
    assert s.wheels["RL"].abs_error is None
    assert s.rejected == {"abs_active": 1}
    assert s.must_reject == {"abs": 2}


DRIFT: dict[str, Any] = {
    "duration_s": 3600.0,
    "wheels": {
        "RL": {
            "application_pressure_bar": 0.5,
            "application_pressure_track": [[1_700_000_000.0, 0.4], [1_700_003_600.0, 0.5]],
        },
        "FL": {"application_pressure_bar": 0.4},
    },
    "events": [],
}


def test_truth_at_follows_the_track_and_is_constant_without_one() -> None:
    assert truth_at(DRIFT, "RL", 1_700_000_900.0) == 0.4 + 0.1 / 4
    assert truth_at(DRIFT, "RL", 1_699_999_000.0) == 0.4  # before the track: its start
    assert truth_at(DRIFT, "FL", 1_700_000_900.0) == 0.4


def test_in_force_error_holds_each_estimate_until_the_next() -> None:
    t0 = 1_700_000_000.0
    obs = [{"t": t0 + 100.0, "estimate_bar": 0.45}, {"t": t0 + 200.0, "estimate_bar": 0.40}]
    # FL's truth is 0.4: 0.05 off for [100, 200), exact from 200 on; nothing before 100
    err, cover = in_force_error(DRIFT, "FL", {"observations": obs}, t0 + 50.0, t0 + 249.0)
    assert cover == 150 / 200 and err is not None and abs(err - 100 * 0.05 / 150) < 1e-12
    assert in_force_error(DRIFT, "FL", {"observations": []}, t0, t0 + 10.0) == (None, 0.0)
    # a stale estimate of a drifting brake is off by the drift since it was taken
    late = [{"t": t0 + 2400.0, "estimate_bar": truth_at(DRIFT, "RL", t0 + 2400.0)}]
    s = score_wheel(DRIFT, "RL", {"estimate_bar": late[0]["estimate_bar"], "observations": late})
    assert s.late_coverage == 1.0 and s.late_error is not None
    assert abs(s.late_error - 0.1 * 600 / 3600) < 1e-3  # half of the third's 1/30 bar
