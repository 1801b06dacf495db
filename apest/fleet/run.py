"""``apest fleet``: replay many vehicles' logs and tabulate every wheel's estimate.

One row per vehicle and wheel (CSV, or Parquet): the final estimate, its spread, the
observations accepted, the state, the time span of the vehicle's logs, and flags
for a wheel that deviates by more than ``--threshold-bar`` from the median of
the vehicle's other wheels, or from the nominal constant the filter starts from
(``estimator.filter.initial_bar``). A wheel's brake drifting over the months is
the maintenance signal: the least-squares line through the daily means of its
accepted observations (:class:`Trend`) gives its drift per 30 days with a
standard error, and a wheel is flagged when the drift is both material
(``--drift-bar``) and clear of the noise (three standard errors), given
observations on five days or more spanning ``--drift-min-days``. docs/fleet.md
describes the columns.

The vehicle of a log is its parent directory's name (a symbolic link's own, not
its target's), or what a mapping CSV (``path,vehicle``; a path may be a
directory) says. A vehicle's logs are replayed in time order (of their first
frame), each through a fresh engine that resumes the learned state the previous
log left (``Estimator.state_dict`` / ``restore``), as the daemon resumes its
saved state after a restart; so every log keeps its own tick grid, and a gap
between logs counts as what it is, the inputs going stale. A file that cannot be
replayed, or holds no input frame, is reported in one line and skipped: the
vehicle goes on from the state before it.

Vehicles run in parallel: ``--jobs N`` on a process pool, ``--dask local`` on a
Dask LocalCluster of N single-threaded workers, ``--dask tcp://host:8786`` on an
existing Dask cluster (whose workers must see the same log paths).

>>> f = flags({"FL": 0.40, "FR": 0.41, "RL": 0.60, "RR": 0.42}, nominal=0.4, threshold=0.05)
>>> [f[w]["flag_others"] for w in f], f["RL"]["others_median_bar"], f["RL"]["dev_nominal_bar"]
([0, 0, 1, 0], 0.41, 0.2)
"""

from __future__ import annotations

import argparse
import csv
import importlib
import math
import multiprocessing
import os
import statistics
import sys
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from apest.replay.progress import Progress

#: file names a directory scan takes as logs (compressed ones too)
LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".db", ".sqlite", ".txt")
_COMPRESSED = (".gz", ".bz2", ".xz")

#: the CSV columns, in order (docs/fleet.md)
COLUMNS = (
    "vehicle",
    "wheel",
    "estimate_bar",
    "spread_bar",
    "observations",
    "rejected",
    "state",
    "logs",
    "t_first",
    "t_last",
    "t_first_utc",
    "t_last_utc",
    "others_median_bar",
    "dev_others_bar",
    "flag_others",
    "dev_nominal_bar",
    "flag_nominal",
    "obs_days",
    "obs_span_days",
    "drift_bar_per_30d",
    "drift_se_bar_per_30d",
    "flag_drift",
)

#: the columns :func:`flags` fills (empty where a figure is not known)
FLAG_COLUMNS = COLUMNS[COLUMNS.index("others_median_bar") : COLUMNS.index("obs_days")]
DRIFT_COLUMNS = COLUMNS[COLUMNS.index("obs_days") :]

#: a drift is given from observations on at least this many days (``flag_drift``)
MIN_DRIFT_DAYS = 5
#: the defaults of ``--drift-bar`` (bar per 30 days) and ``--drift-min-days``
DRIFT_BAR, DRIFT_MIN_DAYS = 0.05, 7.0


@dataclass(frozen=True)
class VehicleJob:
    """One vehicle's logs and how to replay them (plain data: it travels to workers)."""

    vehicle: str
    paths: tuple[str, ...]
    config_path: str | None = None
    profile: str | None = None


@dataclass
class VehicleResult:
    """What a vehicle's replay gave: per-wheel figures, problems, the logs' span."""

    vehicle: str
    wheels: dict[str, dict[str, Any]] = field(default_factory=dict)
    problems: list[tuple[str, str]] = field(default_factory=list)
    logs: int = 0
    t_first: float | None = None
    t_last: float | None = None


@dataclass
class FleetResult:
    rows: list[dict[str, Any]]
    problems: list[tuple[str, str]]
    nominal_bar: float
    threshold_bar: float
    drift_bar: float = DRIFT_BAR
    drift_min_days: float = DRIFT_MIN_DAYS
    logs_found: int = 0


