"""``apest replay LOG --verify``: the estimate frames the daemon sent, against the replay's.

A candump of the live bus holds the daemon's inputs with the receive stamps it
ran on, and the estimate frames it sent. Replayed, the same frames in with the
same stamps run the same core ticks (apest.tickrule), so every estimate frame the
daemon sent must be a frame the replay published for that wheel. This is the
check for drives recorded on vehicles and replayed in CI with a new apest
version (openpilot's process replay does the same for its daemons).

The bus carries no tick number, so each frame the daemon sent is matched, in
order, to the earliest frame of the replay for the same wheel that is identical
to it, published no later than the daemon sent it and no earlier than the one
matched before (``lag_s`` can bound how long before). A daemon that fell behind
sends its frames late, by as much as its socket held (in the emulated guest on a
loaded host: 100 s); it sends only its newest frames, so it may skip some. How
far behind it ran is reported per wheel (``behind_s``: at least; the most, over
its frames, of how long before the daemon sent a frame the replay had already
published a different one after the frame it matches). While the
core idles (no wheel-speed frames) the daemon repeats its last frames; those are
matched to the replay's last, and those before the first tick to what the engine
held at the start. A frame that matches nothing is a difference: its
time, its wheel, and what the daemon and the replay published then. The status
frame is not compared: its tick overruns and bus errors are the live daemon's.

>>> m = Matcher([(-math.inf, b"0"), (1.0, b"a"), (2.0, b"b"), (3.0, b"b")], lag_s=2.0)
>>> m.match(0.5, b"0"), m.match(2.5, b"a"), m.match(3.1, b"b"), m.match(3.2, b"c")
(-inf, 1.0, 2.0, None)
>>> m.matched, m.differing, m.behind_s  # it sent "a" at 2.5, the replay had "b" from 2.0
(3, 1, 0.5)
"""

from __future__ import annotations

import bisect
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from apest.config import BUILTIN_DBC, Config
from apest.engine import Engine
from apest.io.bulkcandump import iter_chunks
from apest.io.codec import load_dbc
from apest.replay.bulk import chunks_of, replay_with
from apest.text import table

#: how far (s) a frame the daemon sent may come after the replay's frame it matches: no
#: bound by default. Order and identity are the check; a daemon that lost frames
#: (counted: kernel_dropped) computes other frames, however far behind it is
LAG_S = math.inf


@dataclass
class Difference:
    """One frame the daemon sent that the replay did not publish."""

    t: float
    wheel: str
    daemon: dict[str, float]
    replay: dict[str, float] | None
    replay_t: float | None


class Matcher:
    """One wheel's estimate frames of the replay, matched against the daemon's in order."""

    def __init__(self, published: list[tuple[float, bytes]], lag_s: float = LAG_S) -> None:
        self.times = [t for t, _ in published]
        self.data = [d for _, d in published]
        self.lag_s = lag_s
        self.next = 0  # the earliest replay frame the next match may take
        self.matched = 0
        self.differing = 0
        self.behind_s = 0.0  # how far behind the daemon ran, at least (module doc)
        # per frame's bytes, where the replay published it (ascending): a match is a
        # bisection, so a recording that differs everywhere is checked in n log n
        self.where: dict[bytes, list[int]] = {}
        for j, d in enumerate(self.data):
            self.where.setdefault(d, []).append(j)
        # per replay frame, the next one that differs from it (len: none)
        self.change = [len(self.data)] * len(self.data)
        for j in range(len(self.data) - 2, -1, -1):
            differs = self.data[j + 1] != self.data[j]
            self.change[j] = j + 1 if differs else self.change[j + 1]

    def expected(self, t: float) -> int | None:
        """The replay's latest frame at or before ``t``."""
        i = bisect.bisect_right(self.times, t) - 1
        return i if i >= 0 else None

    def match(self, t: float, data: bytes) -> float | None:
        """The time of the replay frame a frame the daemon sent at ``t`` matches, or None."""
        hi = bisect.bisect_right(self.times, t)  # frames published by then
        lo = max(self.next, bisect.bisect_left(self.times, t - self.lag_s))
        if lo >= hi and hi > self.next:
            lo = hi - 1  # none in the window: the core idles, the daemon repeats its last
        at = self.where.get(data, [])
        i = bisect.bisect_left(at, lo)
        if i == len(at) or at[i] >= hi:
            self.differing += 1
            return None
        j = at[i]
        self.next = j
        self.matched += 1
        k = self.change[j]
        if k < len(self.times) and self.times[k] < t:  # the replay had moved on
            self.behind_s = max(self.behind_s, t - self.times[k])
        return self.times[j]


