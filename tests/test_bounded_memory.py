"""Memory over a long drive: no buffer of the engine grows with the drive's length.

A short drive is fed again and again through one :class:`~apest.engine.Engine`, as the
daemon and the streaming replay feed it (frames in log order, the replay's 10 ms
ticks), with its timestamps shifted by its length each time, so the engine sees one
continuous drive. After ``N`` and again after ``3 N`` passes, a generic walker visits
the object graph of the engine (and of the daemon's pieces that run without a bus:
the :class:`~apest.daemon.inbox.Inbox`, the :class:`~apest.daemon.report.Reporter`,
the tick :class:`~apest.daemon.clock.Durations`) and collects the size of every list,
tuple, deque, dict, set, ``array.array`` and numpy array by its attribute path. Every
size after ``3 N`` passes must be at most its size after ``N`` passes, or within a
cap stated below. The walker needs no list of buffers: a new one is covered the day it
is added. RSS over a simulated 24 h is measured by ``bench/long_replay.py``.
"""

from __future__ import annotations

import array
import types
from collections import deque
from collections.abc import Generator, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import synthlog

from apest.config import load_config
from apest.daemon.clock import Clock, Durations
from apest.daemon.inbox import Inbox
from apest.daemon.report import Reporter
from apest.daemon.ticker import Ticker
from apest.engine import Engine
from apest.io.frames import Frame
from apest.io.logformats import iter_log
from apest.sim.output import write_outputs

#: sizes that may grow between N and 3 N passes, up to a stated cap (path -> cap)
CAPS: dict[str, int] = {
    # the encoded-frame cache: cleared when it passes 4096 entries (apest/engine.py)
    "engine._encoded": 4097,
    # the daemon's frame queue and its receive-error queue are deques with a maxlen
    "inbox._frames": 4096,
    "inbox._errors": 16,
}

#: objects the walker does not enter, by the module of their type: third-party objects
#: built once at start-up (cantools' messages and signals, from the DBC), python-can's
#: and structlog's own, random generators and locks; their containers do not change
#: as frames come in (the config, apest's own, is walked like everything else)
SKIP_MODULES = ("cantools", "can", "structlog", "numpy.random", "threading", "_thread")


def _skipped(obj: object) -> bool:
    mod = type(obj).__module__ or ""
    return any(mod == m or mod.startswith(m + ".") for m in SKIP_MODULES)


def container_sizes(roots: dict[str, object]) -> dict[str, int]:
    """Size of every container reachable from ``roots``, by attribute path.

    Breadth first, each object once (by id), so each is named by its shortest path.
    A list's, tuple's, deque's or set's elements share the path ``[*]``, a dict's
    values are ``[key]`` for str keys and ``[*]`` otherwise; a shared path keeps the
    largest size. Functions are entered through their closure cells (``path<name>``),
    bound methods through ``__self__``, generators through their frame's locals.

    >>> class A:
    ...     def __init__(self) -> None:
    ...         self.xs = [[1, 2], [3]]
    ...         self.d = {"k": (1, 2, 3)}
    >>> sorted(container_sizes({"a": A()}).items())
    [('a.d', 1), ('a.d[k]', 3), ('a.xs', 2), ('a.xs[*]', 2)]
    """
    sizes: dict[str, int] = {}
    seen: set[int] = set()
    todo: deque[tuple[str, object]] = deque(roots.items())

    def note(path: str, n: int) -> None:
        sizes[path] = max(n, sizes.get(path, 0))

    while todo:
        path, obj = todo.popleft()
        if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes, range)):
            continue
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if isinstance(obj, (types.ModuleType, type, types.BuiltinFunctionType)):
            continue
        if isinstance(obj, np.ndarray):
            note(path, obj.size)
            if obj.dtype == object:
                todo.extend((f"{path}[*]", x) for x in obj.ravel().tolist())
            continue
        if isinstance(obj, (bytearray, memoryview, array.array)):
            note(path, len(obj))
            continue
        if isinstance(obj, dict):
            note(path, len(obj))
            for k, v in list(obj.items()):
                todo.append((f"{path}[{k}]" if isinstance(k, str) else f"{path}[*]", v))
            continue
        if isinstance(obj, (list, tuple, deque, set, frozenset)):
            note(path, len(obj))
            todo.extend((f"{path}[*]", x) for x in list(obj))
            continue
        if isinstance(obj, types.FunctionType):
            cells = obj.__closure__ or ()
            names = obj.__code__.co_freevars
            todo.extend(
                (f"{path}<{n}>", c.cell_contents) for n, c in zip(names, cells, strict=True)
            )
            continue
        if isinstance(obj, types.MethodType):
            todo.append((path, obj.__self__))
            continue
        if isinstance(obj, types.GeneratorType):  # a fit in progress: its frame's locals
            frame = obj.gi_frame
            if frame is not None:
                todo.extend((f"{path}<{n}>", v) for n, v in frame.f_locals.items())
            continue
        if _skipped(obj):
            continue
        attrs: dict[str, object] = {}
        for klass in type(obj).__mro__:
            for slot in getattr(klass, "__slots__", ()):
                if slot not in ("__dict__", "__weakref__") and hasattr(obj, slot):
                    attrs[slot] = getattr(obj, slot)
        attrs.update(getattr(obj, "__dict__", {}))
        todo.extend((f"{path}.{a}", v) for a, v in attrs.items())
    return sizes