@dataclass
class Trend:
    """The drift of a wheel's observations: the least-squares line through its daily
    means (UTC days) against time.

    Daily means, not the single observations: the observations of one day share its
    conditions (load, temperature, the roads driven), so their errors are not
    independent, and a line through them all would claim a standard error many
    times too small (a steady brake over three 2-minute drives came out "drifting"
    at 4.5 standard errors). The day is the unit the errors are independent over,
    and the residuals of the daily means give the standard error honestly. Only
    per-day sums are kept: months of observations never sit in memory.

    >>> tr = Trend()
    >>> for day, p in [(0, 0.40), (10, 0.46), (20, 0.50)]:
    ...     tr.add(day * 86400.0 + 3600.0, p)
    >>> slope, se = tr.drift()
    >>> round(slope, 6), round(se, 6), tr.days, tr.span_s / 86400
    (0.15, 0.017321, 3, 20.0)
    """

    #: per UTC day: (observations, sum of their times since the day began, sum of p)
    by_day: dict[int, tuple[int, float, float]] = field(default_factory=dict)
    t_min: float = math.inf
    t_max: float = -math.inf

    def add(self, t: float, p: float) -> None:
        day = math.floor(t / 86400.0)
        n, st, sp = self.by_day.get(day, (0, 0.0, 0.0))
        self.by_day[day] = (n + 1, st + (t - day * 86400.0), sp + p)
        self.t_min, self.t_max = min(self.t_min, t), max(self.t_max, t)

    @property
    def days(self) -> int:
        """Days with an observation."""
        return len(self.by_day)

    @property
    def count(self) -> int:
        """Observations added."""
        return sum(n for n, _, _ in self.by_day.values())

    @property
    def span_s(self) -> float:
        return self.t_max - self.t_min if self.by_day else 0.0

    def drift(self) -> tuple[float, float] | None:
        """The slope in bar per 30 days and its standard error, or None below three
        days (no residual to judge the line by)."""
        if len(self.by_day) < 3:
            return None
        # times in days since the first day, so nothing large cancels
        first = min(self.by_day)
        pts = [(d - first + st / n / 86400.0, sp / n) for d, (n, st, sp) in self.by_day.items()]
        k = len(pts)
        mt = math.fsum(t for t, _ in pts) / k
        mp = math.fsum(p for _, p in pts) / k
        ctt = math.fsum((t - mt) ** 2 for t, _ in pts)
        ctp = math.fsum((t - mt) * (p - mp) for t, p in pts)
        slope = ctp / ctt
        ss = math.fsum((p - mp - slope * (t - mt)) ** 2 for t, p in pts)
        se = math.sqrt(ss / (k - 2) / ctt)
        return slope * 30.0, se * 30.0


# -- finding logs and vehicles ---------------------------------------------------------------


def _is_log_name(p: Path) -> bool:
    name = p.name.lower()
    for c in _COMPRESSED:
        name = name.removesuffix(c)
    return name.endswith(LOG_SUFFIXES)


def discover(
    inputs: Iterable[str | Path], exclude: Iterable[str | Path] = ()
) -> tuple[list[Path], list[tuple[str, str]]]:
    """The log files named or found (recursively) in directories; and inputs that are
    neither, or another link to a file already found. A directory's files in
    ``exclude`` (the table being written: ``.csv`` is a log format too) are not logs."""
    found: list[Path] = []
    problems: list[tuple[str, str]] = []
    skip = {Path(e).resolve() for e in exclude}
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            logs = (q for q in p.rglob("*") if q.is_file() and _is_log_name(q))
            found.extend(sorted(q for q in logs if not skip or q.resolve() not in skip))
        elif p.exists():
            found.append(p)
        else:
            problems.append((str(p), "no such file or directory"))
    seen: dict[Path, str] = {}  # resolved -> the path it was first found as
    unique = []
    for p in found:
        r, here = p.resolve(), os.path.abspath(p)
        if r not in seen:
            seen[r] = here
            unique.append(p)
        elif seen[r] != here:  # another link to a file already taken (else: named twice)
            problems.append((str(p), f"the same file as {seen[r]}, replayed once"))
    return unique, problems


def load_mapping(path: str | Path) -> dict[Path, str]:
    """``path,vehicle`` rows (an optional header line); paths relative to the mapping file."""
    path = Path(path)
    out: dict[Path, str] = {}
    with open(path, newline="", encoding="utf-8") as fh:
        for n, row in enumerate(csv.reader(fh), 1):
            if not row or row[0].startswith("#"):
                continue
            if len(row) < 2 or not row[0].strip() or not row[1].strip():
                raise ValueError(f"{path}:{n}: expected 'path,vehicle'")
            if n == 1 and [c.strip().lower() for c in row[:2]] == ["path", "vehicle"]:
                continue
            p = Path(row[0].strip())
            out[(p if p.is_absolute() else path.parent / p).resolve()] = row[1].strip()
    return out


