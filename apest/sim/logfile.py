"""A run's frames as candump ``-l`` lines, in time order (one 10 ms period at a time).

With a bus model (:mod:`apest.sim.bus`) the lines are those of its schedule: in the
order of their stamps, lost frames left out, copies logged twice.

>>> from apest.sim.scenarios import load_scenario
>>> from apest.sim.loop import simulate
>>> lines = list(log_lines(simulate(load_scenario("single_wheel"), 1, duration_s=0.02)))
>>> len(lines), lines[0][:14], lines[0][20:33]
(8, '(1700000000.00', 'can0 18FF100B')
"""

from __future__ import annotations

from collections.abc import Iterator

from apest.io.frames import format_line
from apest.sim.frames import INPUT_MESSAGES, packer
from apest.sim.loop import Run

CHANNEL = "can0"


def log_lines(run: Run) -> Iterator[str]:
    """Every frame of the run as a log line (without newline)."""
    packers = [packer(name) for name in INPUT_MESSAGES]
    payloads = [p.pack(run.raw[p.name]) for p in packers]
    ids = [p.frame_id for p in packers]
    if run.schedule is not None:
        sch = run.schedule
        for j, k, t in zip(
            sch.message.tolist(), sch.tick.tolist(), sch.stamp.tolist(), strict=True
        ):
            yield format_line(t, CHANNEL, ids[j], payloads[j][k], extended=True)
        return
    stamps = run.stamps.tolist()
    for k in range(run.n_ticks):
        for j in range(len(packers)):
            yield format_line(stamps[j][k], CHANNEL, ids[j], payloads[j][k], extended=True)