def grown(before: dict[str, int], after: dict[str, int]) -> dict[str, tuple[int, int]]:
    """Paths whose size after is larger than before (a new path counts from 0) and
    above its cap in :data:`CAPS`."""
    out: dict[str, tuple[int, int]] = {}
    for path, n in after.items():
        was = before.get(path, 0)
        if n > was and n > CAPS.get(path, -1):
            out[path] = (was, n)
    return out


def test_walker_sees_a_growing_buffer_behind_attributes_slots_and_closures() -> None:
    class Slotted:
        __slots__ = ("ring",)

        def __init__(self) -> None:
            self.ring: deque[int] = deque(maxlen=3)

    class Holder:
        def __init__(self) -> None:
            self.log: list[int] = []
            self.s = Slotted()
            self.arr = np.zeros(2)
            log = self.log

            def push(x: int) -> None:
                log.append(x)

            self.push = push
            self.job = self.collect()
            next(self.job)

        def collect(self) -> Generator[None, int, None]:
            got: list[int] = []
            while True:
                got.append((yield))

    h = Holder()
    before = container_sizes({"h": h})
    for k in range(10):
        h.push(k)
        h.s.ring.append(k)
        h.job.send(k)
    h.arr = np.zeros(5)
    g = grown(before, container_sizes({"h": h}))
    # push's cell is h.log, reached first as an attribute
    assert set(g) == {"h.log", "h.s.ring", "h.arr", "h.job<got>"}, g
    assert g["h.log"] == (0, 10) and g["h.s.ring"] == (0, 3) and g["h.arr"] == (2, 5)
    assert g["h.job<got>"] == (0, 10)


# -- the drive ----------------------------------------------------------------------------


@dataclass
class Drive:
    """One short drive's frames, replayed pass after pass, each ``park_s`` after the last
    (0: end to end; longer than a second: the inputs go stale, as when parked)."""

    frames: list[Frame]
    length_s: float
    park_s: float = 0.0

    def passes(self, first: int, count: int) -> Iterator[Frame]:
        t0 = self.frames[0].t
        for p in range(first, first + count):
            shift = p * (self.length_s + self.park_s)
            for f in self.frames:
                yield f._replace(t=f.t + shift - t0)


def _read(path: Path) -> Drive:
    frames = [f for f in iter_log(path) if isinstance(f, Frame)]
    assert frames, path
    # the next pass starts one frame period after this one's last frame
    return Drive(frames, frames[-1].t - frames[0].t + 0.01)


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory: pytest.TempPathFactory) -> Drive:
    """90 s of the realistic chain: bus jitter and losses, lags, coarse pressure."""
    d = tmp_path_factory.mktemp("sim")
    write_outputs("realistic_chain", 3, d / "drive.log", d / "truth.json", 90.0)
    return _read(d / "drive.log")