def vehicle_of(path: Path, mapping: dict[Path, str] | None = None) -> str:
    """The mapping's vehicle for the file or its nearest mapped directory, else the
    name of the directory it is in.

    A symbolic link counts where it is, not where it points: a directory of links
    per vehicle into one archive names each vehicle by its own directory. The
    mapping is looked up along the link's directories first, then along the
    target's.
    """
    here = Path(os.path.abspath(path))  # lexically: ``..`` folded, links kept
    if mapping:
        for q in (here, *here.parents):
            if (v := mapping.get(q.resolve())) is not None:
                return v
        for q in path.resolve().parents:
            if q in mapping:
                return mapping[q]
    return here.parent.name or "-"


def group_by_vehicle(
    paths: Iterable[Path], mapping: dict[Path, str] | None = None
) -> dict[str, list[str]]:
    """Absolute log paths per vehicle, vehicles sorted by name."""
    groups: dict[str, list[str]] = {}
    for p in paths:
        groups.setdefault(vehicle_of(p, mapping), []).append(str(p.resolve()))
    return dict(sorted(groups.items()))


# -- one vehicle -----------------------------------------------------------------------------


def first_time(path: str | Path, max_items: int = 10000) -> float:
    """The time of the log's first frame (inf if none in the first ``max_items`` items)."""
    from apest.io.frames import Frame
    from apest.io.logformats import iter_log

    try:
        for n, item in enumerate(iter_log(Path(path))):
            if type(item) is Frame:
                return item.t
            if n >= max_items:
                break
    except Exception:  # a bad file: the replay reports it
        pass
    return math.inf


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
                engine.estimator.restore(state)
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
        state = engine.estimator.state_dict()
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


# -- the table -------------------------------------------------------------------------------


def flags(
    estimates: dict[str, float | None], *, nominal: float, threshold: float
) -> dict[str, dict[str, Any]]:
    """Per wheel: the median of the vehicle's other wheels, the deviations, the two flags.

    A wheel without an estimate gets no figures; a vehicle with one estimate has
    no other wheels to compare with.
    """
    out: dict[str, dict[str, Any]] = {}
    for name, est in estimates.items():
        row: dict[str, Any] = dict.fromkeys(FLAG_COLUMNS, "")
        if est is not None:
            others = [v for k, v in estimates.items() if k != name and v is not None]
            if others:
                med = statistics.median(others)
                row["others_median_bar"] = round(med, 6)
                row["dev_others_bar"] = round(est - med, 6)
                row["flag_others"] = int(abs(est - med) > threshold)
            row["dev_nominal_bar"] = round(est - nominal, 6)
            row["flag_nominal"] = int(abs(est - nominal) > threshold)
        out[name] = row
    return out


def drift_flags(
    days: int, span_s: float, drift: tuple[float, float] | None, *, limit: float, min_days: float
) -> dict[str, Any]:
    """The drift columns of one wheel: the drift is given for observations on at
    least :data:`MIN_DRIFT_DAYS` days spanning ``min_days`` or more (a line through
    a few days says little about months), and flagged when it exceeds ``limit`` bar
    per 30 days and three standard errors.

    >>> drift_flags(6, 20 * 86400.0, (0.15, 0.03), limit=0.05, min_days=7.0)["flag_drift"]
    1
    >>> drift_flags(6, 20 * 86400.0, (0.15, 0.06), limit=0.05, min_days=7.0)["flag_drift"]
    0
    >>> drift_flags(6, 86400.0, (0.15, 0.03), limit=0.05, min_days=7.0)["drift_bar_per_30d"]
    ''
    """
    row: dict[str, Any] = dict.fromkeys(DRIFT_COLUMNS, "")
    row["obs_days"] = days
    row["obs_span_days"] = round(span_s / 86400.0, 3)
    if drift is not None and days >= MIN_DRIFT_DAYS and span_s >= min_days * 86400.0:
        slope, se = drift
        row["drift_bar_per_30d"] = round(slope, 6)
        row["drift_se_bar_per_30d"] = round(se, 6)
        row["flag_drift"] = int(abs(slope) > limit and abs(slope) > 3.0 * se)
    return row


def flagged(row: dict[str, Any]) -> bool:
    """Whether a table row has any flag set."""
    return any(row[k] == 1 for k in ("flag_others", "flag_nominal", "flag_drift"))


