"""The live daemon under the contract's load: CPU, memory, tick time and latency.

A :class:`~apest.daemon.service.Daemon` runs in this process on python-can's
virtual bus (which only connects buses of one process). A sender thread plays
the four input messages at 100 Hz (a synthetic all-wheel drive, looped) and a
recorder thread watches the bus. Figures:

- CPU, in % of one core, two ways: ``cpu_pct_one_core`` is this process's CPU
  time over wall time minus the CPU time of the sender and recorder threads (each
  reads its own ``time.thread_time()``); ``cpu_pct_daemon_threads`` adds up the
  daemon's own threads (the tick loop, which also receives, and the state saver;
  a python-can Notifier thread too, for older revisions) from /proc/self/task.
  They agree when the machine is idle.
- RSS: sampled from /proc/self/status every ``--sample`` s; start, end, max and
  the least-squares slope per hour after the warm-up. (The sender and recorder
  share the process, so this is an upper bound.)
- tick duration: the daemon's own per-tick timing (drain, decode, core, send).
- latency: on the bus (the virtual bus's send stamps), from the last input frame of
  a tick's 10 ms cycle to the last estimate frame (RR) published for it, and split
  by what ran the tick (:class:`Recorder`): the next cycle's wheel-speed frame
  (``close_latency``: from that frame) or the daemon's clock after the grace
  (``clock_latency``; ``--tick-grace-ms 2`` makes that the usual path).

    .venv/bin/python bench/daemon_load.py [--duration 120] [--json out/daemon_load.json]
    .venv/bin/python bench/daemon_load.py --profile --duration 60   # where the time goes
    .venv/bin/python bench/daemon_load.py --tick-grace-ms 2         # ticks by the clock
    .venv/bin/python bench/daemon_load.py --vm [--duration 600] [--baseline DIR]

``--vm`` runs ``apest run`` in the QEMU guest on a real vcan instead (bench/_vm_load.py),
then this in-process run on the host for ``--host-duration``.

Targets: CPU <= 1 % of one core over 10 min, RSS <= 60 MB and flat, tick
p99 <= 1 ms, latency p99 <= 5 ms, no overrun. Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import can
import structlog

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _drive import drive_log

from apest.config import load_config
from apest.daemon.clock import Durations
from apest.daemon.notify import SystemdNotifier
from apest.daemon.service import Daemon, DaemonOptions
from apest.io.logformats import iter_log

INPUT_IDS = (0x18FF100B, 0x18FF110B, 0x18FF120B, 0x18FF130B)
LAST_INPUT = 0x18FF130B
LAST_ESTIMATE = 0x18FF2380  # RR: the last of a tick's four estimate frames
WARMUP_S = 10.0


def rss_mb() -> float:
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def thread_cpu_s(native_ids: list[int]) -> float:
    """utime + stime of these threads of this process (s), from /proc/self/task."""
    total = 0
    for tid in native_ids:
        try:
            with open(f"/proc/self/task/{tid}/stat", encoding="ascii") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the thread ended
        total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15)
    return total / os.sysconf("SC_CLK_TCK")


def daemon_threads(daemon_thread: threading.Thread) -> list[int]:
    """The daemon's threads: its tick loop, the state saver (and a Notifier, if any)."""
    ids = [daemon_thread.native_id or 0]
    for t in threading.enumerate():
        if t.name.startswith(("Notifier", "apest-state-saver")) and t.native_id:
            ids.append(t.native_id)
    return ids


def cycles(minutes: float) -> list[list[tuple[int, bytes]]]:
    """The drive as 10 ms cycles of the four input frames."""
    frames = [f for f in iter_log(drive_log(minutes)) if not hasattr(f, "reason")]
    out: list[list[tuple[int, bytes]]] = []
    for f in frames:
        if f.can_id == INPUT_IDS[0]:  # type: ignore[union-attr]
            out.append([])
        if out:
            out[-1].append((f.can_id, f.data))  # type: ignore[union-attr]
    return [c for c in out if len(c) == 4]


