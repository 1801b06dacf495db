"""``apest fleet``: replay many vehicles' logs and tabulate every wheel's estimate.

One row per vehicle and wheel (:mod:`apest.fleet.table`). A vehicle's logs
(:mod:`apest.fleet.discover`) are replayed in time order (of their first frame),
each through a fresh engine that resumes the learned state the previous log left
(``Engine.learned_state`` / ``restore``), as the daemon resumes its saved state
after a restart; so every log keeps its own tick grid, and a gap between logs
counts as what it is, the inputs going stale. A file that cannot be replayed, or
holds no input frame, is reported in one line and skipped: the vehicle goes on
from the state before it.

Vehicles run in parallel: ``jobs=N`` on a process pool, ``dask="local"`` on a
Dask LocalCluster of N single-threaded workers, ``dask="tcp://host:8786"`` on an
existing Dask cluster (whose workers must see the same log paths).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from apest.extras import require
from apest.fleet.discover import discover, first_time, group_by_vehicle, load_mapping
from apest.fleet.table import DRIFT_BAR, DRIFT_MIN_DAYS, Trend, VehicleResult, table
from apest.replay.progress import Progress


@dataclass(frozen=True)
class VehicleJob:
    """One vehicle's logs and how to replay them (plain data: it travels to workers)."""

    vehicle: str
    paths: tuple[str, ...]
    config_path: str | None = None
    profile: str | None = None


@dataclass
class FleetResult:
    rows: list[dict[str, Any]]
    problems: list[tuple[str, str]]
    nominal_bar: float
    threshold_bar: float
    drift_bar: float = DRIFT_BAR
    drift_min_days: float = DRIFT_MIN_DAYS
    logs_found: int = 0


def replay_vehicle(job: VehicleJob) -> VehicleResult:
    """Replay a vehicle's logs in time order, the learned state carried from log to log."""
    from apest.config import load_config
    from apest.engine import Engine
    from apest.replay.bulk import replay_with

    res = VehicleResult(job.vehicle)
    try:
        config = load_config(job.config_path, profile=job.profile)
    except Exception as exc:  # the CLI checks the config first; a worker may still differ
        res.problems.append((job.config_path or "<config>", str(exc)))
        return res
    state: dict[str, dict[str, float]] | None = None
    rej: dict[str, int] = {}
    trends: dict[str, Trend] = {}
    last: dict[str, Any] | None = None
    for p in sorted(job.paths, key=lambda q: (first_time(q), q)):
        try:
            engine = Engine(config)
            if state is not None:
                engine.restore(state)
            run = replay_with(engine, p)
        except Exception as exc:  # never fatal: say which file and why, go on
            res.problems.append((p, f"{type(exc).__name__}: {exc}"))
            continue
        report = run.result.report
        if not run.result.frames:
            why = "no CAN frames"
            if run.result.bad_lines:
                b = run.result.bad_lines[0]
                why += (
                    f"; {run.result.bad_line_count} bad lines, first: line {b.lineno}: {b.reason}"
                )
            res.problems.append((p, why))
            continue
        if not report["decode"]["decoded"]:
            res.problems.append((p, "no input frame (none of the configured messages decoded)"))
            continue
        state = engine.learned_state()
        last = report
        res.logs += 1
        if run.span is not None:
            lo, hi = run.span
            res.t_first = lo if res.t_first is None else min(res.t_first, lo)
            res.t_last = hi if res.t_last is None else max(res.t_last, hi)
        for name, w in report["wheels"].items():
            rej[name] = rej.get(name, 0) + len(w["rejected_events"])
            trend = trends.setdefault(name, Trend())
            for o in w["observations"]:
                trend.add(o["t"], o["pressure_bar"])
    if last is not None:
        for name, w in last["wheels"].items():
            res.wheels[name] = {
                "estimate_bar": w["estimate_bar"],
                "spread_bar": w["spread_bar"],
                "observations": trends[name].count,
                "rejected": rej[name],
                "state": w["state"],
                "days": trends[name].days,
                "span_s": trends[name].span_s,
                "drift": trends[name].drift(),
            }
    return res


def _run_local(jobs: list[VehicleJob], n: int) -> Iterator[VehicleResult]:
    if n <= 1 or len(jobs) <= 1:
        for j in jobs:
            yield replay_vehicle(j)
        return
    with multiprocessing.Pool(min(n, len(jobs))) as pool:
        yield from pool.imap_unordered(replay_vehicle, jobs)


def _run_dask(
    jobs: list[VehicleJob], address: str, n: int, processes: bool
) -> Iterator[VehicleResult]:
    dd: Any = require("dask.distributed", "fleet")  # untyped: keep it Any
    import dask

    Client, LocalCluster, as_completed = dd.Client, dd.LocalCluster, dd.as_completed
    # Dask's nanny starts each worker with MALLOC_TRIM_THRESHOLD_=65536, which makes
    # glibc hand every large numpy block back to the kernel and fault it in again: a
    # vehicle's bulk replay took 1.6-1.8x as long in such a worker (bench/fleet_speed.py,
    # docs/fleet.md). A LocalCluster's workers keep its one-thread settings, not that.
    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}))
    environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        cluster = None
        if address == "local":
            cluster = LocalCluster(
                n_workers=max(1, n),
                threads_per_worker=1,
                processes=processes,
                dashboard_address=None,
            )
            client = Client(cluster)
        else:
            client = Client(address)
        try:
            futures = client.map(replay_vehicle, jobs, pure=False)
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def run_fleet(
    inputs: Sequence[str | Path],
    *,
    jobs: int = 1,
    config_path: str | None = None,
    profile: str | None = None,
    mapping: str | Path | None = None,
    threshold_bar: float = 0.05,
    drift_bar: float = DRIFT_BAR,
    drift_min_days: float = DRIFT_MIN_DAYS,
    dask: str | None = None,
    dask_processes: bool = True,
    progress: bool = False,
    exclude: Sequence[str | Path] = (),
) -> FleetResult:
    """Find the logs, replay every vehicle, and build the table (see the module doc).
    ``exclude``: files that a directory holds but are not logs (:func:`discover`)."""
    from apest.config import load_config

    config = load_config(config_path, profile=profile)  # fails early on a bad config
    paths, problems = discover(inputs, exclude)
    groups = group_by_vehicle(paths, load_mapping(mapping) if mapping else None)
    # absolute paths: workers (other processes, other machines) need not share our cwd
    cfg = str(Path(config_path).resolve()) if config_path else None
    work = [VehicleJob(v, tuple(ps), cfg, profile) for v, ps in groups.items()]
    bar = Progress(len(paths), label="fleet", unit=" logs", enabled=None if progress else False)
    done = 0
    results: list[VehicleResult] = []
    source = _run_dask(work, dask, jobs, dask_processes) if dask else _run_local(work, jobs)
    try:
        for res in source:
            results.append(res)
            done += len(groups[res.vehicle])
            bar.update(done, res.vehicle)
    finally:
        bar.close()
    for res in sorted(results, key=lambda r: r.vehicle):
        problems.extend(res.problems)
    nominal = config.estimator.filter.initial_bar
    rows = table(
        results,
        nominal=nominal,
        threshold=threshold_bar,
        drift_bar=drift_bar,
        drift_min_days=drift_min_days,
    )
    return FleetResult(
        rows, problems, nominal, threshold_bar, drift_bar, drift_min_days, len(paths)
    )