def _utc(t: float | None) -> str:
    if t is None:
        return ""
    return datetime.fromtimestamp(t, UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def table(
    results: Iterable[VehicleResult],
    *,
    nominal: float,
    threshold: float,
    drift_bar: float = DRIFT_BAR,
    drift_min_days: float = DRIFT_MIN_DAYS,
) -> list[dict[str, Any]]:
    """The CSV rows, sorted by vehicle, wheels in the vehicle's own order."""
    rows = []
    for res in sorted(results, key=lambda r: r.vehicle):
        fl = flags(
            {k: w["estimate_bar"] for k, w in res.wheels.items()},
            nominal=nominal,
            threshold=threshold,
        )
        for name, w in res.wheels.items():
            rows.append(
                {
                    "vehicle": res.vehicle,
                    "wheel": name,
                    "estimate_bar": "" if w["estimate_bar"] is None else w["estimate_bar"],
                    "spread_bar": w["spread_bar"],
                    "observations": w["observations"],
                    "rejected": w["rejected"],
                    "state": w["state"],
                    "logs": res.logs,
                    "t_first": "" if res.t_first is None else f"{res.t_first:.6f}",
                    "t_last": "" if res.t_last is None else f"{res.t_last:.6f}",
                    "t_first_utc": _utc(res.t_first),
                    "t_last_utc": _utc(res.t_last),
                    **fl[name],
                    **drift_flags(
                        w["days"], w["span_s"], w["drift"], limit=drift_bar, min_days=drift_min_days
                    ),
                }
            )
    return rows


def write_csv(rows: Sequence[dict[str, Any]], out: str | Path) -> None:
    with open(out, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(COLUMNS))
        w.writeheader()
        w.writerows(rows)


#: each column's type in Parquet (:func:`write_parquet`)
PARQUET_KINDS = {
    **dict.fromkeys(("vehicle", "wheel", "state"), "str"),
    **dict.fromkeys(("observations", "rejected", "logs", "obs_days"), "int"),
    **dict.fromkeys(("flag_others", "flag_nominal", "flag_drift"), "flag"),
    **dict.fromkeys(("t_first_utc", "t_last_utc"), "time"),
}


def _pyarrow() -> tuple[Any, Any]:
    """pyarrow and pyarrow.parquet (untyped: kept Any), or a RuntimeError saying how
    to install them."""
    try:
        return importlib.import_module("pyarrow"), importlib.import_module("pyarrow.parquet")
    except ImportError:
        raise RuntimeError("a .parquet table needs pyarrow: pip install 'apest[parquet]'") from None


def write_parquet(rows: Sequence[dict[str, Any]], out: str | Path) -> None:
    """The table as Parquet, typed: text, 64-bit integers and floats, booleans for
    the flags, UTC timestamps for the ``*_utc`` columns; an empty CSV cell is null."""
    pa, pq = _pyarrow()
    types = {
        "str": pa.string(),
        "int": pa.int64(),
        "float": pa.float64(),
        "flag": pa.bool_(),
        "time": pa.timestamp("ms", tz="UTC"),  # Parquet has no seconds unit
    }

    def value(kind: str, v: Any) -> Any:
        if v == "" or v is None:
            return None
        if kind == "time":
            return datetime.fromisoformat(str(v).replace("Z", "+00:00"))
        return {"str": str, "int": int, "float": float, "flag": bool}[kind](v)

    kinds = [(c, PARQUET_KINDS.get(c, "float")) for c in COLUMNS]
    schema = pa.schema([(c, types[k]) for c, k in kinds])
    arrays = [pa.array([value(k, r[c]) for r in rows], type=types[k]) for c, k in kinds]
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), str(out))


def is_parquet(out: str | Path) -> bool:
    """Whether the table goes to ``out`` as Parquet (a ``.parquet`` name), not CSV."""
    return str(out).endswith(".parquet")


def write_table(rows: Sequence[dict[str, Any]], out: str | Path) -> None:
    """CSV, or Parquet for a ``.parquet`` name."""
    if is_parquet(out):
        write_parquet(rows, out)
    else:
        write_csv(rows, out)


# -- running ---------------------------------------------------------------------------------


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
    try:
        dd: Any = importlib.import_module("dask.distributed")  # untyped: keep it Any
    except ImportError:
        raise RuntimeError("--dask needs dask[distributed]: pip install 'apest[fleet]'") from None
    Client, LocalCluster, as_completed = dd.Client, dd.LocalCluster, dd.as_completed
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
    bar = Progress(len(paths), label="fleet", enabled=None if progress else False)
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


