"""Replaying a recorded log through the engine the live daemon runs.

One engine (:class:`apest.engine.Engine`), one tick schedule
(:mod:`apest.replay.ticks`), one report (:mod:`apest.replay.report`), and two
ways to feed them:

- :mod:`apest.replay.bulk` (``fast_replay_log``, what ``apest replay`` uses):
  chunks of the file parsed, decoded and forward-filled as arrays, the core run
  a block of ticks at a time;
- :mod:`apest.replay.streaming` (``replay_log``, ``apest replay --no-fast``):
  one frame at a time through the readers of :mod:`apest.io.logformats`; the
  reference the bulk path is tested against, and the path of ``--strict``.

Both give the same report and the same published frames.
"""

from __future__ import annotations

from apest.replay.bulk import fast_replay_log
from apest.replay.report import ReplayResult
from apest.replay.streaming import replay_log

__all__ = ["ReplayResult", "fast_replay_log", "replay_log"]