@dataclass
class VerifyResult:
    """Per wheel: frames the daemon sent, matched and differing; the differences."""

    wheels: dict[str, dict[str, Any]] = field(default_factory=dict)
    differences: list[Difference] = field(default_factory=list)
    status_frames: int = 0
    replay_frames: int = 0

    @property
    def ok(self) -> bool:
        return not self.differences and any(w["sent"] for w in self.wheels.values())


def _frames_of(
    path: Path, ids: set[int], fmt: str
) -> tuple[dict[int, list[tuple[float, bytes]]], float | None]:
    """Every frame of ``ids`` (29-bit) in the log, in log order; the log's last stamp."""
    out: dict[int, list[tuple[float, bytes]]] = {i: [] for i in ids}
    last: float | None = None
    source, _size = chunks_of(path, fmt)
    for chunk in source:
        if len(chunk):
            last = float(chunk.t[-1])
        keep = [i for i, (c, e) in enumerate(zip(chunk.can_id, chunk.extended, strict=True))
                if e and int(c) in ids]  # fmt: skip
        for i in keep:
            n = int(chunk.dlen[i])
            data = int(chunk.payload[i]).to_bytes(8, "little")[:n]
            out[int(chunk.can_id[i])].append((float(chunk.t[i]), data))
    return out, last


def verify_log(
    path: str | Path,
    config: Config,
    *,
    state: dict[str, dict[str, float]] | None = None,
    fmt: str = "auto",
    lag_s: float = LAG_S,
    progress: bool = False,
) -> VerifyResult:
    """Replay ``path`` (from the learned ``state`` the daemon started with, if any) and
    match the estimate frames it holds against the replay's (see the module doc)."""
    path = Path(path)
    engine = Engine(config)
    if state is not None:
        engine.restore(state)
    wheels = [w.name for w in engine.wheels]
    ids = dict(zip(engine.encoder.output_ids, [*wheels, "status"], strict=True))
    # before its first tick the daemon already publishes (idle): what the engine holds
    initial = dict(engine.estimate_frames())
    sent, last = _frames_of(path, set(ids), fmt)
    with tempfile.TemporaryDirectory(prefix="apest-verify-") as tmp:
        out = Path(tmp) / "replay.log"
        # the ticks the daemon ran on its clock once the inputs stopped, up to the end
        # of the recording, run too
        run = replay_with(engine, path, out_log=out, progress=progress, fmt=fmt, until=last)
        ours = {i: [(-math.inf, initial[i])] if i in initial else [] for i in ids}
        for chunk in iter_chunks(out):
            for t, c, p in zip(chunk.t.tolist(), chunk.can_id.tolist(), chunk.payload.tolist(),
                               strict=True):  # fmt: skip
                ours[c].append((t, int(p).to_bytes(8, "little")))
    db = load_dbc(BUILTIN_DBC)
    result = VerifyResult(replay_frames=run.result.published)
    for can_id, name in ids.items():
        if name == "status":
            result.status_frames = len(sent[can_id])
            continue
        msg = db.get_message_by_name(f"APEST_Estimate{name}")

        def decode(data: bytes, msg: Any = msg) -> dict[str, float]:
            return dict(msg.decode(data, decode_choices=False, scaling=True))

        m = Matcher(ours[can_id], lag_s)
        for t, data in sent[can_id]:
            if m.match(t, data) is None and len(result.differences) < 1000:
                j = m.expected(t)
                result.differences.append(
                    Difference(
                        t,
                        name,
                        decode(data),
                        None if j is None else decode(m.data[j]),
                        None if j is None else m.times[j],
                    )
                )
        result.wheels[name] = {
            "sent": len(sent[can_id]),
            "matched": m.matched,
            "differing": m.differing,
            "behind_s": round(m.behind_s, 3),
        }
    return result


def verify_table(result: VerifyResult) -> str:
    """The per-wheel counts as a text table."""
    head = ("wheel", "sent", "matched", "differing", "behind_s")
    keys = ("sent", "matched", "differing")
    rows = [
        (w, *(str(r[k]) for k in keys), f"{r['behind_s']:.3f}") for w, r in result.wheels.items()
    ]
    return table([head, *rows], right={1, 2, 3, 4})