# -- command line ----------------------------------------------------------------------------


def register(sub: Any) -> None:
    p = sub.add_parser(
        "fleet",
        help="replay many vehicles' logs and write a per-wheel table (CSV)",
        description=(
            "Replay every vehicle's logs (a vehicle per directory, or per --mapping) "
            "and write one CSV row per vehicle and wheel with the estimate, spread, "
            "observations, state, time span and deviation flags. See docs/fleet.md."
        ),
    )
    p.add_argument("inputs", nargs="+", metavar="LOGS_OR_DIRS", help="log files or directories")
    p.add_argument(
        "--out",
        required=True,
        metavar="FLEET.csv",
        help="the table to write: CSV, or Parquet if the name ends in .parquet",
    )
    p.add_argument("--jobs", "-j", type=int, default=1, help="parallel vehicles (processes)")
    p.add_argument("--config", metavar="FILE", help="TOML configuration (default: built-in)")
    p.add_argument("--profile", choices=["default", "thesis"], help="override estimator.profile")
    p.add_argument(
        "--mapping", metavar="vehicles.csv", help="path,vehicle rows (path: file or dir)"
    )
    p.add_argument(
        "--threshold-bar",
        type=float,
        default=0.05,
        help="flag a wheel this far from its vehicle's other wheels or the nominal (bar)",
    )
    p.add_argument(
        "--drift-bar",
        type=float,
        default=DRIFT_BAR,
        help="flag a wheel whose observations drift more than this per 30 days (bar)",
    )
    p.add_argument(
        "--drift-min-days",
        type=float,
        default=DRIFT_MIN_DAYS,
        help=(
            "give a drift only for observations spanning at least this many days "
            f"(and on {MIN_DRIFT_DAYS} days or more)"
        ),
    )
    p.add_argument("--plot", metavar="FLEET.png", help="draw the fleet's distribution")
    p.add_argument(
        "--dask",
        metavar="local|tcp://HOST:8786",
        help="run on Dask: a LocalCluster of --jobs workers, or an existing scheduler",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary")
    p.set_defaults(func=run)


def _count(n: int, noun: str) -> str:
    """``1 vehicle``, ``2 vehicles``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def run(args: argparse.Namespace) -> int:
    from apest.cli import UsageError
    from apest.config import ConfigError

    if args.jobs < 1:
        raise UsageError("--jobs must be >= 1")
    if not args.threshold_bar > 0:
        raise UsageError("--threshold-bar must be > 0")
    if not args.drift_bar > 0:
        raise UsageError("--drift-bar must be > 0")
    if not args.drift_min_days >= 0:
        raise UsageError("--drift-min-days must be >= 0")
    if is_parquet(args.out):
        try:
            _pyarrow()  # before hours of replay, not after
        except RuntimeError as exc:
            raise UsageError(str(exc)) from None
    try:
        result = run_fleet(
            args.inputs,
            jobs=args.jobs,
            config_path=args.config,
            profile=args.profile,
            mapping=args.mapping,
            threshold_bar=args.threshold_bar,
            drift_bar=args.drift_bar,
            drift_min_days=args.drift_min_days,
            dask=args.dask,
            progress=not args.quiet,
            exclude=[args.out],  # a table from an earlier run, kept among the logs
        )
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    except (OSError, ValueError, RuntimeError) as exc:
        raise UsageError(str(exc)) from None
    for path, why in result.problems:
        print(f"apest fleet: skipped {path}: {why}", file=sys.stderr)
    if not result.logs_found:
        kinds = ", ".join(f"*{x}" for x in LOG_SUFFIXES)
        print(
            f"apest fleet: no log files found in {' '.join(args.inputs)} "
            f"(looked for {kinds}, also compressed)",
            file=sys.stderr,
        )
    elif not result.rows:
        print("apest fleet: no vehicle could be replayed", file=sys.stderr)
    write_table(result.rows, args.out)
    if args.plot:
        from apest.plots.fleet import plot_fleet

        plot_fleet(result, args.plot)
    if not args.quiet:
        vehicles = len({r["vehicle"] for r in result.rows})
        n_flag = sum(1 for r in result.rows if flagged(r))
        print(
            f"{_count(vehicles, 'vehicle')}, {_count(len(result.rows), 'wheel')}, "
            f"{n_flag} flagged (> {result.threshold_bar} bar off, or > {result.drift_bar} "
            f"bar per 30 days); {_count(len(result.problems), 'file')} skipped -> {args.out}"
        )
    return 0 if result.rows else 1