@pytest.fixture(scope="module")
def stress_drive(tmp_path_factory: pytest.TempPathFactory) -> Drive:
    """80 s of all-wheel braking every ~9 s (bench/_drive.py's stress drive), then
    parked for 20 minutes: six passes span two hours of the engine's clock."""
    d = synthlog.Drive(noise_kmh=0.02, pressure_step=0.05)
    d.events, d.v0_kmh, d.coast_decel, d.gain = 9, 90.0, 0.0, 0.05
    path = tmp_path_factory.mktemp("stress") / "drive.log"
    synthlog.write(path, d)
    return replace(_read(path), park_s=1200.0)


class _Quiet:
    """A logger that drops every event (the reporter's calls still run)."""

    def _drop(self, event: str, **kw: Any) -> None:
        pass

    info = warning = error = _drop


@dataclass
class Rig:
    """The engine fed as the daemon feeds it (its ticker, inbox and reporter), on a
    clock that follows the frames' stamps."""

    engine: Engine
    ticker: Ticker
    inbox: Inbox
    reporter: Reporter
    durations: Durations
    now: list[float]  # the clock: the frame being received
    events: int = 0

    def feed(self, frames: Iterator[Frame]) -> None:
        eng, inbox, ticker, now = self.engine, self.inbox, self.ticker, self.now
        cycles = 0
        for f in frames:
            if f.t - now[0] >= 0.005:  # the daemon's cycle runs a few times a bus cycle
                cycle = ticker.cycle()
                self.events += len(cycle.events)
                self.reporter.events(eng, cycle.events)
                self.durations.add(1e-4)
                cycles += 1
                if cycles % 100 == 0:
                    self.reporter.inputs(eng, now[0])
            now[0] = f.t
            inbox.put(f.t, f.can_id, f.data, f.extended, f.fd)

    def sizes(self) -> dict[str, int]:
        return container_sizes(
            {
                "engine": self.engine,
                "ticker": self.ticker,
                "inbox": self.inbox,
                "reporter": self.reporter,
                "durations": self.durations,
            }
        )


def _rig(profile: str) -> Rig:
    engine = Engine(load_config(profile=profile))
    now = [0.0]
    inbox = Inbox(wall=lambda: now[0])
    clock = Clock(wall=lambda: now[0], monotonic=lambda: now[0])
    ticker = Ticker(
        engine,
        inbox,
        clock,
        own_ids=frozenset(engine.encoder.output_ids),
        on_foreign=lambda _i, _t: None,
        log=_Quiet(),
    )
    return Rig(engine, ticker, inbox, Reporter(_Quiet()), Durations(), now)


@pytest.mark.parametrize(
    ("profile", "drive_name", "n"),
    [("default", "sim_drive", 2), ("thesis", "stress_drive", 2)],
)
def test_no_buffer_grows_with_the_drive(
    profile: str, drive_name: str, n: int, request: pytest.FixtureRequest
) -> None:
    drive: Drive = request.getfixturevalue(drive_name)
    rig = _rig(profile)
    rig.feed(drive.passes(0, n))
    after_n, events_n = rig.sizes(), rig.events
    rig.feed(drive.passes(n, 2 * n))
    after_3n, events_3n = rig.sizes(), rig.events
    # the drive did something to remember: events ended, and as many again per pass
    assert events_n > 0 and events_3n >= 2 * events_n
    # every pass ticked: once per wheel-speed frame (the parked minutes idle)
    assert rig.engine.core_ticks > 3 * n * (drive.length_s - 1) * 99
    assert any(w.filter.count > 0 for w in rig.engine.estimator.wheels)
    # the walker reached the pieces (a walker that saw nothing would pass anything)
    for piece in ("engine.estimator", "engine.decoder", "engine._store", "inbox._frames"):
        assert any(p.startswith(piece) for p in after_3n), piece
    assert len(after_3n) > 50
    assert grown(after_n, after_3n) == {}