class Sender(threading.Thread):
    """Sends one cycle of inputs every 10 ms on a drift-free schedule, looping the drive."""

    def __init__(self, channel: str, drive: list[list[tuple[int, bytes]]], stop: threading.Event):
        super().__init__(name="bench-sender", daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.drive = drive
        self.stop_ = stop
        self.cpu = 0.0
        self.sent = 0
        self.late = 0

    def run(self) -> None:
        msgs = [
            [can.Message(arbitration_id=i, data=d, is_extended_id=True) for i, d in c]
            for c in self.drive
        ]
        t0 = time.monotonic() + 0.1
        k = 0
        while not self.stop_.is_set():
            delay = t0 + k * 0.01 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.01:
                self.late += 1
            for m in msgs[k % len(msgs)]:
                self.bus.send(m)
            # the virtual bus queues every frame of the others for this bus too: drop
            # them, or they pile up and look like the daemon's memory growing
            while self.bus.recv(0) is not None:
                pass
            self.sent += 4
            k += 1
            self.cpu = time.thread_time()
        self.bus.shutdown()


class Recorder(threading.Thread):
    """Latency of each estimate publication, split by what ran its tick.

    A tick (the tick rule, apest.tickrule) is at its cycle's wheel-speed frame (the
    anchor) plus the lock offset. The daemon runs it when the next cycle's anchor
    comes in (the *frame* path) or, when the socket is drained, once its clock has
    passed the tick's time plus the grace (the *clock* path). An RR estimate seen
    less than offset + grace after the latest anchor came by the frame path and
    carries the cycle before that anchor; a later one came by the clock and carries
    the latest anchor's cycle. Figures, from the bus stamps:

    - ``latencies``: from the last input frame of the tick's own cycle to the RR
      frame ("frame-in to estimate-out", both paths);
    - ``close_latencies``: frame path, from the anchor that closed the tick to RR;
    - ``clock_latencies``: clock path, from the last input of the cycle to RR.
    """

    def __init__(self, channel: str, stop: threading.Event, offset_s: float, grace_s: float):
        super().__init__(name="bench-recorder", daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.stop_ = stop
        self.cpu = 0.0
        self.split_s = offset_s + grace_s
        self.latencies: list[float] = []
        self.close_latencies: list[float] = []
        self.clock_latencies: list[float] = []
        self.estimates = 0
        self.measure = False

    def run(self) -> None:
        anchor: float | None = None
        last: float | None = None  # the last input of the latest anchor's cycle
        before: float | None = None  # the last input of the cycle before it
        while not self.stop_.is_set():
            msg = self.bus.recv(0.2)
            self.cpu = time.thread_time()
            if msg is None:
                continue
            ident, t = msg.arbitration_id, msg.timestamp
            if ident == INPUT_IDS[0]:
                anchor, before, last = t, last, None
            elif ident == LAST_INPUT:
                last = t
            elif ident == LAST_ESTIMATE:
                self.estimates += 1
                if not self.measure or anchor is None:
                    continue
                if t - anchor < self.split_s:
                    if before is not None:
                        self.latencies.append(t - before)
                        self.close_latencies.append(t - anchor)
                elif last is not None:
                    self.latencies.append(t - last)
                    self.clock_latencies.append(t - last)
        self.bus.shutdown()


def pct(vals: list[float], q: float) -> float:
    s = sorted(vals)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


def slope_per_hour(samples: list[tuple[float, float]]) -> float:
    if len(samples) < 3:
        return float("nan")
    ts = [t for t, _ in samples]
    vs = [v for _, v in samples]
    mt, mv = statistics.fmean(ts), statistics.fmean(vs)
    den = sum((t - mt) ** 2 for t in ts)
    return sum((t - mt) * (v - mv) for t, v in zip(ts, vs, strict=True)) / den * 3600


class Profiles:
    """cProfile of the daemon's tick thread and python-can's receive thread (--profile)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.profiles: dict[str, cProfile.Profile] = {}

    def wrap(self, name: str, fn: Any) -> Any:
        def run(*a: Any, **kw: Any) -> Any:
            prof = cProfile.Profile()
            with self.lock:
                self.profiles[name] = prof
            prof.enable()
            try:
                return fn(*a, **kw)
            finally:
                prof.disable()

        return run

    def patch_notifier(self) -> None:
        rx = can.Notifier._rx_thread

        def rx_thread(notifier: can.Notifier, bus: can.BusABC) -> None:
            self.wrap("receive thread (python-can Notifier)", rx)(notifier, bus)

        can.Notifier._rx_thread = rx_thread  # type: ignore[method-assign,assignment]

    def print(self, top: int = 25) -> None:
        for name, prof in self.profiles.items():
            buf = io.StringIO()
            st = pstats.Stats(prof, stream=buf)
            print(f"\n## cProfile: {name}, by own time")
            st.sort_stats("tottime").print_stats(top)
            print(buf.getvalue())


def host_figures(
    duration: float,
    sample: float,
    profiles: Profiles | None = None,
    grace_ms: float | None = None,
) -> dict[str, Any]:
    """The in-process run on python-can's virtual bus (see the module docstring)."""
    if profiles is not None:
        profiles.patch_notifier()
    drive = cycles(2.0)
    channel = f"bench-{os.getpid()}"
    tmp = Path(tempfile.mkdtemp(prefix="apest-bench-"))
    logfile = open(tmp / "daemon.log", "w", encoding="utf-8")  # noqa: SIM115
    log = structlog.wrap_logger(
        structlog.PrintLogger(logfile),
        processors=[
            structlog.processors.TimeStamper(fmt="iso"),
            structlog.processors.JSONRenderer(),
        ],
    )
    daemon = Daemon(
        DaemonOptions(
            interface="virtual",
            channel=channel,
            state_dir=str(tmp),
            tick_grace_s=None if grace_ms is None else grace_ms / 1000,
        ),
        config=load_config(),
        notifier=SystemdNotifier(env={}),
        log=log,
    )
    # room for every cycle of the run (a cycle per wake-up: up to a few per core tick)
    daemon.tick_times = Durations(size=int((duration + WARMUP_S) * 400) + 1000)
    stop = threading.Event()
    rss: list[tuple[float, float]] = [(0.0, rss_mb())]
    target = daemon.run if profiles is None else profiles.wrap("tick thread", daemon.run)
    dt = threading.Thread(target=target, args=(stop,), name="apest-daemon", daemon=True)
    dt.start()
    daemon.ready.wait(30)
    sender = Sender(channel, drive, stop)
    recorder = Recorder(channel, stop, daemon.config.can.lock_offset_s, daemon.ticker.grace)
    recorder.start()
    sender.start()
    t_start = time.monotonic()
    time.sleep(WARMUP_S)
    recorder.measure = True
    ticks0 = daemon.tick_times.count
    core0 = daemon.engine.estimator.ticks
    tids = daemon_threads(dt)
    w0, p0, s0, r0 = time.monotonic(), time.process_time(), sender.cpu, recorder.cpu
    d0 = thread_cpu_s(tids)
    ov0 = daemon.engine.overruns
    end = w0 + duration
    while (now := time.monotonic()) < end:
        time.sleep(min(sample, end - now))
        rss.append((time.monotonic() - t_start, rss_mb()))
    w1, p1, s1, r1 = time.monotonic(), time.process_time(), sender.cpu, recorder.cpu
    d1 = thread_cpu_s(tids)
    overruns = daemon.engine.overruns - ov0
    stop.set()
    dt.join(30)
    sender.join(5)
    recorder.join(5)
    logfile.close()

    wall = w1 - w0
    proc_pct = 100 * (p1 - p0) / wall
    helpers_pct = 100 * ((s1 - s0) + (r1 - r0)) / wall
    ticks = daemon.tick_times.since(ticks0)
    core_ticks = daemon.engine.estimator.ticks - core0
    lat, close, clock = recorder.latencies, recorder.close_latencies, recorder.clock_latencies
    after_warmup = [s for s in rss if s[0] >= WARMUP_S]
    c = daemon.engine.decode_counters
    figures: dict[str, Any] = {
        "duration_s": round(wall, 1),
        "python": platform.python_version(),
        "cpu_pct_one_core": round(proc_pct - helpers_pct, 2),
        "cpu_pct_daemon_threads": round(100 * (d1 - d0) / wall, 2),
        "cpu_pct_process": round(proc_pct, 2),
        "cpu_pct_sender_recorder": round(helpers_pct, 2),
        "rss_mb_start": round(rss[0][1], 1),
        "rss_mb_end": round(rss[-1][1], 1),
        "rss_mb_max": round(max(v for _, v in rss), 1),
        "rss_mb_per_hour": round(slope_per_hour(after_warmup), 2),
        "ticks": len(ticks),
        "tick_rate_hz": round(len(ticks) / wall, 2),
        "core_ticks": core_ticks,
        "cycles_per_core_tick": round(len(ticks) / core_ticks, 2) if core_ticks else None,
        "tick_ms_p50": round(1e3 * pct(ticks, 0.5), 3),
        "tick_ms_p99": round(1e3 * pct(ticks, 0.99), 3),
        "tick_ms_max": round(1e3 * max(ticks), 3) if ticks else None,
        "overruns": overruns,
        "latency_ms_p50": round(1e3 * pct(lat, 0.5), 3),
        "latency_ms_p99": round(1e3 * pct(lat, 0.99), 3),
        "latency_ms_max": round(1e3 * max(lat), 3) if lat else None,
        "estimate_publications": len(lat),
        "tick_grace_ms": round(1e3 * daemon.ticker.grace, 3),
        "by_frame": len(close),
        "close_latency_ms_p50": round(1e3 * pct(close, 0.5), 3),
        "close_latency_ms_p99": round(1e3 * pct(close, 0.99), 3),
        "by_clock": len(clock),
        "clock_latency_ms_p50": round(1e3 * pct(clock, 0.5), 3),
        "clock_latency_ms_p99": round(1e3 * pct(clock, 0.99), 3),
        "frames_sent": sender.sent,
        "frames_received": daemon.inbox.received,
        "frames_dropped": daemon.inbox.dropped,
        "decode_errors": c.errors,
        "bus_errors": daemon.engine.bus_errors,
        "sender_late_cycles": sender.late,
        "loadavg_1min_at_end": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
    }
    return figures


TARGETS = {
    "cpu_pct_one_core": "<= 1",
    "cpu_pct_daemon_threads": "<= 1",
    "cpu_pct_raw": "(emulated)",
    "cpu_pct_scaled": "<= 1",
    "apest_over_candump": "(C floor: candump's CPU on the same bus)",
    "rss_mb_max": "<= 60",
    "rss_mb_per_hour": "~ 0",
    "tick_ms_p99": "<= 1",
    "overruns": "0",
    "latency_ms_p99": "<= 5",
}


def print_table(title: str, figures: dict[str, Any]) -> None:
    print(title)
    print("| figure | value | target |")
    print("|---|---|---|")
    for k, v in figures.items():
        if not isinstance(v, dict | list):
            print(f"| {k} | {v} | {TARGETS.get(k, '')} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="measured seconds (3600: soak)")
    ap.add_argument("--sample", type=float, default=None, help="RSS sampling period (s)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument(
        "--vm",
        action="store_true",
        help="run apest run in the QEMU VM on vcan0 with canplayer (default 600 s, "
        "RSS every 60 s), then the in-process run on the host (--host-duration)",
    )
    ap.add_argument(
        "--baseline",
        metavar="DIR",
        help="with --vm: first run the apest package copied into DIR (under the checkout, "
        "e.g. `git archive HEAD apest | tar -x -C out/base`: give out/base) as the baseline",
    )
    ap.add_argument(
        "--baseline-duration", type=float, default=180.0, help="with --baseline: its seconds"
    )
    ap.add_argument(
        "--guest-profile",
        type=float,
        default=0.0,
        metavar="S",
        help="with --vm: then run the checkout's apest under cProfile in the guest for S s",
    )
    ap.add_argument(
        "--host-duration", type=float, default=120.0, help="with --vm: the host run's seconds"
    )
    ap.add_argument(
        "--profile",
        action="store_true",
        help="host run under cProfile (tick and receive threads): where the time goes "
        "(the CPU figures are then inflated by the profiler)",
    )
    ap.add_argument(
        "--tick-grace-ms",
        type=float,
        default=None,
        help="the host daemon's tick grace (apest run --tick-grace-ms; default its 50 ms)",
    )
    args = ap.parse_args()

    out: dict[str, Any] = {}
    if args.vm:
        from _vm_load import print_profile, vm_figures

        base = Path(args.baseline) if args.baseline else None
        vm = vm_figures(
            args.duration or 600.0,
            args.sample or 60.0,
            base,
            args.baseline_duration,
            args.guest_profile,
        )
        print_table("the QEMU TCG guest (2 vCPUs on the 2-core host)", vm)
        for label in ("baseline", "checkout", "checkout-profile"):
            if label in vm:
                print_table(
                    f"\n{label}: apest run in the guest on vcan0, canplayer at real rate, "
                    f"{vm[label]['duration_s']:.0f} s measured "
                    "(cpu_pct_scaled = raw / guest_speed_factor)",
                    vm[label],
                )
        out["vm"] = vm
        print_profile(Path(vm["outdir"]))
        host_s = args.host_duration
    else:
        host_s = args.duration or 120.0
    if host_s > 0:
        profiles = Profiles() if args.profile else None
        host = host_figures(host_s, args.sample or 5.0, profiles, args.tick_grace_ms)
        print_table(
            f"apest daemon in-process on the host, virtual bus, 4 inputs at 100 Hz, "
            f"{host['duration_s']:.0f} s measured",
            host,
        )
        out["host"] = host
        if profiles is not None:
            profiles.print()
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out if args.vm else out["host"], indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
