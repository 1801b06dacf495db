"""When each frame is on the bus and in the log: cycle timing, jitter, order, loss, copies.

The ECU sends its four input messages once per 10 ms cycle. On a real bus:

* the ECU's **clock** runs ``drift_ppm`` parts per million off the logger's, so its
  cycles walk against the logger's time (and the replay's 10 ms ticks, which the
  log's first frame sets) by ``drift_ppm`` x 10 ms per cycle;
* the cycle's frames go out one after another, ``frame_spacing_s`` apart (a 29-bit
  frame of 8 bytes takes about 0.54 ms at 250 kbit/s) from ``first_offset_s`` into
  the cycle, in a fixed order or, with ``shuffle``, in **a random order** each cycle
  (the ECU's transmit queue);
* each frame's time has a uniform **jitter** of ``+-jitter_s`` (task scheduling,
  arbitration against other traffic);
* a fraction ``loss_fraction`` of the frames never reaches the logger (error frames,
  overruns), and a fraction ``duplicate_fraction`` is **logged twice**, the copy up
  to ``duplicate_delay_s`` later (a retransmission, or a logger that reads one frame
  from two handles).

:func:`schedule` gives every frame's stamp (lost ones too: the truth refers to them)
and the log's lines in time order. With the defaults (no drift, fixed order, no
loss, no copies) it is what ``apest simulate`` has always done, but drawn from the
bus's own random stream.

>>> import numpy as np
>>> s = schedule(BusTiming(jitter_s=0.0), 3, 4, 100.0, 0.01, np.random.default_rng(1))
>>> [round(float(x), 4) for x in s.stamps[:, 0]]
[100.0002, 100.0004, 100.0006, 100.0008]
>>> s.message.tolist()[:5], s.tick.tolist()[:5]
([0, 1, 2, 3, 0], [0, 0, 0, 0, 1])
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class BusTiming:
    """One truck's bus, drawn from a scenario's ``[bus]`` table."""

    jitter_s: float = 0.00008
    first_offset_s: float = 0.0002
    frame_spacing_s: float = 0.0002
    shuffle: bool = False
    loss_fraction: float = 0.0
    duplicate_fraction: float = 0.0
    duplicate_delay_s: float = 0.0001
    drift_ppm: float = 0.0


@dataclass(frozen=True)
class Schedule:
    """Every frame's stamp, and the logged lines (message, tick, stamp) in log order."""

    #: shape (messages, ticks): when each frame was sent, logged or not
    stamps: FloatArray
    message: IntArray
    tick: IntArray
    stamp: FloatArray
    lost: int
    duplicated: int


def schedule(
    bus: BusTiming, n_ticks: int, n_messages: int, t0: float, dt: float, rng: np.random.Generator
) -> Schedule:
    """The frames of ``n_ticks`` cycles of ``n_messages`` messages, the first cycle at ``t0``."""
    m, n = n_messages, n_ticks
    cycle = t0 + np.arange(n) * (dt * (1.0 + bus.drift_ppm * 1e-6))
    if bus.shuffle:
        order = rng.permuted(np.tile(np.arange(m), (n, 1)), axis=1)  # slot -> message
        slot = np.argsort(order, axis=1).T  # (message, tick) -> slot
    else:
        slot = np.broadcast_to(np.arange(m)[:, None], (m, n))
    jitter = rng.uniform(-bus.jitter_s, bus.jitter_s, size=(m, n))
    stamps = cycle[None, :] + bus.first_offset_s + slot * bus.frame_spacing_s + jitter
    lost = rng.random((m, n)) < bus.loss_fraction
    copied = (rng.random((m, n)) < bus.duplicate_fraction) & ~lost
    delay = rng.uniform(0.0, bus.duplicate_delay_s, size=(m, n))
    msg_grid = np.broadcast_to(np.arange(m)[:, None], (m, n))
    tick_grid = np.broadcast_to(np.arange(n)[None, :], (m, n))
    kept = ~lost
    # column-major (tick, then message) so that equal stamps keep the cycle's own order
    kept_t, copied_t = kept.T, copied.T
    message = np.concatenate([msg_grid.T[kept_t], msg_grid.T[copied_t]])
    tick = np.concatenate([tick_grid.T[kept_t], tick_grid.T[copied_t]])
    stamp = np.concatenate([stamps.T[kept_t], (stamps + delay).T[copied_t]])
    idx = np.argsort(stamp, kind="stable")
    return Schedule(
        stamps=stamps,
        message=message[idx].astype(np.int64),
        tick=tick[idx].astype(np.int64),
        stamp=stamp[idx],
        lost=int(lost.sum()),
        duplicated=int(copied.sum()),
    )
