"""A fault in one event's fit drops that event as ``fit_error``; everything goes on.

Defence in depth: the event fit is meant never to raise (the
property tests of test_never_crash.py), but if it does, the estimator drops that
event, with the exception and its traceback as data, and fits the next ones. The
replay reports it as a rejected event with reason ``fit_error`` (and the
exception), APEST_Status counts it (``FitErrors``), and the daemon logs it. A fault
is injected by replacing the fit with one that raises on its second call, in the
middle of the fit's steps or when it is started.
"""

from __future__ import annotations

import json
from collections.abc import Generator
from pathlib import Path
from typing import Any

import cantools
import pytest
import synthlog
from test_daemon_support import play, running_daemon, wait_for

import apest.core.estimator as estimator_module
from apest.config import load_config, parse_config
from apest.core.event import EventResult
from apest.replay.bulk import fast_replay_log
from apest.replay.streaming import replay_log

STATUS_ID = 0x18FF2F80


class Faulty:
    """The fit, but its ``n``-th call raises: after its first step (``mid_fit``, where a
    bug in the fit's arithmetic raises) or at once (``at_call``)."""

    def __init__(self, n: int, where: str) -> None:
        self.n, self.where, self.calls = n, where, 0
        self.real = estimator_module.fit_steps  # type: ignore[attr-defined]

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        if self.calls != self.n:
            return self.real(*args, **kwargs)
        if self.where == "at_call":
            raise RuntimeError("injected fault at the fit's start")
        return self._broken()

    @staticmethod
    def _broken() -> Generator[None, None, Any]:
        yield
        raise ValueError("operands could not be broadcast together (injected fault)")


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("fit_error") / "drive.log"
    synthlog.write(path, synthlog.Drive(events=4, noise_kmh=0.02))
    return path


def _status_counts(frames: Path) -> list[int]:
    """APEST_Status.FitErrors of every status frame of a replay's --out-log, in order."""
    db: Any = cantools.database.load_file(str(synthlog.DBC))
    status = db.get_message_by_frame_id(STATUS_ID)
    counts = []
    for line in frames.read_text().splitlines():
        ident, _, data = line.split()[2].partition("#")
        if int(ident, 16) == STATUS_ID:
            counts.append(int(status.decode(bytes.fromhex(data))["FitErrors"]))
    return counts


@pytest.mark.parametrize("where", ["mid_fit", "at_call"])
def test_the_event_is_dropped_counted_and_the_replay_goes_on(
    drive: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    # synthlog's slip is km/h per bar whatever the speed (the fit's is a share of it):
    # the fit stops below its 1.2 bar peak, before the release, where that shows
    cfg = parse_config("[estimator.onset]\np_hi_bar = 1.0\n")
    clean = replay_log(drive, cfg).report  # the drive without the fault
    reports, frames = [], []
    for name, replay in (("streaming", replay_log), ("fast", fast_replay_log)):
        monkeypatch.setattr(estimator_module, "fit_steps", Faulty(2, where))
        out = tmp_path / f"{name}.frames"
        reports.append(replay(drive, cfg, out_log=out).report)
        frames.append(out)
    # the fast replay and the streaming one still agree, report and frames
    assert json.dumps(reports[0]) == json.dumps(reports[1])
    assert frames[0].read_bytes() == frames[1].read_bytes()
    report = reports[0]
    for name, wheel in report["wheels"].items():
        before = clean["wheels"][name]["observations"]
        assert len(before) == 4  # every event of the clean drive is an observation
        errors = [e for e in wheel["rejected_events"] if e["reason"] == "fit_error"]
        assert len(errors) == 1, name
        assert "injected fault" in errors[0]["error"]
        assert 'File "' in errors[0]["error"]  # with its traceback
        obs = wheel["observations"]
        assert len(obs) == 3  # the second event is the one lost
        assert obs[0] == before[0]  # before the fault, nothing changed
        assert [o["t"] > errors[0]["t_end"] for o in obs] == [False, True, True]
    # APEST_Status counts the four dropped wheel events from the fault on, and only them
    counts = _status_counts(frames[0])
    assert counts[0] == 0 and counts[-1] == 4
    assert counts == sorted(counts) and set(counts) == {0, 4}


def test_the_estimator_keeps_the_traceback_as_data(
    drive: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The core does no I/O: the traceback names file, line and function, no source."""
    monkeypatch.setattr(estimator_module, "fit_steps", Faulty(1, "mid_fit"))
    events = _events(drive)
    failed = [e for e in events if e.reason == "fit_error"]
    assert {e.wheel for e in failed} == {"FL", "FR", "RL", "RR"}
    detail = failed[0].detail
    assert detail is not None
    head, *frames = detail.splitlines()
    assert head == "ValueError: operands could not be broadcast together (injected fault)"
    assert frames and all(f.startswith('  File "') and ", line " in f for f in frames)
    assert frames[-1].endswith("in _broken")
    assert all(e.detail is None for e in events if e.reason != "fit_error")


def _events(log: Path) -> list[EventResult]:
    """The estimator's events over a log, through the streaming replay's engine."""
    return replay_log(log, load_config()).events


def test_the_daemon_logs_the_fault_with_the_event_and_traceback(
    drive: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(estimator_module, "fit_steps", Faulty(1, "mid_fit"))
    failed = [e for e in _events(drive) if e.reason == "fit_error"]
    assert failed
    with running_daemon(tmp_path) as run:
        engine = run.daemon.engine
        real_tick = engine.tick
        pending = list(failed)

        def tick(t: float) -> tuple[list[EventResult], list[tuple[int, bytes]]]:
            events, frames = real_tick(t)
            if pending:  # the next tick settles the faulty fit's events
                events = [*events, *pending]
                pending.clear()
            return events, frames

        engine.tick = tick  # type: ignore[method-assign]
        speeds = bytes.fromhex("0050005000500050")  # wheel-speed frames: the core ticks
        play(run.channel, [(0.01 * k, 0x18FF100B, speeds) for k in range(5)])
        wait_for(lambda: len(run.log.events("fit_error")) == len(failed), what="fit_error")
    logged = run.log.events("fit_error")
    assert [(e["wheel"], e["t"]) for e in logged] == [(e.wheel, round(e.t, 3)) for e in failed]
    assert all("injected fault" in e["traceback"] for e in logged)
    assert all("t_start" in e and "t_end" in e for e in logged)
    assert [r[0] for r in run.log.records if r[1] == "fit_error"] == ["error"] * len(failed)
    # the shell's usual line for a rejected event is there too
    assert {e["reason"] for e in run.log.events("event_rejected")} >= {"fit_error"}
